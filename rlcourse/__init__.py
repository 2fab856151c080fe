"""rlcourse: reinforcement-learning courseware with reference implementations.

Importing the package registers the teaching environments (``rlcourse/GridWorld4x4-v0``,
``rlcourse/GridWorld5x5-v0``, ``rlcourse/MaximizationBias-v0``, and for sim-to-real
``rlcourse/CartPoleVariable-v0``, ``rlcourse/PendulumVariable-v0``, ``rlcourse/CartPoleReal-v0``) with gymnasium.
"""

from __future__ import annotations

import os

__version__ = "0.1.0"

from rlcourse import envs as envs  # noqa: E402  (registers the environments)


def fast_mode() -> bool:
    """True when lessons should use small budgets: CI, grading, or ``RLCOURSE_FAST=1``.

    nbgrader sets ``NBGRADER_EXECUTION`` while it validates or autogrades a notebook.
    """
    flag = os.environ.get("RLCOURSE_FAST", "").strip().lower()
    if flag in {"1", "true", "yes", "on"}:
        return True
    if flag in {"0", "false", "no", "off"}:
        return False
    return bool(os.environ.get("NBGRADER_EXECUTION"))


def progress(iterable, desc: str | None = None, total: int | None = None):
    """A progress bar over a lesson's runs: tqdm's notebook bar in JupyterLab (a widget, not
    text on stderr), a text bar in a terminal, and none in fast mode (CI and grading, where
    output on a kernel's stderr would cost a student points)."""
    from tqdm.auto import tqdm

    return tqdm(iterable, desc=desc, total=total, unit="run", disable=fast_mode())


__all__ = ["__version__", "envs", "evaluate_policy", "fast_mode", "progress", "train"]


def __getattr__(name: str):
    # rlcourse.train imports torch; keep `import rlcourse` light for the tabular lessons.
    if name in {"train", "Run"}:
        from rlcourse import run

        return getattr(run, name)
    if name == "evaluate_policy":
        from rlcourse.evaluate import evaluate_policy

        return evaluate_policy
    raise AttributeError(f"module 'rlcourse' has no attribute {name!r}")
