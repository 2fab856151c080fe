"""Hidden grading of lesson 08 (the inputs of the source notebook's hidden tests).

Every expected value comes from rlcourse.stats, computed here in the grader; the sandbox only
returns the student's outputs on these inputs. Two functions are reached through the plain-data
wrappers that ``rlcourse.checks.lesson08.expose_to_grader`` defines in the notebook's setup cell:
``grader_welch_ttest`` (the result's ``.statistic``, ``.pvalue`` and ``.df``) and
``grader_bootstrap_ci`` (``statistic`` passed by name, as the grader sends only data).

Bootstrap intervals are random and the student's resampling stream differs from scipy's, so
each interval is compared with the reference's (200 000 resamples) within what five binomial
standard errors of the empirical quantile *level* move the endpoint (see
:func:`_reference_interval`): wide enough for any correct implementation, also on discrete
bootstrap distributions, and far narrower than the gap to a wrong quantile level, a normal
approximation or resampling without replacement (tests/test_checks_lesson08.py tries both).
Reproducibility is checked exactly: one seed twice gives one interval, another seed another.
"""

from __future__ import annotations

import warnings
from functools import cache

import numpy as np

import rlcourse.stats as ref
from autograder.spec import (
    Case,
    Forbidden,
    GradedQuestion,
    Mismatch,
    Output,
    as_number,
    single,
)
from rlcourse.checks.lesson08 import GRADER_STATISTICS

_BIG = 200_000
_BIG_SEED = 8_0808
_LEVEL_SES = 5.0
# The reference evaluates the same statistics vectorised (GRADER_STATISTICS["midrange"] takes
# no axis on purpose, and scipy would call it once per resample).
_REFERENCE_STATISTICS = {"mean": np.mean, "median": np.median, "max": np.max,
                         "midrange": lambda x, axis=-1: (np.min(x, axis=axis) + np.max(x, axis=axis)) / 2}
assert set(_REFERENCE_STATISTICS) == set(GRADER_STATISTICS)


def _numbers(value: object, count: int, what: str) -> list[float]:
    if not isinstance(value, list) or len(value) != count:
        raise Mismatch(f"{what}: expected {count} numbers, got something else")
    return [as_number(v, what) for v in value]


# --------------------------------------------------------------------------- welch_ttest


def _welch_samples() -> list[tuple[str, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(20240801)
    out = []
    for k in range(40):
        n_a, n_b = int(rng.integers(2, 16)), int(rng.integers(2, 16))
        scale_a, scale_b = float(rng.choice([0.1, 1.0, 30.0, 500.0])), float(rng.choice([0.1, 1.0, 30.0, 500.0]))
        shift = float(rng.choice([0.0, 1.0, 100.0])) * scale_a
        a = rng.normal(shift, scale_a, n_a)
        b = rng.normal(0.0, scale_b, n_b)
        if k % 5 == 0:  # skewed, RL-like scores
            a, b = np.exp(a / (3 * scale_a)), np.exp(b / (3 * scale_b))
        out.append((f"random groups of {n_a} and {n_b} seeds", a, b))
    out += [
        ("one group constant", np.full(4, 7.0), np.array([1.0, 5.0, 2.0, 9.0, 4.0])),
        ("equal means", np.array([1.0, 2.0, 3.0]), np.array([0.0, 2.0, 4.0, 2.0])),
        ("two seeds each", np.array([10.0, 14.0]), np.array([3.0, 4.0])),
        ("large offset, small spread", 1e6 + np.array([0.1, 0.3, 0.2, 0.5]), 1e6 + np.array([0.4, 0.6, 0.9])),
        ("a huge difference", np.array([1000.0, 1001.0, 1002.0, 999.0]), np.array([0.0, 1.0, -1.0])),
        ("integer scores", np.array([200, 180, 500, 420, 310]), np.array([150, 100, 90, 400, 230, 120])),
    ]
    return out


def welch_cases() -> list[Case]:
    cases = []
    for label, a, b in _welch_samples():
        want = ref.welch_ttest(a, b)

        def check(case: Case, out: Output, want=want, label=label) -> None:
            if out.error:
                raise Mismatch(f"{label}: raised {out.error} (return a result with .statistic, .pvalue, .df)")
            t, p, df = _numbers(single(out), 3, f"{label}: .statistic, .pvalue, .df")
            if not np.isclose(t, want.statistic, rtol=1e-7, atol=1e-9):
                raise Mismatch(f"{label}: the t statistic is wrong")
            if not np.isclose(df, want.df, rtol=1e-7, atol=1e-9):
                raise Mismatch(f"{label}: the degrees of freedom are wrong (Welch–Satterthwaite)")
            if not np.isclose(p, want.pvalue, rtol=1e-6, atol=1e-10):
                raise Mismatch(f"{label}: the p-value is wrong (two-sided, t distribution)")

        cases.append(Case(label, (a, b), check))
    return cases


# --------------------------------------------------------------------------- bootstrap_ci

# (label, x, statistic name, n_resamples, confidence)
_BOOTSTRAP = [
    ("skewed scores, mean, 95%", np.array([1.0, 2.0, 3.0, 5.0, 7.0, 9.0, 14.0, 22.0, 35.0, 60.0, 90.0]),
     "mean", 10_000, 0.95),
    ("ten seeds with one outlier, mean, 90%", np.array([212.0, 187.0, 240.0, 199.0, 230.0, 205.0, 221.0, 500.0,
                                                        195.0, 218.0]), "mean", 10_000, 0.9),
    ("normal scores, mean, 80%", None, "mean", 10_000, 0.8),
    ("five seeds, mean, 95%", np.array([254.0, 289.0, 209.0, 207.0, 202.0]), "mean", 10_000, 0.95),
    ("skewed scores, median, 90%", np.array([0.0, 3.0, 4.0, 10.0, 11.0, 30.0, 31.0]), "median", 10_000, 0.9),
    ("skewed scores, a statistic without axis, 95%", np.array([3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0, 5.0, 3.0,
                                                               5.0, 8.0]), "midrange", 4_000, 0.95),
    ("two values, max, 40%", np.array([0.0, 1.0]), "max", 5_000, 0.4),
    ("constant scores", np.full(6, 4.25), "mean", 2_000, 0.95),
    ("one resample", np.array([5.0, 1.0, 7.0, 3.0]), "mean", 1, 0.95),
]


def _normal_scores() -> np.ndarray:
    return np.random.default_rng(20240802).normal(50.0, 12.0, 15)


@cache
def _reference_interval(index: int) -> tuple[np.ndarray, np.ndarray]:
    """(centre, tolerance) of the (low, high) endpoints for bootstrap case ``index``.

    A correct implementation with B resamples returns quantiles of its resampled statistics at
    the levels p = (1 − c)/2 and 1 − p, up to the binomial noise of an empirical quantile level,
    sqrt(p(1 − p)/B). The reference, with _BIG resamples (one seed), gives the endpoints at the
    levels p and p ± _LEVEL_SES such standard errors; the tolerance is how far the endpoint
    moves over that range (0 inside a jump of a discrete bootstrap distribution, the gap to the
    next value near one), plus a floor for rounding.
    """
    _, x, name, n_resamples, confidence = _BOOTSTRAP[index]
    x = _normal_scores() if x is None else x
    statistic = _REFERENCE_STATISTICS[name]
    p = (1 - confidence) / 2
    shift = 2 * _LEVEL_SES * float(np.sqrt(p * (1 - p) / n_resamples))
    levels = (confidence, max(confidence - shift, 1e-6), min(confidence + shift, 1 - 1e-6))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mid, narrow, wide = (np.array(ref.bootstrap_ci(x, statistic, n_resamples=_BIG, confidence=c, seed=_BIG_SEED))
                             for c in levels)
    tol = np.maximum(np.abs(narrow - mid), np.abs(wide - mid)) + 1e-9 * (float(np.ptp(x)) or 1.0)
    return mid, tol


def _exact_median_margin(x: np.ndarray, confidence: float) -> float:
    """Distance of the quantile levels from the jumps of the bootstrap median's exact CDF (odd n)."""
    from scipy.stats import binom

    n = x.size
    # P(median of a resample ≤ x_(j)) = P(at least (n+1)/2 of the n draws are ≤ x_(j)).
    cdf = binom.sf((n + 1) // 2 - 1, n, np.arange(1, n + 1) / n)
    levels = np.array([(1 - confidence) / 2, (1 + confidence) / 2])
    return float(np.min(np.abs(cdf[:, None] - levels[None, :])))


def bootstrap_cases() -> list[Case]:
    cases = []
    for index, (label, x, name, n_resamples, confidence) in enumerate(_BOOTSTRAP):
        x = _normal_scores() if x is None else x
        if name == "median":
            # The median's bootstrap distribution has jumps; the quantile levels must be far from them.
            assert _exact_median_margin(x, confidence) > 0.02, label
        if n_resamples == 1:  # a single resample: low == high, one of its possible means
            centre, tol = np.zeros(2), np.full(2, np.inf)
        else:
            centre, tol = _reference_interval(index)

        def check(case: Case, out: Output, centre=centre, tol=tol, label=label, n_resamples=n_resamples,
                  x=x) -> None:
            if out.error:
                raise Mismatch(f"{label}: raised {out.error}")
            values = out.returns
            if len(values) != case.repeat:
                raise Mismatch(f"{label}: no interval came back")
            for value in values:
                low, high = _numbers(value, 2, f"{label}: (low, high)")
                if low > high:
                    raise Mismatch(f"{label}: low > high")
                if n_resamples == 1:
                    if low != high or not (x.min() <= low <= x.max()):
                        raise Mismatch(f"{label}: with one resample, low and high must both be its mean")
                elif not (abs(low - centre[0]) <= tol[0] and abs(high - centre[1]) <= tol[1]):
                    raise Mismatch(f"{label}: the interval is off by more than resampling noise "
                                   "(percentile interval at the requested confidence)")
            if len(values) == 2 and values[0] != values[1]:
                raise Mismatch(f"{label}: the same seed gave two different intervals")

        # Each case is called twice with one seed: it must give one interval.
        kwargs = {"n_resamples": n_resamples, "confidence": confidence, "seed": 4242 + index}
        cases.append(Case(label, (x, name), check, kwargs=kwargs, repeat=2))
    # Reproducibility across seeds: seeds 7 and 8 must give different intervals.
    for seed in (7, 8):
        label = f"reproducibility (seed {seed})"

        def seed_check(case: Case, out: Output, label=label) -> None:
            if out.error:
                raise Mismatch(f"{label}: raised {out.error}")
            _numbers(single(out), 2, f"{label}: (low, high)")

        cases.append(Case(label, (_normal_scores(), "mean"), seed_check,
                          kwargs={"n_resamples": 2000, "confidence": 0.95, "seed": seed}))
    return cases


def bootstrap_final(cases: list[Case], outputs: list[Output]) -> None:
    if outputs[-2].returns == outputs[-1].returns:
        raise Mismatch("different seeds gave the same interval (build the generator from `seed`)")


# --------------------------------------------------------------------------- iqm


def iqm_cases() -> list[Case]:
    rng = np.random.default_rng(20240803)
    inputs: list[tuple[str, object]] = []
    for n in (1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 13, 14, 15, 20, 37, 100):
        inputs.append((f"{n} scores", np.exp(rng.normal(0.0, 1.5, n)) * 100.0))
    for runs, tasks in ((4, 3), (5, 2), (3, 7), (10, 26)):
        inputs.append((f"a ({runs}, {tasks}) score matrix", rng.gamma(0.7, 2.0, (runs, tasks))))
    inputs += [
        ("scores with ties", np.array([3.0, 1.0, 3.0, 3.0, 2.0, 8.0, 3.0, 1.0, 9.0])),
        ("negative scores", -np.abs(rng.normal(0, 50, 12))),
        ("a Python list", [5.0, 1.0, 9.0, 2.0, 7.0, 3.0]),
        ("a (runs, tasks, 1) array", rng.normal(0, 1, (6, 3, 1))),
    ]
    cases = []
    for label, scores in inputs:
        want = ref.iqm(scores)

        def check(case: Case, out: Output, want=want, label=label) -> None:
            got = as_number(single(out), f"{label}: the IQM")
            if not np.isclose(got, want, rtol=1e-9, atol=1e-12):
                raise Mismatch(f"{label}: the IQM is wrong (sort all entries, cut floor(N/4) from each end)")

        cases.append(Case(label, (scores,), check))
    return cases


# --------------------------------------------------------------------------- welch_power


def power_cases() -> list[Case]:
    rng = np.random.default_rng(20240804)
    grid = [
        (1382.0, 1341.0, 990.0, 7, 0.05), (1.0, 1.0, 1.0, 2, 0.05), (1.0, 1.0, 1.0, 3, 0.05),
        (0.5, 1.0, 1.0, 64, 0.05), (10.0, 0.0, 8.0, 5, 0.05), (10.0, 8.0, 0.0, 5, 0.1),
        (3.0, 1.0, 9.0, 30, 0.01), (50.0, 100.0, 20.0, 200, 0.05), (1e-6, 3.0, 4.0, 10, 0.05),
        (1e3, 1.0, 1.0, 4, 0.05),
    ]
    for _ in range(20):
        grid.append((float(rng.uniform(0.05, 3.0)), float(rng.uniform(0.2, 3.0)), float(rng.uniform(0.2, 3.0)),
                     int(rng.integers(2, 80)), float(rng.choice([0.01, 0.05, 0.1]))))
    cases = []
    for epsilon, std_a, std_b, n, alpha in grid:
        label = f"n={n}, alpha={alpha:g}, " + ("equal spreads" if std_a == std_b else "unequal spreads")
        want = ref.welch_power(epsilon, std_a, std_b, n, alpha)

        def check(case: Case, out: Output, want=want, label=label) -> None:
            got = as_number(single(out), f"{label}: the power")
            if not np.isclose(got, want, rtol=1e-6, atol=1e-9):
                raise Mismatch(f"{label}: the power is wrong (one-sided, noncentral t, Welch–Satterthwaite df)")

        cases.append(Case(label, (epsilon, std_a, std_b, n, alpha), check))
    return cases


# --------------------------------------------------------------------------- seeds_needed


def seeds_cases() -> list[Case]:
    grid = [
        (1382.0, 1341.0, 990.0, 0.05, 0.8), (1.0, 1.0, 1.0, 0.05, 0.8), (100.0, 1.0, 1.0, 0.05, 0.8),
        (0.5, 1.0, 1.0, 0.05, 0.8), (1.0, 1.0, 2.0, 0.01, 0.9), (22.0, 52.0, 52.0, 0.05, 0.8),
        (0.8, 0.0, 1.5, 0.05, 0.8), (2.0, 1.0, 3.0, 0.1, 0.5), (0.2, 1.0, 1.0, 0.05, 0.8),
        (5.0, 4.0, 1.0, 0.05, 0.95),
    ]
    cases = []
    for epsilon, std_a, std_b, alpha, power in grid:
        want = ref.seeds_needed(epsilon, std_a, std_b, alpha, power)
        size = "a large" if want > 50 else "a medium" if want > 5 else "a small"
        label = f"{size} number of seeds (alpha={alpha:g}, power={power:g})"

        def check(case: Case, out: Output, want=want, label=label) -> None:
            got = single(out)
            if type(got) is not int:
                raise Mismatch(f"{label}: return an int, the number of seeds per group")
            if got != want:
                raise Mismatch(f"{label}: wrong number of seeds (the smallest n >= 2 with power >= the target)")

        cases.append(Case(label, (epsilon, std_a, std_b, alpha, power), check))
    return cases


# The lesson's "Allowed tools": these compute the answers, so calling one scores the question 0.
FORBIDDEN = Forbidden(
    calls=("scipy.stats:ttest_ind", "scipy.stats:ttest_ind_from_stats", "scipy.stats:bootstrap",
           "scipy.stats:trim_mean", "scipy.stats:trimboth", "scipy.stats.mstats:ttest_ind",
           "scipy.stats.mstats:trimmed_mean"),
    rule="use numpy and, from scipy, only the distributions scipy.stats.t and scipy.stats.nct (the lesson's "
         "Allowed tools)",
)

QUESTIONS = [
    GradedQuestion("test_welch_ttest", "grader_welch_ttest", welch_cases, reference="welch_ttest",
                   withhold=("rlcourse.stats:student_ttest", "rlcourse.stats:welch_satterthwaite_df")),
    GradedQuestion("test_bootstrap_ci", "grader_bootstrap_ci", bootstrap_cases, final=bootstrap_final,
                   reference="bootstrap_ci",
                   withhold=("rlcourse.stats:bootstrap_diff_ci", "rlcourse.stats:stratified_bootstrap_ci")),
    GradedQuestion("test_iqm", "iqm", iqm_cases),
    GradedQuestion("test_welch_power", "welch_power", power_cases),
    # seeds_needed searches over welch_power: graded with a correct one (a wrong power would
    # also cost this question, or run the search into the cell timeout)
    GradedQuestion("test_seeds_needed", "seeds_needed", seeds_cases,
                   helpers=("welch_power=rlcourse.stats:welch_power",)),
]
