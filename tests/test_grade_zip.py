"""Submissions as a zip (an LMS download): safe extraction (autograder.archive) and grading."""

from __future__ import annotations

import csv
import stat
import zipfile
from pathlib import Path

import pytest

from autograder.archive import EXTRACT_DIR, extract_submissions, find_student_folders
from autograder.course import UsageError
from rlcourse.cli import build_parser, main

REPO = Path(__file__).resolve().parents[1]
L1 = "01_value_iteration"
SOLUTION = REPO / "solutions" / L1 / f"{L1}.ipynb"
RELEASE = REPO / "lessons" / L1 / f"{L1}.ipynb"


def make_zip(path: Path, entries: dict[str, bytes | str]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return path


def test_grades_an_lms_zip_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    top = "Lesson 01 - all submissions"  # the download's own folder, with a space in its name
    archive = make_zip(tmp_path / "download.zip", {
        f"{top}/alice/{L1}.ipynb": SOLUTION.read_bytes(),
        f"{top}/bob/{L1}.ipynb": RELEASE.read_bytes(),
        f"__MACOSX/{top}/alice/._{L1}.ipynb": b"\x00\x05\x16\x07",
    })
    out = tmp_path / "out"
    args = ["grade", L1, str(archive), "--out", str(out), "--jobs", "2", "--no-progress"]
    assert main(args) == 0
    stdout = capsys.readouterr().out
    assert "2 students, 2 graded" in stdout
    with (out / "grades.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r["student_id"] for r in rows} == {"alice", "bob"}
    auto = [r for r in rows if not r["question"].startswith("q_")]
    assert all(r["score"] == r["max_score"] and r["status"] == "ok" for r in auto if r["student_id"] == "alice")
    assert all(r["score"] == "0" for r in auto if r["student_id"] == "bob")
    assert (out / "feedback" / "alice.html").is_file()
    assert (out / EXTRACT_DIR / top / "alice" / f"{L1}.ipynb").is_file()
    # the same download again: extracted afresh, nobody regraded
    assert main(args) == 0
    assert "2 unchanged since the last run" in capsys.readouterr().out


def test_zip_slip_is_refused_before_anything_is_written(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    archive = make_zip(tmp_path / "evil.zip", {
        f"alice/{L1}.ipynb": SOLUTION.read_bytes(),
        f"../../escaped/{L1}.ipynb": "{}",
    })
    out = tmp_path / "deep" / "out"
    assert main(["grade", L1, str(archive), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unsafe entry '../../escaped/" in err and err.count("\n") == 0
    assert not (tmp_path / "escaped").exists() and not out.exists()  # refused before OUT is created


@pytest.mark.parametrize("name", ["/etc/rlcourse-pwned", "alice/../../x.ipynb", "C:/x.ipynb", "a\\..\\..\\x"])
def test_unsafe_entries_are_refused(tmp_path: Path, name: str) -> None:
    archive = make_zip(tmp_path / "a.zip", {name: "x"})
    with pytest.raises(UsageError, match="unsafe entry"):
        extract_submissions(archive, tmp_path / "out", L1)
    assert not (tmp_path / "out" / EXTRACT_DIR).exists()


def test_symlinks_and_size_and_count_caps(tmp_path: Path) -> None:
    link = zipfile.ZipInfo("alice/link")
    link.external_attr = (stat.S_IFLNK | 0o777) << 16
    with zipfile.ZipFile(tmp_path / "link.zip", "w") as zf:
        zf.writestr(link, "/etc/passwd")
    with pytest.raises(UsageError, match="symbolic link"):
        extract_submissions(tmp_path / "link.zip", tmp_path / "out", L1)
    bomb = make_zip(tmp_path / "bomb.zip", {"alice/big.bin": b"\0" * (1 << 20)})  # compresses to ~1 KB
    with pytest.raises(UsageError, match="MiB uncompressed, the limit"):
        extract_submissions(bomb, tmp_path / "out", L1, max_bytes=1 << 19)
    many = make_zip(tmp_path / "many.zip", {f"s{i}/{L1}.ipynb": "{}" for i in range(20)})
    with pytest.raises(UsageError, match="20 entries, more than the limit of 10"):
        extract_submissions(many, tmp_path / "out", L1, max_files=10)
    (tmp_path / "not.zip").write_text("not a zip")
    assert main(["grade", L1, str(tmp_path / "not.zip"), "--out", str(tmp_path / "o2")]) == 2


def test_layouts_inside_the_zip(tmp_path: Path) -> None:
    nb = RELEASE.read_bytes()
    # nbgrader's course layout under a top-level folder: submitted/<student>/<lesson>/<lesson>.ipynb
    archive = make_zip(tmp_path / "nbgrader.zip", {
        f"course/submitted/carol/{L1}/{L1}.ipynb": nb,
        f"course/submitted/dan/{L1}/{L1}.ipynb": nb,
        "course/gradebook.db": b"",
    })
    assert extract_submissions(archive, tmp_path / "o1", L1) == tmp_path / "o1" / EXTRACT_DIR / "course" / "submitted"
    # a flat zip of student folders; a single student is not mistaken for a wrapper folder
    assert extract_submissions(make_zip(tmp_path / "flat.zip", {f"erin/{L1}.ipynb": nb}), tmp_path / "o2", L1) \
        == tmp_path / "o2" / EXTRACT_DIR
    single = tmp_path / "single"
    (single / "wrap" / "frank" / L1).mkdir(parents=True)
    (single / "wrap" / "frank" / L1 / f"{L1}.ipynb").write_bytes(nb)
    assert find_student_folders(single, L1) == single / "wrap"


def test_grade_options() -> None:
    import os

    args = build_parser().parse_args(["grade", L1, "subs", "--out", "o"])
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert args.sandbox == "auto" and args.jobs == cores
    assert build_parser().parse_args(["grade", L1, "s", "--out", "o", "--sandbox", "none"]).sandbox == "none"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["grade", L1, "s", "--out", "o", "--sandbox", "docker"])
