"""Plots for honest comparisons: learning curves with CI bands, IQM bars, performance profiles, power.

Every function draws on ``ax`` when given (any matplotlib backend, Agg included) and otherwise
on a new ``matplotlib.pyplot`` figure (shown by notebooks), and returns the Axes. The numbers
come from :mod:`rlcourse.stats`.

Learning curves of different runs are logged at different env steps (an episode ends when it
ends), so before averaging they are put on a common grid of steps by :func:`interpolate_curves`:
linear interpolation *between* a run's logged points, and NaN outside them. A run says nothing
about steps before its first or after its last logged point, so it is never extrapolated there;
the default grid spans only the steps where every run has data.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rlcourse import stats

__all__ = [
    "CurveBand",
    "aggregate_curves",
    "common_grid",
    "interpolate_curves",
    "plot_curves",
    "plot_iqm_bars",
    "plot_performance_profiles",
    "plot_power_curve",
    "plot_value_estimates",
]

Curve = tuple[Sequence[float], Sequence[float]]  # (steps, values) of one run


def _axes(ax):
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=(7, 4.2), layout="constrained")
    return ax


def _curve(curve: Curve, index: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        x, y = curve
    except (TypeError, ValueError):
        raise ValueError(f"curve {index} must be a pair (steps, values), got {type(curve).__name__}") from None
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim != 1 or x.shape != y.shape or x.size == 0:
        raise ValueError(f"curve {index}: steps and values must be 1-D, non-empty and of equal length, "
                         f"got shapes {x.shape} and {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError(f"curve {index} contains NaN or inf")
    if np.any(np.diff(x) <= 0):
        raise ValueError(f"curve {index}: steps must be strictly increasing")
    return x, y


def interpolate_curves(curves: Sequence[Curve], grid) -> np.ndarray:
    """Put runs logged at different steps on one grid: (runs, len(grid)), NaN where a run has no data.

    For run i with logged points (x_0 < … < x_k, y_0 … y_k), entry [i, j] is the linear
    interpolation of y at ``grid[j]`` when x_0 ≤ grid[j] ≤ x_k, and NaN otherwise (no
    extrapolation before the first or after the last logged step).

    Args:
        curves: one ``(steps, values)`` pair per run, steps strictly increasing.
        grid: (G,) env steps to evaluate at.
    """
    grid = np.asarray(grid, dtype=float)
    if grid.ndim != 1:
        raise ValueError(f"grid must be 1-D, got shape {grid.shape}")
    rows = []
    for i, curve in enumerate(curves):
        x, y = _curve(curve, i)
        rows.append(np.interp(grid, x, y, left=np.nan, right=np.nan))
    if not rows:
        raise ValueError("no curves given")
    return np.vstack(rows)


def common_grid(curves: Sequence[Curve], n_points: int = 200, coverage: str = "all") -> np.ndarray:
    """``n_points`` evenly spaced steps over the range where ``coverage`` of the runs have data.

    ``coverage="all"`` (default): from the latest first step to the earliest last step, where
    every run is defined; ``"any"``: from the earliest first step to the latest last step.
    """
    ranges = [(x[0], x[-1]) for x, _ in (_curve(c, i) for i, c in enumerate(curves))]
    if not ranges:
        raise ValueError("no curves given")
    if coverage == "all":
        low, high = max(r[0] for r in ranges), min(r[1] for r in ranges)
        if low > high:
            raise ValueError("the runs' logged step ranges do not overlap; use coverage='any'")
    elif coverage == "any":
        low, high = min(r[0] for r in ranges), max(r[1] for r in ranges)
    else:
        raise ValueError(f"coverage must be 'all' or 'any', got {coverage!r}")
    return np.linspace(low, high, int(n_points)) if high > low else np.array([low])


@dataclass
class CurveBand:
    """Runs aggregated on a grid of steps.

    Attributes:
        steps: (G,) the grid.
        mean: (G,) mean over the runs defined at each step (NaN where none is).
        low, high: (G,) bootstrap CI of that mean (NaN where fewer than ``min_runs`` runs are defined).
        n: (G,) number of runs defined at each step.
        values: (runs, G) the interpolated runs.
    """

    steps: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: np.ndarray
    values: np.ndarray


def aggregate_curves(
    curves: Sequence[Curve],
    grid=None,
    n_points: int = 200,
    confidence: float = 0.95,
    n_resamples: int = 2_000,
    seed: int | np.random.Generator | None = 0,
    min_runs: int = 2,
    coverage: str = "all",
) -> CurveBand:
    """Mean curve and pointwise bootstrap CI band of several runs, aligned on env steps.

    At each grid step the runs defined there (see :func:`interpolate_curves`) are averaged, and
    :func:`rlcourse.stats.bootstrap_ci` of their mean (percentile method) gives the band. With
    few runs (say 5) percentile intervals are somewhat too narrow; read the band as a guide.

    Args:
        curves: one ``(steps, values)`` per run.
        grid: steps to evaluate at (default :func:`common_grid` with ``n_points`` and ``coverage``).
        confidence, n_resamples, seed: bootstrap settings.
        min_runs: fewest runs defined at a step to draw a band there (≥ 2).
        coverage: for the default grid, "all" (steps where every run has data) or "any".
    """
    if grid is None:
        grid = common_grid(curves, n_points, coverage)
    grid = np.asarray(grid, dtype=float)
    values = interpolate_curves(curves, grid)
    defined = np.isfinite(values)
    n = defined.sum(axis=0)
    mean = np.full(grid.shape, np.nan)
    low = np.full(grid.shape, np.nan)
    high = np.full(grid.shape, np.nan)
    rng = np.random.default_rng(seed)
    for j in range(grid.size):
        column = values[defined[:, j], j]
        if column.size:
            mean[j] = column.mean()
        if column.size >= max(2, min_runs):
            low[j], high[j] = stats.bootstrap_ci(column, np.mean, n_resamples=n_resamples, confidence=confidence,
                                                 seed=rng)
    return CurveBand(steps=grid, mean=mean, low=low, high=high, n=n, values=values)


def plot_curves(
    groups: Mapping[str, Sequence[Curve]],
    ax=None,
    n_points: int = 200,
    confidence: float = 0.95,
    n_resamples: int = 2_000,
    seed: int = 0,
    show_runs: bool = False,
    xlabel: str = "env steps",
    ylabel: str = "return",
    coverage: str = "all",
):
    """Learning curves of several groups: per group one mean line and one CI band (and optionally each run).

    Args:
        groups: label -> list of ``(steps, values)``, one per run.
        ax: Axes to draw on (default: a new pyplot figure).
        n_points: grid size per group (the grid spans the steps where all that group's runs have data).
        confidence, n_resamples, seed: bootstrap settings of the band (see :func:`aggregate_curves`).
        show_runs: also draw every run's own interpolated curve, thin and faint.
        xlabel, ylabel: axis labels.
        coverage: "all" (default): each group's grid spans only the steps where all its runs have
            data; "any": the union of their ranges (the mean is then over the runs defined at each step).

    Returns:
        the Axes: ``len(groups)`` mean lines (+ one per run with ``show_runs``) and one band per
        group (a ``PolyCollection`` from ``fill_between``).
    """
    ax = _axes(ax)
    for index, (label, curves) in enumerate(groups.items()):
        color = f"C{index}"
        band = aggregate_curves(curves, n_points=n_points, confidence=confidence, n_resamples=n_resamples,
                                seed=seed, coverage=coverage)
        if show_runs:
            for row in band.values:
                ax.plot(band.steps, row, color=color, alpha=0.25, linewidth=0.8)
        ax.plot(band.steps, band.mean, color=color, label=f"{label} (n={len(curves)})", linewidth=2)
        ax.fill_between(band.steps, band.low, band.high, color=color, alpha=0.25, linewidth=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return ax


def plot_iqm_bars(
    scores: Mapping[str, np.ndarray],
    ax=None,
    confidence: float = 0.95,
    n_resamples: int = 2_000,
    seed: int = 0,
    ylabel: str = "IQM score",
):
    """One bar per algorithm: the interquartile mean with a stratified bootstrap CI (Agarwal et al. 2021).

    Args:
        scores: label -> (runs,) or (runs, tasks) scores (normalise scores across tasks first).
        ax: Axes to draw on.
        confidence, n_resamples, seed: bootstrap settings (:func:`rlcourse.stats.stratified_bootstrap_ci`).

    Returns:
        the Axes, with ``len(scores)`` bars and their error bars.
    """
    ax = _axes(ax)
    labels = list(scores)
    rng = np.random.default_rng(seed)
    centres, lows, highs = [], [], []
    for label in labels:
        x = np.asarray(scores[label], dtype=float)
        centre = stats.iqm(x)
        low, high = stats.stratified_bootstrap_ci(x, stats.iqm, n_resamples=n_resamples, confidence=confidence,
                                                  seed=rng)
        centres.append(centre)
        lows.append(centre - low)
        highs.append(high - centre)
    positions = np.arange(len(labels))
    ax.bar(positions, centres, yerr=[lows, highs], capsize=6, color=[f"C{i}" for i in range(len(labels))],
           alpha=0.8)
    ax.set_xticks(positions, labels)
    ax.set_ylabel(ylabel)
    ax.set_title(f"IQM with {100 * confidence:g}% stratified bootstrap CI")
    ax.grid(axis="y", alpha=0.3)
    return ax


def plot_performance_profiles(
    scores: Mapping[str, np.ndarray],
    taus=None,
    ax=None,
    band: bool = True,
    confidence: float = 0.95,
    n_resamples: int = 2_000,
    seed: int = 0,
    xlabel: str = "score τ",
):
    """Performance profiles: the fraction of runs scoring above τ, per algorithm (Agarwal et al. 2021).

    Args:
        scores: label -> (runs,) or (runs, tasks) scores.
        taus: thresholds (default: 101 points from the lowest to the highest score).
        ax: Axes to draw on.
        band: draw each profile's pointwise stratified-bootstrap band.
        confidence, n_resamples, seed: bootstrap settings.

    Returns:
        the Axes: one line (and with ``band`` one ``fill_between`` band) per algorithm.
    """
    ax = _axes(ax)
    arrays = {k: np.asarray(v, dtype=float) for k, v in scores.items()}
    if taus is None:
        every = np.concatenate([a.ravel() for a in arrays.values()])
        taus = np.linspace(every.min(), every.max(), 101)
    rng = np.random.default_rng(seed)
    for index, (label, x) in enumerate(arrays.items()):
        profile = stats.performance_profile(x, taus, band=band, n_resamples=n_resamples, confidence=confidence,
                                            seed=rng)
        ax.plot(profile.taus, profile.fraction, color=f"C{index}", label=label, linewidth=2)
        if band:
            ax.fill_between(profile.taus, profile.low, profile.high, color=f"C{index}", alpha=0.25, linewidth=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return ax


def plot_power_curve(
    epsilon: float | Sequence[float],
    std_a: float,
    std_b: float,
    ns: Sequence[int] = tuple(range(2, 31)),
    alpha: float = 0.05,
    power: float = 0.8,
    method: str = "nct",
    ax=None,
):
    """Power of a one-sided Welch test against the number of seeds per group (Colas et al. 2018).

    One line per effect size ``epsilon`` (from :func:`rlcourse.stats.welch_power`), a dashed
    horizontal line at the target ``power``, and a dot where each line first reaches it
    (:func:`rlcourse.stats.seeds_needed`), when that is within ``ns``.

    Returns:
        the Axes: ``len(epsilons)`` power lines plus the target line.
    """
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
    ax.set_xlabel("seeds per group")
    ax.set_ylabel(f"power of one-sided Welch test (α = {alpha:g})")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"σ_A = {std_a:g}, σ_B = {std_b:g}")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    return ax


def _value_columns(run, index: int) -> dict:
    values = run if isinstance(run, Mapping) else getattr(run, "values", None)
    try:
        return {key: np.asarray(values[key], dtype=float) for key in ("step", "q_estimate", "mc_return")}
    except (KeyError, TypeError):
        raise ValueError(
            f"run {index} has no value measurements (step, q_estimate, mc_return); train it with "
            "value_every > 0 (e.g. --set value_every=1000)"
        ) from None


def plot_value_estimates(
    groups: Mapping[str, Sequence],
    ax=None,
    n_points: int = 100,
    confidence: float = 0.95,
    n_resamples: int = 2_000,
    seed: int = 0,
    xlabel: str = "env steps",
    ylabel: str = "value",
):
    """The critic's estimate against the true value over training (Fujimoto et al. 2018, Fig. 1).

    Per group: the mean critic estimate Q(s, π(s)) on the run's fixed states (solid) and the
    Monte-Carlo discounted return of the policy from the same states (dashed, same colour),
    each with a bootstrap CI band over the group's runs. A solid line above its dashed line is
    overestimation.

    Args:
        groups: label -> list of runs, each a :class:`rlcourse.run.Run` (its ``values``) or a
            mapping with arrays ``step``, ``q_estimate`` and ``mc_return``.
        other arguments: as :func:`plot_curves`.
    """
    ax = _axes(ax)
    for index, (label, runs) in enumerate(groups.items()):
        columns = [_value_columns(run, i) for i, run in enumerate(runs)]
        for key, style, name in (("q_estimate", "-", "estimate"), ("mc_return", "--", "true (Monte-Carlo)")):
            band = aggregate_curves([(c["step"], c[key]) for c in columns], n_points=n_points,
                                    confidence=confidence, n_resamples=n_resamples, seed=seed)
            ax.plot(band.steps, band.mean, style, color=f"C{index}", linewidth=2,
                    label=f"{label} {name} (n={len(runs)})")
            ax.fill_between(band.steps, band.low, band.high, color=f"C{index}", alpha=0.2, linewidth=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return ax
