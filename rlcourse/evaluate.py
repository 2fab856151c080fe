"""Evaluating a trained policy: ``rlcourse.evaluate_policy`` and ``rlcourse evaluate RUN``.

A policy is evaluated greedily (no exploration) for a number of episodes with fixed seeds,
so that two evaluations of one policy give the same returns; the summary is the mean
return with a 95% bootstrap confidence interval (:func:`rlcourse.stats.bootstrap_ci`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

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
    from rlcourse.run import load_agent, make_env

    if isinstance(n_episodes, bool) or int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
    if isinstance(policy, (str, Path)):
        act = load_agent(policy).greedy
    elif hasattr(policy, "greedy"):  # an agent of rlcourse
        act = policy.greedy
    elif callable(policy):
        act = policy
    else:
        raise TypeError(f"policy must be a callable obs -> action, an rlcourse agent or a run directory, got "
                        f"{type(policy).__name__}")
    train_env, eval_env, env_id = make_env(env)  # eval_env is a fresh copy: a passed-in env is left as it was
    if isinstance(env, str):
        train_env.close()
    try:
        return Evaluation(_returns(eval_env, act, int(n_episodes), int(seed)), env_id, int(seed))
    finally:
        eval_env.close()


__all__ = ["Evaluation", "evaluate_policy"]
