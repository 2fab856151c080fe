"""Every real lesson: committed release is fresh; solution scores full marks, release zero.

Parametrised over ``solutions/<id>/<id>.ipynb``. Each lesson is graded once (both
submissions in one run, two workers) and the result shared by its tests.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from autograder.course import list_lessons, source_notebook
from autograder.grade import GradeReport, grade_lesson
from autograder.release import build_release, check_lessons

REPO = Path(__file__).resolve().parents[1]
LESSONS = list_lessons(REPO)
lesson_params = pytest.mark.parametrize(
    "lesson",
    LESSONS or [pytest.param(None, marks=pytest.mark.skip(reason="no lessons in solutions/ yet"))],
)


@pytest.fixture(scope="module")
def graded(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], GradeReport]:
    """``graded(lesson)``: the report of grading its solution and its fresh release."""
    cache: dict[str, GradeReport] = {}

    def grade(lesson: str) -> GradeReport:
        if lesson not in cache:
            base = tmp_path_factory.mktemp(lesson)
            # grade a fresh release, so these tests do not depend on lessons/ being current
            released, errors = build_release(REPO, [lesson], base / "release")
            if errors:
                pytest.fail(errors[lesson])
            notebook = f"{lesson}.ipynb"
            subs = base / "submissions"
            (subs / "solution").mkdir(parents=True)
            shutil.copyfile(source_notebook(REPO, lesson), subs / "solution" / notebook)
            (subs / "released").mkdir()
            (subs / "released" / notebook).write_bytes(released[lesson][notebook])
            cache[lesson] = grade_lesson(lesson, subs, base / "out", jobs=2, course_root=REPO)
        return cache[lesson]

    return grade


def autograded_rows(report: GradeReport, student: str) -> list[dict]:
    auto = {q.grade_id for q in report.questions if q.kind == "autograded"}
    assert auto, f"{report.lesson} has no autograded test cells"
    return [r for r in report.rows if r["student_id"] == student and r["question"] in auto]


@lesson_params
def test_committed_release_is_fresh(lesson: str) -> None:
    committed = REPO / "lessons" / lesson / f"{lesson}.ipynb"
    assert committed.is_file(), f"{committed} missing: run `rlcourse release {lesson}`"
    assert check_lessons(REPO, lesson) == [], f"lessons/{lesson} is stale: run `rlcourse release`"


@lesson_params
def test_solution_earns_full_marks(lesson: str, graded: Callable[[str], GradeReport]) -> None:
    report = graded(lesson)
    result = report.results["solution"]
    assert result.status == "graded", result.message
    lost = [
        (r["question"], r["score"], r["max_score"], r["status"])
        for r in autograded_rows(report, "solution")
        if r["score"] != r["max_score"] or r["status"] != "ok"
    ]
    assert lost == [], f"the solution loses points: {lost}; see {report.out_dir}/feedback"


@lesson_params
def test_release_earns_zero(lesson: str, graded: Callable[[str], GradeReport]) -> None:
    report = graded(lesson)
    result = report.results["released"]
    assert result.status == "graded", result.message
    earned = [
        (r["question"], r["score"]) for r in autograded_rows(report, "released") if r["score"] != 0
    ]
    assert earned == [], f"the unsolved release earns points: {earned}"
