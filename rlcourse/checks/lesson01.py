"""Visible checks for lesson 01 (value iteration): MDPs, Bellman backups, DP solvers.

Each ``check_*`` function calls the student's implementation on small inputs whose answers
were worked out by hand or read from Sutton & Barto (2018), never from the student's own
outputs or from :mod:`rlcourse.tabular`. On success it prints one line and returns ``None``
(so a test cell never ends with a value nbgrader could read as partial credit); on failure
it raises :class:`~rlcourse.checks.CheckFailed` naming the input, the expected and the
returned values, and a hint aimed at the most likely mistake.

The models used here are built in this module from first principles (the gridworld rules
of S&B Examples 3.5 and 4.1), independently of :mod:`rlcourse.envs`.

Also provided for lessons and hidden tests: :func:`tiny_mdp` (the 2-state MDP students can
solve with pen and paper), :func:`gridworld_4x4_model`, :func:`gridworld_5x5_model`,
:func:`random_mdp` (seeded random MDPs) and the book's value tables.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from rlcourse.checks import CheckFailed, call_student, expect_close, passed

# ---------------------------------------------------------------------------------------
# Reference numbers from Sutton & Barto (2018)
# ---------------------------------------------------------------------------------------

#: Example 4.1 / Figure 4.1 (k = ∞): the equiprobable random policy on the 4×4 grid, γ = 1.
SB_EXAMPLE_4_1_V_RANDOM = np.array(
    [
        [0.0, -14.0, -20.0, -22.0],
        [-14.0, -18.0, -20.0, -20.0],
        [-20.0, -20.0, -18.0, -14.0],
        [-22.0, -20.0, -14.0, 0.0],
    ]
)

#: v* on the 4×4 grid at γ = 1: minus the number of steps to the nearest terminal corner.
SB_EXAMPLE_4_1_V_STAR = np.array(
    [
        [0.0, -1.0, -2.0, -3.0],
        [-1.0, -2.0, -3.0, -2.0],
        [-2.0, -3.0, -2.0, -1.0],
        [-3.0, -2.0, -1.0, 0.0],
    ]
)

#: Figure 3.2: the equiprobable random policy on the 5×5 grid of Example 3.5, γ = 0.9
#: (one decimal, as printed in the book).
SB_FIGURE_3_2_V_RANDOM = np.array(
    [
        [3.3, 8.8, 4.4, 5.3, 1.5],
        [1.5, 3.0, 2.3, 1.9, 0.5],
        [0.1, 0.7, 0.7, 0.4, -0.4],
        [-1.0, -0.4, -0.4, -0.6, -1.2],
        [-1.9, -1.3, -1.2, -1.4, -2.0],
    ]
)

#: Figure 3.5: v* of the 5×5 grid of Example 3.5, γ = 0.9 (one decimal, as printed).
SB_FIGURE_3_5_V_STAR = np.array(
    [
        [22.0, 24.4, 22.0, 19.4, 17.5],
        [19.8, 22.0, 19.8, 17.8, 16.0],
        [17.8, 19.8, 17.8, 16.0, 14.4],
        [16.0, 17.8, 16.0, 14.4, 13.0],
        [14.4, 16.0, 14.4, 13.0, 11.7],
    ]
)

# The book prints one decimal; compare with a little more than half a unit in that place.
_BOOK_ATOL = 0.051

# Actions of the gridworlds: 0 = up, 1 = right, 2 = down, 3 = left.
_MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))
_ARROWS = ("↑", "→", "↓", "←")

TINY_GAMMA = 0.5

#: A correct solution needs milliseconds per check; a loop that never ends is stopped after
#: this many seconds with a hint (where SIGALRM exists and the check runs in the main thread).
TIME_LIMIT_S = 30.0


# ---------------------------------------------------------------------------------------
# Models
# ---------------------------------------------------------------------------------------


def tiny_mdp() -> tuple[np.ndarray, np.ndarray]:
    """The 2-state, 2-action MDP of the lesson (fresh copies each call).

    ========  ========  ============================  ======
    state     action    next state                    reward
    ========  ========  ============================  ======
    0         0         0                             0
    0         1         1                             +1
    1         0         0 or 1, probability ½ each    +2
    1         1         1                             −1
    ========  ========  ============================  ======

    With γ = ½: v* = (2.8, 3.6) and π* = (1, 0).
    """
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = 1.0
    P[0, 1, 1] = 1.0
    P[1, 0, :] = 0.5
    P[1, 1, 1] = 1.0
    R = np.array([[0.0, 1.0], [2.0, -1.0]])
    return P, R


def _grid_next_states(n_rows: int, n_cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Next state of every (s, a) on a walled grid, and whether the move hit the wall."""
    n_states = n_rows * n_cols
    nxt = np.zeros((n_states, 4), dtype=np.int64)
    wall = np.zeros((n_states, 4), dtype=bool)
    for s in range(n_states):
        r, c = divmod(s, n_cols)
        for a, (dr, dc) in enumerate(_MOVES):
            r2, c2 = r + dr, c + dc
            if 0 <= r2 < n_rows and 0 <= c2 < n_cols:
                nxt[s, a] = r2 * n_cols + c2
            else:
                nxt[s, a], wall[s, a] = s, True
    return nxt, wall


def _model_from_next_states(nxt: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n_states, n_actions = nxt.shape
    P = np.zeros((n_states, n_actions, n_states))
    for s in range(n_states):
        P[s, np.arange(n_actions), nxt[s]] = 1.0
    return P, R


def gridworld_4x4_model() -> tuple[np.ndarray, np.ndarray]:
    """S&B Example 4.1 as ``(P, R)``: corners 0 and 15 terminal (absorbing, reward 0),
    reward −1 on every other move; moves off the grid leave the state unchanged."""
    nxt, _ = _grid_next_states(4, 4)
    R = np.full((16, 4), -1.0)
    for t in (0, 15):
        nxt[t] = t
        R[t] = 0.0
    return _model_from_next_states(nxt, R)


def gridworld_5x5_model() -> tuple[np.ndarray, np.ndarray]:
    """S&B Example 3.5 as ``(P, R)``: from A = (0,1) every action jumps to A′ = (4,1) with
    +10, from B = (0,3) to B′ = (2,3) with +5; a move off the grid costs −1; all else 0."""
    nxt, wall = _grid_next_states(5, 5)
    R = np.where(wall, -1.0, 0.0)
    for s, (target, reward) in {1: (21, 10.0), 3: (13, 5.0)}.items():
        nxt[s] = target
        R[s] = reward
    return _model_from_next_states(nxt, R)


def random_mdp(
    seed: int, n_states: int = 6, n_actions: int = 3, density: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """A random dense MDP ``(P, R)`` from a seeded generator (for hidden tests).

    Each p(·|s,a) puts Dirichlet weights on a random subset of about ``density``·S next
    states (at least one); rewards are standard normal. Deterministic given the arguments.
    """
    rng = np.random.default_rng(seed)
    P = np.zeros((n_states, n_actions, n_states))
    for s in range(n_states):
        for a in range(n_actions):
            k = max(1, int(round(density * n_states)))
            support = rng.choice(n_states, size=k, replace=False)
            P[s, a, support] = rng.dirichlet(np.ones(k))
    R = rng.normal(size=(n_states, n_actions))
    return P, R


# ---------------------------------------------------------------------------------------
# Helpers (independent of the student's code and of rlcourse.tabular)
# ---------------------------------------------------------------------------------------


def _exact_values(P: np.ndarray, R: np.ndarray, gamma: float, probs: np.ndarray,
                  terminal=()) -> np.ndarray:
    """v_π by solving (I − γ P_π) v = r_π over the non-terminal states (v = 0 on terminals)."""
    n_states = R.shape[0]
    P_pi = np.einsum("sa,sat->st", probs, P)
    r_pi = (probs * R).sum(axis=1)
    free = np.setdiff1d(np.arange(n_states), np.asarray(terminal, dtype=np.int64))
    V = np.zeros(n_states)
    A = np.eye(free.size) - gamma * P_pi[np.ix_(free, free)]
    V[free] = np.linalg.solve(A, r_pi[free])
    return V


def _one_hot(pi: np.ndarray, n_actions: int) -> np.ndarray:
    return np.eye(n_actions)[pi]


def _fmt(x) -> str:
    return np.array2string(np.asarray(x), precision=4, suppress_small=True, separator=", ")


class _TimedOut(BaseException):
    """Raised inside the student's code when the time limit is reached (a BaseException, so
    that an ``except Exception`` in a student's loop does not swallow it)."""


@contextmanager
def _time_limit(seconds: float | None) -> Iterator[None]:
    usable = (
        seconds is not None
        and hasattr(signal, "setitimer")
        and threading.current_thread() is threading.main_thread()
        and signal.getitimer(signal.ITIMER_REAL)[0] == 0  # leave anyone else's timer alone
    )
    if not usable:
        yield
        return

    def _alarm(signum, frame):
        raise _TimedOut()

    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


_LOOP_HINT = (
    "does your loop end? It should stop once max_s |V_new(s) - V(s)| < tol. If the values "
    "keep growing, check that bellman_backup multiplies by gamma (its check must pass first) "
    "and that V is replaced by V_new after each sweep."
)


_PI_LOOP_HINT = (
    "does your loop end? Stop when the policy no longer changes; because of ties, keep the "
    "current action unless the greedy action is better by more than 1e-6 (S&B Exercise 4.4). "
    "Your policy_evaluation must pass its check first."
)


def _call(fn: Callable, *args, name: str, inputs: str, timeout_hint: str = _LOOP_HINT,
          **kwargs):
    """Call the student's function with copies of the inputs; explain exceptions."""
    copies = [np.array(a, copy=True) if isinstance(a, np.ndarray) else a for a in args]
    try:
        with _time_limit(TIME_LIMIT_S):
            out = call_student(fn, *copies, name=name, **kwargs)
    except _TimedOut:
        raise CheckFailed(
            f"{name} did not return within {TIME_LIMIT_S:.0f} s on {inputs}.\n"
            f"Hint: {timeout_hint}"
        ) from None
    except CheckFailed:
        raise
    except Exception as err:  # the student's bug: show which input triggered it
        raise CheckFailed(
            f"{name} raised {type(err).__name__}: {err}\non {inputs}.\n"
            "Hint: read the traceback above this message to find the failing line."
        ) from err
    for original, copy in zip(args, copies, strict=True):
        if isinstance(original, np.ndarray) and not np.array_equal(original, copy):
            raise CheckFailed(
                f"{name} changed one of its input arrays on {inputs}.\n"
                "Hint: compute new arrays (e.g. V_new = ...) instead of writing into P, R, V or "
                "policy."
            )
    if out is None:
        raise CheckFailed(f"{name} returned None on {inputs}.\nHint: did you forget `return`?")
    return out


def _float_array(got, *, name: str, inputs: str) -> np.ndarray:
    try:
        return np.asarray(got, dtype=np.float64)
    except (TypeError, ValueError):
        raise CheckFailed(
            f"{name} should return a numpy array on {inputs}, got {type(got).__name__}: {got!r}"
        ) from None


def _policy_array(got, n_states: int, n_actions: int, *, name: str, inputs: str) -> np.ndarray:
    """The student's policy as (S,) ints, or a CheckFailed saying what is wrong with it."""
    arr = _float_array(got, name=name, inputs=inputs)
    if arr.shape == (n_states, n_actions):
        raise CheckFailed(
            f"{name} returned an array of shape {arr.shape} on {inputs}; a greedy policy has "
            f"one action per state, shape ({n_states},).\n"
            "Hint: take np.argmax(Q, axis=1) instead of returning Q."
        )
    if arr.shape != (n_states,):
        hint = (
            "\nHint: the argmax is over actions (axis=1), once for each state."
            if arr.shape == (n_actions,) or arr.ndim == 0
            else ""
        )
        raise CheckFailed(
            f"{name} returned shape {arr.shape} on {inputs}; expected ({n_states},): one "
            f"action per state.{hint}"
        )
    if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
        raise CheckFailed(
            f"{name} returned non-integer actions on {inputs}: {_fmt(arr)}.\n"
            "Hint: a deterministic policy holds action indices (np.argmax gives them)."
        )
    pi = arr.astype(np.int64)
    if pi.min() < 0 or pi.max() >= n_actions:
        raise CheckFailed(
            f"{name} returned actions outside 0..{n_actions - 1} on {inputs}: {_fmt(pi)}"
        )
    return pi


_NOT_CONVERGED_HINT = (
    "your values are close but not converged. Stop only when the largest change over all "
    "states, np.max(np.abs(V_new - V)), is below tol (not the mean, not a fixed number of "
    "sweeps), and keep the default tol=1e-10."
)


def _diagnose(got: np.ndarray, candidates: list[tuple[np.ndarray, str]], default: str,
              expected=None) -> str:
    """The hint of the first known mistake whose output matches ``got``; else, when ``got``
    is within a few percent of ``expected``, a convergence hint; else ``default``."""
    for wrong, hint in candidates:
        wrong = np.asarray(wrong, dtype=np.float64)
        if wrong.shape == got.shape and np.allclose(got, wrong, atol=1e-6, rtol=1e-6):
            return hint
    if expected is not None:
        expected = np.asarray(expected, dtype=np.float64)
        if expected.shape == got.shape and np.allclose(got, expected, rtol=0.05, atol=0.05):
            return _NOT_CONVERGED_HINT
    return default


def _grid_state(s: int, n_cols: int) -> str:
    r, c = divmod(int(s), n_cols)
    return f"state {s} (row {r}, column {c})"


# ---------------------------------------------------------------------------------------
# bellman_backup
# ---------------------------------------------------------------------------------------

_BACKUP_HINT = (
    "q(s, a) = r(s, a) + γ Σ_s' p(s'|s, a) V(s'). With P of shape (S, A, S), `P @ V` "
    "has shape (S, A) and holds the expected next value of every (s, a)."
)


def _backup_mistakes(P, R, gamma, V) -> list[tuple[np.ndarray, str]]:
    EV = P @ V
    return [
        (R + EV, "it looks like γ is missing: multiply the expected next value by gamma."),
        (gamma * EV, "it looks like the reward r(s, a) is missing: "
                     "q = r + γ·(expected next value)."),
        (R + gamma * V[:, None], "it looks like you used V(s) instead of Σ_s' p(s'|s,a) V(s'): "
         "sum over the next state s' (the last axis of P)."),
        (R + gamma * np.einsum("sat,s->ta", P, V), "it looks like V was paired with the wrong "
         "axis of P: sum over the last axis (s'), i.e. P @ V."),
    ]


def check_bellman_backup(bellman_backup: Callable) -> None:
    """Check ``bellman_backup(P, R, gamma, V)`` → Q (S, A) on hand-computed examples."""
    name = "bellman_backup"
    P, R = tiny_mdp()
    cases = [
        (np.array([10.0, 20.0]), TINY_GAMMA, np.array([[5.0, 11.0], [9.5, 9.0]]),
         "the 2-state MDP (checks.tiny_mdp()) with gamma=0.5, V=[10, 20]"),
        (np.array([10.0, 20.0]), 0.0, R.copy(),
         "the 2-state MDP with gamma=0 (then Q must equal R), V=[10, 20]"),
    ]
    for V, gamma, expected, inputs in cases:
        got = _float_array(_call(bellman_backup, P, R, gamma, V, name=name, inputs=inputs),
                           name=name, inputs=inputs)
        hint = _diagnose(got, _backup_mistakes(P, R, gamma, V), _BACKUP_HINT)
        if got.shape == (2,):
            hint = "return the whole table Q of shape (S, A); the max over actions comes later."
        expect_close(got, expected, what=f"{name}(P, R, gamma, V)", inputs=inputs, hint=hint)

    # 4×4 gridworld at γ = 1 with the random policy's values (S&B Example 4.1): every move
    # costs −1 and lands on a neighbour, so q(s, a) = −1 + v(neighbour); terminals give 0.
    P4, R4 = gridworld_4x4_model()
    V4 = SB_EXAMPLE_4_1_V_RANDOM.ravel()
    nxt, _ = _grid_next_states(4, 4)
    expected = -1.0 + V4[nxt]
    expected[[0, 15]] = 0.0
    inputs = "the 4×4 gridworld of S&B Example 4.1 (S=16, A=4) with gamma=1 and V = v_random"
    got = _float_array(_call(bellman_backup, P4, R4, 1.0, V4, name=name, inputs=inputs),
                       name=name, inputs=inputs)
    hint = _diagnose(got, _backup_mistakes(P4, R4, 1.0, V4), _BACKUP_HINT)
    if got.shape == (16,):
        hint = "return the whole table Q of shape (S, A); the max over actions comes later."
    expect_close(got, expected, what=f"{name}(P, R, gamma, V)", inputs=inputs,
                 hint=hint + " Here q(s, a) = −1 + V(the neighbour that a leads to).")
    passed(f"{name}: hand-computed Q on the 2-state MDP (gamma=0.5 and 0) and the 4×4 gridworld")


# ---------------------------------------------------------------------------------------
# greedy_policy
# ---------------------------------------------------------------------------------------


def check_greedy_policy(greedy_policy: Callable) -> None:
    """Check ``greedy_policy(P, R, gamma, V)`` → π (S,) ints, allowing any tie-break."""
    name = "greedy_policy"
    P, R = tiny_mdp()
    cases = [
        # Q = [[5, 11], [9.5, 9]]
        (np.array([10.0, 20.0]), TINY_GAMMA, np.array([1, 0]),
         "the 2-state MDP with gamma=0.5, V=[10, 20] (Q = [[5, 11], [9.5, 9]])"),
        # Q = [[10, 1], [7, -1]]
        (np.array([20.0, 0.0]), TINY_GAMMA, np.array([0, 0]),
         "the 2-state MDP with gamma=0.5, V=[20, 0] (Q = [[10, 1], [7, -1]])"),
    ]
    for V, gamma, expected, inputs in cases:
        got = _policy_array(_call(greedy_policy, P, R, gamma, V, name=name, inputs=inputs),
                            2, 2, name=name, inputs=inputs)
        if not np.array_equal(got, expected):
            Q = R + gamma * P @ V
            if np.array_equal(got, np.argmin(Q, axis=1)):
                hint = "you picked the worst action: use argmax, not argmin."
            elif np.array_equal(got, np.argmax(R, axis=1)):
                hint = ("your policy maximises the immediate reward only: rank actions by "
                        "q(s, a) = r(s, a) + γ Σ p(s'|s,a) V(s') (your bellman_backup).")
            else:
                hint = ("π(s) = argmax_a q(s, a) with q from bellman_backup(P, R, gamma, V); "
                        "if you use your bellman_backup, its check must pass first.")
            raise CheckFailed(
                f"{name}(P, R, gamma, V) is not right for {inputs}.\nExpected: {_fmt(expected)}\n"
                f"Got:      {_fmt(got)}\nHint: {hint}"
            )

    # 4×4 gridworld: the greedy policy w.r.t. v_random (S&B Figure 4.1, k = ∞). Ties are
    # allowed: any action leading to a best neighbour is right.
    P4, R4 = gridworld_4x4_model()
    V4 = SB_EXAMPLE_4_1_V_RANDOM.ravel()
    nxt, _ = _grid_next_states(4, 4)
    inputs = "the 4×4 gridworld (S&B Example 4.1) with gamma=1 and V = v_random"
    got = _policy_array(_call(greedy_policy, P4, R4, 1.0, V4, name=name, inputs=inputs),
                        16, 4, name=name, inputs=inputs)
    for s in range(1, 15):
        q = -1.0 + V4[nxt[s]]
        best = np.flatnonzero(np.isclose(q, q.max()))
        if got[s] not in best:
            raise CheckFailed(
                f"{name} is not right for {inputs}: in {_grid_state(s, 4)} it chose "
                f"{_ARROWS[got[s]]} (action {got[s]}), but q(s, ·) = {_fmt(q)} for "
                f"(↑, →, ↓, ←), so the best action(s) are "
                f"{', '.join(f'{_ARROWS[a]} ({a})' for a in best)}.\n"
                "Hint: π(s) = argmax_a q(s, a); check the axis of your argmax."
            )
    passed(f"{name}: greedy actions on the 2-state MDP and the 4×4 gridworld (S&B Figure 4.1)")


# ---------------------------------------------------------------------------------------
# policy_evaluation
# ---------------------------------------------------------------------------------------


def _evaluation_mistakes(P, R, gamma, probs) -> list[tuple[np.ndarray, str]]:
    r_pi = (probs * R).sum(axis=1)
    v_greedy = np.zeros(R.shape[0])
    for _ in range(2000):
        v_greedy = (R + gamma * P @ v_greedy).max(axis=1)
    return [
        (r_pi, "this is r_π, the result of a single sweep from V = 0: repeat the sweep "
               "until the largest change max_s |V_new(s) − V(s)| is below tol."),
        (v_greedy, "this is v*, not v_π: a fixed policy averages q(s, a) with weights π(a|s) "
                   "instead of taking the max over actions."),
    ]


_EVALUATION_HINT = (
    "iterate V_new(s) = Σ_a π(a|s) [r(s, a) + γ Σ_s' p(s'|s,a) V(s')] from V = 0 until "
    "max_s |V_new(s) − V(s)| < tol. For an (S,) policy of ints, π(a|s) is 1 for a = "
    "policy[s] (np.eye(A)[policy] makes the (S, A) table). If you use your bellman_backup, "
    "its check must pass first."
)


def check_policy_evaluation(policy_evaluation: Callable) -> None:
    """Check ``policy_evaluation(P, R, gamma, policy, tol)`` on hand-solvable examples."""
    name = "policy_evaluation"
    P, R = tiny_mdp()
    cases = [
        # π = (0, 0): v0 = 0.5 v0 → 0;  v1 = 2 + 0.5 (v0 + v1)/2 → 8/3
        (np.array([0, 0]), TINY_GAMMA, np.array([0.0, 8.0 / 3.0]),
         "the 2-state MDP with gamma=0.5 and the deterministic policy [0, 0] "
         "(an (S,) array of ints)"),
        # π(a|s) = ½ everywhere: both values are exactly 1
        (np.full((2, 2), 0.5), TINY_GAMMA, np.array([1.0, 1.0]),
         "the 2-state MDP with gamma=0.5 and the stochastic policy π(a|s) = 0.5 (an (S, A) array)"),
        (np.array([1, 0]), 0.0, np.array([1.0, 2.0]),
         "the 2-state MDP with gamma=0 and policy [1, 0] (then V(s) = r(s, π(s)))"),
    ]
    P4, R4 = gridworld_4x4_model()
    cases.append(
        (np.full((16, 4), 0.25), 1.0, SB_EXAMPLE_4_1_V_RANDOM.ravel(),
         "the 4×4 gridworld with gamma=1 and the equiprobable random policy (S&B Example 4.1)")
    )
    for policy, gamma, expected, inputs in cases:
        PP, RR = (P, R) if expected.size == 2 else (P4, R4)
        got = _float_array(
            _call(policy_evaluation, PP, RR, gamma, policy, name=name, inputs=inputs),
            name=name, inputs=inputs,
        )
        probs = policy if policy.ndim == 2 else _one_hot(policy, RR.shape[1])
        hint = _diagnose(got, _evaluation_mistakes(PP, RR, gamma, probs), _EVALUATION_HINT,
                         expected)
        atol = 1e-6 if expected.size == 2 else 1e-4
        show = got.reshape(4, 4) if got.size == 16 else got
        exp_show = expected.reshape(4, 4) if expected.size == 16 else expected
        expect_close(show, exp_show, what=f"{name}(P, R, gamma, policy)", inputs=inputs,
                     hint=hint, atol=atol)
    passed(f"{name}: hand-solved 2-state values (ints and (S, A) policies, gamma=0.5 and 0) "
           "and S&B Example 4.1's table")


# ---------------------------------------------------------------------------------------
# value_iteration and policy_iteration
# ---------------------------------------------------------------------------------------


def _unpack(out, *, name: str, inputs: str):
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise CheckFailed(
            f"{name} should return a pair (V, pi) on {inputs}, got {type(out).__name__}"
            f"{f' of length {len(out)}' if hasattr(out, '__len__') else ''}.\n"
            "Hint: end with `return V, pi`."
        )
    return out[0], out[1]


def _check_optimal_solver(fn: Callable, name: str) -> None:
    """Shared by check_value_iteration and check_policy_iteration."""
    loop_hint = _LOOP_HINT if name == "value_iteration" else _PI_LOOP_HINT
    sweep_hint = (
        "V_{k+1}(s) = max_a [r(s, a) + γ Σ_s' p(s'|s,a) V_k(s')], from V_0 = 0, until "
        "max_s |V_{k+1}(s) − V_k(s)| < tol; then pi = argmax_a of the backup of the final V."
        if name == "value_iteration"
        else "start from the random policy; alternate policy_evaluation and greedy_policy "
        "until the policy no longer changes; return the final policy's values and the policy."
    )

    # 1. The 2-state MDP: v* = (2.8, 3.6), π* = (1, 0) (π* gives v1 = 2 + (v0 + v1)/4 and
    #    v0 = 1 + v1/2, and neither state gains by switching).
    P, R = tiny_mdp()
    inputs = "the 2-state MDP with gamma=0.5"
    V, pi = _unpack(_call(fn, P, R, TINY_GAMMA, name=name, inputs=inputs, timeout_hint=loop_hint),
                    name=name, inputs=inputs)
    V_arr = _float_array(V, name=name, inputs=inputs)
    if (V_arr.shape == (2,) and np.allclose(V_arr, [1, 0]) and np.shape(pi) == (2,)
            and np.allclose(np.asarray(pi, dtype=np.float64), [2.8, 3.6])):
        raise CheckFailed(f"{name} seems to return (pi, V) on {inputs}.\nHint: return V, pi.")
    mistakes = [(R.max(axis=1), "this is max_a r(s, a), one sweep from V = 0: keep sweeping "
                                "until the values stop changing (max |V_new − V| < tol).")]
    expect_close(V_arr, [2.8, 3.6], what=f"V from {name}", inputs=inputs,
                 hint=_diagnose(V_arr, mistakes, sweep_hint, [2.8, 3.6]))
    pi = _policy_array(pi, 2, 2, name=f"pi from {name}", inputs=inputs)
    if not np.array_equal(pi, [1, 0]):
        raise CheckFailed(
            f"pi from {name} is not right for {inputs}.\nExpected: [1, 0]\nGot:      {_fmt(pi)}\n"
            "Hint: V is right, so take the greedy policy of the final V: "
            "argmax over actions of bellman_backup(P, R, gamma, V)."
        )

    # 2. S&B Example 3.5 / Figure 3.5: the 5×5 grid at γ = 0.9. Exactly, v*(A) = 10/(1 − γ⁵)
    #    (jump to A′, four steps up, repeat), v*(A′) = γ⁴ v*(A), v*(B) = 5 + γ v*(B′) with
    #    v*(B′) = γ⁴ v*(A).
    P5, R5 = gridworld_5x5_model()
    gamma = 0.9
    inputs = "the 5×5 gridworld of S&B Example 3.5 with gamma=0.9"
    V, pi = _unpack(_call(fn, P5, R5, gamma, name=name, inputs=inputs, timeout_hint=loop_hint),
                    name=name, inputs=inputs)
    V_arr = _float_array(V, name=name, inputs=inputs)
    if V_arr.shape != (25,):
        raise CheckFailed(f"V from {name} has shape {V_arr.shape} on {inputs}; expected (25,).")
    expect_close(V_arr.reshape(5, 5), SB_FIGURE_3_5_V_STAR, what=f"V from {name}",
                 inputs=inputs + " (expected: S&B Figure 3.5, one decimal)", atol=_BOOK_ATOL,
                 rtol=0.0, hint=_diagnose(V_arr.reshape(5, 5), [], sweep_hint,
                                          SB_FIGURE_3_5_V_STAR))
    vA = 10.0 / (1.0 - gamma**5)
    exact = {1: ("A", vA), 21: ("A′", gamma**4 * vA), 3: ("B", 5.0 + gamma**5 * vA)}
    for s, (label, value) in exact.items():
        if not np.isclose(V_arr[s], value, atol=1e-6, rtol=0.0):
            raise CheckFailed(
                f"V from {name} at {label} ({_grid_state(s, 5)}) is {V_arr[s]:.8f} on {inputs}; "
                f"the exact value is {value:.8f} (v*(A) = 10/(1 − γ⁵)).\n"
                "Hint: your values are close but not converged: use the tolerance `tol` on the "
                "largest change over all states, and keep sweeping until it is met."
            )
    pi = _policy_array(pi, 25, 4, name=f"pi from {name}", inputs=inputs)
    v_pi = _exact_values(P5, R5, gamma, _one_hot(pi, 4))
    worst = int(np.argmax(SB_FIGURE_3_5_V_STAR.ravel() - v_pi))
    if SB_FIGURE_3_5_V_STAR.ravel()[worst] - v_pi[worst] > _BOOK_ATOL:
        raise CheckFailed(
            f"pi from {name} is not optimal on {inputs}: following it from "
            f"{_grid_state(worst, 5)} (first action {_ARROWS[pi[worst]]}) earns "
            f"{v_pi[worst]:.2f}, but v* there is {SB_FIGURE_3_5_V_STAR.ravel()[worst]:.1f}.\n"
            "Hint: pi must be greedy with respect to the final V: "
            "argmax over actions of r(s, a) + γ Σ p(s'|s,a) V(s')."
        )
    passed(f"{name}: v* and π* of the 2-state MDP and of S&B's 5×5 gridworld (Figure 3.5)")


def check_value_iteration(value_iteration: Callable) -> None:
    """Check ``value_iteration(P, R, gamma, tol)`` → ``(V, pi)`` against hand-derived v*."""
    _check_optimal_solver(value_iteration, "value_iteration")


def check_policy_iteration(policy_iteration: Callable) -> None:
    """Check ``policy_iteration(P, R, gamma)`` → ``(V, pi)``; also γ = 1 on the 4×4 grid."""
    name = "policy_iteration"
    _check_optimal_solver(policy_iteration, name)
    P4, R4 = gridworld_4x4_model()
    inputs = "the 4×4 gridworld of S&B Example 4.1 with gamma=1"
    V, pi = _unpack(_call(policy_iteration, P4, R4, 1.0, name=name, inputs=inputs,
                          timeout_hint=_PI_LOOP_HINT),
                    name=name, inputs=inputs)
    V_arr = _float_array(V, name=name, inputs=inputs)
    shown = V_arr.reshape(4, 4) if V_arr.size == 16 else V_arr
    expect_close(shown, SB_EXAMPLE_4_1_V_STAR, what=f"V from {name}",
                 inputs=inputs + " (v* = −steps to the nearest corner)", atol=1e-6,
                 hint="start from the equiprobable random policy (every deterministic start "
                      "could loop forever at gamma=1), evaluate, improve, repeat until stable.")
    pi = _policy_array(pi, 16, 4, name=f"pi from {name}", inputs=inputs)
    nxt, _ = _grid_next_states(4, 4)
    v_star = SB_EXAMPLE_4_1_V_STAR.ravel()
    for s in range(1, 15):
        if v_star[nxt[s, pi[s]]] != v_star[s] + 1:
            raise CheckFailed(
                f"pi from {name} is not optimal on {inputs}: in {_grid_state(s, 4)} it moves "
                f"{_ARROWS[pi[s]]}, which does not bring the agent closer to a corner.\n"
                "Hint: return the final, stable policy together with its values."
            )
    passed(f"{name}: also v* = −(steps to the nearest corner) on the 4×4 gridworld at gamma=1")


__all__ = [
    "SB_EXAMPLE_4_1_V_RANDOM",
    "SB_EXAMPLE_4_1_V_STAR",
    "SB_FIGURE_3_2_V_RANDOM",
    "SB_FIGURE_3_5_V_STAR",
    "TINY_GAMMA",
    "check_bellman_backup",
    "check_greedy_policy",
    "check_policy_evaluation",
    "check_policy_iteration",
    "check_value_iteration",
    "gridworld_4x4_model",
    "gridworld_5x5_model",
    "random_mdp",
    "tiny_mdp",
]
