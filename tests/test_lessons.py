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


def test_a_failed_worked_example_shows_long_inputs_in_brief() -> None:
    """A grid world's transitions or a batch of traces would push the returned value, the expected
    one and the hint off the screen: past 400 characters of inputs, each long one is shown by its
    dtype and shape; short ones, and the returned and expected values, in full."""
    import numpy as np
    import pytest

    from autograder.spec import Example
    from autograder.visible import run_examples
    from rlcourse.checks import CheckFailed

    transitions, values = np.full((16, 4, 16), 1 / 16), np.zeros(16)
    example = Example((transitions, values, 0.9), np.ones(16), hint="back up every state")
    with pytest.raises(CheckFailed) as failure:
        run_examples("bellman_backup", lambda P, V, gamma: V, [example])
    message = str(failure.value)
    assert message.startswith("bellman_backup(<float64 array of shape (16, 4, 16)>, [0., 0.,")  # V: 16 numbers, kept
    assert ", 0.9) returned [0., 0.," in message and "expected [1., 1.," in message
    assert message.endswith("Hint: back up every state") and message.count("\n") < 6
    short = Example((np.arange(3.0), 2.0), 1.0)
    with pytest.raises(CheckFailed, match=r"^f\(\[0\., 1\., 2\.\], 2\.0\) returned 0, expected 1\.0\."):
        run_examples("f", lambda x, k: 0, [short])
