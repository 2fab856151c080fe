"""Statistics for comparing RL algorithms: a thin, validated layer over :mod:`scipy.stats`.

Deep-RL results are a handful of noisy numbers per algorithm (one score per random seed). scipy does the
numerical work; this module adds input checking (one ``ValueError`` for unusable input, saying what is needed
and how to fix it), the RL conventions, and docstrings that say which formula is used. Bootstrap functions take
``seed`` (an int, a ``numpy.random.Generator`` or None) and are reproducible for a fixed int seed.

Two-sample tests on per-seed scores (Welch 1947; Henderson et al. 2018): :func:`welch_ttest`,
:func:`student_ttest`, :func:`ks_test`. Bootstrap confidence intervals (Efron & Tibshirani 1993):
:func:`bootstrap_ci`, :func:`bootstrap_diff_ci`, :func:`stratified_bootstrap_ci`. Power analysis (Colas,
Sigaud & Oudeyer 2018): :func:`welch_power`, :func:`seeds_needed`, :func:`welch_satterthwaite_df`. Aggregates
over runs and tasks (Agarwal et al. 2021, the rliable library): :func:`iqm`, :func:`probability_of_improvement`,
:func:`performance_profile`.

References
----------
- B. L. Welch (1947). The generalization of "Student's" problem when several different
  population variances are involved. Biometrika 34, 28–35.
- F. E. Satterthwaite (1946). An approximate distribution of estimates of variance
  components. Biometrics Bulletin 2, 110–114.
- B. Efron (1987). Better bootstrap confidence intervals. JASA 82, 171–185 (BCa).
- B. Efron & R. J. Tibshirani (1993). An Introduction to the Bootstrap. Chapman & Hall.
- P. Henderson, R. Islam, P. Bachman, J. Pineau, D. Precup, D. Meger (2018). Deep
  reinforcement learning that matters. AAAI.
- C. Colas, O. Sigaud, P.-Y. Oudeyer (2018). How many random seeds? Statistical power
  analysis in deep reinforcement learning experiments. arXiv:1806.08295.
- R. Agarwal, M. Schwarzer, P. S. Castro, A. Courville, M. G. Bellemare (2021). Deep
  reinforcement learning at the edge of the statistical precipice. NeurIPS.
- E. D. Dolan & J. J. Moré (2002). Benchmarking optimization software with performance
  profiles. Mathematical Programming 91, 201–213.
"""

from __future__ import annotations

import inspect
import math
import numbers
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.stats

__all__ = [
    "KSTestResult", "PerformanceProfile", "TTestResult", "bootstrap_ci", "bootstrap_diff_ci", "iqm", "ks_test",
    "performance_profile", "probability_of_improvement", "seeds_needed", "stratified_bootstrap_ci",
    "student_ttest", "welch_power", "welch_satterthwaite_df", "welch_ttest",
]

Alternative = Literal["two-sided", "less", "greater"]
BootstrapMethod = Literal["percentile", "basic", "BCa"]
PowerMethod = Literal["nct", "shifted-t"]
Seed = int | np.random.Generator | None

_ALTERNATIVES = ("two-sided", "less", "greater")
_BOOTSTRAP_METHODS = {"percentile": "percentile", "basic": "basic", "bca": "BCa"}  # lower case → scipy's name
# Elements per vectorised statistic call in the stratified bootstrap (bounds memory).
_STRATIFIED_BATCH_ELEMENTS = 2**21
# scipy ≥ 1.15 names the generator argument `rng`; older releases call it `random_state`.
_RNG_KEYWORD = "rng" if "rng" in inspect.signature(scipy.stats.bootstrap).parameters else "random_state"


# --- Result types ------------------------------------------------------------------------
@dataclass(frozen=True)
class _TestResult:
    """A test's ``statistic`` and ``pvalue`` (for the requested alternative); unpacks like scipy's results."""

    statistic: float
    pvalue: float

    def __iter__(self) -> Iterator[float]:
        return iter((self.statistic, self.pvalue))


@dataclass(frozen=True)
class TTestResult(_TestResult):
    """Result of a two-sample t-test, ``t, p = welch_ttest(a, b)``: ``statistic`` t = (mean(a) − mean(b)) / SE;
    ``df`` the degrees of freedom (Welch–Satterthwaite for Welch's test, n_a + n_b − 2 for Student's)."""

    df: float


@dataclass(frozen=True)
class KSTestResult(_TestResult):
    """Result of a two-sample Kolmogorov–Smirnov test, ``d, p = ks_test(a, b)``: ``statistic`` D in [0, 1]."""


@dataclass(frozen=True)
class PerformanceProfile:
    """A performance profile at thresholds ``taus`` (T,): ``fraction`` (T,) of runs (or run–task pairs) with
    score > τ, and its pointwise bootstrap band ``low``, ``high`` (T,), or None when no band was asked for."""

    taus: np.ndarray
    fraction: np.ndarray
    low: np.ndarray | None = None
    high: np.ndarray | None = None


# --- Validation helpers: each raises one ValueError saying what is needed and how to fix it ---
def _finite_floats(x: Any, name: str) -> np.ndarray:
    """``x`` as a float array of finite real numbers."""
    try:
        arr = np.asarray(x)
    except Exception as exc:  # ragged lists and the like
        raise ValueError(f"`{name}` must be an array of numbers; could not convert it ({exc})") from None
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"`{name}` must hold real numbers, got dtype {arr.dtype}; convert it, "
                         f"e.g. np.asarray({name}, dtype=float), after removing missing entries")
    bad = ~np.isfinite(arr)
    if bad.any():
        where = np.argwhere(bad)[:5].tolist()
        raise ValueError(f"`{name}` contains {int(bad.sum())} NaN/inf value(s) (first at index {where}); "
                         f"drop or repair those runs first, e.g. {name} = {name}[np.isfinite({name})]")
    return arr.astype(float, copy=False)


def _samples(x: Any, name: str) -> np.ndarray:
    """One group of per-seed scores → 1-D float array with ≥ 2 finite values."""
    arr = _finite_floats(x, name)
    if arr.ndim != 1:
        raise ValueError(f"`{name}` must be 1-D (one score per seed, e.g. its final return), got shape {arr.shape}; "
                         "reduce the other axes first, or for a (runs, tasks) matrix use the stratified functions")
    if arr.size < 2:
        raise ValueError(f"`{name}` needs at least 2 values (one per seed) to estimate its spread, got {arr.size}; "
                         "run more seeds")
    return arr


def _score_matrix(x: Any, name: str, min_runs: int) -> np.ndarray:
    """A (runs, tasks) score matrix with ≥ ``min_runs`` runs; a 1-D input is one task, shape (runs, 1)."""
    arr = _finite_floats(x, name)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] == 0:
        raise ValueError(f"`{name}` must have shape (runs, tasks) (or (runs,) for one task), got shape {arr.shape}; "
                         "put runs (seeds) on axis 0 and tasks on axis 1")
    if arr.shape[0] < min_runs:
        raise ValueError(f"`{name}` needs at least {min_runs} {'run' if min_runs == 1 else 'runs'} per task on axis 0, "
                         f"got shape {arr.shape}; run more seeds (check that runs are on axis 0, tasks on axis 1)")
    return arr


def _finite_real(value: Any) -> bool:
    """Whether ``value`` is a finite real number; bools are refused (True would pass as 1)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _open_unit(value: Any, name: str, meaning: str) -> float:
    if not (_finite_real(value) and 0.0 < value < 1.0):
        raise ValueError(f"`{name}` must be a number strictly between 0 and 1 ({meaning}), got {value!r}")
    return float(value)


def _positive_int(value: Any, name: str, minimum: int, hint: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < minimum:
        raise ValueError(f"`{name}` must be an integer ≥ {minimum}, got {value!r}; {hint}")
    return int(value)


def _check_alternative(alternative: Any) -> str:
    # Needed: scipy's ks_2samp reads only the first letter, so it would accept e.g. "two_sided" or "gt".
    if alternative not in _ALTERNATIVES:
        raise ValueError(f"`alternative` must be one of {', '.join(map(repr, _ALTERNATIVES))}, got {alternative!r}; "
                         "'greater' tests mean(a) > mean(b)")
    return alternative


def _check_statistic(statistic: Any, data: np.ndarray, what: str) -> None:
    if not callable(statistic):
        raise ValueError(f"`statistic` must be a callable such as np.mean or rlcourse.stats.iqm, got {statistic!r}")
    if np.ndim(statistic(data)) != 0:
        raise ValueError(f"`statistic` must return a scalar for {what}; for vector-valued statistics call "
                         "scipy.stats.bootstrap directly")


def _accepts_axis(func: Callable[..., Any]) -> bool:
    try:
        return "axis" in inspect.signature(func).parameters
    except (TypeError, ValueError):  # some builtins have no signature
        return False


def _bootstrap_settings(n_resamples: Any, confidence: Any, seed: Any, method: Any,
                        methods: Sequence[str] = ("percentile", "basic", "BCa")) -> dict[str, Any]:
    """Check the arguments all bootstrap functions share → keyword arguments for ``scipy.stats.bootstrap``."""
    n_resamples = _positive_int(n_resamples, "n_resamples", 1, "e.g. 10_000 for a final figure, 2_000 for a quick look")
    confidence = _open_unit(confidence, "confidence", "e.g. 0.95 for a 95% interval")
    canonical = _BOOTSTRAP_METHODS.get(method.lower()) if isinstance(method, str) else None
    if canonical not in methods:
        raise ValueError(f"`method` must be one of {', '.join(map(repr, methods))}, got {method!r}; "
                         "'basic' is the reverse-percentile (pivotal) interval")
    try:
        rng = np.random.default_rng(seed)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"`seed` must be None, a non-negative int or a numpy.random.Generator, got {seed!r} "
                         f"({exc})") from None
    return {"n_resamples": n_resamples, "confidence_level": confidence, "method": canonical, _RNG_KEYWORD: rng}


def _bootstrap(data: tuple[np.ndarray, ...], statistic: Callable[..., Any], settings: dict[str, Any],
               vectorized: bool | None, batch: int | None = None) -> tuple[Any, Any]:
    """``scipy.stats.bootstrap`` of independent samples, with a clear error where the interval is undefined."""
    method = settings["method"]
    if method == "BCa" and all(np.ptp(sample) == 0 for sample in data):  # before scipy warns and returns NaN
        raise ValueError("method='BCa' is undefined when every value is equal (the jackknife acceleration is 0/0); "
                         "use method='percentile', or check why all seeds scored the same")
    res = scipy.stats.bootstrap(data, statistic, vectorized=vectorized, paired=False, batch=batch, **settings)
    low, high = res.confidence_interval
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"the {method} bootstrap interval is not finite ({low}, {high}): the statistic is degenerate "
                         "on this data (e.g. every value equal, which BCa cannot handle, or a zero denominator); "
                         "check the data, or use method='percentile'")
    return low, high


# --- Two-sample tests --------------------------------------------------------------------
def welch_satterthwaite_df(var_a: float, var_b: float, n_a: int, n_b: int) -> float:
    """Welch–Satterthwaite degrees of freedom (Welch 1947; Satterthwaite 1946), between min(n_a, n_b) − 1 and
    n_a + n_b − 2:

        ν = (v_a/n_a + v_b/n_b)² / [ (v_a/n_a)²/(n_a − 1) + (v_b/n_b)²/(n_b − 1) ]

    With n_a = n_b = n it reduces to Colas et al.'s (n − 1)(s_a² + s_b²)² / (s_a⁴ + s_b⁴).

    Args:
        var_a, var_b: variances of the two groups (sample variances with ddof=1 for a test, assumed population
            variances for power analysis); not both zero.
        n_a, n_b: group sizes, each ≥ 2.
    """
    n_a = _positive_int(n_a, "n_a", 2, "each group needs at least 2 seeds")
    n_b = _positive_int(n_b, "n_b", 2, "each group needs at least 2 seeds")
    for name, v in (("var_a", var_a), ("var_b", var_b)):
        if not (_finite_real(v) and v >= 0):
            raise ValueError(f"`{name}` must be a finite variance ≥ 0, got {v!r}")
    if var_a == 0 and var_b == 0:
        raise ValueError("`var_a` and `var_b` are both 0, so the degrees of freedom are undefined; at least one "
                         "group must vary")
    ua, ub = float(var_a) / n_a, float(var_b) / n_b
    return (ua + ub) ** 2 / (ua**2 / (n_a - 1) + ub**2 / (n_b - 1))


def _ttest(a: Any, b: Any, alternative: Any, equal_var: bool) -> TTestResult:
    a, b = _samples(a, "a"), _samples(b, "b")
    alternative = _check_alternative(alternative)
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        raise ValueError("both `a` and `b` are constant (zero variance), so the t statistic is undefined; check that "
                         "the seeds really differ (e.g. the seed reaches the environment and the network "
                         "initialisation)")
    res = scipy.stats.ttest_ind(a, b, equal_var=equal_var, alternative=alternative)
    df = getattr(res, "df", None)  # scipy < 1.11 did not report it
    if df is None:
        var_a, var_b = np.var(a, ddof=1), np.var(b, ddof=1)
        df = a.size + b.size - 2 if equal_var else welch_satterthwaite_df(var_a, var_b, a.size, b.size)
    return TTestResult(statistic=float(res.statistic), pvalue=float(res.pvalue), df=float(df))


def welch_ttest(a: Any, b: Any, alternative: Alternative = "two-sided") -> TTestResult:
    """Welch's unequal-variance t-test of mean(a) vs mean(b) (Welch 1947).

    t = (ā − b̄) / sqrt(s_a²/n_a + s_b²/n_b), compared with a t distribution whose degrees of freedom come from
    :func:`welch_satterthwaite_df`; computed by ``scipy.stats.ttest_ind(a, b, equal_var=False)``. Colas et al.
    (2018) recommend it over Student's test for RL because algorithms rarely share a variance.

    Args:
        a, b: (n_a,) and (n_b,) per-seed scores of algorithms A and B, each ≥ 2 finite values.
        alternative: "two-sided" (means differ), "greater" (mean(a) > mean(b)) or "less".
    """
    return _ttest(a, b, alternative, equal_var=False)


def student_ttest(a: Any, b: Any, alternative: Alternative = "two-sided") -> TTestResult:
    """Student's two-sample t-test with a pooled variance (equal variances assumed).

    t = (ā − b̄) / (s_p sqrt(1/n_a + 1/n_b)), df = n_a + n_b − 2, via ``scipy.stats.ttest_ind(a, b,
    equal_var=True)``. To replicate analyses that used it, such as Henderson et al. (2018); prefer
    :func:`welch_ttest` for new comparisons. Arguments and result as in :func:`welch_ttest`."""
    return _ttest(a, b, alternative, equal_var=True)


def ks_test(a: Any, b: Any, alternative: Alternative = "two-sided") -> KSTestResult:
    """Two-sample Kolmogorov–Smirnov test: are a and b drawn from the same distribution?

    D = sup_x |F_a(x) − F_b(x)| of the empirical CDFs, via ``scipy.stats.ks_2samp`` (exact p-values for small
    samples). Henderson et al. (2018) report it next to the t-test because it is sensitive to differences in
    shape, not only in mean.

    Args:
        a, b: per-seed scores as in :func:`welch_ttest`.
        alternative: "two-sided", "less" or "greater" (scipy's convention: "less" means the CDF of a lies below
            that of b somewhere, i.e. a tends to be larger).
    """
    a, b = _samples(a, "a"), _samples(b, "b")
    res = scipy.stats.ks_2samp(a, b, alternative=_check_alternative(alternative))
    return KSTestResult(statistic=float(res.statistic), pvalue=float(res.pvalue))


# --- Bootstrap confidence intervals ------------------------------------------------------
def bootstrap_ci(x: Any, statistic: Callable[..., Any] = np.mean, n_resamples: int = 10_000, confidence: float = 0.95,
                 seed: Seed = None, method: BootstrapMethod = "percentile") -> tuple[float, float]:
    """Bootstrap confidence interval (low, high) of ``statistic(x)`` (Efron & Tibshirani 1993).

    Resamples x with replacement ``n_resamples`` (≥ 1) times via ``scipy.stats.bootstrap`` and forms the
    interval by ``method`` (case-insensitive):

    - "percentile": the (1−c)/2 and (1+c)/2 quantiles of the resampled statistics θ*;
    - "basic" (reverse percentile, pivotal): (2θ̂ − q_(1+c)/2, 2θ̂ − q_(1−c)/2);
    - "BCa": bias-corrected and accelerated percentiles (Efron 1987), usually the most accurate
      for skewed statistics; undefined when every value is equal.

    Args:
        x: (n,) per-seed scores, n ≥ 2, finite.
        statistic: maps a 1-D sample to a scalar. If it takes an ``axis`` keyword (np.mean, np.median,
            :func:`iqm`) all resamples are evaluated in one vectorised call.
        confidence: confidence level c in (0, 1).
        seed: int for a reproducible interval, a numpy Generator, or None for fresh entropy.
    """
    x = _samples(x, "x")
    _check_statistic(statistic, x, "a 1-D sample")
    settings = _bootstrap_settings(n_resamples, confidence, seed, method)
    low, high = _bootstrap((x,), statistic, settings, vectorized=None)
    return float(low), float(high)


def bootstrap_diff_ci(a: Any, b: Any, statistic: Callable[..., Any] = np.mean, n_resamples: int = 10_000,
                      confidence: float = 0.95, seed: Seed = None, method: BootstrapMethod = "percentile",
                      relative: bool = False) -> tuple[float, float]:
    """Bootstrap CI (low, high) of the difference statistic(a) − statistic(b) of two independent groups.

    Each group is resampled on its own (``scipy.stats.bootstrap`` with two samples, ``paired=False``), as for
    two algorithms run on unrelated seeds; this is the bootstrap confidence-interval test of Colas et al. (2018,
    sec. 3): the difference is significant at level 1 − c when the interval excludes 0.

    Args:
        a, b: per-seed scores as in :func:`welch_ttest`.
        statistic, n_resamples, confidence, seed, method: as in :func:`bootstrap_ci`.
        relative: if True, the CI (in percent) of the percent difference 100·(θ_a − θ_b)/|θ_b|, with θ_b
            resampled too; needs statistic(b) ≠ 0.
    """
    a, b = _samples(a, "a"), _samples(b, "b")
    for name, sample in (("a", a), ("b", b)):
        _check_statistic(statistic, sample, f"the 1-D sample `{name}`")
    settings = _bootstrap_settings(n_resamples, confidence, seed, method)
    if not isinstance(relative, bool):
        raise ValueError(f"`relative` must be True or False, got {relative!r}")
    if relative and statistic(b) == 0:
        raise ValueError("`relative=True` divides by |statistic(b)|, which is 0 here; report the absolute difference "
                         "(relative=False) or compare against a baseline with a non-zero score")
    vectorised = _accepts_axis(statistic)

    def difference(sample_a: np.ndarray, sample_b: np.ndarray, axis: int = -1) -> np.ndarray:
        if vectorised:
            theta_a, theta_b = statistic(sample_a, axis=axis), statistic(sample_b, axis=axis)
        else:
            theta_a, theta_b = (np.apply_along_axis(statistic, axis, s) for s in (sample_a, sample_b))
        if relative:
            with np.errstate(divide="ignore", invalid="ignore"):
                return 100.0 * (theta_a - theta_b) / np.abs(theta_b)
        return theta_a - theta_b

    low, high = _bootstrap((a, b), difference, settings, vectorized=True)
    return float(low), float(high)


def _stratified_bootstrap(scores: np.ndarray, matrix_statistic: Callable[[np.ndarray], Any],
                          settings: dict[str, Any]) -> tuple[Any, Any]:
    """Resample runs within each task (one scipy sample per task column); ``matrix_statistic`` maps (..., runs,
    tasks) to one value per matrix, shape (...), or to K values, shape (K, ...)."""

    def stacked(*columns: np.ndarray, axis: int = -1) -> Any:
        return matrix_statistic(np.stack([np.moveaxis(c, axis, -1) for c in columns], axis=-1))

    columns = tuple(np.ascontiguousarray(scores.T))
    batch = max(1, _STRATIFIED_BATCH_ELEMENTS // scores.size)
    return _bootstrap(columns, stacked, settings, vectorized=True, batch=batch)


def stratified_bootstrap_ci(scores: Any, statistic: Callable[..., Any] | None = None, n_resamples: int = 10_000,
                            confidence: float = 0.95, seed: Seed = None,
                            method: Literal["percentile", "basic"] = "percentile") -> tuple[float, float]:
    """Stratified bootstrap CI (low, high) of an aggregate of a (runs, tasks) score matrix (Agarwal et al. 2021).

    Each resample draws, independently for every task, ``runs`` runs with replacement from that task's runs,
    then applies ``statistic`` to the resampled (runs, tasks) matrix; this is rliable's ``StratifiedBootstrap``,
    as ``scipy.stats.bootstrap`` with one sample per task column. BCa is not offered: its jackknife removes one
    run from one task, which leaves no rectangular matrix for a general statistic.

    Args:
        scores: (runs, tasks) normalised scores, runs ≥ 2; a 1-D (runs,) array is one task.
        statistic: (runs, tasks) array → scalar; default :func:`iqm`. If it accepts ``axis=(-2, -1)`` like numpy
            reductions, batches of resamples are evaluated in one call, else one resample at a time (slower).
        n_resamples, confidence, seed: as in :func:`bootstrap_ci`.
        method: "percentile" (rliable's default) or "basic".
    """
    scores = _score_matrix(scores, "scores", min_runs=2)
    statistic = iqm if statistic is None else statistic
    _check_statistic(statistic, scores, "the (runs, tasks) score matrix")
    settings = _bootstrap_settings(n_resamples, confidence, seed, method, methods=("percentile", "basic"))

    def batched(m: np.ndarray) -> np.ndarray:
        return statistic(m, axis=(-2, -1))

    def one_call_per_matrix(m: np.ndarray) -> np.ndarray:  # ~10× faster than scipy's vectorized=False wrapper
        flat = m.reshape(-1, *m.shape[-2:])
        return np.array([statistic(matrix) for matrix in flat], dtype=float).reshape(m.shape[:-2])

    try:  # does `statistic` map a (batch, runs, tasks) array to one value per matrix?
        reduces_batches = _accepts_axis(statistic) and np.shape(batched(scores[None])) == (1,)
    except Exception:  # e.g. an `axis` that takes only an int: evaluate one resample at a time
        reduces_batches = False
    low, high = _stratified_bootstrap(scores, batched if reduces_batches else one_call_per_matrix, settings)
    return float(low), float(high)


# --- Power analysis (Colas, Sigaud & Oudeyer 2018) ---------------------------------------
def _check_power_inputs(epsilon: Any, std_a: Any, std_b: Any, alpha: Any,
                        method: Any) -> tuple[float, float, float, float]:
    if not (_finite_real(epsilon) and epsilon > 0):
        raise ValueError(f"`epsilon` must be a finite difference > 0 in score units, got {epsilon!r}; pass the "
                         "absolute size of the effect to detect (the one-sided test looks in its direction)")
    for name, s in (("std_a", std_a), ("std_b", std_b)):
        if not (_finite_real(s) and s >= 0):
            raise ValueError(f"`{name}` must be a finite standard deviation ≥ 0 (e.g. from pilot seeds), got {s!r}")
    if std_a == 0 and std_b == 0:
        raise ValueError("`std_a` and `std_b` are both 0: with no noise any difference is detected with 1 seed")
    alpha = _open_unit(alpha, "alpha", "the significance level, e.g. 0.05")
    if method not in ("nct", "shifted-t"):
        raise ValueError(f"`method` must be 'nct' (noncentral t) or 'shifted-t' (Colas et al.'s formula), got "
                         f"{method!r}")
    return float(epsilon), float(std_a), float(std_b), alpha


def _welch_power(epsilon: float, std_a: float, std_b: float, n: Any, alpha: float, method: str) -> np.ndarray:
    n = np.asarray(n, dtype=float)
    var_a, var_b = std_a**2, std_b**2
    nu = (n - 1) * (var_a + var_b) ** 2 / (var_a**2 + var_b**2)  # Welch–Satterthwaite, n per group
    delta = epsilon / np.sqrt((var_a + var_b) / n)  # standardised true difference
    t_crit = scipy.stats.t.ppf(1.0 - alpha, nu)
    if method == "nct":
        return scipy.stats.nct.sf(t_crit, nu, delta)
    return scipy.stats.t.sf(t_crit - delta, nu)


def welch_power(epsilon: float, std_a: float, std_b: float, n: int, alpha: float = 0.05,
                method: PowerMethod = "nct") -> float:
    """Power 1 − β of a one-sided Welch t-test to detect a true difference ``epsilon`` with ``n`` seeds per group.

    Following Colas, Sigaud & Oudeyer (2018, sec. 4), with σ_a, σ_b the (assumed known) standard deviations of
    the two algorithms' scores:

        ν = (n − 1)(σ_a² + σ_b²)² / (σ_a⁴ + σ_b⁴)        (Welch–Satterthwaite df)
        δ = ε / sqrt((σ_a² + σ_b²)/n)                    (standardised effect)
        t* = t_{1−α, ν}                                   (one-sided critical value)

    and then, by ``method``:

    - "nct" (default): 1 − β = P(T > t*) with T ~ noncentral t(ν, δ), i.e. ``scipy.stats.nct.sf(t*, ν, δ)``:
      the standard power approximation; for σ_a = σ_b it is the exact power of Student's test (df 2n − 2).
    - "shifted-t": Colas et al.'s formula β = F_{t,ν}(t* − δ), the central t distribution shifted by δ (their
      eq. for β and their code's ``compute_beta``).

    The result is in [α, 1). Colas et al.'s Example 2 (σ = 1341 and 990, ε = 1382, α = 0.05) gives β = 0.510
    (n = 5) and 0.196 (n = 10) with "shifted-t", 0.486 and 0.193 with "nct", the simulated test β ≈ 0.50 and 0.19.
    In simulations of normal scores "nct" was within 0.02 of the true power for n ≥ 5 and "shifted-t" up to 0.05
    below it (conservative); at n = 2–3 both can be off by ≈ 0.07 ("nct" too high when σ_a ≈ σ_b, because the
    estimated df is smaller than ν; "shifted-t" too low when the σ's differ).

    Args:
        epsilon: true difference of means ε to detect, > 0, in score units.
        std_a, std_b: σ_a, σ_b ≥ 0, not both 0.
        n: seeds per group, ≥ 2.
        alpha: significance level α of the one-sided test, in (0, 1).
    """
    epsilon, std_a, std_b, alpha = _check_power_inputs(epsilon, std_a, std_b, alpha, method)
    n = _positive_int(n, "n", 2, "a t-test needs at least 2 seeds per group")
    return float(_welch_power(epsilon, std_a, std_b, n, alpha, method))


def seeds_needed(epsilon: float, std_a: float, std_b: float, alpha: float = 0.05, power: float = 0.8,
                 method: PowerMethod = "nct", max_n: int = 100_000) -> int:
    """Smallest number of seeds per group n ≥ 2 with ``welch_power(epsilon, std_a, std_b, n, alpha) ≥ power``.

    Colas et al. (2018) use power 0.8 (β = 0.2). All n = 2 … max_n are scanned (in growing blocks), so the
    answer is the smallest such n even where power is not monotone in n.

    Args:
        epsilon, std_a, std_b, alpha, method: as in :func:`welch_power`.
        power: required power 1 − β, in (0, 1).
        max_n: give up (ValueError) beyond this many seeds per group.
    """
    epsilon, std_a, std_b, alpha = _check_power_inputs(epsilon, std_a, std_b, alpha, method)
    power = _open_unit(power, "power", "the required probability of detecting the effect, e.g. 0.8")
    max_n = _positive_int(max_n, "max_n", 2, "it bounds the search for n")
    start, stop = 2, 64
    while start <= max_n:
        ns = np.arange(start, min(stop, max_n) + 1)
        ok = np.flatnonzero(_welch_power(epsilon, std_a, std_b, ns, alpha, method) >= power)
        if ok.size:
            return int(ns[ok[0]])
        start, stop = stop + 1, stop * 8
    raise ValueError(f"more than max_n={max_n} seeds per group are needed to reach power {power} for epsilon={epsilon} "
                     f"(std_a={std_a}, std_b={std_b}); the effect is tiny relative to the noise: reduce the noise "
                     "(e.g. more evaluation episodes per seed), accept a larger epsilon, or raise max_n")


# --- Aggregates over runs and tasks (Agarwal et al. 2021) --------------------------------
def iqm(scores: Any, axis: int | tuple[int, ...] | None = None) -> float | np.ndarray:
    """Interquartile mean: the mean of the middle 50% of scores (Agarwal et al. 2021).

    ``scipy.stats.trim_mean(scores, 0.25)`` over all entries, as rliable computes it on a (runs, tasks) matrix:
    with N entries, ⌊N/4⌋ are cut from each end of the sorted scores (e.g. IQM of 1, …, 8 = mean(3, 4, 5, 6) =
    4.5). Robust to outlier runs, less noisy than the median.

    Args:
        scores: array of any shape (typically (runs, tasks)) with ≥ 1 finite entry.
        axis: None (default) pools all entries into one float; an int or tuple of ints pools only those axes and
            returns an array over the rest, or a float if none is left (so iqm works as a vectorised statistic).
    """
    arr = _finite_floats(scores, "scores")
    # scipy < 1.12's trim_mean takes one int axis, so the pooled axes are moved to the end and flattened.
    if axis is None:
        axis = tuple(range(arr.ndim))
    axes = (axis,) if isinstance(axis, numbers.Integral) else axis
    if not isinstance(axes, tuple) or not all(isinstance(a, numbers.Integral) for a in axes):
        raise ValueError(f"`axis` must be None, an int or a tuple of ints, got {axis!r}")
    if not all(-arr.ndim <= a < arr.ndim for a in axes):
        raise ValueError(f"`axis` {axis!r} is out of range for scores with {arr.ndim} dimension(s)")
    axes = tuple(int(a) % arr.ndim for a in axes)
    if len(set(axes)) != len(axes):
        raise ValueError(f"`axis` repeats an axis: {axis!r}")
    moved = np.moveaxis(arr, axes, tuple(range(arr.ndim - len(axes), arr.ndim)))
    pooled = moved.reshape((*moved.shape[: arr.ndim - len(axes)], -1))
    if pooled.shape[-1] == 0:
        raise ValueError("`scores` has no entries to pool; the IQM needs at least one score")
    out = scipy.stats.trim_mean(pooled, 0.25, axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def probability_of_improvement(x: Any, y: Any) -> float:
    """Average probability of improvement P(X > Y) of algorithm X over Y (Agarwal et al. 2021).

    For each task m, P(X_m > Y_m) = U_m / (N·K) where U_m is the Mann–Whitney U statistic of X's N runs against
    Y's K runs (``scipy.stats.mannwhitneyu``), i.e. the fraction of run pairs (i, j) with x_im > y_jm, ties
    counting ½. The result, in [0, 1], is the mean over tasks; 0.5 means no difference.

    Args:
        x: (runs_x, tasks) scores of X, runs_x ≥ 1; a 1-D (runs_x,) array is one task.
        y: (runs_y, tasks) scores of Y, runs_y ≥ 1, with the same tasks (columns) as x.
    """
    x, y = _score_matrix(x, "x", min_runs=1), _score_matrix(y, "y", min_runs=1)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"`x` and `y` must score the same tasks (equal number of columns), got shapes {x.shape} and "
                         f"{y.shape}; runs go on axis 0 and may differ in number, tasks go on axis 1")
    u = scipy.stats.mannwhitneyu(x, y, axis=0, method="asymptotic").statistic  # (tasks,) U of x
    return float(np.mean(u / (x.shape[0] * y.shape[0])))


def performance_profile(scores: Any, taus: Any, band: bool = False, n_resamples: int = 2_000, confidence: float = 0.95,
                        seed: Seed = None, method: Literal["percentile", "basic"] = "percentile") -> PerformanceProfile:
    """Score distribution (performance profile) F̂(τ) = fraction of runs with score > τ (Agarwal et al. 2021).

    For a (runs, tasks) matrix, F̂(τ) = (1/M) Σ_m (1/N) Σ_n 1[x_nm > τ], the fraction of run–task pairs above τ
    (rliable's run-score distribution; cf. Dolan & Moré 2002). With ``band=True`` a pointwise confidence band
    comes from the stratified bootstrap of :func:`stratified_bootstrap_ci`, one resample set shared by all τ.

    Args:
        scores: (runs, tasks) normalised scores, or (runs,) for one task; runs ≥ 1 (≥ 2 with a band).
        taus: (T,) thresholds (a scalar is one threshold), finite.
        band: also return the bootstrap band ``low``, ``high``.
        n_resamples, confidence, seed, method: as in :func:`stratified_bootstrap_ci`, used only with ``band``.
    """
    if not isinstance(band, bool):
        raise ValueError(f"`band` must be True or False, got {band!r}")
    scores = _score_matrix(scores, "scores", min_runs=2 if band else 1)
    taus = np.atleast_1d(_finite_floats(taus, "taus"))
    if taus.ndim != 1 or taus.size == 0:
        raise ValueError(f"`taus` must be a non-empty 1-D array of thresholds, got shape {taus.shape}")

    def fraction_above(m: np.ndarray) -> np.ndarray:  # (..., runs, tasks) → (T, ...): τ first, as scipy wants
        return np.moveaxis((m[..., None] > taus).mean(axis=(-3, -2)), -1, 0)

    fraction = fraction_above(scores)
    if not band:
        return PerformanceProfile(taus=taus, fraction=fraction)
    settings = _bootstrap_settings(n_resamples, confidence, seed, method, methods=("percentile", "basic"))
    low, high = _stratified_bootstrap(scores, fraction_above, settings)
    return PerformanceProfile(taus=taus, fraction=fraction, low=np.asarray(low), high=np.asarray(high))
