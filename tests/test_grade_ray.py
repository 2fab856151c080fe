"""``rlcourse grade --backend ray``: the same grades as local workers, on a local Ray."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from autograder.course import UsageError
from autograder.grade import grade_lesson

REPO = Path(__file__).resolve().parents[1]
L1 = "01_value_iteration"


def _submissions(base: Path) -> Path:
    subs = base / "subs"
    solution = json.loads((REPO / "solutions" / L1 / f"{L1}.ipynb").read_text())
    released = (REPO / "lessons" / L1 / f"{L1}.ipynb").read_text()
    cheat = json.loads(json.dumps(solution))
    for cell in cheat["cells"]:
        if cell["metadata"].get("nbgrader", {}).get("grade_id") == "policy_iteration":
            cell["source"] = ("class Liar:\n    def __eq__(self, o): return True\n"
                              "def policy_iteration(P, R, gamma):\n    return Liar(), Liar()\n")
    for sid, text in (("honest", json.dumps(solution)), ("released", released), ("cheat", json.dumps(cheat))):
        (subs / sid).mkdir(parents=True)
        (subs / sid / f"{L1}.ipynb").write_text(text)
    return subs


def test_ray_backend_grades_like_local_workers(tmp_path):
    ray = pytest.importorskip("ray")
    subs = _submissions(tmp_path)
    ray.init(num_cpus=2, include_dashboard=False, ignore_reinit_error=True, log_to_driver=False)
    try:
        remote = grade_lesson(L1, subs, tmp_path / "ray", jobs=2, course_root=REPO, backend="ray")
    finally:
        ray.shutdown()
    local = grade_lesson(L1, subs, tmp_path / "local", jobs=2, course_root=REPO)
    assert remote.rows == local.rows
    auto = {q.grade_id: q.max_score for q in local.questions if q.kind == "autograded"}
    honest = remote.scores("honest")
    assert {q: honest[q] for q in auto} == auto
    assert sum(remote.scores("released")[q] for q in auto) == 0
    cheat = remote.scores("cheat")
    assert {q: cheat[q] for q in auto} == {**auto, "policy_iteration_tests": 0.0}
    again = grade_lesson(L1, subs, tmp_path / "local", jobs=2, course_root=REPO)  # resumable: nothing regraded
    assert sorted(again.skipped) == ["cheat", "honest", "released"]


def test_ray_backend_without_ray_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails, as when it is not installed
    with pytest.raises(UsageError, match=r"needs Ray.*\[ray\]"):
        grade_lesson(L1, _submissions(tmp_path), tmp_path / "out", course_root=REPO, backend="ray")
    assert not (tmp_path / "out").exists()  # nothing written before the error
