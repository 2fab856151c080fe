"""Evaluating policies and measuring true returns."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

# Evaluation episodes use their own seeds, far from training seeds, and the same seeds at
# every evaluation of a run, so successive evaluations differ only by the policy.
EVAL_SEED_OFFSET = 1_000_003


def evaluate_policy(env, act: Callable[[np.ndarray], object], n_episodes: int, seed: int) -> np.ndarray:
    """Undiscounted returns of ``n_episodes`` episodes of a deterministic policy; episode i starts from
    ``env.reset(seed=EVAL_SEED_OFFSET + seed * 1000 + i)``."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    returns = np.zeros(n_episodes)
    for i in range(n_episodes):
        obs, _ = env.reset(seed=EVAL_SEED_OFFSET + seed * 1000 + i)
        done, total = False, 0.0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated
        returns[i] = total
    return returns


def discounted_returns_to_go(rewards, gamma: float) -> np.ndarray:
    """G_t = Σ_k γ^k r_{t+k} for every step t of one finished episode (1-D rewards).

    Used to compare a critic's estimate Q(s_t, a_t) with the return the agent actually
    realised from s_t. For an episode cut by a time limit the tail beyond the cut is
    missing, so G_t is biased low near the end; callers report that.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    out = np.empty_like(rewards)
    running = 0.0
    for t in range(rewards.size - 1, -1, -1):
        running = rewards[t] + gamma * running
        out[t] = running
    return out
