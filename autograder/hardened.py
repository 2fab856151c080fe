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

import hashlib
import json
import re
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autograder.config import COURSE_ID, RELEASE_DIR, SOURCE_DIR
from autograder.intake import parse_notebook, printable, read_regular
from autograder.report import (
    VERDICTS,
    QuestionReport,
    Report,
    cause_elsewhere,
    cell_error,
    cell_names,
    lesson_title,
    not_written,
    question_titles,
)
from autograder.runner import StudentJob, StudentOutcome
from autograder.sandbox import HarnessResult, Limits, Question, run_harness
from autograder.spec import (
    DEFAULT_SECRET,
    FORBIDDEN_ERROR,
    Case,
    Forbidden,
    GradedQuestion,
    Mismatch,
    Output,
    decode_output,
    draw_cases,
    encode_case,
    find_spec,
    load_forbidden,
    load_spec,
)
from autograder.withhold import EXCEPTION as WITHHELD
from autograder.withhold import load_rules, standin

FLAGGED = "flagged_reference"
"""A question whose function called a withheld reference implementation: it scores 0."""
FORBIDDEN = "forbidden_call"
"""A question whose function called a function its lesson forbids (autograder.spec.Forbidden): 0."""
MAX_FAILURES_SHOWN = 3
MAX_VISIBLE_TEXT = 2000


@dataclass
class _Prepared:
    questions: list[GradedQuestion]
    cases: dict[str, list[Case]]
    encoded: dict[str, list[dict[str, Any]]]
    standins: dict[str, list[dict[str, Any]]]
    forbidden: Forbidden | None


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
    names = cell_names(release)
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
            notes.append(f"{names.get(gid, gid)} was deleted; the lesson's copy is used")
        elif gid and theirs is not None:
            their_meta = _meta(theirs)
            for key in ("points", "grade", "solution", "locked"):
                if their_meta.get(key, meta.get(key)) != meta.get(key):
                    notes.append(f"{names.get(gid, gid)}: its nbgrader metadata ({key}) was changed; the lesson's "
                                 "is used")
                    break
            if theirs.get("cell_type") != cell.get("cell_type"):
                notes.append(f"{names.get(gid, gid)}: its cell type was changed; the lesson's cell is used")
            if not meta.get("solution") and _source(theirs) not in (_source(cell), instructor.get(gid)):
                notes.append(f"{names.get(gid, gid)} (a locked cell) was edited; the lesson's copy is used")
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


def failed_cases(question: GradedQuestion, cases: list[Case], raw: dict[int, dict[str, Any]]
                 ) -> list[tuple[Case | None, Output | None, str]]:
    """(case, what it produced, the message) of every failed case, from the untrusted raw
    payloads; then the question's check across cases, if every case passed (case None)."""
    failures: list[tuple[Case | None, Output | None, str]] = []
    outputs: list[Output] = []
    for k, case in enumerate(cases):
        out = decode_output(raw.get(k))
        outputs.append(out)
        try:
            case.check(case, out)
        except Mismatch as exc:
            failures.append((case, out, str(exc)))
        except Exception as exc:  # a malformed value that a check did not anticipate
            failures.append((case, out, f"{case.label}: unreadable result ({type(exc).__name__})"))
    if not failures and question.final is not None:
        try:
            question.final(cases, outputs)
        except Mismatch as exc:
            failures.append((None, None, str(exc)))
    return failures


def score_question(question: GradedQuestion, cases: list[Case], raw: dict[int, dict[str, Any]]) -> list[str]:
    """Failure messages (empty: the question passed), from the untrusted raw payloads."""
    return [message for _, _, message in failed_cases(question, cases, raw)]


def used_reference(raw: dict[int, dict[str, Any]]) -> bool:
    """Did a hidden case end in a withheld reference (autograder.withhold)?"""
    return any(isinstance(event, dict) and event.get("error") == WITHHELD for event in raw.values())


def used_forbidden(raw: dict[int, dict[str, Any]]) -> bool:
    """Did a hidden case end in a function the lesson forbids (autograder.harness.forbid)?"""
    return any(isinstance(event, dict) and event.get("error") == FORBIDDEN_ERROR for event in raw.values())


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
        scored.add(q.function)


class SandboxRunner:
    """Runner protocol: grade one student with the sandbox and a grading spec."""

    def __init__(self) -> None:
        self._prepared: dict[str, _Prepared] = {}

    def _prepare(self, spec_path: Path, view: Path | None, secret: str, lesson: str) -> _Prepared:
        key = f"{spec_path}:{spec_path.stat().st_mtime_ns}:{view}:{hashlib.sha256(secret.encode()).hexdigest()}"
        if key not in self._prepared:
            questions = load_spec(spec_path)
            check_helpers(questions)
            cases = {q.grade_id: draw_cases(q, secret, lesson) for q in questions}
            encoded = {gid: [encode_case(c) for c in cs] for gid, cs in cases.items()}
            rules = load_rules(view) if view is not None else None
            standins = {
                q.grade_id: [standin(name, target, rules) for name, target in _helper_names(q)] if rules else []
                for q in questions
            }
            self._prepared[key] = _Prepared(questions, cases, encoded, standins, load_forbidden(spec_path))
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
        prepared = self._prepare(spec_path, view, job.secret or DEFAULT_SECRET, lesson)
        forbidden = prepared.forbidden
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
                                 fonts=fonts, forbidden=forbidden.harness_calls("block") if forbidden else None)
        sandbox_notes = [str(w.message) for w in caught] + result.notes

        # ---- scores, decided here, and the cause of each verdict
        scores: dict[str, float] = {}
        statuses: dict[str, str] = {}
        points = {str(_meta(c)["grade_id"]): float(_meta(c).get("points", 0))
                  for c in source["cells"] if _meta(c).get("grade")}
        titles = question_titles(source)
        context = _Context(cells, result, _answer_cells(cells, prepared.questions), titles, float(job.cell_timeout),
                           forbidden)
        reports: dict[str, QuestionReport] = {}
        for q in prepared.questions:
            reports[q.grade_id] = _decide(q, prepared.cases[q.grade_id], context, points.get(q.grade_id, 0.0))
            scores[q.grade_id], statuses[q.grade_id] = reports[q.grade_id].score or 0.0, reports[q.grade_id].status

        # ---- the visible checks' own words, for what did not pass (never with hidden inputs)
        failing = [i for i, c in enumerate(cells) if c["kind"] == "check" and statuses.get(c["id"], "ok") != "ok"]
        left = budget - (time.monotonic() - started)
        if failing and left > 10:
            explain = Limits(step_seconds=float(job.cell_timeout), total_seconds=left,
                             cpu_seconds=int(max(30, left)))
            upto = cells[: failing[-1] + 1]  # nothing after the last check that has something to explain
            upto = with_standins(upto, prepared.standins)  # as scored: an earlier wrong answer is not this one's
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                shown = run_harness(upto, [], files, Path(job.log_path), explain, job.sandbox, fonts=fonts,
                                    forbidden=forbidden.harness_calls("watch") if forbidden else None,
                                    questions_file=spec_path)
            for gid, text in _visible_text(upto, shown).items():
                if gid in reports and text and statuses.get(gid) != "ok" and gid not in context.broken:
                    reports[gid].details.append(f"What your visible check says, on its own inputs:\n{text}")

        report = Report(lesson, lesson_title(source, lesson), sid, [], notes)
        for cell in source["cells"]:
            meta = _meta(cell)
            gid = str(meta.get("grade_id"))
            if not meta.get("grade"):
                continue
            if gid in reports:
                report.questions.append(reports[gid])
            else:  # a written answer: graded by hand (an unchanged stub scores 0, as in nbgrader)
                changed = answers.changed.get(gid, False)
                report.questions.append(QuestionReport(
                    gid, titles.get(gid, gid), "manual", points.get(gid, 0.0), None if changed else 0.0,
                    "needs_manual_grading" if changed else "no_response",
                    "your answer will be graded by hand" if changed else "you did not answer this question"))

        _record(course, job, release, answers, scores, report)
        message = "; ".join(notes + [printable(n, 300) for n in sandbox_notes])
        timed_out = [g for g, s in statuses.items() if s == "timeout"]
        outcome = StudentOutcome("graded", message, timed_out)
        outcome.statuses = statuses
        outcome.report = report.to_dict()
        outcome.seconds = round(time.monotonic() - started, 2)
        return outcome


@dataclass
class _Context:
    """What explaining a question's verdict needs from the scoring run."""

    cells: list[dict[str, Any]]
    result: HarnessResult
    answer_cell: dict[str, int]
    """grade_id → index (in ``cells``) of the answer cell that defines the question's function."""
    titles: dict[str, str]
    cell_timeout: float
    forbidden: Forbidden | None = None
    broken: set[str] = field(default_factory=set)
    """Questions whose answer cell did not run (their cause says why; nothing else to add)."""

    def line(self, cell_id: str, line: int) -> str:
        for cell in self.cells:
            if cell["id"] == cell_id:
                lines = cell["source"].split("\n")
                return lines[line - 1] if 0 < line <= len(lines) else ""
        return ""

    def place(self, where: tuple[str, int] | None, own: str) -> str:
        """``at line 4 of your answer`` / ``… of your answer for <title>`` / ``""``."""
        if where is None:
            return ""
        cell_id, line = where
        if cell_id == own:
            return f" at line {line} of your answer"
        others = {self.cells[i]["id"]: gid for gid, i in self.answer_cell.items()}
        if cell_id in others:
            return f" at line {line} of your answer for {self.titles.get(others[cell_id], cell_id)}"
        return f" at line {line} of a cell of the lesson"


def _answer_cells(cells: list[dict[str, Any]], questions: list[GradedQuestion]) -> dict[str, int]:
    out = {}
    for q in questions:
        pattern = re.compile(rf"^def\s+{re.escape(q.function)}\s*\(", re.M)
        for i, cell in enumerate(cells):
            if cell["kind"] == "solution" and pattern.search(cell["source"]):
                out[q.grade_id] = i
                break
    return out


def _cell_failure(context: _Context, index: int) -> tuple[str, list[str]] | None:
    """(cause, details) when the answer cell at ``index`` did not run in the scoring run."""
    found = cell_error(context.result.cells.get(index) or {}, context.cells[index]["source"])
    if found is None:
        return None
    cause, details = found
    return cause.replace("the cell raised", "your answer cell raised") + ", so the function was never defined", details


def _decide(q: GradedQuestion, cases: list[Case], context: _Context, max_score: float) -> QuestionReport:
    """The score, status and cause of one question from the scoring run."""
    result = context.result
    title = context.titles.get(q.grade_id, q.grade_id)
    function = q.function
    index = context.answer_cell.get(q.grade_id)
    own = context.cells[index]["id"] if index is not None else ""
    report = QuestionReport(q.grade_id, title, "autograded", max_score, 0.0, "failed", answer_cell=own)
    helpers = [name for name, _ in _helper_names(q)]
    if helpers:
        names = ", ".join(f"`{h}`" for h in helpers)
        standin = (f"scored with rlcourse's reference {names} in place of yours, so a mistake there costs "
                   "only its own question")
    problem = result.problems.get(q.grade_id)
    raw = result.cases.get(q.grade_id, {})
    missing = next((c.label for k, c in enumerate(cases) if k not in raw), "")
    cell = _cell_failure(context, index) if index is not None else None
    undefined = bool(raw) and all(isinstance(e, dict) and e.get("error") == "NameError" and not e.get("where")
                                  for e in raw.values())
    if cell is not None and (undefined or problem == "not_started"):
        report.cause, report.details = cell  # the function was never defined: that is the cause
        context.broken.add(q.grade_id)
    elif context.forbidden is not None and used_forbidden(raw):
        report.status = FORBIDDEN
        report.cause = (f"{function} called a function this lesson does not allow in graded functions "
                        f"({context.forbidden.named()}): {context.forbidden.rule}. The question scores 0")
    elif used_reference(raw):
        report.status = FLAGGED
        report.cause = (f"{function} called rlcourse's own implementation, which is withheld while answers are "
                        "scored, so the question scores 0: write the function yourself")
    elif problem == "timeout":
        report.status = "timeout"
        report.cause = f"{function} did not return within {context.cell_timeout:g} s on the grader's input: {missing}"
    elif problem == "crashed":
        report.status = "crashed"
        report.cause = (f"{function} ended the grader's process on the input: {missing} (os._exit, a crash, or "
                        "running out of memory)")
    elif problem == "not_started":
        report.status = "crashed"
        report.cause = "the grader could not run your notebook as far as this question (see the notes above)"
    else:
        failures = failed_cases(q, cases, raw)
        if not failures:
            report.score, report.status = max_score, "ok"
            report.cause = f"passed all {len(cases)} of the grader's inputs"
            if helpers:
                report.details.append(standin)
            return report
        if cell is not None:  # the function was defined, then the cell went on and failed
            report.details.append(f"(also: {cell[0].removesuffix(', so the function was never defined')})")
        if q.partial and all(c is not None for c, _, _ in failures):
            passed = len(cases) - len(failures)
            report.score = round(max_score * passed / len(cases), 6)
            report.status = "partial" if passed else "failed"
        case, out, message = failures[0]
        if out is not None and out.error == "NameError" and out.where is None:
            report.cause = f"{function} is not defined: your answer cell must define a function of that name"
        elif out is not None and out.error == "NotImplementedError":
            report.cause = not_written(function)
        elif out is not None and out.error and case is not None:
            report.cause = (f"{function} raised {out.error} on the grader's input: {case.label}"
                            f"{context.place(out.where, own)}")
            if out.where and context.line(*out.where).strip():
                report.details.append(printable(context.line(*out.where).strip(), 300))
            report.details.append("(its message is not shown: it could quote the grader's inputs; "
                                  "your visible check shows it for its own inputs)")
        else:
            report.cause = f"wrong answer: {message}"
        if len(failures) > 1:
            others = list(dict.fromkeys(m for _, _, m in failures[1:] if m != message and "raised" not in m))
            report.details.append(f"{len(failures)} of the grader's {len(cases)} inputs failed"
                                  + (": also " + "; ".join(others[:MAX_FAILURES_SHOWN]) if others else "")
                                  + (" …" if len(others) > MAX_FAILURES_SHOWN else ""))
    if helpers and report.status == "failed":
        report.details.append(standin)
    return report


def with_standins(cells: list[dict[str, Any]], standins: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """``cells`` with each test cell carrying its question's stand-ins (a visible check then
    tests the function as the grader scores it, with the reference for an earlier answer)."""
    return [dict(c, standins=standins[c["id"]]) if c["kind"] == "check" and standins.get(c["id"]) else c
            for c in cells]


def _visible_text(cells: list[dict[str, Any]], result: HarnessResult) -> dict[str, str]:
    visible: dict[str, str] = {}
    for i, cell in enumerate(cells):
        if cell["kind"] == "check":
            end = result.cells.get(i, {})
            out, error = end.get("out"), end.get("error")
            text = (out if isinstance(out, str) else "") + (f"\n{error}" if isinstance(error, str) else "")
            text = printable(text.strip(), MAX_VISIBLE_TEXT, keep_newlines=True)
            visible[cell["id"]] = text + (cause_elsewhere(cells, result.cells, end) if error else "")
    return visible


# --------------------------------------------------------------------------- records


def sanitised_markdown(text: str) -> str:
    """Student markdown as the formgrader may render it in the instructor's browser: HTML that
    could run script escaped (nbconvert's SanitizeHTML, the preprocessor made for this)."""
    from nbconvert.preprocessors.sanitize import SanitizeHTML

    return SanitizeHTML().sanitize_html_tags(text)


def sanitised_outputs(outputs: list[Any]) -> list[dict[str, Any]]:
    """A cell's outputs as the formgrader may render them: HTML and markdown sanitised,
    JavaScript, SVG and other active types dropped (nbconvert's SanitizeHTML)."""
    import nbformat
    from nbconvert.preprocessors.sanitize import SanitizeHTML

    try:
        nodes = [nbformat.from_dict(o) for o in outputs if isinstance(o, dict) and "output_type" in o]
        return [dict(o) for o in SanitizeHTML().sanitize_code_outputs(nodes)]
    except Exception:  # an output too odd to sanitise is not kept
        return [{"output_type": "stream", "name": "stdout", "text": "(an output the grader could not show)\n"}]


def _grader_output(q: QuestionReport) -> dict[str, Any]:
    points = "?" if q.score is None else f"{q.score:g}"
    text = "\n".join([f"[grader] {q.title}: {points} / {q.max_score:g}, {VERDICTS.get(q.status, q.status)}",
                      q.cause, *q.details])
    return {"output_type": "stream", "name": "stdout", "text": text.rstrip() + "\n"}


def _record(course: Path, job: StudentJob, release: dict[str, Any], answers: Answers,
            scores: dict[str, float], report: Report) -> None:
    """Write the gradebook grades and the autograded notebook the formgrader shows: the release
    with the student's answers (exactly those that were executed), the outputs the student saw
    (sanitised) and, under each test cell, what the grader decided."""
    from nbgrader.api import Gradebook

    from autograder._nbgrader import submission_record

    lesson, sid = job.lesson, job.student_id
    graded_nb = json.loads(json.dumps(release))
    theirs: dict[str, Any] = {}
    outputs_file = Path(job.outputs_path) if job.outputs_path else None
    if outputs_file is not None and outputs_file.is_file():
        theirs = json.loads(outputs_file.read_text(encoding="utf-8"))
    by_id = {q.grade_id: q for q in report.questions}
    for cell in graded_nb["cells"]:
        meta = _meta(cell)
        gid = meta.get("grade_id")
        if meta.get("solution") and gid in answers.sources:
            text = answers.sources[gid]
            cell["source"] = text if cell.get("cell_type") == "code" else sanitised_markdown(text)
        if cell.get("cell_type") != "code":
            continue
        seen = theirs.get(str(gid)) if gid else theirs.get(str(cell.get("id")))
        cell["outputs"] = sanitised_outputs(seen) if isinstance(seen, list) else []
        if meta.get("grade") and gid in by_id:
            cell["outputs"].append(_grader_output(by_id[gid]))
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
