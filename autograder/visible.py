"""The visible check of a question, as a notebook's test cell runs it: ``check("name")``.

A lesson's question file (its grading spec, autograder/lessons/<id>.py or a course's
grading/<id>.py) declares each question once; the test cell below an answer holds one line,
``check("discounted_return")``, with ``check = rlcourse.checks.checker("<id>")`` from the
setup cell. This module finds the question named ``name`` there (the function the student
writes, ``GradedQuestion.reference_name``) and runs its ``visible`` part on the notebook's
function of that name: the :class:`autograder.spec.Example` list, or the older lessons'
check function. The hidden part of the same declaration is what ``rlcourse grade`` scores.

While answers are scored, the sandbox's ``rlcourse`` holds a ``checker`` whose checks do
nothing (autograder.withhold); where the visible checks are meant to speak (``rlcourse
check``, the feedback's rerun) the sandbox names the question file in ``$RLCOURSE_QUESTIONS``.
"""

from __future__ import annotations

import copy
import os
import reprlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from autograder.sandbox import QUESTIONS_ENV
from autograder.spec import Example, GradedQuestion, find_spec, load_spec
from rlcourse.checks import CheckFailed, call_student, passed


def question_file(lesson: str) -> Path:
    """The lesson's question file: ``$RLCOURSE_QUESTIONS`` (set by the sandbox), else the
    course's (autograder.config.default_course_root)."""
    from autograder.config import default_course_root

    named = os.environ.get(QUESTIONS_ENV)
    path = Path(named) if named else find_spec(lesson, default_course_root())
    if path is None or not path.is_file():
        raise FileNotFoundError(f"no question file for lesson {lesson!r}: expected autograder/lessons/{lesson}.py "
                                f"or grading/{lesson}.py in the course folder")
    return path


def _names(question: GradedQuestion) -> tuple[str, ...]:
    """What a test cell may call the question: its reference's name or the notebook function
    the grader calls."""
    return question.reference_name, question.function


def find_question(lesson: str, name: str) -> GradedQuestion:
    questions = load_spec(question_file(lesson))
    found = [q for q in questions if name in _names(q)]
    if not found:
        known = ", ".join(_names(q)[-1] for q in questions)
        raise KeyError(f"lesson {lesson} has no question {name!r} (it has: {known})")
    return found[0]


def _plain(value: Any) -> Any:
    """A torch tensor as a numpy array (detached), anything else as it is."""
    return value.detach().cpu().numpy() if hasattr(value, "detach") and hasattr(value, "numpy") else value


def _shown(value: Any) -> str:
    value = _plain(value)
    if isinstance(value, np.ndarray):
        return np.array2string(value, precision=4, separator=", ")
    return repr(value)


# A call whose inputs take more than this many characters (a grid world's transitions, a batch of
# traces) shows its long inputs in brief, so that the returned value, the expected one and the hint
# stay on the screen.
_LONG_CALL = 400
_BRIEF = reprlib.Repr()  # keyword arguments only from Python 3.12
_BRIEF.maxlevel, _BRIEF.maxdict, _BRIEF.maxlist, _BRIEF.maxtuple, _BRIEF.maxother = 2, 4, 6, 6, 60


def _shown_call(name: str, args: tuple) -> str:
    shown = [_shown(a) for a in args]
    if sum(map(len, shown)) > _LONG_CALL:
        shown = [text if len(text) <= 120 else _brief(_plain(a)) for text, a in zip(shown, args, strict=True)]
    return f"{name}({', '.join(shown)})"


def _brief(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"<{value.dtype} array of shape {value.shape}>"
    return _BRIEF.repr(value)


def _close(got: Any, want: Any, atol: float) -> bool:
    try:
        got_array = np.asarray(_plain(got), dtype=np.float64)
    except (TypeError, ValueError, RuntimeError):
        return False
    want_array = np.asarray(_plain(want), dtype=np.float64)
    return got_array.shape == want_array.shape and bool(np.allclose(got_array, want_array, atol=atol, rtol=0.0))


def run_examples(name: str, fn: Callable[..., Any], examples: Sequence[Example],
                 part: Callable[[Callable[..., Any], tuple], Any] | None = None, *, quiet: bool = False) -> None:
    """Each example on ``fn`` (on copies of its inputs); the first wrong one raises CheckFailed.
    All right: one ✔ line, unless ``quiet``. With ``part``, each example's ``expected`` is for
    ``part(fn, args)`` (a gradient of the answer, one value of a pair), and so are its mistakes'."""
    if part is not None:
        examples = [Example(e.args, e.expected, e.hint, {h: lambda *a, m=m: part(m, a) for h, m in e.mistakes.items()},
                            e.atol) for e in examples]
        fn = (lambda f: lambda *args: part(f, args))(fn)
    for example in examples:
        got = call_student(fn, *copy.deepcopy(example.args), name=name)
        if _close(got, example.expected, example.atol):
            continue
        hint = example.hint
        for mistake_hint, mistake in example.mistakes.items():
            if _close(got, mistake(*copy.deepcopy(example.args)), example.atol):
                hint = mistake_hint
                break
        raise CheckFailed(f"{_shown_call(name, example.args)} returned {_shown(got)}, expected "
                          f"{_shown(example.expected)}." + (f"\nHint: {hint}" if hint else ""))
    if not quiet:
        passed(f"{name}: {len(examples)} worked example{'s' if len(examples) != 1 else ''} right")


def visible_check(question: GradedQuestion, name: str | None = None) -> Callable[[Callable[..., Any]], None]:
    """The question's visible check as a function of the student's function: its check function,
    or its worked examples run under ``name`` (default: the notebook function's name)."""
    if callable(question.visible):
        return question.visible
    return lambda fn: run_examples(name or question.function, fn, question.visible)


def run_visible(lesson: str, name: str, namespace: dict[str, Any]) -> None:
    """The visible check of ``lesson``'s question ``name`` on ``namespace[name]``."""
    question = find_question(lesson, name)
    fn = namespace.get(name)
    if not callable(fn):
        raise CheckFailed(f"{name} is not defined: run the cell with your {name} first.")
    if question.visible is None:
        raise CheckFailed(f"lesson {lesson} declares no visible check for {name}")
    visible_check(question, name)(fn)


__all__ = ["QUESTIONS_ENV", "find_question", "question_file", "run_examples", "run_visible", "visible_check"]
