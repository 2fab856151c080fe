"""Lesson 02's questions: the visible checks (rlcourse/checks/lesson02.py) and the hidden cases.

The inputs are drawn from the generator each ``cases`` function is given (the course
secret's). ``epsilon_greedy`` is checked statistically (action frequencies within more than
five binomial standard errors) and for reproducibility; the two updates for their in-place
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
from rlcourse.checks import lesson02 as checks

_SEQUENCE_Q = [0.0, 1.0, 1.0, 0.5]


def _frequency_inputs(rng: np.random.Generator) -> list[tuple[np.ndarray, float, int, str]]:
    """(q_values, epsilon, draws, label) of the frequency cases: random tables with ties of the
    maximum, negative and huge values, a single action, ε at 0, in between and 1."""
    out = []
    for ties, eps, label in [(3, 0.0, "a three-way tie, eps=0"), (1, float(rng.uniform(0.2, 0.6)), "eps in (0, 1)"),
                             (2, float(rng.uniform(0.4, 0.8)), "a tie with eps in (0, 1)"), (8, 0.0, "all tied"),
                             (1, 1.0, "eps=1")]:
        n = ties if label == "all tied" else int(rng.integers(ties + 1, 9))
        q = rng.normal(scale=3.0, size=n) - 10.0
        q[rng.choice(n, size=ties, replace=False)] = q.max() + float(rng.uniform(0.5, 5.0))
        out.append((q, eps, 5000, label))
    big = np.array([1e9, 1e9 + 1e3, -1e9])[rng.permutation(3)]
    out.append((big, 0.0, 200, "greedy with large values"))
    out.append((np.array([float(rng.normal())]), float(rng.uniform(0.0, 1.0)), 50, "a single action"))
    return out


def _probabilities(q: np.ndarray, eps: float) -> np.ndarray:
    """π(a|s) of ε-greedy with ties split evenly (S&B section 5.4)."""
    greedy = q == q.max()
    return eps / q.size + (1.0 - eps) * greedy / greedy.sum()


def _actions(out: Output, n_actions: int, label: str) -> np.ndarray:
    if out.error:
        raise Mismatch(f"{label}: raised {out.error}")
    actions = np.array([as_int(a, f"{label}: epsilon_greedy") for a in out.returns], dtype=np.int64)
    if actions.size and (actions.min() < 0 or actions.max() >= n_actions):
        raise Mismatch(f"{label}: an action is out of range")
    return actions


def epsilon_greedy_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for q_arr, eps, n, label in _frequency_inputs(rng):
        want = _probabilities(q_arr, eps)
        # more than five binomial standard errors of every action's frequency
        atol = 5.5 * float(np.sqrt(want * (1.0 - want) / n).max())

        def check(case: Case, out: Output, q_arr=q_arr, n=n, want=want, atol=atol, label=label) -> None:
            actions = _actions(out, q_arr.size, label)
            if actions.size != n:
                raise Mismatch(f"{label}: {actions.size} of {n} calls returned")
            unchanged(out, [q_arr], f"{label}: epsilon_greedy must not modify q_values;")
            freq = np.bincount(actions, minlength=q_arr.size) / n
            if not np.allclose(freq, want, atol=atol + 1e-12, rtol=0.0):
                raise Mismatch(f"{label}: action frequencies are off (tie-breaking or exploration)")

        cases.append(Case(label, (q_arr, eps, Rng(int(rng.integers(2**31)))), check, repeat=n, report=(0,)))
    seed = int(rng.integers(2**31))
    for s in (seed, seed, seed + 1):
        label = "reproducibility (one seed twice, then another)"

        def seq_check(case: Case, out: Output, label=label) -> None:
            _actions(out, len(_SEQUENCE_Q), label)

        cases.append(Case(label, (np.array(_SEQUENCE_Q), 0.5, Rng(s)), seq_check, repeat=300))
    return cases


def epsilon_greedy_final(cases: list[Case], outputs: list[Output]) -> None:
    a, b, c = (outputs[-3].returns, outputs[-2].returns, outputs[-1].returns)
    if a != b:
        raise Mismatch("the same seed must give the same actions (draw every random number from rng)")
    if a == c:
        raise Mismatch("different seeds should give different actions (draw every random number from rng)")


def _update_cases(rng: np.random.Generator, reference: Callable[..., float], sarsa: bool) -> list[Case]:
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
    GradedQuestion("test_epsilon_greedy", "epsilon_greedy", epsilon_greedy_cases, final=epsilon_greedy_final,
                   visible=checks.check_epsilon_greedy),
    GradedQuestion("test_q_learning_update", "q_learning_update",
                   lambda rng: _update_cases(rng, ref.q_learning_update, sarsa=False),
                   visible=checks.check_q_learning_update),
    GradedQuestion("test_sarsa_update", "sarsa_update", lambda rng: _update_cases(rng, ref.sarsa_update, sarsa=True),
                   visible=checks.check_sarsa_update),
]
