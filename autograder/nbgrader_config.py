# nbgrader configuration of the rlcourse course (a traitlets config file, not a module).
#
# `rlcourse release` and `rlcourse grade` load this file (autograder.config.load_course_config)
# and then point CourseDirectory.root / db_url at a scratch course directory, so the
# repository never gets a gradebook.db. It also works with stock nbgrader commands:
#     nbgrader generate_assignment 01_value_iteration --config=autograder/nbgrader_config.py
# (for grading results use the nbgrader_config.py that `rlcourse grade` writes into OUT/).
import os

c = get_config()  # noqa: F821  (injected by traitlets when it executes this file)

# The course root is the repository root: sources in solutions/, releases in lessons/.
c.CourseDirectory.root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
c.CourseDirectory.course_id = "rlcourse"
c.CourseDirectory.source_directory = "solutions"
c.CourseDirectory.release_directory = "lessons"

# The stubs students see (nbgrader's defaults, stated so a new nbgrader cannot change them
# silently and break the "committed lessons equal a fresh release" test).
c.ClearSolutions.code_stub = {"python": "# YOUR CODE HERE\nraise NotImplementedError()"}
c.ClearSolutions.text_stub = "YOUR ANSWER HERE"

# Per-cell execution limit during autograding (seconds); `rlcourse grade --timeout` overrides.
c.Execute.timeout = 120
c.Execute.interrupt_on_timeout = True
# Low-level (C extension) writes to fd 2 would otherwise be forwarded as the cell's stderr,
# and nbgrader scores a test cell 0 on any stderr output; let them go to the grader's log.
c.Execute.extra_arguments = ["--IPKernelApp.capture_fd_output=False"]

# A submission that deleted a test cell is graded with the instructor's copy re-inserted.
c.OverwriteCells.add_missing_cells = True

# Feedback goes to students: remove hidden tests from cell sources and from tracebacks.
# nbgrader 0.9.6 renders the autograded notebook as is, and autograde has put the full
# instructor test cells (hidden tests included) back into it.
from nbconvert.preprocessors import CSSHTMLHeaderPreprocessor  # noqa: E402
from nbgrader.preprocessors import GetGrades  # noqa: E402

from autograder.feedback import HideHiddenTests  # noqa: E402

c.GenerateFeedback.preprocessors = [GetGrades, HideHiddenTests, CSSHTMLHeaderPreprocessor]
