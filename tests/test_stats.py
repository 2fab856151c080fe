"""Tests for rlcourse.stats: agreement with scipy and with formulas written out by hand, the
published numbers of Colas et al. (2018) and R's power.t.test, hand-computed rliable-style
examples, a seeded bootstrap coverage simulation, and every validation error."""

from __future__ import annotations

import itertools
import warnings
from collections import namedtuple

import numpy as np
import pytest
import scipy.stats

from rlcourse import stats

# Colas, Sigaud & Oudeyer (2018), Example 2: two algorithms' final performances.
COLAS_MEANS = (3523.0, 4905.0)
COLAS_STD_A, COLAS_STD_B = 1341.0, 990.0
COLAS_EPSILON = COLAS_MEANS[1] - COLAS_MEANS[0]  # 1382


def _pair(seed: int = 0, n_a: int = 12, n_b: int = 7) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(1.0, 1.0, n_a), rng.normal(0.0, 2.5, n_b)


# ----------------------------------------------------------------------------------------
# t-tests and KS
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("alternative", ["two-sided", "greater", "less"])
def test_welch_ttest_matches_scipy_and_the_formula(alternative):
    a, b = _pair()
    res = stats.welch_ttest(a, b, alternative=alternative)
    ref = scipy.stats.ttest_ind(a, b, equal_var=False, alternative=alternative)
    assert res.statistic == pytest.approx(ref.statistic, rel=1e-12)
    assert res.pvalue == pytest.approx(ref.pvalue, rel=1e-12)
    assert res.df == pytest.approx(ref.df, rel=1e-12)

    # Written out: t = (ā − b̄)/sqrt(s_a²/n_a + s_b²/n_b), Welch–Satterthwaite df.
    ua, ub = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    t = (a.mean() - b.mean()) / np.sqrt(ua + ub)
    df = (ua + ub) ** 2 / (ua**2 / (a.size - 1) + ub**2 / (b.size - 1))
    p = {
        "two-sided": 2 * scipy.stats.t.sf(abs(t), df),
        "greater": scipy.stats.t.sf(t, df),
        "less": scipy.stats.t.cdf(t, df),
    }[alternative]
    assert (res.statistic, res.pvalue, res.df) == pytest.approx((t, p, df), rel=1e-10)
    assert isinstance(res.df, float) and 6 <= res.df <= a.size + b.size - 2


def test_welch_ttest_unpacks_like_scipy():
    a, b = _pair(1)
    t, p = stats.welch_ttest(a, b)
    ref_t, ref_p = scipy.stats.ttest_ind(a, b, equal_var=False)
    assert (t, p) == pytest.approx((ref_t, ref_p), rel=1e-12)


def test_welch_ttest_computes_df_when_scipy_result_lacks_it(monkeypatch):
    a, b = _pair(2)
    expected = scipy.stats.ttest_ind(a, b, equal_var=False)
    old_result = namedtuple("Ttest_indResult", ["statistic", "pvalue"])  # scipy < 1.11 had no .df
    real = scipy.stats.ttest_ind
    monkeypatch.setattr(scipy.stats, "ttest_ind", lambda *args, **kw: old_result(*real(*args, **kw)[:2]))
    res = stats.welch_ttest(a, b)
    assert res.df == pytest.approx(expected.df, rel=1e-12)
    assert stats.student_ttest(a, b).df == a.size + b.size - 2


def test_student_ttest_matches_scipy_and_pooled_formula():
    a, b = _pair(3)
    res = stats.student_ttest(a, b, alternative="greater")
    ref = scipy.stats.ttest_ind(a, b, equal_var=True, alternative="greater")
    assert (res.statistic, res.pvalue) == pytest.approx((ref.statistic, ref.pvalue), rel=1e-12)
    assert res.df == a.size + b.size - 2
    sp2 = ((a.size - 1) * a.var(ddof=1) + (b.size - 1) * b.var(ddof=1)) / (a.size + b.size - 2)
    t = (a.mean() - b.mean()) / np.sqrt(sp2 * (1 / a.size + 1 / b.size))
    assert res.statistic == pytest.approx(t, rel=1e-10)
    # Unequal spreads and sizes: the two tests really differ.
    assert abs(res.pvalue - stats.welch_ttest(a, b, alternative="greater").pvalue) > 1e-3


def test_welch_satterthwaite_df_special_cases():
    # Equal n: Colas et al.'s (n − 1)(s_a² + s_b²)² / (s_a⁴ + s_b⁴).
    n, va, vb = 7, 4.0, 9.0
    assert stats.welch_satterthwaite_df(va, vb, n, n) == pytest.approx((n - 1) * (va + vb) ** 2 / (va**2 + vb**2))
    # Equal variances and sizes: 2n − 2; one variance dominant: → n − 1 of that group.
    assert stats.welch_satterthwaite_df(2.0, 2.0, 10, 10) == pytest.approx(18.0)
    assert stats.welch_satterthwaite_df(5.0, 0.0, 6, 40) == pytest.approx(5.0)


def test_ks_test_matches_scipy_and_exact_small_case():
    a, b = _pair(4, 15, 11)
    res = stats.ks_test(a, b)
    ref = scipy.stats.ks_2samp(a, b)
    assert (res.statistic, res.pvalue) == pytest.approx((ref.statistic, ref.pvalue), rel=1e-12)
    # Disjoint samples of 3 and 3: D = 1, exact two-sided p = 2 / C(6, 3) = 0.1.
    d, p = stats.ks_test([0.0, 1.0, 2.0], [10.0, 11.0, 12.0])
    assert d == 1.0
    assert p == pytest.approx(0.1, rel=1e-9)
    assert stats.ks_test(a, b, alternative="less").pvalue == pytest.approx(
        scipy.stats.ks_2samp(a, b, alternative="less").pvalue, rel=1e-12
    )


# ----------------------------------------------------------------------------------------
# Bootstrap confidence intervals
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["percentile", "basic", "BCa"])
def test_bootstrap_ci_matches_scipy_and_is_reproducible(method):
    x = np.random.default_rng(5).exponential(2.0, 25)
    low, high = stats.bootstrap_ci(x, n_resamples=3000, seed=7, method=method)
    ref = scipy.stats.bootstrap(
        (x,), np.mean, n_resamples=3000, method=method, rng=np.random.default_rng(7), paired=False
    ).confidence_interval
    assert (low, high) == pytest.approx((ref.low, ref.high), rel=1e-12)
    assert stats.bootstrap_ci(x, n_resamples=3000, seed=7, method=method) == (low, high)
    assert stats.bootstrap_ci(x, n_resamples=3000, seed=8, method=method) != (low, high)
    assert low < x.mean() < high


def test_bootstrap_basic_is_the_reflected_percentile_interval():
    x = np.random.default_rng(6).gamma(1.5, 3.0, 30)  # skewed, so the two intervals differ
    p_low, p_high = stats.bootstrap_ci(x, n_resamples=2000, seed=3, method="percentile")
    b_low, b_high = stats.bootstrap_ci(x, n_resamples=2000, seed=3, method="basic")
    theta = x.mean()
    assert (b_low, b_high) == pytest.approx((2 * theta - p_high, 2 * theta - p_low), rel=1e-12)
    assert abs(b_low - p_low) > 1e-3
    bca = stats.bootstrap_ci(x, n_resamples=2000, seed=3, method="bca")  # case-insensitive
    assert abs(bca[0] - p_low) > 1e-3


def test_bootstrap_percentile_interval_approximates_the_normal_interval():
    # For the mean of a large sample the percentile interval ≈ x̄ ± z σ̂/√n (plug-in σ̂).
    x = np.random.default_rng(9).normal(10.0, 3.0, 400)
    low, high = stats.bootstrap_ci(x, n_resamples=4000, seed=0)
    half = scipy.stats.norm.ppf(0.975) * x.std() / np.sqrt(x.size)
    assert low == pytest.approx(x.mean() - half, abs=0.05 * half)
    assert high == pytest.approx(x.mean() + half, abs=0.05 * half)
    low90, high90 = stats.bootstrap_ci(x, n_resamples=4000, seed=0, confidence=0.9)
    assert high90 - low90 == pytest.approx(
        (high - low) * scipy.stats.norm.ppf(0.95) / scipy.stats.norm.ppf(0.975), rel=0.05
    )


def test_bootstrap_statistic_without_axis_gives_the_same_interval():
    x = np.random.default_rng(10).normal(size=15)
    vectorised = stats.bootstrap_ci(x, np.median, n_resamples=500, seed=1)
    looped = stats.bootstrap_ci(x, lambda v: float(np.median(v)), n_resamples=500, seed=1)
    assert looped == vectorised
    assert stats.bootstrap_ci(x, stats.iqm, n_resamples=500, seed=1) == stats.bootstrap_ci(
        x, lambda v: stats.iqm(v), n_resamples=500, seed=1
    )


@pytest.mark.parametrize(("n", "expected"), [(20, 0.930), (50, 0.944)])
def test_bootstrap_ci_covers_the_true_mean(n, expected):
    """300 seeded normal samples; count how often the 95% percentile CI covers the true mean.

    The percentile interval of a mean is slightly too narrow in small samples (plug-in σ̂ and
    normal quantiles; Efron & Tibshirani 1993, ch. 13): its coverage is ≈ 0.930 at n = 20 and
    ≈ 0.944 at n = 50 (4,000-sample simulations). The observed fraction must lie within 3
    binomial standard errors of that, and at n = 50 also of the nominal 0.95.
    """
    rng = np.random.default_rng(2024)
    sims, mu = 300, 3.0
    covered = 0
    for _ in range(sims):
        x = rng.normal(mu, 2.0, n)
        low, high = stats.bootstrap_ci(x, n_resamples=2000, seed=rng)
        covered += low <= mu <= high
    coverage = covered / sims
    tol = 3 * np.sqrt(expected * (1 - expected) / sims)
    assert abs(coverage - expected) <= tol
    if n == 50:
        assert abs(coverage - 0.95) <= 3 * np.sqrt(0.95 * 0.05 / sims)


def test_bootstrap_ci_confidence_level_controls_coverage():
    # A 50% interval must cover about half the time (≈ 0.48 at n = 20), far from 0.95.
    rng = np.random.default_rng(77)
    sims = 300
    covered = sum(
        lo <= 0.0 <= hi
        for lo, hi in (
            stats.bootstrap_ci(rng.normal(0.0, 1.0, 20), n_resamples=1000, confidence=0.5, seed=rng)
            for _ in range(sims)
        )
    )
    assert abs(covered / sims - 0.48) <= 3 * np.sqrt(0.25 / sims)


def test_bootstrap_diff_ci_matches_two_sample_scipy_bootstrap():
    a, b = _pair(11, 10, 14)
    low, high = stats.bootstrap_diff_ci(a, b, n_resamples=2000, seed=4)

    def diff(x, y, axis=-1):
        return x.mean(axis=axis) - y.mean(axis=axis)

    ref = scipy.stats.bootstrap(
        (a, b), diff, n_resamples=2000, method="percentile", paired=False, rng=np.random.default_rng(4)
    ).confidence_interval
    assert (low, high) == pytest.approx((ref.low, ref.high), rel=1e-12)
    assert low < a.mean() - b.mean() < high

    def rel(x, y, axis=-1):
        return 100 * (x.mean(axis=axis) - y.mean(axis=axis)) / np.abs(y.mean(axis=axis))

    b_shifted = b + 10.0
    ref_rel = scipy.stats.bootstrap(
        (a, b_shifted), rel, n_resamples=2000, method="BCa", paired=False, rng=np.random.default_rng(4)
    ).confidence_interval
    got = stats.bootstrap_diff_ci(a, b_shifted, n_resamples=2000, seed=4, method="BCa", relative=True)
    assert got == pytest.approx((ref_rel.low, ref_rel.high), rel=1e-12)


def test_bootstrap_diff_ci_resamples_groups_independently():
    x = np.random.default_rng(12).normal(0.0, 1.0, 30)
    # Paired resampling of identical groups would give a difference of exactly 0 every time.
    low, high = stats.bootstrap_diff_ci(x, x, n_resamples=4000, seed=0)
    one_low, one_high = stats.bootstrap_ci(x, n_resamples=4000, seed=0)
    assert low < 0 < high
    assert (high - low) == pytest.approx(np.sqrt(2) * (one_high - one_low), rel=0.08)


def test_bootstrap_diff_ci_relative_is_percent_of_baseline():
    a = np.random.default_rng(13).normal(6.0, 1.0, 12)
    b = np.full(8, 4.0)  # constant baseline: percent difference = 25 × absolute difference
    absolute = stats.bootstrap_diff_ci(a, b, n_resamples=2000, seed=5)
    percent = stats.bootstrap_diff_ci(a, b, n_resamples=2000, seed=5, relative=True)
    assert percent == pytest.approx((25 * absolute[0], 25 * absolute[1]), rel=1e-12)
    assert percent[0] < 100 * (a.mean() - 4.0) / 4.0 < percent[1]


# ----------------------------------------------------------------------------------------
# rliable-style aggregates
# ----------------------------------------------------------------------------------------


def test_iqm_hand_examples():
    assert stats.iqm(np.arange(1, 9)) == 4.5  # cut 2 each side → mean(3, 4, 5, 6)
    assert stats.iqm([1, 2, 3, 4, 5, 6, 7, 1000]) == 4.5  # robust to an outlier run
    assert stats.iqm(np.arange(1, 11)) == 5.5  # ⌊10/4⌋ = 2 cut each side → mean(3..8)
    m = np.random.default_rng(0).permutation(np.arange(1.0, 9.0)).reshape(2, 4)
    assert stats.iqm(m) == 4.5  # pooled over all entries, not per column
    x = np.random.default_rng(1).normal(size=(5, 7))
    assert stats.iqm(x) == pytest.approx(scipy.stats.trim_mean(x.ravel(), 0.25))


def test_iqm_axis_pools_only_those_axes():
    batch = np.random.default_rng(2).normal(size=(6, 5, 3))
    np.testing.assert_allclose(stats.iqm(batch, axis=(-2, -1)), [stats.iqm(b) for b in batch], rtol=1e-12)
    np.testing.assert_allclose(stats.iqm(batch, axis=(0, 2)), [stats.iqm(batch[:, j]) for j in range(5)], rtol=1e-12)
    np.testing.assert_allclose(stats.iqm(np.arange(16.0).reshape(2, 8), axis=1), [3.5, 11.5])


def test_probability_of_improvement_by_hand_with_ties():
    x = np.array([[3.0, 1.0], [5.0, 2.0]])  # (runs_x=2, tasks=2)
    y = np.array([[3.0, 0.0], [1.0, 2.0], [4.0, 4.0]])  # (runs_y=3, tasks=2)
    # Task 0: x 3 vs y {3, 1, 4}: ½ + 1 + 0; x 5: 1 + 1 + 1 → 4.5 / 6 = 0.75.
    # Task 1: x 1 vs y {0, 2, 4}: 1 + 0 + 0; x 2: 1 + ½ + 0 → 2.5 / 6.
    expected = (4.5 / 6 + 2.5 / 6) / 2
    assert stats.probability_of_improvement(x, y) == pytest.approx(expected, abs=1e-12)
    assert stats.probability_of_improvement(y, x) == pytest.approx(1 - expected, abs=1e-12)
    assert stats.probability_of_improvement([1.0, 1.0], [1.0, 1.0]) == 0.5  # all ties
    assert stats.probability_of_improvement([2.0, 3.0], [0.0, 1.0, 1.5]) == 1.0  # 1-D = one task


def test_probability_of_improvement_matches_pairwise_loop():
    rng = np.random.default_rng(14)
    x = rng.integers(0, 5, size=(6, 4)).astype(float)  # integer scores: plenty of ties
    y = rng.integers(0, 5, size=(9, 4)).astype(float)
    per_task = []
    for m in range(4):
        wins = sum(1.0 if xi > yj else 0.5 if xi == yj else 0.0 for xi, yj in itertools.product(x[:, m], y[:, m]))
        per_task.append(wins / (6 * 9))
    assert stats.probability_of_improvement(x, y) == pytest.approx(np.mean(per_task), abs=1e-12)


def test_stratified_bootstrap_single_task_equals_plain_bootstrap():
    x = np.random.default_rng(15).normal(size=15)
    assert stats.stratified_bootstrap_ci(x, np.mean, n_resamples=800, seed=3) == stats.bootstrap_ci(
        x, np.mean, n_resamples=800, seed=3
    )


def test_stratified_bootstrap_resamples_within_tasks():
    # Two tasks on different scales, constant within each task. Resampling runs within a task
    # keeps 4 entries of each, so every resampled mean is 50; pooling all 8 entries would not.
    scores = np.column_stack([np.zeros(4), np.full(4, 100.0)])
    assert stats.stratified_bootstrap_ci(scores, np.mean, n_resamples=500, seed=0) == (50.0, 50.0)
    low, high = stats.bootstrap_ci(scores.ravel(), np.mean, n_resamples=500, seed=0)
    assert high - low > 30


def test_stratified_bootstrap_vectorised_and_looped_statistics_agree():
    scores = np.random.default_rng(16).normal(size=(6, 4))
    default = stats.stratified_bootstrap_ci(scores, n_resamples=600, seed=2)  # iqm, vectorised
    looped = stats.stratified_bootstrap_ci(scores, lambda m: stats.iqm(m), n_resamples=600, seed=2)
    assert default == looped
    assert default[0] < stats.iqm(scores) < default[1]
    basic = stats.stratified_bootstrap_ci(scores, n_resamples=600, seed=2, method="basic")
    assert basic == pytest.approx((2 * stats.iqm(scores) - default[1], 2 * stats.iqm(scores) - default[0]))


def test_performance_profile_by_hand():
    scores = np.array([[1.0, 5.0], [2.0, 6.0], [3.0, 7.0]])
    prof = stats.performance_profile(scores, [0.0, 2.0, 5.0, 7.0])
    np.testing.assert_allclose(prof.fraction, [1.0, 4 / 6, 2 / 6, 0.0])  # strictly greater than τ
    assert prof.low is None and prof.high is None
    np.testing.assert_allclose(stats.performance_profile(np.arange(10.0), 2.5).fraction, [0.7])


def test_performance_profile_band():
    rng = np.random.default_rng(17)
    scores = rng.normal(size=(8, 5))
    taus = np.linspace(-2, 2, 9)
    prof = stats.performance_profile(scores, taus, band=True, n_resamples=1000, seed=1)
    assert np.all(prof.low <= prof.fraction + 1e-12) and np.all(prof.fraction <= prof.high + 1e-12)
    assert np.all(np.diff(prof.fraction) <= 0)
    # Pointwise, the band is the stratified bootstrap CI of "fraction above τ".
    k = 4
    ci = stats.stratified_bootstrap_ci(scores, lambda m: np.mean(m > taus[k]), n_resamples=1000, seed=1)
    assert (prof.low[k], prof.high[k]) == pytest.approx(ci, abs=1e-12)
    # Tasks constant within themselves: every stratified resample has the same profile.
    flat = np.column_stack([np.zeros(4), np.full(4, 10.0)])
    band = stats.performance_profile(flat, [5.0], band=True, n_resamples=300, seed=0)
    assert (band.low[0], band.fraction[0], band.high[0]) == (0.5, 0.5, 0.5)


# ----------------------------------------------------------------------------------------
# Power analysis (Colas et al. 2018)
# ----------------------------------------------------------------------------------------


def test_colas_example_2_with_their_shifted_t_formula():
    beta5 = 1 - stats.welch_power(COLAS_EPSILON, COLAS_STD_A, COLAS_STD_B, 5, method="shifted-t")
    beta10 = 1 - stats.welch_power(COLAS_EPSILON, COLAS_STD_A, COLAS_STD_B, 10, method="shifted-t")
    assert beta5 == pytest.approx(0.51, abs=0.005)
    assert beta10 == pytest.approx(0.20, abs=0.005)


def test_colas_example_2_with_noncentral_t_default():
    beta5 = 1 - stats.welch_power(COLAS_EPSILON, COLAS_STD_A, COLAS_STD_B, 5)
    beta10 = 1 - stats.welch_power(COLAS_EPSILON, COLAS_STD_A, COLAS_STD_B, 10)
    assert beta5 == pytest.approx(0.51, abs=0.03)
    assert beta10 == pytest.approx(0.20, abs=0.03)
    assert beta5 == pytest.approx(0.4856, abs=1e-3) and beta10 == pytest.approx(0.1928, abs=1e-3)
    for method in ("nct", "shifted-t"):
        assert stats.seeds_needed(COLAS_EPSILON, COLAS_STD_A, COLAS_STD_B, method=method) == 10


def test_welch_power_matches_simulated_welch_test():
    """The power the formula promises is the rejection rate of the actual one-sided Welch test."""
    rng = np.random.default_rng(18)
    reps = 20_000
    for n in (5, 10):
        a = rng.normal(COLAS_MEANS[1], COLAS_STD_A, (reps, n))
        b = rng.normal(COLAS_MEANS[0], COLAS_STD_B, (reps, n))
        p = scipy.stats.ttest_ind(a, b, axis=1, equal_var=False, alternative="greater").pvalue
        simulated = np.mean(p < 0.05)
        assert stats.welch_power(COLAS_EPSILON, COLAS_STD_A, COLAS_STD_B, n) == pytest.approx(simulated, abs=0.025)


def test_welch_power_equal_variances_matches_r_power_t_test():
    # R: power.t.test(n = 20, delta = 1, sd = 1) → power = 0.8689528 (two-sided, strict = FALSE,
    # i.e. one tail at α/2). With equal σ, the Welch–Satterthwaite df is 2n − 2, as in R.
    assert stats.welch_power(1.0, 1.0, 1.0, 20, alpha=0.025) == pytest.approx(0.8689528, abs=1e-6)
    # R: power.t.test(power = .90, delta = 1) → n = 22.02110, so 23 whole seeds.
    assert stats.seeds_needed(1.0, 1.0, 1.0, alpha=0.025, power=0.9) == 23


def test_welch_power_properties():
    powers = [stats.welch_power(1.0, 1.0, 2.0, n) for n in range(2, 40)]
    assert np.all(np.diff(powers) > 0)
    by_eps = [stats.welch_power(eps, 1.0, 2.0, 8) for eps in (0.25, 0.5, 1.0, 2.0)]
    assert np.all(np.diff(by_eps) > 0)
    assert stats.welch_power(1.0, 1.0, 2.0, 8) == stats.welch_power(1.0, 2.0, 1.0, 8)
    assert stats.welch_power(1e-9, 1.0, 1.0, 10, alpha=0.1) == pytest.approx(0.1, abs=1e-6)  # no effect → α
    assert stats.welch_power(1.0, 1.0, 1.0, 10, alpha=0.1) > stats.welch_power(1.0, 1.0, 1.0, 10, alpha=0.01)


@pytest.mark.parametrize("method", ["nct", "shifted-t"])
def test_seeds_needed_is_consistent_and_monotone(method):
    needed = []
    for eps in (0.3, 0.5, 0.8, 1.0, 1.5, 2.5, 5.0, 10.0):
        n = stats.seeds_needed(eps, 1.0, 1.5, power=0.8, method=method)
        assert stats.welch_power(eps, 1.0, 1.5, n, method=method) >= 0.8
        if n > 2:
            assert stats.welch_power(eps, 1.0, 1.5, n - 1, method=method) < 0.8
        needed.append(n)
    assert np.all(np.diff(needed) <= 0) and needed[0] > needed[-1]
    assert needed[-1] == 2  # a huge effect is seen with the minimum of 2 seeds
    assert stats.seeds_needed(0.3, 1.0, 1.5, power=0.95, method=method) > needed[0]
    assert 4000 < stats.seeds_needed(0.05, 1.0, 1.0, method=method) < 6000  # ≈ 2(z_.95 + z_.8)²/ε², past block 1


# ----------------------------------------------------------------------------------------
# Validation: one ValueError that says what is needed
# ----------------------------------------------------------------------------------------

_GOOD = np.array([1.0, 2.0, 3.0, 4.0])
_MATRIX = np.arange(12.0).reshape(4, 3)

_BAD_CALLS = {
    "one seed": (lambda: stats.welch_ttest([1.0], _GOOD), "at least 2 values"),
    "one seed b": (lambda: stats.student_ttest(_GOOD, [1.0]), "`b` needs at least 2"),
    "ks one seed": (lambda: stats.ks_test(_GOOD, [2.0]), "at least 2"),
    "nan": (lambda: stats.welch_ttest([1.0, np.nan, 2.0], _GOOD), "NaN/inf"),
    "inf": (lambda: stats.ks_test(_GOOD, [1.0, np.inf]), "NaN/inf"),
    "2-D": (lambda: stats.welch_ttest(_MATRIX, _GOOD), "must be 1-D"),
    "strings": (lambda: stats.welch_ttest(["a", "b"], _GOOD), "real numbers"),
    "ragged": (lambda: stats.welch_ttest([[1.0], [1.0, 2.0]], _GOOD), "array of numbers"),
    "alternative": (lambda: stats.welch_ttest(_GOOD, _GOOD + 1, alternative="bigger"), "alternative"),
    "ks alternative": (lambda: stats.ks_test(_GOOD, _GOOD, alternative="two_sided"), "alternative"),
    "constant": (lambda: stats.welch_ttest([1.0, 1.0], [2.0, 2.0]), "zero variance"),
    "student constant": (lambda: stats.student_ttest([1.0, 1.0], [2.0, 2.0]), "zero variance"),
    "df both zero": (lambda: stats.welch_satterthwaite_df(0.0, 0.0, 3, 3), "both 0"),
    "df n": (lambda: stats.welch_satterthwaite_df(1.0, 1.0, 1, 3), "n_a"),
    "df negative var": (lambda: stats.welch_satterthwaite_df(-1.0, 1.0, 3, 3), "var_a"),
    "boot one": (lambda: stats.bootstrap_ci([1.0]), "at least 2"),
    "boot nan": (lambda: stats.bootstrap_ci([1.0, np.nan, 3.0]), "NaN/inf"),
    "boot 2-D": (lambda: stats.bootstrap_ci(_MATRIX), "stratified"),
    "confidence 1": (lambda: stats.bootstrap_ci(_GOOD, confidence=1.0), "between 0 and 1"),
    "confidence 95": (lambda: stats.bootstrap_ci(_GOOD, confidence=95), "between 0 and 1"),
    "confidence 0": (lambda: stats.bootstrap_diff_ci(_GOOD, _GOOD, confidence=0.0), "between 0 and 1"),
    "method": (lambda: stats.bootstrap_ci(_GOOD, method="studentized"), "`method` must be one of"),
    "n_resamples 0": (lambda: stats.bootstrap_ci(_GOOD, n_resamples=0), "n_resamples"),
    "n_resamples float": (lambda: stats.bootstrap_ci(_GOOD, n_resamples=100.5), "n_resamples"),
    "seed": (lambda: stats.bootstrap_ci(_GOOD, seed="abc"), "`seed`"),
    "negative seed": (lambda: stats.bootstrap_ci(_GOOD, seed=-1), "`seed`"),
    "statistic": (lambda: stats.bootstrap_ci(_GOOD, statistic="mean"), "callable"),
    "vector statistic": (lambda: stats.bootstrap_ci(_GOOD, statistic=lambda v, axis=-1: v), "scalar"),
    "bca constant": (lambda: stats.bootstrap_ci(np.ones(6), method="BCa", n_resamples=100), "every value is equal"),
    "not finite": (
        lambda: stats.bootstrap_diff_ci(_GOOD, [-1.0, 1.0, 0.5], relative=True, n_resamples=500, seed=0),
        "not finite",
    ),
    "diff one": (lambda: stats.bootstrap_diff_ci(_GOOD, [3.0]), "at least 2"),
    "relative zero baseline": (lambda: stats.bootstrap_diff_ci(_GOOD, [-1.0, 1.0], relative=True), "divides"),
    "relative flag": (lambda: stats.bootstrap_diff_ci(_GOOD, _GOOD, relative="yes"), "relative"),
    "strat one run": (lambda: stats.stratified_bootstrap_ci(_MATRIX[:1]), "at least 2 runs"),
    "strat 3-D": (lambda: stats.stratified_bootstrap_ci(np.ones((3, 2, 2))), r"\(runs, tasks\)"),
    "strat no tasks": (lambda: stats.stratified_bootstrap_ci(np.ones((3, 0))), r"\(runs, tasks\)"),
    "strat nan": (lambda: stats.stratified_bootstrap_ci(np.where(_MATRIX > 5, np.nan, _MATRIX)), "NaN/inf"),
    "strat bca": (lambda: stats.stratified_bootstrap_ci(_MATRIX, method="BCa"), "'percentile', 'basic'"),
    "strat statistic": (lambda: stats.stratified_bootstrap_ci(_MATRIX, lambda m: m.mean(axis=0)), "scalar"),
    "poi tasks": (lambda: stats.probability_of_improvement(_MATRIX, _MATRIX[:, :2]), "same tasks"),
    "poi no runs": (lambda: stats.probability_of_improvement(np.ones((0, 3)), _MATRIX), "at least 1 run"),
    "poi nan": (lambda: stats.probability_of_improvement(_MATRIX, _MATRIX * np.nan), "NaN/inf"),
    "profile taus 2-D": (lambda: stats.performance_profile(_MATRIX, np.ones((2, 2))), "taus"),
    "profile taus empty": (lambda: stats.performance_profile(_MATRIX, []), "taus"),
    "profile taus nan": (lambda: stats.performance_profile(_MATRIX, [np.nan]), "NaN/inf"),
    "profile band one run": (lambda: stats.performance_profile(_MATRIX[:1], [1.0], band=True), "at least 2 runs"),
    "profile band bca": (lambda: stats.performance_profile(_MATRIX, [1.0], band=True, method="BCa"), "method"),
    "iqm empty": (lambda: stats.iqm([]), "at least one score"),
    "iqm nan": (lambda: stats.iqm([1.0, np.nan]), "NaN/inf"),
    "iqm axis": (lambda: stats.iqm(_MATRIX, axis=2), "out of range"),
    "iqm axis type": (lambda: stats.iqm(_MATRIX, axis=[0, 1]), "tuple of ints"),
    "power epsilon 0": (lambda: stats.welch_power(0.0, 1.0, 1.0, 5), "epsilon"),
    "power epsilon negative": (lambda: stats.welch_power(-1.0, 1.0, 1.0, 5), "epsilon"),
    "power epsilon nan": (lambda: stats.welch_power(np.nan, 1.0, 1.0, 5), "epsilon"),
    "power std": (lambda: stats.welch_power(1.0, -1.0, 1.0, 5), "std_a"),
    "power stds zero": (lambda: stats.welch_power(1.0, 0.0, 0.0, 5), "both 0"),
    "power n 1": (lambda: stats.welch_power(1.0, 1.0, 1.0, 1), "`n` must be an integer ≥ 2"),
    "power n float": (lambda: stats.welch_power(1.0, 1.0, 1.0, 5.5), "`n` must be an integer"),
    "power alpha": (lambda: stats.welch_power(1.0, 1.0, 1.0, 5, alpha=0.0), "alpha"),
    "power alpha big": (lambda: stats.welch_power(1.0, 1.0, 1.0, 5, alpha=1.5), "alpha"),
    "power method": (lambda: stats.welch_power(1.0, 1.0, 1.0, 5, method="exact"), "method"),
    "seeds power": (lambda: stats.seeds_needed(1.0, 1.0, 1.0, power=1.0), "power"),
    "seeds alpha": (lambda: stats.seeds_needed(1.0, 1.0, 1.0, alpha=-0.1), "alpha"),
    "seeds max_n": (lambda: stats.seeds_needed(0.01, 1.0, 1.0, max_n=50), "max_n=50"),
}


@pytest.mark.parametrize("case", sorted(_BAD_CALLS))
def test_invalid_input_raises_one_clear_value_error(case):
    call, match = _BAD_CALLS[case]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy's inf − inf inside the "not finite" case
        with pytest.raises(ValueError, match=match):
            call()


def test_valid_neighbours_of_the_error_cases_do_not_raise():
    # The absolute difference tolerates a zero baseline; np.mean pools the whole matrix.
    low, high = stats.bootstrap_diff_ci(_GOOD, [-1.0, 1.0], n_resamples=200, seed=0)
    assert low < 2.5 < high
    low, high = stats.stratified_bootstrap_ci(_MATRIX, np.mean, n_resamples=200, seed=0)
    assert low <= 5.5 <= high
    assert stats.welch_power(1.0, 0.0, 1.0, 5) > 0  # one deterministic algorithm is fine
    assert stats.welch_satterthwaite_df(1.0, 0.0, 3, 3) == pytest.approx(2.0)
