"""Hidden grading of lesson 08.

The inputs are drawn from the generator each ``cases`` function is given (the course
secret's), so reading this file gives their kinds, not their values. Every expected value
comes from rlcourse.stats, computed here in the grader; the sandbox only returns the
student's outputs on these inputs. Two functions return or take what cannot cross the
sandbox as data, and the sandbox translates: ``welch_ttest`` returns a result object, of which
only ``.statistic``, ``.pvalue`` and ``.df`` come back (``Case.attributes``), and
``bootstrap_ci`` gets its ``statistic`` by name (``spec.Statistic``: mean, median, max or a
midrange without an ``axis`` argument, which must be applied to one resample at a time).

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

import numpy as np

import rlcourse.stats as ref
from autograder.harness import STATISTICS
from autograder.spec import (
    Case,
    Forbidden,
    GradedQuestion,
    Mismatch,
    Output,
    Statistic,
    as_number,
    single,
)
from rlcourse.checks import lesson08 as checks

_BIG = 200_000
_LEVEL_SES = 5.0
# The reference evaluates the same statistics vectorised (the sandbox's "midrange" takes no
# axis on purpose, and scipy would call it once per resample).
_REFERENCE_STATISTICS = {"mean": np.mean, "median": np.median, "max": np.max,
                         "midrange": lambda x, axis=-1: (np.min(x, axis=axis) + np.max(x, axis=axis)) / 2}
assert set(_REFERENCE_STATISTICS) == set(STATISTICS)


def _numbers(value: object, count: int, what: str) -> list[float]:
    if not isinstance(value, list) or len(value) != count:
        raise Mismatch(f"{what}: expected {count} numbers, got something else")
    return [as_number(v, what) for v in value]


# --------------------------------------------------------------------------- welch_ttest


def _welch_samples(rng: np.random.Generator) -> list[tuple[str, np.ndarray, np.ndarray]]:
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
    # Edge cases, each with random values that keep its property.
    n_a, n_b = int(rng.integers(2, 8)), int(rng.integers(2, 8))
    out.append(("one group constant", np.full(n_a, float(rng.integers(-20, 20))), rng.normal(4.0, 3.0, n_b)))
    centre, d, e, f = (float(v) for v in rng.integers(1, 20, size=4))  # integers: the means are exactly equal
    out.append(("equal means", centre + np.array([-d, 0.0, d]), centre + np.array([-e, e, -f, f])))
    out.append(("two seeds each", rng.normal(12.0, 3.0, 2), rng.normal(3.0, 1.0, 2)))
    offset = float(rng.choice([1e6, -1e6, 3e7]))
    out.append(("large offset, small spread", offset + rng.uniform(0.0, 1.0, int(rng.integers(3, 7))),
                offset + rng.uniform(0.0, 1.0, int(rng.integers(3, 7)))))
    out.append(("a huge difference", 1000.0 + rng.normal(0.0, 1.5, int(rng.integers(3, 7))),
                rng.normal(0.0, 1.5, int(rng.integers(3, 7)))))
    # distinct integers, so that neither group is constant
    out.append(("integer scores", rng.choice(np.arange(50, 500), int(rng.integers(3, 9)), replace=False),
                rng.choice(np.arange(50, 500), int(rng.integers(3, 9)), replace=False)))
    return out


def welch_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for label, a, b in _welch_samples(rng):
        want = ref.welch_ttest(a, b)

        def check(case: Case, out: Output, want=want, label=label) -> None:
            if out.error:
                raise Mismatch(f"{label}: raised {out.error} (return a result with .statistic, .pvalue, .df)")
            t, p, df = _numbers(out.attributes, 3, f"{label}: .statistic, .pvalue, .df")
            if not np.isclose(t, want.statistic, rtol=1e-7, atol=1e-9):
                raise Mismatch(f"{label}: the t statistic is wrong")
            if not np.isclose(df, want.df, rtol=1e-7, atol=1e-9):
                raise Mismatch(f"{label}: the degrees of freedom are wrong (Welch–Satterthwaite)")
            if not np.isclose(p, want.pvalue, rtol=1e-6, atol=1e-10):
                raise Mismatch(f"{label}: the p-value is wrong (two-sided, t distribution)")

        cases.append(Case(label, (a, b), check, attributes=("statistic", "pvalue", "df")))
    return cases


# --------------------------------------------------------------------------- bootstrap_ci

def _median_confidence(rng: np.random.Generator, n: int) -> float:
    """A random confidence whose quantile levels keep clear of the jumps of the bootstrap
    median's distribution (n odd, distinct values)."""
    while True:
        confidence = float(rng.uniform(0.6, 0.98))
        if _exact_median_margin(n, confidence) > 0.02:
            return confidence


def _bootstrap_inputs(rng: np.random.Generator) -> list[tuple[str, np.ndarray, str, int | None, float | None]]:
    """(label, x, statistic name, n_resamples, confidence) of the interval cases; None: left to
    bootstrap_ci's defaults (10 000 resamples, 95%)."""

    def confidence() -> float:
        return float(rng.uniform(0.6, 0.98))

    def resamples() -> int:
        return int(rng.integers(4000, 10_001))

    outlier = rng.normal(200.0, 20.0, int(rng.integers(8, 14)))
    outlier[rng.integers(outlier.size)] += float(rng.uniform(200.0, 400.0))
    n_median = int(rng.choice([7, 9, 11, 13]))
    return [
        ("skewed scores, mean", np.exp(rng.normal(0.0, 1.2, int(rng.integers(8, 16)))) * float(rng.uniform(1, 50)),
         "mean", resamples(), confidence()),
        ("seeds with one outlier, mean", outlier, "mean", resamples(), confidence()),
        ("normal scores, mean", rng.normal(float(rng.uniform(-100, 100)), float(rng.uniform(1, 20)),
                                           int(rng.integers(10, 25))), "mean", resamples(), confidence()),
        ("five seeds, mean", np.round(rng.normal(250.0, 35.0, 5)), "mean", resamples(), confidence()),
        ("skewed scores, median", np.exp(rng.normal(0.0, 1.5, n_median)) * 10.0, "median", resamples(),
         _median_confidence(rng, n_median)),
        # small integers: ties, and a discrete bootstrap distribution
        ("scores with ties, a statistic without axis", rng.integers(0, 10, int(rng.integers(8, 16))).astype(float),
         "midrange", int(rng.integers(3000, 5001)), confidence()),
        # P(max of a resample = the smaller value) = 1/4, far from the lower level 0.3: low = high
        ("two values, max, 40%", np.sort(rng.normal(0.0, 10.0, 2)), "max", 5_000, 0.4),
        ("constant scores", np.full(int(rng.integers(2, 10)), round(float(rng.normal(0.0, 10.0)), 2)), "mean",
         2_000, confidence()),
        ("one resample", rng.normal(0.0, 5.0, int(rng.integers(3, 9))), "mean", 1, confidence()),
        ("default n_resamples and confidence", rng.normal(float(rng.uniform(0, 100)), 10.0,
                                                          int(rng.integers(8, 16))), "mean", None, None),
    ]


def _reference_interval(x: np.ndarray, name: str, n_resamples: int, confidence: float,
                        seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(centre, tolerance) of the (low, high) endpoints of a bootstrap case.

    A correct implementation with B resamples returns quantiles of its resampled statistics at
    the levels p = (1 − c)/2 and 1 − p, up to the binomial noise of an empirical quantile level,
    sqrt(p(1 − p)/B). The reference, with _BIG resamples (one seed), gives the endpoints at the
    levels p and p ± _LEVEL_SES such standard errors; the tolerance is how far the endpoint
    moves over that range (0 inside a jump of a discrete bootstrap distribution, the gap to the
    next value near one), plus a floor for rounding.
    """
    statistic = _REFERENCE_STATISTICS[name]
    p = (1 - confidence) / 2
    shift = 2 * _LEVEL_SES * float(np.sqrt(p * (1 - p) / n_resamples))
    levels = (confidence, max(confidence - shift, 1e-6), min(confidence + shift, 1 - 1e-6))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mid, narrow, wide = (np.array(ref.bootstrap_ci(x, statistic, n_resamples=_BIG, confidence=c, seed=seed))
                             for c in levels)
    tol = np.maximum(np.abs(narrow - mid), np.abs(wide - mid)) + 1e-9 * (float(np.ptp(x)) or 1.0)
    return mid, tol


def _exact_median_margin(n: int, confidence: float) -> float:
    """Distance of the quantile levels from the jumps of the bootstrap median's exact CDF (odd n,
    distinct values)."""
    from scipy.stats import binom

    # P(median of a resample ≤ x_(j)) = P(at least (n+1)/2 of the n draws are ≤ x_(j)).
    cdf = binom.sf((n + 1) // 2 - 1, n, np.arange(1, n + 1) / n)
    levels = np.array([(1 - confidence) / 2, (1 + confidence) / 2])
    return float(np.min(np.abs(cdf[:, None] - levels[None, :])))


def bootstrap_cases(rng: np.random.Generator) -> list[Case]:
    reference_seed = int(rng.integers(2**31))
    cases = []
    for label, x, name, n_resamples, confidence in _bootstrap_inputs(rng):
        settings = {} if n_resamples is None else {"n_resamples": n_resamples, "confidence": confidence}
        n_resamples, confidence = n_resamples or 10_000, confidence or 0.95
        if name == "median":
            # The median's bootstrap distribution has jumps; the quantile levels must be far from them.
            assert x.size % 2 and np.unique(x).size == x.size and _exact_median_margin(x.size, confidence) > 0.02
        if n_resamples == 1:  # a single resample: low == high, one of its possible means
            centre, tol = np.zeros(2), np.full(2, np.inf)
        else:
            centre, tol = _reference_interval(x, name, n_resamples, confidence, reference_seed)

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
        kwargs = {**settings, "seed": int(rng.integers(2**31))}
        cases.append(Case(label, (x, Statistic(name)), check, kwargs=kwargs, repeat=2))
    # Reproducibility across seeds: two neighbouring seeds must give different intervals.
    scores, seed = rng.normal(50.0, 12.0, 15), int(rng.integers(2**31))
    for label, s in (("reproducibility (one seed)", seed), ("reproducibility (the next seed)", seed + 1)):

        def seed_check(case: Case, out: Output, label=label) -> None:
            if out.error:
                raise Mismatch(f"{label}: raised {out.error}")
            _numbers(single(out), 2, f"{label}: (low, high)")

        cases.append(Case(label, (scores, Statistic("mean")), seed_check,
                          kwargs={"n_resamples": 2000, "confidence": 0.95, "seed": s}))
    return cases


def bootstrap_final(cases: list[Case], outputs: list[Output]) -> None:
    if outputs[-2].returns == outputs[-1].returns:
        raise Mismatch("different seeds gave the same interval (build the generator from `seed`)")


# --------------------------------------------------------------------------- iqm


def iqm_cases(rng: np.random.Generator) -> list[Case]:
    inputs: list[tuple[str, object]] = []
    # every size up to 11 (each remainder of N mod 4, several times), then larger random ones
    for n in [*range(1, 12), *sorted(int(v) for v in rng.integers(12, 120, size=6))]:
        inputs.append((f"{n} scores", np.exp(rng.normal(0.0, 1.5, n)) * 100.0))
    for _ in range(4):
        runs, tasks = int(rng.integers(2, 11)), int(rng.integers(2, 27))
        inputs.append((f"a ({runs}, {tasks}) score matrix", rng.gamma(0.7, 2.0, (runs, tasks))))
    inputs += [
        ("scores with ties", rng.integers(0, 5, int(rng.integers(8, 20))).astype(float)),
        ("negative scores", -np.abs(rng.normal(0, 50, int(rng.integers(5, 20))))),
        ("a Python list", [float(v) for v in np.round(rng.normal(5.0, 3.0, int(rng.integers(4, 12))), 1)]),
        ("a (runs, tasks, 1) array", rng.normal(0, 1, (int(rng.integers(2, 9)), int(rng.integers(2, 6)), 1))),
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


def power_cases(rng: np.random.Generator) -> list[Case]:
    # Hand-picked limits: Colas et al.'s Example 2, the fewest seeds, one group without noise,
    # a vanishing and a huge effect. Then random settings.
    grid = [
        (1382.0, 1341.0, 990.0, 7, 0.05), (1.0, 1.0, 1.0, 2, 0.05), (1.0, 1.0, 1.0, 3, 0.05),
        (10.0, 0.0, 8.0, 5, 0.05), (10.0, 8.0, 0.0, 5, 0.1), (1e-6, 3.0, 4.0, 10, 0.05), (1e3, 1.0, 1.0, 4, 0.05),
    ]
    for k in range(23):
        scale = float(10 ** rng.uniform(-1.0, 3.0))  # scores of any magnitude
        grid.append((scale * float(rng.uniform(0.05, 3.0)), scale * float(rng.uniform(0.2, 3.0)),
                     scale * float(rng.uniform(0.2, 3.0)), int(rng.integers(2, 80 if k % 4 else 300)),
                     float(rng.choice([0.01, 0.05, 0.1]))))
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


def _seeds_setting(rng: np.random.Generator, effect_low: float, effect_high: float) -> tuple[float, ...]:
    """(epsilon, std_a, std_b, alpha, power): scores of any magnitude, an effect ε of effect_low to
    effect_high pooled standard deviations."""
    scale = float(10 ** rng.uniform(-1.0, 3.0))
    std_a, std_b = scale * float(rng.uniform(0.2, 3.0)), scale * float(rng.uniform(0.2, 3.0))
    effect = float(np.exp(rng.uniform(np.log(effect_low), np.log(effect_high))))
    return (effect * float(np.sqrt((std_a**2 + std_b**2) / 2)), std_a, std_b, float(rng.choice([0.01, 0.05, 0.1])),
            float(rng.choice([0.5, 0.8, 0.9, 0.95])))


def seeds_cases(rng: np.random.Generator) -> list[Case]:
    # Hand-picked: Colas et al.'s Example 2 (10 seeds), a huge effect (2), one group without noise.
    grid = [(1382.0, 1341.0, 990.0, 0.05, 0.8), (100.0, 1.0, 1.0, 0.05, 0.8), (0.8, 0.0, 1.5, 0.05, 0.8)]
    grid += [_seeds_setting(rng, 0.25, 3.0) for _ in range(9)]
    # A typical mistake is the shifted central t (Colas et al.'s approximation) for the power; it
    # needs the same number of seeds in most settings, so one setting where it does not is added.
    while True:
        setting = _seeds_setting(rng, 0.8, 3.0)
        if ref.seeds_needed(*setting) != ref.seeds_needed(*setting, method="shifted-t"):
            grid.insert(int(rng.integers(3, len(grid) + 1)), setting)
            break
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
    GradedQuestion("test_welch_ttest", "welch_ttest", welch_cases,
                   withhold=("rlcourse.stats:student_ttest", "rlcourse.stats:welch_satterthwaite_df"),
                   visible=checks.check_welch_ttest),
    GradedQuestion("test_bootstrap_ci", "bootstrap_ci", bootstrap_cases, final=bootstrap_final,
                   withhold=("rlcourse.stats:bootstrap_diff_ci", "rlcourse.stats:stratified_bootstrap_ci"),
                   visible=checks.check_bootstrap_ci),
    GradedQuestion("test_iqm", "iqm", iqm_cases, visible=checks.check_iqm),
    GradedQuestion("test_welch_power", "welch_power", power_cases, visible=checks.check_welch_power),
    # seeds_needed searches over welch_power: graded with a correct one (a wrong power would
    # also cost this question, or run the search into the cell timeout)
    GradedQuestion("test_seeds_needed", "seeds_needed", seeds_cases,
                   helpers=("welch_power=rlcourse.stats:welch_power",), visible=checks.check_seeds_needed),
]
