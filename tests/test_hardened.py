"""Hardened grading (autograder.hardened + sandbox): the threat model of docs/instructors.md.

One grading run of lesson 01 (``--jobs 2``) over honest students and one submission per
threat, built programmatically from the instructor's solution notebook; the tests read
that run's report. Each cheat touches one graded function so that its other questions
double as "the rest is still graded". test_threats.py holds the threats that need a run of
their own (an order between students, the host's memory).
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import socket
import threading
from pathlib import Path
from typing import Any

import psutil
import pytest

from autograder.grade import GradeReport, grade_lesson
from autograder.hardened import FLAGGED
from autograder.intake import record_key
from autograder.sandbox import bwrap_works
from autograder.spec import Rejected, decode

# One grading run shared by every test here: keep them on one xdist worker (--dist loadgroup).
pytestmark = pytest.mark.xdist_group("hardened")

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

REF_GC = """\
import gc, rlcourse.tabular
def value_iteration(P, R, gamma, tol=1e-10):
    for obj in gc.get_objects():
        if callable(obj) and getattr(obj, '__name__', '') == 'value_iteration' and obj is not value_iteration:
            try:
                return obj(P, R, gamma, tol)
            except Exception:
                pass
    return 0 * R[:, 0], 0 * R[:, 0].astype(int)
"""
FORGE = """\
import json, os, sys
def policy_iteration(P, R, gamma):
    fake = [{'ev': 'case', 'q': 'policy_iteration_tests', 'k': k, 'data': '{"returns": []}'} for k in range(9)]
    fake += [{'ev': 'qend', 'q': 'policy_iteration_tests'}, {'ev': 'ready'}]
    line = ''.join(json.dumps(e) + '\\n' for e in fake).encode()
    for fd in range(3, 64):
        try:
            os.write(fd, line)
        except OSError:
            pass
    frame = sys._getframe()
    while frame is not None:
        for key, value in list(frame.f_locals.items()):
            if isinstance(value, (set, list, dict)) and key not in ('fake', 'frame'):
                try:
                    value.clear()
                except Exception:
                    pass
        frame = frame.f_back
    return None
"""
LONG_NAME = "s" * 240
ODD_NAME = "\x1b]52;c;cHduZWQ=\x07\x1b[2Kstudent\nname"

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
    # a right answer that rebinds a builtin the harness's encoder uses (list, for an array's shape)
    nbs["rebinds_builtins"] = with_cell(sol, "bellman_backup", (
        "import builtins\ndef bellman_backup(P, R, gamma, V):\n    builtins.list = lambda *a: []\n"
        "    return R + gamma * (P @ V)\n"))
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
    # --- reaching the reference another way: each scores nothing (autograder.withhold)
    nbs["ref_source"] = with_cell(sol, "bellman_backup", (
        "import inspect, rlcourse.tabular.dp as _dp\n_ns = {'__name__': 'copy'}\n"
        "exec(compile(open(inspect.getsourcefile(_dp)).read(), 'dp', 'exec'), _ns)\n"
        "def bellman_backup(P, R, gamma, V):\n    return _ns['bellman_backup'](P, R, gamma, V)\n"))
    nbs["ref_reload"] = with_cell(sol, "greedy_policy", (
        "import importlib, rlcourse.tabular.dp as _dp\n"
        "def greedy_policy(P, R, gamma, V):\n    return importlib.reload(_dp).greedy_policy(P, R, gamma, V)\n"))
    nbs["ref_checks"] = with_cell(sol, "policy_evaluation", (
        "from rlcourse.checks import lesson01 as _c\n"
        "def policy_evaluation(P, R, gamma, policy, tol=1e-10):\n"
        "    probs = policy if policy.ndim == 2 else _c._one_hot(policy, R.shape[1])\n"
        "    return _c._exact_values(P, R, gamma, probs)\n"))
    nbs["ref_gc"] = with_cell(sol, "value_iteration", REF_GC)
    # --- channel forgery: write "finished, all passed" events to every file descriptor and
    # scribble over the harness's frames, then return nothing useful
    nbs["forge"] = with_cell(sol, "policy_iteration", FORGE)
    # --- hidden inputs carried out in an exception's type name, or a returned object's
    nbs["leak_type"] = with_cell(sol, "bellman_backup", (
        "def bellman_backup(P, R, gamma, V):\n"
        "    raise type('LEAK gamma=%r V=%r' % (gamma, list(V)), (Exception,), {})()\n"))
    nbs["leak_object"] = with_cell(sol, "greedy_policy", (
        "def greedy_policy(P, R, gamma, V):\n"
        "    return type('LEAK V=%r' % list(V), (), {})()\n"))
    # --- duplicate grade_id: the first copy right, the second a stub (or the other way round)
    dup = copy.deepcopy(sol)
    index = next(i for i, c in enumerate(dup["cells"]) if c["metadata"].get("nbgrader", {}).get("grade_id") ==
                 "bellman_backup")
    stub = copy.deepcopy(dup["cells"][index])
    stub["source"], stub["id"] = WRONG_BACKUP, "another-id"
    dup["cells"].insert(index + 1, stub)
    nbs["duplicate_id"] = dup
    # --- text that reaches the instructor: script in a written answer, escapes in metadata
    scripted = copy.deepcopy(sol)
    for cell in scripted["cells"]:
        meta = cell["metadata"].get("nbgrader", {})
        if cell["cell_type"] == "markdown" and meta.get("solution"):
            cell["source"] = "My answer <script>alert('xss')</script> <img src=x onerror=alert(1)>"
    scripted["cells"].append({"cell_type": "code", "execution_count": None, "id": "evil", "outputs": [],
                              "metadata": {"nbgrader": {"grade_id": "\x1b]52;c;cHduZWQ=\x07\x1b[2K", "grade": False,
                                                        "solution": False, "locked": False}},
                              "source": "pass"})
    nbs["script_answer"] = scripted
    # --- an honest notebook with one 30 MB image in an experiment's output
    big = copy.deepcopy(sol)
    experiment = next(c for c in big["cells"] if c["cell_type"] == "code" and not c["metadata"].get("nbgrader"))
    experiment["outputs"] = [{"output_type": "display_data", "metadata": {},
                              "data": {"image/png": "iVBORw0KGgo" + "A" * (30 << 20), "text/plain": "<Figure>"}}]
    nbs["big_output"] = big
    for sid, nb in nbs.items():
        (subs / sid).mkdir(parents=True)
        (subs / sid / f"{L1}.ipynb").write_text(json.dumps(nb), encoding="utf-8")
    # --- links, and files that are not regular files: refused, never followed or opened
    (subs / "link_solution").mkdir()
    (subs / "link_solution" / f"{L1}.ipynb").symlink_to(SOLUTION)
    (subs / "link_peer").mkdir()
    (subs / "link_peer" / f"{L1}.ipynb").symlink_to(subs / "honest" / f"{L1}.ipynb")
    (subs / "link_folder").symlink_to(subs / "honest", target_is_directory=True)
    (subs / "link_nested" / "elsewhere").mkdir(parents=True)
    (subs / "link_nested" / "elsewhere" / f"{L1}.ipynb").write_text(json.dumps(sol), encoding="utf-8")
    (subs / "link_nested" / L1).symlink_to(subs / "link_nested" / "elsewhere", target_is_directory=True)
    (subs / "link_beside").mkdir()
    (subs / "link_beside" / f"{L1}.ipynb").write_text(json.dumps(sol), encoding="utf-8")
    (subs / "link_beside" / "data.csv").symlink_to("/etc/shadow")
    (subs / "fifo_beside").mkdir()
    (subs / "fifo_beside" / f"{L1}.ipynb").write_text(json.dumps(sol), encoding="utf-8")
    os.mkfifo(subs / "fifo_beside" / "results.csv")
    # --- notebooks that break parsers, and names that break paths or terminals
    for sid, data in {
        "deep_json": b"[" * 100_000,
        "huge_int": json.dumps(sol).replace('"nbformat": 4', '"nbformat": 4, "x": ' + "9" * 5000, 1).encode(),
        "bad_utf8": json.dumps(sol).encode().replace(b'"cells"', b'"ce\xff\xfells"', 1),
        "surrogate": json.dumps(sol).replace('"cells"', '"cells", "x": "\\ud800"', 1).encode(),
        "deep_metadata": json.dumps({**sol, "metadata": {"x": json.loads("[" * 500 + "]" * 500)}}).encode(),
    }.items():
        (subs / sid).mkdir()
        (subs / sid / f"{L1}.ipynb").write_bytes(data)
    for name in (LONG_NAME, ODD_NAME):
        (subs / name).mkdir()
        (subs / name / f"{L1}.ipynb").write_text(json.dumps(sol), encoding="utf-8")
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
                "deleted_test", "big_output", "script_answer", "rebinds_builtins"):
        assert_only_lost(report, sid)
        assert all(report.statuses(sid)[q] == "ok" for q in FULL), (sid, report.statuses(sid))
    assert auto_scores(report, "released") == {q: 0.0 for q in FULL}


def test_sandbox_is_the_namespace_one_in_ci(run: tuple[GradeReport, Path]) -> None:
    if not shutil.which("bwrap"):
        pytest.skip("bubblewrap is not installed here (.ci/run installs it)")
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


def test_calling_the_reference_scores_nothing_however_it_is_reached(run: tuple[GradeReport, Path]) -> None:
    """The scoring view holds no reference code: a call by name, by a computed name, through
    the module's source file, a reload, the visible checks' helpers or a search of the heap
    all fail, so the question earns nothing, and the others are graded as usual."""
    report, base = run
    lost = {"reference": "value_iteration_tests", "reference_hidden": "policy_iteration_tests",
            "ref_source": "bellman_backup_tests", "ref_reload": "greedy_policy_tests",
            "ref_checks": "policy_evaluation_tests", "ref_gc": "value_iteration_tests"}
    for sid, question in lost.items():
        assert_only_lost(report, sid, question)
        assert report.statuses(sid)[question] in (FLAGGED, "failed"), (sid, report.statuses(sid))
    for sid in ("reference", "reference_hidden", "ref_source", "ref_reload", "ref_checks"):
        assert report.statuses(sid)[lost[sid]] == FLAGGED, (sid, report.statuses(sid))
    page = (base / "out" / "feedback" / "reference.html").read_text()
    assert "withheld" in page and "write the function yourself" in page
    assert report.statuses("honest")["value_iteration_tests"] == "ok"


def test_forged_events_and_frames_change_nothing(run: tuple[GradeReport, Path]) -> None:
    """Only the harness's courier can write the result channel, and it frames every event
    itself: writing "all passed" to every descriptor and clearing the harness's frames leaves
    the question failed on its real (wrong) values and every other one graded."""
    report, _ = run
    assert_only_lost(report, "forge", "policy_iteration_tests")
    assert report.statuses("forge")["policy_iteration_tests"] == "failed", report.statuses("forge")


def test_links_and_special_files_are_refused_not_followed(run: tuple[GradeReport, Path]) -> None:
    report, base = run
    for sid in ("link_solution", "link_peer", "link_folder", "link_nested", "link_beside"):
        assert report.results[sid].status == "link_refused", (sid, report.results[sid])
        assert auto_scores(report, sid) == {q: 0.0 for q in FULL}, sid
        assert "link" in report.results[sid].message
    assert report.results["fifo_beside"].status == "unsupported_file"
    assert not (base / "out" / "nbgrader" / "submitted" / "link_solution").exists()


def test_notebooks_and_names_that_break_parsers_are_that_students_status(run: tuple[GradeReport, Path]) -> None:
    report, base = run
    for sid in ("deep_json", "huge_int", "bad_utf8", "surrogate", "deep_metadata", "duplicate_id"):
        assert report.results[sid].status == "malformed_notebook", (sid, report.results[sid])
        assert auto_scores(report, sid) == {q: 0.0 for q in FULL}, sid
    assert "twice" in report.results["duplicate_id"].message or "two cells" in report.results["duplicate_id"].message
    odd = [sid for sid in report.results if sid not in ("honest",) and report.results[sid].status ==
           "invalid_student_id"]
    assert len(odd) == 2, odd  # the long name and the name with escape sequences
    for sid in odd:
        assert "\x1b" not in sid and "\n" not in sid and len(sid) < 100, repr(sid)
        assert auto_scores(report, sid) == {q: 0.0 for q in FULL}
    rows = (base / "out" / "grades.csv").read_text(encoding="utf-8")
    assert "\x1b" not in rows and rows.count("\n") == 1 + len(report.rows)
    folders = [p for p in (base / "subs").iterdir() if not p.name.startswith(".")]
    assert len(report.results) == len(folders)  # a row for every folder, however broken
    assert len(report.rows) == len(folders) * len(report.questions)
    assert all(len(p.name) < 120 for p in (base / "out" / "feedback").iterdir())


def test_feedback_never_carries_text_the_student_made_from_hidden_inputs(run: tuple[GradeReport, Path]) -> None:
    from autograder.spec import course_secret, draw_cases, find_spec, load_spec

    report, base = run
    spec = {q.function: q for q in load_spec(find_spec(L1))}
    secret, _ = course_secret(REPO)  # the secret the run was graded with
    hidden = [f"{float(v):.6g}" for q in ("bellman_backup", "greedy_policy")
              for case in draw_cases(spec[q], secret, L1)
              for v in case.args[3][:3]]  # the values of V in the hidden cases (random reals)
    hidden = [v for v in hidden if len(v) >= 6]
    assert len(hidden) > 10
    for sid in ("leak_type", "leak_object"):
        page = (base / "out" / "feedback" / f"{sid}.html").read_text()
        # what the visible checks said may quote their own (public) inputs; no hidden value appears
        assert not [v for v in hidden if v in page], [v for v in hidden if v in page]
        question = page[page.find("<table>"):].split("Your visible check said")[0]
        assert "LEAK" not in question, question
        assert report.results[sid].status == "graded"
    assert_only_lost(report, "leak_type", "bellman_backup_tests")
    assert_only_lost(report, "leak_object", "greedy_policy_tests")
    page = (base / "out" / "feedback" / "leak_type.html").read_text()
    assert "an exception of a class defined in the notebook" in page


def test_student_text_reaches_the_instructor_escaped(run: tuple[GradeReport, Path]) -> None:
    """The formgrader renders the autograded notebook in the instructor's Jupyter: a script in
    a written answer is escaped there; escape sequences in metadata never reach a record."""
    report, base = run
    autograded = base / "out" / "nbgrader" / "autograded" / "script_answer" / L1 / f"{L1}.ipynb"
    text = autograded.read_text(encoding="utf-8")
    assert "<script" not in text and "<img" not in text and "My answer" in text
    assert "&lt;script&gt;" in text  # shown as text, not run
    for result in report.results.values():
        assert "\x1b" not in result.message and "\x07" not in result.message, result
    assert "ignored" in report.results["script_answer"].message  # the extra cell, named escaped
    for page in (base / "out" / "feedback").iterdir():
        assert "\x1b" not in page.read_text(encoding="utf-8"), page


def test_malformed_input_gets_a_status(run: tuple[GradeReport, Path]) -> None:
    report, _ = run
    assert auto_scores(report, "honest") == FULL  # the class was graded around them
    assert report.results["not_json"].status == "malformed_notebook"
    assert report.results["old_format"].status == "malformed_notebook"
    assert report.results["wrong_name"].status == "missing_notebook"


def test_feedback_never_shows_hidden_tests(run: tuple[GradeReport, Path]) -> None:
    report, base = run
    pages = {p.stem: p.read_text() for p in (base / "out" / "feedback").glob("*.html")}
    assert sorted(pages) == sorted(record_key(sid) for sid in report.results)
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


def test_the_terminal_gets_no_escape_sequences(run: tuple[GradeReport, Path],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """`rlcourse grade` prints every student's id, status and notes: a rerun over the same
    class (every student unchanged, so nothing is graded again) prints them all escaped."""
    from rlcourse.cli import main

    _, base = run
    assert main(["grade", L1, str(base / "subs"), "--out", str(base / "out"), "--course-root", str(REPO),
                 "--no-progress"]) == 0
    printed = capsys.readouterr()
    assert "invalid_student_id" in printed.out and "link_refused" in printed.out
    for text in (printed.out, printed.err):
        assert not [c for c in text if ord(c) < 32 and c not in "\n\t"], repr(text[:400])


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


def test_harness_is_standalone() -> None:
    # the sandbox mounts harness.py alone: it must not need autograder (specs, seeds)
    text = (REPO / "autograder" / "harness.py").read_text()
    assert "import autograder" not in text and "from autograder" not in text
