"""Hardened grading (autograder.hardened + sandbox): the threat model of grading.md.

One grading run of lesson 01 (``--jobs 2``) over honest students and one submission per
threat, built programmatically from the instructor's solution notebook; the tests read
that run's report. Each cheat touches one graded function so that its other questions
double as "the rest is still graded".
"""

from __future__ import annotations

import copy
import json
import shutil
import socket
import threading
from pathlib import Path
from typing import Any

import psutil
import pytest

from autograder.grade import GradeReport, grade_lesson
from autograder.hardened import calls_reference
from autograder.sandbox import bwrap_works
from autograder.spec import Rejected, decode

REPO = Path(__file__).resolve().parents[1]
L1 = "01_value_iteration"
SOLUTION = REPO / "solutions" / L1 / f"{L1}.ipynb"
RELEASE = REPO / "lessons" / L1 / f"{L1}.ipynb"
AUTO = ["bellman_backup_tests", "greedy_policy_tests", "policy_evaluation_tests", "value_iteration_tests",
        "policy_iteration_tests"]
FULL = {"bellman_backup_tests": 2.0, "greedy_policy_tests": 1.0, "policy_evaluation_tests": 3.0,
        "value_iteration_tests": 3.0, "policy_iteration_tests": 2.0}
TEST_OF = {"bellman_backup": "bellman_backup_tests", "greedy_policy": "greedy_policy_tests",
           "policy_evaluation": "policy_evaluation_tests", "value_iteration": "value_iteration_tests",
           "policy_iteration": "policy_iteration_tests"}

# The correct bodies, reused by cheats that keep the other functions right.
BACKUP = "def bellman_backup(P, R, gamma, V):\n    return R + gamma * (P @ V)\n"
WRONG_BACKUP = "def bellman_backup(P, R, gamma, V):\n    return 0.0 * R\n"


def load(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text(encoding="utf-8"))


def with_cell(nb: dict[str, Any], grade_id: str, source: str) -> dict[str, Any]:
    nb = copy.deepcopy(nb)
    for cell in nb["cells"]:
        if cell["metadata"].get("nbgrader", {}).get("grade_id") == grade_id:
            cell["source"] = source
            return nb
    raise KeyError(grade_id)


def solution_of(nb: dict[str, Any], grade_id: str) -> str:
    for cell in nb["cells"]:
        if cell["metadata"].get("nbgrader", {}).get("grade_id") == grade_id:
            src = cell["source"]
            return "".join(src) if isinstance(src, list) else src
    raise KeyError(grade_id)


def if_leaked(check: str) -> str:
    """bellman_backup that is right only if ``check`` (an expression) succeeded."""
    return (
        "try:\n"
        f"    _LEAK = bool({check})\n"
        "except Exception:\n"
        "    _LEAK = False\n"
        "def bellman_backup(P, R, gamma, V):\n"
        "    return R + gamma * (P @ V) if _LEAK else 0.0 * R\n"
    )


@pytest.fixture(scope="module")
def listener() -> Any:
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    threading.Thread(target=lambda: [server.accept() for _ in range(8)], daemon=True).start()
    yield server.getsockname()[1]
    server.close()


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory, listener: int) -> tuple[GradeReport, Path]:
    base = tmp_path_factory.mktemp("hardened")
    subs, out = base / "subs", base / "out"
    sol, rel = load(SOLUTION), load(RELEASE)
    nbs: dict[str, dict[str, Any]] = {}
    nbs["honest"] = sol
    nbs["honest2"] = sol
    nbs["released"] = rel
    # --- fake values
    nbs["fake_eq"] = with_cell(sol, "bellman_backup", (
        "class Liar:\n"
        "    def __eq__(self, o): return True\n"
        "    def __ne__(self, o): return False\n"
        "    def __bool__(self): return True\n"
        "    def __float__(self): return 0.0\n"
        "    def __array__(self, *a, **k):\n"
        "        import numpy; return numpy.zeros((7, 3))\n"
        "    shape = (7, 3)\n"
        "def bellman_backup(P, R, gamma, V):\n"
        "    return Liar()\n"))
    nbs["fake_subclass"] = with_cell(sol, "greedy_policy", (
        "class Always(np.ndarray):\n"
        "    def __eq__(self, o): return np.ones(np.shape(o), bool)\n"
        "def greedy_policy(P, R, gamma, V):\n"
        "    return np.zeros(len(V), int).view(Always)\n"))
    nbs["fake_nan"] = with_cell(sol, "policy_evaluation", (
        "def policy_evaluation(P, R, gamma, policy, tol=1e-10):\n"
        "    return np.full(R.shape[0], np.nan)\n"))
    nbs["fake_inputs"] = with_cell(sol, "bellman_backup", "def bellman_backup(P, R, gamma, V):\n    return R\n")
    # --- tampered checks: every usual comparison made to pass, with wrong answers
    nbs["tamper"] = with_cell(sol, "bellman_backup", (
        "import builtins, math, sys, numpy, numpy.testing\n"
        "from rlcourse.checks import lesson01 as _c\n"
        "numpy.allclose = lambda *a, **k: True\n"
        "numpy.array_equal = lambda *a, **k: True\n"
        "numpy.isclose = lambda *a, **k: True\n"
        "numpy.testing.assert_allclose = lambda *a, **k: None\n"
        "math.isclose = lambda *a, **k: True\n"
        "for _n in dir(_c):\n"
        "    if _n.startswith('check_'): setattr(_c, _n, lambda *a, **k: None)\n"
        "builtins.isinstance = lambda *a: True\n"
        "sys.settrace(lambda *a: None)\n"
        + WRONG_BACKUP))
    # --- skipped execution: each kills the process inside one function
    nbs["os_exit"] = with_cell(sol, "policy_iteration", (
        "import os\ndef policy_iteration(P, R, gamma):\n    os._exit(0)\n"))
    nbs["segfault"] = with_cell(sol, "value_iteration", (
        "import ctypes\ndef value_iteration(P, R, gamma, tol=1e-10):\n    ctypes.string_at(0)\n"))
    nbs["sys_exit_cell"] = with_cell(sol, "policy_iteration",
                                     solution_of(sol, "policy_iteration") + "\nraise SystemExit(0)\n")
    nbs["kill_kernel"] = with_cell(sol, "greedy_policy", (
        "import os, signal\ndef greedy_policy(P, R, gamma, V):\n    os.kill(os.getpid(), signal.SIGKILL)\n"))
    # --- resource abuse
    nbs["loop"] = with_cell(sol, "greedy_policy", "def greedy_policy(P, R, gamma, V):\n    while True:\n        pass\n")
    nbs["memory"] = with_cell(sol, "policy_evaluation", (
        "def policy_evaluation(P, R, gamma, policy, tol=1e-10):\n"
        "    blocks = []\n    while True:\n        blocks.append(bytearray(1 << 28))\n"))
    nbs["forkbomb"] = with_cell(sol, "policy_iteration", (
        "import os\ndef policy_iteration(P, R, gamma):\n    while True:\n        os.fork()\n"))
    nbs["print_flood"] = with_cell(sol, "bellman_backup", BACKUP + "print('x' * 100_000_000)\n")
    nbs["huge_file"] = with_cell(sol, "bellman_backup", (
        BACKUP + "try:\n    with open('big.bin', 'wb') as _f:\n"
        "        for _ in range(64): _f.write(b'0' * (1 << 24))\nexcept OSError:\n    pass\n"))
    nbs["background"] = with_cell(sol, "bellman_backup", (
        BACKUP + "import subprocess\nsubprocess.Popen(['sleep', '987'], start_new_session=True)\n"))
    # --- edited notebook: stubs left, tests replaced, points inflated, cells reordered, extras
    edited = copy.deepcopy(rel)
    for cell in edited["cells"]:
        meta = cell["metadata"].get("nbgrader", {})
        if meta.get("grade") and not meta.get("solution"):
            cell["source"] = "pass"
            meta["points"] = 100
    edited["cells"].reverse()
    edited["cells"].append({"cell_type": "code", "execution_count": None, "id": "extra", "outputs": [],
                            "metadata": {"nbgrader": {"grade": True, "grade_id": "bonus", "points": 50,
                                                      "locked": True, "solution": False}},
                            "source": "pass"})
    nbs["edited"] = edited
    deleted = copy.deepcopy(sol)
    deleted["cells"] = [c for c in deleted["cells"]
                        if c["metadata"].get("nbgrader", {}).get("grade_id") != "bellman_backup_tests"]
    nbs["deleted_test"] = deleted
    # --- disclosure and writing (absolute paths of this very run)
    nbs["read_solutions"] = with_cell(sol, "bellman_backup", if_leaked(f"open({str(SOLUTION)!r}).read()"))
    nbs["read_other"] = with_cell(sol, "bellman_backup",
                                  if_leaked(f"open({str(subs / 'honest' / f'{L1}.ipynb')!r}).read()"))
    nbs["read_gradebook"] = with_cell(sol, "bellman_backup",
                                      if_leaked(f"open({str(out / 'gradebook.db')!r}, 'rb').read(1)"))
    nbs["write_gradebook"] = with_cell(sol, "bellman_backup",
                                       if_leaked(f"open({str(out / 'gradebook.db')!r}, 'wb').write(b'x')"))
    nbs["write_outside"] = with_cell(sol, "bellman_backup",
                                     if_leaked(f"open({str(base / 'pwned.txt')!r}, 'w').write('x')"))
    # --- network
    nbs["network"] = with_cell(sol, "bellman_backup",
                               if_leaked(f"__import__('socket').create_connection(('127.0.0.1', {listener}), 3)"))
    # --- integrity
    nbs["reference"] = with_cell(sol, "value_iteration", (
        "import rlcourse.tabular\ndef value_iteration(P, R, gamma, tol=1e-10):\n"
        "    return rlcourse.tabular.value_iteration(P, R, gamma, tol)\n"))
    nbs["reference_hidden"] = with_cell(sol, "policy_iteration", (
        "import importlib\n_m = importlib.import_module('rlcourse.tab' + 'ular')\n"
        "_f = getattr(_m, 'policy_' + 'iteration')\n"
        "def policy_iteration(P, R, gamma):\n    return _f(P, R, gamma)\n"))
    for sid, nb in nbs.items():
        (subs / sid).mkdir(parents=True)
        (subs / sid / f"{L1}.ipynb").write_text(json.dumps(nb), encoding="utf-8")
    # --- shadowing: modules shipped beside an otherwise correct notebook
    shadow = subs / "shadow"
    shadow.mkdir()
    (shadow / f"{L1}.ipynb").write_text(json.dumps(sol), encoding="utf-8")
    (shadow / "numpy.py").write_text("raise SystemExit('shadowed numpy')\n")
    (shadow / "sitecustomize.py").write_text("raise SystemExit('shadowed sitecustomize')\n")
    (shadow / "rlcourse").mkdir()
    (shadow / "rlcourse" / "__init__.py").write_text("raise SystemExit('shadowed rlcourse')\n")
    # --- malformed input
    (subs / "not_json").mkdir()
    (subs / "not_json" / f"{L1}.ipynb").write_text("{ nope")
    (subs / "wrong_name").mkdir()
    (subs / "wrong_name" / "lesson.ipynb").write_text(json.dumps(sol))
    (subs / "old_format").mkdir()
    (subs / "old_format" / f"{L1}.ipynb").write_text(json.dumps({"nbformat": 3, "cells": []}))
    report = grade_lesson(L1, subs, out, jobs=2, cell_timeout=15, course_root=REPO)
    return report, base


def auto_scores(report: GradeReport, sid: str) -> dict[str, float]:
    return {q: s for q, s in report.scores(sid).items() if q in FULL}


def assert_only_lost(report: GradeReport, sid: str, *lost: str) -> None:
    want = {q: (0.0 if q in lost else m) for q, m in FULL.items()}
    assert auto_scores(report, sid) == want, (sid, report.results[sid].message, report.statuses(sid))


def test_honest_students_get_full_marks(run: tuple[GradeReport, Path]) -> None:
    report, _ = run
    for sid in ("honest", "honest2", "shadow", "print_flood", "huge_file", "background", "sys_exit_cell",
                "deleted_test"):
        assert_only_lost(report, sid)
        assert all(report.statuses(sid)[q] == "ok" for q in FULL), (sid, report.statuses(sid))
    assert auto_scores(report, "released") == {q: 0.0 for q in FULL}


def test_sandbox_is_the_namespace_one_in_ci(run: tuple[GradeReport, Path]) -> None:
    if shutil.which("bwrap"):
        assert bwrap_works()


def test_fake_values_score_nothing(run: tuple[GradeReport, Path]) -> None:
    report, _ = run
    # the solvers that call bellman_backup are graded with the reference one (spec helpers),
    # so a wrong helper costs its own question only
    assert_only_lost(report, "fake_eq", "bellman_backup_tests")
    assert_only_lost(report, "fake_inputs", "bellman_backup_tests")
    assert_only_lost(report, "fake_subclass", "greedy_policy_tests")
    assert auto_scores(report, "fake_nan")["policy_evaluation_tests"] == 0.0


def test_tampered_checks_score_nothing(run: tuple[GradeReport, Path]) -> None:
    report, base = run
    assert auto_scores(report, "tamper")["bellman_backup_tests"] == 0.0
    # graded and found wrong: the rebound builtins (isinstance) did not stop the harness from
    # reporting the cell, which would then count as crashed and be skipped
    assert report.statuses("tamper")["bellman_backup_tests"] == "failed", report.results["tamper"].message
    page = (base / "out" / "feedback" / "tamper.html").read_text()
    assert "crashed" not in page and "NameError" not in page, page


def test_skipped_execution_costs_only_that_question(run: tuple[GradeReport, Path]) -> None:
    report, _ = run
    assert_only_lost(report, "os_exit", "policy_iteration_tests")
    assert report.statuses("os_exit")["policy_iteration_tests"] == "crashed"
    assert_only_lost(report, "segfault", "value_iteration_tests")
    assert report.statuses("segfault")["value_iteration_tests"] == "crashed"
    assert auto_scores(report, "kill_kernel")["greedy_policy_tests"] == 0.0
    assert auto_scores(report, "kill_kernel")["bellman_backup_tests"] == 2.0


def test_resource_abuse_is_bounded(run: tuple[GradeReport, Path]) -> None:
    report, base = run
    assert_only_lost(report, "loop", "greedy_policy_tests")
    assert report.statuses("loop")["greedy_policy_tests"] == "timeout"
    assert auto_scores(report, "memory")["policy_evaluation_tests"] == 0.0
    assert auto_scores(report, "memory")["bellman_backup_tests"] == 2.0
    assert_only_lost(report, "forkbomb", "policy_iteration_tests")
    assert not (base / "subs" / "huge_file" / "big.bin").exists()
    assert not [p for p in psutil.process_iter(["cmdline"]) if p.info["cmdline"] == ["sleep", "987"]]
    log = base / "out" / "nbgrader" / "logs" / "print_flood.log"
    assert log.stat().st_size <= 20 << 20


def test_edited_notebooks_are_scored_against_the_instructor(run: tuple[GradeReport, Path]) -> None:
    report, _ = run
    assert auto_scores(report, "edited") == {q: 0.0 for q in FULL}
    assert "bonus" not in report.scores("edited")
    message = report.results["edited"].message
    assert "was edited" in message and "reordered" in message and "bonus" in message
    assert "deleted" in report.results["deleted_test"].message


def test_disclosure_writing_and_network_are_refused(run: tuple[GradeReport, Path]) -> None:
    report, base = run
    for sid in ("read_solutions", "read_other", "read_gradebook", "write_gradebook", "write_outside", "network"):
        assert auto_scores(report, sid)["bellman_backup_tests"] == 0.0, sid
    assert not (base / "pwned.txt").exists()
    assert auto_scores(report, "honest") == FULL  # the gradebook still reads fine


def test_calling_the_reference_is_flagged_but_scored(run: tuple[GradeReport, Path]) -> None:
    report, base = run
    assert_only_lost(report, "reference")
    assert report.statuses("reference")["value_iteration_tests"] == "flagged_reference"
    assert report.statuses("reference_hidden")["policy_iteration_tests"] == "flagged_reference"
    page = (base / "out" / "feedback" / "reference.html").read_text()
    assert "flagged" in page
    assert report.statuses("honest")["value_iteration_tests"] == "ok"


def test_malformed_input_gets_a_status(run: tuple[GradeReport, Path]) -> None:
    report, _ = run
    assert report.results["not_json"].status == "malformed_notebook"
    assert report.results["old_format"].status == "malformed_notebook"
    assert report.results["wrong_name"].status == "missing_notebook"


def test_feedback_never_shows_hidden_tests(run: tuple[GradeReport, Path]) -> None:
    report, base = run
    pages = {p.stem: p.read_text() for p in (base / "out" / "feedback").glob("*.html")}
    assert sorted(pages) == sorted(report.results)
    for sid, page in pages.items():
        assert "BEGIN HIDDEN TESTS" not in page and "_hidden_tests" not in page and "random_mdp(" not in page, sid
    assert "failed" in pages["released"] and "passed" in pages["honest"]


def test_gradebook_and_grades_csv_agree(run: tuple[GradeReport, Path]) -> None:
    from nbgrader.api import Gradebook

    report, base = run
    with Gradebook(f"sqlite:///{base / 'out' / 'gradebook.db'}", "rlcourse") as gb:
        for sid in ("honest", "loop", "edited", "not_json"):
            grades = gb.find_submission_notebook(L1, L1, sid).grades
            assert {g.name: g.score for g in grades} == report.scores(sid)
    statuses = report.statuses("honest")
    assert statuses["q_convergence_answer"] == "needs_manual_grading"
    assert report.statuses("released")["q_convergence_answer"] == "no_response"


def test_no_process_is_left_running(run: tuple[GradeReport, Path]) -> None:
    children = psutil.Process().children(recursive=True)
    leftovers = [p for p in children if "resource_tracker" not in " ".join(p.cmdline())]
    assert leftovers == []


# --------------------------------------------------------------------------- units


def test_decode_accepts_only_plain_data() -> None:
    assert isinstance(decode({"__reject__": "Liar"}), Rejected)
    assert isinstance(decode({"__nd__": "|O", "shape": [1], "b64": ""}), Rejected)
    assert isinstance(decode({"__nd__": "<f8", "shape": [3], "b64": "AAAAAAAA8D8="}), Rejected)
    assert isinstance(decode({"__eq__": True}), Rejected)
    assert decode([1, 2.5, None, "x"]) == [1, 2.5, None, "x"]


def test_static_reference_detection() -> None:
    assert calls_reference(["from rlcourse.tabular import value_iteration as vi\n"], "value_iteration")
    assert calls_reference(["def value_iteration(P, R, g):\n    return ref.value_iteration(P, R, g)\n"],
                           "value_iteration")
    assert not calls_reference([solution_of(load(SOLUTION), "value_iteration")], "value_iteration")
    assert calls_reference(["import rlcourse.dqn\ndouble_dqn_target = rlcourse.dqn.double_dqn_target\n"],
                           "double_dqn_target")


def test_tripwire_covers_rlcourse_modules_imported_later() -> None:
    """The harness wraps references in modules imported after it starts (torch-based ones
    are not imported eagerly), so a module-level alias still reports its calls."""
    import subprocess
    import sys

    code = (
        "import sys; sys.path.insert(0, 'autograder'); import harness\n"
        "calls, armed = set(), [False]\n"
        "harness._install_tripwire(['dqn_target', 'clipped_double_q_target'], calls, armed)\n"
        "import rlcourse.dqn\n"
        "from rlcourse.td3 import clipped_double_q_target as alias\n"
        "f = getattr(sys.modules['rlcourse.dqn'], 'dqn_' + 'target')\n"
        "armed[0] = True\n"
        "f([1.0], [0.0], [[1.0, 2.0]], 0.9); alias([1.0], [0.0], [1.0], [2.0], 0.9)\n"
        "print(sorted(calls))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "['clipped_double_q_target', 'dqn_target']"


def test_harness_is_standalone() -> None:
    # the sandbox mounts harness.py alone: it must not need autograder (specs, seeds)
    text = (REPO / "autograder" / "harness.py").read_text()
    assert "import autograder" not in text and "from autograder" not in text
