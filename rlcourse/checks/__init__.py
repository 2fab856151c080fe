"""Visible checks for lesson notebooks: messages that help a student, not bare asserts.

A lesson's test cell calls e.g. ``checks.lesson01.check_bellman_backup(bellman_backup)``.
When the student's function is wrong, the check raises :class:`CheckFailed` whose message
says which input failed, what was expected and what came back, and gives a hint. When it
is right, it prints one short line.

The lesson modules (``rlcourse.checks.lesson01`` …) build on :func:`expect_close` and
:func:`call_student`. Hidden grading does not rely on these checks (students can see and
alter them); they exist to teach.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np


class CheckFailed(AssertionError):
    """A visible check failed; the message explains what and why."""


def quiet_notebook() -> None:
    """Silence library warnings in a lesson kernel.

    nbgrader gives 0 points to a test cell that writes anything to stderr, and gymnasium
    and torch warn there freely; a correct answer must not lose points for a warning.
    """
    warnings.filterwarnings("ignore")
    try:
        import gymnasium

        gymnasium.logger.min_level = 40  # gymnasium.logger.ERROR
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        pass


def _format(value: Any, precision: int = 4) -> str:
    if isinstance(value, np.ndarray) or isinstance(value, (list, tuple)):
        arr = np.asarray(value)
        if arr.dtype.kind in "fc":
            return np.array2string(arr, precision=precision, suppress_small=True, max_line_width=90)
        return np.array2string(arr, max_line_width=90)
    if isinstance(value, float):
        return f"{value:.{precision}g}"
    return repr(value)


def call_student(fn: Callable, *args, name: str | None = None, **kwargs):
    """Call the student's function; turn "not implemented yet" into a friendly failure."""
    name = name or getattr(fn, "__name__", "your function")
    try:
        return fn(*args, **kwargs)
    except NotImplementedError:
        raise CheckFailed(f"{name} is not implemented yet: replace `raise NotImplementedError()`.") from None


def expect_close(
    got,
    expected,
    *,
    what: str,
    inputs: str = "",
    hint: str = "",
    atol: float = 1e-6,
    rtol: float = 1e-6,
) -> None:
    """Fail with a helpful message unless ``got`` matches ``expected`` in shape and value."""
    context = f" for {inputs}" if inputs else ""
    tip = f"\nHint: {hint}" if hint else ""
    try:
        got_arr = np.asarray(got, dtype=np.float64)
    except (TypeError, ValueError):
        raise CheckFailed(
            f"{what}{context} should be numeric like {_format(expected)}, got {type(got).__name__}: "
            f"{got!r}{tip}"
        ) from None
    exp_arr = np.asarray(expected, dtype=np.float64)
    if got_arr.shape != exp_arr.shape:
        raise CheckFailed(
            f"{what}{context} has shape {got_arr.shape}, expected {exp_arr.shape}.{tip}"
        )
    if not np.allclose(got_arr, exp_arr, atol=atol, rtol=rtol, equal_nan=False):
        diff = np.abs(got_arr - exp_arr)
        where = ""
        if got_arr.ndim:
            idx = np.unravel_index(int(np.nanargmax(np.where(np.isnan(diff), np.inf, diff))), diff.shape)
            where = (
                f"\nLargest difference at index {tuple(int(i) for i in idx)}: "
                f"got {got_arr[idx]:.6g}, expected {exp_arr[idx]:.6g}."
            )
        raise CheckFailed(
            f"{what}{context} is not right.\nExpected:\n{_format(exp_arr)}\nGot:\n{_format(got_arr)}"
            f"{where}{tip}"
        )


def passed(message: str) -> None:
    """Print the one-line success message of a visible check."""
    print(f"✔ {message}")


__all__ = ["CheckFailed", "call_student", "expect_close", "passed", "quiet_notebook"]
