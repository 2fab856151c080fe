"""Small environments shared by the deep-RL tests."""

import gymnasium as gym
import numpy as np


class Forever(gym.Env):
    """One state, reward 1 per step, never terminates: only a time limit ends an episode.

    With correct truncation bootstrapping V(s0) = 1/(1−γ) (stable-baselines3's
    infinite-horizon test)."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)

    def __init__(self, n_actions: int = 1):
        self.action_space = gym.spaces.Discrete(n_actions)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), 1.0, False, False, {}


class TruncationAsTermination(gym.Wrapper):
    """The classic bug: a time-limit truncation reported as a termination."""

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return obs, r, term or trunc, False, info
