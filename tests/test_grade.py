"""`rlcourse grade`: nbgrader autograde + feedback per student, grades.csv, statuses, reruns.

Two grading runs are shared by the tests (module fixtures) to keep the suite fast: one over
a class of ordinary, broken and tampered submissions, one over submissions that hit the
per-cell and per-student time limits.
"""

from __future__ import annotations

import copy
import csv
import json
import os
import shutil
from pathlib import Path
from typing import Any
from unittest import mock

import psutil
import pytest

from autograder.course import UsageError
from autograder.grade import GradeReport, grade_lesson
from autograder.intake import display_id, record_key
from autograder.release import release_lessons
from rlcourse.cli import main

# The grading runs here are shared by several tests: keep them on one xdist worker (--dist loadgroup).
pytestmark = pytest.mark.xdist_group("grade")

FIXTURE_COURSE = Path(__file__).parent / "fixtures" / "course"
LESSON = "00_demo"
QUESTIONS = ["test_add", "test_square", "explain"]
MAX = {"test_add": 2.0, "test_square": 1.0, "explain": 1.0}
HIDDEN_MARKERS = ("HIDDEN-CANARY", "BEGIN HIDDEN TESTS", "END HIDDEN TESTS", "RLCOURSE_FAST")


def read_nb(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text(encoding="utf-8"))


def write_nb(path: Path, nb: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(nb, indent=1), encoding="utf-8")


def set_source(nb: dict[str, Any], cell_id: str, source: str) -> dict[str, Any]:
    nb = copy.deepcopy(nb)
    for cell in nb["cells"]:
        if cell["id"] == cell_id:
            cell["source"] = source
            return nb
    raise KeyError(cell_id)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def kernels_left() -> list[psutil.Process]:
    """Jupyter kernels (or grading workers) still running below this test process."""
    return [
        p
        for p in psutil.Process().children(recursive=True)
        if "resource_tracker" not in " ".join(p.cmdline())  # multiprocessing's own helper
    ]


@pytest.fixture(scope="module")
def course(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("course")
    shutil.copytree(FIXTURE_COURSE, root, dirs_exist_ok=True)
    release_lessons(root)
    return root


@pytest.fixture(scope="module")
def source_nb(course: Path) -> dict[str, Any]:
    return read_nb(course / "solutions" / LESSON / f"{LESSON}.ipynb")


@pytest.fixture(scope="module")
def released_nb(course: Path) -> dict[str, Any]:
    return read_nb(course / "lessons" / LESSON / f"{LESSON}.ipynb")


@pytest.fixture(scope="module")
def class_run(
    course: Path,
    source_nb: dict[str, Any],
    released_nb: dict[str, Any],
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[GradeReport, Path, Path]:
    base = tmp_path_factory.mktemp("class")
    subs = base / "submissions"
    write_nb(subs / "alice" / f"{LESSON}.ipynb", source_nb)  # the instructor's solution
    write_nb(subs / "bob" / f"{LESSON}.ipynb", released_nb)  # the untouched release
    # nbgrader's submitted/<student>/<lesson>/<lesson>.ipynb layout
    write_nb(subs / "carol" / LESSON / f"{LESSON}.ipynb", source_nb)
    write_nb(subs / "dave" / "my_lesson_copy.ipynb", source_nb)  # wrong file name
    (subs / "erin").mkdir()
    (subs / "erin" / f"{LESSON}.ipynb").write_text("this is not JSON {")
    (subs / "frank").mkdir()  # empty folder
    (subs / "grace").mkdir()
    (subs / "grace" / f"{LESSON}.ipynb").write_text('{"answer": 42}')  # JSON, not a notebook
    (subs / "bad name").mkdir()  # not usable as an nbgrader student id
    # right on the visible test, wrong on the hidden one; and prints every cell's input
    mallory = set_source(source_nb, "add", "def add(a, b):\n    return abs(a) + abs(b)")
    mallory["cells"].append(
        {
            "cell_type": "code",
            "execution_count": None,
            "id": "peek",
            "metadata": {},
            "outputs": [],
            "source": 'print("\\n".join(In))',
        }
    )
    write_nb(subs / "mallory" / f"{LESSON}.ipynb", mallory)
    # stubs left as released, but the locked tests replaced and their points inflated
    tampered = copy.deepcopy(released_nb)
    for cell in tampered["cells"]:
        if cell["id"] in ("test_add", "test_square"):
            cell["source"] = "pass"
            cell["metadata"]["nbgrader"]["points"] = 100
    write_nb(subs / "ivan" / f"{LESSON}.ipynb", tampered)
    # correct answers, test_add cell deleted: nbgrader re-inserts the instructor's copy
    deleted = copy.deepcopy(source_nb)
    deleted["cells"] = [c for c in deleted["cells"] if c["id"] != "test_add"]
    write_nb(subs / "heidi" / f"{LESSON}.ipynb", deleted)

    out = base / "out"
    # The grader itself must give kernels fast mode and silenced warnings (the hidden test in
    # test_add and the warnings in test_square check it), not the environment of the caller.
    with mock.patch.dict(os.environ):
        for name in ("RLCOURSE_FAST", "PYTHONWARNINGS", "NBGRADER_EXECUTION"):
            os.environ.pop(name, None)
        report = grade_lesson(LESSON, subs, out, jobs=2, cell_timeout=60, course_root=course)
    return report, subs, out


BAD_NAME = display_id("bad name")  # shown escaped and marked with a hash: not an id nbgrader can use
STUDENTS = sorted([
    "alice",
    BAD_NAME,
    "bob",
    "carol",
    "dave",
    "erin",
    "frank",
    "grace",
    "heidi",
    "ivan",
    "mallory",
])


def test_every_student_gets_one_row_per_question(class_run: tuple[GradeReport, Path, Path]) -> None:
    report, _, out = class_run
    rows = read_csv(out / "grades.csv")
    assert list(rows[0]) == ["student_id", "question", "score", "max_score", "status"]
    assert sorted(report.results) == STUDENTS
    assert [(r["student_id"], r["question"]) for r in rows] == [
        (s, q) for s in STUDENTS for q in QUESTIONS
    ]
    for r in rows:
        assert float(r["max_score"]) == MAX[r["question"]]
    assert report.rows == [
        {**r, "score": float(r["score"]), "max_score": float(r["max_score"])} for r in rows
    ]


def test_solution_gets_full_marks_and_release_gets_zero(
    class_run: tuple[GradeReport, Path, Path],
) -> None:
    report, _, _ = class_run
    for student in ("alice", "carol"):  # flat and nbgrader layouts
        assert report.scores(student) == {"test_add": 2.0, "test_square": 1.0, "explain": 0.0}
        assert report.statuses(student) == {
            "test_add": "ok",
            "test_square": "ok",  # its library warnings and fd-2 noise cost nothing
            "explain": "needs_manual_grading",
        }
    assert report.scores("bob") == {"test_add": 0.0, "test_square": 0.0, "explain": 0.0}
    assert report.statuses("bob") == {
        "test_add": "failed",
        "test_square": "failed",
        "explain": "no_response",
    }


def test_hidden_tests_count(class_run: tuple[GradeReport, Path, Path]) -> None:
    report, _, _ = class_run
    assert report.scores("mallory") == {"test_add": 0.0, "test_square": 1.0, "explain": 0.0}
    assert report.statuses("mallory")["test_add"] == "failed"


def test_locked_cells_and_points_come_from_the_instructor(
    class_run: tuple[GradeReport, Path, Path],
) -> None:
    report, _, out = class_run
    assert report.scores("ivan") == {"test_add": 0.0, "test_square": 0.0, "explain": 0.0}
    ivan = [r for r in read_csv(out / "grades.csv") if r["student_id"] == "ivan"]
    assert [float(r["max_score"]) for r in ivan] == [2.0, 1.0, 1.0]
    # a deleted test cell is put back and run
    assert report.scores("heidi") == {"test_add": 2.0, "test_square": 1.0, "explain": 0.0}


def test_ungradable_submissions_get_status_rows_and_others_are_graded(
    class_run: tuple[GradeReport, Path, Path],
) -> None:
    report, _, out = class_run
    expected = {
        "dave": ("missing_notebook", "my_lesson_copy.ipynb"),
        "frank": ("missing_notebook", "empty"),
        "erin": ("malformed_notebook", "not valid JSON"),
        "grace": ("malformed_notebook", "not a Jupyter notebook"),
        BAD_NAME: ("invalid_student_id", "student id"),
    }
    for student, (status, words) in expected.items():
        result = report.results[student]
        assert result.status == status and words in result.message, result
        assert report.scores(student) == {q: 0.0 for q in QUESTIONS}
        assert set(report.statuses(student).values()) == {status}
        page = (out / "feedback" / f"{record_key(student)}.html").read_text()
        assert words in page and status in page
    graded = sorted(s for s, r in report.results.items() if r.status == "graded")
    assert graded == ["alice", "bob", "carol", "heidi", "ivan", "mallory"]


def test_gradebook_agrees_with_grades_csv(class_run: tuple[GradeReport, Path, Path]) -> None:
    from nbgrader.api import Gradebook

    report, _, out = class_run
    with Gradebook(f"sqlite:///{out / 'gradebook.db'}", "rlcourse") as gb:
        for student in ("alice", "bob", "mallory", "erin", "dave"):
            grades = gb.find_submission_notebook(LESSON, LESSON, student).grades
            assert {g.name: g.score for g in grades} == report.scores(student)
        assert gb.find_submission_notebook(LESSON, LESSON, "alice").score == 3.0


def test_feedback_never_shows_hidden_tests(class_run: tuple[GradeReport, Path, Path]) -> None:
    report, _, out = class_run
    pages = {p.stem: p.read_text() for p in (out / "feedback").glob("*.html")}
    assert sorted(pages) == sorted(record_key(s) for s in STUDENTS)
    for student, page in pages.items():
        for marker in HIDDEN_MARKERS:
            assert marker not in page, (student, marker)
        assert "add(-5, 5)" not in page and "square(-4) ==" not in page, student
    # what failed is still said: the hidden test, or the visible line and the student's frame
    assert "a hidden test failed" in pages["mallory"]
    assert "(output hidden: it quotes a hidden test)" in pages["mallory"]
    assert "hidden tests (not shown)" in pages["alice"]
    assert "add(1, 2) should be 3" in pages["bob"] and "NotImplementedError" in pages["bob"]
    assert "Score: 0.0 / 2.0" in pages["bob"]


def test_grading_leaves_the_course_clean(
    class_run: tuple[GradeReport, Path, Path], course: Path
) -> None:
    _, _, out = class_run
    files = sorted(p.relative_to(course).as_posix() for p in course.rglob("*") if p.is_file())
    assert files == [f"lessons/{LESSON}/{LESSON}.ipynb", f"solutions/{LESSON}/{LESSON}.ipynb"]
    assert (out / "gradebook.db").is_file() and (out / "nbgrader_config.py").is_file()
    assert kernels_left() == []


def test_out_folder_works_with_stock_nbgrader(class_run: tuple[GradeReport, Path, Path]) -> None:
    from traitlets.config.loader import PyFileConfigLoader

    _, _, out = class_run
    config = PyFileConfigLoader("nbgrader_config.py", path=str(out)).load_config()
    assert config.CourseDirectory.root == str(out / "nbgrader")
    assert config.CourseDirectory.db_url == f"sqlite:///{out / 'gradebook.db'}"
    assert config.CourseDirectory.source_directory == "solutions"
    assert config.ExportPlugin.to != "grades.csv"  # `nbgrader export` must not replace ours
    # no path of this machine in it: a TA may copy the results folder anywhere
    text = (out / "nbgrader_config.py").read_text()
    assert str(Path(__file__).resolve().parents[1]) not in text and "/autograder/" not in text


def test_out_folder_copied_elsewhere_still_works(class_run: tuple[GradeReport, Path, Path], tmp_path: Path) -> None:
    from traitlets.config.loader import PyFileConfigLoader

    _, _, out = class_run
    copy = tmp_path / "elsewhere" / "results"
    shutil.copytree(out, copy)
    config = PyFileConfigLoader("nbgrader_config.py", path=str(copy)).load_config()
    assert config.CourseDirectory.root == str(copy / "nbgrader")
    assert config.CourseDirectory.db_url == f"sqlite:///{copy / 'gradebook.db'}"


def test_rerun_skips_unchanged_and_regrades_changed(
    class_run: tuple[GradeReport, Path, Path],
    course: Path,
    source_nb: dict[str, Any],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    _, subs0, out0 = class_run
    # work on copies: an OUT folder can be moved, and the shared run stays intact
    subs, out = tmp_path / "subs", tmp_path / "out"
    shutil.copytree(subs0, subs)
    shutil.copytree(out0, out)
    before = (out / "grades.csv").read_bytes()

    argv = ["grade", LESSON, str(subs), "--out", str(out), "--course-root", str(course)]
    assert main([*argv, "--no-progress"]) == 0
    assert "11 unchanged" in capsys.readouterr().out
    assert (out / "grades.csv").read_bytes() == before

    write_nb(subs / "bob" / f"{LESSON}.ipynb", source_nb)  # bob resubmits, now correct
    report = grade_lesson(LESSON, subs, out, course_root=course)
    assert sorted(report.skipped) == [s for s in STUDENTS if s != "bob"]
    assert report.scores("bob") == {"test_add": 2.0, "test_square": 1.0, "explain": 0.0}
    assert report.scores("alice") == {"test_add": 2.0, "test_square": 1.0, "explain": 0.0}
    assert not list(out.rglob(".*.tmp"))  # no half-written files left behind

    # a changed lesson source is refused for an existing OUT unless --force
    changed = tmp_path / "course"
    shutil.copytree(course, changed)
    src = changed / "solutions" / LESSON / f"{LESSON}.ipynb"
    src.write_text(src.read_text().replace("Implement `add`", "Now implement `add`"))
    with pytest.raises(UsageError, match="changed since"):
        grade_lesson(LESSON, subs, out, course_root=changed)


def test_cli_bad_input_exits_2(
    course: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "subs").mkdir()
    out = tmp_path / "out"
    code = main(
        [
            "grade",
            "99_nope",
            str(tmp_path / "subs"),
            "--out",
            str(out),
            "--course-root",
            str(course),
        ]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "available lessons: 00_demo" in err
    code = main(
        [
            "grade",
            LESSON,
            str(tmp_path / "nowhere"),
            "--out",
            str(out),
            "--course-root",
            str(course),
        ]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "submissions folder not found" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exit_info:  # argparse: --out is required
        main(["grade", LESSON, str(tmp_path / "subs")])
    assert exit_info.value.code == 2
    assert not out.exists()


@pytest.fixture(scope="module")
def limits_run(
    course: Path, source_nb: dict[str, Any], tmp_path_factory: pytest.TempPathFactory
) -> GradeReport:
    """Per-cell limit 8 s (import cells must fit in it on a loaded 2-core machine): one
    interruptible endless loop, one kernel that stops itself."""
    base = tmp_path_factory.mktemp("limits")
    subs = base / "submissions"
    # the per-cell timeout interrupts the loop; the rest of the notebook still runs
    looper = set_source(source_nb, "add", "def add(a, b):\n    while True:\n        pass")
    write_nb(subs / "looper" / f"{LESSON}.ipynb", looper)
    # a stopped kernel ignores the interrupt: nbclient gives up on the whole notebook
    frozen = set_source(source_nb, "add", "import os, signal\nos.kill(os.getpid(), signal.SIGSTOP)")
    write_nb(subs / "frozen" / f"{LESSON}.ipynb", frozen)
    return grade_lesson(LESSON, subs, base / "out", jobs=2, cell_timeout=8, course_root=course)


def test_cell_timeout_marks_the_question_and_grading_goes_on(limits_run: GradeReport) -> None:
    assert limits_run.results["looper"].status == "graded"
    assert "test_add" in limits_run.results["looper"].message
    assert limits_run.scores("looper") == {"test_add": 0.0, "test_square": 1.0, "explain": 0.0}
    assert limits_run.statuses("looper")["test_add"] == "timeout"


def test_a_cell_that_cannot_be_interrupted_is_a_timeout(limits_run: GradeReport) -> None:
    assert limits_run.results["frozen"].status == "timeout"
    assert "could not be stopped" in limits_run.results["frozen"].message
    assert limits_run.scores("frozen") == {q: 0.0 for q in QUESTIONS}
    assert set(limits_run.statuses("frozen").values()) == {"timeout"}
    assert kernels_left() == []


def test_student_timeout_kills_the_worker_and_its_kernel(
    course: Path, source_nb: dict[str, Any], tmp_path: Path
) -> None:
    # the cell limit is far away; the per-student limit stops the grading process tree
    spinner = set_source(source_nb, "add", "def add(a, b):\n    while True:\n        pass")
    write_nb(tmp_path / "subs" / "spinner" / f"{LESSON}.ipynb", spinner)
    report = grade_lesson(
        LESSON,
        tmp_path / "subs",
        tmp_path / "out",
        cell_timeout=600,
        student_timeout=6,
        course_root=course,
    )
    result = report.results["spinner"]
    assert result.status == "timeout" and "longer than 6 s" in result.message
    assert report.scores("spinner") == {q: 0.0 for q in QUESTIONS}
    assert kernels_left() == []
    assert (
        "could not be graded (timeout)"
        in (tmp_path / "out" / "feedback" / "spinner.html").read_text()
    )
