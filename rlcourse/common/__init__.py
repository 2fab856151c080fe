"""Shared parts of the deep RL algorithms: config, seeding, replay, run directory, runner."""

from rlcourse.common.networks import NumpyMLP, mlp, soft_update

__all__ = ["NumpyMLP", "mlp", "soft_update"]
