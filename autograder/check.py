"""``rlcourse check``: a student runs a lesson notebook's visible checks, as the grader would.

Needs only the released lesson (``lessons/<id>/<id>.ipynb``) and the student's notebook, no
``solutions/``. The notebook is prepared exactly as for grading (autograder.hardened.sanitise:
the lesson's setup and test cells, the student's answer cells; experiments are not run) and
executed by the same harness, with the grader's limits and fast mode (autograder.sandbox),
so "it works in my notebook but not in the grader" shows up here: a function that relies on
a cell the grader does not run, a stale kernel variable, an edited test cell.

When the student's notebook *is* the released copy (students edit lessons/ in place), the
lesson's test cells are the student's own; nbgrader's checksums in their metadata tell
whether they were edited, and the summary says so.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autograder.config import DEFAULT_CELL_TIMEOUT, RELEASE_DIR, repo_root
from autograder.course import UsageError
from autograder.hardened import _meta, _source, sanitise
from autograder.intake import (
    MAX_NOTEBOOK_BYTES,
    Refused,
    Submission,
    parse_notebook,
    printable,
    read_regular,
    snapshot,
    walk_regular_files,
)
from autograder.report import cause_elsewhere, cell_error, cell_names, function_of, question_titles
from autograder.sandbox import Limits, run_harness
from autograder.spec import GradedQuestion, find_spec, load_forbidden, load_spec

MAX_MESSAGE_LINES = 25


@dataclass
class CheckRow:
    question: str
    """The grade_id of the question's cell."""
    points: float
    kind: str
    """``autograded`` (a test cell) or ``manual`` (a written answer graded by hand)."""
    passed: bool | None
    """None for manual questions."""
    message: str
    title: str = ""
    """What the lesson calls the question (autograder.report.question_titles)."""


@dataclass
class CheckReport:
    lesson: str
    notebook: Path
    rows: list[CheckRow]
    notes: list[str] = field(default_factory=list)
    mode: str = "none"

    @property
    def autograded(self) -> list[CheckRow]:
        return [r for r in self.rows if r.kind == "autograded"]

    def summary(self) -> str:
        lines = [f"{self.lesson}: visible checks of {self.notebook}"]
        for row in self.rows:
            verdict = {True: "passed", False: "FAILED", None: "by hand"}[row.passed]
            lines.append(f"  {verdict:<7}  {row.points:>3g} pt  {row.title or row.question}")
            message = row.message.strip().splitlines()
            if len(message) > MAX_MESSAGE_LINES:
                message = message[:MAX_MESSAGE_LINES] + ["…"]
            lines += [f"      {line}" for line in message]
        auto = self.autograded
        passed = [r for r in auto if r.passed]
        manual = sum(r.points for r in self.rows if r.kind == "manual")
        lines.append(
            f"visible checks passed: {len(passed)} of {len(auto)} "
            f"({sum(r.points for r in passed):g} of {sum(r.points for r in auto):g} points)"
            + (f"; written answers ({manual:g} points) are graded by hand" if manual else "")
        )
        lines += [f"note: {note}" for note in self.notes]
        lines.append("The grader also calls your functions on hidden inputs: passing these checks is necessary, "
                     "not sufficient.")
        return "\n".join(lines)


def _read_notebook(path: Path, what: str) -> dict[str, Any]:
    """The notebook at ``path``, read and checked as the grader reads submissions."""
    if not path.is_file():
        raise UsageError(f"{what} not found: {path}")
    try:
        return parse_notebook(read_regular(path, MAX_NOTEBOOK_BYTES, str(path)), str(path))
    except Refused as exc:
        raise UsageError(exc.message) from None


def find_release(notebook: Path, course_root: Path | None = None) -> tuple[str, Path]:
    """The lesson id (the notebook's file name) and the released copy to check against."""
    lesson = notebook.stem
    roots = [Path(course_root)] if course_root is not None else []
    if course_root is None:
        if os.environ.get("RLCOURSE_COURSE_ROOT"):
            roots.append(Path(os.environ["RLCOURSE_COURSE_ROOT"]))
        roots += [repo_root(), Path.cwd()]
    for root in roots:
        release = root / RELEASE_DIR / lesson / f"{lesson}.ipynb"
        if release.is_file():
            return lesson, release
    root = roots[0]
    available = sorted(
        p.name for p in (root / RELEASE_DIR).glob("*") if (p / f"{p.name}.ipynb").is_file()
    ) if (root / RELEASE_DIR).is_dir() else []
    raise UsageError(
        f"unknown lesson {lesson!r} (the notebook's name must be <lesson id>.ipynb); available lessons: "
        + (", ".join(available) or f"none (no {root / RELEASE_DIR}/<id>/<id>.ipynb)")
    )


def _edited_locked_cells(nb: dict[str, Any]) -> list[str]:
    """grade_ids of locked or test cells whose nbgrader checksum no longer matches."""
    import nbformat
    from nbgrader.utils import compute_checksum

    edited = []
    node = nbformat.reads(json.dumps(nb), as_version=4)  # joins list sources as nbgrader expects
    for cell in node.cells:
        meta = _meta(cell)
        if not meta.get("checksum") or meta.get("solution") or not (meta.get("locked") or meta.get("grade")):
            continue
        try:
            ok = compute_checksum(cell) == meta["checksum"]
        except Exception:  # a cell too broken to checksum counts as edited
            ok = False
        if not ok:
            edited.append(str(meta.get("grade_id")))
    return edited


def check_notebook(
    notebook: Path | str,
    *,
    course_root: Path | str | None = None,
    sandbox: str = "none",
    cell_timeout: float = DEFAULT_CELL_TIMEOUT,
    total_timeout: float = 900.0,
) -> CheckReport:
    """Run the visible checks of ``notebook`` the way the grader runs them."""
    path = Path(notebook)
    if path.suffix != ".ipynb":
        raise UsageError(f"not a notebook (expected <lesson id>.ipynb): {path}")
    submission = _read_notebook(path, "notebook")
    lesson, release_path = find_release(path, Path(course_root) if course_root is not None else None)
    same = release_path.resolve() == path.resolve()
    release = submission if same else _read_notebook(release_path, "released lesson")
    cells, notes, _ = sanitise(release, submission)
    if same:
        edited = _edited_locked_cells(submission)
        if edited:
            names = cell_names(release)
            notes.append(
                "locked cells were edited (the grader uses the lesson's copies, so its results may differ): "
                + "; ".join(names.get(g, g) for g in edited[:5])
            )
    spec = find_spec(lesson, Path(course_root) if course_root is not None else None)
    questions = load_spec(spec) if spec is not None else []
    cells, replaced = _with_references(cells, questions)
    limits = Limits(step_seconds=float(cell_timeout), total_seconds=float(total_timeout),
                    cpu_seconds=int(total_timeout))
    with tempfile.TemporaryDirectory(prefix="rlcourse-check-") as tmp:
        log = Path(tmp) / "notebook.log"
        # What the grader's sandbox would get: the notebook and the regular files beside it.
        files = Path(tmp) / "submission"
        mine = Submission("you", path.parent, path, stripped=json.dumps(submission).encode("utf-8"))
        try:
            mine.files = {rel: path.parent / rel for rel, _ in walk_regular_files(path.parent, "your folder")
                          if rel != path.name}
            snapshot(mine, files, lesson)
        except Refused as exc:
            raise UsageError(f"the grader would refuse this folder: {exc.message}") from None
        result = run_harness(cells, [], files, log, limits, sandbox, as_grader=False,
                             forbidden=_watched_calls(spec, questions), questions_file=spec)
        log_text = log.read_text(encoding="utf-8", errors="replace") if log.is_file() else ""
    notes += result.notes
    if not result.cells and cells:
        tail = "\n".join(log_text.strip().splitlines()[-5:])
        raise RuntimeError(f"the notebook could not be run{': ' + tail if tail else ''}")

    position = {c["id"]: i for i, c in enumerate(cells) if c["kind"] == "check"}
    stubs = {str(_meta(c).get("grade_id")): _source(c) for c in release["cells"]}
    theirs = {str(_meta(c).get("grade_id")): _source(c) for c in submission.get("cells", []) if isinstance(c, dict)}
    titles = question_titles(release)
    rows: list[CheckRow] = []
    for cell in release["cells"]:
        meta = _meta(cell)
        if not meta.get("grade"):
            continue
        gid, points = str(meta["grade_id"]), float(meta.get("points", 0))
        title = titles.get(gid, gid)
        if gid not in position:  # a written answer (markdown) or a graded answer cell
            text = (theirs.get(gid) or "").strip()
            answered = bool(text) and "YOUR ANSWER HERE" not in text and (same or text != stubs[gid].strip())
            rows.append(CheckRow(gid, points, "manual", None,
                                 "answered; graded by the instructor" if answered else "not answered yet", title))
            continue
        end = result.cells.get(position[gid])
        if end is None:
            rows.append(CheckRow(gid, points, "autograded", False, "did not run (the notebook ran out of time)", title))
            continue
        # the first cause: the answer cell before the check, if it did not run (a syntax error)
        answer = next((i for i in range(position[gid] - 1, -1, -1) if cells[i]["kind"] == "solution"), None)
        broken = cell_error(result.cells.get(answer) or {}, cells[answer]["source"]) if answer is not None else None
        out, error = end.get("out"), end.get("error")
        text = "\n".join(t for t in (out, error) if isinstance(t, str) and t.strip())
        message = printable(text.strip(), 4000, keep_newlines=True)
        if error and broken is None:
            message += cause_elsewhere(cells, result.cells, end)
        if broken is not None and error:  # the check failed because the answer never ran: say that first
            cause, details = broken
            message = "\n".join([cause.replace("the cell raised", "your answer cell raised"), *details,
                                 "(so the check could not call your function)"])
        elif broken is not None:
            message += f"\n(your answer cell also raised an error after defining the function: {broken[0]})"
        rows.append(CheckRow(gid, points, "autograded", error is None, message or "passed", title))
    # a question checked with the reference for an earlier answer whose own check failed says so
    asked: dict[str, str | None] = {}  # test cell → the function its answer cell defines
    answer = None
    for cell in cells:
        if cell["kind"] == "solution":
            answer = function_of(cell["source"])
        elif cell["kind"] == "check":
            asked[cell["id"]] = answer
    failed = {asked.get(r.question) for r in rows if r.kind == "autograded" and not r.passed}
    for row in rows:
        names = [n for n in replaced.get(row.question, []) if n in failed]
        if names:
            shown = ", ".join(f"`{n}`" for n in names)
            row.message += (f"\n(checked with rlcourse's reference {shown} in place of yours, whose check failed: "
                            "as the grader scores it, a mistake there costs only that question)")
    return CheckReport(lesson, path, rows, notes, result.mode)


def _watched_calls(spec: Path | None, questions: list[GradedQuestion]) -> list[dict[str, str]]:
    """What the grader refuses, watched in the student's answer cells (autograder.harness.forbid):
    the functions the lesson forbids, and rlcourse's references of its questions, which the
    grader withholds. Visible checks comparing with them still reach them."""
    from autograder.withhold import EXCEPTION, reference_targets

    forbidden = load_forbidden(spec)
    calls = forbidden.harness_calls("watch") if forbidden else []
    for target in reference_targets(questions):
        shown = target.replace(":", ".")
        calls.append({"target": target, "error": EXCEPTION, "mode": "watch",
                      "message": f"{shown} is rlcourse's own implementation of a graded answer: the grader withholds "
                                 "it while answers are scored, so an answer that calls it scores 0. Write the "
                                 "function yourself"})
    return calls


def _with_references(cells: list[dict[str, Any]], questions: list[GradedQuestion]
                     ) -> tuple[list[dict[str, Any]], dict[str, list[str]]]:
    """The cells with each test cell carrying, as the grader's scoring does, rlcourse's
    reference for the earlier answers its question may call (the lesson's grading spec says
    which), so a wrong bellman_backup does not make the check of value_iteration fail too;
    and, per test cell, the names replaced. Without a spec (a course of one's own), as is."""
    from autograder.hardened import _helper_names, with_standins
    from autograder.withhold import Withheld, standin

    nothing = Withheld({}, {})  # on the student's own machine the references are public anyway
    standins: dict[str, list[dict[str, Any]]] = {}
    names: dict[str, list[str]] = {}
    for q in questions:
        helpers = _helper_names(q)
        if helpers:
            standins[q.grade_id] = [standin(name, target, nothing) for name, target in helpers]
            names[q.grade_id] = [name for name, _ in helpers]
    return with_standins(cells, standins), names


__all__ = ["CheckReport", "CheckRow", "check_notebook", "find_release"]
