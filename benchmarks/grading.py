"""Hardened grading vs plain nbgrader: N copies of lesson 01's solution graded as N students.

Issue 7's goal: with isolation on, no more than 2× plain ``nbgrader autograde``'s time per
submission, measured in the same run. Timed here:

- ``rlcourse grade`` (autograder.grade.grade_lesson, sandbox ``auto``) with ``--jobs 1`` and
  ``--jobs 2``, each into a fresh OUT: wall time of the whole command (course set-up, worker
  start-up, grading, records) and per submission;
- plain nbgrader: ``NbGraderAPI.autograde`` for each student in turn, on the same notebooks in
  the same kind of course folder (one kernel per notebook, the whole notebook executed, the
  same kernel environment), no feedback generation;
- with ``--baseline REF``, ``rlcourse grade --jobs 1`` as it was at git commit REF (a worktree
  of it, in a process of its own), on the same notebooks, just before this version's
  ``--jobs 1`` run: a change to the grader is judged against the old grader in the same run.

Memory: the peak resident set size of each process, sampled every 0.1 s: grading workers,
sandboxed student processes (harness.py), and nbgrader's kernels.

    python -m benchmarks.grading [--n 100] [--baseline REF]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

from benchmarks.common import write_section

LESSON = "01_value_iteration"
REPO = Path(__file__).resolve().parent.parent


class PeakMemory:
    """Peak RSS per process of this process's descendants, by kind, sampled in a thread."""

    def __init__(self, interval: float = 0.1) -> None:
        self.interval = interval
        self.peaks: dict[int, tuple[str, int]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @staticmethod
    def _kind(proc: psutil.Process) -> str:
        cmd = " ".join(proc.cmdline())
        if "harness.py" in cmd:
            return "student process (sandbox)"
        if "ipykernel" in cmd:
            return "nbgrader kernel"
        if "bwrap" in cmd.split(" ")[0]:
            return "bwrap"
        if "multiprocessing" in cmd or "spawn_main" in cmd:
            return "grading worker"
        return "other"

    def _run(self) -> None:
        me = psutil.Process()
        while not self._stop.is_set():
            for proc in me.children(recursive=True):
                try:
                    rss = proc.memory_info().rss
                    kind = self.peaks.get(proc.pid, (None, 0))[0] or self._kind(proc)
                except psutil.Error:
                    continue
                if rss > self.peaks.get(proc.pid, (kind, 0))[1]:
                    self.peaks[proc.pid] = (kind, rss)
            self._stop.wait(self.interval)

    def __enter__(self) -> PeakMemory:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def by_kind(self) -> dict[str, int]:
        """Kind → the largest peak RSS of one process of that kind (bytes)."""
        out: dict[str, int] = {}
        for kind, rss in self.peaks.values():
            out[kind] = max(out.get(kind, 0), rss)
        return out


def make_class(folder: Path, n: int) -> Path:
    solution = REPO / "solutions" / LESSON / f"{LESSON}.ipynb"
    subs = folder / "submissions"
    for i in range(n):
        student = subs / f"student{i:03d}"
        student.mkdir(parents=True)
        shutil.copyfile(solution, student / f"{LESSON}.ipynb")
    return subs


def time_rlcourse(subs: Path, out: Path, jobs: int) -> tuple[float, list[float], dict[str, int], str, int]:
    import warnings

    from autograder.grade import grade_lesson

    with PeakMemory() as memory, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        start = time.perf_counter()
        report = grade_lesson(LESSON, subs, out, jobs=jobs, sandbox="auto")
        wall = time.perf_counter() - start
    per_student = [r.seconds for r in report.results.values()]
    full = sum(1 for sid in report.results if _full_marks(report, sid))
    mode = "bwrap" if not any("bubblewrap" in str(w.message) for w in caught) else "none (no bwrap)"
    return wall, per_student, memory.by_kind(), mode, full


_BASELINE = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
from autograder.grade import grade_lesson
def main():
    start = time.perf_counter()
    report = grade_lesson(sys.argv[2], sys.argv[3], sys.argv[4], jobs=1, sandbox="auto")
    wall = time.perf_counter() - start
    print(json.dumps({"wall": wall, "seconds": [r.seconds for r in report.results.values()],
                      "ok": sum(all(s in ("ok", "needs_manual_grading") for s in report.statuses(sid).values())
                                for sid in report.results)}))
if __name__ == "__main__":
    main()
"""


def time_baseline(ref: str, subs: Path, out: Path) -> tuple[float, list[float], int]:
    """``rlcourse grade --jobs 1`` at git commit ``ref``: (wall time, worker time per student,
    students with full marks). The old code runs from a worktree, in a process of its own."""
    with tempfile.TemporaryDirectory(prefix="rlcourse-baseline-") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), ref], cwd=REPO, check=True,
                       capture_output=True)
        try:
            script = Path(tmp) / "baseline.py"
            script.write_text(_BASELINE)
            # Sampled like this version's run (time_rlcourse): the sampler's CPU is a cost both pay.
            with PeakMemory():
                done = subprocess.run([sys.executable, str(script), str(tree), LESSON, str(subs), str(out)],
                                      cwd=tree, check=True, capture_output=True, text=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=REPO, capture_output=True)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    return result["wall"], result["seconds"], result["ok"]


def _full_marks(report, sid: str) -> bool:
    return all(
        r["score"] == r["max_score"] for r in report.rows if r["student_id"] == sid and r["status"] == "ok"
    ) and all(r["status"] in ("ok", "needs_manual_grading") for r in report.rows if r["student_id"] == sid)


def time_nbgrader(subs: Path, out: Path) -> tuple[float, float, dict[str, int], int]:
    """Plain nbgrader autograde of every student, one after the other, in this process."""
    import logging
    import warnings

    from autograder._nbgrader import make_api
    from autograder.config import DEFAULT_CELL_TIMEOUT, KERNEL_ENV, default_course_root
    from autograder.grade import NBGRADER_DIR, _prepare_course

    logging.getLogger("traitlets").setLevel(logging.ERROR)  # nbgrader's per-notebook log lines
    warnings.filterwarnings("ignore", module="nbgrader")  # SQLAlchemy "not in session" noise
    os.environ.update(KERNEL_ENV)
    nb_root, _ = _prepare_course(default_course_root(), LESSON, out, force=True)
    students = sorted(p.name for p in subs.iterdir())
    for sid in students:
        target = nb_root / "submitted" / sid / LESSON
        target.mkdir(parents=True)
        shutil.copyfile(subs / sid / f"{LESSON}.ipynb", target / f"{LESSON}.ipynb")
    api = make_api(out / NBGRADER_DIR, out / "gradebook.db", **{"Execute.timeout": DEFAULT_CELL_TIMEOUT})
    ok = 0
    with PeakMemory() as memory:
        start = time.perf_counter()
        for sid in students:
            result = api.autograde(LESSON, sid, force=True, create=True)
            ok += bool(result["success"])
        wall = time.perf_counter() - start
    from nbgrader.api import Gradebook

    with Gradebook(f"sqlite:///{out / 'gradebook.db'}", "rlcourse") as gb:
        full = sum(
            1 for sid in students if gb.find_submission(LESSON, sid).score >= gb.find_assignment(LESSON).max_score - 4
        )  # the 4 points of written answers are graded by hand
    return wall, wall / len(students), memory.by_kind(), min(ok, full)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=100, help="number of submissions (default 100)")
    parser.add_argument("--no-write", action="store_true", help="print the section, do not update docs/")
    parser.add_argument("--baseline", metavar="REF", help="also time rlcourse grade --jobs 1 at this git commit")
    args = parser.parse_args(argv)
    os.environ.setdefault("RLCOURSE_FAST", "1")
    mib = 1 << 20
    baseline = None
    with tempfile.TemporaryDirectory(prefix="rlcourse-bench-grading-") as tmp:
        subs = make_class(Path(tmp), args.n)
        runs = {}
        if args.baseline:
            baseline = time_baseline(args.baseline, subs, Path(tmp) / "out-baseline")
            print(f"rlcourse grade --jobs 1 at {args.baseline}: {baseline[0]:.1f} s")
        for jobs in (1, 2):
            runs[jobs] = time_rlcourse(subs, Path(tmp) / f"out-jobs{jobs}", jobs)
            print(f"rlcourse grade --jobs {jobs}: {runs[jobs][0]:.1f} s")
        nb_wall, nb_per, nb_mem, nb_full = time_nbgrader(subs, Path(tmp) / "out-nbgrader")
        print(f"plain nbgrader autograde: {nb_wall:.1f} s")

    n = args.n
    rows = []
    for jobs, (wall, per, _mem, mode, full) in runs.items():
        mean = sum(per) / len(per)
        rows.append(
            f"| `rlcourse grade --jobs {jobs}` (sandbox: {mode}) | {wall:.1f} s | {wall / n:.2f} s | "
            f"{mean:.2f} s | {wall / n / nb_per:.2f}× | {full}/{n} |"
        )
    if baseline is not None:
        b_wall, b_per, b_full = baseline
        rows.append(f"| `rlcourse grade --jobs 1` at `{args.baseline}` (the grader before this change) | "
                    f"{b_wall:.1f} s | {b_wall / n:.2f} s | {sum(b_per) / len(b_per):.2f} s | "
                    f"{b_wall / n / nb_per:.2f}× | {b_full}/{n} |")
    rows.append(f"| plain `nbgrader autograde` (one student after another) | {nb_wall:.1f} s | {nb_per:.2f} s | "
                f"{nb_per:.2f} s | 1× | {nb_full}/{n} |")
    mem1, mem2 = runs[1][2], runs[2][2]
    worker = max(mem1.get("grading worker", 0), mem2.get("grading worker", 0))
    student = max(mem1.get("student process (sandbox)", 0), mem2.get("student process (sandbox)", 0))
    kernel = nb_mem.get("nbgrader kernel", 0)
    ratio = runs[1][0] / n / nb_per
    verdict = "meets" if ratio <= 2 else "MISSES"
    baseline_line = ""
    command_tail = f" --baseline {args.baseline}" if args.baseline else ""
    if baseline is not None:
        against = runs[1][0] / baseline[0]
        baseline_line = (f"Against the grader at `{args.baseline}`, same run: {against:.2f}× its time per submission "
                         f"(goal ≤ 1.2×: **{'meets' if against <= 1.2 else 'MISSES'}**).\n")
    body = f"""
{n} submissions of lesson 01 (copies of the instructor's solution, graded as {n} students), `RLCOURSE_FAST=1`.
Wall time is the whole command (course set-up, worker start-up, grading, gradebook, feedback, grades.csv); "per
submission" divides it by {n}; "worker time" is the mean time a worker spent on one student. Plain nbgrader runs
`NbGraderAPI.autograde` for each student in turn (one kernel per notebook, the whole notebook executed, experiments
included; no feedback), on the same notebooks in the same run.

| grader | wall time | per submission | worker time per student | per submission vs nbgrader | full marks |
|---|---|---|---|---|---|
{chr(10).join(rows)}

Memory (peak resident set of one process): grading worker {worker / mib:.0f} MiB, sandboxed student process
{student / mib:.0f} MiB; plain nbgrader's kernel {kernel / mib:.0f} MiB.

Goal: at most 2× plain nbgrader's time per submission with isolation on (`--jobs 1`): **{verdict}** ({ratio:.2f}×).
{baseline_line}Reproduce: `python -m benchmarks.grading --n {n}{command_tail}`.
"""
    if not args.no_write:
        write_section("Grading: hardened rlcourse grade vs plain nbgrader autograde", body)
    print(body)


if __name__ == "__main__":
    main()
