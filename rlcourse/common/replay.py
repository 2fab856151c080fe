"""Uniform experience replay with preallocated numpy storage.

Stores ``terminated`` apart from ``truncated``: a target bootstraps through a time-limit
truncation (the state was not terminal) but never through a termination. The runner
(:mod:`rlcourse.common.runner`) never offers the transition that crosses an autoreset, and
stores the real final observation of a truncated episode as ``next_obs``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The arrays of a transition, in the order of Batch's fields.
_FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")


@dataclass
class Batch:
    """A sampled minibatch; arrays with a leading batch dimension B."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray


class ReplayBuffer:
    """A ring buffer of at most ``capacity`` transitions (the oldest are overwritten), sampled uniformly with a
    generator seeded by ``seed``. The shapes and dtypes are those of one observation and one action (shape ``()``
    for discrete actions)."""

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], action_shape: tuple[int, ...] = (),
                 obs_dtype=np.float32, action_dtype=np.int64, seed: int | None = None) -> None:
        if int(capacity) != capacity or capacity < 1:
            raise ValueError(f"capacity must be a positive integer, got {capacity!r}")
        self.capacity = int(capacity)
        self.obs = np.zeros((self.capacity, *obs_shape), dtype=obs_dtype)
        self.next_obs = np.zeros_like(self.obs)
        self.actions = np.zeros((self.capacity, *action_shape), dtype=action_dtype)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=bool)
        self.truncated = np.zeros(self.capacity, dtype=bool)
        self.rng = np.random.default_rng(seed)
        self.position = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward, next_obs, terminated: bool, truncated: bool) -> None:
        """Store one transition (s, a, r, s′) with the episode-end flags of s′."""
        i = self.position
        self.obs[i] = obs
        self.actions[i] = action
        self.rewards[i] = reward
        self.next_obs[i] = next_obs
        self.terminated[i] = terminated
        self.truncated[i] = truncated
        self.position = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` transitions drawn uniformly with replacement."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self.rng.integers(0, self.size, size=batch_size)
        # take() rather than fancy indexing: the same rows, with less dispatch per array.
        return Batch(*(getattr(self, name).take(idx, axis=0) for name in _FIELDS))

    # -- checkpoints ------------------------------------------------------------------
    def state_dict(self) -> dict:
        arrays = {name: getattr(self, name)[:self.size].copy() for name in _FIELDS}
        return {"capacity": self.capacity, "position": self.position, "size": self.size, **arrays,
                "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"checkpoint buffer capacity {state['capacity']} != {self.capacity}")
        n = state["size"]
        for name in _FIELDS:
            getattr(self, name)[:n] = state[name]
        self.position, self.size = state["position"], n
        self.rng.bit_generator.state = state["rng"]


class DatasetBuffer(ReplayBuffer):
    """A :class:`ReplayBuffer` that holds a fixed dataset (a :class:`rlcourse.datasets.Dataset`,
    actions normalised by ``scaler``), sampled uniformly with replacement by ``rng``. It accepts
    no new transitions, and its checkpoint holds only the generator and the data's fingerprint,
    not the data."""

    offline = True

    def __init__(self, dataset, scaler, rng: np.random.Generator) -> None:
        n = len(dataset)
        self.capacity = self.size = n
        self.position = 0
        self.obs, self.next_obs = dataset.obs, dataset.next_obs
        self.actions = scaler.from_env(dataset.actions)
        self.rewards, self.terminated, self.truncated = dataset.rewards, dataset.terminated, dataset.truncated
        self.rng = rng
        self.sha256 = dataset.fingerprint()

    def add(self, *args, **kwargs) -> None:
        raise RuntimeError("an offline agent learns from its dataset only; it stores no new transitions")

    def state_dict(self) -> dict:
        return {"offline": True, "size": self.size, "sha256": self.sha256, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        if state.get("sha256") != self.sha256:
            raise ValueError("the checkpoint was trained on another dataset than the one given")
        self.rng.bit_generator.state = state["rng"]
