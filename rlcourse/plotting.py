"""Plots for honest comparisons: learning curves with CI bands, IQM bars, performance profiles, power.

Every function draws on ``ax`` when given (any matplotlib backend, Agg included) and otherwise on a new
``matplotlib.pyplot`` figure (shown by notebooks), and returns the Axes. The numbers come from
:mod:`rlcourse.stats`. Learning curves of different runs are logged at different env steps (an episode ends
when it ends), so before averaging they are put on a common grid of steps by :func:`interpolate_curves`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rlcourse import stats

__all__ = [
    "CurveBand", "aggregate_curves", "common_grid", "interpolate_curves", "plot_curves", "plot_iqm_bars",
    "plot_performance_profiles", "plot_power_curve", "plot_value_estimates",
]

Curve = tuple[Sequence[float], Sequence[float]]  # (steps, values) of one run
_PANEL = (7, 4.2)  # inches, one plot


def _axes(ax):
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=_PANEL, layout="constrained")
    return ax


def _mean_and_band(ax, steps, mean, low, high, color, label, linestyle="-", alpha=0.25) -> None:
    """The mean line and (unless ``low`` is None) the shaded CI band that every curve plot draws."""
    ax.plot(steps, mean, linestyle, color=color, linewidth=2, label=label)
    if low is not None:
        ax.fill_between(steps, low, high, color=color, alpha=alpha, linewidth=0)


def _finish(ax, xlabel: str, ylabel: str, legend: str = "best"):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(loc=legend)
    ax.grid(alpha=0.3)
    return ax


def _write_png(path, draw: Callable, panels: Sequence = (None,)) -> Path:
    """Save ``draw(ax, panel)`` for each of ``panels`` (three a row) as a PNG at ``path``, drawn on a pyplot-free
    Figure, so any matplotlib backend (Agg included) works and no window opens."""
    from matplotlib.figure import Figure

    columns, rows = min(len(panels), 3), math.ceil(len(panels) / 3)
    fig = Figure(figsize=(_PANEL[0] * columns, _PANEL[1] * rows), layout="constrained")
    for index, panel in enumerate(panels):
        draw(fig.add_subplot(rows, columns, index + 1), panel)
    path = Path(path)
    fig.savefig(path, dpi=120)
    return path


def _curves(curves: Sequence[Curve]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The runs' ``(steps, values)`` as float arrays, checked: at least one run, each 1-D and finite, with
    strictly increasing steps."""
    checked = []
    for index, curve in enumerate(curves):
        try:
            x, y = curve
        except (TypeError, ValueError):
            raise ValueError(f"curve {index} must be a pair (steps, values), got {type(curve).__name__}") from None
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if x.ndim != 1 or x.shape != y.shape or x.size == 0:
            raise ValueError(f"curve {index}: steps and values must be 1-D, non-empty and of equal length, "
                             f"got shapes {x.shape} and {y.shape}")
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise ValueError(f"curve {index} contains NaN or inf")
        if np.any(np.diff(x) <= 0):
            raise ValueError(f"curve {index}: steps must be strictly increasing")
        checked.append((x, y))
    if not checked:
        raise ValueError("no curves given")
    return checked


def interpolate_curves(curves: Sequence[Curve], grid) -> np.ndarray:
    """Put runs logged at different steps on one grid: (runs, len(grid)), NaN where a run has no data. For run i
    with logged points (x_0 < … < x_k, y_0 … y_k), entry [i, j] is the linear interpolation of y at ``grid[j]``
    when x_0 ≤ grid[j] ≤ x_k, and NaN otherwise: a run says nothing about steps before its first or after its
    last logged point, so it is never extrapolated there."""
    grid = np.asarray(grid, dtype=float)
    if grid.ndim != 1:
        raise ValueError(f"grid must be 1-D, got shape {grid.shape}")
    return np.vstack([np.interp(grid, x, y, left=np.nan, right=np.nan) for x, y in _curves(curves)])


def common_grid(curves: Sequence[Curve], n_points: int = 200, coverage: str = "all") -> np.ndarray:
    """``n_points`` evenly spaced steps over the range where ``coverage`` of the runs have data: with ``"all"``
    (default) from the latest first step to the earliest last step, where every run is defined; with
    ``"any"`` from the earliest first step to the latest last step."""
    checked = _curves(curves)
    firsts, lasts = [x[0] for x, _ in checked], [x[-1] for x, _ in checked]
    if coverage == "all":
        low, high = max(firsts), min(lasts)
        if low > high:
            raise ValueError("the runs' logged step ranges do not overlap; use coverage='any'")
    elif coverage == "any":
        low, high = min(firsts), max(lasts)
    else:
        raise ValueError(f"coverage must be 'all' or 'any', got {coverage!r}")
    return np.linspace(low, high, int(n_points)) if high > low else np.array([low])


@dataclass
class CurveBand:
    """Runs aggregated on a grid of steps."""

    steps: np.ndarray  # (G,) the grid
    mean: np.ndarray  # (G,) mean over the runs defined at each step (NaN where none is)
    low: np.ndarray  # (G,) and `high`: the bootstrap CI of that mean (NaN where fewer than min_runs are defined)
    high: np.ndarray
    n: np.ndarray  # (G,) number of runs defined at each step
    values: np.ndarray  # (runs, G) the interpolated runs


def aggregate_curves(curves: Sequence[Curve], grid=None, n_points: int = 200, confidence: float = 0.95,
                     n_resamples: int = 2_000, seed: int | np.random.Generator | None = 0, min_runs: int = 2,
                     coverage: str = "all") -> CurveBand:
    """Mean curve and pointwise bootstrap CI band of several runs, aligned on env steps: at each grid step the
    runs defined there (see :func:`interpolate_curves`) are averaged, and :func:`rlcourse.stats.bootstrap_ci` of
    their mean (percentile method) gives the band. With few runs (say 5) percentile intervals are somewhat too
    narrow; read the band as a guide. ``grid`` defaults to :func:`common_grid` with ``n_points`` and
    ``coverage``; ``min_runs`` is the fewest runs defined at a step to draw a band there (at least 2)."""
    if grid is None:
        grid = common_grid(curves, n_points, coverage)
    grid = np.asarray(grid, dtype=float)
    values = interpolate_curves(curves, grid)
    defined = np.isfinite(values)
    mean, low, high = (np.full(grid.shape, np.nan) for _ in range(3))
    rng = np.random.default_rng(seed)
    for j in range(grid.size):
        column = values[defined[:, j], j]
        if column.size:
            mean[j] = column.mean()
        if column.size >= max(2, min_runs):
            low[j], high[j] = stats.bootstrap_ci(column, np.mean, n_resamples=n_resamples, confidence=confidence,
                                                 seed=rng)
    return CurveBand(steps=grid, mean=mean, low=low, high=high, n=defined.sum(axis=0), values=values)


def plot_curves(groups: Mapping[str, Sequence[Curve]], ax=None, n_points: int = 200, confidence: float = 0.95,
                n_resamples: int = 2_000, seed: int = 0, show_runs: bool = False, xlabel: str = "env steps",
                ylabel: str = "return", coverage: str = "all"):
    """Learning curves of several groups: per group one mean line and one CI band (and optionally each run).

    ``groups`` maps a label to the group's runs, one ``(steps, values)`` each. Each group gets its own grid of
    ``n_points`` steps: with ``coverage="all"`` (default) over the steps where all its runs have data, with
    ``"any"`` over the union of their ranges (the mean is then over the runs defined at each step). The bands
    are :func:`aggregate_curves`'s; ``show_runs`` also draws every run's interpolated curve, thin and faint.
    Returns the Axes: ``len(groups)`` mean lines (+ one per run with ``show_runs``) and one band per group."""
    ax = _axes(ax)
    for index, (label, curves) in enumerate(groups.items()):
        color = f"C{index}"
        band = aggregate_curves(curves, n_points=n_points, confidence=confidence, n_resamples=n_resamples,
                                seed=seed, coverage=coverage)
        if show_runs:
            for row in band.values:
                ax.plot(band.steps, row, color=color, alpha=0.25, linewidth=0.8)
        _mean_and_band(ax, band.steps, band.mean, band.low, band.high, color, f"{label} (n={len(curves)})")
    return _finish(ax, xlabel, ylabel)


def plot_iqm_bars(scores: Mapping[str, np.ndarray], ax=None, confidence: float = 0.95, n_resamples: int = 2_000,
                  seed: int = 0, ylabel: str = "IQM score"):
    """One bar per algorithm: the interquartile mean with a stratified bootstrap CI (Agarwal et al. 2021).
    ``scores`` maps a label to (runs,) or (runs, tasks) scores (normalise them across tasks first); the error
    bars are :func:`rlcourse.stats.stratified_bootstrap_ci`."""
    ax = _axes(ax)
    rng = np.random.default_rng(seed)
    centres, errors = [], []
    for x in scores.values():
        x = np.asarray(x, dtype=float)
        centre = stats.iqm(x)
        low, high = stats.stratified_bootstrap_ci(x, stats.iqm, n_resamples=n_resamples, confidence=confidence,
                                                  seed=rng)
        centres.append(centre)
        errors.append((centre - low, high - centre))
    positions = np.arange(len(scores))
    ax.bar(positions, centres, yerr=np.transpose(errors), capsize=6, color=[f"C{i}" for i in positions], alpha=0.8)
    ax.set_xticks(positions, list(scores))
    ax.set_ylabel(ylabel)
    ax.set_title(f"IQM with {100 * confidence:g}% stratified bootstrap CI")
    ax.grid(axis="y", alpha=0.3)
    return ax


def plot_performance_profiles(scores: Mapping[str, np.ndarray], taus=None, ax=None, band: bool = True,
                              confidence: float = 0.95, n_resamples: int = 2_000, seed: int = 0,
                              xlabel: str = "score τ"):
    """Performance profiles: the fraction of runs scoring above τ, per algorithm (Agarwal et al. 2021).
    ``scores`` maps a label to (runs,) or (runs, tasks) scores; ``taus`` defaults to 101 points from the lowest
    to the highest score; ``band`` draws each profile's pointwise stratified-bootstrap band
    (:func:`rlcourse.stats.performance_profile`)."""
    ax = _axes(ax)
    arrays = {k: np.asarray(v, dtype=float) for k, v in scores.items()}
    if taus is None:
        every = np.concatenate([a.ravel() for a in arrays.values()])
        taus = np.linspace(every.min(), every.max(), 101)
    rng = np.random.default_rng(seed)
    for index, (label, x) in enumerate(arrays.items()):
        profile = stats.performance_profile(x, taus, band=band, n_resamples=n_resamples, confidence=confidence,
                                            seed=rng)
        _mean_and_band(ax, profile.taus, profile.fraction, profile.low, profile.high, f"C{index}", label)
    ax.set_ylim(-0.02, 1.02)
    return _finish(ax, xlabel, "fraction of runs with score > τ")


def plot_power_curve(epsilon: float | Sequence[float], std_a: float, std_b: float,
                     ns: Sequence[int] = tuple(range(2, 31)), alpha: float = 0.05, power: float = 0.8,
                     method: str = "nct", ax=None):
    """Power of a one-sided Welch test against the number of seeds per group (Colas et al. 2018): one line per
    effect size ``epsilon`` (:func:`rlcourse.stats.welch_power`), a dashed line at the target ``power``, and a
    dot where each line first reaches it (:func:`rlcourse.stats.seeds_needed`), when that is within ``ns``."""
    ax = _axes(ax)
    epsilons = [float(epsilon)] if np.ndim(epsilon) == 0 else [float(e) for e in epsilon]
    ns = np.asarray(list(ns), dtype=int)
    if ns.ndim != 1 or ns.size == 0 or ns.min() < 2:
        raise ValueError("ns must be a non-empty list of seed counts, each ≥ 2")
    for index, eps in enumerate(epsilons):
        curve = [stats.welch_power(eps, std_a, std_b, int(n), alpha=alpha, method=method) for n in ns]
        ax.plot(ns, curve, color=f"C{index}", marker="o", markersize=3, label=f"ε = {eps:g}")
        needed = stats.seeds_needed(eps, std_a, std_b, alpha=alpha, power=power, method=method)
        if ns.min() <= needed <= ns.max():
            ax.scatter([needed], [stats.welch_power(eps, std_a, std_b, needed, alpha=alpha, method=method)],
                       color=f"C{index}", s=60, zorder=3)
            ax.annotate(f"n = {needed}", (needed, power), textcoords="offset points", xytext=(4, -14),
                        color=f"C{index}")
    ax.axhline(power, color="grey", linestyle="--", linewidth=1, label=f"target power {power:g}")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"σ_A = {std_a:g}, σ_B = {std_b:g}")
    return _finish(ax, "seeds per group", f"power of one-sided Welch test (α = {alpha:g})", legend="lower right")


def _value_columns(run, index: int) -> dict:
    values = run if isinstance(run, Mapping) else getattr(run, "values", None)
    try:
        return {key: np.asarray(values[key], dtype=float) for key in ("step", "q_estimate", "mc_return")}
    except (KeyError, TypeError):
        raise ValueError(f"run {index} has no value measurements (step, q_estimate, mc_return); train it with "
                         "value_every > 0 (e.g. --set value_every=1000)") from None


def plot_value_estimates(groups: Mapping[str, Sequence], ax=None, n_points: int = 100, confidence: float = 0.95,
                         n_resamples: int = 2_000, seed: int = 0, xlabel: str = "env steps", ylabel: str = "value"):
    """The critic's estimate against the true value over training (Fujimoto et al. 2018, Fig. 1).

    Per group: the mean critic estimate Q(s, π(s)) on the run's fixed states (solid) and the Monte-Carlo
    discounted return of the policy from the same states (dashed, same colour), each with a bootstrap CI band
    over the group's runs. A solid line above its dashed line is overestimation. ``groups`` maps a label to
    runs, each a :class:`rlcourse.run.Run` (its ``values``) or a mapping with arrays ``step``, ``q_estimate`` and
    ``mc_return``; the other arguments are as in :func:`plot_curves`."""
    ax = _axes(ax)
    for index, (label, runs) in enumerate(groups.items()):
        columns = [_value_columns(run, i) for i, run in enumerate(runs)]
        for key, style, name in (("q_estimate", "-", "estimate"), ("mc_return", "--", "true (Monte-Carlo)")):
            band = aggregate_curves([(c["step"], c[key]) for c in columns], n_points=n_points,
                                    confidence=confidence, n_resamples=n_resamples, seed=seed)
            _mean_and_band(ax, band.steps, band.mean, band.low, band.high, f"C{index}",
                           f"{label} {name} (n={len(runs)})", linestyle=style, alpha=0.2)
    return _finish(ax, xlabel, ylabel)
