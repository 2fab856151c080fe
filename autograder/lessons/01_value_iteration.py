"""Hidden grading of lesson 01 (the same inputs as the source notebook's hidden tests).

Every comparison runs in the grader against rlcourse.tabular; the sandbox only returns the
student's outputs on these inputs.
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


# --------------------------------------------------------------------------- bellman_backup


def _backup_case(label: str, P: np.ndarray, R: np.ndarray, gamma: float, V: np.ndarray, atol: float) -> Case:
    want = ref.bellman_backup(P, R, gamma, V)

    def check(case: Case, out: Output) -> None:
        Q = as_array(single(out), want.shape, label)
        expect_close(Q, want, label, atol=atol, rtol=atol)
        unchanged(out, [P, V], label)

    return Case(label, (P, R, gamma, V), check, report=(0, 3))


def bellman_cases() -> list[Case]:
    cases = []
    for seed, gamma in enumerate([0.0, 0.5, 0.9, 0.99, 1.0]):
        P, R = checks.random_mdp(seed, n_states=7, n_actions=3)
        V = 10.0 * np.random.default_rng(100 + seed).normal(size=7)
        cases.append(_backup_case(f"random MDP (S=7, A=3, gamma={gamma})", P, R, gamma, V, 1e-8))
    P5, R5 = _env_model("rlcourse/GridWorld5x5-v0")
    cases.append(_backup_case("5x5 gridworld, gamma=0.9", P5, R5, 0.9, checks.SB_FIGURE_3_5_V_STAR.ravel(), 1e-8))
    cases.append(_backup_case("1-state MDP", np.ones((1, 1, 1)), np.array([[2.0]]), 0.5, np.array([3.0]), 1e-8))
    return cases


# --------------------------------------------------------------------------- greedy_policy


def _optimal_actions(P: np.ndarray, R: np.ndarray, gamma: float, V: np.ndarray, pi: np.ndarray, label: str) -> None:
    Q = ref.bellman_backup(P, R, gamma, V)
    if pi.min() < 0 or pi.max() >= R.shape[1]:
        raise Mismatch(f"{label}: an action index is out of range")
    if not np.allclose(Q[np.arange(len(pi)), pi], Q.max(axis=1), atol=1e-8):
        raise Mismatch(f"{label}: pi is not greedy")


def greedy_cases() -> list[Case]:
    cases = []
    for seed, gamma in enumerate([0.0, 0.5, 0.9, 0.99]):
        P, R = checks.random_mdp(10 + seed, n_states=8, n_actions=4)
        V = 10.0 * np.random.default_rng(200 + seed).normal(size=8)
        label = f"random MDP (S=8, A=4, gamma={gamma})"

        def check(case: Case, out: Output, P=P, R=R, gamma=gamma, V=V, label=label) -> None:
            pi = as_array(single(out), (8,), label, integer=True)
            _optimal_actions(P, R, gamma, V, pi, label)

        cases.append(Case(label, (P, R, gamma, V), check))
    P5, R5 = _env_model("rlcourse/GridWorld5x5-v0")
    v_star, _ = ref.value_iteration(P5, R5, 0.9)

    def check5(case: Case, out: Output) -> None:
        pi = as_array(single(out), (25,), case.label, integer=True)
        _optimal_actions(P5, R5, 0.9, v_star, pi, case.label)

    cases.append(Case("5x5 gridworld, greedy policy of v*", (P5, R5, 0.9, v_star), check5))
    return cases


# --------------------------------------------------------------------------- policy_evaluation


def _evaluation_case(label: str, P, R, gamma, policy, want, atol: float = 1e-6, **kwargs) -> Case:
    def check(case: Case, out: Output) -> None:
        V = as_array(single(out), want.shape, label)
        expect_close(V, want, label, atol=atol, rtol=0.0)

    return Case(label, (P, R, gamma, policy), check, kwargs=kwargs)


def evaluation_cases() -> list[Case]:
    cases = []
    rng = np.random.default_rng(300)
    for seed, gamma in enumerate([0.0, 0.5, 0.9, 0.95]):
        P, R = checks.random_mdp(20 + seed, n_states=7, n_actions=3)
        pi = rng.integers(0, 3, size=7)
        probs = rng.dirichlet(np.ones(3), size=7)
        for policy, kind in [(pi, "deterministic"), (probs, "stochastic")]:
            want = ref.policy_evaluation(P, R, gamma, policy)
            cases.append(_evaluation_case(f"random MDP (gamma={gamma}), {kind} policy", P, R, gamma, policy, want))
    P5, R5 = _env_model("rlcourse/GridWorld5x5-v0")
    uniform = np.full((25, 4), 0.25)
    v5 = ref.policy_evaluation(P5, R5, 0.9, uniform)
    cases.append(_evaluation_case("5x5 gridworld, random policy, gamma=0.9", P5, R5, 0.9, uniform, v5))
    P4, R4 = _env_model("rlcourse/GridWorld4x4-v0")
    _, pi4 = ref.policy_iteration(P4, R4, 1.0)
    cases.append(_evaluation_case("4x4 gridworld, gamma=1, optimal policy", P4, R4, 1.0, pi4,
                                  checks.SB_EXAMPLE_4_1_V_STAR.ravel()))
    Pf, Rf = _env_model("FrozenLake-v1")
    uf = np.full((16, 4), 0.25)
    cases.append(_evaluation_case("FrozenLake, random policy, gamma=0.99", Pf, Rf, 0.99, uf,
                                  ref.policy_evaluation(Pf, Rf, 0.99, uf)))
    cases.append(_evaluation_case("5x5 gridworld with tol=1e-3", P5, R5, 0.9, uniform, v5, atol=1e-2, tol=1e-3))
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


def value_iteration_cases() -> list[Case]:
    cases = []
    for seed, gamma in enumerate([0.0, 0.5, 0.9, 0.95]):
        P, R = checks.random_mdp(30 + seed, n_states=9, n_actions=3)
        cases.append(_solver_case(f"random MDP (S=9, gamma={gamma})", P, R, gamma, 1e-6, False))
    cases.append(_solver_case("FrozenLake-v1, gamma=0.99", *_env_model("FrozenLake-v1"), 0.99, 1e-6, False))
    cases.append(_solver_case("4x4 gridworld, gamma=1", *_env_model("rlcourse/GridWorld4x4-v0"), 1.0, 1e-6, False))
    cases.append(_solver_case("5x5 gridworld with tol=1e-3", *_env_model("rlcourse/GridWorld5x5-v0"), 0.9, 1e-2,
                              False, tol=1e-3))
    return cases


def policy_iteration_cases() -> list[Case]:
    cases = []
    for seed, gamma in enumerate([0.0, 0.5, 0.9, 0.95]):
        P, R = checks.random_mdp(40 + seed, n_states=9, n_actions=3)
        cases.append(_solver_case(f"random MDP (S=9, gamma={gamma})", P, R, gamma, 1e-5, True))
    cases.append(_solver_case("FrozenLake-v1, gamma=0.99", *_env_model("FrozenLake-v1"), 0.99, 1e-5, True))
    cases.append(_solver_case("5x5 gridworld, gamma=0.8", *_env_model("rlcourse/GridWorld5x5-v0"), 0.8, 1e-5, True))
    return cases


# Each solver is graded with the reference versions of the earlier functions it may call,
# so a wrong bellman_backup costs its own question only.
_HELPERS = (
    "bellman_backup=rlcourse.tabular:bellman_backup",
    "greedy_policy=rlcourse.tabular:greedy_policy",
    "policy_evaluation=rlcourse.tabular:policy_evaluation",
)

QUESTIONS = [
    GradedQuestion("bellman_backup_tests", "bellman_backup", bellman_cases),
    GradedQuestion("greedy_policy_tests", "greedy_policy", greedy_cases, helpers=_HELPERS[:1]),
    GradedQuestion("policy_evaluation_tests", "policy_evaluation", evaluation_cases, helpers=_HELPERS[:1]),
    GradedQuestion("value_iteration_tests", "value_iteration", value_iteration_cases, helpers=_HELPERS[:2]),
    GradedQuestion("policy_iteration_tests", "policy_iteration", policy_iteration_cases, helpers=_HELPERS),
]
