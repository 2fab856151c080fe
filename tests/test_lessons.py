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


@lesson_params
def test_each_test_cell_checks_the_question_its_lesson_declares(lesson: str) -> None:
    """One declaration per graded question: the question file names the visible check, the
    test cell only says which question (``check("name")``, nothing else but comments), and the
    names resolve to the question of that cell."""
    import json
    import re

    from autograder.spec import find_spec, load_spec
    from autograder.visible import find_question

    questions = {q.grade_id: q for q in load_spec(find_spec(lesson, REPO))}
    assert all(q.visible is not None for q in questions.values()), lesson
    nb = json.loads((REPO / "lessons" / lesson / f"{lesson}.ipynb").read_text(encoding="utf-8"))
    tested = set()
    for cell in nb["cells"]:
        meta = cell["metadata"].get("nbgrader", {})
        if cell["cell_type"] != "code" or not meta.get("grade"):
            continue
        code = [line for line in "".join(cell["source"]).split("\n") if line.strip() and not line.startswith("#")]
        assert len(code) == 1 and re.fullmatch(r'check\("(\w+)"\)', code[-1]), (meta["grade_id"], code)
        name = re.fullmatch(r'check\("(\w+)"\)', code[-1]).group(1)
        assert find_question(lesson, name).grade_id == meta["grade_id"]
        tested.add(meta["grade_id"])
    assert tested == set(questions)
