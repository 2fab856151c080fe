"""Teaching environments, registered with gymnasium when ``rlcourse`` is imported."""

from __future__ import annotations

import gymnasium as gym

from rlcourse.envs.gridworld import ACTION_ARROWS, ACTION_NAMES, GridWorldEnv, gridworld_4x4, gridworld_5x5
from rlcourse.envs.maximization_bias import MaximizationBiasEnv
from rlcourse.envs.physical import (
    CartPoleVariableEnv,
    PendulumVariableEnv,
    PhysicalParameters,
    cartpole_variable,
    pendulum_variable,
)
from rlcourse.envs.randomization import DomainRandomization, ParameterRange, parse_ranges
from rlcourse.envs.real_robot import CartPoleRealEnv

_REGISTRATIONS = {
    # Episodic: terminates in a corner. The time limit keeps a poor policy from looping forever.
    "rlcourse/GridWorld4x4-v0": dict(entry_point=gridworld_4x4, max_episode_steps=100),
    # Continuing task in the book; episodes here are truncated (not terminated) at 100 steps.
    "rlcourse/GridWorld5x5-v0": dict(entry_point=gridworld_5x5, max_episode_steps=100),
    "rlcourse/MaximizationBias-v0": dict(entry_point=MaximizationBiasEnv),
    # Sim-to-real: CartPole-v1 and Pendulum-v1 with settable physics, and a "real robot" stand-in.
    "rlcourse/CartPoleVariable-v0": dict(entry_point=cartpole_variable, max_episode_steps=500, reward_threshold=475.0),
    "rlcourse/PendulumVariable-v0": dict(entry_point=pendulum_variable, max_episode_steps=200),
    "rlcourse/CartPoleReal-v0": dict(entry_point=CartPoleRealEnv, max_episode_steps=500, reward_threshold=475.0),
}


def register_envs() -> None:
    """Register the teaching environments (idempotent)."""
    for env_id, spec in _REGISTRATIONS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, **spec)


register_envs()

__all__ = [
    "ACTION_ARROWS", "ACTION_NAMES", "CartPoleRealEnv", "CartPoleVariableEnv", "DomainRandomization", "GridWorldEnv",
    "MaximizationBiasEnv", "ParameterRange", "PendulumVariableEnv", "PhysicalParameters", "gridworld_4x4",
    "gridworld_5x5", "parse_ranges", "register_envs",
]
