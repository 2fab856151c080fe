"""Every real lesson: the committed release is what ``rlcourse release`` makes of the source.

That the solution scores full marks and the release zero, on every autograded question of
the notebook, is checked where each lesson is graded once: test_hardened.py (lesson 01) and
test_grade_lessons.py (the others).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from autograder.course import list_lessons
from autograder.release import check_lessons

REPO = Path(__file__).resolve().parents[1]
LESSONS = list_lessons(REPO)
lesson_params = pytest.mark.parametrize(
    "lesson",
    LESSONS or [pytest.param(None, marks=pytest.mark.skip(reason="no lessons in solutions/ yet"))],
)


@lesson_params
def test_committed_release_is_fresh(lesson: str) -> None:
    committed = REPO / "lessons" / lesson / f"{lesson}.ipynb"
    assert committed.is_file(), f"{committed} missing: run `rlcourse release {lesson}`"
    assert check_lessons(REPO, lesson) == [], f"lessons/{lesson} is stale: run `rlcourse release`"
