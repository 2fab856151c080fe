"""Hardened grading of one student: sanitise, run in the sandbox, score here, record.

:class:`SandboxRunner` implements the runner protocol of autograder.runner and runs in a
grading worker process (trusted: no student code ever runs in it).

1. Sanitise: the notebook executed is the instructor's *release* (OUT/nbgrader/lessons),
   with only the solution cells' sources taken from the submission (matched by grade_id).
   Locked cells, test cells, points and cell order come from the instructor; differences
   in the submission are reported as tampering, never used. Executed: the setup cells
   before the first question, the solution cells, and the visible part of each test cell
   (its output is the student's visible-check message). Experiment cells are not run.
2. Execute in the sandbox (autograder.sandbox), then call each graded function on the
   hidden cases of the lesson's grading spec (autograder/lessons/<lesson>.py).
3. Score here: decoded plain data against the reference implementation (autograder.spec).
4. Record: gradebook grades (so nbgrader export and the formgrader work, manual answers
   included), an autograded notebook for the formgrader, a feedback page without hidden
   inputs or test code, and per-question statuses for grades.csv.
"""

from __future__ import annotations

import ast
import html
import json
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autograder.config import COURSE_ID, RELEASE_DIR, SOURCE_DIR
from autograder.runner import StudentJob, StudentOutcome
from autograder.sandbox import Limits, Question, run_harness
from autograder.spec import Case, GradedQuestion, Mismatch, Output, decode_output, encode, find_spec, load_spec

FLAGGED = "flagged_reference"
MAX_FAILURES_SHOWN = 3


@dataclass
class _Prepared:
    questions: list[GradedQuestion]
    cases: dict[str, list[Case]]
    encoded: dict[str, list[dict[str, Any]]]


def _source(cell: dict[str, Any]) -> str:
    src = cell.get("source", "")
    return "".join(src) if isinstance(src, list) else str(src)


def _meta(cell: dict[str, Any]) -> dict[str, Any]:
    meta = cell.get("metadata", {})
    nb = meta.get("nbgrader", {}) if isinstance(meta, dict) else {}
    return nb if isinstance(nb, dict) else {}


# --------------------------------------------------------------------------- sanitising


def sanitise(
    release: dict[str, Any], submission: dict[str, Any], source: dict[str, Any] | None = None
) -> tuple[list[dict[str, Any]], list[str]]:
    """The cells to execute (instructor structure, student answers) and tampering notes.

    A locked cell counts as untouched if it equals the release or the instructor's source
    (an instructor's own solution notebook, graded as a check, is not "tampered").
    """
    instructor = {str(_meta(c).get("grade_id")): _source(c) for c in (source or {}).get("cells", [])}
    notes: list[str] = []
    student_cells: dict[str, dict[str, Any]] = {}
    order: list[str] = []
    for cell in submission.get("cells", []):
        if not isinstance(cell, dict):
            continue
        gid = _meta(cell).get("grade_id")
        if isinstance(gid, str):
            if gid in student_cells:
                notes.append(f"cell {gid!r} appears twice; the first copy is used")
                continue
            student_cells[gid] = cell
            order.append(gid)
    release_ids = [str(_meta(c)["grade_id"]) for c in release["cells"] if _meta(c).get("grade_id")]
    unknown = [g for g in order if g not in release_ids]
    if unknown:
        notes.append(f"cells not in the lesson were ignored: {', '.join(unknown[:5])}")
    if [g for g in order if g in release_ids] != [g for g in release_ids if g in student_cells]:
        notes.append("cells were reordered; the lesson's order is used")
    first_graded = next(
        (i for i, c in enumerate(release["cells"]) if _meta(c).get("solution") or _meta(c).get("grade")),
        len(release["cells"]),
    )
    cells: list[dict[str, Any]] = []
    for index, cell in enumerate(release["cells"]):
        meta = _meta(cell)
        gid = meta.get("grade_id")
        theirs = student_cells.get(gid) if gid else None
        if gid and theirs is None:
            notes.append(f"cell {gid!r} was deleted; the lesson's copy is used")
        elif gid and theirs is not None:
            their_meta = _meta(theirs)
            for key in ("points", "grade", "solution", "locked"):
                if their_meta.get(key, meta.get(key)) != meta.get(key):
                    notes.append(f"cell {gid!r}: metadata {key!r} was changed; the lesson's value is used")
                    break
            if theirs.get("cell_type") != cell.get("cell_type"):
                notes.append(f"cell {gid!r}: cell type was changed")
            if not meta.get("solution") and _source(theirs) not in (_source(cell), instructor.get(gid)):
                notes.append(f"locked cell {gid!r} was edited; the lesson's copy is used")
        if cell.get("cell_type") != "code":
            continue
        if meta.get("solution"):
            use_theirs = theirs is not None and theirs.get("cell_type") == "code"
            source = _source(theirs) if use_theirs and theirs is not None else _source(cell)
            cells.append({"id": str(gid), "kind": "solution", "source": source, "index": index})
        elif meta.get("grade"):
            cells.append({"id": str(gid), "kind": "check", "source": _source(cell), "index": index})
        elif index < first_graded:
            cells.append({"id": str(gid or cell.get("id", index)), "kind": "setup", "source": _source(cell),
                          "index": index})
    return cells, notes


# --------------------------------------------------------------------------- integrity


def calls_reference(sources: list[str], function: str) -> bool:
    """Static check: does the student's code reach a same-named function in rlcourse?

    Flags ``from rlcourse... import <function>``, ``<function> = x.<function>`` (an alias
    bound at module level), and inside ``def <function>`` any attribute ``x.<function>`` or
    the string ``"<function>"`` (getattr tricks).
    """
    for source in sources:
        try:
            tree = ast.parse(source)
        except SyntaxError:
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("rlcourse"):
                if any(alias.name in (function, "*") for alias in node.names):
                    return True
            if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == function
                                                    for t in node.targets):
                if any(isinstance(inner, ast.Attribute) and inner.attr == function for inner in ast.walk(node.value)):
                    return True
            if isinstance(node, ast.FunctionDef) and node.name == function:
                for inner in ast.walk(node):
                    if isinstance(inner, ast.Attribute) and inner.attr == function:
                        return True
                    if isinstance(inner, ast.Constant) and inner.value == function:
                        return True
    return False


# --------------------------------------------------------------------------- scoring


def score_question(question: GradedQuestion, cases: list[Case], raw: dict[int, dict[str, Any]]) -> list[str]:
    """Failure messages (empty: the question passed), from the untrusted raw events."""
    failures: list[str] = []
    outputs: list[Output] = []
    for k, case in enumerate(cases):
        out = decode_output(raw.get(k))
        outputs.append(out)
        try:
            case.check(case, out)
        except Mismatch as exc:
            failures.append(str(exc))
        except Exception as exc:  # a malformed value that a check did not anticipate
            failures.append(f"{case.label}: unreadable result ({type(exc).__name__})")
    if not failures and question.final is not None:
        try:
            question.final(cases, outputs)
        except Mismatch as exc:
            failures.append(str(exc))
    return failures


class SandboxRunner:
    """Runner protocol: grade one student with the sandbox and a grading spec."""

    def __init__(self) -> None:
        self._prepared: dict[str, _Prepared] = {}

    def _prepare(self, lesson: str, spec_path: Path) -> _Prepared:
        key = f"{spec_path}:{spec_path.stat().st_mtime_ns}"
        if key not in self._prepared:
            questions = load_spec(spec_path)
            cases = {q.grade_id: q.cases() for q in questions}
            encoded = {
                gid: [
                    {"args": encode(list(c.args)), "kwargs": encode(c.kwargs), "repeat": c.repeat,
                     "report": list(c.report)}
                    for c in cs
                ]
                for gid, cs in cases.items()
            }
            self._prepared[key] = _Prepared(questions, cases, encoded)
        return self._prepared[key]

    def grade(self, job: StudentJob) -> StudentOutcome:
        started = time.monotonic()
        course = Path(job.course_root)
        lesson, sid = job.lesson, job.student_id
        spec_path = Path(job.spec_path) if job.spec_path else find_spec(lesson)
        if spec_path is None:
            return StudentOutcome("error", f"no grading spec for {lesson}")
        prepared = self._prepare(lesson, spec_path)
        release = json.loads((course / RELEASE_DIR / lesson / f"{lesson}.ipynb").read_text(encoding="utf-8"))
        source = json.loads((course / SOURCE_DIR / lesson / f"{lesson}.ipynb").read_text(encoding="utf-8"))
        submitted = course / "submitted" / sid / lesson / f"{lesson}.ipynb"
        submission = json.loads(submitted.read_text(encoding="utf-8"))
        cells, notes = sanitise(release, submission, source)

        functions = [q.reference_name for q in prepared.questions]  # the tripwire: rlcourse names to watch
        limits = Limits(
            step_seconds=float(job.cell_timeout),
            total_seconds=max(30.0, job.student_timeout - 30.0),
            cpu_seconds=int(max(30, job.student_timeout)),
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = run_harness(
                cells,
                [Question(q.grade_id, q.function, prepared.encoded[q.grade_id], list(q.helpers))
                 for q in prepared.questions],
                Path(job.files_dir) if job.files_dir else None,
                functions,
                Path(job.log_path),
                limits,
                job.sandbox,
            )
        sandbox_notes = [str(w.message) for w in caught] + result.notes

        # ---- scores, decided here
        solution_sources = {c["id"]: c["source"] for c in cells if c["kind"] == "solution"}
        scores: dict[str, float] = {}
        statuses: dict[str, str] = {}
        messages: dict[str, str] = {}
        points = {str(_meta(c)["grade_id"]): float(_meta(c).get("points", 0))
                  for c in source["cells"] if _meta(c).get("grade")}
        for q in prepared.questions:
            max_score = points.get(q.grade_id, 0.0)
            problem = result.problems.get(q.grade_id)
            if problem:
                scores[q.grade_id], statuses[q.grade_id] = 0.0, problem
                messages[q.grade_id] = (
                    f"{q.function} ran longer than {job.cell_timeout} s on the grader's inputs"
                    if problem == "timeout"
                    else f"the process stopped while {q.function} ran on the grader's inputs"
                )
                continue
            failures = score_question(q, prepared.cases[q.grade_id], result.cases.get(q.grade_id, {}))
            if failures:
                scores[q.grade_id], statuses[q.grade_id] = 0.0, "failed"
                shown = "; ".join(failures[:MAX_FAILURES_SHOWN])
                more = len(failures) - MAX_FAILURES_SHOWN
                messages[q.grade_id] = shown + (f" (and {more} more)" if more > 0 else "")
            else:
                scores[q.grade_id], statuses[q.grade_id] = max_score, "ok"
                messages[q.grade_id] = "passed the grader's tests"
            static = calls_reference(list(solution_sources.values()), q.reference_name)
            dynamic = q.reference_name in result.tripwire.get(q.grade_id, [])
            if static or dynamic:
                statuses[q.grade_id] = FLAGGED
                how = " and ".join(w for w, on in (("in its code", static), ("while it ran", dynamic)) if on)
                messages[q.grade_id] += (
                    f"; flagged: {q.function} calls rlcourse's reference {q.reference_name} ({how}); "
                    "the instructor will review it"
                )

        visible: dict[str, str] = {}
        for i, cell in enumerate(cells):
            if cell["kind"] == "check":
                end = result.cells.get(i, {})
                text = (end.get("out") or "") + (f"\n{end['error']}" if end.get("error") else "")
                visible[cell["id"]] = text.strip()[:2000]

        _record(course, job, release, submission, scores)
        page = feedback_page(lesson, sid, source, scores, statuses, messages, visible, notes)
        html_path = course / "feedback" / sid / lesson / f"{lesson}.html"
        html_path.parent.mkdir(parents=True, exist_ok=True)
        html_path.write_text(page, encoding="utf-8")
        message = "; ".join(notes + sandbox_notes)
        timed_out = [g for g, s in statuses.items() if s == "timeout"]
        outcome = StudentOutcome("graded", message, timed_out, feedback_html=str(html_path))
        outcome.statuses = statuses
        outcome.seconds = round(time.monotonic() - started, 2)
        return outcome


# --------------------------------------------------------------------------- records


def _record(
    course: Path, job: StudentJob, release: dict[str, Any], submission: dict[str, Any], scores: dict[str, float]
) -> None:
    """Write the gradebook grades and the autograded notebook the formgrader shows."""
    from nbgrader.api import Gradebook

    from autograder._nbgrader import submission_record

    lesson, sid = job.lesson, job.student_id
    theirs = {str(_meta(c).get("grade_id")): c for c in submission.get("cells", []) if isinstance(c, dict)}
    graded_nb = json.loads(json.dumps(release))
    answers: dict[str, bool] = {}  # manual grade_id → did the student change the stub
    stubs = {str(_meta(c).get("grade_id")): _source(c) for c in release["cells"]}
    for cell in graded_nb["cells"]:
        meta = _meta(cell)
        gid = meta.get("grade_id")
        if meta.get("solution") and gid in theirs and theirs[gid].get("cell_type") == cell.get("cell_type"):
            cell["source"] = _source(theirs[gid])
            answers[gid] = cell["source"] != stubs.get(gid)
        elif meta.get("solution"):
            answers[gid] = False
    path = course / "autograded" / sid / lesson / f"{lesson}.ipynb"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(graded_nb, indent=1, ensure_ascii=False), encoding="utf-8")

    with Gradebook(f"sqlite:///{Path(job.db_path).resolve()}", COURSE_ID) as gb:
        record = submission_record(gb, lesson, sid)
        for notebook in record.notebooks:
            for grade in notebook.grades:
                if grade.name in scores:
                    grade.auto_score, grade.needs_manual_grade = scores[grade.name], False
                else:  # manually graded answer: as nbgrader, an unchanged stub scores 0
                    changed = answers.get(grade.name, False)
                    grade.auto_score = None if changed else 0.0
                    grade.needs_manual_grade = changed
                grade.manual_score = None
                grade.extra_credit = None
        gb.db.commit()


def feedback_page(
    lesson: str,
    sid: str,
    source: dict[str, Any],
    scores: dict[str, float],
    statuses: dict[str, str],
    messages: dict[str, str],
    visible: dict[str, str],
    notes: list[str],
) -> str:
    """Per question: passed/failed and why (labels of inputs, never hidden test code)."""
    esc = html.escape
    rows = []
    for cell in source["cells"]:
        meta = _meta(cell)
        if not meta.get("grade"):
            continue
        gid = str(meta["grade_id"])
        max_score = float(meta.get("points", 0))
        if gid in scores:
            verdict = "passed" if statuses[gid] in ("ok", FLAGGED) and scores[gid] >= max_score else "failed"
            detail = messages.get(gid, "")
            if visible.get(gid):
                detail += f"\n\nYour visible check said:\n{visible[gid]}"
            rows.append((gid, f"{scores[gid]:g} / {max_score:g}", f"{verdict} ({statuses[gid]})", detail))
        else:
            rows.append((gid, f"? / {max_score:g}", "graded by hand", ""))
    table = "\n".join(
        f"<tr><td>{esc(g)}</td><td>{esc(s)}</td><td>{esc(v)}</td><td><pre>{esc(d)}</pre></td></tr>"
        for g, s, v, d in rows
    )
    note_html = "".join(f"<li>{esc(n)}</li>" for n in notes)
    total = sum(scores.values())
    return f"""<!DOCTYPE html>
<html lang="en">
<head><meta charset="utf-8"><title>{esc(lesson)} feedback: {esc(sid)}</title>
<style>body {{ font-family: sans-serif; max-width: 60em; margin: 2em auto; }}
td {{ padding: 0.2em 1em; border-bottom: 1px solid #ddd; vertical-align: top; }}
pre {{ white-space: pre-wrap; margin: 0; }}</style></head>
<body>
<h1>{esc(lesson)}: feedback for {esc(sid)}</h1>
<p><strong>Autograded score: {total:g}</strong> (written answers are marked by hand)</p>
{f"<p>Notes about your notebook:</p><ul>{note_html}</ul>" if notes else ""}
<table><tr><th>question</th><th>score</th><th>result</th><th>details</th></tr>
{table}
</table>
</body>
</html>
"""
