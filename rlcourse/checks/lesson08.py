"""Visible checks for lesson 08 (seed variance): Welch's t-test, bootstrap CIs, the IQM, power.

Each ``check_*`` function calls the student's implementation on small inputs whose answers
can be worked out by hand or computed here directly with :mod:`scipy.stats`, never with
:mod:`rlcourse.stats` (the reference the hidden tests use). On success it prints one line and
returns ``None``; on failure it raises :class:`~rlcourse.checks.CheckFailed` naming the input,
the expected and the returned values, and a hint aimed at the most likely mistake (pooled
variance, ddof=0, a one-sided p-value, a wrong trimming fraction, an off-by-one n, ...).

Bootstrap intervals are random: the checks use inputs whose bootstrap distribution is known
exactly (e.g. the mean of a resample of [0, 1] is 0, ½ or 1 with probabilities ¼, ½, ¼) and
quantile levels far from its jumps, or compare with ``scipy.stats.bootstrap`` within many
standard errors of the resampling noise, so any correct implementation passes whatever order
it draws its random numbers in.

The hidden grader calls the student's functions themselves: the sandbox sends back
``welch_ttest``'s ``.statistic``, ``.pvalue`` and ``.df``, and passes ``bootstrap_ci`` its
``statistic`` by name (autograder/lessons/08_seed_variance.py).
"""

from __future__ import annotations

import inspect
import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.stats

from rlcourse.checks import CheckFailed, call_student, passed

# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------


def _fmt(x: Any) -> str:
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0:
        return f"{float(arr):g}"
    return "[" + ", ".join(_fmt(v) for v in arr) + "]" if arr.ndim == 1 else str(arr.tolist())


def _number(value: Any, what: str, call: str, hint: str) -> float:
    """``value`` as a finite float, else a CheckFailed saying what came back."""
    if isinstance(value, (bool, np.bool_)):
        raise CheckFailed(f"{call}: {what} is {value!r}, a bool; it must be a number.\nHint: {hint}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise CheckFailed(
            f"{call}: {what} is {value!r} of type {type(value).__name__}; it must be one number.\nHint: {hint}"
        ) from None
    if not math.isfinite(number):
        raise CheckFailed(f"{call}: {what} is {number}; expected a finite number.\nHint: {hint}")
    return number


def _first_match(got: float, candidates: dict[str, float], default: str, rtol: float = 1e-6) -> str:
    """The hint of the first candidate value ``got`` equals (a recognised mistake), else ``default``."""
    for hint, value in candidates.items():
        if math.isfinite(value) and math.isclose(got, value, rel_tol=rtol, abs_tol=1e-12):
            return hint
    return default


# ---------------------------------------------------------------------------------------
# Welch's t-test
# ---------------------------------------------------------------------------------------

#: (a, b) pairs compared with scipy.stats.ttest_ind(a, b, equal_var=False). The first is worked
#: out by hand in the notebook: means 1 and 6, s_a²/n_a = 2/2 = 1, s_b²/n_b = 9/3 = 3, so
#: t = (1 − 6)/√(1 + 3) = −2.5 and ν = (1 + 3)² / (1²/1 + 3²/2) = 16/5.5 ≈ 2.909.
WELCH_CASES = {
    "hand": ([0.0, 2.0], [3.0, 6.0, 9.0]),
    "unequal sizes and spreads": ([12.0, 15.5, 9.0, 14.0, 11.5, 13.0], [8.0, 16.0, 5.0, 20.0]),
    "five seeds each": ([254.0, 289.0, 209.0, 207.0, 202.0], [324.0, 156.0, 164.0, 388.0, 420.0]),
    "a ahead of b": ([31.0, 35.0, 30.0, 38.0, 33.0, 36.0, 34.0], [28.0, 22.0, 30.0]),
    "one group constant": ([5.0, 5.0, 5.0], [1.0, 2.0, 3.0, 4.0]),
}


def _welch_mistakes(a: np.ndarray, b: np.ndarray) -> dict[str, dict[str, float]]:
    """Values a plausible wrong implementation would produce, per returned field."""
    na, nb = a.size, b.size
    diff = a.mean() - b.mean()
    ua, ub = a.var(ddof=1) / na, b.var(ddof=1) / nb
    t = diff / math.sqrt(ua + ub)
    df = (ua + ub) ** 2 / (ua**2 / (na - 1) + ub**2 / (nb - 1))
    pooled_var = ((na - 1) * a.var(ddof=1) + (nb - 1) * b.var(ddof=1)) / (na + nb - 2)
    t_pooled = diff / math.sqrt(pooled_var * (1 / na + 1 / nb))
    ua0, ub0 = a.var() / na, b.var() / nb
    t_biased = diff / math.sqrt(ua0 + ub0) if ua0 + ub0 > 0 else math.nan
    df_biased = (ua0 + ub0) ** 2 / (ua0**2 / (na - 1) + ub0**2 / (nb - 1)) if ua0 + ub0 > 0 else math.nan
    p = 2 * scipy.stats.t.sf(abs(t), df)
    return {
        "statistic": {
            "you used a pooled variance (Student's t-test). Welch's test divides by "
            "sqrt(s_a²/n_a + s_b²/n_b), each group with its own variance.": t_pooled,
            "np.var and np.std default to ddof=0 (divide by n); the sample variance s² divides "
            "by n − 1: use np.var(a, ddof=1).": t_biased,
            "your statistic has the wrong sign: t = (mean(a) − mean(b)) / standard error.": -t,
            "you divided by sqrt(s_a² + s_b²); each variance must be divided by its group's "
            "size: sqrt(s_a²/n_a + s_b²/n_b).": diff / math.sqrt(a.var(ddof=1) + b.var(ddof=1)),
        },
        "df": {
            "df = n_a + n_b − 2 is Student's; Welch's test uses the Welch–Satterthwaite ν "
            "(the formula in the notebook).": float(na + nb - 2),
            "df = min(n_a, n_b) − 1 is the conservative textbook shortcut; compute the "
            "Welch–Satterthwaite ν instead.": float(min(na, nb) - 1),
            "np.var defaults to ddof=0; ν uses the sample variances s² (ddof=1).": df_biased,
            "in ν the squared standard errors are divided by n_a − 1 and n_b − 1: "
            "(u_a + u_b)² / (u_a²/(n_a − 1) + u_b²/(n_b − 1)) with u = s²/n.": (ua + ub) ** 2
            / (ua**2 / na + ub**2 / nb),
        },
        "pvalue": {
            "that is the one-sided p-value; the test is two-sided: p = 2·P(T ≥ |t|).": p / 2,
            "that is P(T ≥ t) for the signed t (one-sided); use 2 * scipy.stats.t.sf(abs(t), df).":
                float(scipy.stats.t.sf(t, df)),
            "that is P(T ≤ |t|) = 1 − p/2; the p-value is the probability of a t at least as "
            "extreme: 2 * scipy.stats.t.sf(abs(t), df).": float(scipy.stats.t.cdf(abs(t), df)),
            "you used the normal distribution; with few seeds the t distribution with ν degrees "
            "of freedom has much heavier tails: scipy.stats.t.sf(abs(t), df).":
                float(2 * scipy.stats.norm.sf(abs(t))),
            "you used Student's df = n_a + n_b − 2 for the p-value; use Welch's ν.":
                float(2 * scipy.stats.t.sf(abs(t), na + nb - 2)),
        },
    }


def check_welch_ttest(welch_ttest: Callable) -> None:
    """Welch's test (Welch 1947): statistic, Welch–Satterthwaite df and two-sided p-value agree
    with ``scipy.stats.ttest_ind(a, b, equal_var=False)`` on five pairs, one worked by hand."""
    for name, (a_list, b_list) in WELCH_CASES.items():
        a, b = np.array(a_list), np.array(b_list)
        call = f"welch_ttest(a={_fmt(a)}, b={_fmt(b)})"
        result = call_student(welch_ttest, a.copy(), b.copy(), name="welch_ttest")
        missing = [f for f in ("statistic", "pvalue", "df") if not hasattr(result, f)]
        if missing:
            raise CheckFailed(
                f"{call} returned {result!r} of type {type(result).__name__}, which has no "
                f"{', '.join('.' + m for m in missing)}.\nHint: return "
                "TTestResult(statistic=t, pvalue=p, df=nu) (imported at the top of the notebook)."
            )
        with warnings.catch_warnings():  # scipy warns about precision for a constant group
            warnings.simplefilter("ignore", RuntimeWarning)
            want = scipy.stats.ttest_ind(a, b, equal_var=False)
        expected = {"statistic": float(want.statistic), "df": float(want.df), "pvalue": float(want.pvalue)}
        mistakes = _welch_mistakes(a, b)
        for field in ("statistic", "df", "pvalue"):
            got = _number(getattr(result, field), f".{field}", call, "return plain floats, e.g. float(t).")
            if math.isclose(got, expected[field], rel_tol=1e-7, abs_tol=1e-10):
                continue
            default = {
                "statistic": "t = (mean(a) − mean(b)) / sqrt(s_a²/n_a + s_b²/n_b) with s² = np.var(x, ddof=1).",
                "df": "ν = (u_a + u_b)² / (u_a²/(n_a − 1) + u_b²/(n_b − 1)) with u = s²/n (Welch–Satterthwaite).",
                "pvalue": "p = 2 * scipy.stats.t.sf(abs(t), df): two-sided, t distribution with ν df.",
            }[field]
            hint = _first_match(got, mistakes[field], default)
            extra = ""
            if name == "hand":
                extra = ("\nBy hand: means 1 and 6, s_a²/n_a = 2/2 = 1, s_b²/n_b = 9/3 = 3, "
                         "t = −5/√4 = −2.5, ν = 16/(1/1 + 9/2) ≈ 2.909.")
            raise CheckFailed(
                f"{call}: .{field} = {got:.8g}, expected {expected[field]:.8g} "
                f"(scipy.stats.ttest_ind(a, b, equal_var=False) gives t = {expected['statistic']:.6g}, "
                f"p = {expected['pvalue']:.6g}, df = {expected['df']:.6g}).{extra}\nHint: {hint}"
            )
        if not (np.array_equal(a, a_list) and np.array_equal(b, b_list)):
            raise CheckFailed(f"{call} changed its inputs; read a and b, don't modify them.")
    passed("welch_ttest: t, Welch–Satterthwaite df and two-sided p match scipy's ttest_ind(equal_var=False)")


# ---------------------------------------------------------------------------------------
# Bootstrap confidence intervals
# ---------------------------------------------------------------------------------------

#: Skewed per-seed scores (a long right tail, as when a few seeds take off): their percentile
#: interval is visibly asymmetric about the mean, unlike mean ± 1.96 standard errors.
SKEWED = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 12.0, 20.0, 40.0]
UNTIED = [1.0371, 2.2914, 2.9623, 4.1858, 5.4472, 6.6309, 7.8917, 12.3406, 19.7125, 40.5238]
# scipy ≥ 1.15 names the generator argument of scipy.stats.bootstrap `rng`, older ones `random_state`.
_RNG_KEYWORD = "rng" if "rng" in inspect.signature(scipy.stats.bootstrap).parameters else "random_state"


def _interval(result: Any, call: str) -> tuple[float, float]:
    if isinstance(result, np.ndarray):
        result = result.tolist()
    if not isinstance(result, (tuple, list)) or len(result) != 2:
        raise CheckFailed(
            f"{call} returned {result!r}; it must return the interval as a pair (low, high).\n"
            "Hint: return float(low), float(high)."
        )
    hint = "return float(low), float(high): two numbers, not arrays."
    low = _number(result[0], "low", call, hint)
    high = _number(result[1], "high", call, hint)
    if low > high:
        raise CheckFailed(f"{call} returned ({low:g}, {high:g}): low > high.\nHint: return (low, high) in that order.")
    return low, high


_NORMAL_HINT = (
    "you returned mean ± z·SE, a normal approximation; the percentile bootstrap uses the "
    "quantiles of the resampled statistics themselves, which follow the skew (and the jumps) of their "
    "distribution: np.quantile(thetas, [(1 - confidence) / 2, (1 + confidence) / 2])."
)


def _is_normal_interval(got: tuple[float, float], x: list[float], confidence: float) -> bool:
    """Is ``got`` the normal approximation mean ± z·SE of the mean (plug-in or ddof=1 SE)?"""
    data = np.array(x, dtype=float)
    z = float(scipy.stats.norm.ppf((1 + confidence) / 2))
    for ddof in (0, 1):
        se = data.std(ddof=ddof) / math.sqrt(data.size) if data.size > ddof else math.nan
        normal = (data.mean() - z * se, data.mean() + z * se)
        if se > 0 and np.allclose(got, normal, atol=0.15 * se):
            return True
    return False


def _bootstrap(bootstrap_ci: Callable, x: list[float], call: str, **kwargs: Any) -> tuple[float, float]:
    data = np.array(x, dtype=float)
    try:
        result = call_student(bootstrap_ci, data, name="bootstrap_ci", **kwargs)
    except TypeError as exc:
        if "axis" not in str(exc):
            raise
        raise CheckFailed(
            f"{call} raised TypeError: {exc}.\nHint: `statistic` may be any function of one 1-D sample, "
            "e.g. lambda s: float(np.median(s)), which takes no axis argument: loop over the resamples, "
            "np.array([statistic(r) for r in resamples])."
        ) from None
    if not np.array_equal(data, x):
        raise CheckFailed(f"{call} changed x; resample from it, don't modify it (no in-place sorting).")
    return _interval(result, call)


def check_bootstrap_ci(bootstrap_ci: Callable) -> None:
    """Percentile bootstrap (Efron & Tibshirani 1993): exact answers on tiny samples, the
    ``statistic`` and ``confidence`` arguments honoured, scipy's interval on skewed data,
    and the same interval for the same seed."""
    exact = [
        # (x, kwargs, expected, explanation, hint)
        ([3.0, 3.0, 3.0, 3.0], dict(seed=0), (3.0, 3.0),
         "every resample of a constant sample has mean 3",
         "resample x itself (with replacement) and apply the statistic to each resample."),
        ([0.0, 1.0], dict(confidence=0.4, seed=1), (0.5, 0.5),
         "a resample of [0, 1] has mean 0, ½ or 1 with probabilities ¼, ½, ¼, so its 30% and "
         "70% quantiles are both ½",
         "a 40% interval runs from the (1 − 0.4)/2 = 30% to the (1 + 0.4)/2 = 70% quantile of the "
         "resampled statistics. Draw with replacement: rng.integers(0, n, size=(n_resamples, n))."),
        ([0.0, 1.0], dict(confidence=0.95, seed=2), (0.0, 1.0),
         "the resampled means are 0, ½ or 1 with probabilities ¼, ½, ¼, so the 2.5% quantile is 0 "
         "and the 97.5% quantile is 1",
         "resample with replacement (each resample can repeat a value), and take the "
         "(1 − c)/2 and (1 + c)/2 quantiles of the resampled statistics."),
        ([0.0, 1.0], dict(statistic=np.max, confidence=0.4, seed=3), (1.0, 1.0),
         "the max of a resample of [0, 1] is 0 with probability ¼ and 1 with probability ¾",
         "apply the `statistic` you were given to each resample (here np.max), not always the mean."),
        ([0.0, 10.0, 20.0], dict(statistic=lambda s: float(np.median(s)), confidence=0.4, seed=4), (10.0, 10.0),
         "the median of a resample of [0, 10, 20] is 0, 10 or 20 with probabilities 7/27, 13/27, "
         "7/27, so its 30% and 70% quantiles are both 10",
         "apply `statistic` to each resample; it may be a plain function of a 1-D array that takes "
         "no axis argument (loop over the resamples)."),
    ]
    for x, kwargs, want, why, hint in exact:
        shown = ", ".join(f"{k}={'<a function>' if callable(v) else v}" for k, v in kwargs.items())
        call = f"bootstrap_ci(x={_fmt(x)}, {shown})"
        got = _bootstrap(bootstrap_ci, x, call, **kwargs)
        if not np.allclose(got, want, atol=1e-9):
            if "statistic" not in kwargs and _is_normal_interval(got, x, kwargs.get("confidence", 0.95)):
                hint = _NORMAL_HINT
            raise CheckFailed(
                f"{call} returned ({got[0]:.6g}, {got[1]:.6g}), expected ({want[0]:g}, {want[1]:g}): {why}."
                f"\nHint: {hint}"
            )

    # One resample: the interval collapses to its statistic.
    call = f"bootstrap_ci(x={_fmt(SKEWED)}, n_resamples=1, seed=5)"
    low, high = _bootstrap(bootstrap_ci, SKEWED, call, n_resamples=1, seed=5)
    if not math.isclose(low, high, abs_tol=1e-9):
        raise CheckFailed(
            f"{call} returned ({low:.6g}, {high:.6g}); with a single resample every quantile is that "
            "resample's statistic, so low == high.\nHint: draw exactly n_resamples resamples."
        )

    # Skewed data: the percentile interval of the mean, against scipy with many resamples.
    ref = scipy.stats.bootstrap(
        (np.array(SKEWED),), np.mean, n_resamples=200_000, confidence_level=0.9, method="percentile",
        **{_RNG_KEYWORD: np.random.default_rng(12345)},
    ).confidence_interval
    want = (float(ref.low), float(ref.high))
    call = f"bootstrap_ci(x={_fmt(SKEWED)}, n_resamples=10000, confidence=0.9, seed=6)"
    got = _bootstrap(bootstrap_ci, SKEWED, call, n_resamples=10_000, confidence=0.9, seed=6)
    # The endpoints' resampling noise at 10 000 resamples is about 0.05 (low) and 0.12 (high).
    if not np.allclose(got, want, atol=0.5):
        x = np.array(SKEWED)
        hint = ("take the (1 − c)/2 and (1 + c)/2 quantiles of the n_resamples resampled means, e.g. "
                "np.quantile(thetas, [(1 - confidence) / 2, (1 + confidence) / 2]).")
        if _is_normal_interval(got, SKEWED, 0.9):
            hint = _NORMAL_HINT
        elif np.allclose(got, (2 * x.mean() - want[1], 2 * x.mean() - want[0]), atol=0.5):
            hint = "you returned the 'basic' (reverse percentile) interval 2θ̂ − q; return the quantiles themselves."
        raise CheckFailed(
            f"{call} returned ({got[0]:.4g}, {got[1]:.4g}); the 90% percentile interval is about "
            f"({want[0]:.4g}, {want[1]:.4g}) (scipy.stats.bootstrap, 200 000 resamples; a correct answer "
            f"is within ±0.5).\nHint: {hint}"
        )

    # Reproducibility, on values whose resampled means almost never tie (SKEWED's lie on a grid
    # of 0.1, where two unseeded runs gave the same interval now and then, and so could two seeds).
    call = f"bootstrap_ci(x={_fmt(UNTIED)}, n_resamples=2000, seed=7)"
    first = _bootstrap(bootstrap_ci, UNTIED, call, n_resamples=2000, seed=7)
    second = _bootstrap(bootstrap_ci, UNTIED, call, n_resamples=2000, seed=7)
    other = _bootstrap(bootstrap_ci, UNTIED, call.replace("seed=7", "seed=8"), n_resamples=2000, seed=8)
    if first != second:
        raise CheckFailed(
            f"{call}, called twice, gave {first} and then {second}.\nHint: build one generator from the "
            "seed, rng = np.random.default_rng(seed), and draw every resample from it (not np.random.*), "
            "so that a seed reproduces the interval."
        )
    if first == other:
        raise CheckFailed(
            f"bootstrap_ci gave the same interval {first} for seed=7 and seed=8.\nHint: use the seed: "
            "rng = np.random.default_rng(seed)."
        )
    passed("bootstrap_ci: exact small cases, statistic and confidence honoured, percentile interval "
           "on skewed data, reproducible from seed")


# ---------------------------------------------------------------------------------------
# Interquartile mean
# ---------------------------------------------------------------------------------------


def check_iqm(iqm: Callable) -> None:
    """IQM (Agarwal et al. 2021): ⌊N/4⌋ scores cut from each end of the sorted scores, over all
    entries of a (runs, tasks) array; hand-computed values."""
    cases = [
        # (scores, expected, explanation)
        ([0, 1, 2, 4, 8, 16, 32, 64], 7.5, "N = 8: cut ⌊8/4⌋ = 2 from each end, mean(2, 4, 8, 16) = 7.5"),
        ([16, 1, 64, 4, 0, 32, 8, 2], 7.5, "the same scores unsorted: sort first, then cut 2 from each end"),
        ([0, 0, 1, 1, 2, 3, 5, 8, 13, 21], 10 / 3,
         "N = 10: cut ⌊10/4⌋ = 2 from each end, mean(1, 1, 2, 3, 5, 8) = 10/3"),
        ([0, 1, 2, 4, 8, 16, 32], 6.2, "N = 7: cut ⌊7/4⌋ = 1 from each end, mean(1, 2, 4, 8, 16) = 6.2"),
        ([3, 9, 0], 4.0, "N = 3: ⌊3/4⌋ = 0, nothing is cut: the mean, 4"),
        ([-2.5], -2.5, "a single score is its own IQM"),
        ([[1, 100], [2, 200], [3, 300], [10, 400]], 78.25,
         "a (runs, tasks) array is pooled: the 8 scores sorted are 1, 2, 3, 10, 100, 200, 300, 400; "
         "cut 2 from each end: mean(3, 10, 100, 200) = 78.25"),
    ]
    for scores, want, why in cases:
        arr = np.array(scores, dtype=float)
        call = f"iqm({_fmt(arr) if arr.ndim == 1 else arr.tolist()})"
        got_raw = call_student(iqm, arr.copy(), name="iqm")
        if isinstance(got_raw, np.ndarray) and got_raw.ndim > 0:
            raise CheckFailed(
                f"{call} returned an array of shape {got_raw.shape}; the IQM is one number over all "
                "entries.\nHint: flatten first (np.ravel) so that runs and tasks are pooled, as rliable does."
            )
        got = _number(got_raw, "the IQM", call, "return float(...) of the mean of the middle scores.")
        if math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-12):
            continue
        flat = np.sort(arr.ravel())
        n = flat.size
        mistakes = {
            "you returned the plain mean; the IQM first cuts the lowest and highest quarter.": flat.mean(),
            "you returned the median; the IQM averages the middle half of the scores.": float(np.median(flat)),
            "did you sort? Cut the ⌊N/4⌋ smallest and ⌊N/4⌋ largest scores of the *sorted* scores.":
                float(arr.ravel()[n // 4: n - n // 4].mean()) if n > 2 * (n // 4) else math.nan,
            "you cut 12.5% from each end (25% in total); the IQM cuts 25% from *each* end.":
                float(flat[n // 8: n - n // 8].mean()),
            "you rounded N/4 up or to nearest; cut ⌊N/4⌋ = int(0.25 * N) (scipy.stats.trim_mean's rule).":
                float(flat[math.ceil(n / 4): n - math.ceil(n / 4)].mean()) if n > 2 * math.ceil(n / 4) else math.nan,
            "you kept the scores between np.percentile(x, 25) and np.percentile(x, 75); cut ⌊N/4⌋ "
            "scores from each end of the sorted scores instead (as rliable does).": float(
                flat[(flat >= np.percentile(flat, 25)) & (flat <= np.percentile(flat, 75))].mean()
            ),
        }
        if arr.ndim == 2:
            cols = np.sort(arr, axis=0)
            k = cols.shape[0] // 4
            per_task = {"you took the IQM of each task (column) and averaged; pool all entries first.": float(
                cols[k: cols.shape[0] - k].mean(axis=0).mean()
            )}
            mistakes = per_task | mistakes
        hint = _first_match(got, mistakes, "sort all entries, cut ⌊N/4⌋ from each end, average the rest.")
        raise CheckFailed(f"{call} returned {got:.6g}, expected {want:.6g}: {why}.\nHint: {hint}")
    passed("iqm: ⌊N/4⌋ cut from each end of the sorted scores, all entries pooled")


# ---------------------------------------------------------------------------------------
# Power analysis (Colas, Sigaud & Oudeyer 2018)
# ---------------------------------------------------------------------------------------


def _terms(epsilon: float, std_a: float, std_b: float, n: int, alpha: float) -> tuple[float, float, float]:
    va, vb = std_a**2, std_b**2
    nu = (n - 1) * (va + vb) ** 2 / (va**2 + vb**2)
    delta = epsilon / math.sqrt((va + vb) / n)
    return nu, delta, float(scipy.stats.t.ppf(1 - alpha, nu))


def _power(epsilon: float, std_a: float, std_b: float, n: int, alpha: float = 0.05) -> float:
    """Power of the one-sided Welch test, noncentral t with the Welch–Satterthwaite df (scipy)."""
    nu, delta, t_crit = _terms(epsilon, std_a, std_b, n, alpha)
    return float(scipy.stats.nct.sf(t_crit, nu, delta))


#: (epsilon, std_a, std_b, n, alpha): Colas et al.'s Example 2 (σ = 1341 and 990, ε = 1382) and
#: cases with equal spreads, one exact group, a strict α.
POWER_CASES = [
    (1382.0, 1341.0, 990.0, 5, 0.05),
    (1382.0, 1341.0, 990.0, 10, 0.05),
    (1.0, 1.0, 1.0, 14, 0.05),
    (30.0, 50.0, 0.0, 8, 0.05),
    (20.0, 10.0, 40.0, 6, 0.01),
]


def check_welch_power(welch_power: Callable) -> None:
    """Power 1 − β of the one-sided Welch test: Colas et al.'s Example 2, equal spreads, one
    exact group; → α for a vanishing effect and → 1 for a huge one."""
    for epsilon, std_a, std_b, n, alpha in POWER_CASES:
        call = f"welch_power(epsilon={epsilon:g}, std_a={std_a:g}, std_b={std_b:g}, n={n}, alpha={alpha:g})"
        got = _number(call_student(welch_power, epsilon, std_a, std_b, n, alpha, name="welch_power"),
                      "the power", call, "return float(power).")
        want = _power(epsilon, std_a, std_b, n, alpha)
        if math.isclose(got, want, rel_tol=1e-6, abs_tol=1e-9):
            continue
        nu, delta, t_crit = _terms(epsilon, std_a, std_b, n, alpha)
        va, vb = std_a**2, std_b**2
        mistakes = {
            "that is Colas et al.'s shifted central t, F(t* − δ); this lesson's contract uses the "
            "noncentral t: scipy.stats.nct.sf(t_crit, nu, delta).": float(scipy.stats.t.sf(t_crit - delta, nu)),
            "you used the two-sided critical value t_{1−α/2}; power analysis here is for the one-sided "
            "test: t* = scipy.stats.t.ppf(1 - alpha, nu).": float(
                scipy.stats.nct.sf(scipy.stats.t.ppf(1 - alpha / 2, nu), nu, delta)),
            "you returned β, the probability of missing the effect; power is 1 − β.": 1 - want,
            "δ = ε / sqrt((σ_a² + σ_b²)/n): divide the variances by n (the standard error of the "
            "difference of two means of n seeds).": float(
                scipy.stats.nct.sf(t_crit, nu, epsilon / math.sqrt(va + vb))),
            "ν uses variances: (n − 1)(σ_a² + σ_b²)² / (σ_a⁴ + σ_b⁴), not standard deviations.": float(
                scipy.stats.nct.sf(t_crit, (n - 1) * (std_a + std_b) ** 2 / (std_a**2 + std_b**2), delta))
            if std_a + std_b > 0 else math.nan,
            "df = 2n − 2 is Student's; with unequal spreads use the Welch–Satterthwaite ν.": float(
                scipy.stats.nct.sf(scipy.stats.t.ppf(1 - alpha, 2 * n - 2), 2 * n - 2, delta)),
            "you used the normal distribution; use the (noncentral) t with ν degrees of freedom.": float(
                scipy.stats.norm.sf(scipy.stats.norm.ppf(1 - alpha) - delta)),
        }
        default = "power = scipy.stats.nct.sf(t*, ν, δ) with ν, δ, t* as in the notebook."
        hint = _first_match(got, mistakes, default)
        raise CheckFailed(
            f"{call} returned {got:.6g}, expected {want:.6g} (ν = {nu:.4g}, δ = {delta:.4g}, "
            f"t* = {t_crit:.4g}).\nHint: {hint}"
        )
    tiny = _number(call_student(welch_power, 1e-9, 2.0, 3.0, 10, 0.05, name="welch_power"), "the power",
                   "welch_power(1e-9, 2, 3, 10)", "return float(power).")
    if not math.isclose(tiny, 0.05, abs_tol=1e-6):
        raise CheckFailed(
            f"welch_power(epsilon=1e-9, std_a=2, std_b=3, n=10, alpha=0.05) returned {tiny:.6g}; with no "
            "real difference the test rejects only by chance, at rate α, so the power must be 0.05.\n"
            "Hint: the critical value is the (1 − α) quantile of the central t: scipy.stats.t.ppf(1 - alpha, nu)."
        )
    huge = _number(call_student(welch_power, 100.0, 2.0, 3.0, 10, 0.05, name="welch_power"), "the power",
                   "welch_power(100, 2, 3, 10)", "return float(power).")
    if not huge > 0.999999:
        raise CheckFailed(
            f"welch_power(epsilon=100, std_a=2, std_b=3, n=10, alpha=0.05) returned {huge:.6g}; an "
            "effect of 100 against spreads of 2 and 3 is detected almost surely (power ≈ 1).\n"
            "Hint: power = P(T > t*) for T noncentral t with noncentrality δ: scipy.stats.nct.sf."
        )
    passed("welch_power: noncentral t with Welch–Satterthwaite df, one-sided; Colas et al.'s Example 2")


#: (epsilon, std_a, std_b, alpha, power): Colas et al.'s Example 2, Cohen's d = 1, a huge effect,
#: a strict test, unequal spreads.
SEEDS_CASES = [
    (1382.0, 1341.0, 990.0, 0.05, 0.8),
    (1.0, 1.0, 1.0, 0.05, 0.8),
    (50.0, 1.0, 2.0, 0.05, 0.8),
    (1.0, 1.0, 1.0, 0.01, 0.9),
    (25.0, 92.0, 50.0, 0.05, 0.8),
]


def check_seeds_needed(seeds_needed: Callable) -> None:
    """Smallest n ≥ 2 with power ≥ the target: Colas et al.'s Example 2 (10 seeds), d = 1 (14),
    a huge effect (2), a strict test, a small effect."""
    for epsilon, std_a, std_b, alpha, power in SEEDS_CASES:
        call = (f"seeds_needed(epsilon={epsilon:g}, std_a={std_a:g}, std_b={std_b:g}, alpha={alpha:g}, "
                f"power={power:g})")
        got = call_student(seeds_needed, epsilon, std_a, std_b, alpha, power, name="seeds_needed")
        if isinstance(got, (bool, np.bool_)) or not isinstance(got, (int, np.integer)):
            raise CheckFailed(
                f"{call} returned {got!r} of type {type(got).__name__}; it must return a number of seeds, "
                "an int.\nHint: return int(n)."
            )
        want = 2
        while _power(epsilon, std_a, std_b, want, alpha) < power:
            want += 1
        if got == want:
            continue
        p = {n: _power(epsilon, std_a, std_b, n, alpha) for n in {want - 1, want, int(got)} if n >= 2}
        shown = ", ".join(f"n={n}: {v:.4f}" for n, v in sorted(p.items()))
        two_sided = 2
        while _power(epsilon, std_a, std_b, two_sided, alpha / 2) < power:
            two_sided += 1
        hints = []
        if got == two_sided:
            hints.append("you used α/2 (a two-sided level); the power analysis is for the one-sided test "
                         "at level alpha.")
        if got == want - 1:
            hints.append(f"off by one: with n = {got} the power is still below {power:g}. Return the first n "
                         "whose power reaches the target, not the last one below it.")
        elif got == want + 1:
            hints.append(f"off by one: n = {want} already reaches power {power:g}. Stop at the first n with "
                         "welch_power(...) >= power (>=, and return that n, not n + 1).")
        if not hints:
            hints.append(
                "too few seeds: the answer is the smallest n ≥ 2 whose power is at least `power`." if got < want
                else "too many seeds: start the search at n = 2 and stop at the first n that reaches `power`; "
                "if your welch_power passed its check, call it with this alpha (not α/2).")
        hint = " Or: ".join(hints)
        raise CheckFailed(
            f"{call} returned {got}, expected {want} (power {shown}).\nHint: {hint}"
        )
    passed("seeds_needed: the smallest n with power ≥ target (Colas et al.'s Example 2 needs 10 seeds)")


__all__ = [
    "POWER_CASES",
    "SEEDS_CASES",
    "SKEWED",
    "WELCH_CASES",
    "check_bootstrap_ci",
    "check_iqm",
    "check_seeds_needed",
    "check_welch_power",
    "check_welch_ttest",
]
