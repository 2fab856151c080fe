"""rlcourse.plotting: honest interpolation (numbers), CI bands, and the artists each plot draws."""

import matplotlib
import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.container import BarContainer
from matplotlib.figure import Figure

from rlcourse import stats
from rlcourse.plotting import (
    aggregate_curves,
    common_grid,
    interpolate_curves,
    plot_curves,
    plot_iqm_bars,
    plot_performance_profiles,
    plot_power_curve,
)


def axes():
    return Figure().add_subplot()


def bands(ax):
    return [c for c in ax.collections if isinstance(c, PolyCollection)]


def test_interpolation_is_linear_inside_and_nan_outside():
    grid = [0, 10, 15, 20, 30, 40, 50]
    values = interpolate_curves([([10, 20, 40], [0, 10, 30]), ([0, 50], [5, 5]), ([30], [7])], grid)
    np.testing.assert_allclose(values[0], [np.nan, 0, 5, 10, 20, 30, np.nan])  # no extrapolation either side
    np.testing.assert_allclose(values[1], [5] * 7)
    np.testing.assert_allclose(values[2], [np.nan] * 4 + [7, np.nan, np.nan])  # one point: defined only there
    for bad, match in [([([1, 1], [0, 1])], "strictly increasing"), ([([1, 2], [0])], "equal length"),
                       ([([1, 2], [0, np.nan])], "NaN"), ([], "no curves")]:
        with pytest.raises(ValueError, match=match):
            interpolate_curves(bad, grid)


def test_common_grid_covers_only_where_runs_have_data():
    curves = [([10, 100], [0, 1]), ([30, 80, 120], [0, 1, 2])]
    grid = common_grid(curves, n_points=5)
    np.testing.assert_allclose(grid, [30, 47.5, 65, 82.5, 100])
    np.testing.assert_allclose(common_grid(curves, n_points=3, coverage="any"), [10, 65, 120])
    with pytest.raises(ValueError, match="do not overlap"):
        common_grid([([0, 1], [0, 0]), ([2, 3], [0, 0])])


def test_aggregate_curves_mean_band_and_counts():
    # Three runs logged at different steps; at each grid point the mean is of the interpolated values.
    curves = [([0, 100], [0, 100]), ([0, 50, 100], [10, 60, 110]), ([0, 100], [20, 120])]
    band = aggregate_curves(curves, grid=[0, 25, 50, 100], n_resamples=500, seed=0)
    np.testing.assert_allclose(band.mean, [10, 35, 60, 110])
    np.testing.assert_array_equal(band.n, [3, 3, 3, 3])
    assert np.all(band.low <= band.mean) and np.all(band.mean <= band.high)
    rng = np.random.default_rng(0)  # the band is rlcourse.stats.bootstrap_ci at each step, in order
    expected = [stats.bootstrap_ci(np.array([0, 10, 20]) + m - 10, n_resamples=500, seed=rng) for m in band.mean]
    np.testing.assert_allclose(np.c_[band.low, band.high], expected)
    # Beyond a run's range it drops out: the band needs at least 2 runs.
    partial = aggregate_curves([([0, 10], [1, 1]), ([0, 20], [3, 3])], grid=[5, 15, 25], n_resamples=200)
    np.testing.assert_array_equal(partial.n, [2, 1, 0])
    np.testing.assert_allclose(partial.mean, [2, 3, np.nan])
    assert np.isfinite(partial.low[0]) and np.isnan(partial.low[1]) and np.isnan(partial.high[2])


def test_plot_curves_draws_one_line_and_one_band_per_group():
    rng = np.random.default_rng(0)
    groups = {name: [(np.sort(rng.choice(np.arange(1, 1000), 30, replace=False)), rng.normal(mu, 1, 30))
                     for _ in range(4)] for name, mu in (("A", 0), ("B", 5))}
    ax = plot_curves(groups, ax=axes(), n_points=50, n_resamples=200)
    assert len(ax.lines) == 2 and len(bands(ax)) == 2
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["A (n=4)", "B (n=4)"]
    x = ax.lines[0].get_xdata()
    first, last = max(c[0][0] for c in groups["A"]), min(c[0][-1] for c in groups["A"])
    assert x[0] == first and x[-1] == last  # only where every run of A has data
    ax = plot_curves(groups, ax=axes(), n_points=50, n_resamples=200, show_runs=True)
    assert len(ax.lines) == 2 + 8 and len(bands(ax)) == 2


def test_plot_iqm_bars():
    scores = {"A": np.arange(1.0, 9.0), "B": np.arange(8.0).reshape(4, 2), "C": [3.0, 3.0, 4.0]}
    ax = plot_iqm_bars(scores, ax=axes(), n_resamples=200)
    heights = [p.get_height() for p in ax.patches]
    assert heights == pytest.approx([4.5, stats.iqm(np.arange(8.0)), stats.iqm([3.0, 3.0, 4.0])])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["A", "B", "C"]
    bars = next(c for c in ax.containers if isinstance(c, BarContainer))
    segments = bars.errorbar.lines[2][0].get_segments()  # one error bar per bar: the stratified bootstrap CI
    rng = np.random.default_rng(0)
    for segment, x in zip(segments, scores.values(), strict=True):
        expected = stats.stratified_bootstrap_ci(np.asarray(x), stats.iqm, n_resamples=200, seed=rng)
        np.testing.assert_allclose(sorted(segment[:, 1]), expected)


def test_plot_performance_profiles():
    scores = {"A": np.linspace(0, 1, 10), "B": np.linspace(0.5, 1.5, 10)}
    ax = plot_performance_profiles(scores, ax=axes(), n_resamples=200)
    assert len(ax.lines) == 2 and len(bands(ax)) == 2
    taus = ax.lines[0].get_xdata()
    np.testing.assert_allclose(ax.lines[0].get_ydata(), [(scores["A"] > t).mean() for t in taus])
    assert bands(plot_performance_profiles(scores, taus=[0.5, 1.0], ax=axes(), band=False)) == []


def test_plot_power_curve_marks_seeds_needed():
    # Colas et al. 2018, Example 2: σ = 1341 and 990, ε = 1382.
    ax = plot_power_curve([1382, 2000], 1341, 990, ns=range(2, 21), ax=axes())
    assert len(ax.lines) == 3  # two power curves and the target line
    np.testing.assert_allclose(ax.lines[0].get_ydata()[[3, 8]], [stats.welch_power(1382, 1341, 990, n)
                                                                 for n in (5, 10)])
    dots = [c.get_offsets()[0] for c in ax.collections]
    assert dots[0][0] == stats.seeds_needed(1382, 1341, 990) and len(dots) == 2


def test_default_axes_use_pyplot_under_agg():
    import matplotlib.pyplot as plt

    assert matplotlib.get_backend().lower() == "agg"
    ax = plot_power_curve(10.0, 5.0, 5.0)
    assert ax.figure in [plt.figure(n) for n in plt.get_fignums()]
    plt.close(ax.figure)


def test_runs_without_a_common_range():
    groups = {"A": [([0, 10], [1.0, 1.0]), ([20, 30], [3.0, 3.0])]}
    with pytest.raises(ValueError, match="do not overlap"):
        plot_curves(groups, ax=axes())
    ax = plot_curves(groups, ax=axes(), n_points=4, n_resamples=100, coverage="any")
    np.testing.assert_allclose(ax.lines[0].get_ydata(), [1.0, 1.0, 3.0, 3.0])  # never both: no band
    assert not bands(ax)[0].get_paths()
