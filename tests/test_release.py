"""`rlcourse release`: nbgrader generate_assignment, deterministic, into lessons/ only."""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from autograder.course import UsageError
from autograder.release import check_lessons, release_lessons
from rlcourse.cli import main

FIXTURE_COURSE = Path(__file__).parent / "fixtures" / "course"
LESSON = "00_demo"


@pytest.fixture
def course(tmp_path: Path) -> Path:
    """A private copy of the fixture course (releases write into <course>/lessons/)."""
    root = tmp_path / "course"
    shutil.copytree(FIXTURE_COURSE, root)
    return root


def released_notebook(course: Path) -> nbformat.NotebookNode:
    return nbformat.read(course / "lessons" / LESSON / f"{LESSON}.ipynb", as_version=4)


def cells_by_id(nb: dict) -> dict[str, dict]:
    return {c["id"]: c for c in nb["cells"]}


def test_release_stubs_solutions_and_removes_hidden_tests(course: Path) -> None:
    report = release_lessons(course)
    assert report.written == [LESSON] and not report.errors

    nb = released_notebook(course)
    text = json.dumps(nb)
    assert "BEGIN SOLUTION" not in text and "return a + b" not in text
    assert "HIDDEN" not in text  # neither the delimiters nor the canary comments
    assert "A negative times a negative" not in text  # the manual answer's solution
    cells = cells_by_id(nb)
    assert cells["add"]["source"].endswith("# YOUR CODE HERE\n    raise NotImplementedError()")
    assert cells["explain"]["source"] == "YOUR ANSWER HERE"
    # visible tests stay, locked and checksummed so autograde can restore them
    test_add = cells["test_add"]
    assert 'assert add(1, 2) == 3, "add(1, 2) should be 3"' in test_add["source"]
    assert test_add["metadata"]["nbgrader"]["locked"] is True
    assert test_add["metadata"]["nbgrader"]["points"] == 2
    assert len(test_add["metadata"]["nbgrader"]["checksum"]) == 32
    assert all(c.get("outputs", []) == [] for c in nb["cells"])

    # only the released notebook lands in the course: no gradebook, no nbgrader folders
    files = sorted(p.relative_to(course).as_posix() for p in course.rglob("*") if p.is_file())
    assert files == [f"lessons/{LESSON}/{LESSON}.ipynb", f"solutions/{LESSON}/{LESSON}.ipynb"]


def test_release_is_deterministic_and_check_agrees(course: Path, tmp_path: Path) -> None:
    release_lessons(course)
    first = (course / "lessons" / LESSON / f"{LESSON}.ipynb").read_bytes()

    other = tmp_path / "other"
    shutil.copytree(FIXTURE_COURSE, other)
    release_lessons(other, LESSON)
    assert (other / "lessons" / LESSON / f"{LESSON}.ipynb").read_bytes() == first

    again = release_lessons(course)
    assert again.written == [] and again.unchanged == [LESSON]
    assert check_lessons(course) == []


def test_check_lists_out_of_date_lessons_and_writes_nothing(
    course: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    release_lessons(course)
    target = course / "lessons" / LESSON / f"{LESSON}.ipynb"
    target.write_text(target.read_text().replace("YOUR ANSWER HERE", "edited by hand"))
    stale = target.read_bytes()

    assert check_lessons(course) == [LESSON]
    assert main(["release", "--check", "--course-root", str(course)]) == 1
    assert LESSON in capsys.readouterr().out
    assert target.read_bytes() == stale

    assert main(["release", "--course-root", str(course)]) == 0
    assert check_lessons(course) == []
    assert main(["release", "--check", "--course-root", str(course)]) == 0


def test_cells_without_ids_still_release_deterministically(course: Path, tmp_path: Path) -> None:
    # nbformat invents random ids for 4.5 cells lacking one; the release must not.
    source = course / "solutions" / LESSON / f"{LESSON}.ipynb"
    nb = json.loads(source.read_text())
    for cell in nb["cells"]:
        del cell["id"]
    source.write_text(json.dumps(nb, indent=1))
    original = source.read_bytes()
    other = tmp_path / "other"
    shutil.copytree(course, other)

    release_lessons(course)
    release_lessons(other)
    out = course / "lessons" / LESSON / f"{LESSON}.ipynb"
    assert out.read_bytes() == (other / "lessons" / LESSON / f"{LESSON}.ipynb").read_bytes()
    ids = [c["id"] for c in json.loads(out.read_text())["cells"]]
    assert ids[:4] == ["cell-0", "cell-1", "add", "test_add"]
    assert source.read_bytes() == original  # the instructor's file is not rewritten


def test_unknown_lesson_is_a_one_line_usage_error(
    course: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(UsageError, match="available lessons: 00_demo"):
        release_lessons(course, "99_nope")
    assert main(["release", "99_nope", "--course-root", str(course)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "99_nope" in err and "00_demo" in err
    assert not (course / "lessons").exists()


def test_console_script_exit_code_without_traceback(course: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "rlcourse.cli", "release", "99_nope", "--course-root", str(course)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "rlcourse release: error: unknown lesson '99_nope'; available lessons: 00_demo"
    ]


def test_source_refused_by_nbgrader_names_the_cell(
    course: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # A second lesson whose hidden tests sit in an ordinary (non-grade) cell.
    bad = course / "solutions" / "01_broken"
    bad.mkdir()
    nb = json.loads((course / "solutions" / LESSON / f"{LESSON}.ipynb").read_text())
    del nb["cells"][3]["metadata"]["nbgrader"]  # test_add loses its grade-cell metadata
    (bad / "01_broken.ipynb").write_text(json.dumps(nb, indent=1))

    report = release_lessons(course)
    assert report.written == [LESSON]  # the good lesson is still released
    assert list(report.errors) == ["01_broken"]
    message = report.errors["01_broken"]
    assert "Hidden test region detected in a non-grade cell" in message
    assert "cell 3" in message and "test_add" in message
    assert not (course / "lessons" / "01_broken").exists()

    assert main(["release", "01_broken", "--course-root", str(course)]) == 1
    err = capsys.readouterr().err
    assert "01_broken" in err and "Traceback" not in err


def test_help_texts(capsys: pytest.CaptureFixture[str]) -> None:
    for argv, words in [
        (["--help"], ["release", "grade"]),
        (["release", "--help"], ["--check", "LESSON", "lessons/"]),
        (["grade", "--help"], ["SUBMISSIONS", "--out", "--jobs", "grades.csv", "--timeout"]),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        assert exit_info.value.code == 0
        out = capsys.readouterr().out
        for word in words:
            assert word in out, (argv, word)


def test_every_subcommand_has_working_help(capsys: pytest.CaptureFixture[str]) -> None:
    # argparse %-formats every argument's help: a bare "95%" in one breaks that command's --help
    # (test_help_texts covers the list of commands, whose one-line helps are formatted too)
    from rlcourse.cli import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    assert {"train", "evaluate", "compare", "sweep", "grade"} <= set(commands)
    for name in commands:
        with pytest.raises(SystemExit) as exit_info:
            main([name, "--help"])
        assert exit_info.value.code == 0, name
        assert name in capsys.readouterr().out
