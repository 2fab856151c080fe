"""One seed for everything: python, numpy, torch, the environment and its action space."""

from __future__ import annotations

import os
import random

import numpy as np


def set_torch_threads(n: int | None = None) -> int:
    """Set torch's intra-op thread count (default ``RLCOURSE_TORCH_THREADS`` or 1).

    Small MLPs run fastest on one thread: the per-op threading overhead dominates the tiny matrix products
    (see docs/benchmarks.md), and one thread also keeps CPU runs bitwise reproducible.
    """
    import torch

    n = int(n or os.environ.get("RLCOURSE_TORCH_THREADS", 1))
    torch.set_num_threads(n)
    return n


def seed_everything(seed: int, env=None) -> np.random.Generator:
    """Seed python, numpy's legacy global state, torch, and optionally ``env``.

    Returns a fresh ``numpy.random.Generator`` for the caller's own draws (exploration,
    replay sampling), so no code depends on the global numpy state.
    """
    import torch

    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - for third-party code that draws globally
    torch.manual_seed(seed)
    if env is not None:
        env.action_space.seed(seed)
        env.observation_space.seed(seed)
    return np.random.default_rng(seed)


def global_rng_states() -> dict:
    """The global random states (python, numpy legacy, torch), for a checkpoint."""
    import torch

    return {
        "torch_rng": torch.get_rng_state(),
        "python_rng": random.getstate(),
        "numpy_rng": np.random.get_state(),  # noqa: NPY002 - third-party code may draw globally
    }


def restore_global_rng_states(state: dict) -> None:
    """Undo :func:`global_rng_states` (reads the same keys from a checkpoint)."""
    import torch

    torch.set_rng_state(state["torch_rng"])
    random.setstate(state["python_rng"])
    np.random.set_state(state["numpy_rng"])  # noqa: NPY002
