"""Hardened grading of one student: sanitise, run in the sandbox, score here, record.

:class:`SandboxRunner` implements the runner protocol of autograder.runner and runs in a
grading worker process (trusted: no student code ever runs in it).

1. Sanitise: the notebook executed is the instructor's *release* (OUT/nbgrader/lessons),
   with only the solution cells' sources taken from the submission (matched by grade_id).
   Locked cells, test cells, points and cell order come from the instructor; differences
   in the submission are reported as tampering, never used. Executed: the setup cells
   before the first question, the solution cells, and the test cells. Experiment cells are
   not run. The same answers (:class:`Answers`) are what the autograded notebook shows.
2. Score, in the sandbox (autograder.sandbox) with the *scoring view* of rlcourse
   (autograder.withhold: no reference implementation, and no visible check, is there to be
   called): the cells, then each graded function on the hidden cases of the lesson's
   grading spec (autograder/lessons/<lesson>.py).
3. Decide here: decoded plain data against the reference implementation (autograder.spec).
4. Explain: when a question did not pass, the same cells run once more with the real
   rlcourse and no hidden inputs, so the feedback can quote what the visible checks say.
5. Record: gradebook grades (so nbgrader export and the formgrader work, manual answers
   included), an autograded notebook for the formgrader (student markdown sanitised), a
   feedback page without hidden inputs or test code, and per-question statuses for
   grades.csv.
"""

from __future__ import annotations

import html
import json
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autograder.config import COURSE_ID, RELEASE_DIR, SOURCE_DIR
from autograder.intake import parse_notebook, printable, read_regular
from autograder.runner import StudentJob, StudentOutcome
from autograder.sandbox import HarnessResult, Limits, Question, run_harness
from autograder.spec import Case, GradedQuestion, Mismatch, Output, decode_output, encode, find_spec, load_spec
from autograder.withhold import EXCEPTION as WITHHELD
from autograder.withhold import load_rules, standin

FLAGGED = "flagged_reference"
"""A question whose function called a withheld reference implementation: it scores 0."""
MAX_FAILURES_SHOWN = 3
MAX_VISIBLE_TEXT = 2000


@dataclass
class _Prepared:
    questions: list[GradedQuestion]
    cases: dict[str, list[Case]]
    encoded: dict[str, list[dict[str, Any]]]
    standins: dict[str, list[dict[str, Any]]]


def _source(cell: dict[str, Any]) -> str:
    src = cell.get("source", "")
    return "".join(src) if isinstance(src, list) else str(src)


def _meta(cell: dict[str, Any]) -> dict[str, Any]:
    meta = cell.get("metadata", {})
    nb = meta.get("nbgrader", {}) if isinstance(meta, dict) else {}
    return nb if isinstance(nb, dict) else {}


# --------------------------------------------------------------------------- sanitising


@dataclass
class Answers:
    """The student's answer per solution cell of the release, as executed and as shown."""

    sources: dict[str, str] = field(default_factory=dict)
    """grade_id → the source used (the student's, or the lesson's stub where the student's cell
    is missing or of another type)."""
    changed: dict[str, bool] = field(default_factory=dict)
    """grade_id → did the student change the stub (a manual answer left as the stub scores 0)."""


def sanitise(
    release: dict[str, Any], submission: dict[str, Any], source: dict[str, Any] | None = None
) -> tuple[list[dict[str, Any]], list[str], Answers]:
    """The cells to execute (instructor structure, student answers), tampering notes, and the
    answers themselves.

    A locked cell counts as untouched if it equals the release or the instructor's source
    (an instructor's own solution notebook, graded as a check, is not "tampered"). Notes
    quote the student's grade ids escaped (autograder.intake.printable).
    """
    instructor = {str(_meta(c).get("grade_id")): _source(c) for c in (source or {}).get("cells", [])}
    notes: list[str] = []
    student_cells: dict[str, dict[str, Any]] = {}
    order: list[str] = []
    for cell in submission.get("cells", []):
        if not isinstance(cell, dict):
            continue
        gid = _meta(cell).get("grade_id")
        if isinstance(gid, str) and gid not in student_cells:  # intake refuses duplicates
            student_cells[gid] = cell
            order.append(gid)
    release_ids = [str(_meta(c)["grade_id"]) for c in release["cells"] if _meta(c).get("grade_id")]
    unknown = [g for g in order if g not in release_ids]
    if unknown:
        notes.append(f"cells not in the lesson were ignored: {', '.join(printable(g, 40) for g in unknown[:5])}")
    if [g for g in order if g in release_ids] != [g for g in release_ids if g in student_cells]:
        notes.append("cells were reordered; the lesson's order is used")
    first_graded = next(
        (i for i, c in enumerate(release["cells"]) if _meta(c).get("solution") or _meta(c).get("grade")),
        len(release["cells"]),
    )
    cells: list[dict[str, Any]] = []
    answers = Answers()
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
                notes.append(f"cell {gid!r}: cell type was changed; the lesson's cell is used")
            if not meta.get("solution") and _source(theirs) not in (_source(cell), instructor.get(gid)):
                notes.append(f"locked cell {gid!r} was edited; the lesson's copy is used")
        if meta.get("solution"):
            usable = theirs is not None and theirs.get("cell_type") == cell.get("cell_type")
            answers.sources[str(gid)] = _source(theirs) if usable and theirs is not None else _source(cell)
            answers.changed[str(gid)] = answers.sources[str(gid)] != _source(cell)
        if cell.get("cell_type") != "code":
            continue
        if meta.get("solution"):
            cells.append({"id": str(gid), "kind": "solution", "source": answers.sources[str(gid)], "index": index})
        elif meta.get("grade"):
            cells.append({"id": str(gid), "kind": "check", "source": _source(cell), "index": index})
        elif index < first_graded:
            cells.append({"id": str(gid or cell.get("id", index)), "kind": "setup", "source": _source(cell),
                          "index": index})
    return cells, notes, answers


# --------------------------------------------------------------------------- scoring


def score_question(question: GradedQuestion, cases: list[Case], raw: dict[int, dict[str, Any]]) -> list[str]:
    """Failure messages (empty: the question passed), from the untrusted raw payloads."""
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


def used_reference(raw: dict[int, dict[str, Any]]) -> bool:
    """Did a hidden case end in a withheld reference (autograder.withhold)?"""
    return any(isinstance(event, dict) and event.get("error") == WITHHELD for event in raw.values())


def _helper_names(question: GradedQuestion) -> list[tuple[str, str]]:
    """(notebook name, ``module:attr``) of each stand-in of ``question``."""
    out = []
    for item in question.helpers:
        name, _, target = str(item).rpartition("=")
        out.append((name or target.partition(":")[2], target))
    return out


def check_helpers(questions: list[GradedQuestion]) -> None:
    """A stand-in may only replace the function of an earlier question: it is the reference
    itself, so it must not be within reach before that function has been scored."""
    scored: set[str] = set()
    for q in questions:
        for name, target in _helper_names(q):
            if name not in scored:
                raise ValueError(f"{q.grade_id}: the stand-in for {name!r} ({target}) is not the function of an "
                                 "earlier question")
        scored.add(q.function.removeprefix("grader_"))
        scored.add(q.function)


class SandboxRunner:
    """Runner protocol: grade one student with the sandbox and a grading spec."""

    def __init__(self) -> None:
        self._prepared: dict[str, _Prepared] = {}

    def _prepare(self, spec_path: Path, view: Path | None) -> _Prepared:
        key = f"{spec_path}:{spec_path.stat().st_mtime_ns}:{view}"
        if key not in self._prepared:
            questions = load_spec(spec_path)
            check_helpers(questions)
            cases = {q.grade_id: q.cases() for q in questions}
            encoded = {
                gid: [
                    {"args": encode(list(c.args)), "kwargs": encode(c.kwargs), "repeat": c.repeat,
                     "report": list(c.report)}
                    for c in cs
                ]
                for gid, cs in cases.items()
            }
            rules = load_rules(view) if view is not None else None
            standins = {
                q.grade_id: [standin(name, target, rules) for name, target in _helper_names(q)] if rules else []
                for q in questions
            }
            self._prepared[key] = _Prepared(questions, cases, encoded, standins)
        return self._prepared[key]

    def grade(self, job: StudentJob) -> StudentOutcome:
        started = time.monotonic()
        course = Path(job.course_root)
        lesson, sid = job.lesson, job.student_id
        spec_path = Path(job.spec_path) if job.spec_path else find_spec(lesson)
        if spec_path is None:
            return StudentOutcome("error", f"no grading spec for {lesson}")
        view = Path(job.view_dir) / "rlcourse" if job.view_dir else None
        fonts = Path(job.view_dir) / "fonts" if job.view_dir and (Path(job.view_dir) / "fonts").is_dir() else None
        prepared = self._prepare(spec_path, view)
        release = json.loads((course / RELEASE_DIR / lesson / f"{lesson}.ipynb").read_text(encoding="utf-8"))
        source = json.loads((course / SOURCE_DIR / lesson / f"{lesson}.ipynb").read_text(encoding="utf-8"))
        submitted = course / "submitted" / sid / lesson / f"{lesson}.ipynb"
        submission = parse_notebook(read_regular(submitted, 1 << 30, "the submitted notebook"))
        cells, notes, answers = sanitise(release, submission, source)

        budget = max(30.0, job.student_timeout - 30.0)
        limits = Limits(step_seconds=float(job.cell_timeout), total_seconds=budget,
                        cpu_seconds=int(max(30, job.student_timeout)))
        files = Path(job.files_dir) if job.files_dir else None
        questions = [Question(q.grade_id, q.function, prepared.encoded[q.grade_id], prepared.standins[q.grade_id])
                     for q in prepared.questions]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = run_harness(cells, questions, files, Path(job.log_path), limits, job.sandbox, view=view,
                                 fonts=fonts)
        sandbox_notes = [str(w.message) for w in caught] + result.notes

        # ---- scores, decided here
        scores: dict[str, float] = {}
        statuses: dict[str, str] = {}
        messages: dict[str, str] = {}
        points = {str(_meta(c)["grade_id"]): float(_meta(c).get("points", 0))
                  for c in source["cells"] if _meta(c).get("grade")}
        for q in prepared.questions:
            scores[q.grade_id], statuses[q.grade_id], messages[q.grade_id] = _decide(
                q, prepared.cases[q.grade_id], result, points.get(q.grade_id, 0.0), job.cell_timeout)

        # ---- the visible checks' own words, for what did not pass (never with hidden inputs)
        visible: dict[str, str] = {}
        failing = [i for i, c in enumerate(cells) if c["kind"] == "check" and statuses.get(c["id"], "ok") != "ok"]
        left = budget - (time.monotonic() - started)
        if failing and left > 10:
            explain = Limits(step_seconds=float(job.cell_timeout), total_seconds=left,
                             cpu_seconds=int(max(30, left)))
            upto = cells[: failing[-1] + 1]  # nothing after the last check that has something to explain
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                shown = run_harness(upto, [], files, Path(job.log_path), explain, job.sandbox, fonts=fonts)
            visible = _visible_text(upto, shown)

        _record(course, job, release, answers, scores)
        page = feedback_page(lesson, sid, source, scores, statuses, messages, visible, notes)
        html_path = course / "feedback" / sid / lesson / f"{lesson}.html"
        html_path.parent.mkdir(parents=True, exist_ok=True)
        html_path.write_text(page, encoding="utf-8")
        message = "; ".join(notes + [printable(n, 300) for n in sandbox_notes])
        timed_out = [g for g, s in statuses.items() if s == "timeout"]
        outcome = StudentOutcome("graded", message, timed_out, feedback_html=str(html_path))
        outcome.statuses = statuses
        outcome.seconds = round(time.monotonic() - started, 2)
        return outcome


def _decide(q: GradedQuestion, cases: list[Case], result: HarnessResult, max_score: float,
            cell_timeout: float) -> tuple[float, str, str]:
    """(score, status, message) of one question from the scoring run."""
    problem = result.problems.get(q.grade_id)
    raw = result.cases.get(q.grade_id, {})
    if used_reference(raw):
        return 0.0, FLAGGED, (
            f"{q.function} called rlcourse's own implementation, which is withheld while answers are scored, so "
            "the question scores 0: write the function yourself")
    if problem == "timeout":
        return 0.0, "timeout", f"{q.function} ran longer than {cell_timeout:g} s on the grader's inputs"
    if problem == "crashed":
        return 0.0, "crashed", f"the process stopped while {q.function} ran on the grader's inputs"
    if problem == "not_started":
        return 0.0, "crashed", ("the grader could not run your notebook as far as the questions (see the notes; "
                                "run `rlcourse check` on it)")
    failures = score_question(q, cases, raw)
    if failures:
        shown = "; ".join(failures[:MAX_FAILURES_SHOWN])
        more = len(failures) - MAX_FAILURES_SHOWN
        return 0.0, "failed", shown + (f" (and {more} more)" if more > 0 else "")
    return max_score, "ok", "passed the grader's tests"


def _visible_text(cells: list[dict[str, Any]], result: HarnessResult) -> dict[str, str]:
    visible: dict[str, str] = {}
    for i, cell in enumerate(cells):
        if cell["kind"] == "check":
            end = result.cells.get(i, {})
            out, error = end.get("out"), end.get("error")
            text = (out if isinstance(out, str) else "") + (f"\n{error}" if isinstance(error, str) else "")
            visible[cell["id"]] = printable(text.strip(), MAX_VISIBLE_TEXT, keep_newlines=True)
    return visible


# --------------------------------------------------------------------------- records


def sanitised_markdown(text: str) -> str:
    """Student markdown as the formgrader may render it in the instructor's browser: HTML that
    could run script escaped (nbconvert's SanitizeHTML, the preprocessor made for this)."""
    from nbconvert.preprocessors.sanitize import SanitizeHTML

    return SanitizeHTML().sanitize_html_tags(text)


def _record(course: Path, job: StudentJob, release: dict[str, Any], answers: Answers,
            scores: dict[str, float]) -> None:
    """Write the gradebook grades and the autograded notebook the formgrader shows: the release
    with the student's answers, exactly those that were executed."""
    from nbgrader.api import Gradebook

    from autograder._nbgrader import submission_record

    lesson, sid = job.lesson, job.student_id
    graded_nb = json.loads(json.dumps(release))
    for cell in graded_nb["cells"]:
        gid = _meta(cell).get("grade_id")
        if _meta(cell).get("solution") and gid in answers.sources:
            text = answers.sources[gid]
            cell["source"] = text if cell.get("cell_type") == "code" else sanitised_markdown(text)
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
                    changed = answers.changed.get(grade.name, False)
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
            verdict = "passed" if statuses[gid] == "ok" and scores[gid] >= max_score else "failed"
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
