"""``rlcourse check``: a student's local run of the visible checks, as the grader runs them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from autograder.check import _edited_locked_cells
from autograder.report import question_titles
from rlcourse.cli import main

REPO = Path(__file__).resolve().parents[1]
L1 = "01_value_iteration"
SOLUTION = REPO / "solutions" / L1 / f"{L1}.ipynb"
RELEASE = REPO / "lessons" / L1 / f"{L1}.ipynb"
TESTS = ["bellman_backup_tests", "greedy_policy_tests", "policy_evaluation_tests", "value_iteration_tests",
         "policy_iteration_tests"]


TITLES = question_titles(json.loads(RELEASE.read_text(encoding="utf-8")))


def question_lines(out: str) -> dict[str, str]:
    """grade id → its summary line (``  <verdict>  <points> pt  <title>``)."""
    by_title = {title: gid for gid, title in TITLES.items()}
    lines = {}
    for line in out.splitlines():
        if line.startswith("  ") and not line.startswith("    ") and " pt  " in line:
            title = line.split(" pt  ", 1)[1]
            lines[by_title[title]] = line
    return lines


def test_solution_passes_every_visible_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a copy outside lessons/: checked against the released lesson found in the repository
    notebook = tmp_path / "work" / f"{L1}.ipynb"
    notebook.parent.mkdir()
    shutil.copyfile(SOLUTION, notebook)
    assert main(["check", str(notebook)]) == 0
    out = capsys.readouterr().out
    lines = question_lines(out)
    for gid, points in zip(TESTS, [2, 1, 3, 3, 2], strict=True):
        assert lines[gid].split()[:3] == ["passed", str(points), "pt"]
    assert "✔ bellman_backup" in out and "FAILED" not in out
    assert "visible checks passed: 5 of 5 (11 of 11 points)" in out
    assert lines["q_convergence_answer"].split()[:2] == ["by", "hand"] and "answered; graded by the instructor" in out


def test_released_notebook_fails_every_check_with_not_implemented(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(RELEASE)]) == 0  # it ran: exit 0 even though every check fails
    out = capsys.readouterr().out
    lines = question_lines(out)
    assert [g for g in TESTS if lines[g].split()[0] == "FAILED"] == TESTS
    for name in ("bellman_backup", "greedy_policy", "policy_evaluation", "value_iteration", "policy_iteration"):
        assert f"{name} is not implemented yet" in out
    assert "visible checks passed: 0 of 5 (0 of 11 points)" in out
    assert "not answered yet" in out
    assert "locked cells were edited" not in out  # the release's checksums match


def test_edited_test_cells_are_detected_by_checksum() -> None:
    nb = json.loads(RELEASE.read_text(encoding="utf-8"))
    assert _edited_locked_cells(nb) == []
    for cell in nb["cells"]:
        if cell["metadata"].get("nbgrader", {}).get("grade_id") == "greedy_policy_tests":
            cell["source"] = "pass"
    assert _edited_locked_cells(nb) == ["greedy_policy_tests"]


def test_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cases = {
        "missing.ipynb": (None, "not found"),
        "notes.txt": ("hello", "not a notebook"),
        f"{L1}.ipynb": ('{"answer": 42}', "not a Jupyter notebook"),
        "99_unknown.ipynb": (RELEASE.read_text(encoding="utf-8"), "unknown lesson '99_unknown'"),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / name
        if content is not None:
            path.write_text(content, encoding="utf-8")
        assert main(["check", str(path)]) == 2, name
        err = capsys.readouterr().err.strip()
        assert message in err and err.count("\n") == 0 and "Traceback" not in err, err
