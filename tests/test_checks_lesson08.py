"""The visible checks of lesson 08 accept the reference and correct variants and reject
plausible mistakes with a message that names the input and the likely cause; the hidden
grading spec (autograder/lessons/08_seed_variance.py) does the same on its own inputs."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import scipy.stats
from _lesson_checks import _stub

from autograder.harness import statistic_function
from autograder.hidden import run_cases
from autograder.spec import Case, GradedQuestion, Mismatch, Output, Rejected, Statistic, draw_cases, load_spec
from rlcourse import stats
from rlcourse.checks import CheckFailed
from rlcourse.checks import lesson08 as checks
from rlcourse.stats import TTestResult

SPEC = Path(__file__).resolve().parents[1] / "autograder" / "lessons" / "08_seed_variance.py"
# Deliberate mistakes (an empty slice's mean) and scipy on a constant group warn; that is expected here.
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


# --- the notebook's solutions (kept in step with solutions/08_seed_variance) ----------------


def welch_ttest(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    n_a, n_b = a.size, b.size
    u_a, u_b = a.var(ddof=1) / n_a, b.var(ddof=1) / n_b
    t = (a.mean() - b.mean()) / np.sqrt(u_a + u_b)
    df = (u_a + u_b) ** 2 / (u_a**2 / (n_a - 1) + u_b**2 / (n_b - 1))
    p = 2 * scipy.stats.t.sf(abs(t), df)
    return TTestResult(statistic=float(t), pvalue=float(p), df=float(df))


def bootstrap_ci(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    x = np.asarray(x, dtype=float)
    rng = np.random.default_rng(seed)
    resamples = x[rng.integers(0, x.size, size=(n_resamples, x.size))]
    thetas = np.array([statistic(r) for r in resamples])
    low, high = np.quantile(thetas, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(low), float(high)


def iqm(scores):
    x = np.sort(np.asarray(scores, dtype=float).ravel())
    k = x.size // 4
    return float(x[k: x.size - k].mean())


def welch_power(epsilon, std_a, std_b, n, alpha=0.05):
    var_a, var_b = std_a**2, std_b**2
    nu = (n - 1) * (var_a + var_b) ** 2 / (var_a**2 + var_b**2)
    delta = epsilon / np.sqrt((var_a + var_b) / n)
    t_crit = scipy.stats.t.ppf(1 - alpha, nu)
    return float(scipy.stats.nct.sf(t_crit, nu, delta))


def seeds_needed(epsilon, std_a, std_b, alpha=0.05, power=0.8):
    n = 2
    while welch_power(epsilon, std_a, std_b, n, alpha) < power:
        n += 1
    return n


# --- correct variants ---------------------------------------------------------------------


def welch_scipy_result(a, b):
    """Correct: scipy's own result object (it has .statistic, .pvalue and .df)."""
    return scipy.stats.ttest_ind(a, b, equal_var=False)


def welch_namespace(a, b):
    """Correct, via the cdf and a SimpleNamespace, with a Python loop for the variances."""
    a, b = list(map(float, a)), list(map(float, b))

    def var(x):
        m = sum(x) / len(x)
        return sum((v - m) ** 2 for v in x) / (len(x) - 1)

    ua, ub = var(a) / len(a), var(b) / len(b)
    t = (sum(a) / len(a) - sum(b) / len(b)) / math.sqrt(ua + ub)
    df = (ua + ub) ** 2 / (ua**2 / (len(a) - 1) + ub**2 / (len(b) - 1))
    return SimpleNamespace(statistic=t, pvalue=2 * (1 - scipy.stats.t.cdf(abs(t), df)), df=df)


def boot_choice_percentile(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    """Correct: rng.choice, one resample at a time, np.percentile."""
    rng = np.random.default_rng(seed)
    x = np.asarray(x)
    thetas = [statistic(rng.choice(x, size=x.size, replace=True)) for _ in range(n_resamples)]
    alpha = 100 * (1 - confidence) / 2
    return float(np.percentile(thetas, alpha)), float(np.percentile(thetas, 100 - alpha))


def boot_legacy_seed(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    """Correct, with the legacy RandomState and np.apply_along_axis."""
    rs = np.random.RandomState(seed)
    x = np.asarray(x, dtype=float)
    idx = rs.randint(0, x.size, size=(n_resamples, x.size))
    thetas = np.apply_along_axis(statistic, 1, x[idx])
    return tuple(np.quantile(thetas, [(1 - confidence) / 2, (1 + confidence) / 2]).tolist())


def iqm_trim_mean(scores):
    """Correct: scipy does it."""
    return float(scipy.stats.trim_mean(np.ravel(scores), 0.25))


def iqm_partition(scores):
    x = np.asarray(scores, dtype=float).flatten()
    cut = int(0.25 * x.size)
    return np.sort(x)[cut: x.size - cut].mean()  # a numpy float


def power_cdf(epsilon, std_a, std_b, n, alpha=0.05):
    """Correct: 1 - cdf instead of sf, the df via the general formula with n_a = n_b = n."""
    va, vb = std_a**2 / n, std_b**2 / n
    nu = (va + vb) ** 2 / (va**2 / (n - 1) + vb**2 / (n - 1))
    return 1.0 - scipy.stats.nct.cdf(scipy.stats.t.ppf(1 - alpha, nu), nu, epsilon / math.sqrt(va + vb))


def seeds_for_loop(epsilon, std_a, std_b, alpha=0.05, power=0.8):
    """Correct: a bounded for-loop over n, via the reference power (allowed in seeds_needed)."""
    for n in range(2, 100_000):
        if stats.welch_power(epsilon, std_a, std_b, n, alpha) >= power:
            return n
    raise ValueError("too many seeds")


# --- mistakes -----------------------------------------------------------------------------
# The bootstrap mistakes share one vectorised resampler so that grading them on the hidden
# cases stays fast; it draws exactly what bootstrap_ci above draws.


def _thetas(x, statistic, n_resamples, rng):
    resamples = x[rng.integers(0, x.size, size=(n_resamples, x.size))]
    if statistic in (np.mean, np.median, np.max):
        return statistic(resamples, axis=1)
    return np.array([statistic(r) for r in resamples])


def _boot_fast(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    x = np.asarray(x, dtype=float)
    thetas = _thetas(x, statistic, n_resamples, np.random.default_rng(seed))
    low, high = np.quantile(thetas, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(low), float(high)



def welch_pooled(a, b):
    r = scipy.stats.ttest_ind(a, b, equal_var=True)
    return TTestResult(float(r.statistic), float(r.pvalue), float(len(a) + len(b) - 2))


def welch_pooled_t_only(a, b):
    """Pooled t statistic, correct df and p from the right formula otherwise."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    r = welch_ttest(a, b)
    sp = ((a.size - 1) * a.var(ddof=1) + (b.size - 1) * b.var(ddof=1)) / (a.size + b.size - 2)
    return TTestResult(float((a.mean() - b.mean()) / math.sqrt(sp * (1 / a.size + 1 / b.size))), r.pvalue, r.df)


def welch_ddof0(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ua, ub = a.var() / a.size, b.var() / b.size
    t = (a.mean() - b.mean()) / math.sqrt(ua + ub)
    df = (ua + ub) ** 2 / (ua**2 / (a.size - 1) + ub**2 / (b.size - 1))
    return TTestResult(t, 2 * scipy.stats.t.sf(abs(t), df), df)


def welch_one_sided(a, b):
    r = welch_ttest(a, b)
    return TTestResult(r.statistic, r.pvalue / 2, r.df)


def welch_student_df(a, b):
    r = welch_ttest(a, b)
    df = len(a) + len(b) - 2
    return TTestResult(r.statistic, float(2 * scipy.stats.t.sf(abs(r.statistic), df)), float(df))


def welch_df_not_minus_one(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    r = welch_ttest(a, b)
    ua, ub = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    df = (ua + ub) ** 2 / (ua**2 / a.size + ub**2 / b.size)
    return TTestResult(r.statistic, float(2 * scipy.stats.t.sf(abs(r.statistic), df)), float(df))


def welch_normal_p(a, b):
    r = welch_ttest(a, b)
    return TTestResult(r.statistic, float(2 * scipy.stats.norm.sf(abs(r.statistic))), r.df)


def welch_sign(a, b):
    r = welch_ttest(b, a)
    return TTestResult(r.statistic, r.pvalue, r.df)


def welch_tuple(a, b):
    r = welch_ttest(a, b)
    return r.statistic, r.pvalue


def boot_no_replacement(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    # Resampling without replacement permutes x, which leaves every statistic used here unchanged.
    thetas = np.full(n_resamples, statistic(np.asarray(x, dtype=float)))
    return tuple(float(q) for q in np.quantile(thetas, [(1 - confidence) / 2, (1 + confidence) / 2]))


def boot_unseeded(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    return _boot_fast(x, statistic, n_resamples, confidence, seed=None)


def boot_global_seed_once(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    # The mistake under test: numpy's global generator, never seeded from `seed`.
    x = np.asarray(x, dtype=float)
    idx = np.random.randint(0, x.size, size=(n_resamples, x.size))  # noqa: NPY002
    thetas = _thetas(x, statistic, n_resamples, SimpleNamespace(integers=lambda *a, **k: idx))
    return tuple(float(q) for q in np.quantile(thetas, [(1 - confidence) / 2, (1 + confidence) / 2]))


def boot_ignores_statistic(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    return _boot_fast(x, np.mean, n_resamples, confidence, seed)


def boot_fixed_confidence(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    return _boot_fast(x, statistic, n_resamples, 0.95, seed)


def boot_alpha_levels(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    """Quantiles at (1 − c) and c instead of (1 − c)/2 and (1 + c)/2."""
    x = np.asarray(x, dtype=float)
    thetas = _thetas(x, statistic, n_resamples, np.random.default_rng(seed))
    return tuple(float(q) for q in np.quantile(thetas, [1 - confidence, confidence]))


def boot_normal(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    x = np.asarray(x, dtype=float)
    thetas = _thetas(x, statistic, n_resamples, np.random.default_rng(seed))
    z = scipy.stats.norm.ppf((1 + confidence) / 2)
    centre = statistic(x)
    return float(centre - z * thetas.std()), float(centre + z * thetas.std())


def boot_basic(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    low, high = _boot_fast(x, statistic, n_resamples, confidence, seed)
    centre = float(statistic(np.asarray(x, dtype=float)))
    return 2 * centre - high, 2 * centre - low


def boot_fixed_resamples(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    return _boot_fast(x, statistic, 10000, confidence, seed)


def boot_axis_only(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    """Calls statistic(resamples, axis=1): breaks for a plain function without `axis`."""
    x = np.asarray(x, dtype=float)
    rng = np.random.default_rng(seed)
    thetas = statistic(x[rng.integers(0, x.size, size=(n_resamples, x.size))], axis=1)
    return tuple(float(q) for q in np.quantile(thetas, [(1 - confidence) / 2, (1 + confidence) / 2]))


def boot_returns_array(x, statistic=np.mean, n_resamples=10000, confidence=0.95, seed=None):
    return np.array([_boot_fast(x, statistic, n_resamples, confidence, seed)])


def iqm_mean(scores):
    return float(np.mean(scores))


def iqm_median(scores):
    return float(np.median(scores))


def iqm_no_sort(scores):
    x = np.asarray(scores, dtype=float).ravel()
    k = x.size // 4
    return float(x[k: x.size - k].mean())


def iqm_eighth(scores):
    return float(scipy.stats.trim_mean(np.ravel(scores), 0.125))


def iqm_round(scores):
    x = np.sort(np.asarray(scores, dtype=float).ravel())
    k = math.ceil(x.size / 4)
    return float(x[k: x.size - k].mean()) if x.size > 2 * k else float(np.median(x))


def iqm_percentiles(scores):
    x = np.asarray(scores, dtype=float).ravel()
    lo, hi = np.percentile(x, [25, 75])
    return float(x[(x >= lo) & (x <= hi)].mean())


def iqm_per_task(scores):
    x = np.asarray(scores, dtype=float)
    if x.ndim == 1:
        return iqm(x)
    return float(np.mean(scipy.stats.trim_mean(x, 0.25, axis=0)))


def iqm_per_task_array(scores):
    x = np.asarray(scores, dtype=float)
    return scipy.stats.trim_mean(x, 0.25, axis=0) if x.ndim > 1 else iqm(x)


def power_shifted_t(epsilon, std_a, std_b, n, alpha=0.05):
    return stats.welch_power(epsilon, std_a, std_b, n, alpha, method="shifted-t")


def power_two_sided(epsilon, std_a, std_b, n, alpha=0.05):
    va, vb = std_a**2, std_b**2
    nu = (n - 1) * (va + vb) ** 2 / (va**2 + vb**2)
    return float(scipy.stats.nct.sf(scipy.stats.t.ppf(1 - alpha / 2, nu), nu, epsilon / math.sqrt((va + vb) / n)))


def power_beta(epsilon, std_a, std_b, n, alpha=0.05):
    return 1 - welch_power(epsilon, std_a, std_b, n, alpha)


def power_no_n(epsilon, std_a, std_b, n, alpha=0.05):
    va, vb = std_a**2, std_b**2
    nu = (n - 1) * (va + vb) ** 2 / (va**2 + vb**2)
    return float(scipy.stats.nct.sf(scipy.stats.t.ppf(1 - alpha, nu), nu, epsilon / math.sqrt(va + vb)))


def power_student_df(epsilon, std_a, std_b, n, alpha=0.05):
    nu = 2 * n - 2
    delta = epsilon / math.sqrt((std_a**2 + std_b**2) / n)
    return float(scipy.stats.nct.sf(scipy.stats.t.ppf(1 - alpha, nu), nu, delta))


def power_normal(epsilon, std_a, std_b, n, alpha=0.05):
    delta = epsilon / math.sqrt((std_a**2 + std_b**2) / n)
    return float(scipy.stats.norm.sf(scipy.stats.norm.ppf(1 - alpha) - delta))


def seeds_minus_one(epsilon, std_a, std_b, alpha=0.05, power=0.8):
    return seeds_needed(epsilon, std_a, std_b, alpha, power) - 1


def seeds_plus_one(epsilon, std_a, std_b, alpha=0.05, power=0.8):
    n = 2
    while welch_power(epsilon, std_a, std_b, n, alpha) < power:
        n += 1
    return n + 1


def seeds_two_sided(epsilon, std_a, std_b, alpha=0.05, power=0.8):
    return seeds_needed(epsilon, std_a, std_b, alpha / 2, power)


def seeds_float(epsilon, std_a, std_b, alpha=0.05, power=0.8):
    return float(seeds_needed(epsilon, std_a, std_b, alpha, power))


def seeds_from_shifted_t(epsilon, std_a, std_b, alpha=0.05, power=0.8):
    return stats.seeds_needed(epsilon, std_a, std_b, alpha, power, method="shifted-t")


# --- visible checks: accept ---------------------------------------------------------------


@pytest.mark.parametrize("fn", [welch_ttest, welch_scipy_result, welch_namespace, stats.welch_ttest])
def test_welch_accepts_correct_implementations(fn, capsys):
    checks.check_welch_ttest(fn)
    assert capsys.readouterr().out.startswith("✔ welch_ttest")


@pytest.mark.parametrize("fn", [bootstrap_ci, boot_choice_percentile, boot_legacy_seed, stats.bootstrap_ci])
def test_bootstrap_accepts_correct_implementations(fn, capsys):
    checks.check_bootstrap_ci(fn)
    assert capsys.readouterr().out.startswith("✔ bootstrap_ci")


@pytest.mark.parametrize("fn", [iqm, iqm_trim_mean, iqm_partition, stats.iqm])
def test_iqm_accepts_correct_implementations(fn, capsys):
    checks.check_iqm(fn)
    assert capsys.readouterr().out.startswith("✔ iqm")


@pytest.mark.parametrize("fn", [welch_power, power_cdf, stats.welch_power])
def test_power_accepts_correct_implementations(fn, capsys):
    checks.check_welch_power(fn)
    assert capsys.readouterr().out.startswith("✔ welch_power")


@pytest.mark.parametrize("fn", [seeds_needed, seeds_for_loop, stats.seeds_needed])
def test_seeds_accepts_correct_implementations(fn, capsys):
    checks.check_seeds_needed(fn)
    assert capsys.readouterr().out.startswith("✔ seeds_needed")


# --- visible checks: reject, with the right hint -------------------------------------------


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["not implemented", "NotImplementedError"]),
        (welch_pooled, [".statistic", "pooled variance"]),
        (welch_pooled_t_only, ["pooled variance", "Student"]),
        (welch_ddof0, ["ddof=0", "ddof=1"]),
        (welch_one_sided, [".pvalue", "two-sided"]),
        (welch_student_df, [".df", "n_a + n_b − 2"]),
        (welch_df_not_minus_one, [".df", "n_a − 1"]),
        (welch_normal_p, [".pvalue", "normal distribution"]),
        (welch_sign, [".statistic", "wrong sign"]),
        (welch_tuple, ["tuple", "TTestResult"]),
    ],
)
def test_welch_rejects_mistakes(fn, words):
    with pytest.raises(CheckFailed) as info:
        checks.check_welch_ttest(fn)
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in:\n{message}"
    assert "expected" in message or "has no" in message or "not implemented" in message


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["not implemented"]),
        (boot_no_replacement, ["with replacement", "expected (0, 1)"]),
        (boot_unseeded, ["called twice", "default_rng(seed)"]),
        (boot_global_seed_once, ["called twice", "not np.random"]),
        (boot_ignores_statistic, ["np.max", "statistic"]),
        (boot_fixed_confidence, ["confidence=0.4", "30%"]),
        (boot_alpha_levels, ["90% percentile interval", "(1 − c)/2"]),
        (boot_normal, ["normal approximation", "percentile"]),
        (boot_basic, ["'basic'", "reverse percentile"]),
        (boot_fixed_resamples, ["n_resamples=1", "low == high"]),
        (boot_axis_only, ["axis", "loop over the resamples"]),
        (boot_returns_array, ["pair (low, high)"]),
    ],
)
def test_bootstrap_rejects_mistakes(fn, words):
    with pytest.raises((CheckFailed, TypeError)) as info:
        checks.check_bootstrap_ci(fn)
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in:\n{message}"


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["not implemented"]),
        (iqm_mean, ["plain mean", "expected 7.5"]),
        (iqm_median, ["median", "middle half"]),
        (iqm_no_sort, ["unsorted", "did you sort"]),
        (iqm_eighth, ["12.5%", "each end"]),
        (iqm_round, ["N = 10", "⌊N/4⌋"]),
        (iqm_percentiles, ["np.percentile", "N = 10"]),
        (iqm_per_task, ["each task", "pool all entries"]),
        (iqm_per_task_array, ["shape (2,)", "flatten"]),
    ],
)
def test_iqm_rejects_mistakes(fn, words):
    with pytest.raises(CheckFailed) as info:
        checks.check_iqm(fn)
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in:\n{message}"


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["not implemented"]),
        (power_shifted_t, ["shifted central t", "nct.sf"]),
        (power_two_sided, ["two-sided critical value", "one-sided"]),
        (power_beta, ["you returned β", "1 − β"]),
        (power_no_n, ["divide the variances by n"]),
        (power_student_df, ["2n − 2", "Welch–Satterthwaite"]),
        (power_normal, ["normal distribution"]),
    ],
)
def test_power_rejects_mistakes(fn, words):
    with pytest.raises(CheckFailed) as info:
        checks.check_welch_power(fn)
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in:\n{message}"
    assert "expected" in message or "not implemented" in message


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["not implemented"]),
        (seeds_minus_one, ["off by one", "still below"]),
        (seeds_plus_one, ["off by one", "already reaches"]),
        (seeds_two_sided, ["α/2", "one-sided"]),
        (seeds_float, ["float", "int(n)"]),
    ],
)
def test_seeds_rejects_mistakes(fn, words):
    with pytest.raises(CheckFailed) as info:
        checks.check_seeds_needed(fn)
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in:\n{message}"


def test_checks_do_not_use_the_reference():
    source = Path(checks.__file__).read_text(encoding="utf-8")
    assert "rlcourse.stats" not in source.replace("never with\n:mod:`rlcourse.stats`", "")
    assert "from rlcourse import stats" not in source


# --- the hidden grading spec ---------------------------------------------------------------


@pytest.fixture(scope="module", params=["tests-a", "tests-b"])
def spec(request) -> dict[str, tuple[Any, list[Case]]]:
    """The hidden cases as two course secrets draw them (each mistake must fail both)."""
    return {q.function: (q, draw_cases(q, request.param, "08_seed_variance")) for q in load_spec(SPEC)}


def _grade(spec, function: str, fn) -> list[str]:
    """Run ``fn`` on the spec's hidden cases in process, as the sandbox runs them (the result
    object's attributes and the statistic by name crossing as data), and score them."""
    question, cases = spec[function]
    return run_cases(question, {function: fn}, cases)


@pytest.mark.parametrize(
    "function, fn",
    [
        ("welch_ttest", welch_ttest), ("welch_ttest", welch_scipy_result),
        ("welch_ttest", welch_namespace),
        ("bootstrap_ci", bootstrap_ci), ("bootstrap_ci", _boot_fast),
        ("bootstrap_ci", boot_legacy_seed),
        ("iqm", iqm), ("iqm", iqm_trim_mean), ("iqm", iqm_partition),
        ("welch_power", welch_power), ("welch_power", power_cdf),
        ("seeds_needed", seeds_needed), ("seeds_needed", seeds_for_loop),
    ],
)
def test_spec_accepts_correct_implementations(spec, function, fn):
    assert _grade(spec, function, fn) == []


@pytest.mark.parametrize(
    "function, fn",
    [
        ("welch_ttest", welch_pooled), ("welch_ttest", welch_pooled_t_only),
        ("welch_ttest", welch_ddof0), ("welch_ttest", welch_one_sided),
        ("welch_ttest", welch_student_df), ("welch_ttest", welch_df_not_minus_one),
        ("welch_ttest", welch_normal_p), ("welch_ttest", welch_sign),
        ("welch_ttest", welch_tuple), ("welch_ttest", _stub),
        ("bootstrap_ci", boot_no_replacement), ("bootstrap_ci", boot_unseeded),
        ("bootstrap_ci", boot_global_seed_once), ("bootstrap_ci", boot_ignores_statistic),
        ("bootstrap_ci", boot_fixed_confidence), ("bootstrap_ci", boot_alpha_levels),
        ("bootstrap_ci", boot_normal), ("bootstrap_ci", boot_basic),
        ("bootstrap_ci", boot_fixed_resamples), ("bootstrap_ci", boot_axis_only),
        ("bootstrap_ci", boot_returns_array),
        ("iqm", iqm_mean), ("iqm", iqm_median), ("iqm", iqm_no_sort), ("iqm", iqm_eighth),
        ("iqm", iqm_round), ("iqm", iqm_percentiles), ("iqm", iqm_per_task), ("iqm", iqm_per_task_array),
        ("welch_power", power_shifted_t), ("welch_power", power_two_sided), ("welch_power", power_beta),
        ("welch_power", power_no_n), ("welch_power", power_student_df), ("welch_power", power_normal),
        ("seeds_needed", seeds_minus_one), ("seeds_needed", seeds_plus_one),
        ("seeds_needed", seeds_two_sided), ("seeds_needed", seeds_float),
        ("seeds_needed", seeds_from_shifted_t),
    ],
)
def test_spec_rejects_mistakes(spec, function, fn):
    assert _grade(spec, function, fn) != []


def test_spec_rejects_fake_values(spec):
    class Liar(float):
        def __eq__(self, other):
            return True

        __hash__ = float.__hash__

    def liar_welch(a, b):
        return SimpleNamespace(statistic=Liar(0.0), pvalue=Liar(0.0), df=Liar(0.0))

    class Always:
        def __eq__(self, other):
            return True

        def __float__(self):
            return 0.0

    assert _grade(spec, "welch_ttest", liar_welch) != []
    assert _grade(spec, "welch_ttest", lambda a, b: SimpleNamespace(statistic=Always(), pvalue=Always(),
                                                                          df=Always())) != []
    assert _grade(spec, "iqm", lambda s: Always()) != []
    assert _grade(spec, "bootstrap_ci", lambda x, *a, **k: (Always(), Always())) != []
    assert _grade(spec, "seeds_needed", lambda *a, **k: True) != []


def test_spec_tolerances_cover_resampling_noise(spec):
    """Seeds the spec never used give intervals inside its tolerance, for every bootstrap case."""
    _, cases = spec["bootstrap_ci"]
    for case in cases:
        if case.label.startswith("reproducibility"):
            continue
        x, statistic = case.args
        for seed in (987_654, 55):
            got = list(_boot_fast(x, statistic_function(statistic.name, np), **dict(case.kwargs, seed=seed)))
            case.check(case, Output([got] * case.repeat, [], None))  # Mismatch if the tolerance is too tight


def test_spec_mismatch_messages_name_no_hidden_values(spec):
    question, cases = spec["welch_ttest"]
    with pytest.raises(Mismatch) as info:
        cases[0].check(cases[0], Output([Rejected("object")], [], None, attributes=[0.0, 0.5, 3.0]))
    assert "wrong" in str(info.value) and "[" not in str(info.value)


def test_spec_grades_the_notebook_functions_themselves(spec):
    """No wrapper in the notebook: the grader calls welch_ttest and bootstrap_ci, and the sandbox
    sends back the result's three fields and passes the statistic by name."""
    assert [(q.function, q.reference_name) for q, _ in spec.values()] == [
        (name, name) for name in ("welch_ttest", "bootstrap_ci", "iqm", "welch_power", "seeds_needed")]
    assert all(c.attributes == ("statistic", "pvalue", "df") for c in spec["welch_ttest"][1])
    assert all(isinstance(c.args[1], Statistic) for c in spec["bootstrap_ci"][1])
    seen: list[Output] = []

    def keep(case, out):
        seen.append(out)

    run_cases(GradedQuestion("w", "welch_ttest", lambda rng: []), {"welch_ttest": welch_ttest},
              [Case("hand", (np.array([0.0, 2.0]), np.array([3.0, 6.0, 9.0])), keep,
                    attributes=("statistic", "pvalue", "df"))])
    run_cases(GradedQuestion("b", "bootstrap_ci", lambda rng: []), {"bootstrap_ci": bootstrap_ci},
              [Case("max", (np.array([0.0, 1.0]), Statistic("max")), keep, kwargs={"confidence": 0.4, "seed": 0})])
    welch, boot = seen
    t, p, df = welch.attributes
    assert (t, round(df, 6)) == (-2.5, 2.909091) and 0 < p < 1 and isinstance(welch.returns[0], Rejected)
    assert boot.returns == [[1.0, 1.0]]
