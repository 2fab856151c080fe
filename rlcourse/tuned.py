"""Tuned settings per algorithm and environment, applied when a run's env matches.

As RL Zoo ships its hyperparameters, rlcourse ships the settings its benchmarks chose for the
classic-control tasks, so ``rlcourse train td3 --env Pendulum-v1`` learns in seconds instead of
using the networks sized for MuJoCo. Each entry names the benchmark that chose it (its table
is in docs/benchmarks.md). They apply below ``--set``: an override always wins. A run's
config.json records the tuned settings it used under ``tuned``; ``--show-config --env ENV``
prints them; ``train(..., tuned=False)`` (``--no-tuned``) uses the plain defaults.
"""

from __future__ import annotations

from typing import Any

# (algorithm, env id) -> (settings, the benchmark that chose them)
TUNED: dict[tuple[str, str], tuple[dict[str, Any], str]] = {
    ("td3", "Pendulum-v1"): ({"hidden": (64, 64), "actor_lr": 1e-3, "critic_lr": 1e-3},
                             "benchmarks.continuous pendulum, section 'TD3 and SAC on Pendulum-v1'"),
    ("sac", "Pendulum-v1"): ({"hidden": (64, 64), "learning_rate": 1e-3},
                             "benchmarks.continuous pendulum, section 'TD3 and SAC on Pendulum-v1'"),
    ("ppo", "CartPole-v1"): ({"num_envs": 8, "n_steps": 32, "batch_size": 256, "n_epochs": 20, "gamma": 0.98,
                              "gae_lambda": 0.8, "learning_rate": 1e-3},
                             "RL Zoo's CartPole-v1 settings; checked by benchmarks.ppo, section 'PPO on CartPole-v1'"),
}


def tuned_settings(algo: str, env_id: str | None) -> tuple[dict[str, Any], str] | None:
    """(settings, source) for ``algo`` on ``env_id``, or None when nothing is tuned for it."""
    return TUNED.get((algo, env_id)) if env_id else None


__all__ = ["TUNED", "tuned_settings"]
