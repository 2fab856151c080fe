"""rlcourse's grading engine: release lessons and grade submissions with nbgrader.

Python API (the ``rlcourse release`` / ``rlcourse grade`` commands are thin wrappers):

- :func:`autograder.release.release_lessons` / :func:`autograder.release.check_lessons`
- :func:`autograder.grade.grade_lesson`

The nbgrader course configuration is ``autograder/nbgrader_config.py``. Importing this
package is cheap; nbgrader is imported only when a release or grading run starts.
"""

from autograder.course import CourseError, SourceError, UsageError, list_lessons

__all__ = ["CourseError", "SourceError", "UsageError", "list_lessons"]
