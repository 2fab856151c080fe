"""Course configuration and paths shared by release and grading.

The nbgrader settings themselves live in ``autograder/nbgrader_config.py`` (a traitlets
config file, usable with stock ``nbgrader`` commands too); this module loads it and applies
the per-run overrides (scratch course root, gradebook location, timeouts).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from traitlets.config import Config
from traitlets.config.loader import PyFileConfigLoader

CONFIG_FILE = Path(__file__).with_name("nbgrader_config.py")
COURSE_ID = "rlcourse"
SOURCE_DIR = "solutions"
RELEASE_DIR = "lessons"
DEFAULT_CELL_TIMEOUT = 120
"""Seconds one cell may run while autograding (nbgrader ``Execute.timeout``)."""
DEFAULT_STUDENT_TIMEOUT = 1800
"""Seconds one student's whole grading (kernel start, all cells, feedback) may take."""

# Environment of the grading kernel (it inherits the grading worker's environment).
KERNEL_ENV = {
    # nbgrader scores a test cell 0 on any stderr output; gymnasium/torch warnings go there.
    "PYTHONWARNINGS": "ignore",
    # Lessons use small budgets under grading (rlcourse.fast_mode()).
    "RLCOURSE_FAST": "1",
    # Headless plotting in the kernel.
    "MPLBACKEND": "Agg",
}


def repo_root() -> Path:
    """The repository this package sits in (the default course root)."""
    return Path(__file__).resolve().parent.parent


def default_course_root() -> Path:
    """``$RLCOURSE_COURSE_ROOT``, else the current directory when it is a course (it has
    ``solutions/``), else this repository if it has ``solutions/``, else the cwd."""
    env = os.environ.get("RLCOURSE_COURSE_ROOT")
    if env:
        return Path(env).resolve()
    for root in (Path.cwd(), repo_root()):
        if (root / SOURCE_DIR).is_dir():
            return root.resolve()
    return Path.cwd()


def load_course_config(root: Path | str, db_path: Path | str, **overrides: object) -> Config:
    """The course's nbgrader config with the course root and gradebook moved to scratch paths.

    ``overrides`` are ``"Class.trait"`` keys, e.g. ``{"Execute.timeout": 30}``.
    """
    config = PyFileConfigLoader(CONFIG_FILE.name, path=str(CONFIG_FILE.parent)).load_config()
    config.CourseDirectory.root = str(Path(root).resolve())
    config.CourseDirectory.db_url = f"sqlite:///{Path(db_path).resolve()}"
    for key, value in overrides.items():
        section, trait = key.split(".", 1)
        config[section][trait] = value
    return config


def ensure_nbgrader_tools_on_path() -> None:
    """Put this interpreter's ``bin/`` first on PATH.

    nbgrader 0.9.6 creates a gradebook by running the ``alembic`` executable found on PATH
    (nbgrader.api.get_alembic_version), which fails when the venv is used without being
    activated (e.g. ``.venv/bin/rlcourse``). The kernel inherits the same PATH.
    """
    bindir = str(Path(sys.executable).parent)
    path = os.environ.get("PATH", "")
    if path.split(os.pathsep)[:1] != [bindir]:
        os.environ["PATH"] = bindir + (os.pathsep + path if path else "")
