"""Grading started by an ordinary user: the grader's non-root path (no uid to drop to;
bubblewrap makes its own user namespace). CI runs as root, so the test grades from a child
process in a user namespace where it is uid 1000 (``unshare --map-user``): the grader sees a
non-root user and takes that path. (Its file accesses outside are still root's, so this checks
the code path and the sandbox, not an ordinary account's file permissions; a real unprivileged
account could not even run this machine's Python, which lives in /root.) Run by a non-root
user, the whole suite covers this case and the test is skipped."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap

import pytest
from test_hardened import FULL, L1, REPO, SOLUTION, if_leaked, load, with_cell

AS_USER = ["unshare", "--user", "--map-user=1000", "--map-group=1000"]

GRADE = textwrap.dedent("""
    import json, os, sys, warnings
    from pathlib import Path
    from autograder.grade import grade_lesson
    from autograder.sandbox import bwrap_works

    def main():
        base = Path(sys.argv[1])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            report = grade_lesson(sys.argv[2], base / "subs", base / "out", jobs=1, cell_timeout=30,
                                  course_root=Path(sys.argv[3]))
        print(json.dumps({
            "euid": os.geteuid(), "bwrap": bwrap_works(), "warnings": [str(w.message) for w in caught],
            "scores": {sid: report.scores(sid) for sid in report.results},
        }))

    if __name__ == "__main__":
        main()
""")


def _can_map_a_user() -> bool:
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("bwrap"):
        return False
    probe = subprocess.run([*AS_USER, "bwrap", "--unshare-all", "--ro-bind", "/", "/", "true"], capture_output=True)
    return probe.returncode == 0


@pytest.mark.skipif(not _can_map_a_user(), reason="needs root, unshare --map-user and bwrap")
def test_grading_as_an_ordinary_user_keeps_the_course_hidden(tmp_path):
    base = tmp_path
    sol = load(SOLUTION)
    secret = base / "instructor-only.txt"  # readable by the grader outside the sandbox, hidden inside
    nbs = {
        "honest": sol,
        "read_solutions": with_cell(sol, "bellman_backup", if_leaked(f"open({str(SOLUTION)!r}).read()")),
        "read_secret": with_cell(sol, "bellman_backup", if_leaked(f"open({str(secret)!r}).read()")),
        "write_home": with_cell(sol, "bellman_backup", if_leaked(f"open({str(base / 'pwned.txt')!r}, 'w').write('x')")),
    }
    for sid, nb in nbs.items():
        (base / "subs" / sid).mkdir(parents=True)
        (base / "subs" / sid / f"{L1}.ipynb").write_text(json.dumps(nb), encoding="utf-8")
    secret.write_text("x")
    (base / "grade.py").write_text(GRADE)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [*AS_USER, sys.executable, str(base / "grade.py"), str(base), L1, str(REPO)],
        cwd=base, env=env, capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["euid"] == 1000
    assert result["bwrap"] and not any("bubblewrap" in w for w in result["warnings"]), result["warnings"]
    scores = {sid: {q: s for q, s in got.items() if q in FULL} for sid, got in result["scores"].items()}
    assert scores["honest"] == FULL
    for sid in ("read_solutions", "read_secret", "write_home"):
        assert scores[sid] == {**FULL, "bellman_backup_tests": 0.0}, (sid, scores[sid])
    assert not (base / "pwned.txt").exists()
