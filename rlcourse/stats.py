"""Statistics for comparing RL algorithms: a thin, validated layer over :mod:`scipy.stats`.

Deep-RL results are a handful of noisy numbers per algorithm (one score per random seed), so
every comparison needs a test, an interval or an aggregate that respects that noise. This
module collects the ones the course uses; the numerical work is done by scipy, and what is
added here is input checking (shapes, NaNs, too few seeds, bad levels), the RL conventions,
and docstrings that say which formula is used.

Two-sample tests on per-seed scores ``a`` (n_a,) and ``b`` (n_b,):
    :func:`welch_ttest` (unequal variances; the default choice, Colas et al. 2018),
    :func:`student_ttest` (pooled variance; to replicate Henderson et al. 2018),
    :func:`ks_test` (two-sample Kolmogorov–Smirnov).
Bootstrap confidence intervals (Efron & Tibshirani 1993), all through ``scipy.stats.bootstrap``:
    :func:`bootstrap_ci` (one sample), :func:`bootstrap_diff_ci` (difference or percent
    difference of two groups), :func:`stratified_bootstrap_ci` (a (runs, tasks) score matrix,
    resampling runs within each task, as rliable does).
Power analysis (Colas, Sigaud & Oudeyer 2018, arXiv:1806.08295):
    :func:`welch_power`, :func:`seeds_needed`, :func:`welch_satterthwaite_df`.
Aggregates over runs and tasks (Agarwal et al. 2021, "Deep RL at the Edge of the Statistical
Precipice", NeurIPS; the rliable library):
    :func:`iqm`, :func:`probability_of_improvement`, :func:`performance_profile`.

Every function raises one ``ValueError`` for unusable input, saying what is needed and how to
fix it. Bootstrap functions take ``seed`` (an int, a ``numpy.random.Generator`` or None) and
are reproducible for a fixed int seed.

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
import numbers
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.stats

__all__ = [
    "KSTestResult",
    "PerformanceProfile",
    "TTestResult",
    "bootstrap_ci",
    "bootstrap_diff_ci",
    "iqm",
    "ks_test",
    "performance_profile",
    "probability_of_improvement",
    "seeds_needed",
    "stratified_bootstrap_ci",
    "student_ttest",
    "welch_power",
    "welch_satterthwaite_df",
    "welch_ttest",
]

Alternative = Literal["two-sided", "less", "greater"]
BootstrapMethod = Literal["percentile", "basic", "BCa"]
PowerMethod = Literal["nct", "shifted-t"]
Seed = int | np.random.Generator | None

_ALTERNATIVES = ("two-sided", "less", "greater")
_BOOTSTRAP_METHODS = {"percentile": "percentile", "basic": "basic", "bca": "BCa"}
_POWER_METHODS = ("nct", "shifted-t")
# Elements per vectorised statistic call in the stratified bootstrap (bounds memory).
_STRATIFIED_BATCH_ELEMENTS = 2**21


# ----------------------------------------------------------------------------------------
# Result types
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TTestResult:
    """Result of a two-sample t-test.

    Attributes:
        statistic: the t statistic, (mean(a) − mean(b)) / standard error.
        pvalue: p-value for the requested alternative.
        df: degrees of freedom of the reference t distribution (Welch–Satterthwaite for
            Welch's test, n_a + n_b − 2 for Student's).

    Unpacks like scipy's result: ``t, p = welch_ttest(a, b)``.
    """

    statistic: float
    pvalue: float
    df: float

    def __iter__(self) -> Iterator[float]:
        return iter((self.statistic, self.pvalue))


@dataclass(frozen=True)
class KSTestResult:
    """Result of a two-sample Kolmogorov–Smirnov test.

    Attributes:
        statistic: the KS distance D between the two empirical CDFs (in [0, 1]).
        pvalue: p-value for the requested alternative.

    Unpacks as ``d, p = ks_test(a, b)``.
    """

    statistic: float
    pvalue: float

    def __iter__(self) -> Iterator[float]:
        return iter((self.statistic, self.pvalue))


@dataclass(frozen=True)
class PerformanceProfile:
    """A score distribution (performance profile) evaluated at thresholds ``taus``.

    Attributes:
        taus: (T,) thresholds τ.
        fraction: (T,) fraction of runs (or run–task pairs) with score > τ.
        low, high: (T,) pointwise bootstrap confidence band, or None when no band was asked for.
    """

    taus: np.ndarray
    fraction: np.ndarray
    low: np.ndarray | None = None
    high: np.ndarray | None = None


# ----------------------------------------------------------------------------------------
# Validation helpers: each raises one ValueError saying what is needed and how to fix it
# ----------------------------------------------------------------------------------------


def _as_float_array(x: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x)
    except Exception as exc:  # ragged lists and the like
        raise ValueError(f"`{name}` must be an array of numbers; could not convert it ({exc})") from None
    if arr.dtype.kind not in "biuf":
        raise ValueError(
            f"`{name}` must hold real numbers, got dtype {arr.dtype}; convert it, "
            f"e.g. np.asarray({name}, dtype=float), after removing missing entries"
        )
    return arr.astype(float, copy=False)


def _check_finite(arr: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        where = np.argwhere(bad)[:5].tolist()
        raise ValueError(
            f"`{name}` contains {int(bad.sum())} NaN/inf value(s) (first at index {where}); "
            f"drop or repair those runs first, e.g. {name} = {name}[np.isfinite({name})]"
        )


def _samples(x: Any, name: str, min_n: int = 2) -> np.ndarray:
    """Validate one group of per-seed scores → 1-D float array with ≥ ``min_n`` finite values."""
    arr = _as_float_array(x, name)
    if arr.ndim != 1:
        raise ValueError(
            f"`{name}` must be 1-D (one score per seed), got shape {arr.shape}; pass one number per run, "
            "e.g. each seed's final return, or reduce the other axes first (for a (runs, tasks) matrix "
            "use the stratified functions)"
        )
    if arr.size < min_n:
        raise ValueError(
            f"`{name}` needs at least {min_n} values (one per seed) to estimate its spread, got {arr.size}; "
            "run more seeds"
        )
    _check_finite(arr, name)
    return arr


def _score_matrix(x: Any, name: str, min_runs: int) -> np.ndarray:
    """Validate a (runs, tasks) score matrix; a 1-D input is one task, shape (runs, 1)."""
    arr = _as_float_array(x, name)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] == 0:
        raise ValueError(
            f"`{name}` must have shape (runs, tasks) (or (runs,) for one task), got shape {arr.shape}; "
            "put runs (seeds) on axis 0 and tasks on axis 1"
        )
    if arr.shape[0] < min_runs:
        what = "run" if min_runs == 1 else "runs"
        raise ValueError(
            f"`{name}` needs at least {min_runs} {what} per task on axis 0, got shape {arr.shape}; "
            "run more seeds (check that runs are on axis 0, tasks on axis 1)"
        )
    _check_finite(arr, name)
    return arr


def _open_unit(value: Any, name: str, meaning: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 < float(value) < 1.0:
        raise ValueError(f"`{name}` must be a number strictly between 0 and 1 ({meaning}), got {value!r}")
    return float(value)


def _positive_int(value: Any, name: str, minimum: int, hint: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < minimum:
        raise ValueError(f"`{name}` must be an integer ≥ {minimum}, got {value!r}; {hint}")
    return int(value)


def _check_alternative(alternative: Any) -> str:
    if alternative not in _ALTERNATIVES:
        raise ValueError(
            f"`alternative` must be one of {', '.join(map(repr, _ALTERNATIVES))}, got {alternative!r}; "
            "'greater' tests mean(a) > mean(b)"
        )
    return alternative


def _check_bootstrap_method(method: Any, allowed: Sequence[str] = ("percentile", "basic", "BCa")) -> str:
    canonical = _BOOTSTRAP_METHODS.get(method.lower()) if isinstance(method, str) else None
    if canonical not in allowed:
        raise ValueError(
            f"`method` must be one of {', '.join(map(repr, allowed))}, got {method!r}; "
            "'basic' is the reverse-percentile (pivotal) interval"
        )
    return canonical


def _rng(seed: Any) -> np.random.Generator:
    try:
        return np.random.default_rng(seed)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"`seed` must be None, a non-negative int or a numpy.random.Generator, got {seed!r} ({exc})"
        ) from None


def _check_statistic(statistic: Any) -> None:
    if not callable(statistic):
        raise ValueError(f"`statistic` must be a callable such as np.mean or rlcourse.stats.iqm, got {statistic!r}")


def _accepts_axis(func: Callable[..., Any]) -> bool:
    try:
        return "axis" in inspect.signature(func).parameters
    except (TypeError, ValueError):  # some builtins have no signature
        return False


def _along_axis(statistic: Callable[..., Any]) -> Callable[..., Any]:
    """``statistic`` as ``f(x, axis)``: native when it takes ``axis``, else via np.apply_along_axis."""
    if _accepts_axis(statistic):
        return lambda x, axis: statistic(x, axis=axis)
    return lambda x, axis: np.apply_along_axis(statistic, axis, x)


# scipy ≥ 1.15 names the generator argument `rng`; older releases call it `random_state`.
_RNG_KEYWORD = "rng" if "rng" in inspect.signature(scipy.stats.bootstrap).parameters else "random_state"


def _scipy_bootstrap(
    data: tuple[np.ndarray, ...],
    statistic: Callable[..., Any],
    *,
    n_resamples: int,
    confidence: float,
    seed: Any,
    method: str,
    vectorized: bool | None,
    batch: int | None = None,
) -> tuple[Any, Any]:
    if method == "BCa" and all(np.ptp(sample) == 0 for sample in data):
        raise ValueError(
            "method='BCa' is undefined when every value is equal (the jackknife acceleration is 0/0); "
            "use method='percentile', or check why all seeds scored the same"
        )
    res = scipy.stats.bootstrap(
        data,
        statistic,
        n_resamples=n_resamples,
        confidence_level=confidence,
        method=method,
        vectorized=vectorized,
        paired=False,
        batch=batch,
        **{_RNG_KEYWORD: _rng(seed)},
    )
    low, high = res.confidence_interval
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(
            f"the {method} bootstrap interval is not finite ({low}, {high}): the statistic is degenerate on "
            "this data (e.g. every value equal, which BCa cannot handle, or a zero denominator); "
            "check the data, or use method='percentile'"
        )
    return low, high


def _bootstrap_args(
    n_resamples: Any, confidence: Any, seed: Any, method: Any, allowed: Sequence[str] = ("percentile", "basic", "BCa")
) -> tuple[int, float, str]:
    n_resamples = _positive_int(
        n_resamples, "n_resamples", 1, "use e.g. 10_000 for a final figure, 2_000 for a quick look"
    )
    confidence = _open_unit(confidence, "confidence", "e.g. 0.95 for a 95% interval")
    method = _check_bootstrap_method(method, allowed)
    _rng(seed)  # validate early, before any work
    return n_resamples, confidence, method


# ----------------------------------------------------------------------------------------
# Two-sample tests
# ----------------------------------------------------------------------------------------


def welch_satterthwaite_df(var_a: float, var_b: float, n_a: int, n_b: int) -> float:
    """Welch–Satterthwaite degrees of freedom (Welch 1947; Satterthwaite 1946).

        ν = (v_a/n_a + v_b/n_b)² / [ (v_a/n_a)²/(n_a − 1) + (v_b/n_b)²/(n_b − 1) ]

    Args:
        var_a, var_b: variances of the two groups (sample variances with ddof=1 for a test,
            assumed population variances for power analysis); not both zero.
        n_a, n_b: group sizes, each ≥ 2.

    Returns:
        ν, between min(n_a, n_b) − 1 and n_a + n_b − 2. With n_a = n_b = n it reduces to
        Colas et al.'s (n − 1)(s_a² + s_b²)² / (s_a⁴ + s_b⁴).
    """
    n_a = _positive_int(n_a, "n_a", 2, "each group needs at least 2 seeds")
    n_b = _positive_int(n_b, "n_b", 2, "each group needs at least 2 seeds")
    for name, v in (("var_a", var_a), ("var_b", var_b)):
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not np.isfinite(v) or v < 0:
            raise ValueError(f"`{name}` must be a finite variance ≥ 0, got {v!r}")
    if var_a == 0 and var_b == 0:
        raise ValueError(
            "`var_a` and `var_b` are both 0, so the degrees of freedom are undefined; at least one group must vary"
        )
    ua, ub = float(var_a) / n_a, float(var_b) / n_b
    return (ua + ub) ** 2 / (ua**2 / (n_a - 1) + ub**2 / (n_b - 1))


def _check_spread(a: np.ndarray, b: np.ndarray) -> None:
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        raise ValueError(
            "both `a` and `b` are constant (zero variance), so the t statistic is undefined; check that the "
            "seeds really differ (e.g. the seed reaches the environment and the network initialisation)"
        )


def _ttest(a: Any, b: Any, alternative: Any, equal_var: bool) -> TTestResult:
    a = _samples(a, "a")
    b = _samples(b, "b")
    alternative = _check_alternative(alternative)
    _check_spread(a, b)
    res = scipy.stats.ttest_ind(a, b, equal_var=equal_var, alternative=alternative)
    df = getattr(res, "df", None)  # scipy ≥ 1.11 reports it
    if df is None:
        df = (
            a.size + b.size - 2
            if equal_var
            else welch_satterthwaite_df(np.var(a, ddof=1), np.var(b, ddof=1), a.size, b.size)
        )
    return TTestResult(statistic=float(res.statistic), pvalue=float(res.pvalue), df=float(df))


def welch_ttest(a: Any, b: Any, alternative: Alternative = "two-sided") -> TTestResult:
    """Welch's unequal-variance t-test of mean(a) vs mean(b) (Welch 1947).

    t = (ā − b̄) / sqrt(s_a²/n_a + s_b²/n_b), compared with a t distribution whose degrees of
    freedom come from :func:`welch_satterthwaite_df`. Computed by
    ``scipy.stats.ttest_ind(a, b, equal_var=False)``. Colas et al. (2018) recommend it over
    Student's test for RL because algorithms rarely share a variance.

    Args:
        a: (n_a,) per-seed scores of algorithm A, n_a ≥ 2, finite.
        b: (n_b,) per-seed scores of algorithm B, n_b ≥ 2, finite.
        alternative: "two-sided" (means differ), "greater" (mean(a) > mean(b)) or "less".

    Returns:
        :class:`TTestResult` with ``statistic``, ``pvalue``, ``df`` (floats).
    """
    return _ttest(a, b, alternative, equal_var=False)


def student_ttest(a: Any, b: Any, alternative: Alternative = "two-sided") -> TTestResult:
    """Student's two-sample t-test with a pooled variance (equal variances assumed).

    t = (ā − b̄) / (s_p sqrt(1/n_a + 1/n_b)), df = n_a + n_b − 2, via
    ``scipy.stats.ttest_ind(a, b, equal_var=True)``. Provided to replicate analyses that used it,
    such as Henderson et al. (2018); prefer :func:`welch_ttest` for new comparisons.

    Args:
        a: (n_a,) per-seed scores, n_a ≥ 2, finite.
        b: (n_b,) per-seed scores, n_b ≥ 2, finite.
        alternative: "two-sided", "greater" (mean(a) > mean(b)) or "less".

    Returns:
        :class:`TTestResult` with ``statistic``, ``pvalue``, ``df``.
    """
    return _ttest(a, b, alternative, equal_var=True)


def ks_test(a: Any, b: Any, alternative: Alternative = "two-sided") -> KSTestResult:
    """Two-sample Kolmogorov–Smirnov test: are a and b drawn from the same distribution?

    D = sup_x |F_a(x) − F_b(x)| of the empirical CDFs, via ``scipy.stats.ks_2samp`` (exact
    p-values for small samples). Henderson et al. (2018) report it next to the t-test because it
    is sensitive to differences in shape, not only in mean.

    Args:
        a: (n_a,) per-seed scores, n_a ≥ 2, finite.
        b: (n_b,) per-seed scores, n_b ≥ 2, finite.
        alternative: "two-sided", "less" or "greater" (scipy's convention: "less" means the CDF
            of a lies below that of b somewhere, i.e. a tends to be larger).

    Returns:
        :class:`KSTestResult` with ``statistic`` (D) and ``pvalue``.
    """
    a = _samples(a, "a")
    b = _samples(b, "b")
    alternative = _check_alternative(alternative)
    res = scipy.stats.ks_2samp(a, b, alternative=alternative)
    return KSTestResult(statistic=float(res.statistic), pvalue=float(res.pvalue))


# ----------------------------------------------------------------------------------------
# Bootstrap confidence intervals
# ----------------------------------------------------------------------------------------


def bootstrap_ci(
    x: Any,
    statistic: Callable[..., Any] = np.mean,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: Seed = None,
    method: BootstrapMethod = "percentile",
) -> tuple[float, float]:
    """Bootstrap confidence interval of ``statistic(x)`` (Efron & Tibshirani 1993).

    Resamples x with replacement ``n_resamples`` times via ``scipy.stats.bootstrap`` and forms
    the interval by

    - "percentile": the (1−c)/2 and (1+c)/2 quantiles of the resampled statistics θ*;
    - "basic" (reverse percentile, pivotal): (2θ̂ − q_(1+c)/2, 2θ̂ − q_(1−c)/2);
    - "BCa": bias-corrected and accelerated percentiles (Efron 1987), usually the most accurate
      for skewed statistics; undefined when every value is equal.

    Args:
        x: (n,) per-seed scores, n ≥ 2, finite.
        statistic: maps a 1-D sample to a scalar. If it takes an ``axis`` keyword (np.mean,
            np.median, :func:`iqm`) all resamples are evaluated in one vectorised call.
        n_resamples: number of bootstrap resamples (≥ 1).
        confidence: confidence level in (0, 1).
        seed: int for a reproducible interval, a numpy Generator, or None for fresh entropy.
        method: "percentile", "basic" or "BCa" (case-insensitive).

    Returns:
        (low, high) as floats.
    """
    x = _samples(x, "x")
    _check_statistic(statistic)
    n_resamples, confidence, method = _bootstrap_args(n_resamples, confidence, seed, method)
    if np.ndim(statistic(x)) != 0:
        raise ValueError(
            "`statistic` must return a scalar for a 1-D sample; for vector-valued statistics call "
            "scipy.stats.bootstrap directly"
        )
    low, high = _scipy_bootstrap(
        (x,), statistic, n_resamples=n_resamples, confidence=confidence, seed=seed, method=method, vectorized=None
    )
    return float(low), float(high)


def bootstrap_diff_ci(
    a: Any,
    b: Any,
    statistic: Callable[..., Any] = np.mean,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: Seed = None,
    method: BootstrapMethod = "percentile",
    relative: bool = False,
) -> tuple[float, float]:
    """Bootstrap CI of the difference statistic(a) − statistic(b) between two independent groups.

    Each group is resampled independently (``scipy.stats.bootstrap`` with two samples,
    ``paired=False``), as for two algorithms run on unrelated seeds; this is the bootstrap
    confidence-interval test of Colas et al. (2018, sec. 3): the difference is significant at
    level 1 − c when the interval excludes 0.

    Args:
        a: (n_a,) per-seed scores of A, n_a ≥ 2, finite.
        b: (n_b,) per-seed scores of B, n_b ≥ 2, finite.
        statistic: per-group summary (default the mean); see :func:`bootstrap_ci`.
        n_resamples, confidence, seed, method: as in :func:`bootstrap_ci`.
        relative: if True, the CI of the percent difference 100·(θ_a − θ_b)/|θ_b|, with θ_b
            resampled too; needs statistic(b) ≠ 0.

    Returns:
        (low, high) as floats (in percent when ``relative``).
    """
    a = _samples(a, "a")
    b = _samples(b, "b")
    _check_statistic(statistic)
    n_resamples, confidence, method = _bootstrap_args(n_resamples, confidence, seed, method)
    if not isinstance(relative, bool):
        raise ValueError(f"`relative` must be True or False, got {relative!r}")
    stat = _along_axis(statistic)
    for name, sample in (("a", a), ("b", b)):
        if np.ndim(stat(sample, -1)) != 0:
            raise ValueError(f"`statistic` must return a scalar for the 1-D sample `{name}`")
    if relative and stat(b, -1) == 0:
        raise ValueError(
            "`relative=True` divides by |statistic(b)|, which is 0 here; report the absolute difference "
            "(relative=False) or compare against a baseline with a non-zero score"
        )

    def difference(sample_a: np.ndarray, sample_b: np.ndarray, axis: int = -1) -> np.ndarray:
        theta_a, theta_b = stat(sample_a, axis), stat(sample_b, axis)
        if relative:
            with np.errstate(divide="ignore", invalid="ignore"):
                return 100.0 * (theta_a - theta_b) / np.abs(theta_b)
        return theta_a - theta_b

    low, high = _scipy_bootstrap(
        (a, b), difference, n_resamples=n_resamples, confidence=confidence, seed=seed, method=method, vectorized=True
    )
    return float(low), float(high)


def _matrix_statistic(statistic: Callable[..., Any], m: np.ndarray) -> np.ndarray:
    """Apply a (runs, tasks) → scalar statistic to ``m`` of shape (..., runs, tasks) → (...)."""
    if m.ndim == 2:
        return np.asarray(statistic(m))
    batch_shape = m.shape[:-2]
    if _accepts_axis(statistic):
        try:
            out = np.asarray(statistic(m, axis=(-2, -1)))
        except Exception:  # e.g. a statistic whose axis takes only an int: fall back to the loop
            out = None
        if out is not None and out.shape == batch_shape:
            return out
    flat = m.reshape((-1, *m.shape[-2:]))
    return np.array([statistic(s) for s in flat], dtype=float).reshape(batch_shape)


def _stratified_bootstrap(
    scores: np.ndarray,
    matrix_fn: Callable[[np.ndarray], np.ndarray],
    *,
    n_resamples: int,
    confidence: float,
    seed: Any,
    method: str,
    vector_output: bool,
) -> tuple[Any, Any]:
    """Resample runs independently within each task (one scipy sample per task column).

    ``matrix_fn`` maps (..., runs, tasks) to (...) or, with ``vector_output``, to (..., T).
    """
    columns = tuple(np.ascontiguousarray(scores[:, j]) for j in range(scores.shape[1]))

    def stacked(*cols: np.ndarray, axis: int = -1) -> np.ndarray:
        m = np.stack([np.moveaxis(c, axis, -1) for c in cols], axis=-1)  # (..., runs, tasks)
        out = matrix_fn(m)
        return np.moveaxis(out, -1, 0) if vector_output else out  # scipy wants the output dims first

    batch = max(1, _STRATIFIED_BATCH_ELEMENTS // scores.size)
    return _scipy_bootstrap(
        columns,
        stacked,
        n_resamples=n_resamples,
        confidence=confidence,
        seed=seed,
        method=method,
        vectorized=True,
        batch=batch,
    )


def stratified_bootstrap_ci(
    scores: Any,
    statistic: Callable[..., Any] | None = None,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: Seed = None,
    method: Literal["percentile", "basic"] = "percentile",
) -> tuple[float, float]:
    """Stratified bootstrap CI of an aggregate over a (runs, tasks) score matrix (Agarwal et al. 2021).

    Each resample draws, independently for every task, ``runs`` runs with replacement from that
    task's runs, then applies ``statistic`` to the resampled (runs, tasks) matrix; this is
    rliable's ``StratifiedBootstrap``. Implemented as ``scipy.stats.bootstrap`` with one sample
    per task column (``paired=False``). BCa is not offered: its jackknife removes one run from
    one task, which leaves no rectangular matrix for a general statistic.

    Args:
        scores: (runs, tasks) normalised scores, runs ≥ 2; a 1-D (runs,) array is one task.
        statistic: (runs, tasks) array → scalar; default :func:`iqm`. If it accepts
            ``axis=(-2, -1)`` like numpy reductions, batches of resamples are evaluated in one
            call; otherwise it is called once per resample (slower).
        n_resamples: number of bootstrap resamples (≥ 1).
        confidence: confidence level in (0, 1).
        seed: int for a reproducible interval, a numpy Generator, or None.
        method: "percentile" (rliable's default) or "basic".

    Returns:
        (low, high) as floats.
    """
    scores = _score_matrix(scores, "scores", min_runs=2)
    statistic = iqm if statistic is None else statistic
    _check_statistic(statistic)
    n_resamples, confidence, method = _bootstrap_args(
        n_resamples, confidence, seed, method, allowed=("percentile", "basic")
    )
    if np.ndim(statistic(scores)) != 0:
        raise ValueError("`statistic` must map the (runs, tasks) score matrix to a scalar")
    low, high = _stratified_bootstrap(
        scores,
        lambda m: _matrix_statistic(statistic, m),
        n_resamples=n_resamples,
        confidence=confidence,
        seed=seed,
        method=method,
        vector_output=False,
    )
    return float(low), float(high)


# ----------------------------------------------------------------------------------------
# Power analysis (Colas, Sigaud & Oudeyer 2018)
# ----------------------------------------------------------------------------------------


def _check_power_inputs(
    epsilon: Any, std_a: Any, std_b: Any, alpha: Any, method: Any
) -> tuple[float, float, float, float]:
    if isinstance(epsilon, bool) or not isinstance(epsilon, numbers.Real) or not (np.isfinite(epsilon) and epsilon > 0):
        raise ValueError(
            f"`epsilon` must be a finite difference > 0 in score units, got {epsilon!r}; pass the absolute "
            "size of the effect to detect (the one-sided test looks in its direction)"
        )
    for name, s in (("std_a", std_a), ("std_b", std_b)):
        if isinstance(s, bool) or not isinstance(s, numbers.Real) or not (np.isfinite(s) and s >= 0):
            raise ValueError(f"`{name}` must be a finite standard deviation ≥ 0 (e.g. from pilot seeds), got {s!r}")
    if std_a == 0 and std_b == 0:
        raise ValueError("`std_a` and `std_b` are both 0: with no noise any difference is detected with 1 seed")
    alpha = _open_unit(alpha, "alpha", "the significance level, e.g. 0.05")
    if method not in _POWER_METHODS:
        raise ValueError(
            f"`method` must be 'nct' (noncentral t) or 'shifted-t' (Colas et al.'s formula), got {method!r}"
        )
    return float(epsilon), float(std_a), float(std_b), alpha


def _welch_power(epsilon: float, std_a: float, std_b: float, n: np.ndarray, alpha: float, method: str) -> np.ndarray:
    n = np.asarray(n, dtype=float)
    var_a, var_b = std_a**2, std_b**2
    nu = (n - 1) * (var_a + var_b) ** 2 / (var_a**2 + var_b**2)  # Welch–Satterthwaite, n per group
    delta = epsilon / np.sqrt((var_a + var_b) / n)  # standardised true difference
    t_crit = scipy.stats.t.ppf(1.0 - alpha, nu)
    if method == "nct":
        return scipy.stats.nct.sf(t_crit, nu, delta)
    return scipy.stats.t.sf(t_crit - delta, nu)


def welch_power(
    epsilon: float,
    std_a: float,
    std_b: float,
    n: int,
    alpha: float = 0.05,
    method: PowerMethod = "nct",
) -> float:
    """Power 1 − β of a one-sided Welch t-test to detect a true difference ``epsilon`` with ``n`` seeds per group.

    Following Colas, Sigaud & Oudeyer (2018, sec. 4), with σ_a, σ_b the (assumed known)
    standard deviations of the two algorithms' scores:

        ν = (n − 1)(σ_a² + σ_b²)² / (σ_a⁴ + σ_b⁴)        (Welch–Satterthwaite df)
        δ = ε / sqrt((σ_a² + σ_b²)/n)                    (standardised effect)
        t* = t_{1−α, ν}                                   (one-sided critical value)

    and then, depending on ``method``:

    - "nct" (default): 1 − β = P(T > t*) with T ~ noncentral t(ν, δ), i.e.
      ``scipy.stats.nct.sf(t*, ν, δ)``. This treats the Welch statistic under the alternative
      as noncentral t with the Welch–Satterthwaite df evaluated at the true σ's, the standard
      power approximation; for σ_a = σ_b it is the exact power of Student's test (df 2n − 2).
    - "shifted-t": Colas et al.'s formula β = F_{t,ν}(t* − δ), i.e. the central t distribution
      shifted by δ (their eq. for β and their code's ``compute_beta``).

    Colas et al.'s Example 2 (σ = 1341 and 990, ε = 1382, α = 0.05) gives β = 0.510 (n = 5) and
    0.196 (n = 10) with "shifted-t", 0.486 and 0.193 with "nct"; simulating the test itself
    (normal scores) gives β ≈ 0.50 and 0.19. In simulations of normal scores, "nct" was within
    0.02 of the test's true power for n ≥ 5 and "shifted-t" up to 0.05 below it (conservative);
    at n = 2–3 both can be off by up to ≈ 0.07 ("nct" too high when σ_a ≈ σ_b, because the
    estimated df is smaller than ν; "shifted-t" too low when the σ's differ).

    Args:
        epsilon: true difference of means to detect, > 0, in score units.
        std_a, std_b: standard deviations of the two algorithms' scores, ≥ 0 (not both 0).
        n: seeds per group, integer ≥ 2.
        alpha: significance level of the one-sided test, in (0, 1).
        method: "nct" or "shifted-t" (see above).

    Returns:
        power 1 − β in [α, 1) as a float.
    """
    epsilon, std_a, std_b, alpha = _check_power_inputs(epsilon, std_a, std_b, alpha, method)
    n = _positive_int(n, "n", 2, "a t-test needs at least 2 seeds per group")
    return float(_welch_power(epsilon, std_a, std_b, np.asarray(n), alpha, method))


def seeds_needed(
    epsilon: float,
    std_a: float,
    std_b: float,
    alpha: float = 0.05,
    power: float = 0.8,
    method: PowerMethod = "nct",
    max_n: int = 100_000,
) -> int:
    """Smallest number of seeds per group n ≥ 2 with ``welch_power(epsilon, std_a, std_b, n, alpha) ≥ power``.

    Colas et al. (2018) use power 0.8 (β = 0.2). All n = 2 … max_n are scanned (in growing
    blocks), so the answer is the smallest such n even where power is not monotone in n.

    Args:
        epsilon, std_a, std_b, alpha, method: as in :func:`welch_power`.
        power: required power 1 − β, in (0, 1).
        max_n: give up (ValueError) beyond this many seeds per group.

    Returns:
        n as an int.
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
    raise ValueError(
        f"more than max_n={max_n} seeds per group are needed to reach power {power} for epsilon={epsilon} "
        f"(std_a={std_a}, std_b={std_b}); the effect is tiny relative to the noise: reduce the noise "
        "(e.g. more evaluation episodes per seed), accept a larger epsilon, or raise max_n"
    )


# ----------------------------------------------------------------------------------------
# Aggregates over runs and tasks (Agarwal et al. 2021)
# ----------------------------------------------------------------------------------------


def iqm(scores: Any, axis: int | tuple[int, ...] | None = None) -> float | np.ndarray:
    """Interquartile mean: the mean of the middle 50% of scores (Agarwal et al. 2021).

    ``scipy.stats.trim_mean(scores, 0.25)`` over all entries, as rliable computes it on a
    (runs, tasks) matrix: with N entries, ⌊N/4⌋ are cut from each end of the sorted scores (e.g.
    IQM of 1, …, 8 = mean(3, 4, 5, 6) = 4.5). Robust to outlier runs, less noisy than the median.

    Args:
        scores: array of any shape (typically (runs, tasks)) with ≥ 1 finite entry.
        axis: None (default) pools all entries; an int or tuple of ints pools only those axes and
            returns an array over the rest (so iqm works as a vectorised bootstrap statistic).

    Returns:
        the IQM (float when axis is None or the result is 0-d, else an array).
    """
    arr = _as_float_array(scores, "scores")
    _check_finite(arr, "scores")
    if axis is None:
        if arr.size == 0:
            raise ValueError("`scores` is empty; the IQM needs at least one score")
        return float(scipy.stats.trim_mean(arr, 0.25, axis=None))
    axes = (axis,) if isinstance(axis, numbers.Integral) else axis
    if not isinstance(axes, tuple) or not all(isinstance(a, numbers.Integral) for a in axes):
        raise ValueError(f"`axis` must be None, an int or a tuple of ints, got {axis!r}")
    for a in axes:
        if not -arr.ndim <= a < arr.ndim:
            raise ValueError(f"`axis` {a!r} is out of range for scores with {arr.ndim} dimension(s)")
    axes = tuple(int(a) % arr.ndim for a in axes)
    if len(set(axes)) != len(axes):
        raise ValueError(f"`axis` repeats an axis: {axis!r}")
    moved = np.moveaxis(arr, axes, tuple(range(arr.ndim - len(axes), arr.ndim)))
    pooled = moved.reshape((*moved.shape[: arr.ndim - len(axes)], -1))
    if pooled.shape[-1] == 0:
        raise ValueError("`scores` has no entries along `axis`; the IQM needs at least one score")
    out = scipy.stats.trim_mean(pooled, 0.25, axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def probability_of_improvement(x: Any, y: Any) -> float:
    """Average probability of improvement P(X > Y) of algorithm X over Y (Agarwal et al. 2021).

    For each task m, P(X_m > Y_m) = U_m / (N·K) where U_m is the Mann–Whitney U statistic of X's
    N runs against Y's K runs (``scipy.stats.mannwhitneyu``), i.e. the fraction of run pairs
    (i, j) with x_im > y_jm, ties counting ½. The result is the mean over tasks.

    Args:
        x: (runs_x, tasks) scores of X, runs_x ≥ 1; a 1-D (runs_x,) array is one task.
        y: (runs_y, tasks) scores of Y, runs_y ≥ 1, with the same tasks (columns) as x.

    Returns:
        the average probability of improvement, in [0, 1]; 0.5 means no difference.
    """
    x = _score_matrix(x, "x", min_runs=1)
    y = _score_matrix(y, "y", min_runs=1)
    if x.shape[1] != y.shape[1]:
        raise ValueError(
            f"`x` and `y` must score the same tasks (equal number of columns), got shapes {x.shape} and "
            f"{y.shape}; runs go on axis 0 and may differ in number, tasks go on axis 1"
        )
    u = scipy.stats.mannwhitneyu(x, y, axis=0, method="asymptotic").statistic  # (tasks,) U of x
    return float(np.mean(u / (x.shape[0] * y.shape[0])))


def performance_profile(
    scores: Any,
    taus: Any,
    band: bool = False,
    n_resamples: int = 2_000,
    confidence: float = 0.95,
    seed: Seed = None,
    method: Literal["percentile", "basic"] = "percentile",
) -> PerformanceProfile:
    """Score distribution (performance profile) F̂(τ) = fraction of runs with score > τ (Agarwal et al. 2021).

    For a (runs, tasks) matrix, F̂(τ) = (1/M) Σ_m (1/N) Σ_n 1[x_nm > τ], the fraction of
    run–task pairs above τ (rliable's run-score distribution; cf. Dolan & Moré 2002). With
    ``band=True`` a pointwise confidence band comes from the stratified bootstrap of
    :func:`stratified_bootstrap_ci` (runs resampled within each task), one resample set shared
    by all τ.

    Args:
        scores: (runs, tasks) normalised scores, or (runs,) for one task; runs ≥ 1 (≥ 2 with a band).
        taus: (T,) thresholds (a scalar is one threshold), finite.
        band: also return the bootstrap band ``low``, ``high``.
        n_resamples, confidence, seed: bootstrap settings (used only with ``band``).
        method: "percentile" or "basic" (used only with ``band``).

    Returns:
        :class:`PerformanceProfile` with ``taus`` (T,), ``fraction`` (T,) and ``low``/``high``
        (T,) or None.
    """
    if not isinstance(band, bool):
        raise ValueError(f"`band` must be True or False, got {band!r}")
    scores = _score_matrix(scores, "scores", min_runs=2 if band else 1)
    taus = np.atleast_1d(_as_float_array(taus, "taus"))
    if taus.ndim != 1 or taus.size == 0:
        raise ValueError(f"`taus` must be a non-empty 1-D array of thresholds, got shape {taus.shape}")
    _check_finite(taus, "taus")

    def fraction_above(m: np.ndarray) -> np.ndarray:  # (..., runs, tasks) → (..., T)
        return (m[..., None] > taus).mean(axis=(-3, -2))

    fraction = fraction_above(scores)
    if not band:
        return PerformanceProfile(taus=taus, fraction=fraction)
    n_resamples, confidence, method = _bootstrap_args(
        n_resamples, confidence, seed, method, allowed=("percentile", "basic")
    )
    low, high = _stratified_bootstrap(
        scores,
        fraction_above,
        n_resamples=n_resamples,
        confidence=confidence,
        seed=seed,
        method=method,
        vector_output=True,
    )
    return PerformanceProfile(taus=taus, fraction=fraction, low=np.asarray(low), high=np.asarray(high))
