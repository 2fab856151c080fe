"""Reading submissions (autograder.intake): no link followed, every failure a status."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from autograder import intake
from autograder.intake import Refused, find_submissions, parse_notebook, read_regular, read_submission, snapshot

REPO = Path(__file__).resolve().parents[1]
L1 = "01_value_iteration"
SOLUTION = REPO / "solutions" / L1 / f"{L1}.ipynb"


def test_read_regular_refuses_links_and_special_files(tmp_path: Path) -> None:
    target = tmp_path / "secret"
    target.write_text("solutions")
    (tmp_path / "link").symlink_to(target)
    with pytest.raises(Refused) as info:
        read_regular(tmp_path / "link", 1 << 20, "the notebook")
    assert info.value.status == "link_refused"
    os.mkfifo(tmp_path / "fifo")  # opened without blocking, then refused
    with pytest.raises(Refused) as info:
        read_regular(tmp_path / "fifo", 1 << 20, "the notebook")
    assert info.value.status == "unsupported_file"
    (tmp_path / "big").write_bytes(b"x" * 2048)
    with pytest.raises(Refused) as info:
        read_regular(tmp_path / "big", 1024, "the notebook")
    assert info.value.status == "too_large"
    assert read_regular(target, 1 << 20, "x") == b"solutions"


def test_a_link_anywhere_in_the_folder_refuses_it(tmp_path: Path) -> None:
    student = tmp_path / "alice"
    (student / "data" / "deep").mkdir(parents=True)
    (student / f"{L1}.ipynb").write_bytes(SOLUTION.read_bytes())
    (student / "data" / "deep" / "x.csv").symlink_to("/etc/passwd")
    sub = read_submission(student, L1)
    assert sub.problem is not None and sub.problem[0] == "link_refused"
    assert "data/deep/x.csv" in sub.problem[1]
    (student / "data" / "deep" / "x.csv").unlink()
    (student / ".git").mkdir()  # hidden entries are neither read nor copied
    (student / ".git" / "HEAD").symlink_to("/etc/passwd")
    assert read_submission(student, L1).problem is None


def test_outputs_are_stripped_and_the_snapshot_holds_only_regular_files(tmp_path: Path) -> None:
    nb = json.loads(SOLUTION.read_text(encoding="utf-8"))
    code = next(c for c in nb["cells"] if c["cell_type"] == "code")
    code["outputs"] = [{"output_type": "stream", "name": "stdout", "text": "x" * (5 << 20)}]
    code["execution_count"] = 7
    student = tmp_path / "subs" / "bob"
    (student / "runs").mkdir(parents=True)
    (student / f"{L1}.ipynb").write_text(json.dumps(nb), encoding="utf-8")
    (student / "runs" / "metrics.csv").write_text("step,return\n")
    sub = read_submission(student, L1)
    assert sub.problem is None
    assert len(sub.stripped) < 1 << 20
    dest = tmp_path / "snap"
    snapshot(sub, dest, L1)
    assert sorted(p.relative_to(dest).as_posix() for p in dest.rglob("*") if p.is_file()) == [
        f"{L1}.ipynb", "runs/metrics.csv"]
    graded = json.loads((dest / f"{L1}.ipynb").read_text(encoding="utf-8"))
    assert all(c.get("outputs", []) == [] for c in graded["cells"])


def test_the_folder_beside_the_notebook_is_capped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(intake, "MAX_FOLDER_FILES", 3)
    student = tmp_path / "carol"
    student.mkdir()
    (student / f"{L1}.ipynb").write_bytes(SOLUTION.read_bytes())
    for i in range(4):
        (student / f"f{i}.txt").write_text("x")
    sub = read_submission(student, L1)
    assert sub.problem is not None and sub.problem[0] == "too_large"


@pytest.mark.parametrize("data, words", [
    (b"[" * 100_000, "nested"),
    (b'{"nbformat": 4, "cells": [], "x": ' + b"7" * 5000 + b"}", "digits"),
    (b'{"nbformat": 4, "cells": [], "nbformat_minor": 5, "cells": []}', "twice"),
    (b"\xff\xfe{}", "UTF-8"),
    (b'{"nbformat": 4, "cells": [], "metadata": {}, "nbformat_minor": 5, "x": "\\ud800"}', "surrogate"),
    (b'{"nbformat": 3, "cells": []}', "nbformat 3"),
    (b"[1, 2]", "not a Jupyter notebook"),
])
def test_parse_notebook_names_the_problem(data: bytes, words: str) -> None:
    with pytest.raises(Refused) as info:
        parse_notebook(data)
    assert info.value.status == "malformed_notebook"
    assert words in info.value.message, info.value.message


def test_duplicate_grade_ids_are_malformed() -> None:
    nb = json.loads(SOLUTION.read_text(encoding="utf-8"))
    cell = next(c for c in nb["cells"] if c["metadata"].get("nbgrader", {}).get("grade_id"))
    nb["cells"].append(dict(cell, id="copy"))
    with pytest.raises(Refused, match="two cells with grade_id"):
        parse_notebook(json.dumps(nb).encode())


def test_a_link_in_place_of_a_student_folder_gets_a_row(tmp_path: Path) -> None:
    (tmp_path / "real").mkdir()
    (tmp_path / "real" / f"{L1}.ipynb").write_bytes(SOLUTION.read_bytes())
    (tmp_path / "fake").symlink_to(tmp_path / "real")
    (tmp_path / "notes.txt").write_text("x")
    found, ignored = find_submissions(tmp_path, L1)
    by_id = {s.student_id: s for s in found}
    assert by_id["fake"].problem is not None and by_id["fake"].problem[0] == "link_refused"
    assert by_id["real"].problem is None
    assert ignored == ["notes.txt"]
