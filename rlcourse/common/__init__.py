"""Shared parts of the deep RL algorithms: config, seeding, replay, run directory, runner."""

from rlcourse.common.networks import mlp, soft_update

__all__ = ["mlp", "soft_update"]
