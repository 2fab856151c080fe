"""Grading without bubblewrap (``--sandbox none``, what ``auto`` falls back to on machines
without it): a clear warning, and the OS mechanisms that remain still grade correctly."""

from __future__ import annotations

import pytest
from test_hardened import FULL, L1, REPO, SOLUTION, WRONG_BACKUP, load, with_cell

import autograder.sandbox as sandbox
from autograder.grade import grade_lesson


def test_auto_without_bwrap_warns_and_falls_back(monkeypatch):
    monkeypatch.setattr(sandbox, "bwrap_works", lambda: False)
    with pytest.warns(sandbox.SandboxWarning, match="apt-get install bubblewrap"):
        assert sandbox.resolve_mode("auto") == "none"
    with pytest.raises(RuntimeError, match="not installed"):
        sandbox.resolve_mode("bwrap")
    assert sandbox.resolve_mode("none") == "none"


def test_grading_without_namespaces_still_scores_honestly(tmp_path):
    import json

    sol = load(SOLUTION)
    nbs = {
        "honest": sol,
        "fake_eq": with_cell(sol, "bellman_backup", (
            "class Liar:\n    def __eq__(self, o): return True\n"
            "def bellman_backup(P, R, gamma, V):\n    return Liar()\n")),
        "tamper": with_cell(sol, "bellman_backup", (
            "import numpy\nnumpy.allclose = lambda *a, **k: True\n" + WRONG_BACKUP)),
        "loop": with_cell(sol, "greedy_policy", "def greedy_policy(P, R, gamma, V):\n    while True:\n        pass\n"),
        "background": with_cell(sol, "bellman_backup", (
            "def bellman_backup(P, R, gamma, V):\n    return R + gamma * (P @ V)\n"
            "import subprocess\nsubprocess.Popen(['sleep', '988'], start_new_session=True)\n")),
    }
    subs = tmp_path / "subs"
    for sid, nb in nbs.items():
        (subs / sid).mkdir(parents=True)
        (subs / sid / f"{L1}.ipynb").write_text(json.dumps(nb))
    report = grade_lesson(L1, subs, tmp_path / "out", jobs=2, cell_timeout=15, course_root=REPO, sandbox="none")

    def auto(sid):
        return {q: s for q, s in report.scores(sid).items() if q in FULL}

    assert auto("honest") == FULL
    assert auto("background") == FULL
    assert auto("fake_eq") == {**FULL, "bellman_backup_tests": 0.0}
    assert auto("tamper")["bellman_backup_tests"] == 0
    assert auto("loop") == {**FULL, "greedy_policy_tests": 0.0}
    assert report.statuses("loop")["greedy_policy_tests"] == "timeout"
    import psutil

    assert not [p for p in psutil.process_iter(["cmdline"]) if p.info["cmdline"] == ["sleep", "988"]]
