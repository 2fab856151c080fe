"""The maximization-bias MDP of Sutton & Barto (2018), Example 6.7 (Figure 6.5).

Two non-terminal states. Episodes start in A (state 0). In A, action 0 (left) moves to B
(state 1) with reward 0 and action 1 (right) ends the episode with reward 0. In B, each of
``n_b_actions`` actions ends the episode with a reward drawn from
N(``b_reward_mean``, ``b_reward_std``²). Going left is worse in expectation (−0.1 < 0), yet
Q-learning's max over noisy estimates of B's actions makes left look better early on.

The action space is ``Discrete(max(2, n_b_actions))`` so that B can offer many actions; in A
only actions 0 and 1 are valid. ``info["action_mask"]`` marks the valid actions of the
current state. With ``strict=True`` an invalid action in A raises a ``ValueError``; by default
(needed by gymnasium's environment checker, which samples any action) it acts as "right".
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

STATE_A, STATE_B, TERMINAL = 0, 1, 2
LEFT, RIGHT = 0, 1


class MaximizationBiasEnv(gym.Env):
    metadata = {"render_modes": [], "render_fps": 4}

    def __init__(self, n_b_actions: int = 10, b_reward_mean: float = -0.1, b_reward_std: float = 1.0,
                 strict: bool = False):
        if int(n_b_actions) != n_b_actions or n_b_actions < 1:
            raise ValueError(f"n_b_actions must be a positive integer, got {n_b_actions!r}")
        if not b_reward_std >= 0:
            raise ValueError(f"b_reward_std must be >= 0, got {b_reward_std!r}")
        self.n_b_actions = int(n_b_actions)
        self.b_reward_mean = float(b_reward_mean)
        self.b_reward_std = float(b_reward_std)
        self.strict = bool(strict)
        n_actions = max(2, self.n_b_actions)
        self.observation_space = spaces.Discrete(3)
        self.action_space = spaces.Discrete(n_actions)
        self._masks = np.zeros((3, n_actions), dtype=np.int8)
        self._masks[STATE_A, :2] = 1
        self._masks[STATE_B, : self.n_b_actions] = 1
        self._state = STATE_A

    def action_mask(self, state: int) -> np.ndarray:
        """1 for the actions that are valid in ``state`` (none in the terminal state)."""
        return self._masks[state].copy()

    @property
    def P(self):
        """Toy-text model; B's rewards enter as their expectation."""
        actions = range(self.action_space.n)
        return {
            # Invalid actions in A act as "right" (see the module docstring).
            STATE_A: {a: [(1.0, STATE_B, 0.0, False)] if a == LEFT else [(1.0, TERMINAL, 0.0, True)] for a in actions},
            STATE_B: {a: [(1.0, TERMINAL, self.b_reward_mean, True)] for a in actions},
            TERMINAL: {a: [(1.0, TERMINAL, 0.0, True)] for a in actions},
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._state = STATE_A
        return self._state, {"action_mask": self.action_mask(STATE_A)}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in [0, {self.action_space.n}), got {action!r}")
        a = int(action)
        if self._state == TERMINAL:
            raise RuntimeError("the episode has ended: call reset() before step()")
        if self.strict and not self._masks[self._state, a]:
            raise ValueError(f"action {a} is not valid in state A: only 0 (left) and 1 (right) are; "
                             "use info['action_mask'] to choose among valid actions")
        if self._state == STATE_A:  # left goes to B; any other action, valid or not, goes right
            self._state, reward = (STATE_B if a == LEFT else TERMINAL), 0.0
        else:
            self._state, reward = TERMINAL, float(self.np_random.normal(self.b_reward_mean, self.b_reward_std))
        terminated = self._state == TERMINAL
        return self._state, reward, terminated, False, {"action_mask": self.action_mask(self._state)}
