"""Grading one student: the part that runs in a grading worker process.

The orchestrator (autograder.grade) prepares the nbgrader course directory, copies the
submission into ``submitted/<student>/<lesson>/`` and hands a :class:`StudentJob` to a
worker process (autograder.workers), which calls a :class:`Runner`. The first runner,
:class:`NbgraderRunner`, is plain ``nbgrader autograde`` + ``generate_feedback``: student
code runs in a Jupyter kernel as the grading user. A hardened runner (sandbox, scores decided
outside the student's process) implements the same protocol and is selected by import path
(``grade_lesson(..., runner="autograder.sandbox:SandboxRunner")``); the orchestration, the
timeouts, the per-student transaction and grades.csv stay as they are.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

from autograder._nbgrader import make_api, nbgrader_error

DEFAULT_RUNNER = "autograder.runner:NbgraderRunner"
SANDBOX_RUNNER = "autograder.hardened:SandboxRunner"
TIMEOUT_ENAME = "CellTimeoutError"  # nbgrader Execute.error_on_timeout's default ename


@dataclass(frozen=True)
class StudentJob:
    """Everything a worker needs to grade one submission (plain data: it is pickled)."""

    lesson: str
    student_id: str
    course_root: str
    """The nbgrader course directory (``OUT/nbgrader``); the submission is already in
    ``submitted/<student_id>/<lesson>/<lesson>.ipynb``."""
    db_path: str
    cell_timeout: int
    log_path: str
    files_dir: str = ""
    """The student's own folder (files shipped beside the notebook), for the sandbox runner."""
    sandbox: str = "auto"
    """``auto`` / ``bwrap`` / ``none`` (autograder.sandbox.resolve_mode)."""
    student_timeout: float = 1800.0
    spec_path: str = ""
    """The lesson's grading spec (autograder.spec), for the sandbox runner."""
    view_dir: str = ""
    """Where the scoring view of rlcourse was built (autograder.withhold.build_view)."""
    outputs_path: str = ""
    """The outputs the student's notebook held (autograder.intake.outputs_of), for the
    autograded notebook the formgrader shows."""
    secret: str = ""
    """The course secret the hidden cases are drawn from (autograder.spec.course_secret)."""


@dataclass
class StudentOutcome:
    """What grading one student produced. Scores themselves are in the gradebook."""

    status: Literal["graded", "error", "timeout"]
    message: str = ""
    timed_out_cells: list[str] = field(default_factory=list)
    """grade_ids of graded cells that hit the per-cell timeout."""
    feedback_html: str | None = None
    """nbgrader's feedback page for this student, if it was generated."""
    seconds: float = 0.0
    """Wall time of this student's grading."""
    statuses: dict[str, str] = field(default_factory=dict)
    """Per-question statuses decided by the runner (``flagged_reference``, ``crashed``...),
    overriding those derived from the gradebook in grades.csv."""
    report: dict[str, Any] | None = None
    """The feedback as data (autograder.report.Report.to_dict), rendered by the orchestrator."""


class Runner(Protocol):
    """Grades one student; runs inside a grading worker process, one job at a time."""

    def grade(self, job: StudentJob) -> StudentOutcome: ...


def load_runner(spec: str) -> Runner:
    """Instantiate a runner from ``"package.module:ClassName"``."""
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)()


class NbgraderRunner:
    """``nbgrader autograde`` then ``nbgrader generate_feedback`` for one student."""

    def grade(self, job: StudentJob) -> StudentOutcome:
        api = make_api(job.course_root, job.db_path, **{"Execute.timeout": job.cell_timeout})
        course = Path(job.course_root)
        log = Path(job.log_path)
        result = api.autograde(job.lesson, job.student_id, force=True, create=True)
        log.write_text(result.get("log", "") + (result.get("error") or ""), encoding="utf-8")
        if not result["success"]:
            reason = nbgrader_error(result)
            if reason.startswith("CellTimeoutError"):
                # A cell that ignores the interrupt sent at the time limit never reports back;
                # nbclient then raises instead of recording the cell as timed out, and
                # nbgrader 0.9.6 drops the whole notebook.
                return StudentOutcome("timeout", f"a cell could not be stopped: {reason}")
            if reason.startswith("DeadKernelError"):
                reason += " (the notebook exited or crashed Python)"
            return StudentOutcome("error", f"autograding failed: {reason}")

        autograded = course / "autograded" / job.student_id / job.lesson / f"{job.lesson}.ipynb"
        timed_out = _timed_out_cells(autograded)

        feedback = api.generate_feedback(job.lesson, job.student_id, force=True)
        with log.open("a", encoding="utf-8") as fh:
            fh.write(feedback.get("log", "") + (feedback.get("error") or ""))
        html = course / "feedback" / job.student_id / job.lesson / f"{job.lesson}.html"
        message = ""
        if timed_out:
            message = f"cells hit the {job.cell_timeout} s time limit: {', '.join(timed_out)}"
        if not feedback["success"] or not html.is_file():
            message = "; ".join(
                filter(None, [message, f"feedback not generated: {nbgrader_error(feedback)}"])
            )
            return StudentOutcome("graded", message, timed_out)
        return StudentOutcome("graded", message, timed_out, feedback_html=str(html))


def _timed_out_cells(autograded: Path) -> list[str]:
    nb = json.loads(autograded.read_text(encoding="utf-8"))
    hits = []
    for cell in nb.get("cells", []):
        grade_id = cell.get("metadata", {}).get("nbgrader", {}).get("grade_id")
        if grade_id and any(
            o.get("output_type") == "error" and o.get("ename") == TIMEOUT_ENAME
            for o in cell.get("outputs", [])
        ):
            hits.append(grade_id)
    return hits


__all__ = [
    "DEFAULT_RUNNER",
    "SANDBOX_RUNNER",
    "NbgraderRunner",
    "Runner",
    "StudentJob",
    "StudentOutcome",
    "load_runner",
]
