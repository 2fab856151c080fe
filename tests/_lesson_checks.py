"""Helpers shared by the tests of the lessons' visible checks (tests/test_checks_lesson*.py)."""

import pytest

from rlcourse.checks import CheckFailed


def _stub(*args, **kwargs):
    """What a released notebook's unanswered stub does."""
    raise NotImplementedError()


def _rejects(check, fn, words):
    """``check(fn)`` fails with a message that contains every one of ``words``."""
    with pytest.raises(CheckFailed) as info:
        check(fn)
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in:\n{message}"
