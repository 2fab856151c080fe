"""Lessons of a course: discovery, the graded questions of a source notebook, source copies.

A lesson ``<id>`` is a folder ``solutions/<id>/`` holding the nbgrader source notebook
``<id>.ipynb`` (and possibly data files nbgrader releases alongside it).
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from autograder.config import SOURCE_DIR


class CourseError(Exception):
    """Something about the course or the command's input is wrong; the message says what."""


class UsageError(CourseError):
    """Bad input from the caller (unknown lesson, missing folder): the CLI exits 2."""


class SourceError(CourseError):
    """A source notebook that nbgrader refuses (e.g. a solution region outside a solution cell)."""


# nbgrader's CourseDirectory.ignore defaults: never copied into a release or a grading course.
IGNORED = (".ipynb_checkpoints", "*.pyc", "__pycache__", "feedback")


@dataclass(frozen=True)
class Question:
    """One graded nbgrader cell of a lesson: a row of grades.csv per student."""

    grade_id: str
    max_score: float
    kind: Literal["autograded", "manual"]
    """``autograded``: a test cell scored by running it; ``manual``: an answer or task cell."""


def list_lessons(course_root: Path) -> list[str]:
    """Lesson ids of a course: ``solutions/<id>/<id>.ipynb`` exists."""
    source = Path(course_root) / SOURCE_DIR
    if not source.is_dir():
        return []
    return sorted(
        d.name for d in source.iterdir() if d.is_dir() and (d / f"{d.name}.ipynb").is_file()
    )


def resolve_lessons(course_root: Path, lesson: str | None) -> list[str]:
    """``[lesson]`` if it exists, every lesson when ``lesson`` is None; else a UsageError."""
    available = list_lessons(course_root)
    if lesson is None:
        return available
    lesson = lesson.strip().rstrip("/")
    # Accept a path like solutions/01_x or lessons/01_x/01_x.ipynb too (shell completion).
    candidate = Path(lesson)
    if candidate.suffix == ".ipynb":
        candidate = candidate.parent
    name = candidate.name
    if name not in available:
        choices = ", ".join(available) if available else f"none (no {SOURCE_DIR}/<id>/<id>.ipynb)"
        raise UsageError(f"unknown lesson {lesson!r}; available lessons: {choices}")
    return [name]


def source_notebook(course_root: Path, lesson: str) -> Path:
    return Path(course_root) / SOURCE_DIR / lesson / f"{lesson}.ipynb"


def lesson_questions(notebook: Path) -> list[Question]:
    """Graded cells of a source notebook, in notebook order (nbgrader grade and task cells)."""
    nb = json.loads(Path(notebook).read_text(encoding="utf-8"))
    questions = []
    for cell in nb.get("cells", []):
        meta = cell.get("metadata", {}).get("nbgrader", {})
        if not (meta.get("grade") or meta.get("task")):
            continue
        autograded = bool(meta.get("grade")) and not meta.get("solution") and not meta.get("task")
        questions.append(
            Question(
                grade_id=str(meta["grade_id"]),
                max_score=float(meta.get("points", 0)),
                kind="autograded" if autograded else "manual",
            )
        )
    return questions


def _ignored(name: str) -> bool:
    return any(fnmatch.fnmatch(name, pattern) for pattern in IGNORED)


def copy_lesson_source(course_root: Path, lesson: str, dest: Path) -> None:
    """Copy ``solutions/<lesson>/`` to ``dest`` (replaced), giving cells without ids stable ids.

    nbformat ≥5.1 invents *random* ids for nbformat-4.5 cells that lack one, which would
    make two releases of the same source differ; the copy gets ids derived from the cell's
    position (or its nbgrader grade_id) instead. The source itself is left untouched.
    """
    src = Path(course_root) / SOURCE_DIR / lesson
    if dest.exists():
        shutil.rmtree(dest)
    shutil.copytree(src, dest, ignore=lambda _dir, names: [n for n in names if _ignored(n)])
    notebook = dest / f"{lesson}.ipynb"
    try:
        nb = json.loads(notebook.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SourceError(
            f"{source_notebook(course_root, lesson)} is not valid JSON: {exc}"
        ) from None
    if _fill_missing_ids(nb):
        notebook.write_text(json.dumps(nb, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")


_CELL_ID = re.compile(r"[a-zA-Z0-9_-]{1,60}")  # nbformat's id pattern, leaving room for suffixes


def _fill_missing_ids(nb: dict[str, Any]) -> bool:
    if (nb.get("nbformat"), nb.get("nbformat_minor", 0)) < (4, 5):
        return False  # ids were introduced in nbformat 4.5; older notebooks have none
    cells = nb.get("cells", [])
    used = {c["id"] for c in cells if isinstance(c.get("id"), str)}
    changed = False
    for index, cell in enumerate(cells):
        if isinstance(cell.get("id"), str):
            continue
        grade_id = cell.get("metadata", {}).get("nbgrader", {}).get("grade_id")
        usable = isinstance(grade_id, str) and _CELL_ID.fullmatch(grade_id) and grade_id not in used
        candidate = grade_id if usable else f"cell-{index}"
        while candidate in used:
            candidate += "-"
        cell["id"] = candidate
        used.add(candidate)
        changed = True
    return changed


def tree_digest(folder: Path) -> str:
    """sha256 over the relative paths and bytes of every file below ``folder``."""
    digest = hashlib.sha256()
    for path in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        digest.update(path.relative_to(folder).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


# nbgrader's generate_assignment errors name no cell; these predicates find the culprit.
_CELL_HINTS: tuple[tuple[str, str, str], ...] = (
    # (words in nbgrader's message, delimiter in the cell, metadata flag the cell lacks)
    ("Mark scheme region", "BEGIN MARK SCHEME", "task"),
    ("Hidden test region", "BEGIN HIDDEN TESTS", "grade"),
    ("Solution region", "BEGIN SOLUTION", "solution"),
)


def locate_source_problem(notebook: Path, message: str) -> str:
    """``" in cell 7 (id 'q3'): first line"`` for a generate_assignment error, or ``""``."""
    try:
        cells = json.loads(Path(notebook).read_text(encoding="utf-8")).get("cells", [])
    except (OSError, ValueError):
        return ""
    for words, delimiter, flag in _CELL_HINTS:
        if words not in message:
            continue
        for index, cell in enumerate(cells):
            source = cell.get("source", "")
            source = "".join(source) if isinstance(source, list) else source
            meta = cell.get("metadata", {}).get("nbgrader", {})
            if delimiter in source and not meta.get(flag):
                first = next((ln.strip() for ln in source.splitlines() if ln.strip()), "")
                return f" (cell {index}, id {cell.get('id', '?')!r}: {first[:60]!r})"
    return ""


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write via a temporary file and rename, so readers never see half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
