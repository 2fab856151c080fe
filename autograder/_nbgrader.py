"""The few places where we call nbgrader, and the workarounds they need."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Any
from unittest import mock

from autograder.config import COURSE_ID, ensure_nbgrader_tools_on_path, load_course_config

if TYPE_CHECKING:
    from nbgrader.apps import NbGraderAPI

# The last line of a traceback as nbgrader logs it: "    RuntimeError: Hidden test region ...".
_EXCEPTION_LINE = re.compile(
    r"^\s*(?:[A-Za-z_][\w]*\.)*([A-Za-z_]\w*(?:Error|Exception|Exit|Interrupt)): ?(.*)$"
)


def make_api(root: Path | str, db_path: Path | str, **overrides: object) -> NbGraderAPI:
    """An NbGraderAPI over the course root ``root`` with its gradebook at ``db_path``.

    Only the course's own config file is used (no ~/.jupyter/nbgrader_config.py), so
    releases and grades do not depend on who runs them.
    """
    ensure_nbgrader_tools_on_path()
    from nbgrader.apps import NbGraderAPI  # imported lazily: importing nbgrader takes seconds

    # NbGraderAPI() lists the exchange at construction and logs CRITICAL "Unwritable
    # directory" when /usr/local/share/nbgrader/exchange is missing; we never use the
    # exchange, so point it at an empty folder inside the scratch course.
    exchange = Path(root) / ".exchange"
    exchange.mkdir(parents=True, exist_ok=True)
    overrides = {"Exchange.root": str(exchange), **overrides}
    return NbGraderAPI(config=load_course_config(root, db_path, **overrides))


def create_gradebook(db_path: Path | str, course_id: str = COURSE_ID) -> None:
    """Create the SQLite gradebook at ``db_path`` (nothing to do if it has its tables).

    A new nbgrader 0.9.6 Gradebook runs ``alembic heads`` in a subprocess to stamp the
    schema version, which re-imports nbgrader there and costs ~4 s per new gradebook (and
    fails when alembic is not on PATH). We compute the same head revision in-process from
    nbgrader's bundled migration scripts and hand it to nbgrader for this one creation; once
    the tables exist nbgrader never asks again.
    """
    ensure_nbgrader_tools_on_path()
    import nbgrader
    import nbgrader.api
    from alembic.config import Config as AlembicConfig
    from alembic.script import ScriptDirectory

    alembic_cfg = AlembicConfig()
    alembic_cfg.set_main_option("script_location", str(Path(nbgrader.__file__).parent / "alembic"))
    head = ScriptDirectory.from_config(alembic_cfg).get_current_head()
    with mock.patch.object(nbgrader.api, "get_alembic_version", return_value=head):
        nbgrader.api.Gradebook(f"sqlite:///{Path(db_path).resolve()}", course_id).close()


def nbgrader_error(result: dict[str, Any]) -> str:
    """One line saying why an NbGraderAPI call failed.

    nbgrader catches the real exception inside the converter, logs its traceback and raises
    a generic "Please see the above traceback" NbGraderException; the useful line is the
    first exception line of the log.
    """
    text = (result.get("log") or "") + "\n" + (result.get("error") or "")
    for line in text.splitlines():
        match = _EXCEPTION_LINE.match(line)
        if match and match.group(1) != "NbGraderException":
            message = match.group(2).strip()
            return f"{match.group(1)}: {message}" if message else match.group(1)
    errors = [ln[len("[ERROR] ") :] for ln in text.splitlines() if ln.startswith("[ERROR] ")]
    if errors:
        return errors[0].strip()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[-1].strip() if lines else "nbgrader failed without a message"


def submission_record(gb: Any, lesson: str, student_id: str) -> Any:
    """The gradebook's submission of ``student_id`` for ``lesson``, created if needed."""
    import warnings

    import sqlalchemy.exc

    gb.update_or_create_student(student_id)
    with warnings.catch_warnings():
        # nbgrader's add_submission builds ORM objects while autoflush is on, which makes
        # SQLAlchemy 2 warn ("not in session"); harmless, and noise on the terminal.
        warnings.simplefilter("ignore", sqlalchemy.exc.SAWarning)
        return gb.update_or_create_submission(lesson, student_id)
