"""The toy lesson (tests/fixtures/toy_course): a lesson written in three files, released,
checked and graded end to end (docs/authoring.md).

The lesson is its source notebook (solutions/99_toy/99_toy.ipynb) and its question file
(grading/99_toy.py), which declares each question once: the reference, the worked examples
that ``check(name)`` shows with a hint per typical mistake, and the hidden cases drawn from
the course secret. This file is the third: it shows that ``rlcourse check``, ``rlcourse
grade`` (in the sandbox) and plain nbgrader all read that one declaration.
"""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from autograder.check import check_notebook
from autograder.grade import grade_lesson
from autograder.release import release_lessons
from autograder.runner import DEFAULT_RUNNER
from autograder.spec import SECRET_ENV

TOY = Path(__file__).parent / "fixtures" / "toy_course"
LESSON = "99_toy"
NO_DISCOUNT = "def discounted_return(rewards, gamma):\n    return float(sum(rewards))\n"
BOOTSTRAPS_AT_THE_END = ("def td_error(r, v, v_next, gamma, terminated):\n"
                         "    return float(r + gamma * v_next - v)\n")


@pytest.fixture(scope="module")
def course(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("toy")
    shutil.copytree(TOY, root, dirs_exist_ok=True)
    release_lessons(root)
    return root


def _notebook(course: Path, answers: dict[str, str] | None = None, released: bool = False) -> dict[str, Any]:
    folder = "lessons" if released else "solutions"
    nb = json.loads((course / folder / LESSON / f"{LESSON}.ipynb").read_text(encoding="utf-8"))
    nb = copy.deepcopy(nb)
    for cell in nb["cells"]:
        gid = cell["metadata"].get("nbgrader", {}).get("grade_id")
        if answers and gid in answers:
            cell["source"] = answers[gid]
    return nb


def _write(folder: Path, nb: dict[str, Any]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{LESSON}.ipynb"
    path.write_text(json.dumps(nb), encoding="utf-8")
    return path


def test_the_release_has_one_line_checks_and_no_hidden_cases(course: Path) -> None:
    released = (course / "lessons" / LESSON / f"{LESSON}.ipynb").read_text(encoding="utf-8")
    assert 'check(\\"discounted_return\\")' in released and 'check(\\"td_error\\")' in released
    assert "hidden_tests" not in released and "BEGIN HIDDEN" not in released


def test_check_reads_the_declaration(course: Path, tmp_path: Path) -> None:
    solution = {r.question: r for r in check_notebook(course / "solutions" / LESSON / f"{LESSON}.ipynb",
                                                      course_root=course).rows}
    assert solution["test_discounted_return"].passed and solution["test_td_error"].passed
    assert "2 worked examples right" in solution["test_td_error"].message
    stub = check_notebook(course / "lessons" / LESSON / f"{LESSON}.ipynb", course_root=course).rows
    assert [r.passed for r in stub] == [False, False] and all("not implemented yet" in r.message for r in stub)
    path = _write(tmp_path / "mine", _notebook(course, {"discounted_return": NO_DISCOUNT,
                                                          "td_error": BOOTSTRAPS_AT_THE_END}, released=True))
    rows = {r.question: r for r in check_notebook(path, course_root=course).rows}
    message = rows["test_discounted_return"].message
    assert "discounted_return([1.0, 1.0, 1.0], 0.5) returned 3.0, expected 1.75" in message
    assert "multiply r_t by γ to the power t" in message  # the mistake's own hint
    assert "drop γ V(s')" in rows["test_td_error"].message


def test_rlcourse_grade_scores_the_hidden_cases_and_quotes_the_hints(course: Path, tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(SECRET_ENV, "tests-toy")
    subs = tmp_path / "subs"
    _write(subs / "honest", _notebook(course))
    _write(subs / "stub", _notebook(course, released=True))
    _write(subs / "no_discount", _notebook(course, {"discounted_return": NO_DISCOUNT}))
    report = grade_lesson(LESSON, subs, tmp_path / "out", jobs=2, course_root=course)
    assert report.scores("honest") == {"test_discounted_return": 1.0, "test_td_error": 1.0}
    assert report.scores("stub") == {"test_discounted_return": 0.0, "test_td_error": 0.0}
    assert report.scores("no_discount") == {"test_discounted_return": 0.0, "test_td_error": 1.0}
    page = (tmp_path / "out" / "feedback" / "no_discount.html").read_text(encoding="utf-8")
    assert "multiply r_t by γ to the power t" in page  # the visible check's words, from the same declaration


def test_plain_nbgrader_runs_the_same_hidden_cases(course: Path, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """Stock nbgrader autograde puts the source's hidden region, one hidden_tests(...) line,
    back into each test cell: it draws the same cases from the secret in the kernel."""
    monkeypatch.setenv(SECRET_ENV, "tests-toy")
    monkeypatch.setenv("RLCOURSE_COURSE_ROOT", str(course))
    subs = tmp_path / "subs"
    _write(subs / "honest", _notebook(course))
    # passes the worked example and fails hidden ones: a bug only the hidden cases see
    _write(subs / "rounds", _notebook(course, {"discounted_return": (
        "def discounted_return(rewards, gamma):\n"
        "    return float(sum(gamma**t * r for t, r in enumerate(rewards))) if len(rewards) < 4 else 0.0\n")}))
    report = grade_lesson(LESSON, subs, tmp_path / "out", jobs=2, course_root=course, runner=DEFAULT_RUNNER)
    assert report.scores("honest") == {"test_discounted_return": 1.0, "test_td_error": 1.0}
    assert report.scores("rounds") == {"test_discounted_return": 0.0, "test_td_error": 1.0}
