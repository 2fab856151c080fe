"""Value estimates against true values: the measurement behind overestimation plots.

Fujimoto et al. (2018, Figure 1) compare a critic's estimate Q(s, π(s)) with the true value
V^π(s), estimated by Monte-Carlo returns of the current policy started from the same
states. :class:`ValueTracker` does this on a fixed batch of states, honestly:

* The states are real env states, saved as MuJoCo ``qpos``/``qvel`` (restored with
  ``set_state``) or, for other envs, as a deep copy of the unwrapped env. They are drawn
  once per run: episode starts from fixed seeds followed by a few uniformly random actions.
* Returns are discounted with the agent's γ over ``horizon`` steps of the *unwrapped* env,
  so a time limit does not cut them: the critic learns the infinite-horizon value (a
  truncation bootstraps), and the rollout must estimate the same thing. Episodes end only
  at a true termination. The part beyond the horizon is missing; with the default horizon
  it is below 0.5% of the discounted return of a constant reward (γ^H ≤ 0.005).
* The policy is the agent's deterministic one; a rollout per state suffices for a
  deterministic env, ``rollouts > 1`` averages over env noise for stochastic ones.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable

import numpy as np

VALUE_SEED_OFFSET = 2_000_003


def default_horizon(gamma: float, tail: float = 0.005) -> int:
    """Smallest H with γ^H ≤ ``tail`` (1 for γ = 0)."""
    if gamma <= 0:
        return 1
    if gamma >= 1:
        raise ValueError("a Monte-Carlo value with gamma = 1 needs episodes that terminate; pass horizon")
    return max(1, math.ceil(math.log(tail) / math.log(gamma)))


class ValueTracker:
    """Mean critic estimate vs Monte-Carlo return of the current policy on ``n_states`` fixed states, picked by
    ``seed`` (up to ``random_steps`` random actions after each reset, so they are not all start states). ``env``
    is an env of the task, not the training env (it gets reset and stepped)."""

    def __init__(self, env, n_states: int, gamma: float, seed: int, horizon: int | None = None,
                 random_steps: int = 50, rollouts: int = 1) -> None:
        if n_states < 1 or rollouts < 1:
            raise ValueError(f"n_states and rollouts must be >= 1, got {n_states} and {rollouts}")
        self.env = env.unwrapped
        self.gamma = float(gamma)
        self.horizon = int(horizon or default_horizon(gamma))
        self.rollouts = int(rollouts)
        from gymnasium.envs.mujoco.mujoco_env import MujocoEnv  # not at the top: it loads mujoco

        self.mujoco = isinstance(self.env, MujocoEnv)
        rng = np.random.default_rng(VALUE_SEED_OFFSET + seed)
        env.action_space.seed(int(rng.integers(2**31)))
        self.snapshots: list = []
        observations = []
        while len(self.snapshots) < n_states:
            obs, _ = env.reset(seed=VALUE_SEED_OFFSET + seed * 1000 + len(self.snapshots))
            for _ in range(int(rng.integers(0, random_steps + 1))):
                obs, _, terminated, _, _ = env.step(env.action_space.sample())
                if terminated:
                    break
            else:  # not terminated: a state to keep
                observations.append(np.array(obs, dtype=np.float32))
                self.snapshots.append((self.env.data.qpos.copy(), self.env.data.qvel.copy()) if self.mujoco
                                      else copy.deepcopy(self.env))
        self.observations = np.stack(observations)

    def _restored(self, i: int, rollout: int):
        if self.mujoco:
            self.env.set_state(*self.snapshots[i])  # (qpos, qvel)
            return self.env
        env = copy.deepcopy(self.snapshots[i])
        if rollout:
            from gymnasium.utils import seeding

            env._np_random, _ = seeding.np_random(VALUE_SEED_OFFSET + 7919 * rollout + i)
        return env

    def monte_carlo_returns(self, policy: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """Discounted return from each fixed state under ``policy`` (obs → env action), [n]."""
        returns = np.zeros(len(self.snapshots))
        for i in range(len(self.snapshots)):
            for r in range(self.rollouts):
                env = self._restored(i, r)
                obs, total, discount = self.observations[i], 0.0, 1.0
                for _ in range(self.horizon):
                    obs, reward, terminated, _, _ = env.step(policy(obs))
                    total += discount * float(reward)
                    discount *= self.gamma
                    if terminated:
                        break
                returns[i] += total / self.rollouts
        return returns

    def measure(self, policy: Callable[[np.ndarray], np.ndarray],
                q_estimate: Callable[[np.ndarray], np.ndarray]) -> dict[str, float]:
        """``{"q_estimate": mean Q(s, π(s)), "mc_return": mean Monte-Carlo return}``."""
        q = np.asarray(q_estimate(self.observations), dtype=np.float64).reshape(-1)
        mc = self.monte_carlo_returns(policy)
        return {"q_estimate": float(q.mean()), "mc_return": float(mc.mean())}
