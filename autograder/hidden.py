"""A question's hidden cases run in this process: for plain nbgrader, and for tests.

``rlcourse grade`` runs student code in a sandbox and decides scores outside it
(autograder.hardened). An instructor who grades released notebooks with stock nbgrader gets
the same hidden cases from the source notebook's hidden-test region, which holds one line::

    hidden_tests("02_q_learning", "test_q_learning_update", globals())

It draws the cases from the course secret (autograder.spec.course_secret), calls the
notebook's function on them and applies the same checks, but in the student's own kernel,
where student code could fake what it returns: that is plain nbgrader's weakness, and the
reason ``rlcourse grade`` exists. Values still go through the harness's encoding, so a
function is judged on exactly what the sandbox would send back.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from autograder.harness import Encoder, TorchParts, call_case, decode_input
from autograder.sandbox import uses_torch
from autograder.spec import (
    Case,
    GradedQuestion,
    Mismatch,
    Output,
    course_secret,
    decode,
    draw_cases,
    encode_case,
    find_spec,
    load_spec,
    shown_error,
)


def _reference(target: str) -> Callable[..., Any]:
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def run_cases(question: GradedQuestion, namespace: dict[str, Any], cases: list[Case]) -> list[str]:
    """Each failing case's label and reason (empty: all passed), as the grader would say them.
    Earlier answers the question may call are replaced by their references while it runs
    (``GradedQuestion.helpers``), as in the grader."""
    encoded = [encode_case(case) for case in cases]
    torch = TorchParts() if any(uses_torch(c) for c in encoded) else None
    encoder = Encoder(torch)
    saved = {}
    for item in question.helpers:
        name, _, target = str(item).rpartition("=")
        name = name or target.partition(":")[2]
        saved[name] = namespace.get(name)
        namespace[name] = _reference(target)
    try:
        fn = namespace.get(question.function)
        outputs, failures = [], []
        for case, request in zip(cases, encoded, strict=True):
            args = decode_input(request["args"], np, torch)
            kwargs = decode_input(request["kwargs"], np, torch)
            returns, grads, attributes, error = [], [], [], None
            try:
                if not callable(fn):
                    raise NameError(question.function)
                returns, grads, attributes = call_case(fn, args, kwargs, request, torch)
            except Exception as exc:
                error = shown_error(type(exc).__name__)
            output = Output(decode([encoder(r) for r in returns]), decode([encoder(args[j]) for j in case.report]),
                            error, None, decode([encoder(g) for g in grads]), decode([encoder(a) for a in attributes]))
            outputs.append(output)
            try:
                if error is not None:
                    raise Mismatch(f"raised {error}")
                case.check(case, output)
            except Mismatch as exc:
                failures.append(f"{case.label}: {exc}")
        if question.final is not None and not failures:
            try:
                question.final(cases, outputs)
            except Mismatch as exc:
                failures.append(str(exc))
        return failures
    finally:
        for name, value in saved.items():
            if value is None:
                namespace.pop(name, None)
            else:
                namespace[name] = value


def hidden_tests(lesson: str, grade_id: str, namespace: dict[str, Any], course_root: Path | str | None = None) -> None:
    """The hidden tests of one question, for a source notebook's hidden-test region: raises
    AssertionError naming the first failing cases (never their values)."""
    from autograder.config import default_course_root

    root = Path(course_root) if course_root is not None else default_course_root()
    spec = find_spec(lesson, root)
    if spec is None:
        raise FileNotFoundError(f"no grading spec for {lesson} (autograder/lessons/{lesson}.py)")
    question = next((q for q in load_spec(spec) if q.grade_id == grade_id), None)
    if question is None:
        raise KeyError(f"{spec} declares no question {grade_id!r}")
    secret, _ = course_secret(root)
    failures = run_cases(question, namespace, draw_cases(question, secret, lesson))
    assert not failures, f"{len(failures)} hidden case(s) failed: " + "; ".join(failures[:3])


__all__ = ["hidden_tests", "run_cases"]
