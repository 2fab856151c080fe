"""Compare two groups of runs (two sweeps) honestly: per-seed scores, a test, intervals, power.

A *group* is a folder whose subfolders are run directories, e.g. the ``--out`` of
``rlcourse sweep``. Each finished run gives one score (its *metric*); the groups' scores are
then compared with :mod:`rlcourse.stats`:

* per group: n, mean, standard deviation (ddof = 1), 95% percentile-bootstrap CI of the mean;
* between groups: the difference of means A − B with its bootstrap CI (each group resampled on
  its own), Welch's t-test (two-sided), the probability of improvement P(A > B) (Agarwal et al.
  2021), the power of a one-sided Welch test at the groups' size, and the seeds per group needed
  for 80% power at the observed difference and standard deviations (Colas et al. 2018).

Metrics (one number per run; all in units of episode return, so they can be read side by side):

``final``
    The mean ``episode_return`` of the training episodes that end in the last 10% of the run's
    env steps, i.e. with ``step > 0.9 · total_steps`` (``total_steps`` from config.json). If no
    episode ends there (episodes longer than the window), the return of the last finished
    episode. Measures where training got to.
``auc``
    The normalised area under the learning curve: r(s), the training return as a function of env
    steps, interpolated linearly between the episodes' end steps s₁ < … < s_k, integrated by the
    trapezoid rule and divided by the steps covered, (1/(s_k − s₁)) ∫ r(s) ds over [s₁, s_k].
    The average return over training (a run with one episode scores that episode's return).
    Measures sample efficiency: it rewards learning early, not only ending high.
``eval``
    The last ``eval_return`` in eval.csv: the mean return of the deterministic (greedy) policy
    over ``eval_episodes`` episodes at the end of training (the run loop evaluates at the final
    step). Free of exploration noise, but one evaluation per run.

Only finished runs count (config.json has ``finished: true``); unfinished ones are listed and
left out. Groups need at least 2 finished runs.

The hyperparameter check: settings that are constant within each group but differ between the
groups are what is being compared. One such setting (or only the algorithm, with the settings
it fixes) is a clean comparison; anything else is warned about, listing keys and values: more
than one differing setting (the effect cannot be pinned on one), a setting that varies within a
group, a different environment or step budget, and the same seeds with the same settings on
both sides (copies, not independent samples).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rlcourse import stats
from rlcourse.common import runs as run_files
from rlcourse.common.runs import FINAL_FRACTION, RunDirError

__all__ = [
    "METRICS",
    "Aggregate",
    "CompareError",
    "Comparison",
    "Group",
    "GroupStats",
    "compare",
    "compare_folders",
    "compare_groups",
    "compare_many",
    "compare_scores",
    "hyperparameter_warnings",
    "learning_curve",
    "load_group",
    "metric_curve",
    "run_score",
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
    """The finished runs of one folder.

    Attributes:
        name: label used in tables and plots.
        path: the folder.
        runs: finished runs (:class:`rlcourse.run.Run`), sorted by seed.
        unfinished: names of the run folders left out because they are not finished.
        ignored: names of subfolders that are not run directories.
    """

    name: str
    path: Path
    runs: list = field(repr=False)
    unfinished: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)

    @property
    def seeds(self) -> list[int]:
        return [int(r.config.get("seed", -1)) for r in self.runs]


def load_group(path, name: str | None = None, min_runs: int = 2) -> Group:
    """Load the run directories inside ``path`` (a sweep folder), or one level further down
    (a folder of sweeps, e.g. one per task).

    Raises:
        CompareError: ``path`` is missing, is itself a run directory, or holds fewer than
            ``min_runs`` finished runs.
    """
    from rlcourse.run import Run

    path = Path(path)
    if not path.is_dir():
        raise CompareError(f"{path} is not a folder; pass a folder of run directories (the --out of rlcourse sweep)")
    if (path / "config.json").exists():
        raise CompareError(
            f"{path} is a single run directory; compare takes folders of runs, e.g. the --out of rlcourse sweep"
        )
    runs, unfinished, ignored = [], [], []
    folders = []
    for sub in sorted(p for p in path.iterdir() if p.is_dir()):
        inner = sorted(p for p in sub.iterdir() if (p / "config.json").is_file()) if sub.is_dir() else []
        if (sub / "config.json").exists():
            folders.append(sub)
        elif inner:  # a folder of runs inside the group: e.g. one sweep per task
            folders.extend(inner)
        else:
            ignored.append(sub.name)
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
    group = Group(name=name or path.name or str(path), path=path, runs=runs, unfinished=unfinished, ignored=ignored)
    if len(runs) < min_runs:
        extra = f" ({len(unfinished)} unfinished: {', '.join(unfinished)}; resume them with rlcourse sweep)" \
            if unfinished else ""
        raise CompareError(
            f"{path} holds {len(runs)} finished run{'s' if len(runs) != 1 else ''}{extra}; "
            f"a comparison needs at least {min_runs} per group: run more seeds with rlcourse sweep"
        )
    return group


# --------------------------------------------------------------------------- metrics


def _train_points(run) -> tuple[np.ndarray, np.ndarray]:
    steps = np.asarray(run.metrics.get("step", []), dtype=float)
    returns = np.asarray(run.metrics.get("episode_return", []), dtype=float)
    if steps.size == 0:
        raise CompareError(f"{run.path} logged no finished training episode (metrics.csv is empty)")
    return steps, returns


def _total_steps(run, steps: np.ndarray) -> int:
    return int(run.config.get("total_steps") or steps[-1])


def final_return(run) -> float:
    """Metric ``final``: mean training return of the episodes ending in the last 10% of the steps
    (:func:`rlcourse.common.runs.final_return`, the number ``train`` and ``sweep`` print too)."""
    steps, returns = _train_points(run)
    return run_files.final_return(steps, returns, _total_steps(run, steps))


def final_return_curve(run, grid) -> np.ndarray:
    """What metric ``final`` would have said had the run stopped at each step of ``grid``: the
    mean training return over the trailing 10% of the run's budget (NaN before the first episode
    ended, and after the run's last step). The curve ``compare`` plots, so that its right end is
    the table's number."""
    steps, returns = _train_points(run)
    total = _total_steps(run, steps)
    grid = np.asarray(grid, dtype=float)
    values = run_files.trailing_returns(steps, returns, grid, FINAL_FRACTION * total)
    return np.where(grid <= total, values, np.nan)


def normalised_auc(run) -> float:
    """Metric ``auc``: the trapezoid-rule average of the training-return curve over the steps it covers."""
    steps, returns = _train_points(run)
    if steps.size == 1 or steps[-1] == steps[0]:
        return float(returns.mean())
    area = np.sum(0.5 * (returns[1:] + returns[:-1]) * np.diff(steps))
    return float(area / (steps[-1] - steps[0]))


def final_eval(run) -> float:
    """Metric ``eval``: the last evaluation return of the deterministic policy."""
    values = np.asarray(run.eval.get("eval_return", []), dtype=float)
    if values.size == 0:
        raise CompareError(f"{run.path} has no evaluation (eval.csv is empty); use --metric final or auc")
    return float(values[-1])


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

    ``smooth`` > 1 replaces each training return by the mean of the last ``smooth`` episodes
    (fewer at the start), the usual trailing moving average; evaluations are not smoothed.
    """
    if source == "eval":
        steps = np.asarray(run.eval.get("step", []), dtype=float)
        values = np.asarray(run.eval.get("eval_return", []), dtype=float)
        return steps, values
    if source != "train":
        raise ValueError(f"source must be 'train' or 'eval', got {source!r}")
    steps, values = _train_points(run)
    if smooth > 1:
        cumulative = np.concatenate([[0.0], np.cumsum(values)])
        idx = np.arange(1, values.size + 1)
        start = np.maximum(0, idx - int(smooth))
        values = (cumulative[idx] - cumulative[start]) / (idx - start)
    return steps, values


# --------------------------------------------------------------------------- hyperparameters


def _settings(run) -> dict[str, str]:
    """Canonical JSON strings of the settings that define a run (not its seed)."""
    config = run.config
    out = {key: json.dumps(config.get(key), sort_keys=True) for key in RUN_KEYS}
    for key, value in (config.get("hyperparameters") or {}).items():
        if key not in IGNORED_KEYS:
            out[key] = json.dumps(value, sort_keys=True)
    return out


def _show(value: str) -> str:
    if value == _ABSENT:
        return "(absent)"
    loaded = json.loads(value)
    return loaded if isinstance(loaded, str) else value


def _fixed_by_algorithm(algos: Sequence[str]) -> set[str]:
    from rlcourse.registry import ALGORITHMS

    return {key for algo in algos if algo in ALGORITHMS for key in ALGORITHMS[algo].fixed}


def hyperparameter_warnings(a: Group, b: Group) -> tuple[list[str], list[str]]:
    """``(compared, warnings)``: the settings that separate the groups, and what looks wrong.

    ``compared`` lists ``"key: A=value, B=value"`` for every setting constant within each
    group and different between them. ``warnings`` are one-line messages (see the module
    docstring for the rules).
    """
    settings = {g.name: [(run.path.name, _settings(run)) for run in g.runs] for g in (a, b)}
    keys = sorted({k for g in settings.values() for _, s in g for k in s})
    values: dict[str, dict[str, dict[str, list[str]]]] = {}  # key -> group -> value -> run names
    for key in keys:
        values[key] = {}
        for name, runs in settings.items():
            per_value: dict[str, list[str]] = {}
            for run_name, s in runs:
                per_value.setdefault(s.get(key, _ABSENT), []).append(run_name)
            values[key][name] = per_value
    warnings: list[str] = []
    between = []
    for key in keys:
        for name in (a.name, b.name):
            if len(values[key][name]) > 1:
                listed = "; ".join(f"{_show(v)} ({', '.join(r)})" for v, r in values[key][name].items())
                warnings.append(f"{key} varies within {name}: {listed}")
        va, vb = values[key][a.name], values[key][b.name]
        if len(va) == 1 and len(vb) == 1 and next(iter(va)) != next(iter(vb)):
            between.append(key)

    def pair(key: str) -> str:
        va, vb = next(iter(values[key][a.name])), next(iter(values[key][b.name]))
        return f"{key}: {a.name}={_show(va)}, {b.name}={_show(vb)}"

    compared = [pair(k) for k in between]
    if "env_id" in between:
        warnings.append(f"the groups ran on different environments ({pair('env_id')})")
    if "total_steps" in between:
        warnings.append(f"the groups trained for different numbers of steps ({pair('total_steps')})")
    others = [k for k in between if k not in ("env_id", "total_steps")]
    if "algo" in others:
        algos = [json.loads(next(iter(values["algo"][g.name]))) for g in (a, b)]
        implied = _fixed_by_algorithm(algos)
        one_sided = {k for k in others if _ABSENT in values[k][a.name] or _ABSENT in values[k][b.name]}
        extra = [k for k in others if k != "algo" and k not in implied and k not in one_sided]
        if extra:
            warnings.append(
                f"besides the algorithm ({pair('algo')}), the groups differ in: " + "; ".join(pair(k) for k in extra)
            )
    elif len(others) > 1:
        warnings.append(
            f"the groups differ in {len(others)} settings, so a difference in scores cannot be pinned on one: "
            + "; ".join(pair(k) for k in others)
        )
    by_seed = [{int(r.config.get("seed", -1)): _settings(r) for r in g.runs} for g in (a, b)]
    copies = sorted(s for s in set(by_seed[0]) & set(by_seed[1]) if by_seed[0][s] == by_seed[1][s])
    if copies:
        warnings.append(
            f"both groups hold runs with the same settings and seeds ({', '.join(map(str, copies))}): "
            "those runs are copies of each other (training is deterministic), not independent samples"
        )
    for g in (a, b):
        if g.unfinished:
            warnings.append(f"left out {len(g.unfinished)} unfinished run(s) of {g.name}: {', '.join(g.unfinished)}")
    return compared, warnings


# --------------------------------------------------------------------------- statistics


@dataclass
class GroupStats:
    """Summary of one group's per-run scores.

    Attributes:
        name: the group's label.
        scores: (n,) one score per run.
        seeds: the runs' seeds (same order), or None.
        n, mean, std: size, mean and sample standard deviation (ddof = 1).
        ci: bootstrap confidence interval of the mean, ``(low, high)``.
    """

    name: str
    scores: np.ndarray
    seeds: list[int] | None
    n: int
    mean: float
    std: float
    ci: tuple[float, float]


@dataclass
class Comparison:
    """The result of comparing group A with group B.

    Attributes:
        metric: the per-run score used.
        a, b: :class:`GroupStats`.
        difference: mean(A) − mean(B).
        difference_ci: bootstrap CI of the difference (groups resampled independently).
        welch: two-sided Welch t-test (:class:`rlcourse.stats.TTestResult`), or None when both
            groups are constant.
        prob_improvement: P(A > B), the chance that a random run of A beats one of B (ties ½).
        power: power of a one-sided Welch test at level ``alpha`` with min(n_A, n_B) seeds, if the
            observed difference and standard deviations were the true ones (None when undefined).
        seeds_needed: seeds per group for power ``target_power`` at the observed effect (None
            when undefined: no difference, or no spread).
        confidence, alpha, target_power: the levels used.
        compared: the settings that differ between the groups (``key: A=…, B=…``).
        warnings: hyperparameter and data warnings, one line each.
    """

    metric: str
    a: GroupStats
    b: GroupStats
    difference: float
    difference_ci: tuple[float, float]
    welch: stats.TTestResult | None
    prob_improvement: float
    power: float | None
    seeds_needed: int | None
    confidence: float = 0.95
    alpha: float = 0.05
    target_power: float = 0.8
    compared: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def pvalue(self) -> float | None:
        return None if self.welch is None else self.welch.pvalue

    def reading(self) -> str:
        """A plain-language sentence stating what the numbers support."""
        a, b = self.a.name, self.b.name
        level = f"{100 * self.confidence:g}%"
        lo, hi = self.difference_ci
        text = f"{a} − {b} = {_num(self.difference)} ({level} CI [{_num(lo)}, {_num(hi)}])"
        if self.welch is None:
            return text + "; every run of both groups scored the same, so there is nothing to test."
        significant = self.welch.pvalue < self.alpha
        text += f"; Welch p = {_p(self.welch.pvalue)}: "
        text += (f"a significant difference at α = {self.alpha:g}." if significant
                 else f"not significant at α = {self.alpha:g} (which does not show that they are equal).")
        if self.seeds_needed is not None:
            n = min(self.a.n, self.b.n)
            text += (f" Detecting a true difference of {_num(abs(self.difference))} with "
                     f"{100 * self.target_power:g}% power would take {self.seeds_needed} seeds per group "
                     f"(you have {n}).")
        return text

    def to_markdown(self, include_warnings: bool = True, plot: str | None = None) -> str:
        """The report: metric, per-group table, comparison table, reading, warnings, plot link."""
        level = f"{100 * self.confidence:g}%"
        lines = [
            f"# rlcourse compare: {self.a.name} vs {self.b.name}",
            "",
            f"Metric `{self.metric}`: {METRIC_DESCRIPTIONS.get(self.metric, self.metric)}, one score per run.",
            "",
            f"| group | n | mean | std | {level} CI of the mean | seeds |",
            "|---|---:|---:|---:|---|---|",
        ]
        for g in (self.a, self.b):
            seeds = _seed_list(g.seeds) if g.seeds is not None else "—"
            lines.append(f"| {g.name} | {g.n} | {_num(g.mean)} | {_num(g.std)} | "
                         f"[{_num(g.ci[0])}, {_num(g.ci[1])}] | {seeds} |")
        n = min(self.a.n, self.b.n)
        lines += [
            "",
            f"| {self.a.name} − {self.b.name} | {level} CI (bootstrap) | Welch t | df | p (two-sided) | "
            f"P({self.a.name} > {self.b.name}) | power at n={n} | seeds for {100 * self.target_power:g}% power |",
            "|---:|---|---:|---:|---:|---:|---:|---:|",
            f"| {_num(self.difference)} | [{_num(self.difference_ci[0])}, {_num(self.difference_ci[1])}] | "
            f"{_num(self.welch.statistic) if self.welch else '—'} | {_num(self.welch.df) if self.welch else '—'} | "
            f"{_p(self.welch.pvalue) if self.welch else '—'} | {self.prob_improvement:.2f} | "
            f"{f'{self.power:.2f}' if self.power is not None else '—'} | "
            f"{self.seeds_needed if self.seeds_needed is not None else '—'} |",
            "",
            self.reading(),
            "",
            "Power and seeds needed treat the observed difference and standard deviations as the true ones "
            "(Colas et al. 2018); with few seeds these estimates are noisy themselves.",
        ]
        if self.compared:
            lines += ["", "Compared: " + "; ".join(self.compared) + "."]
        else:
            lines += ["", "Compared: the groups have the same settings (e.g. two halves of one seed study)."]
        if self.notes:
            lines += [""] + [f"Note: {n}" for n in self.notes]
        if include_warnings and self.warnings:
            lines += ["", "## Warnings", ""] + [f"- {w}" for w in self.warnings]
        if plot:
            lines += ["", f"![learning curves]({plot})"]
        return "\n".join(lines) + "\n"


def _num(x: float) -> str:
    return f"{x:.4g}" if math.isfinite(x) else str(x)


def _p(p: float) -> str:
    return f"{p:.3g}" if p >= 1e-4 else f"{p:.1e}"


def _seed_list(seeds: Sequence[int]) -> str:
    seeds = sorted(seeds)
    if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(map(str, seeds))


def _group_stats(name: str, scores: np.ndarray, seeds, confidence: float, n_resamples: int, rng) -> GroupStats:
    low, high = stats.bootstrap_ci(scores, np.mean, n_resamples=n_resamples, confidence=confidence, seed=rng)
    return GroupStats(name=name, scores=scores, seeds=list(seeds) if seeds is not None else None, n=scores.size,
                      mean=float(scores.mean()), std=float(scores.std(ddof=1)), ci=(low, high))


def compare_scores(
    a,
    b,
    names: tuple[str, str] = ("A", "B"),
    metric: str = "score",
    seeds: tuple[Sequence[int] | None, Sequence[int] | None] = (None, None),
    confidence: float = 0.95,
    alpha: float = 0.05,
    power: float = 0.8,
    n_resamples: int = 10_000,
    seed: int | np.random.Generator | None = 0,
) -> Comparison:
    """Compare two groups of per-run scores (the statistics behind ``rlcourse compare``).

    Args:
        a, b: (n_a,), (n_b,) one score per run, each n ≥ 2, finite.
        names: labels of the two groups.
        metric: name of the score (for the report).
        seeds: the runs' seeds per group, for the report.
        confidence: level of the bootstrap intervals.
        alpha: level of the Welch test (two-sided for p; one-sided in the power analysis).
        power: the power to size ``seeds_needed`` for.
        n_resamples: bootstrap resamples per interval.
        seed: makes the bootstrap intervals reproducible (int, Generator or None).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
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
    p_improve = stats.probability_of_improvement(a, b)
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
                      prob_improvement=p_improve, power=achieved, seeds_needed=needed, confidence=confidence,
                      alpha=alpha, target_power=power, notes=notes)


def compare_groups(a: Group, b: Group, metric: str = "final", **kwargs: Any) -> Comparison:
    """Score every run of two loaded groups under ``metric`` and compare (kwargs: :func:`compare_scores`)."""
    _check_metric(metric)
    for g in (a, b):
        if len(g.runs) < 2:
            raise CompareError(f"group {g.name} has {len(g.runs)} finished run(s); a comparison needs at least 2")
    scores = [np.array([run_score(r, metric) for r in g.runs]) for g in (a, b)]
    result = compare_scores(scores[0], scores[1], names=(a.name, b.name), metric=metric,
                            seeds=(a.seeds, b.seeds), **kwargs)
    result.compared, result.warnings = hyperparameter_warnings(a, b)
    return result


def compare(
    dir_a,
    dir_b,
    metric: str = "final",
    out=None,
    labels: Sequence[str] | None = None,
    confidence: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> Comparison:
    """Compare the runs in ``dir_a`` with those in ``dir_b`` (two sweep folders).

    Args:
        dir_a, dir_b: folders whose subfolders are run directories.
        metric: ``final``, ``auc`` or ``eval`` (see the module docstring).
        out: if given, a folder to write ``report.md`` and ``curves.png`` (both groups' curves of
            the metric against env steps, mean with a bootstrap CI: see :func:`metric_curve`) into.
        labels: names for the two groups (default: the folders' names).
        confidence, n_resamples, seed: bootstrap settings (seeded: the report is reproducible).

    Returns:
        :class:`Comparison`; ``str(result.to_markdown())`` is the report.
    """
    _check_metric(metric)
    paths = [Path(dir_a), Path(dir_b)]
    names = group_labels(paths, labels)
    a, b = (load_group(p, name=n) for p, n in zip(paths, names, strict=True))
    result = compare_groups(a, b, metric=metric, confidence=confidence, n_resamples=n_resamples, seed=seed)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        plot_curves_png([a, b], out / "curves.png", metric=metric, confidence=confidence, seed=seed)
        (out / "report.md").write_text(result.to_markdown(plot="curves.png"))
    return result


def auc_curve(run, grid) -> np.ndarray:
    """What metric ``auc`` would have said had the run stopped at each step of ``grid``: the
    average of the training-return curve from the first episode's end to that step (NaN before
    it; after the last episode, the whole run's ``auc``)."""
    steps, returns = _train_points(run)
    grid = np.asarray(grid, dtype=float)
    areas = np.concatenate([[0.0], np.cumsum(0.5 * (returns[1:] + returns[:-1]) * np.diff(steps))])
    until = np.clip(grid, steps[0], steps[-1])
    k = np.searchsorted(steps, until, side="right") - 1  # the last episode ending at or before the step
    area = areas[k] + 0.5 * (returns[k] + np.interp(until, steps, returns)) * (until - steps[k])
    span = until - steps[0]
    values = np.where(span > 0, area / np.where(span > 0, span, 1.0), returns[0])
    return np.where((grid >= steps[0]) & (grid <= _total_steps(run, steps)), values, np.nan)


def metric_curve(run, metric: str, grid=None) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, values)``: the run's score under ``metric`` as if it had stopped at each step,
    so that a curve's right end is the number in the table.

    ``final`` and ``auc`` are evaluated on ``grid`` (default: 100 steps up to the run's
    budget; NaN where the run has no data yet), ``eval`` at the steps where the policy was
    evaluated (``grid`` is ignored): each point is one evaluation, nothing in between.
    """
    _check_metric(metric)
    if metric == "eval":
        steps, values = learning_curve(run, "eval")
        if steps.size == 0:
            raise CompareError(f"{run.path} has no evaluation (eval.csv is empty); use --metric final or auc")
        return steps, values
    if grid is None:
        steps, _ = _train_points(run)
        grid = np.linspace(0, _total_steps(run, steps), 101)[1:]
    grid = np.asarray(grid, dtype=float)
    return grid, (final_return_curve if metric == "final" else auc_curve)(run, grid)


CURVE_LABELS = {
    "final": f"training return, mean over the last {100 * FINAL_FRACTION:g}% of steps",
    "auc": "average training return so far (auc)",
    "eval": "evaluation return (greedy policy)",
}


def plot_metric_curves(groups: Sequence[Group], ax, metric: str = "final", confidence: float = 0.95, seed: int = 0,
                       n_resamples: int = 2_000):
    """Each group's :func:`metric_curve` on ``ax``: the mean over its runs with a pointwise
    bootstrap CI. ``final``/``auc``: a line and a band on a common grid of steps; ``eval``:
    points with error bars at the evaluation steps, so a single evaluation still shows."""
    from rlcourse.plotting import aggregate_curves

    rng = np.random.default_rng(seed)
    budget = max(int(r.config.get("total_steps") or 1) for g in groups for r in g.runs)
    grid = np.linspace(0, budget, 101)[1:]
    for index, group in enumerate(groups):
        color = f"C{index}"
        label = f"{group.name} (n={len(group.runs)})"
        curves = [metric_curve(r, metric, grid) for r in group.runs]
        if metric == "eval":
            at = np.unique(np.concatenate([steps for steps, _ in curves]))
            curves = [(at, np.array([v[s == steps][0] if (s == steps).any() else np.nan for s in at]))
                      for steps, v in curves]
        defined = [(x[np.isfinite(y)], y[np.isfinite(y)]) for x, y in curves]
        defined = [c for c in defined if c[0].size]
        grid_here = np.unique(np.concatenate([x for x, _ in defined]))
        band = aggregate_curves(defined, grid=grid_here, confidence=confidence, n_resamples=n_resamples, seed=rng)
        if metric == "eval" or grid_here.size < 3:
            error = np.vstack([band.mean - band.low, band.high - band.mean])
            ax.errorbar(band.steps, band.mean, yerr=np.nan_to_num(error), color=color, marker="o", capsize=3,
                        linewidth=1.5, label=label)
        else:
            ax.plot(band.steps, band.mean, color=color, linewidth=2, label=label)
            ax.fill_between(band.steps, band.low, band.high, color=color, alpha=0.25, linewidth=0)
    ax.set_xlabel("env steps")
    ax.set_ylabel(CURVE_LABELS[metric])
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return ax


def plot_curves_png(groups: Sequence[Group], path, metric: str = "final", confidence: float = 0.95, seed: int = 0,
                    n_resamples: int = 2_000) -> Path:
    """The groups' metric curves (:func:`plot_metric_curves`) as a PNG at ``path``, one panel per
    task when the runs cover several environments. Drawn on a pyplot-free Figure, so any
    matplotlib backend (Agg included) works."""
    from matplotlib.figure import Figure

    tasks = _tasks(groups)
    fig = Figure(figsize=(7 * min(len(tasks), 3), 4.2 * math.ceil(len(tasks) / 3)), layout="constrained")
    for index, task in enumerate(tasks):
        ax = fig.add_subplot(math.ceil(len(tasks) / 3), min(len(tasks), 3), index + 1)
        on_task = [Group(g.name, g.path, [r for r in g.runs if _task(r) == task]) for g in groups]
        plot_metric_curves(on_task, ax, metric=metric, confidence=confidence, seed=seed, n_resamples=n_resamples)
        ax.set_title(f"{task}: mean over runs, {100 * confidence:g}% bootstrap CI")
    path = Path(path)
    fig.savefig(path, dpi=120)
    return path


# --------------------------------------------------------------------------- several groups and tasks


def _task(run) -> str:
    return str(run.config.get("env_id", "?"))


def _tasks(groups: Sequence[Group]) -> list[str]:
    return sorted({_task(r) for g in groups for r in g.runs})


@dataclass
class Aggregate:
    """Several groups compared over one or more tasks (Agarwal et al. 2021's aggregates).

    Attributes:
        metric: the per-run score used.
        groups: the groups' names, the first being the baseline of ``improvement``.
        tasks: the environments, in column order.
        scores: group -> (runs, tasks) raw scores (runs ordered by seed within each task).
        normalised: group -> (runs, tasks) scores the aggregates use: with one task the raw
            scores; with several, min–max normalised per task over every run compared there
            (0 = the worst run on that task, 1 = the best), so no task dominates by its scale.
        per_task: task -> group -> :class:`GroupStats` of the raw scores.
        iqm: group -> (IQM, (low, high)): interquartile mean of ``normalised`` over runs and
            tasks, with a stratified bootstrap CI (runs resampled within each task).
        improvement: group -> P(group > baseline), the probability of improvement averaged over
            tasks (every group but the first).
        confidence: level of the intervals.
    """

    metric: str
    groups: list[str]
    tasks: list[str]
    scores: dict[str, np.ndarray]
    normalised: dict[str, np.ndarray]
    per_task: dict[str, dict[str, GroupStats]]
    iqm: dict[str, tuple[float, tuple[float, float]]]
    improvement: dict[str, float]
    confidence: float = 0.95
    warnings: list[str] = field(default_factory=list)

    def to_markdown(self, plots: Sequence[tuple[str, str]] = ()) -> str:
        """The report: per-task table, aggregate table, how to read it, and the plots."""
        level = f"{100 * self.confidence:g}%"
        base = self.groups[0]
        lines = [f"# rlcourse compare: {', '.join(self.groups)}", "",
                 f"Metric `{self.metric}`: {METRIC_DESCRIPTIONS[self.metric]}, one score per run.", "",
                 f"| task | group | n | mean | std | {level} CI of the mean | seeds |",
                 "|---|---|---:|---:|---:|---|---|"]
        for task in self.tasks:
            for name in self.groups:
                g = self.per_task[task][name]
                lines.append(f"| {task} | {name} | {g.n} | {_num(g.mean)} | {_num(g.std)} | "
                             f"[{_num(g.ci[0])}, {_num(g.ci[1])}] | {_seed_list(g.seeds or [])} |")
        scale = "score" if len(self.tasks) == 1 else "normalised score"
        lines += ["", f"| group | IQM {scale} | {level} CI (stratified bootstrap) | P(group > {base}) |",
                  "|---|---:|---|---:|"]
        for name in self.groups:
            centre, (low, high) = self.iqm[name]
            better = f"{self.improvement[name]:.2f}" if name in self.improvement else "—"
            lines.append(f"| {name} | {_num(centre)} | [{_num(low)}, {_num(high)}] | {better} |")
        lines += ["", "IQM: the mean of the middle 50% of all runs' scores, robust to one odd seed; P(group > "
                  f"{base}): the chance that a random run of the group beats a random run of {base} on the same "
                  "task, averaged over tasks (Agarwal et al. 2021)."]
        if len(self.tasks) > 1:
            lines += ["", "Normalised score: per task, (score − lowest) / (highest − lowest) over every run compared "
                      "on that task, so each task weighs the same; it changes when groups are added."]
        if self.warnings:
            lines += ["", "## Warnings", ""] + [f"- {w}" for w in self.warnings]
        lines += [""] + [f"![{title}]({file})" for title, file in plots]
        return "\n".join(lines) + "\n"


def _score_table(groups: Sequence[Group], metric: str) -> tuple[list[str], dict[str, np.ndarray], dict]:
    tasks = _tasks(groups)
    scores, seeds = {}, {}
    for g in groups:
        columns, task_seeds = [], {}
        for task in tasks:
            on_task = [r for r in g.runs if _task(r) == task]
            if len(on_task) < 2:
                raise CompareError(f"group {g.name} has {len(on_task)} finished run(s) on {task}; each group needs at "
                                   f"least 2 on every task compared ({', '.join(tasks)}): run them with rlcourse sweep")
            columns.append([run_score(r, metric) for r in on_task])
            task_seeds[task] = [int(r.config.get("seed", -1)) for r in on_task]
        counts = {task: len(c) for task, c in zip(tasks, columns, strict=True)}
        if len(set(counts.values())) > 1:
            listed = ", ".join(f"{n} on {t}" for t, n in counts.items())
            raise CompareError(f"group {g.name} has {listed}; aggregates over tasks need the same number of runs on "
                               "each task: run the missing seeds with rlcourse sweep")
        scores[g.name] = np.array(columns, dtype=float).T
        seeds[g.name] = task_seeds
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
    iqm = {name: (stats.iqm(m), stats.stratified_bootstrap_ci(m, stats.iqm, n_resamples=n_resamples,
                                                               confidence=confidence, seed=rng))
           for name, m in normalised.items()}
    base = groups[0].name
    improvement = {g.name: stats.probability_of_improvement(scores[g.name], scores[base]) for g in groups[1:]}
    warnings = [f"left out {len(g.unfinished)} unfinished run(s) of {g.name}: {', '.join(g.unfinished)}"
                for g in groups if g.unfinished]
    for task in tasks:
        budgets = {g.name: sorted({int(r.config.get("total_steps") or 0) for r in g.runs if _task(r) == task})
                   for g in groups}
        if len({tuple(b) for b in budgets.values()}) > 1:
            warnings.append(f"the groups ran {task} for different numbers of steps ("
                            + ", ".join(f"{n}={'/'.join(map(str, b))}" for n, b in budgets.items()) + ")")
    return Aggregate(metric=metric, groups=[g.name for g in groups], tasks=tasks, scores=scores, normalised=normalised,
                     per_task=per_task, iqm={k: (float(c), (float(lo), float(hi))) for k, (c, (lo, hi)) in iqm.items()},
                     improvement=improvement, confidence=confidence, warnings=warnings)


def group_labels(paths: Sequence[Path], labels: Sequence[str] | None = None) -> list[str]:
    """Names for the groups: ``labels`` when given (one per folder, all different), else the
    folders' names, else their paths."""
    if labels is not None:
        if len(labels) != len(paths) or len(set(labels)) != len(labels):
            raise CompareError(f"labels must be {len(paths)} different names, one per folder, got {list(labels)!r}")
        return [str(x) for x in labels]
    for names in ([p.resolve().name or str(p) for p in paths], [str(p) for p in paths]):
        if len(set(names)) == len(names):
            return names
    return [chr(ord("A") + i) for i in range(len(paths))]


def compare_folders(dirs, metric: str = "final", out=None, labels: Sequence[str] | None = None,
                    confidence: float = 0.95, n_resamples: int = 10_000, seed: int = 0):
    """``rlcourse compare``: two groups on one task get :func:`compare` (Welch test, CIs, power);
    more groups, or runs on several tasks, get :func:`compare_many` (IQM, probability of
    improvement, performance profiles). With ``out``, writes report.md and its plots there.

    A group folder holds run directories, or folders of them (e.g. one sweep per task).
    """
    _check_metric(metric)
    paths = [Path(d) for d in dirs]
    names = group_labels(paths, labels)
    groups = [load_group(p, name=n) for p, n in zip(paths, names, strict=True)]
    if len(groups) == 2 and len(_tasks(groups)) == 1:
        return compare(paths[0], paths[1], metric=metric, out=out, labels=names, confidence=confidence,
                       n_resamples=n_resamples, seed=seed)
    result = compare_many(groups, metric=metric, confidence=confidence, n_resamples=n_resamples, seed=seed)
    if out is not None:
        from matplotlib.figure import Figure

        from rlcourse.plotting import plot_iqm_bars, plot_performance_profiles

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        plot_curves_png(groups, out / "curves.png", metric=metric, confidence=confidence, seed=seed)
        scale = "score" if len(result.tasks) == 1 else "normalised score"
        for file, draw in (("iqm.png", plot_iqm_bars), ("profiles.png", plot_performance_profiles)):
            fig = Figure(figsize=(7, 4.2), layout="constrained")
            ax = draw(result.normalised, ax=fig.add_subplot(), confidence=confidence, seed=seed)
            ax.set_title(f"{'IQM' if file == 'iqm.png' else 'performance profiles'} over "
                         f"{len(result.tasks)} task(s), {100 * confidence:g}% CI")
            ax.set_xlabel(ax.get_xlabel() if file == "iqm.png" else f"{scale} τ")
            fig.savefig(out / file, dpi=120)
        plots = [("curves", "curves.png"), ("IQM", "iqm.png"), ("performance profiles", "profiles.png")]
        (out / "report.md").write_text(result.to_markdown(plots=plots))
    return result
