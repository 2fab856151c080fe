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


class ForeverContinuous(gym.Env):
    """:class:`Forever` with a 1-D continuous action (ignored): V(s0) = 1/(1−γ) when a time
    limit is bootstrapped through, for the actor-critic agents."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), 1.0, False, False, {}


class Bandit2D(gym.Env):
    """One-step episodes with reward −Σ((a − a*)/h)²: the best action a* is known, inside
    per-dimension bounds of different sizes, so a learner that mis-scales actions misses it."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 10.0], np.float32))
    best_action = np.array([1.0, 7.5])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._obs = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self._obs, {}

    def step(self, action):
        half_range = (self.action_space.high - self.action_space.low) / 2
        reward = -float(np.sum(((np.asarray(action) - self.best_action) / half_range) ** 2))
        return self._obs, reward, True, False, {}


def cartpole_only_in_the_main_process(**kwargs):
    """CartPole, except in a child process, where making it fails (an actor that cannot start)."""
    import multiprocessing

    if multiprocessing.parent_process() is not None:
        raise RuntimeError("this env cannot be made in a subprocess")
    from gymnasium.envs.classic_control import CartPoleEnv

    return CartPoleEnv(**kwargs)
