"""The visible checks of lesson 01 (rlcourse.checks.lesson01).

Each check must pass the reference implementation, and fail with an informative
``CheckFailed`` (naming the input and carrying a hint) for a stub and for plausible mistakes.
The hidden cases of the grading spec, drawn from two course secrets, must do the same (pass
or fail, without a message).
"""

from __future__ import annotations

import signal

import gymnasium as gym
import numpy as np
import pytest

import rlcourse.tabular as ref
from autograder.hidden import run_cases
from autograder.spec import draw_cases, find_spec, load_spec
from rlcourse.checks import CheckFailed
from rlcourse.checks import lesson01 as checks

# ---------------------------------------------------------------------------------------
# Plausible student implementations (right and wrong)
# ---------------------------------------------------------------------------------------


def stub(*args, **kwargs):
    raise NotImplementedError()


def as_probs(policy, n_actions):
    policy = np.asarray(policy)
    return np.eye(n_actions)[policy] if policy.ndim == 1 else policy


def evaluation_loop(P, R, gamma, policy, tol=1e-10, backup=ref.bellman_backup):
    probs = as_probs(policy, R.shape[1])
    V = np.zeros(R.shape[0])
    while True:
        V_new = (probs * backup(P, R, gamma, V)).sum(axis=1)
        if np.max(np.abs(V_new - V)) < tol:
            return V_new
        V = V_new


def vi_loop(P, R, gamma, tol=1e-10, backup=ref.bellman_backup, stop=None, max_sweeps=None):
    V, k = np.zeros(R.shape[0]), 0
    while True:
        V_new, k = backup(P, R, gamma, V).max(axis=1), k + 1
        done = np.max(np.abs(V_new - V)) < tol if stop is None else stop(V_new, V)
        if done or (max_sweeps is not None and k >= max_sweeps):
            return V_new, np.argmax(backup(P, R, gamma, V_new), axis=1)
        V = V_new


def pi_loop(P, R, gamma, margin=1e-6, stop_after=None, evaluate=evaluation_loop):
    n_states, n_actions = R.shape
    policy, pi, it = np.full((n_states, n_actions), 1.0 / n_actions), None, 0
    while True:
        V = evaluate(P, R, gamma, policy)
        Q = ref.bellman_backup(P, R, gamma, V)
        new_pi = np.argmax(Q, axis=1)
        it += 1
        if stop_after is not None and it >= stop_after:
            return V, new_pi
        if pi is not None:
            if margin is not None:
                keep = Q[np.arange(n_states), new_pi] <= Q[np.arange(n_states), pi] + margin
                new_pi = np.where(keep, pi, new_pi)
            if np.array_equal(new_pi, pi):
                return V, pi
        pi = policy = new_pi


def no_gamma_backup(P, R, gamma, V):
    return R + P @ V


@pytest.fixture
def short_time_limit(monkeypatch):
    monkeypatch.setattr(checks, "TIME_LIMIT_S", 1.0)


def failure(check, fn) -> str:
    with pytest.raises(CheckFailed) as info:
        check(fn)
    return str(info.value)


# ---------------------------------------------------------------------------------------
# The models and tables the checks rely on
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "env_id, model",
    [
        ("rlcourse/GridWorld4x4-v0", checks.gridworld_4x4_model),
        ("rlcourse/GridWorld5x5-v0", checks.gridworld_5x5_model),
    ],
)
def test_models_match_the_environments(env_id, model):
    P_env, R_env = ref.mdp_from_env(gym.make(env_id))
    P, R = model()
    np.testing.assert_array_equal(P, P_env)
    np.testing.assert_array_equal(R, R_env)


def test_book_tables_match_the_reference():
    P4, R4 = checks.gridworld_4x4_model()
    v_random = ref.policy_evaluation(P4, R4, 1.0, np.full((16, 4), 0.25)).reshape(4, 4)
    np.testing.assert_allclose(v_random, checks.SB_EXAMPLE_4_1_V_RANDOM, atol=1e-8)
    np.testing.assert_allclose(ref.value_iteration(P4, R4, 1.0)[0].reshape(4, 4),
                               checks.SB_EXAMPLE_4_1_V_STAR, atol=1e-8)
    P5, R5 = checks.gridworld_5x5_model()
    v_random5 = ref.policy_evaluation(P5, R5, 0.9, np.full((25, 4), 0.25)).reshape(5, 5)
    np.testing.assert_allclose(v_random5, checks.SB_FIGURE_3_2_V_RANDOM, atol=0.051)
    np.testing.assert_allclose(ref.value_iteration(P5, R5, 0.9)[0].reshape(5, 5),
                               checks.SB_FIGURE_3_5_V_STAR, atol=0.051)


def test_tiny_mdp_hand_solution():
    P, R = checks.tiny_mdp()
    V, pi = ref.value_iteration(P, R, checks.TINY_GAMMA)
    np.testing.assert_allclose(V, [2.8, 3.6], atol=1e-9)
    np.testing.assert_array_equal(pi, [1, 0])
    np.testing.assert_allclose(ref.policy_evaluation(P, R, 0.5, np.full((2, 2), 0.5)), [1, 1])
    np.testing.assert_allclose(ref.policy_evaluation(P, R, 0.5, np.array([0, 0])), [0, 8 / 3])
    P[0, 0, 0] = 7.0  # a fresh copy each call
    assert checks.tiny_mdp()[0][0, 0, 0] == 1.0


def test_random_mdp_is_valid_and_deterministic():
    P, R = checks.random_mdp(3, n_states=7, n_actions=3)
    ref.validate_mdp(P, R, 0.9)
    assert P.shape == (7, 3, 7) and R.shape == (7, 3)
    P2, R2 = checks.random_mdp(3, n_states=7, n_actions=3)
    np.testing.assert_array_equal(P, P2)
    np.testing.assert_array_equal(R, R2)
    assert not np.array_equal(P, checks.random_mdp(4, n_states=7, n_actions=3)[0])


# ---------------------------------------------------------------------------------------
# Each check passes the reference (and prints one line, returns None)
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "check, fn",
    [
        (checks.check_bellman_backup, ref.bellman_backup),
        (checks.check_greedy_policy, ref.greedy_policy),
        (checks.check_policy_evaluation, ref.policy_evaluation),
        (checks.check_policy_evaluation,
         lambda P, R, g, pi, tol=1e-10: ref.policy_evaluation(P, R, g, pi, tol, "iterative")),
        (checks.check_policy_evaluation,
         lambda P, R, g, pi, tol=1e-10: ref.policy_evaluation(P, R, g, pi, tol, "inplace")),
        (checks.check_policy_evaluation, evaluation_loop),
        (checks.check_value_iteration, ref.value_iteration),
        (checks.check_value_iteration, vi_loop),
        (checks.check_policy_iteration, ref.policy_iteration),
        (checks.check_policy_iteration, pi_loop),
    ],
)
def test_check_passes_reference(check, fn, capsys):
    assert check(fn) is None  # a test cell must not end with a value
    out, err = capsys.readouterr()
    assert out.startswith("✔") and err == ""


def test_greedy_check_accepts_any_tie_break():
    def last_best(P, R, gamma, V):
        Q = ref.bellman_backup(P, R, gamma, V)
        return Q.shape[1] - 1 - np.argmax(Q[:, ::-1], axis=1)

    checks.check_greedy_policy(last_best)


def test_check_restores_the_alarm():
    before = signal.getsignal(signal.SIGALRM)
    checks.check_value_iteration(ref.value_iteration)
    assert signal.getsignal(signal.SIGALRM) is before
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


# ---------------------------------------------------------------------------------------
# Stubs
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "check, name",
    [
        (checks.check_bellman_backup, "bellman_backup"),
        (checks.check_greedy_policy, "greedy_policy"),
        (checks.check_policy_evaluation, "policy_evaluation"),
        (checks.check_value_iteration, "value_iteration"),
        (checks.check_policy_iteration, "policy_iteration"),
    ],
)
def test_check_fails_for_stub(check, name):
    msg = failure(check, stub)
    assert name in msg and "not implemented yet" in msg and "NotImplementedError" in msg


# ---------------------------------------------------------------------------------------
# Plausible mistakes: the message names the input, shows expected vs got, and hints
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "wrong, hint",
    [
        (no_gamma_backup, "γ is missing"),
        (lambda P, R, g, V: g * (P @ V), "reward r(s, a) is missing"),
        (lambda P, R, g, V: R + g * np.asarray(V)[:, None], "instead of Σ_s' p(s'|s,a) V(s')"),
        (lambda P, R, g, V: R + g * np.einsum("sat,s->ta", P, V), "wrong axis"),
        (lambda P, R, g, V: (R + g * (P @ V)).max(axis=1), "whole table Q"),
    ],
)
def test_bellman_backup_mistakes(wrong, hint):
    msg = failure(checks.check_bellman_backup, wrong)
    assert hint in msg
    assert "2-state MDP" in msg or "4×4 gridworld" in msg  # which input
    assert "Expected" in msg or "shape" in msg


def test_bellman_backup_no_gamma_message_is_complete():
    msg = failure(checks.check_bellman_backup, no_gamma_backup)
    assert "gamma=0.5, V=[10, 20]" in msg
    assert "Expected:\n[[ 5.  11. ]\n [ 9.5  9. ]]" in msg
    assert "Got:\n[[10. 21.]\n [17. 19.]]" in msg


TINY, GRID4 = "2-state MDP", "4×4 gridworld"


@pytest.mark.parametrize(
    "wrong, where, hint",
    [
        (lambda P, R, g, V: np.argmin(ref.bellman_backup(P, R, g, V), axis=1), TINY, "argmin"),
        (lambda P, R, g, V: np.argmax(R, axis=1), TINY, "immediate reward"),
        (lambda P, R, g, V: ref.bellman_backup(P, R, g, V), TINY, "instead of returning Q"),
        # on the 2-state MDP (S = A) the wrong axis happens to give the right actions
        (lambda P, R, g, V: np.argmax(ref.bellman_backup(P, R, g, V), axis=0), GRID4,
         "over actions (axis=1)"),
        (lambda P, R, g, V: ref.bellman_backup(P, R, g, V).max(axis=1), TINY,
         "non-integer actions"),
    ],
)
def test_greedy_policy_mistakes(wrong, where, hint):
    msg = failure(checks.check_greedy_policy, wrong)
    assert hint in msg and where in msg


def test_greedy_policy_wrong_in_one_gridworld_state():
    def wrong(P, R, gamma, V):
        pi = ref.greedy_policy(P, R, gamma, V)
        if len(pi) == 16:
            pi = pi.copy()
            pi[5] = 1  # right, away from the corner
        return pi

    msg = failure(checks.check_greedy_policy, wrong)
    assert "state 5 (row 1, column 1)" in msg and "best action(s)" in msg


@pytest.mark.parametrize(
    "wrong, where, hint",
    [
        # one sweep from V = 0
        (lambda P, R, g, pi, tol=1e-10: (as_probs(pi, R.shape[1]) * R).sum(axis=1),
         "deterministic policy [0, 0]", "single sweep"),
        # max over actions: value iteration instead of evaluation
        (lambda P, R, g, pi, tol=1e-10: ref.value_iteration(P, R, g)[0],
         "deterministic policy [0, 0]", "v*, not v_π"),
        # handles only integer policies (takes the argmax of a stochastic one)
        (lambda P, R, g, pi, tol=1e-10: ref.policy_evaluation(
            P, R, g, np.asarray(pi) if np.ndim(pi) == 1 else np.argmax(pi, axis=1)),
         "stochastic policy", "Σ_a π(a|s)"),
        # stops on the mean change with a loose tolerance
        (lambda P, R, g, pi, tol=1e-10: vi_like_evaluation_mean_stop(P, R, g, pi),
         "", "close but not converged"),
    ],
)
def test_policy_evaluation_mistakes(wrong, where, hint):
    msg = failure(checks.check_policy_evaluation, wrong)
    assert where in msg and hint in msg and "Expected" in msg


def vi_like_evaluation_mean_stop(P, R, gamma, policy):
    probs = as_probs(policy, R.shape[1])
    V = np.zeros(R.shape[0])
    while True:
        V_new = (probs * ref.bellman_backup(P, R, gamma, V)).sum(axis=1)
        if np.mean(np.abs(V_new - V)) < 1e-2:
            return V_new
        V = V_new


def test_policy_evaluation_that_modifies_its_input():
    def wrong(P, R, gamma, policy, tol=1e-10):
        V = ref.policy_evaluation(P, R, gamma, policy)
        R *= 1.0
        R[0, 0] += 1.0
        return V

    assert "changed one of its input arrays" in failure(checks.check_policy_evaluation, wrong)


def test_value_iteration_mistakes(short_time_limit):
    msg = failure(checks.check_value_iteration, lambda P, R, g, tol=1e-10: ref.value_iteration(
        P, R, g)[::-1])
    assert "(pi, V)" in msg

    msg = failure(checks.check_value_iteration, lambda P, R, g, tol=1e-10: vi_loop(
        P, R, g, stop=lambda new, old: np.mean(np.abs(new - old)) < 1e-2))
    assert "close but not converged" in msg and "Expected" in msg

    msg = failure(checks.check_value_iteration, lambda P, R, g, tol=1e-10: vi_loop(
        P, R, g, max_sweeps=1))
    assert "max_a r(s, a)" in msg

    msg = failure(checks.check_value_iteration, lambda P, R, g, tol=1e-10: (
        ref.value_iteration(P, R, g)[0], np.argmax(R, axis=1)))
    assert "pi from value_iteration" in msg and "greedy" in msg

    msg = failure(checks.check_value_iteration, lambda P, R, g, tol=1e-10: ref.value_iteration(
        P, R, g)[0])
    assert "pair (V, pi)" in msg

    # forgetting gamma in the backup: values grow forever, the loop never ends
    msg = failure(checks.check_value_iteration, lambda P, R, g, tol=1e-10: vi_loop(
        P, R, g, backup=no_gamma_backup))
    assert "did not return within" in msg and "multiplies by gamma" in msg


def test_value_iteration_not_converged_on_the_5x5_grid():
    # right on the 2-state MDP (sweeps until 1e-10) but loose on the 5×5 grid
    def loose(P, R, gamma, tol=1e-10):
        return vi_loop(P, R, gamma, tol=1e-10 if len(R) == 2 else 1e-1)

    msg = failure(checks.check_value_iteration, loose)
    assert "5×5 gridworld" in msg and "not converged" in msg


def test_value_iteration_suboptimal_policy_on_the_5x5_grid():
    def wrong(P, R, gamma, tol=1e-10):
        V, pi = ref.value_iteration(P, R, gamma)
        if len(pi) == 25:
            pi = pi.copy()
            pi[21] = 3 if pi[21] != 3 else 0  # A′ not heading back to A
            pi[16] = 2  # and the cell above A′ walks down
        return V, pi

    msg = failure(checks.check_value_iteration, wrong)
    assert "is not optimal" in msg and "5×5 gridworld" in msg


def test_policy_iteration_mistakes(short_time_limit):
    # returns after a single improvement: the values are those of the random policy
    msg = failure(checks.check_policy_iteration,
                  lambda P, R, g: pi_loop(P, R, g, stop_after=1))
    assert "V from policy_iteration" in msg and "Expected" in msg

    # no tie guard: on the 5×5 grid (many ties) the argmax flips between equally good actions
    # forever, as rounding noise in V breaks each tie anew. Whether a machine's own rounding
    # does that differs between CPUs (it did on an AMD EPYC, not on an Intel Xeon), so the
    # noise is made here: exact evaluation plus a seeded perturbation of 1e-12.
    rng = np.random.default_rng(0)

    def noisy_evaluation(P, R, gamma, policy):
        V = ref.policy_evaluation(P, R, gamma, policy)
        return V + 1e-12 * rng.standard_normal(V.shape)

    msg = failure(checks.check_policy_iteration, lambda P, R, g: pi_loop(
        P, R, g, margin=None, evaluate=noisy_evaluation))
    assert "did not return within" in msg and "ties" in msg and "5×5 gridworld" in msg
    # the same noise with the tie guard passes: the failure above is the missing guard's
    checks.check_policy_iteration(lambda P, R, g: pi_loop(P, R, g, evaluate=noisy_evaluation))


def test_other_exceptions_are_explained():
    def broken(P, R, gamma, V):
        return R + gamma * P @ np.append(V, 0.0)  # shapes do not align

    msg = failure(checks.check_bellman_backup, broken)
    assert "raised ValueError" in msg and "2-state MDP" in msg

    msg = failure(checks.check_greedy_policy, lambda P, R, g, V: None)
    assert "returned None" in msg and "return" in msg


# ---------------------------------------------------------------------------------------
# The hidden cases (autograder/lessons/01_value_iteration.py), drawn from two course secrets:
# whatever the secret, they pass correct implementations and catch the mistakes above
# ---------------------------------------------------------------------------------------

LESSON = "01_value_iteration"
SECRETS = ["tests-a", "tests-b"]
HIDDEN = {q.function: q for q in load_spec(find_spec(LESSON))}


def hidden_failures(function: str, fn, secret: str) -> list[str]:
    question = HIDDEN[function]
    return run_cases(question, {function: fn}, draw_cases(question, secret, LESSON))


@pytest.mark.parametrize("secret", SECRETS)
@pytest.mark.parametrize(
    "function, fn",
    [
        ("bellman_backup", ref.bellman_backup),
        ("greedy_policy", ref.greedy_policy),
        ("policy_evaluation", ref.policy_evaluation),
        ("policy_evaluation", evaluation_loop),
        ("value_iteration", ref.value_iteration),
        ("value_iteration", vi_loop),
        ("policy_iteration", ref.policy_iteration),
        ("policy_iteration", pi_loop),
    ],
)
def test_hidden_cases_pass_correct_implementations(secret, function, fn):
    assert hidden_failures(function, fn, secret) == []


def backup_that_modifies_V(P, R, gamma, V):
    V[0] += 1.0
    return ref.bellman_backup(P, R, gamma, V)


@pytest.mark.parametrize("secret", SECRETS)
@pytest.mark.parametrize(
    "function, wrong",
    [
        pytest.param("bellman_backup", no_gamma_backup, id="backup-no-gamma"),
        pytest.param("bellman_backup", lambda P, R, g, V: g * (P @ V), id="backup-no-reward"),
        pytest.param("bellman_backup", lambda P, R, g, V: R + g * np.asarray(V)[:, None], id="backup-V(s)"),
        pytest.param("bellman_backup", lambda P, R, g, V: R + g * np.einsum("sat,s->ta", P, V), id="backup-axis"),
        pytest.param("bellman_backup", lambda P, R, g, V: (R + g * (P @ V)).max(axis=1), id="backup-max"),
        pytest.param("bellman_backup", backup_that_modifies_V, id="backup-modifies-V"),
        pytest.param("greedy_policy", lambda P, R, g, V: np.argmin(ref.bellman_backup(P, R, g, V), axis=1),
                     id="greedy-argmin"),
        pytest.param("greedy_policy", lambda P, R, g, V: np.argmax(R, axis=1), id="greedy-reward-only"),
        pytest.param("greedy_policy", lambda P, R, g, V: ref.bellman_backup(P, R, g, V), id="greedy-returns-Q"),
        pytest.param("greedy_policy", lambda P, R, g, V: np.argmax(ref.bellman_backup(P, R, g, V), axis=0),
                     id="greedy-axis-0"),
        pytest.param("policy_evaluation", lambda P, R, g, pi, tol=1e-10: (as_probs(pi, R.shape[1]) * R).sum(axis=1),
                     id="evaluation-one-sweep"),
        pytest.param("policy_evaluation", lambda P, R, g, pi, tol=1e-10: ref.value_iteration(P, R, g)[0],
                     id="evaluation-v-star"),
        pytest.param("policy_evaluation", lambda P, R, g, pi, tol=1e-10: ref.policy_evaluation(
            P, R, g, np.asarray(pi) if np.ndim(pi) == 1 else np.argmax(pi, axis=1)), id="evaluation-argmax-pi"),
        pytest.param("policy_evaluation", lambda P, R, g, pi, tol=1e-10: vi_like_evaluation_mean_stop(P, R, g, pi),
                     id="evaluation-mean-stop"),
        pytest.param("value_iteration", lambda P, R, g, tol=1e-10: ref.value_iteration(P, R, g)[::-1],
                     id="vi-swapped"),
        pytest.param("value_iteration", lambda P, R, g, tol=1e-10: vi_loop(
            P, R, g, stop=lambda new, old: np.mean(np.abs(new - old)) < 1e-2), id="vi-mean-stop"),
        pytest.param("value_iteration", lambda P, R, g, tol=1e-10: vi_loop(P, R, g, max_sweeps=1), id="vi-one-sweep"),
        pytest.param("value_iteration", lambda P, R, g, tol=1e-10: (ref.value_iteration(P, R, g)[0],
                                                                    np.argmax(R, axis=1)), id="vi-reward-policy"),
        pytest.param("value_iteration", lambda P, R, g, tol=1e-10: ref.value_iteration(P, R, g)[0], id="vi-V-only"),
        pytest.param("policy_iteration", lambda P, R, g: pi_loop(P, R, g, stop_after=1), id="pi-one-improvement"),
    ],
)
def test_hidden_cases_fail_typical_mistakes(secret, function, wrong):
    assert hidden_failures(function, wrong, secret)
