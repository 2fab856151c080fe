"""``rlcourse release``: regenerate ``lessons/`` from ``solutions/`` with nbgrader.

nbgrader's GenerateAssignment runs in a temporary course directory with a temporary
gradebook; only the released files are copied into ``<course>/lessons/<id>/``, so the
repository never gets a ``gradebook.db`` or other stray files. The same source always gives
byte-identical output, which lets a test keep the committed ``lessons/`` honest.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from autograder._nbgrader import create_gradebook, make_api, nbgrader_error
from autograder.config import RELEASE_DIR, SOURCE_DIR, default_course_root
from autograder.course import (
    SourceError,
    copy_lesson_source,
    locate_source_problem,
    resolve_lessons,
    write_atomic,
)


@dataclass
class ReleaseReport:
    """What a release did (or, with ``check=True``, would do) per lesson."""

    written: list[str] = field(default_factory=list)
    """Lessons whose released files were (re)written."""
    unchanged: list[str] = field(default_factory=list)
    """Lessons already identical to a fresh release."""
    outdated: list[str] = field(default_factory=list)
    """``check=True`` only: lessons whose committed release differs from a fresh one."""
    errors: dict[str, str] = field(default_factory=dict)
    """Lessons nbgrader refused to release, with the reason (nothing written for them)."""
    errors: dict[str, str] = field(default_factory=dict)
    """Lessons nbgrader refused to release, with the reason (nothing written for them)."""


def build_release(
    course_root: Path, lessons: Iterable[str], workdir: Path
) -> tuple[dict[str, dict[str, bytes]], dict[str, str]]:
    """Run nbgrader generate_assignment for ``lessons`` inside ``workdir``.

    Returns the released files per lesson (``{relative path: bytes}``) and, for each lesson
    nbgrader refused, its reason. One broken source does not stop the others.
    """
    course = workdir / "course"
    lessons = list(lessons)
    for lesson in lessons:
        copy_lesson_source(course_root, lesson, course / SOURCE_DIR / lesson)
    create_gradebook(workdir / "gradebook.db")
    api = make_api(course, workdir / "gradebook.db")
    released: dict[str, dict[str, bytes]] = {}
    errors: dict[str, str] = {}
    for lesson in lessons:
        result = api.generate_assignment(lesson, force=True, create=True)
        if not result["success"]:
            reason = nbgrader_error(result)
            where = locate_source_problem(course / SOURCE_DIR / lesson / f"{lesson}.ipynb", reason)
            errors[lesson] = (
                f"nbgrader refused {SOURCE_DIR}/{lesson}/{lesson}.ipynb: {reason}{where}"
            )
            continue
        out = course / RELEASE_DIR / lesson
        released[lesson] = {
            p.relative_to(out).as_posix(): p.read_bytes()
            for p in sorted(out.rglob("*"))
            if p.is_file()
        }
    return released, errors


def _differs(dest: Path, files: dict[str, bytes]) -> bool:
    for rel, data in files.items():
        target = dest / rel
        if not target.is_file() or target.read_bytes() != data:
            return True
    return False


def release_lessons(
    course_root: Path | str | None = None,
    lesson: str | None = None,
    *,
    check: bool = False,
) -> ReleaseReport:
    """Regenerate ``lessons/<id>/`` for one lesson or (``lesson=None``) every lesson.

    With ``check=True`` nothing is written; ``report.outdated`` lists the lessons whose
    committed release differs from a fresh one. Files in ``lessons/<id>/`` that nbgrader does
    not release (e.g. a student's saved figures) are left alone and not compared.

    Raises UsageError for an unknown lesson (or SourceError for unreadable JSON); sources
    that nbgrader refuses are listed in ``report.errors`` while the others are released.
    """
    root = Path(course_root) if course_root is not None else default_course_root()
    lessons = resolve_lessons(root, lesson)
    report = ReleaseReport()
    if not lessons:
        return report
    with tempfile.TemporaryDirectory(prefix="rlcourse-release-") as tmp:
        released, report.errors = build_release(root, lessons, Path(tmp))
    for name, files in released.items():
        dest = root / RELEASE_DIR / name
        if not _differs(dest, files):
            report.unchanged.append(name)
        elif check:
            report.outdated.append(name)
        else:
            for rel, data in files.items():
                target = dest / rel
                if not target.is_file() or target.read_bytes() != data:
                    write_atomic(target, data)
            report.written.append(name)
    return report


def check_lessons(course_root: Path | str | None = None, lesson: str | None = None) -> list[str]:
    """Lessons whose committed ``lessons/`` copy differs from a fresh release.

    Raises SourceError if a source cannot be released at all.
    """
    report = release_lessons(course_root, lesson, check=True)
    if report.errors:
        raise SourceError("; ".join(report.errors.values()))
    return report.outdated
