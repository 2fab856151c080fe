"""What students get back: nbgrader feedback without hidden tests, or a page saying why not.

After ``nbgrader autograde`` every locked test cell holds the instructor's full source,
hidden tests included (OverwriteCells restores it from the gradebook), and nbgrader 0.9.6's
``generate_feedback`` renders that notebook as is. IPython tracebacks also quote the lines
around the failing one, so a failure on a *visible* line still shows the hidden lines below
it. :class:`HideHiddenTests` runs inside ``generate_feedback`` (see nbgrader_config.py) and
removes both.
"""

from __future__ import annotations

import html
import re
from collections.abc import Sequence
from typing import Any

from nbconvert.exporters.exporter import ResourcesDict
from nbformat.notebooknode import NotebookNode
from nbgrader.preprocessors import ClearHiddenTests, GetGrades
from traitlets import List

_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
# IPython ≥8 frame header for code typed into a cell: "Cell In[12], line 3" (+ ", in f()").
_CELL_FRAME = re.compile(r"^\s*Cell In\s?\[(\d+)\], line (\d+)")
HIDDEN_PLACEHOLDER = "# ... hidden tests (not shown) ..."
MIN_LEAK_LEN = 6
"""Hidden-test lines shorter than this (``)``, ``else:``) are not searched for in outputs."""


class HideHiddenTests(ClearHiddenTests):
    """Strip hidden-test regions from cell sources and from any output that quotes them.

    Subclasses nbgrader's ClearHiddenTests for its configurable delimiters; unlike it, it
    leaves a placeholder line, rewrites tracebacks, also scrubs the outputs of other cells
    (a student cell can ``print(In[7])``) and never complains about metadata (a submission
    may contain anything). Obfuscated leaks (printing hidden tests base64-encoded) are beyond
    it: a grader that keeps hidden tests out of the student's kernel is the real fix.
    """

    # HTMLExporter configures NbConvertBase.display_data_priority; without a configurable
    # trait of that name traitlets warns "Config option not recognized" (GetGrades does this).
    display_data_priority = List(GetGrades.display_data_priority.default_value).tag(config=True)

    def preprocess(
        self, nb: NotebookNode, resources: ResourcesDict
    ) -> tuple[NotebookNode, ResourcesDict]:
        # First pass: every hidden line of the notebook, so any cell's output can be checked.
        hidden_text: set[str] = set()
        for cell in nb.cells:
            lines = cell.source.split("\n")
            for line, is_hidden in zip(lines, self._hidden_mask(lines), strict=True):
                if is_hidden and len(line.strip()) >= MIN_LEAK_LEN:
                    hidden_text.add(line.strip())
        self._hidden_text = sorted(hidden_text)
        return super().preprocess(nb, resources)

    def preprocess_cell(
        self, cell: NotebookNode, resources: ResourcesDict, cell_index: int
    ) -> tuple[NotebookNode, ResourcesDict]:
        lines = cell.source.split("\n")
        hidden = self._hidden_mask(lines)
        new_number = {n: n for n in range(1, len(lines) + 1)}
        if any(hidden):
            visible_lines, new_number = self._visible_source(lines, hidden)
            cell.source = "\n".join(visible_lines)
        for output in cell.get("outputs", []):
            self._clean_output(output, cell, lines, hidden, new_number)
        return cell, resources

    def _hidden_mask(self, lines: Sequence[str]) -> list[bool]:
        """True for each line inside (or delimiting) a hidden-test region."""
        mask, inside = [], False
        for line in lines:
            if self.begin_test_delimeter in line:
                inside = True
                mask.append(True)
            elif self.end_test_delimeter in line:
                inside = False
                mask.append(True)
            else:
                mask.append(inside)
        return mask  # an unterminated region hides the rest of the cell rather than guess

    @staticmethod
    def _visible_source(
        lines: Sequence[str], hidden: Sequence[bool]
    ) -> tuple[list[str], dict[int, int]]:
        """Visible lines with one placeholder per hidden region; old → new 1-based numbers."""
        out: list[str] = []
        new_number: dict[int, int] = {}
        for number, (line, is_hidden) in enumerate(zip(lines, hidden, strict=True), start=1):
            if is_hidden:
                if not out or out[-1].strip() != HIDDEN_PLACEHOLDER:
                    indent = line[: len(line) - len(line.lstrip())]
                    out.append(indent + HIDDEN_PLACEHOLDER)
                continue
            out.append(line)
            new_number[number] = len(out)
        return out, new_number

    def _leaks(self, text: str) -> bool:
        plain = _ANSI.sub("", text)
        return any(h in plain for h in self._hidden_text)

    def _clean_output(
        self,
        output: NotebookNode,
        cell: NotebookNode,
        lines: Sequence[str],
        hidden: Sequence[bool],
        new_number: dict[int, int],
    ) -> None:
        kind = output.get("output_type")
        if kind == "error":
            output["traceback"] = [
                self._clean_frame(entry, cell, lines, hidden, new_number)
                for entry in output.get("traceback", [])
            ]
            if self._leaks(str(output.get("evalue", ""))):
                output["evalue"] = "(message hidden: it quotes a hidden test)"
        elif kind == "stream":
            if self._leaks(output.get("text", "")):
                output["text"] = "(output hidden: it quotes a hidden test)\n"
        elif "data" in output:
            if any(self._leaks(v) for v in output["data"].values() if isinstance(v, str)):
                output["data"] = {"text/plain": "(output hidden: it quotes a hidden test)"}

    def _clean_frame(
        self,
        entry: str,
        cell: NotebookNode,
        lines: Sequence[str],
        hidden: Sequence[bool],
        new_number: dict[int, int],
    ) -> str:
        match = _CELL_FRAME.match(_ANSI.sub("", entry))
        if match and any(hidden) and int(match.group(1)) == cell.get("execution_count"):
            # This test cell's own frame, whose context lines would show hidden code: keep
            # only the failing line, or say that a hidden test failed.
            number = int(match.group(2))
            if 1 <= number <= len(lines) and not hidden[number - 1]:
                shown = new_number[number]
                return (
                    f"Cell In[{match.group(1)}], line {shown}\n----> {shown} {lines[number - 1]}\n"
                )
            return f"Cell In[{match.group(1)}]: a hidden test failed (its code is not shown)\n"
        if self._leaks(entry):
            return "(traceback frame hidden: it quotes a hidden test)\n"
        return entry


def summary_page(
    lesson: str, student_id: str, headline: str, message: str, rows: Sequence[dict[str, Any]]
) -> str:
    """A small standalone HTML page: why a submission could not be graded, and its scores."""
    esc = html.escape
    table = "\n".join(
        f"<tr><td>{esc(r['question'])}</td><td>{r['score']:g} / {r['max_score']:g}</td></tr>"
        for r in rows
    )
    return f"""<!DOCTYPE html>
<html lang="en">
<head><meta charset="utf-8"><title>{esc(lesson)} feedback: {esc(student_id)}</title>
<style>body {{ font-family: sans-serif; max-width: 48em; margin: 2em auto; }}
td {{ padding: 0.2em 1em; border-bottom: 1px solid #ddd; }}</style></head>
<body>
<h1>{esc(lesson)}: feedback for {esc(student_id)}</h1>
<p><strong>{esc(headline)}</strong></p>
<p>{esc(message)}</p>
<table><tr><th>question</th><th>score</th></tr>
{table}
</table>
</body>
</html>
"""
