"""Hidden grading of lesson 01.

The inputs are drawn from the generator each ``cases`` function is given (the course
secret's): random MDPs of random sizes, random value tables and policies, and the lesson's
gridworlds and FrozenLake. Every comparison runs in the grader against rlcourse.tabular; the
sandbox only returns the student's outputs on these inputs.
"""

from __future__ import annotations

from functools import cache

import numpy as np

import rlcourse.tabular as ref
from autograder.spec import (
    Case,
    GradedQuestion,
    Mismatch,
    Output,
    as_array,
    expect_close,
    pair,
    single,
    unchanged,
)
from rlcourse.checks import lesson01 as checks


@cache
def _env_model(env_id: str) -> tuple[np.ndarray, np.ndarray]:
    import gymnasium as gym

    import rlcourse.envs  # noqa: F401  (registers the gridworlds)

    return ref.mdp_from_env(gym.make(env_id))


def _random_mdp(rng: np.random.Generator, min_actions: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A random dense MDP of random size: 2 to 12 states, ``min_actions`` to 5 actions, each
    p(·|s,a) on a random fraction of the states."""
    n_states, n_actions = int(rng.integers(2, 13)), int(rng.integers(min_actions, 6))
    return checks.random_mdp(int(rng.integers(2**31)), n_states=n_states, n_actions=n_actions,
                             density=float(rng.uniform(0.2, 0.8)))


def _discounts(rng: np.random.Generator, top: float) -> list[tuple[float, str]]:
    """(γ, label) for γ = 0, two drawn in between, and ``top`` (the edges stay: no bootstrap,
    and the slowest). Labels name the range, not the drawn value."""
    return [(0.0, "gamma=0"), (float(rng.uniform(0.3, 0.7)), "gamma in (0.3, 0.7)"),
            (float(rng.uniform(0.8, 0.95)), "gamma in (0.8, 0.95)"), (top, f"gamma={top}")]


# --------------------------------------------------------------------------- bellman_backup


def _backup_case(label: str, P: np.ndarray, R: np.ndarray, gamma: float, V: np.ndarray, atol: float) -> Case:
    want = ref.bellman_backup(P, R, gamma, V)

    def check(case: Case, out: Output) -> None:
        Q = as_array(single(out), want.shape, label)
        expect_close(Q, want, label, atol=atol, rtol=atol)
        unchanged(out, [P, V], label)

    return Case(label, (P, R, gamma, V), check, report=(0, 3))


def bellman_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for gamma, text in [*_discounts(rng, 0.99), (1.0, "gamma=1")]:
        P, R = _random_mdp(rng)
        S, A = R.shape
        V = 10.0 * rng.normal(size=S)
        cases.append(_backup_case(f"random MDP (S={S}, A={A}, {text})", P, R, gamma, V, 1e-8))
    P5, R5 = _env_model("rlcourse/GridWorld5x5-v0")
    cases.append(_backup_case("5x5 gridworld, gamma=0.9, random V", P5, R5, 0.9, 10.0 * rng.normal(size=25), 1e-8))
    cases.append(_backup_case("1-state MDP", np.ones((1, 1, 1)), np.array([[2.0]]), 0.5, np.array([3.0]), 1e-8))
    return cases


# --------------------------------------------------------------------------- greedy_policy


def _optimal_actions(P: np.ndarray, R: np.ndarray, gamma: float, V: np.ndarray, pi: np.ndarray, label: str) -> None:
    Q = ref.bellman_backup(P, R, gamma, V)
    if pi.min() < 0 or pi.max() >= R.shape[1]:
        raise Mismatch(f"{label}: an action index is out of range")
    if not np.allclose(Q[np.arange(len(pi)), pi], Q.max(axis=1), atol=1e-8):
        raise Mismatch(f"{label}: pi is not greedy")


def greedy_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for gamma, text in _discounts(rng, 0.99):
        P, R = _random_mdp(rng, min_actions=2)
        S, A = R.shape
        V = 10.0 * rng.normal(size=S)
        label = f"random MDP (S={S}, A={A}, {text})"

        def check(case: Case, out: Output, P=P, R=R, gamma=gamma, V=V, label=label) -> None:
            pi = as_array(single(out), V.shape, label, integer=True)
            _optimal_actions(P, R, gamma, V, pi, label)

        cases.append(Case(label, (P, R, gamma, V), check))
    P5, R5 = _env_model("rlcourse/GridWorld5x5-v0")
    gamma5 = float(rng.uniform(0.7, 0.95))
    v_star, _ = ref.value_iteration(P5, R5, gamma5)

    def check5(case: Case, out: Output) -> None:
        pi = as_array(single(out), (25,), case.label, integer=True)
        _optimal_actions(P5, R5, gamma5, v_star, pi, case.label)

    cases.append(Case("5x5 gridworld, greedy policy of v* (gamma in (0.7, 0.95))", (P5, R5, gamma5, v_star), check5))
    return cases


# --------------------------------------------------------------------------- policy_evaluation


def _evaluation_case(label: str, P, R, gamma, policy, want, atol: float = 1e-6, **kwargs) -> Case:
    def check(case: Case, out: Output) -> None:
        V = as_array(single(out), want.shape, label)
        expect_close(V, want, label, atol=atol, rtol=0.0)

    return Case(label, (P, R, gamma, policy), check, kwargs=kwargs)


def _random_optimal_policy(rng: np.random.Generator, P: np.ndarray, R: np.ndarray, gamma: float) -> np.ndarray:
    """One of the optimal deterministic policies, ties between optimal actions broken at random."""
    v_star, _ = ref.value_iteration(P, R, gamma)
    q_star = ref.bellman_backup(P, R, gamma, v_star)
    optimal = np.isclose(q_star, v_star[:, None], atol=1e-9)
    return np.array([rng.choice(np.flatnonzero(row)) for row in optimal])


def evaluation_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for gamma, text in _discounts(rng, 0.95):
        P, R = _random_mdp(rng)
        S, A = R.shape
        pi, probs = rng.integers(0, A, size=S), rng.dirichlet(np.ones(A), size=S)
        for policy, kind in [(pi, "deterministic"), (probs, "stochastic")]:
            want = ref.policy_evaluation(P, R, gamma, policy)
            cases.append(_evaluation_case(f"random MDP (S={S}, A={A}, {text}), {kind} policy", P, R,
                                          gamma, policy, want))
    P5, R5 = _env_model("rlcourse/GridWorld5x5-v0")
    probs5 = rng.dirichlet(np.ones(4), size=25)
    v5 = ref.policy_evaluation(P5, R5, 0.9, probs5)
    cases.append(_evaluation_case("5x5 gridworld, a random stochastic policy, gamma=0.9", P5, R5, 0.9, probs5, v5))
    # gamma = 1 needs a policy that reaches a terminal corner: an optimal one (any tie-break
    # gives the book's v*)
    P4, R4 = _env_model("rlcourse/GridWorld4x4-v0")
    pi4 = _random_optimal_policy(rng, P4, R4, 1.0)
    cases.append(_evaluation_case("4x4 gridworld, gamma=1, optimal policy", P4, R4, 1.0, pi4,
                                  checks.SB_EXAMPLE_4_1_V_STAR.ravel()))
    Pf, Rf = _env_model("FrozenLake-v1")
    probs_f = rng.dirichlet(np.ones(4), size=16)
    cases.append(_evaluation_case("FrozenLake, a random stochastic policy, gamma=0.99", Pf, Rf, 0.99, probs_f,
                                  ref.policy_evaluation(Pf, Rf, 0.99, probs_f)))
    cases.append(_evaluation_case("5x5 gridworld with tol=1e-3", P5, R5, 0.9, probs5, v5, atol=1e-2, tol=1e-3))
    return cases


# --------------------------------------------------------------------------- solvers


def _solver_case(label: str, P, R, gamma, atol: float, evaluate_pi: bool, **kwargs) -> Case:
    v_star, _ = ref.value_iteration(P, R, gamma)

    def check(case: Case, out: Output) -> None:
        V_raw, pi_raw = pair(out, label)
        V = as_array(V_raw, v_star.shape, f"{label}, V")
        expect_close(V, v_star, f"{label}, V", atol=atol, rtol=0.0)
        if kwargs:  # the loose-tolerance case checks V only
            return
        pi = as_array(pi_raw, v_star.shape, f"{label}, pi", integer=True)
        if pi.min() < 0 or pi.max() >= R.shape[1]:
            raise Mismatch(f"{label}: an action index in pi is out of range")
        if evaluate_pi:
            ok = np.allclose(ref.policy_evaluation(P, R, gamma, pi), v_star, atol=atol)
        else:
            q_star = ref.bellman_backup(P, R, gamma, v_star)
            ok = np.allclose(q_star[np.arange(len(pi)), pi], v_star, atol=atol)
        if not ok:
            raise Mismatch(f"{label}: pi is not optimal")

    return Case(label, (P, R, gamma), check, kwargs=kwargs)


def value_iteration_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for gamma, text in _discounts(rng, 0.95):
        P, R = _random_mdp(rng)
        S, A = R.shape
        cases.append(_solver_case(f"random MDP (S={S}, A={A}, {text})", P, R, gamma, 1e-6, False))
    cases.append(_solver_case("FrozenLake-v1, gamma=0.99", *_env_model("FrozenLake-v1"), 0.99, 1e-6, False))
    cases.append(_solver_case("4x4 gridworld, gamma=1", *_env_model("rlcourse/GridWorld4x4-v0"), 1.0, 1e-6, False))
    cases.append(_solver_case("5x5 gridworld with tol=1e-3", *_env_model("rlcourse/GridWorld5x5-v0"), 0.9, 1e-2,
                              False, tol=1e-3))
    return cases


def policy_iteration_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for gamma, text in _discounts(rng, 0.95):
        P, R = _random_mdp(rng)
        S, A = R.shape
        cases.append(_solver_case(f"random MDP (S={S}, A={A}, {text})", P, R, gamma, 1e-5, True))
    cases.append(_solver_case("FrozenLake-v1, gamma=0.99", *_env_model("FrozenLake-v1"), 0.99, 1e-5, True))
    gamma5 = float(rng.uniform(0.7, 0.9))
    cases.append(_solver_case("5x5 gridworld, gamma in (0.7, 0.9)", *_env_model("rlcourse/GridWorld5x5-v0"), gamma5,
                              1e-5, True))
    return cases


# Each solver is graded with the reference versions of the earlier functions it may call,
# so a wrong bellman_backup costs its own question only.
_HELPERS = (
    "bellman_backup=rlcourse.tabular:bellman_backup",
    "greedy_policy=rlcourse.tabular:greedy_policy",
    "policy_evaluation=rlcourse.tabular:policy_evaluation",
)

QUESTIONS = [
    GradedQuestion("bellman_backup_tests", "bellman_backup", bellman_cases, visible=checks.check_bellman_backup),
    GradedQuestion("greedy_policy_tests", "greedy_policy", greedy_cases, helpers=_HELPERS[:1],
                   visible=checks.check_greedy_policy),
    GradedQuestion("policy_evaluation_tests", "policy_evaluation", evaluation_cases, helpers=_HELPERS[:1],
                   visible=checks.check_policy_evaluation),
    GradedQuestion("value_iteration_tests", "value_iteration", value_iteration_cases, helpers=_HELPERS[:2],
                   visible=checks.check_value_iteration),
    GradedQuestion("policy_iteration_tests", "policy_iteration", policy_iteration_cases, helpers=_HELPERS,
                   visible=checks.check_policy_iteration),
]
