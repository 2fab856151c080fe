"""Visible checks for lesson 02 (Q-learning): ε-greedy, the Q-learning and Sarsa updates.

Each ``check_*`` function calls the student's implementation on small inputs whose answers
can be worked out by hand, never from :mod:`rlcourse.tabular`. On success it prints one line
and returns ``None`` (so a test cell never ends with a value nbgrader could read as partial
credit); on failure it raises :class:`~rlcourse.checks.CheckFailed` naming the input, the
expected and the returned values, and a hint aimed at the most likely mistake.

ε-greedy is checked statistically: a correct implementation may draw its random numbers in
any order, so the checks compare action frequencies over thousands of seeded calls with the
probabilities π(a|s) = 1 − ε + ε/|A| (greedy) and ε/|A| (others), S&B (2018) section 5.4,
with tolerances of more than five standard errors. Exact draws are only compared between two
identically seeded generators, to see that the function takes its randomness from ``rng``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rlcourse.checks import CheckFailed, call_student, expect_close, passed

# ---------------------------------------------------------------------------------------
# ε-greedy
# ---------------------------------------------------------------------------------------

#: (q_values, epsilon, n_draws, seed, expected probabilities, tolerance) of the frequency
#: checks. The tolerance is at least 5 binomial standard errors sqrt(p(1-p)/n) of every entry.
EPSILON_GREEDY_CASES = {
    "greedy": ([0.0, 2.0, 1.0], 0.0, 300, 1, [0.0, 1.0, 0.0], 0.0),
    "greedy_negative": ([-3.0, -1.0, -2.0, -5.0], 0.0, 300, 2, [0.0, 1.0, 0.0, 0.0], 0.0),
    "ties": ([1.0, 3.0, 3.0, 0.0], 0.0, 4000, 3, [0.0, 0.5, 0.5, 0.0], 0.05),
    "uniform": ([0.0, 5.0, 0.0, 0.0], 1.0, 4000, 4, [0.25, 0.25, 0.25, 0.25], 0.04),
    "mixture": ([0.0, 1.0, 0.0], 0.3, 5000, 5, [0.1, 0.8, 0.1], 0.03),
}


def _fmt_q(q) -> str:
    return "[" + ", ".join(f"{v:g}" for v in np.asarray(q, dtype=float)) + "]"


def _draw_actions(epsilon_greedy: Callable, q_values, epsilon: float, n: int, seed: int) -> np.ndarray:
    """Call the student's function ``n`` times with one seeded generator; validate each action."""
    q = np.array(q_values, dtype=np.float64)
    q_copy = q.copy()
    rng = np.random.default_rng(seed)
    call = f"epsilon_greedy(q_values={_fmt_q(q)}, epsilon={epsilon:g}, rng)"
    actions = np.empty(n, dtype=np.int64)
    for i in range(n):
        action = call_student(epsilon_greedy, q, epsilon, rng, name="epsilon_greedy")
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
            raise CheckFailed(
                f"{call} returned {action!r} of type {type(action).__name__}; it must return one "
                "action as an int (a Python int or a numpy integer).\n"
                "Hint: np.argmax and rng.integers(n) give integers; rng.integers(n, size=1) or "
                "np.flatnonzero(...) give arrays. Wrap the result in int(...)."
            )
        if not 0 <= action < q.size:
            raise CheckFailed(
                f"{call} returned action {int(action)}, but there are only {q.size} actions "
                f"(valid: 0 … {q.size - 1}).\nHint: rng.integers(n) draws from 0 … n-1."
            )
        if not np.array_equal(q, q_copy):
            raise CheckFailed(
                f"{call} changed q_values to {_fmt_q(q)}.\nHint: q_values is a row of the "
                "agent's Q table; read it, don't modify it (no in-place noise or sorting)."
            )
        actions[i] = action
    return actions


def _frequency_case(epsilon_greedy: Callable, name: str) -> None:
    q, epsilon, n, seed, probs, tol = EPSILON_GREEDY_CASES[name]
    actions = _draw_actions(epsilon_greedy, q, epsilon, n, seed)
    freq = np.bincount(actions, minlength=len(q)) / n
    probs = np.asarray(probs)
    if np.all(np.abs(freq - probs) <= tol + 1e-12):
        return
    call = f"epsilon_greedy(q_values={_fmt_q(q)}, epsilon={epsilon:g}, rng)"
    counts = ", ".join(f"{a}: {c}" for a, c in enumerate(np.bincount(actions, minlength=len(q))))
    expected = ", ".join(f"{p:.3g}" for p in probs)
    got = ", ".join(f"{f:.3f}" for f in freq)
    hints = {
        "greedy": "with epsilon=0 never explore: always return an action with the largest value.",
        "greedy_negative": "with epsilon=0 return an argmax of q_values; values may be negative.",
        "ties": (
            "actions 1 and 2 share the largest value, so each must be chosen half of the time. "
            "np.argmax always returns the first maximum; choose uniformly among "
            "np.flatnonzero(q_values == q_values.max()) with rng."
        ),
        "uniform": (
            "with epsilon=1 every action, the greedy one included, has probability 1/|A|: "
            "draw the random action from all actions, e.g. rng.integers(len(q_values))."
        ),
        "mixture": (
            "pi(a|s) = 1 - eps + eps/|A| for the greedy action and eps/|A| for each other one "
            "(S&B section 5.4): explore with probability epsilon (rng.random() < epsilon) and then "
            "pick among ALL actions; otherwise act greedily."
        ),
    }
    if name == "mixture" and abs(freq[1] - 0.7) <= tol:
        hints["mixture"] += (
            " Your greedy action has frequency ≈ 0.7 = 1 - eps: the random action must be able to "
            "be the greedy one too."
        )
    raise CheckFailed(
        f"{call}, called {n} times with one seeded rng, chose the actions with the wrong "
        f"frequencies.\nExpected probabilities: [{expected}] (each within ±{tol:g})\n"
        f"Got frequencies:        [{got}]  (counts {counts})\nHint: {hints[name]}"
    )


def check_epsilon_greedy(epsilon_greedy: Callable) -> None:
    """ε-greedy: an int in range; greedy at ε = 0; ties split evenly; uniform at ε = 1;
    the right mixture at ε = 0.3; randomness taken from ``rng``; ``q_values`` untouched."""
    for name in ("greedy", "greedy_negative", "ties", "uniform", "mixture"):
        _frequency_case(epsilon_greedy, name)
    # Reproducibility: two generators with one seed must give one sequence of actions.
    q = [1.0, 3.0, 3.0, 0.0]
    first = _draw_actions(epsilon_greedy, q, 0.5, 200, 11)
    second = _draw_actions(epsilon_greedy, q, 0.5, 200, 11)
    if not np.array_equal(first, second):
        i = int(np.flatnonzero(first != second)[0])
        raise CheckFailed(
            f"epsilon_greedy(q_values={_fmt_q(q)}, epsilon=0.5, rng) gave different actions with "
            f"two generators seeded alike (call {i}: {first[i]} vs {second[i]}).\n"
            "Hint: take every random number from the rng argument (rng.random(), rng.integers(), "
            "rng.choice()), not np.random.* or the random module, so a seed reproduces a run."
        )
    passed(
        "epsilon_greedy: greedy at ε=0, ties split evenly, uniform at ε=1, "
        "right mixture at ε=0.3, reproducible from rng"
    )


# ---------------------------------------------------------------------------------------
# Q-learning and Sarsa updates
# ---------------------------------------------------------------------------------------

#: The small table both update checks start from: 3 states, 3 actions.
Q_EXAMPLE = np.array([[1.0, -1.0, 0.0], [2.0, 4.0, 3.0], [0.0, 0.0, 0.0]])


def _describe(kwargs: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in kwargs.items())


def _check_update(
    update: Callable,
    name: str,
    Q0: np.ndarray,
    kwargs: dict,
    target: float,
    mistakes: dict[str, float],
    target_text: str,
) -> None:
    """Run one update on a copy of ``Q0`` and compare the table and the returned TD error.

    ``mistakes`` maps a hint to the value Q[s, a] would take after that mistake.
    """
    s, a, alpha = kwargs["s"], kwargs["a"], kwargs["alpha"]
    Q = Q0.copy()
    inputs = f"Q={Q0.tolist()}, {_describe(kwargs)}"
    td_error = target - Q0[s, a]
    expected_Q = Q0.copy()
    expected_Q[s, a] += alpha * td_error
    # Positional, in the order of the lesson's stub, as td_control calls it (parameter names are free).
    got = call_student(update, Q, *kwargs.values(), name=name)

    # The table, in place.
    if np.array_equal(Q, Q0):
        raise CheckFailed(
            f"{name}({inputs}) left Q unchanged; expected Q[{s}, {a}] to become "
            f"{expected_Q[s, a]:.6g}.\nHint: update Q in place (Q[s, a] += alpha * td_error). "
            "Making a copy or rebinding Q = ... inside the function changes nothing for the "
            "caller, whose table must learn."
        )
    changed = np.argwhere(~np.isclose(Q, Q0))
    others = [tuple(int(i) for i in idx) for idx in changed if tuple(idx) != (s, a)]
    if others:
        raise CheckFailed(
            f"{name}({inputs}) changed Q{list(others[0])} too; only Q[{s}, {a}] (the pair that "
            f"was visited) may change.\nExpected:\n{expected_Q}\nGot:\n{Q}"
        )
    if not np.isclose(Q[s, a], expected_Q[s, a], atol=1e-9):
        hint = (
            f"the target is {target_text} = {target:.6g}, the TD error is target − Q[s, a] = "
            f"{td_error:.6g}, and Q[s, a] moves by alpha × TD error."
        )
        for why, value in mistakes.items():
            if np.isclose(Q[s, a], value, atol=1e-9):
                hint = why
                break
        raise CheckFailed(
            f"{name}({inputs}) set Q[{s}, {a}] to {Q[s, a]:.6g}, expected {expected_Q[s, a]:.6g}."
            f"\nHint: {hint}"
        )

    # The returned TD error.
    if got is None:
        raise CheckFailed(
            f"{name}({inputs}) returned None; it must return the TD error "
            f"target − Q[s, a] = {td_error:.6g} (computed before the update)."
        )
    if np.ndim(got) != 0:
        raise CheckFailed(
            f"{name}({inputs}) returned {got!r}; it must return one number, the TD error "
            f"{td_error:.6g}.\nHint: return float(td_error), not the table or a row."
        )
    returned = {
        "the new Q[s, a]": expected_Q[s, a],
        "the target": target,
        "alpha × TD error (the change of Q[s, a])": alpha * td_error,
        "the TD error computed after the update": target - expected_Q[s, a],
    }
    hint = "return the TD error δ = target − Q[s, a], with Q[s, a] read before the update."
    try:
        got_value = float(got)
    except (TypeError, ValueError):
        got_value = np.nan  # expect_close below explains that it must be a number
    for what, value in returned.items():
        if not np.isclose(value, td_error) and np.isclose(got_value, value, atol=1e-9):
            hint = f"you returned {what}; return δ = target − Q[s, a] (the old Q[s, a])."
            break
    expect_close(got, td_error, what=f"the value {name} returned (the TD error)", inputs=inputs,
                 hint=hint, atol=1e-9)


def check_q_learning_update(q_learning_update: Callable) -> None:
    """Q-learning (S&B eq. 6.8) on a 3×3 table: bootstrap with the max, none at termination,
    a self-loop, γ = 1; in place; returns the TD error."""
    Q0 = Q_EXAMPLE
    max_hint = (
        "Q-learning's target uses max over a′ of Q[s_next, a′], the best next action, not "
        "the value of action a in s_next."
    )
    alpha_hint = "you replaced Q[s, a] by the target; move it only a step alpha × TD error."
    cases = [
        # target = -1 + 0.9 * max(2, 4, 3) = 2.6; δ = 2.6 - 1 = 1.6; Q[0, 0] = 1 + 0.5 * 1.6 = 1.8
        dict(s=0, a=0, r=-1.0, s_next=1, terminated=False, alpha=0.5, gamma=0.9),
        # terminated: target = r = -1; δ = -1 - 1 = -2; Q[0, 0] = 1 + 0.5 * -2 = 0.0
        dict(s=0, a=0, r=-1.0, s_next=1, terminated=True, alpha=0.5, gamma=0.9),
        # self-loop: target = -1 + 0.9 * max(1, -1, 0) = -0.1; δ = -0.1 - (-1) = 0.9; Q[0, 1] = -0.55
        dict(s=0, a=1, r=-1.0, s_next=0, terminated=False, alpha=0.5, gamma=0.9),
        # γ = 1: target = 0.5 + max(2, 4, 3) = 4.5; δ = 4.5 - 0 = 4.5; Q[2, 2] = 0.45
        dict(s=2, a=2, r=0.5, s_next=1, terminated=False, alpha=0.1, gamma=1.0),
    ]
    for kw in cases:
        s, a, r, s2, alpha, gamma = kw["s"], kw["a"], kw["r"], kw["s_next"], kw["alpha"], kw["gamma"]
        boot = r + gamma * Q0[s2].max()
        target = r if kw["terminated"] else boot
        mistakes = {
            alpha_hint: target,
            "you added alpha × target; the step is alpha × (target − Q[s, a]).": Q0[s, a] + alpha * target,
        }
        if kw["terminated"]:
            mistakes[
                "terminated=True means s_next is terminal: the episode is over, there is no future "
                "value, so the target is just r (no gamma * max Q[s_next])."
            ] = Q0[s, a] + alpha * (boot - Q0[s, a])
        else:
            mistakes[max_hint] = Q0[s, a] + alpha * (r + gamma * Q0[s2, a] - Q0[s, a])
            mistakes["the target is r + gamma × max Q[s_next]; did you leave out gamma?"] = (
                Q0[s, a] + alpha * (r + Q0[s2].max() - Q0[s, a])
            )
        target_text = "r" if kw["terminated"] else "r + gamma × max_a′ Q[s_next, a′]"
        _check_update(q_learning_update, "q_learning_update", Q0, kw, target, mistakes, target_text)
    passed("q_learning_update: bootstraps on max Q(s′,·), not after termination, in place, returns δ")


def check_sarsa_update(sarsa_update: Callable) -> None:
    """Sarsa (S&B eq. 6.7) on a 3×3 table: bootstrap with the next action actually taken,
    none at termination, a self-loop; in place; returns the TD error."""
    Q0 = Q_EXAMPLE
    cases = [
        # target = -1 + 0.9 * Q[1, 2] = -1 + 2.7 = 1.7; δ = 1.7 - (-1) = 2.7; Q[0, 1] = 0.35
        dict(s=0, a=1, r=-1.0, s_next=1, a_next=2, terminated=False, alpha=0.5, gamma=0.9),
        # terminated: target = r = -1; δ = -1 - 1 = -2; Q[0, 0] = 1 + 0.5 * -2 = 0.0
        dict(s=0, a=0, r=-1.0, s_next=1, a_next=2, terminated=True, alpha=0.5, gamma=0.9),
        # self-loop: target = 2 + 0.8 * Q[1, 0] = 3.6; δ = 3.6 - 4 = -0.4; Q[1, 1] = 3.9
        dict(s=1, a=1, r=2.0, s_next=1, a_next=0, terminated=False, alpha=0.25, gamma=0.8),
    ]
    for kw in cases:
        s, a, r, s2, a2 = kw["s"], kw["a"], kw["r"], kw["s_next"], kw["a_next"]
        alpha, gamma = kw["alpha"], kw["gamma"]
        boot = r + gamma * Q0[s2, a2]
        target = r if kw["terminated"] else boot
        mistakes = {
            "you replaced Q[s, a] by the target; move it only a step alpha × TD error.": target,
            "you added alpha × target; the step is alpha × (target − Q[s, a]).": Q0[s, a] + alpha * target,
        }
        if kw["terminated"]:
            mistakes[
                "terminated=True means s_next is terminal: the episode is over, there is no future "
                "value, so the target is just r (no gamma * Q[s_next, a_next])."
            ] = Q0[s, a] + alpha * (boot - Q0[s, a])
        else:
            mistakes[
                "Sarsa's target uses Q[s_next, a_next], the action actually taken next; "
                "max over a′ of Q[s_next, a′] would be Q-learning."
            ] = Q0[s, a] + alpha * (r + gamma * Q0[s2].max() - Q0[s, a])
            mistakes["Sarsa bootstraps with Q[s_next, a_next], not Q[s_next, a]."] = Q0[s, a] + alpha * (
                r + gamma * Q0[s2, a] - Q0[s, a]
            )
        target_text = "r" if kw["terminated"] else "r + gamma × Q[s_next, a_next]"
        _check_update(sarsa_update, "sarsa_update", Q0, kw, target, mistakes, target_text)
    passed("sarsa_update: bootstraps on Q(s′,a′), not after termination, in place, returns δ")


__all__ = [
    "EPSILON_GREEDY_CASES",
    "Q_EXAMPLE",
    "check_epsilon_greedy",
    "check_q_learning_update",
    "check_sarsa_update",
]
