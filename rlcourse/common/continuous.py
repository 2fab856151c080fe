"""Pieces shared by the continuous-control agents (DDPG, TD3, SAC): action bounds and scaling.

Actors work in normalised units: every action dimension in [−1, 1] (a tanh output). The
env's ``Box`` may have any finite per-dimension bounds [low, high]; actions are mapped by
a_env = c + h·a with centre c = (high + low)/2 and half-range h = (high − low)/2, so noise
scales (exploration σ, target smoothing σ̃ and c) are fractions of each dimension's range.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class ActionScaler:
    """Maps normalised actions in [−1, 1]^A to a ``Box``'s bounds and back.

    Raises ``ValueError`` with the fix for anything but a 1-D ``Box`` with finite bounds.
    """

    def __init__(self, action_space: gym.Space, algo: str) -> None:
        if not isinstance(action_space, gym.spaces.Box):
            raise ValueError(
                f"{algo} needs a continuous (Box) action space, got {type(action_space).__name__}; "
                "for discrete actions use dqn, ddqn, reinforce or a2c"
            )
        if len(action_space.shape) != 1:
            raise ValueError(f"{algo} needs a flat Box action space (shape (A,)), got shape {action_space.shape}")
        low = np.asarray(action_space.low, dtype=np.float64)
        high = np.asarray(action_space.high, dtype=np.float64)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(
                f"{algo} needs finite action bounds, got low={low} high={high}; wrap the env in "
                "gymnasium.wrappers.ClipAction or RescaleAction with finite bounds"
            )
        if np.any(high <= low):
            raise ValueError(f"{algo}: every action dimension needs high > low, got low={low} high={high}")
        self.dim = int(low.size)
        self.low, self.high = low, high
        self.centre = (high + low) / 2
        self.half_range = (high - low) / 2
        self.dtype = action_space.dtype

    def to_env(self, normalised) -> np.ndarray:
        """[−1, 1] → the env's bounds (clipped, in the space's dtype)."""
        a = self.centre + self.half_range * np.clip(normalised, -1.0, 1.0)
        return np.clip(a, self.low, self.high).astype(self.dtype)

    def from_env(self, action) -> np.ndarray:
        """The env's bounds → [−1, 1] (float32, clipped)."""
        a = (np.asarray(action, dtype=np.float64) - self.centre) / self.half_range
        return np.clip(a, -1.0, 1.0).astype(np.float32)


def check_flat_box_observations(obs_space: gym.Space, algo: str) -> int:
    """The observation dimension of a flat ``Box`` space, else a ``ValueError``."""
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(
            f"{algo} needs a flat Box observation space, got {obs_space}; "
            "flatten it with gymnasium.wrappers.FlattenObservation"
        )
    return int(obs_space.shape[0])
