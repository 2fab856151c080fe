"""Hidden grading of lesson 02 (the inputs of the source notebook's hidden tests).

``epsilon_greedy`` is checked statistically (action frequencies within at least five
binomial standard errors) and for reproducibility; the two updates for their in-place
effect on ``Q`` and the returned TD error, against rlcourse.tabular.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

import rlcourse.tabular as ref
from autograder.spec import (
    Case,
    GradedQuestion,
    Mismatch,
    Output,
    Rng,
    as_array,
    as_int,
    as_number,
    expect_close,
    single,
    unchanged,
)

# (q_values, epsilon, draws, seed, expected frequencies, tolerance)
_FREQUENCIES = [
    ([0.5, 2.0, -1.0, 2.0, 2.0, 1.9], 0.0, 5000, 101, [0, 1 / 3, 0, 1 / 3, 1 / 3, 0], 0.04, "three-way tie, eps=0"),
    ([-2.0, -1.0, -7.0, -1.5, -3.0], 0.4, 5000, 102, [0.08, 0.68, 0.08, 0.08, 0.08], 0.035, "eps=0.4, 5 actions"),
    ([3.0, 3.0, 0.0], 0.6, 5000, 103, [0.4, 0.4, 0.2], 0.035, "tie with eps=0.6"),
    ([1.0] * 8, 0.0, 8000, 104, [1 / 8] * 8, 0.02, "eight-way tie"),
    ([1e9, 1e9 + 1e3, -1e9], 0.0, 200, 105, [0, 1, 0], 0.0, "greedy with large values"),
    ([-0.25], 0.5, 50, 106, [1.0], 0.0, "a single action"),
    ([0.0, 0.0, 0.0, 9.0], 1.0, 4000, 107, [0.25] * 4, 0.04, "eps=1"),
]
_SEQUENCE_Q = [0.0, 1.0, 1.0, 0.5]


def _actions(out: Output, n_actions: int, label: str) -> np.ndarray:
    if out.error:
        raise Mismatch(f"{label}: raised {out.error}")
    actions = np.array([as_int(a, f"{label}: epsilon_greedy") for a in out.returns], dtype=np.int64)
    if actions.size and (actions.min() < 0 or actions.max() >= n_actions):
        raise Mismatch(f"{label}: an action is out of range")
    return actions


def epsilon_greedy_cases() -> list[Case]:
    cases = []
    for q, eps, n, seed, want, atol, label in _FREQUENCIES:
        q_arr = np.array(q, dtype=float)

        def check(case: Case, out: Output, q_arr=q_arr, n=n, want=want, atol=atol, label=label) -> None:
            actions = _actions(out, q_arr.size, label)
            if actions.size != n:
                raise Mismatch(f"{label}: {actions.size} of {n} calls returned")
            unchanged(out, [q_arr], f"{label}: epsilon_greedy must not modify q_values;")
            freq = np.bincount(actions, minlength=q_arr.size) / n
            if not np.allclose(freq, want, atol=atol + 1e-12):
                raise Mismatch(f"{label}: action frequencies are off (tie-breaking or exploration)")

        cases.append(Case(label, (q_arr, eps, Rng(seed)), check, repeat=n, report=(0,)))
    for seed in (7, 7, 8):
        label = f"reproducibility (seed {seed})"

        def seq_check(case: Case, out: Output, label=label) -> None:
            _actions(out, len(_SEQUENCE_Q), label)

        cases.append(Case(label, (np.array(_SEQUENCE_Q), 0.5, Rng(seed)), seq_check, repeat=300))
    return cases


def epsilon_greedy_final(cases: list[Case], outputs: list[Output]) -> None:
    a, b, c = (outputs[-3].returns, outputs[-2].returns, outputs[-1].returns)
    if a != b:
        raise Mismatch("the same seed must give the same actions (draw every random number from rng)")
    if a == c:
        raise Mismatch("different seeds should give different actions (draw every random number from rng)")


def _update_cases(seed: int, reference: Callable[..., float], sarsa: bool) -> list[Case]:
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(300):
        S, A = int(rng.integers(1, 7)), int(rng.integers(1, 6))
        Q = 5.0 * rng.normal(size=(S, A))
        s, a, s2 = int(rng.integers(S)), int(rng.integers(A)), int(rng.integers(S))
        a2 = int(rng.integers(A)) if sarsa else None
        r = float(rng.normal(scale=3.0))
        term = bool(rng.random() < 0.3)
        alpha = float(rng.choice([1.0, float(rng.uniform(0.01, 1.0))]))
        gamma = float(rng.choice([0.0, 0.5, 0.9, 0.99, 1.0]))
        args = (Q, s, a, r, s2, a2, term, alpha, gamma) if sarsa else (Q, s, a, r, s2, term, alpha, gamma)
        Q_ref = Q.copy()
        td_want = reference(Q_ref, *args[1:])
        label = f"a random {S}x{A} table (terminated={term}, s == s_next: {s == s2})"

        def check(case: Case, out: Output, Q_ref=Q_ref, td_want=td_want, label=label) -> None:
            td = as_number(single(out), f"{label}: the returned TD error")
            if len(out.after) != 1:
                raise Mismatch(f"{label}: Q could not be read back")
            Q_after = as_array(out.after[0], Q_ref.shape, f"{label}: Q after the update")
            expect_close(Q_after, Q_ref, f"{label}: Q after the update (in place)", atol=1e-9, rtol=1e-9)
            if not np.isclose(td, td_want, rtol=1e-9, atol=1e-9):
                raise Mismatch(f"{label}: the returned TD error is wrong")

        cases.append(Case(label, args, check, report=(0,)))
    return cases


QUESTIONS = [
    GradedQuestion("test_epsilon_greedy", "epsilon_greedy", epsilon_greedy_cases, final=epsilon_greedy_final),
    GradedQuestion("test_q_learning_update", "q_learning_update",
                   lambda: _update_cases(20240602, ref.q_learning_update, sarsa=False)),
    GradedQuestion("test_sarsa_update", "sarsa_update", lambda: _update_cases(20240603, ref.sarsa_update, sarsa=True)),
]
