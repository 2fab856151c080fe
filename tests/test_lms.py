"""Submissions as learning-management systems hand them out (autograder.intake), built here
as Canvas, Moodle and Gradescope name their downloads."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from autograder.grade import grade_lesson
from autograder.intake import find_submissions
from rlcourse.cli import main

REPO = Path(__file__).resolve().parents[1]
L1 = "01_value_iteration"
SOLUTION = REPO / "solutions" / L1 / f"{L1}.ipynb"
RELEASE = REPO / "lessons" / L1 / f"{L1}.ipynb"


def test_canvas_flat_files_are_grouped_by_student(tmp_path: Path) -> None:
    (tmp_path / f"doejane_12345_678901_{L1}.ipynb").write_bytes(SOLUTION.read_bytes())
    (tmp_path / "doejane_12345_678901_results.csv").write_text("a,b\n")
    (tmp_path / f"smithjohn_LATE_23456_789012_{L1}-1.ipynb").write_bytes(RELEASE.read_bytes())  # uploaded again
    (tmp_path / "leeann_34567_890123_notes.txt").write_text("no notebook")
    (tmp_path / "readme.txt").write_text("not a submission")
    found, ignored = find_submissions(tmp_path, L1)
    by_id = {s.student_id: s for s in found}
    assert sorted(by_id) == ["doejane_12345", "leeann_34567", "smithjohn_23456"]
    assert by_id["doejane_12345"].lms_id == "12345" and by_id["doejane_12345"].problem is None
    assert list(by_id["doejane_12345"].files) == ["results.csv"]
    assert by_id["smithjohn_23456"].problem is None
    assert by_id["leeann_34567"].problem is not None and by_id["leeann_34567"].problem[0] == "missing_notebook"
    assert ignored == ["readme.txt"]


def test_moodle_folders_name_the_student_and_participant(tmp_path: Path) -> None:
    folder = tmp_path / "Jane Doë_1234_assignsubmission_file_"
    folder.mkdir()
    (folder / f"{L1}.ipynb").write_bytes(SOLUTION.read_bytes())
    found, ignored = find_submissions(tmp_path, L1)
    assert [(s.student_id, s.lms_id, s.problem) for s in found] == [("Jane_Doe_1234", "1234", None)]
    assert ignored == []


def test_gradescope_export_maps_submissions_to_submitters(tmp_path: Path) -> None:
    for n in ("111", "222"):
        (tmp_path / f"submission_{n}").mkdir()
        (tmp_path / f"submission_{n}" / f"{L1}.ipynb").write_bytes(SOLUTION.read_bytes())
    (tmp_path / "submission_metadata.yml").write_text(
        "submission_111:\n  :submitters:\n  - :name: Jane Doe\n    :sid: '4711'\n    :email: jane@uni.edu\n"
        "  - :name: Max Partner\n    :email: max@uni.edu\n"
        "submission_222:\n  :submitters:\n  - :name: Ann Lee\n    :email: ann@uni.edu\n", encoding="utf-8")
    found, ignored = find_submissions(tmp_path, L1)
    assert sorted((s.student_id, s.lms_id) for s in found) == [
        ("4711", "4711"), ("ann@uni.edu", "ann@uni.edu"), ("max@uni.edu", "max@uni.edu")]
    assert all(s.problem is None for s in found) and ignored == []


def test_a_canvas_download_is_graded_with_its_ids(tmp_path: Path) -> None:
    subs = tmp_path / "download"
    subs.mkdir()
    (subs / f"doejane_12345_678901_{L1}.ipynb").write_bytes(SOLUTION.read_bytes())
    (subs / f"smithjohn_23456_789012_{L1}.ipynb").write_bytes(RELEASE.read_bytes())
    report = grade_lesson(L1, subs, tmp_path / "out", jobs=2, cell_timeout=30, course_root=REPO)
    assert report.scores("doejane_12345")["value_iteration_tests"] == 3.0
    assert report.scores("smithjohn_23456")["value_iteration_tests"] == 0.0
    with (tmp_path / "out" / "totals.csv").open(newline="") as fh:
        totals = {r["student_id"]: r for r in csv.DictReader(fh)}
    assert totals["doejane_12345"]["lms_id"] == "12345" and totals["doejane_12345"]["autograded"] == "11"


def test_a_download_with_no_submission_exits_non_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    subs = tmp_path / "download"
    subs.mkdir()
    (subs / "grades.xlsx").write_text("x")
    (subs / "index.html").write_text("x")
    code = main(["grade", L1, str(subs), "--out", str(tmp_path / "out"), "--course-root", str(REPO), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "no submissions in" in err and "grades.xlsx" in err and "Canvas, Moodle or Gradescope" in err
    assert err.strip().count("\n") == 0
