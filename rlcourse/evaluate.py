"""Evaluating a trained policy: ``rlcourse.evaluate_policy`` and ``rlcourse evaluate RUN``.

A policy is evaluated greedily (no exploration) for a number of episodes with fixed seeds,
so that two evaluations of one policy give the same returns; the summary is the mean
return with a 95% bootstrap confidence interval (:func:`rlcourse.stats.bootstrap_ci`).

:func:`evaluate_across` (``rlcourse evaluate RUN --across masspole=0.05:1.0:8``) does this at each
point of a grid of physical parameters (:mod:`rlcourse.envs.physical`): how a policy trained on one
simulator transfers to others, the measurement behind sim-to-real transfer.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from rlcourse.common.evaluation import evaluate_policy as _returns


@dataclass
class Evaluation:
    """The returns of a policy's evaluation episodes and their summary."""

    returns: np.ndarray
    env_id: str
    seed: int

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    def ci(self, confidence: float = 0.95) -> tuple[float, float]:
        """Bootstrap confidence interval of the mean return (one episode: no interval)."""
        if len(self.returns) < 2:
            return self.mean, self.mean
        from rlcourse.stats import bootstrap_ci

        return bootstrap_ci(self.returns, np.mean, confidence=confidence, seed=self.seed)

    def summary(self) -> str:
        low, high = self.ci()
        return (f"{self.env_id}: mean return {self.mean:.2f} over {len(self.returns)} episodes "
                f"(95% CI {low:.2f} to {high:.2f}; min {self.returns.min():.2f}, max {self.returns.max():.2f})")


def evaluate_policy(policy, env, n_episodes: int = 10, seed: int = 0) -> Evaluation:
    """Evaluate ``policy`` for ``n_episodes`` on ``env`` (a gymnasium env id or instance).

    ``policy`` is a callable obs → action, an rlcourse agent (its greedy policy is used) or the
    path of a run directory (its trained agent). Episode i starts from a fixed seed derived from
    ``seed`` and i, as the evaluations during training do.
    """
    from rlcourse.run import make_env

    _check_episodes(n_episodes)
    act = _policy_function(policy)
    train_env, eval_env, env_id = make_env(env)  # eval_env is a fresh copy: a passed-in env is left as it was
    if isinstance(env, str):
        train_env.close()
    try:
        return Evaluation(_returns(eval_env, act, int(n_episodes), int(seed)), env_id, int(seed))
    finally:
        eval_env.close()


def _check_episodes(n_episodes) -> None:
    if isinstance(n_episodes, bool) or int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")


def _policy_function(policy, env=None):
    """obs → action from a callable, an rlcourse agent (its greedy policy) or a run directory."""
    if isinstance(policy, (str, Path)):
        from rlcourse.run import load_agent

        return load_agent(policy, env).greedy
    if hasattr(policy, "greedy"):  # an agent of rlcourse
        return policy.greedy
    if callable(policy):
        return policy
    raise TypeError(f"policy must be a callable obs -> action, an rlcourse agent or a run directory, got "
                    f"{type(policy).__name__}")


# --- Across physical parameters -------------------------------------------------------------------------------

VARIABLE_VARIANTS = {"CartPole-v1": "rlcourse/CartPoleVariable-v0", "Pendulum-v1": "rlcourse/PendulumVariable-v0"}
"""gymnasium tasks and their variants with settable physics (same spaces, dynamics and time limit)."""

GRID_SYNTAX = ("write NAME=LOW:HIGH:N (N evenly spaced values), NAME=LOW:HIGH:N:log (log-spaced) or "
               "NAME=V1,V2,... e.g. masspole=0.05:1.0:8")


def parse_grid(specs: str | Iterable[str]) -> dict[str, np.ndarray]:
    """The values of each parameter from ``--across`` specs (one string or several), in the given order:
    ``NAME=LOW:HIGH:N`` (N values from LOW to HIGH, evenly spaced; ``:log`` appended: log-spaced) or
    ``NAME=V1,V2,...``. A ValueError for a malformed spec, saying how to write it."""
    grid: dict[str, np.ndarray] = {}
    for spec in [specs] if isinstance(specs, str) else list(specs):
        name, sep, body = str(spec).partition("=")
        name, body = name.strip(), body.strip()
        if not sep or not name or not body:
            raise ValueError(f"malformed grid {spec!r}: {GRID_SYNTAX}")
        if name in grid:
            raise ValueError(f"{name} is given twice; one --across per parameter")
        try:
            if ":" in body:
                parts = body.split(":")
                if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] != "log"):
                    raise ValueError
                low, high, count = float(parts[0]), float(parts[1]), int(parts[2])
                log = len(parts) == 4
            else:
                values = [float(v) for v in body.split(",")]
        except ValueError:
            raise ValueError(f"malformed grid {spec!r}: {GRID_SYNTAX}") from None
        if ":" in body:
            if count < 1 or not (math.isfinite(low) and math.isfinite(high)) or low > high:
                raise ValueError(f"bad grid {spec!r}: need LOW <= HIGH and N >= 1; {GRID_SYNTAX}")
            if log and low <= 0:
                raise ValueError(f"bad grid {spec!r}: a log-spaced grid needs LOW > 0")
            values = np.geomspace(low, high, count) if log else np.linspace(low, high, count)
        grid[name] = np.asarray(values, dtype=float)
    if not grid:
        raise ValueError(f"no grid given: {GRID_SYNTAX}")
    return grid


@dataclass
class AcrossEvaluation:
    """A policy evaluated at every point of a parameter grid: ``points[k]`` (name → value) and its
    :class:`Evaluation` ``evaluations[k]``; ``nominal`` holds the env's parameters as constructed
    (for a run's own env, the values it was trained at)."""

    env_id: str
    grid: dict[str, np.ndarray]
    points: list[dict[str, float]]
    evaluations: list[Evaluation]
    nominal: dict[str, float] = field(default_factory=dict)

    def rows(self) -> list[dict[str, Any]]:
        """One row per grid point: its parameter values, mean return, 95% CI, min, max and episodes."""
        rows = []
        for point, evaluation in zip(self.points, self.evaluations, strict=True):
            low, high = evaluation.ci()
            rows.append({**point, "mean_return": evaluation.mean, "ci_low": low, "ci_high": high,
                         "min_return": float(evaluation.returns.min()),
                         "max_return": float(evaluation.returns.max()), "episodes": len(evaluation.returns)})
        return rows

    def write_csv(self, path) -> Path:
        path = Path(path)
        rows = self.rows()
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        return path

    def plot(self, path=None, ax=None):
        """Mean return against the first grid parameter with its 95% CI band, one curve per combination
        of the others; a dashed line at the env's own value. Saved as a PNG at ``path`` when given."""
        from matplotlib.figure import Figure

        if ax is None:
            ax = Figure(figsize=(7, 4.2), layout="constrained").subplots()
        first, *others = self.grid
        rows = self.rows()
        for combination in product(*(self.grid[name] for name in others)):
            chosen = [r for r in rows if all(r[n] == v for n, v in zip(others, combination, strict=True))]
            label = ", ".join(f"{n} = {v:g}" for n, v in zip(others, combination, strict=True)) or "mean return"
            x = [r[first] for r in chosen]
            ax.plot(x, [r["mean_return"] for r in chosen], "o-", linewidth=2, label=label)
            ax.fill_between(x, [r["ci_low"] for r in chosen], [r["ci_high"] for r in chosen], alpha=0.25, linewidth=0)
        if first in self.nominal:
            ax.axvline(self.nominal[first], color="grey", linestyle="--", label=f"{first} = {self.nominal[first]:g} "
                       "(the env's own)")
        values = self.grid[first]
        if len(values) > 2 and values.min() > 0 and np.allclose(np.diff(np.log(values)), np.log(values[1] / values[0])):
            ax.set_xscale("log")  # a log-spaced grid
        episodes = len(self.evaluations[0].returns)
        ax.set(xlabel=first, ylabel=f"mean return ({episodes} episodes, 95% CI)", title=f"{self.env_id} across {first}")
        ax.legend(loc="best")
        ax.grid(alpha=0.3)
        if path is not None:
            ax.figure.savefig(path, dpi=100)
        return ax

    def summary(self) -> str:
        names = list(self.grid)
        lines = [" ".join(f"{n:>10}" for n in names) + "  mean return  95% CI"]
        for row in self.rows():
            lines.append(" ".join(f"{row[n]:>10.4g}" for n in names)
                         + f"  {row['mean_return']:>11.2f}  [{row['ci_low']:.2f}, {row['ci_high']:.2f}]")
        return "\n".join(lines)


def evaluate_across(policy, grid: Mapping[str, Sequence[float]] | str | Iterable[str],
                    env: str = "rlcourse/CartPoleVariable-v0", n_episodes: int = 10, seed: int = 0,
                    env_kwargs: Mapping[str, Any] | None = None, progress: bool = False) -> AcrossEvaluation:
    """Evaluate ``policy`` at every point of ``grid`` (name → values, or ``--across`` specs for
    :func:`parse_grid`; several names: every combination) on the env id ``env`` made with
    ``env_kwargs``; CartPole-v1 and Pendulum-v1 stand for their variants with settable physics.

    Each point runs ``n_episodes`` episodes from the same initial states (the seeds of
    :func:`evaluate_policy`), so points differ by the physics only. ``policy`` is as for
    :func:`evaluate_policy`. The grid is checked (a ValueError naming the parameter) before the
    policy is loaded or run. Parameters outside the grid keep the env's values; randomisation
    (``randomize`` in ``env_kwargs``) is left out: each point is one fixed simulator.
    """
    import gymnasium as gym

    import rlcourse.envs  # noqa: F401  (registers the rlcourse/ ids)

    _check_episodes(n_episodes)
    grid = parse_grid(grid) if isinstance(grid, str) or not isinstance(grid, Mapping) else {
        str(name): np.atleast_1d(np.asarray(values, dtype=float)) for name, values in grid.items()}
    env_id = VARIABLE_VARIANTS.get(env, env)
    kwargs = {k: v for k, v in (env_kwargs or {}).items() if k != "randomize"}
    try:
        made = gym.make(env_id, **kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"unknown environment {env_id!r}: {exc}") from None
    try:
        physics = made.unwrapped
        if not callable(getattr(physics, "set_parameters", None)):
            raise ValueError(f"{env_id} has no physical parameters to vary; evaluate across parameters on "
                             f"{' or '.join(sorted(set(VARIABLE_VARIANTS.values())))} (give it with --env)")
        nominal = physics.parameters
        for name, values in grid.items():
            if name not in nominal:
                raise ValueError(f"unknown physical parameter {name!r} of {env_id}; choose from {', '.join(nominal)}")
            if len(values) == 0:
                raise ValueError(f"the grid of {name} is empty")
            for value in values:
                physics.set_parameters(**{name: value})  # a ValueError for a value that is not physical
        act = _policy_function(policy, env_id)
        points = [dict(zip(grid, map(float, combination), strict=True)) for combination in product(*grid.values())]
        from tqdm.auto import tqdm

        evaluations = []
        for point in tqdm(points, desc=f"evaluate across {', '.join(grid)}", unit="point", disable=not progress,
                          dynamic_ncols=True):
            physics.set_parameters(**{**nominal, **point})
            evaluations.append(Evaluation(_returns(made, act, int(n_episodes), int(seed)), env_id, int(seed)))
    finally:
        made.close()
    return AcrossEvaluation(env_id, grid, points, evaluations, nominal)


__all__ = ["GRID_SYNTAX", "VARIABLE_VARIANTS", "AcrossEvaluation", "Evaluation", "evaluate_across", "evaluate_policy",
           "parse_grid"]
