"""Compare two groups of runs (two sweeps) honestly: per-seed scores, a test, intervals, power.

A *group* is a folder whose subfolders are run directories, e.g. the ``--out`` of ``rlcourse sweep``. Each
finished run gives one score (its *metric*); the groups' scores are then compared with :mod:`rlcourse.stats`:

* per group: n, mean, standard deviation (ddof = 1), 95% percentile-bootstrap CI of the mean;
* between groups: the difference of means A − B with its bootstrap CI (each group resampled on its own),
  Welch's t-test (two-sided), the probability of improvement P(A > B) (Agarwal et al. 2021), the power of a
  one-sided Welch test at the groups' size, and the seeds per group needed for 80% power at the observed
  difference and standard deviations (Colas et al. 2018).

Metrics (one number per run; all in units of episode return, so they can be read side by side):

``final``
    The mean ``episode_return`` of the training episodes that end in the last 10% of the run's env steps,
    i.e. with ``step > 0.9 · total_steps`` (from config.json); if none ends there, the return of the last
    finished episode. Measures where training got to.
``auc``
    The normalised area under the learning curve r(s), the training return interpolated linearly between
    the episodes' end steps s₁ < … < s_k: (1/(s_k − s₁)) ∫ r(s) ds over [s₁, s_k] by the trapezoid rule, the
    average return over training (one episode: its return). Measures sample efficiency: it rewards learning
    early, not only ending high.
``eval``
    The last ``eval_return`` in eval.csv: the mean return of the deterministic (greedy) policy over
    ``eval_episodes`` episodes at the final step. Free of exploration noise, but one evaluation per run.

Only finished runs count (config.json has ``finished: true``); unfinished ones are listed and left out.
Groups need at least 2 finished runs. :func:`hyperparameter_warnings` checks that the groups differ in one
setting only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.integrate

from rlcourse import plotting, stats
from rlcourse.common import runs as run_files
from rlcourse.common.runs import FINAL_FRACTION, RunDirError

__all__ = [
    "METRICS", "Aggregate", "CompareError", "Comparison", "Group", "GroupStats", "compare", "compare_folders",
    "compare_groups", "compare_many", "compare_scores", "hyperparameter_warnings", "learning_curve", "load_group",
    "metric_curve", "run_score",
]

METRICS = ("final", "auc", "eval")
# Settings that cannot change a result (resume is exact), left out of the hyperparameter check.
IGNORED_KEYS = frozenset({"checkpoint_every"})
# Keys of config.json compared besides the hyperparameters.
RUN_KEYS = ("algo", "env_id", "total_steps")
_ABSENT = "<absent>"


class CompareError(ValueError):
    """Groups that cannot be compared: too few finished runs, not a folder of runs, no eval data."""


# --------------------------------------------------------------------------- loading
@dataclass
class Group:
    """The finished runs of one folder."""

    name: str  # label used in tables and plots
    path: Path  # the folder
    runs: list = field(repr=False)  # finished runs (rlcourse.run.Run), sorted by seed
    unfinished: list[str] = field(default_factory=list)  # run folders left out because they are not finished
    ignored: list[str] = field(default_factory=list)  # subfolders that are not run directories

    @property
    def seeds(self) -> list[int]:
        return [_seed(r) for r in self.runs]


def _seed(run) -> int:
    return int(run.config.get("seed", -1))


def _task(run) -> str:
    return str(run.config.get("env_id", "?"))


def _tasks(groups: Sequence[Group]) -> list[str]:
    return sorted({_task(r) for g in groups for r in g.runs})


def load_group(path, name: str | None = None, min_runs: int = 2) -> Group:
    """Load the run directories inside ``path`` (a sweep folder), or one level further down (a folder of
    sweeps, e.g. one per task). Raises CompareError if ``path`` is missing, is itself a run directory, or
    holds fewer than ``min_runs`` finished runs."""
    from rlcourse.run import Run

    path = Path(path)
    if not path.is_dir():
        raise CompareError(f"{path} is not a folder; pass a folder of run directories (the --out of rlcourse sweep)")
    if (path / "config.json").exists():
        raise CompareError(f"{path} is a single run directory; compare takes folders of runs, e.g. the --out of "
                           "rlcourse sweep")
    folders, ignored = [], []
    for sub in sorted(p for p in path.iterdir() if p.is_dir()):
        if (sub / "config.json").exists():
            folders.append(sub)
        elif inner := sorted(p for p in sub.iterdir() if (p / "config.json").is_file()):
            folders.extend(inner)  # a folder of runs inside the group: e.g. one sweep per task
        else:
            ignored.append(sub.name)
    runs, unfinished = [], []
    for sub in folders:
        try:
            run = Run.load(sub)
        except (RunDirError, OSError, ValueError, KeyError) as exc:
            raise CompareError(f"cannot read the run directory {sub}: {exc}") from None
        if run.config.get("finished"):
            runs.append(run)
        else:
            unfinished.append(str(sub.relative_to(path)))
    runs.sort(key=lambda r: (r.config.get("seed", 0), r.path.name))
    if len(runs) < min_runs:
        extra = f" ({len(unfinished)} unfinished: {', '.join(unfinished)}; resume them with rlcourse sweep)" \
            if unfinished else ""
        raise CompareError(f"{path} holds {len(runs)} finished run{'s' if len(runs) != 1 else ''}{extra}; "
                           f"a comparison needs at least {min_runs} per group: run more seeds with rlcourse sweep")
    return Group(name=name or path.name or str(path), path=path, runs=runs, unfinished=unfinished, ignored=ignored)


def group_labels(paths: Sequence[Path], labels: Sequence[str] | None = None) -> list[str]:
    """Names for the groups: ``labels`` when given (one per folder, all different), else the folders' names,
    else their paths."""
    if labels is not None:
        if len(labels) != len(paths) or len(set(labels)) != len(labels):
            raise CompareError(f"labels must be {len(paths)} different names, one per folder, got {list(labels)!r}")
        return [str(x) for x in labels]
    for names in ([p.resolve().name or str(p) for p in paths], [str(p) for p in paths]):
        if len(set(names)) == len(names):
            return names
    return [chr(ord("A") + i) for i in range(len(paths))]


def _load_groups(dirs, labels: Sequence[str] | None) -> list[Group]:
    paths = [Path(d) for d in dirs]
    return [load_group(p, name=n) for p, n in zip(paths, group_labels(paths, labels), strict=True)]


# --------------------------------------------------------------------------- metrics
def _train_points(run) -> tuple[np.ndarray, np.ndarray]:
    steps = np.asarray(run.metrics.get("step", []), dtype=float)
    returns = np.asarray(run.metrics.get("episode_return", []), dtype=float)
    if steps.size == 0:
        raise CompareError(f"{run.path} logged no finished training episode (metrics.csv is empty)")
    return steps, returns


def _eval_points(run) -> tuple[np.ndarray, np.ndarray]:
    steps, values = learning_curve(run, "eval")
    if steps.size == 0:
        raise CompareError(f"{run.path} has no evaluation (eval.csv is empty); use --metric final or auc")
    return steps, values


def _total_steps(run, steps: np.ndarray) -> int:
    return int(run.config.get("total_steps") or steps[-1])


def final_return(run) -> float:
    """Metric ``final`` (:func:`rlcourse.common.runs.final_return`, the number ``train`` and ``sweep`` print)."""
    steps, returns = _train_points(run)
    return run_files.final_return(steps, returns, _total_steps(run, steps))


def normalised_auc(run) -> float:
    """Metric ``auc``: the trapezoid-rule average of the training-return curve over the steps it covers."""
    steps, returns = _train_points(run)
    if steps[-1] == steps[0]:  # one episode (or all ending at one step): no steps to average over
        return float(returns.mean())
    return float(scipy.integrate.trapezoid(returns, steps) / (steps[-1] - steps[0]))


def final_eval(run) -> float:
    """Metric ``eval``: the last evaluation return of the deterministic policy."""
    return float(_eval_points(run)[1][-1])


_METRIC_FUNCTIONS = {"final": final_return, "auc": normalised_auc, "eval": final_eval}
METRIC_DESCRIPTIONS = {
    "final": "mean training episode return over the last 10% of env steps",
    "auc": "normalised area under the training-return curve (average return over training)",
    "eval": "last evaluation return of the deterministic policy",
}


def _check_metric(metric: str) -> None:
    if metric not in METRICS:
        raise CompareError(f"unknown metric {metric!r}; choose one of: {', '.join(METRICS)}")


def run_score(run, metric: str = "final") -> float:
    """One run's score under ``metric`` (``final``, ``auc`` or ``eval``; see the module docstring)."""
    _check_metric(metric)
    value = _METRIC_FUNCTIONS[metric](run)
    if not math.isfinite(value):
        raise CompareError(f"{run.path}: metric {metric!r} is not finite ({value})")
    return value


def learning_curve(run, source: str = "train", smooth: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, values)`` of one run: training returns (``source="train"``) or evaluations (``"eval"``).
    ``smooth`` > 1 replaces each training return by the trailing mean of the last ``smooth`` episodes (fewer at
    the start); evaluations are not smoothed."""
    if source == "eval":
        steps = np.asarray(run.eval.get("step", []), dtype=float)
        return steps, np.asarray(run.eval.get("eval_return", []), dtype=float)
    if source != "train":
        raise ValueError(f"source must be 'train' or 'eval', got {source!r}")
    steps, values = _train_points(run)
    if smooth > 1:
        window = int(smooth)
        sums = np.convolve(values, np.ones(window))[: values.size]  # each return plus the window - 1 before it
        values = sums / np.minimum(np.arange(1, values.size + 1), window)
    return steps, values


def final_return_curve(run, grid) -> np.ndarray:
    """What metric ``final`` would have said had the run stopped at each step of ``grid``: the mean training
    return over the trailing 10% of the run's budget (NaN before the first episode ended, and after the run's
    last step)."""
    steps, returns = _train_points(run)
    total = _total_steps(run, steps)
    grid = np.asarray(grid, dtype=float)
    values = run_files.trailing_returns(steps, returns, grid, FINAL_FRACTION * total)
    return np.where(grid <= total, values, np.nan)


def auc_curve(run, grid) -> np.ndarray:
    """What metric ``auc`` would have said had the run stopped at each step of ``grid``: the average of the
    training-return curve from the first episode's end to that step (NaN before it; after the last episode,
    the whole run's ``auc``)."""
    steps, returns = _train_points(run)
    grid = np.asarray(grid, dtype=float)
    areas = scipy.integrate.cumulative_trapezoid(returns, steps, initial=0)  # up to each episode's end
    until = np.clip(grid, steps[0], steps[-1])
    k = np.searchsorted(steps, until, side="right") - 1  # the last episode ending at or before the step
    area = areas[k] + 0.5 * (returns[k] + np.interp(until, steps, returns)) * (until - steps[k])
    span = until - steps[0]
    values = np.where(span > 0, area / np.where(span > 0, span, 1.0), returns[0])
    return np.where((grid >= steps[0]) & (grid <= _total_steps(run, steps)), values, np.nan)


def metric_curve(run, metric: str, grid=None) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, values)``: the run's score under ``metric`` as if it had stopped at each step, so that a
    curve's right end is the number in the table. ``final`` and ``auc`` are evaluated on ``grid`` (default:
    100 steps up to the run's budget; NaN where the run has no data yet), ``eval`` at the steps where the
    policy was evaluated (``grid`` is ignored)."""
    _check_metric(metric)
    if metric == "eval":
        return _eval_points(run)
    if grid is None:
        grid = np.linspace(0, _total_steps(run, _train_points(run)[0]), 101)[1:]
    grid = np.asarray(grid, dtype=float)
    return grid, (final_return_curve if metric == "final" else auc_curve)(run, grid)


CURVE_LABELS = {
    "final": f"training return, mean over the last {100 * FINAL_FRACTION:g}% of steps",
    "auc": "average training return so far (auc)",
    "eval": "evaluation return (greedy policy)",
}


def plot_metric_curves(groups: Sequence[Group], ax, metric: str = "final", confidence: float = 0.95, seed: int = 0,
                       n_resamples: int = 2_000):
    """Each group's :func:`metric_curve` on ``ax``: the mean over its runs with a pointwise bootstrap CI.
    ``final``/``auc``: a line and a band on a common grid of steps; ``eval``: points with error bars at the
    evaluation steps, so a single evaluation still shows."""
    rng = np.random.default_rng(seed)
    budget = max(int(r.config.get("total_steps") or 1) for g in groups for r in g.runs)
    grid = np.linspace(0, budget, 101)[1:]
    for index, group in enumerate(groups):
        color, label = f"C{index}", f"{group.name} (n={len(group.runs)})"
        curves = []
        for steps, values in (metric_curve(r, metric, grid) for r in group.runs):
            steps, first = np.unique(steps, return_index=True)  # one point a step: the first evaluation there
            defined = np.isfinite(values[first])
            if defined.any():
                curves.append((steps[defined], values[first][defined]))
        at = np.unique(np.concatenate([steps for steps, _ in curves]))
        band = plotting.aggregate_curves(curves, grid=at, confidence=confidence, n_resamples=n_resamples, seed=rng)
        if metric == "eval" or at.size < 3:
            error = np.vstack([band.mean - band.low, band.high - band.mean])
            ax.errorbar(band.steps, band.mean, yerr=np.nan_to_num(error), color=color, marker="o", capsize=3,
                        linewidth=1.5, label=label)
        else:
            plotting._mean_and_band(ax, band.steps, band.mean, band.low, band.high, color, label)
    return plotting._finish(ax, "env steps", CURVE_LABELS[metric])


def plot_curves_png(groups: Sequence[Group], path, metric: str = "final", confidence: float = 0.95, seed: int = 0,
                    n_resamples: int = 2_000) -> Path:
    """The groups' metric curves (:func:`plot_metric_curves`) as a PNG at ``path``, one panel per task when
    the runs cover several environments (drawn without pyplot, so any matplotlib backend works)."""

    def draw(ax, task: str) -> None:
        on_task = [Group(g.name, g.path, [r for r in g.runs if _task(r) == task]) for g in groups]
        plot_metric_curves(on_task, ax, metric=metric, confidence=confidence, seed=seed, n_resamples=n_resamples)
        ax.set_title(f"{task}: mean over runs, {100 * confidence:g}% bootstrap CI")

    return plotting._write_png(path, draw, _tasks(groups))


# --------------------------------------------------------------------------- hyperparameters
def _settings(run) -> dict[str, str]:
    """Canonical JSON strings of the settings that define a run (not its seed)."""
    hyperparameters = run.config.get("hyperparameters") or {}
    settings = {**{key: run.config.get(key) for key in RUN_KEYS}, **hyperparameters}
    return {key: json.dumps(value, sort_keys=True) for key, value in settings.items() if key not in IGNORED_KEYS}


def _show(value: str) -> str:
    if value == _ABSENT:
        return "(absent)"
    loaded = json.loads(value)
    return loaded if isinstance(loaded, str) else value


def _unfinished_warnings(groups: Sequence[Group]) -> list[str]:
    return [f"left out {len(g.unfinished)} unfinished run(s) of {g.name}: {', '.join(g.unfinished)}"
            for g in groups if g.unfinished]


def hyperparameter_warnings(a: Group, b: Group) -> tuple[list[str], list[str]]:
    """``(compared, warnings)``: the settings that separate the groups, and what looks wrong (one line each).
    ``compared`` lists ``"key: A=value, B=value"`` for every setting constant within each group but different
    between them, i.e. what is being compared. One such setting (or only the algorithm, with the settings it
    fixes) is a clean comparison; warned about are more than one differing setting (the effect cannot be pinned
    on one), a setting that varies within a group, a different environment or step budget, and the same seeds
    with the same settings on both sides (copies, not independent samples)."""
    from rlcourse.registry import ALGORITHMS

    groups = (a, b)
    settings = [[(run, _settings(run)) for run in g.runs] for g in groups]
    warnings: list[str] = []
    values, between = {}, []  # values: key -> per group: value -> the names of the runs that have it
    for key in sorted({key for runs in settings for _, s in runs for key in s}):
        values[key] = [{} for _ in groups]
        for g, by_value, runs in zip(groups, values[key], settings, strict=True):
            for run, s in runs:
                by_value.setdefault(s.get(key, _ABSENT), []).append(run.path.name)
            if len(by_value) > 1:
                listed = "; ".join(f"{_show(v)} ({', '.join(r)})" for v, r in by_value.items())
                warnings.append(f"{key} varies within {g.name}: {listed}")
        if all(len(v) == 1 for v in values[key]) and values[key][0].keys() != values[key][1].keys():
            between.append(key)

    def pair(key: str) -> str:
        va, vb = (next(iter(v)) for v in values[key])
        return f"{key}: {a.name}={_show(va)}, {b.name}={_show(vb)}"

    for key, what in (("env_id", "ran on different environments"),
                      ("total_steps", "trained for different numbers of steps")):
        if key in between:
            warnings.append(f"the groups {what} ({pair(key)})")
    others = [k for k in between if k not in ("env_id", "total_steps")]
    if "algo" in others:
        algos = [json.loads(next(iter(v))) for v in values["algo"]]
        implied = {key for algo in algos if algo in ALGORITHMS for key in ALGORITHMS[algo].fixed}
        one_sided = {k for k in others if any(_ABSENT in v for v in values[k])}
        extra = [k for k in others if k != "algo" and k not in implied and k not in one_sided]
        if extra:
            warnings.append(f"besides the algorithm ({pair('algo')}), the groups differ in: "
                            + "; ".join(pair(k) for k in extra))
    elif len(others) > 1:
        warnings.append(f"the groups differ in {len(others)} settings, so a difference in scores cannot be pinned "
                        "on one: " + "; ".join(pair(k) for k in others))
    by_seed = [{_seed(run): s for run, s in runs} for runs in settings]
    copies = sorted(s for s in set(by_seed[0]) & set(by_seed[1]) if by_seed[0][s] == by_seed[1][s])
    if copies:
        warnings.append(f"both groups hold runs with the same settings and seeds ({', '.join(map(str, copies))}): "
                        "those runs are copies of each other (training is deterministic), not independent samples")
    return [pair(k) for k in between], warnings + _unfinished_warnings(groups)


def _num(x: float) -> str:
    return f"{x:.4g}" if math.isfinite(x) else str(x)


def _p(p: float) -> str:
    return f"{p:.3g}" if p >= 1e-4 else f"{p:.1e}"


def _ci(interval: tuple[float, float]) -> str:
    return f"[{_num(interval[0])}, {_num(interval[1])}]"


def _seed_list(seeds: Sequence[int]) -> str:
    seeds = sorted(seeds)
    if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))


def _report_head(names: str, metric: str) -> list[str]:
    return [f"# rlcourse compare: {names}", "",
            f"Metric `{metric}`: {METRIC_DESCRIPTIONS.get(metric, metric)}, one score per run.", ""]


def _warnings_section(warnings: Sequence[str]) -> list[str]:
    return ["", "## Warnings", ""] + [f"- {w}" for w in warnings] if warnings else []


# --------------------------------------------------------------------------- statistics
@dataclass
class GroupStats:
    """Summary of one group's per-run scores."""

    name: str
    scores: np.ndarray  # (n,) one score per run
    seeds: list[int] | None  # the runs' seeds (same order), or None
    n: int
    mean: float
    std: float  # sample standard deviation (ddof = 1)
    ci: tuple[float, float]  # bootstrap confidence interval of the mean

    def _cells(self) -> str:
        """The n, mean, std, CI and seeds columns of the reports' per-group tables."""
        seeds = _seed_list(self.seeds) if self.seeds is not None else "—"
        return f"{self.n} | {_num(self.mean)} | {_num(self.std)} | {_ci(self.ci)} | {seeds} |"


@dataclass
class Comparison:
    """The result of comparing group A with group B, at the levels ``confidence``, ``alpha`` and ``target_power``."""

    metric: str  # the per-run score used
    a: GroupStats
    b: GroupStats
    difference: float  # mean(A) − mean(B)
    difference_ci: tuple[float, float]  # bootstrap CI of the difference (groups resampled independently)
    welch: stats.TTestResult | None  # two-sided Welch t-test, or None when both groups are constant
    prob_improvement: float  # P(A > B): the chance that a random run of A beats one of B (ties ½)
    # The power of a one-sided Welch test at level alpha with min(n_A, n_B) seeds, and the seeds per group for
    # target_power, if the observed difference and std's were the true ones (None: no difference, or no spread).
    power: float | None
    seeds_needed: int | None
    confidence: float = 0.95
    alpha: float = 0.05
    target_power: float = 0.8
    compared: list[str] = field(default_factory=list)  # the settings that differ between the groups: "key: A=…, B=…"
    warnings: list[str] = field(default_factory=list)  # hyperparameter and data warnings, one line each
    notes: list[str] = field(default_factory=list)  # remarks on the numbers, e.g. why seeds_needed is None

    @property
    def pvalue(self) -> float | None:
        return None if self.welch is None else self.welch.pvalue

    def reading(self) -> str:
        """A plain-language sentence stating what the numbers support."""
        text = (f"{self.a.name} − {self.b.name} = {_num(self.difference)} "
                f"({100 * self.confidence:g}% CI {_ci(self.difference_ci)})")
        if self.welch is None:
            return text + "; every run of both groups scored the same, so there is nothing to test."
        text += f"; Welch p = {_p(self.welch.pvalue)}: "
        text += (f"a significant difference at α = {self.alpha:g}." if self.welch.pvalue < self.alpha
                 else f"not significant at α = {self.alpha:g} (which does not show that they are equal).")
        if self.seeds_needed is not None:
            text += (f" Detecting a true difference of {_num(abs(self.difference))} with "
                     f"{100 * self.target_power:g}% power would take {self.seeds_needed} seeds per group "
                     f"(you have {min(self.a.n, self.b.n)}).")
        return text

    def to_markdown(self, include_warnings: bool = True, plot: str | None = None) -> str:
        """The report: metric, per-group table, comparison table, reading, warnings, plot link."""
        a, b, welch = self.a.name, self.b.name, self.welch
        level = f"{100 * self.confidence:g}%"
        test = f"{_num(welch.statistic)} | {_num(welch.df)} | {_p(welch.pvalue)}" if welch else "— | — | —"
        power = f"{self.power:.2f}" if self.power is not None else "—"
        needed = self.seeds_needed if self.seeds_needed is not None else "—"
        lines = _report_head(f"{a} vs {b}", self.metric) + [
            f"| group | n | mean | std | {level} CI of the mean | seeds |",
            "|---|---:|---:|---:|---|---|",
            *(f"| {g.name} | {g._cells()}" for g in (self.a, self.b)),
            "",
            f"| {a} − {b} | {level} CI (bootstrap) | Welch t | df | p (two-sided) | P({a} > {b}) | "
            f"power at n={min(self.a.n, self.b.n)} | seeds for {100 * self.target_power:g}% power |",
            "|---:|---|---:|---:|---:|---:|---:|---:|",
            f"| {_num(self.difference)} | {_ci(self.difference_ci)} | {test} | {self.prob_improvement:.2f} | "
            f"{power} | {needed} |",
            "",
            self.reading(),
            "",
            "Power and seeds needed treat the observed difference and standard deviations as the true ones "
            "(Colas et al. 2018); with few seeds these estimates are noisy themselves.",
            "",
            "Compared: " + ("; ".join(self.compared) + "." if self.compared
                            else "the groups have the same settings (e.g. two halves of one seed study)."),
        ]
        if self.notes:
            lines += [""] + [f"Note: {n}" for n in self.notes]
        if include_warnings:
            lines += _warnings_section(self.warnings)
        if plot:
            lines += ["", f"![learning curves]({plot})"]
        return "\n".join(lines) + "\n"


def _group_stats(name: str, scores: np.ndarray, seeds, confidence: float, n_resamples: int, rng) -> GroupStats:
    low, high = stats.bootstrap_ci(scores, np.mean, n_resamples=n_resamples, confidence=confidence, seed=rng)
    return GroupStats(name=name, scores=scores, seeds=list(seeds) if seeds is not None else None, n=scores.size,
                      mean=float(scores.mean()), std=float(scores.std(ddof=1)), ci=(low, high))


def compare_scores(a, b, names: tuple[str, str] = ("A", "B"), metric: str = "score",
                   seeds: tuple[Sequence[int] | None, Sequence[int] | None] = (None, None), confidence: float = 0.95,
                   alpha: float = 0.05, power: float = 0.8, n_resamples: int = 10_000,
                   seed: int | np.random.Generator | None = 0) -> Comparison:
    """Compare two groups of per-run scores (the statistics behind ``rlcourse compare``): ``a`` and ``b`` hold
    one finite score per run, at least 2 each; ``names``, ``metric`` and ``seeds`` only label the report.
    ``confidence`` is the level of the bootstrap intervals, ``alpha`` that of the Welch test (two-sided for p,
    one-sided in the power analysis), and ``power`` the power that ``seeds_needed`` is sized for; ``seed`` makes
    the bootstrap reproducible (an int, a Generator or None)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    for name, x in zip(names, (a, b), strict=True):
        if x.ndim != 1 or x.size < 2:
            raise CompareError(f"group {name} needs at least 2 scores (one per finished run), got {x.size}")
        if not np.isfinite(x).all():
            raise CompareError(f"group {name} has non-finite scores: {x.tolist()}")
    rng = np.random.default_rng(seed)
    ga = _group_stats(names[0], a, seeds[0], confidence, n_resamples, rng)
    gb = _group_stats(names[1], b, seeds[1], confidence, n_resamples, rng)
    diff_ci = stats.bootstrap_diff_ci(a, b, np.mean, n_resamples=n_resamples, confidence=confidence, seed=rng)
    difference = ga.mean - gb.mean
    constant = np.ptp(a) == 0 and np.ptp(b) == 0
    welch = None if constant else stats.welch_ttest(a, b)
    achieved = needed = None
    notes = []
    if not constant and difference != 0:
        eps = abs(difference)
        achieved = stats.welch_power(eps, ga.std, gb.std, min(ga.n, gb.n), alpha=alpha)
        try:
            needed = stats.seeds_needed(eps, ga.std, gb.std, alpha=alpha, power=power)
        except ValueError:
            notes.append("the observed difference is tiny next to the spread: more than 100000 seeds per group "
                         "would be needed to detect it")
    return Comparison(metric=metric, a=ga, b=gb, difference=difference, difference_ci=diff_ci, welch=welch,
                      prob_improvement=stats.probability_of_improvement(a, b), power=achieved, seeds_needed=needed,
                      confidence=confidence, alpha=alpha, target_power=power, notes=notes)


def compare_groups(a: Group, b: Group, metric: str = "final", **kwargs: Any) -> Comparison:
    """Score every run of two loaded groups under ``metric`` and compare (kwargs: :func:`compare_scores`)."""
    _check_metric(metric)
    scores = [np.array([run_score(r, metric) for r in g.runs]) for g in (a, b)]
    result = compare_scores(*scores, names=(a.name, b.name), metric=metric, seeds=(a.seeds, b.seeds), **kwargs)
    result.compared, result.warnings = hyperparameter_warnings(a, b)
    return result


def compare(dir_a, dir_b, metric: str = "final", out=None, labels: Sequence[str] | None = None,
            confidence: float = 0.95, n_resamples: int = 10_000, seed: int = 0) -> Comparison:
    """Compare the runs in ``dir_a`` with those in ``dir_b`` (two sweep folders) under ``metric`` (``final``,
    ``auc`` or ``eval``; see the module docstring); ``labels`` name the two groups (default: the folders' names).
    With ``out``, writes ``report.md`` (``result.to_markdown()``) and ``curves.png`` (both groups' curves of the
    metric against env steps, mean with a bootstrap CI: see :func:`metric_curve`) into that folder. The
    bootstrap is seeded, so the report is reproducible."""
    _check_metric(metric)
    a, b = _load_groups([dir_a, dir_b], labels)
    result = compare_groups(a, b, metric=metric, confidence=confidence, n_resamples=n_resamples, seed=seed)
    if out is not None:
        _write_report(out, [a, b], result, confidence, seed)
    return result


# --------------------------------------------------------------------------- several groups and tasks
@dataclass
class Aggregate:
    """Several groups compared over one or more tasks (Agarwal et al. 2021's aggregates)."""

    metric: str  # the per-run score used
    groups: list[str]  # the groups' names, the first being the baseline of `improvement`
    tasks: list[str]  # the environments, in column order
    scores: dict[str, np.ndarray]  # group -> (runs, tasks) raw scores (runs ordered by seed within each task)
    # group -> the (runs, tasks) scores the aggregates use: with several tasks min–max normalised per task over
    # every run compared there (0 = the worst run on that task, 1 = the best), so no task dominates by its scale
    normalised: dict[str, np.ndarray]
    per_task: dict[str, dict[str, GroupStats]]  # task -> group -> GroupStats of the raw scores
    # group -> (IQM, (low, high)) of `normalised` over runs and tasks, with a stratified bootstrap CI
    iqm: dict[str, tuple[float, tuple[float, float]]]
    improvement: dict[str, float]  # group -> P(group > baseline) averaged over tasks (every group but the first)
    confidence: float = 0.95  # level of the intervals
    warnings: list[str] = field(default_factory=list)  # unfinished runs left out, different step budgets

    def to_markdown(self, plots: Sequence[tuple[str, str]] = ()) -> str:
        """The report: per-task table, aggregate table, how to read it, and the plots."""
        level = f"{100 * self.confidence:g}%"
        base = self.groups[0]
        lines = _report_head(", ".join(self.groups), self.metric) + [
            f"| task | group | n | mean | std | {level} CI of the mean | seeds |",
            "|---|---|---:|---:|---:|---|---|",
            *(f"| {task} | {name} | {self.per_task[task][name]._cells()}"
              for task in self.tasks for name in self.groups),
            "",
            f"| group | IQM {'score' if len(self.tasks) == 1 else 'normalised score'} | {level} CI (stratified "
            f"bootstrap) | P(group > {base}) |",
            "|---|---:|---|---:|",
        ]
        for name in self.groups:
            centre, interval = self.iqm[name]
            better = f"{self.improvement[name]:.2f}" if name in self.improvement else "—"
            lines.append(f"| {name} | {_num(centre)} | {_ci(interval)} | {better} |")
        lines += ["", "IQM: the mean of the middle 50% of all runs' scores, robust to one odd seed; P(group > "
                  f"{base}): the chance that a random run of the group beats a random run of {base} on the same "
                  "task, averaged over tasks (Agarwal et al. 2021)."]
        if len(self.tasks) > 1:
            lines += ["", "Normalised score: per task, (score − lowest) / (highest − lowest) over every run compared "
                      "on that task, so each task weighs the same; it changes when groups are added."]
        lines += _warnings_section(self.warnings)
        lines += [""] + [f"![{title}]({file})" for title, file in plots]
        return "\n".join(lines) + "\n"


def _score_table(groups: Sequence[Group], metric: str) -> tuple[list[str], dict[str, np.ndarray], dict]:
    tasks = _tasks(groups)
    scores, seeds = {}, {}
    for g in groups:
        columns, seeds[g.name] = [], {}
        for task in tasks:
            on_task = [r for r in g.runs if _task(r) == task]
            if len(on_task) < 2:
                raise CompareError(f"group {g.name} has {len(on_task)} finished run(s) on {task}; each group needs at "
                                   f"least 2 on every task compared ({', '.join(tasks)}): run them with rlcourse sweep")
            columns.append([run_score(r, metric) for r in on_task])
            seeds[g.name][task] = [_seed(r) for r in on_task]
        if len({len(c) for c in columns}) > 1:
            listed = ", ".join(f"{len(c)} on {t}" for t, c in zip(tasks, columns, strict=True))
            raise CompareError(f"group {g.name} has {listed}; aggregates over tasks need the same number of runs on "
                               "each task: run the missing seeds with rlcourse sweep")
        scores[g.name] = np.array(columns, dtype=float).T
    return tasks, scores, seeds


def compare_many(groups: Sequence[Group], metric: str = "final", confidence: float = 0.95, n_resamples: int = 10_000,
                 seed: int = 0) -> Aggregate:
    """Compare any number of loaded groups over the tasks their runs cover (see :class:`Aggregate`)."""
    _check_metric(metric)
    if len(groups) < 2:
        raise CompareError("a comparison needs at least two groups")
    tasks, scores, seeds = _score_table(groups, metric)
    rng = np.random.default_rng(seed)
    per_task = {task: {name: _group_stats(name, scores[name][:, j], seeds[name][task], confidence, n_resamples, rng)
                       for name in scores} for j, task in enumerate(tasks)}
    normalised = scores
    if len(tasks) > 1:
        every = np.concatenate(list(scores.values()), axis=0)
        low, high = every.min(axis=0), every.max(axis=0)
        span = np.where(high > low, high - low, 1.0)
        normalised = {name: (m - low) / span for name, m in scores.items()}
    iqm = {}
    for name, m in normalised.items():
        low, high = stats.stratified_bootstrap_ci(m, stats.iqm, n_resamples=n_resamples, confidence=confidence,
                                                  seed=rng)
        iqm[name] = (float(stats.iqm(m)), (float(low), float(high)))
    base = groups[0].name
    improvement = {g.name: stats.probability_of_improvement(scores[g.name], scores[base]) for g in groups[1:]}
    warnings = _unfinished_warnings(groups)
    for task in tasks:
        budgets = {g.name: sorted({int(r.config.get("total_steps") or 0) for r in g.runs if _task(r) == task})
                   for g in groups}
        if len({tuple(b) for b in budgets.values()}) > 1:
            warnings.append(f"the groups ran {task} for different numbers of steps ("
                            + ", ".join(f"{n}={'/'.join(map(str, b))}" for n, b in budgets.items()) + ")")
    return Aggregate(metric=metric, groups=[g.name for g in groups], tasks=tasks, scores=scores, normalised=normalised,
                     per_task=per_task, iqm=iqm, improvement=improvement, confidence=confidence, warnings=warnings)


def _write_report(out, groups: Sequence[Group], result: Comparison | Aggregate, confidence: float, seed: int) -> None:
    """Write report.md and its plots into ``out``: curves.png, and for an Aggregate iqm.png and profiles.png."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plot_curves_png(groups, out / "curves.png", metric=result.metric, confidence=confidence, seed=seed)
    if isinstance(result, Comparison):
        (out / "report.md").write_text(result.to_markdown(plot="curves.png"))
        return
    over = f"over {len(result.tasks)} task(s), {100 * confidence:g}% CI"
    scale = "score" if len(result.tasks) == 1 else "normalised score"

    def iqm(ax, _) -> None:
        plotting.plot_iqm_bars(result.normalised, ax=ax, confidence=confidence, seed=seed).set_title(f"IQM {over}")

    def profiles(ax, _) -> None:
        plotting.plot_performance_profiles(result.normalised, ax=ax, confidence=confidence, seed=seed,
                                           xlabel=f"{scale} τ").set_title(f"performance profiles {over}")

    plotting._write_png(out / "iqm.png", iqm)
    plotting._write_png(out / "profiles.png", profiles)
    plots = [("curves", "curves.png"), ("IQM", "iqm.png"), ("performance profiles", "profiles.png")]
    (out / "report.md").write_text(result.to_markdown(plots=plots))


def compare_folders(dirs, metric: str = "final", out=None, labels: Sequence[str] | None = None,
                    confidence: float = 0.95, n_resamples: int = 10_000, seed: int = 0):
    """``rlcourse compare``: two groups on one task get :func:`compare` (Welch test, CIs, power); more groups,
    or runs on several tasks, get :func:`compare_many` (IQM, probability of improvement, performance profiles).
    A group folder holds run directories, or folders of them (e.g. one sweep per task). With ``out``, writes
    report.md and its plots there."""
    _check_metric(metric)
    groups = _load_groups(dirs, labels)
    if len(groups) == 2 and len(_tasks(groups)) == 1:
        result = compare_groups(*groups, metric=metric, confidence=confidence, n_resamples=n_resamples, seed=seed)
    else:
        result = compare_many(groups, metric=metric, confidence=confidence, n_resamples=n_resamples, seed=seed)
    if out is not None:
        _write_report(out, groups, result, confidence, seed)
    return result
