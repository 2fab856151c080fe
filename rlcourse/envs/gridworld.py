"""Gridworlds from Sutton & Barto (2018), as gymnasium environments with a known model.

Each environment exposes the toy-text model ``env.unwrapped.P[s][a] = [(prob, next_state, reward, terminated), ...]``
so that :func:`rlcourse.tabular.mdp_from_env` treats it exactly like FrozenLake or Taxi, and a vectorised
:meth:`GridWorldEnv.transition_matrix` for grids too large for Python dicts.

States are numbered row-major, ``s = row * n_cols + col``, with row 0 at the top.
Actions: 0 = up, 1 = right, 2 = down, 3 = left.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from functools import cached_property

import gymnasium as gym
import numpy as np
import scipy.sparse as sp
from gymnasium import spaces

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
ACTION_NAMES = ("up", "right", "down", "left")
ACTION_ARROWS = ("↑", "→", "↓", "←")
_MOVES = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)])


class GridWorldEnv(gym.Env):
    """A deterministic gridworld with terminal cells and teleporting "jump" cells.

    Args:
        n_rows, n_cols: grid size.
        terminal_states: cells (state indices) that end the episode on arrival.
        step_reward: reward of an ordinary move.
        wall_reward: reward for trying to leave the grid (the agent stays put); ``None`` means ``step_reward``.
        jumps: ``{state: (next_state, reward)}``; every action in ``state`` moves the agent
            to ``next_state`` with that reward (S&B Example 3.5's A→A′ and B→B′).
        start_states: where episodes start (uniformly); default: every non-terminal state.
        render_mode: ``"ansi"`` returns the grid as text.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, n_rows: int = 4, n_cols: int = 4, terminal_states: Iterable[int] = (), step_reward: float = -1.0,
                 wall_reward: float | None = None, jumps: Mapping[int, tuple[int, float]] | None = None,
                 start_states: Iterable[int] | None = None, render_mode: str | None = None) -> None:
        if n_rows < 1 or n_cols < 1:
            raise ValueError(f"n_rows and n_cols must be >= 1, got {n_rows}x{n_cols}")
        self.n_rows, self.n_cols = int(n_rows), int(n_cols)
        n_states = self.n_rows * self.n_cols
        self.terminal_states = frozenset(int(s) for s in terminal_states)
        self.step_reward = float(step_reward)
        self.wall_reward = self.step_reward if wall_reward is None else float(wall_reward)
        self.jumps = {int(s): (int(t), float(r)) for s, (t, r) in (jumps or {}).items()}
        for s in [*self.terminal_states, *self.jumps, *(t for t, _ in self.jumps.values())]:
            if not 0 <= s < n_states:
                raise ValueError(f"state {s} is outside the {n_rows}x{n_cols} grid")
        if start_states is None:
            start_states = [s for s in range(n_states) if s not in self.terminal_states]
        self.start_states = np.array(sorted(set(int(s) for s in start_states)), dtype=np.int64)
        if self.start_states.size == 0:
            raise ValueError("the gridworld needs at least one non-terminal start state")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.render_mode = render_mode

        self.observation_space = spaces.Discrete(n_states)
        self.action_space = spaces.Discrete(4)
        self._next_state, self._reward = self._deterministic_model()
        self._terminated = np.isin(np.arange(n_states), list(self.terminal_states))
        self._state = int(self.start_states[0])

    # -- the model -------------------------------------------------------------------------
    def _deterministic_model(self) -> tuple[np.ndarray, np.ndarray]:
        """Next state and reward for every (s, a), vectorised over the grid."""
        states = np.arange(self.n_rows * self.n_cols)
        rows, cols = np.divmod(states, self.n_cols)
        # (S, 4) arrays: column a holds the cell that action a aims at.
        r2, c2 = rows[:, None] + _MOVES[:, 0], cols[:, None] + _MOVES[:, 1]
        inside = (r2 >= 0) & (r2 < self.n_rows) & (c2 >= 0) & (c2 < self.n_cols)
        next_state = np.where(inside, r2 * self.n_cols + c2, states[:, None])
        reward = np.where(inside, self.step_reward, self.wall_reward)
        for s, (target, r) in self.jumps.items():
            next_state[s], reward[s] = target, r
        for s in self.terminal_states:  # absorbing with zero reward (the episode has ended)
            next_state[s], reward[s] = s, 0.0
        return next_state, reward

    @cached_property
    def P(self) -> dict[int, dict[int, list[tuple[float, int, float, bool]]]]:
        """Toy-text model: ``P[s][a] = [(1.0, next_state, reward, terminated)]``."""
        model = {s: {} for s in range(self.observation_space.n)}
        for (s, a), s_next in np.ndenumerate(self._next_state):
            model[s][a] = [(1.0, int(s_next), float(self._reward[s, a]), bool(self._terminated[s_next]))]
        return model

    def transition_matrix(self, sparse: bool = True):
        """The model as ``(P, R)``: P of shape (S·A, S) (scipy.sparse CSR) or (S, A, S)."""
        n_states = self.observation_space.n
        rows = np.arange(n_states * 4)  # row s·4 + a: a single 1, in the column of the next state
        P = sp.csr_matrix((np.ones(rows.size), (rows, self._next_state.ravel())), shape=(rows.size, n_states))
        if not sparse:
            P = P.toarray().reshape(n_states, 4, n_states)
        return P, self._reward.copy()

    # -- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "start_state" in options:
            start = int(options["start_state"])
            if not 0 <= start < self.observation_space.n or start in self.terminal_states:
                raise ValueError(f"options['start_state']={start} is not a non-terminal state")
            self._state = start
        else:
            self._state = int(self.np_random.choice(self.start_states))
        return self._state, {}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in [0, 4) (up, right, down, left), got {action!r}")
        s, a = self._state, int(action)
        self._state = int(self._next_state[s, a])
        terminated = bool(self._terminated[self._state])
        return self._state, float(self._reward[s, a]), terminated, False, {}

    def render(self):
        if self.render_mode != "ansi":
            return None
        cells = np.full(self.n_rows * self.n_cols, ".")
        cells[list(self.terminal_states)] = "T"
        cells[self._state] = "@"
        return "".join(" ".join(row) + "\n" for row in cells.reshape(self.n_rows, self.n_cols))


def gridworld_4x4(**kwargs) -> GridWorldEnv:
    """Sutton & Barto Example 4.1: 4×4 grid, corners 0 and 15 terminal, −1 per move."""
    return GridWorldEnv(4, 4, terminal_states=(0, 15), step_reward=-1.0, **kwargs)


def gridworld_5x5(**kwargs) -> GridWorldEnv:
    """Sutton & Barto Example 3.5: from A (0,1) every action jumps to A′ (4,1) with +10,
    from B (0,3) to B′ (2,3) with +5; leaving the grid costs −1; all else 0. Continuing
    task: episodes end only by the time limit given at registration."""
    return GridWorldEnv(5, 5, step_reward=0.0, wall_reward=-1.0, jumps={1: (21, 10.0), 3: (13, 5.0)}, **kwargs)
