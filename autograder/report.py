"""What a student is told: one report per submission, rendered as the feedback page.

The grading worker decides, per question, a score and *one* verdict whose first line is the
true cause (a syntax error with its line and caret, the exception and the line it came from,
the input whose values were wrong, the time limit), and stores that as plain data
(:class:`Report`) in the student's record. The page is rendered from the record by the
orchestrator, at the end of every run, with what the gradebook holds then: points and
comments entered by hand in the formgrader show up on the next run (or ``rlcourse feedback``)
without grading anything again.

Everything quoted from the student's notebook is escaped; nothing quotes the grader's hidden
inputs or test code (autograder.spec says why the messages cannot carry them).
"""

from __future__ import annotations

import ast
import html
import re
from dataclasses import asdict, dataclass, field
from typing import Any

VERDICTS = {
    "ok": "passed",
    "failed": "wrong answer",
    "partial": "partly right",
    "timeout": "ran out of time",
    "crashed": "stopped the grader's process",
    "flagged_reference": "used rlcourse's own implementation",
    "forbidden_call": "called a function the lesson forbids",
    "needs_manual_grading": "to be graded by hand",
    "no_response": "not answered",
    "graded_by_hand": "graded by hand",
}


@dataclass
class QuestionReport:
    grade_id: str
    title: str
    kind: str
    """``autograded`` (a test cell) or ``manual`` (a written answer)."""
    max_score: float
    score: float | None
    """None: not graded yet (a written answer waiting for the instructor)."""
    status: str
    cause: str = ""
    """The first thing the student should read: why it passed or failed."""
    details: list[str] = field(default_factory=list)
    """More, in order: other inputs that failed, what the visible check said, stand-ins used."""
    comment: str = ""
    """The instructor's comment (from the gradebook)."""
    answer_cell: str = ""
    """The grade_id of the answer cell an autograded question calls (comments are kept there)."""


@dataclass
class Report:
    lesson: str
    title: str
    student_id: str
    questions: list[QuestionReport]
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Report:
        return cls(**{**data, "questions": [QuestionReport(**q) for q in data["questions"]]})

    def totals(self) -> dict[str, tuple[float, float]]:
        """``autograded`` / ``manual`` / ``total`` → (points so far, points possible)."""
        out = {}
        for kind in ("autograded", "manual"):
            qs = [q for q in self.questions if q.kind == kind]
            out[kind] = (sum(q.score or 0.0 for q in qs), sum(q.max_score for q in qs))
        out["total"] = (out["autograded"][0] + out["manual"][0], out["autograded"][1] + out["manual"][1])
        return out

    def waiting(self) -> float:
        """Points of written answers not graded yet."""
        return sum(q.max_score for q in self.questions if q.kind == "manual" and q.score is None)


# --------------------------------------------------------------------------- titles


def _plain(markdown: str) -> str:
    text = re.sub(r"[*_`#$]", "", markdown).strip()
    return re.sub(r"\s+", " ", text).rstrip(".:")


def function_of(source: str) -> str | None:
    """The first function a cell defines (found even when the cell does not parse)."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        match = re.search(r"^def\s+(\w+)", source, re.M)
        return match.group(1) if match else None
    names = [n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    return names[0] if names else None


def _meta(cell: dict[str, Any]) -> dict[str, Any]:
    meta = cell.get("metadata", {}).get("nbgrader", {})
    return meta if isinstance(meta, dict) else {}


def _source(cell: dict[str, Any]) -> str:
    src = cell.get("source", "")
    return "".join(src) if isinstance(src, list) else str(src)


def lesson_title(nb: dict[str, Any], lesson: str) -> str:
    for cell in nb.get("cells", []):
        if cell.get("cell_type") == "markdown":
            for line in _source(cell).splitlines():
                if line.startswith("# "):
                    return _plain(line)
    return lesson


def question_titles(nb: dict[str, Any]) -> dict[str, str]:
    """grade_id → a title a student recognises: the section heading and the function asked
    for (``2. The Bellman backup: bellman_backup``), or a written question's own heading
    (``Question 1 (2 points, written)``)."""
    titles: dict[str, str] = {}
    section, function, prompt = "", None, ""
    for cell in nb.get("cells", []):
        meta, source = _meta(cell), _source(cell)
        if cell.get("cell_type") == "markdown" and not meta.get("solution"):
            heads = [line for line in source.splitlines() if line.startswith("#")]
            if heads:
                section = _plain(heads[-1])
            first = source.strip().splitlines()[0] if source.strip() else ""
            bold = re.match(r"\*\*(.+?)\*\*", first)
            prompt = _plain(bold.group(1)) if bold else _plain(first) if first.startswith("#") else ""
            continue
        if meta.get("solution") and cell.get("cell_type") == "code":
            function = function_of(source)
        gid = meta.get("grade_id")
        if not meta.get("grade") or not isinstance(gid, str):
            continue
        if meta.get("solution"):  # a written answer (or a graded answer cell)
            titles[gid] = prompt or (f"{section}: written answer" if section else gid)
        else:
            titles[gid] = f"{section}: {function}" if section and function else section or function or gid
    return titles


def cell_names(nb: dict[str, Any]) -> dict[str, str]:
    """grade_id → how a note about that cell names it for a student: the test of a question,
    the answer to it, or another locked cell of a section."""
    titles = question_titles(nb)
    names: dict[str, str] = {}
    pending: list[str] = []
    for cell in nb.get("cells", []):
        meta, gid = _meta(cell), _meta(cell).get("grade_id")
        if not isinstance(gid, str):
            continue
        if meta.get("grade") and not meta.get("solution"):
            names[gid] = f"the test cell of {titles.get(gid, gid)}"
            for answer in pending:  # the answer cells before a test answer its question
                names[answer] = f"your answer cell for {titles.get(gid, gid)}"
            pending = []
        elif meta.get("solution") and not meta.get("grade"):
            pending.append(gid)
        elif gid in titles:
            names[gid] = f"your answer to {titles[gid]}"
        else:
            names[gid] = "a locked cell of the lesson"
    for answer in pending:
        names[answer] = "an answer cell"
    return names


# --------------------------------------------------------------------------- causes


def cell_error(end: dict[str, Any], source: str) -> tuple[str, list[str]] | None:
    """(what went wrong, the line and a caret) for a cell that did not run, from the harness's
    report of it (``{"error": "Type: message", "where": {...}}``), or None when it ran. The
    message is the student's own text, from a run without hidden inputs; it is escaped here."""
    from autograder.intake import printable

    error = end.get("error")
    if not isinstance(error, str) or not error:
        return None
    error = printable(error, 300)
    where = end.get("where") if isinstance(end.get("where"), dict) else {}
    line = where.get("line") if isinstance(where.get("line"), int) else None
    lines = source.split("\n")
    text = lines[line - 1] if line and 0 < line <= len(lines) else ""
    kind, _, message = error.partition(":")
    if kind in ("SyntaxError", "IndentationError", "TabError") and line:
        text = printable(str(where.get("text") or text).rstrip("\n"), 300)
        offset = where.get("offset") if isinstance(where.get("offset"), int) else 0
        caret = " " * max(0, offset - 1 - (len(text) - len(text.lstrip()))) + "^" if offset else ""
        return (f"your answer has a {kind} at line {line}: {message.split(' (<cell')[0].strip()}",
                [f"{text.strip()}\n{caret}".rstrip()])
    if error.startswith(("crashed", "timeout")):  # the grader's own words for a cell it had to stop
        return f"the cell {error.partition('(the cell ')[2].rstrip(')') or 'did not finish'}", []
    return f"the cell raised {error}" + (f" at line {line}" if line else ""), [printable(text, 300)] if text else []


def cause_elsewhere(cells: list[dict[str, Any]], ran: dict[int, dict[str, Any]], end: dict[str, Any]) -> str:
    """Where a failed check's error came from, when the check's own message does not say: the
    line of the student's answer it was raised at, and the answer cell that never ran and so
    never defined a function this one calls. ``ran``: the harness's report of each cell."""
    from autograder.intake import printable

    extra = ""
    where = end.get("where") if isinstance(end.get("where"), dict) else {}
    index = next((i for i, c in enumerate(cells) if c["id"] == where.get("cell")), None)
    if index is not None and cells[index]["kind"] == "solution" and isinstance(where.get("line"), int):
        lines = cells[index]["source"].split("\n")
        line = where["line"]
        if 0 < line <= len(lines):
            extra += f"\n(raised at line {line} of your answer: {printable(lines[line - 1].strip(), 200)})"
    missing = re.search(r"name '(\w+)' is not defined", str(end.get("error") or "") + str(end.get("out") or ""))
    functions = {function_of(c["source"]): i for i, c in enumerate(cells) if c["kind"] == "solution"}
    if missing and missing.group(1) in functions:
        other = functions[missing.group(1)]
        broken = cell_error(ran.get(other) or {}, cells[other]["source"])
        if broken is not None:
            extra += f"\n({missing.group(1)} is not defined because its cell did not run: {broken[0]})"
    return extra


def not_written(function: str) -> str:
    return f"{function} is not written yet: it still raises NotImplementedError (replace that line with your code)"


# --------------------------------------------------------------------------- rendering

_STYLE = """body { font-family: sans-serif; max-width: 60em; margin: 1.5em auto; line-height: 1.4; }
.totals { font-size: 1.15em; background: #f4f6f8; padding: 0.6em 0.9em; border-radius: 4px; }
section { border-top: 1px solid #ddd; padding: 0.4em 0; }
h2 { font-size: 1.05em; margin: 0.4em 0 0.2em; }
.points { float: right; font-weight: normal; }
.passed { color: #1a7f37; } .failed { color: #b42318; } .waiting { color: #6b7280; }
.cause { margin: 0.2em 0; font-weight: 600; }
pre { white-space: pre-wrap; margin: 0.3em 0; background: #fafafa; padding: 0.4em; }
.comment { border-left: 3px solid #6b7280; padding-left: 0.6em; }"""


def _points(x: float) -> str:
    return f"{x:g}"


def totals_line(report: Report) -> str:
    t = report.totals()
    line = f"Total: {_points(t['total'][0])} of {_points(t['total'][1])} points"
    parts = [f"autograded {_points(t['autograded'][0])} of {_points(t['autograded'][1])}"]
    if t["manual"][1]:
        waiting = report.waiting()
        if waiting == t["manual"][1]:
            parts.append(f"written answers not graded yet ({_points(waiting)} points)")
        else:
            parts.append(f"by hand {_points(t['manual'][0])} of {_points(t['manual'][1])}"
                         + (f", {_points(waiting)} points not graded yet" if waiting else ""))
    return f"{line} ({'; '.join(parts)})"


def render(report: Report) -> str:
    """The feedback page: the totals first, then each question with its verdict and cause."""
    esc = html.escape
    sections = []
    for q in report.questions:
        if q.score is None:
            points, css = f"? / {_points(q.max_score)}", "waiting"
        else:
            points = f"{_points(q.score)} / {_points(q.max_score)}"
            css = "passed" if q.status in ("ok", "graded_by_hand") and q.score >= q.max_score else \
                "waiting" if q.status in ("needs_manual_grading",) else "failed"
        verdict = VERDICTS.get(q.status, q.status)
        body = f'<p class="cause">{esc(q.cause)}</p>' if q.cause else ""
        body += "".join(f"<pre>{esc(d)}</pre>" for d in q.details if d)
        if q.comment:
            body += f'<p class="comment">Comment: {esc(q.comment)}</p>'
        sections.append(f'<section><h2 class="{css}">{esc(q.title)} <span class="points">{esc(points)} · '
                        f"{esc(verdict)}</span></h2>{body}</section>")
    notes = "".join(f"<li>{esc(n)}</li>" for n in report.notes)
    return f"""<!DOCTYPE html>
<html lang="en">
<head><meta charset="utf-8"><title>{esc(report.title)}: feedback for {esc(report.student_id)}</title>
<style>{_STYLE}</style></head>
<body>
<h1>{esc(report.title)}</h1>
<p>Feedback for <strong>{esc(report.student_id)}</strong></p>
<p class="totals" id="totals"><strong>{esc(totals_line(report))}</strong></p>
{f'<p>About your notebook:</p><ul class="notes">{notes}</ul>' if notes else ""}
{chr(10).join(sections)}
</body>
</html>
"""


__all__ = ["QuestionReport", "Report", "VERDICTS", "cause_elsewhere", "cell_error", "cell_names", "function_of",
           "lesson_title", "not_written", "question_titles", "render", "totals_line"]
