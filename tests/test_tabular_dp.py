"""Dynamic programming against the textbook's tables, each other, and Monte Carlo."""

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp

import rlcourse  # noqa: F401
from rlcourse.envs import GridWorldEnv, gridworld_4x4, gridworld_5x5
from rlcourse.tabular import (
    bellman_backup,
    greedy_policy,
    mdp_from_env,
    policy_evaluation,
    policy_iteration,
    value_iteration,
)

# Sutton & Barto (2018), Figure 4.1 (k = ∞): random policy on the 4x4 grid, γ = 1.
SB_4X4_RANDOM = np.array(
    [[0, -14, -20, -22], [-14, -18, -20, -20], [-20, -20, -18, -14], [-22, -20, -14, 0]], float
)
# Figure 3.2: random policy on the 5x5 grid of Example 3.5, γ = 0.9 (one decimal).
SB_5X5_RANDOM = np.array(
    [
        [3.3, 8.8, 4.4, 5.3, 1.5],
        [1.5, 3.0, 2.3, 1.9, 0.5],
        [0.1, 0.7, 0.7, 0.4, -0.4],
        [-1.0, -0.4, -0.4, -0.6, -1.2],
        [-1.9, -1.3, -1.2, -1.4, -2.0],
    ]
)
# Figure 3.5: v* of the same grid.
SB_5X5_OPTIMAL = np.array(
    [
        [22.0, 24.4, 22.0, 19.4, 17.5],
        [19.8, 22.0, 19.8, 17.8, 16.0],
        [17.8, 19.8, 17.8, 16.0, 14.4],
        [16.0, 17.8, 16.0, 14.4, 13.0],
        [14.4, 16.0, 14.4, 13.0, 11.7],
    ]
)


def uniform(n_states, n_actions=4):
    return np.full((n_states, n_actions), 1.0 / n_actions)


def random_mdp(seed, n_states=6, n_actions=3):
    rng = np.random.default_rng(seed)
    P = rng.random((n_states, n_actions, n_states)) ** 3
    P /= P.sum(axis=2, keepdims=True)
    return P, rng.normal(size=(n_states, n_actions))


@pytest.mark.parametrize("method", ["exact", "iterative", "inplace"])
def test_example_4_1_random_policy(method):
    P, R = mdp_from_env(gridworld_4x4())
    V = policy_evaluation(P, R, 1.0, uniform(16), method=method)
    np.testing.assert_allclose(V.reshape(4, 4), SB_4X4_RANDOM, atol=1e-6)


def test_example_4_1_optimal_values_are_minus_steps_to_the_corner():
    P, R = mdp_from_env(gridworld_4x4())
    V, pi = value_iteration(P, R, 1.0)
    rows, cols = np.divmod(np.arange(16), 4)
    steps = np.minimum(rows + cols, (3 - rows) + (3 - cols))
    np.testing.assert_allclose(V, -steps)
    V_pi = policy_evaluation(P, R, 1.0, pi)
    np.testing.assert_allclose(V_pi, V)


@pytest.mark.parametrize("method", ["exact", "iterative", "inplace"])
def test_figure_3_2_random_policy(method):
    P, R = mdp_from_env(gridworld_5x5())
    V = policy_evaluation(P, R, 0.9, uniform(25), method=method)
    np.testing.assert_allclose(V.reshape(5, 5), SB_5X5_RANDOM, atol=0.05 + 1e-9)


def test_figure_3_5_optimal_values_by_value_and_policy_iteration():
    P, R = mdp_from_env(gridworld_5x5())
    V_vi, pi_vi = value_iteration(P, R, 0.9)
    V_pi, pi_pi = policy_iteration(P, R, 0.9)
    np.testing.assert_allclose(V_vi.reshape(5, 5), SB_5X5_OPTIMAL, atol=0.05 + 1e-9)
    np.testing.assert_allclose(V_vi, V_pi, atol=1e-8)
    # Both policies are optimal: evaluating either gives v*.
    for pi in (pi_vi, pi_pi):
        np.testing.assert_allclose(policy_evaluation(P, R, 0.9, pi), V_pi, atol=1e-8)
    # From A every action is optimal (the jump); elsewhere greedy_policy reproduces VI's choice.
    np.testing.assert_array_equal(greedy_policy(P, R, 0.9, V_vi), pi_vi)


@pytest.mark.parametrize("seed", range(5))
def test_random_mdps_exact_iterative_inplace_vi_pi_agree(seed):
    P, R = random_mdp(seed)
    gamma = 0.95
    policy = np.random.default_rng(seed).dirichlet(np.ones(3), size=6)
    exact = policy_evaluation(P, R, gamma, policy)
    # The Bellman expectation equation holds: v = r_π + γ P_π v.
    r_pi = (policy * R).sum(1)
    P_pi = np.einsum("sa,sat->st", policy, P)
    np.testing.assert_allclose(exact, r_pi + gamma * P_pi @ exact, atol=1e-10)
    for method in ("iterative", "inplace"):
        np.testing.assert_allclose(policy_evaluation(P, R, gamma, policy, method=method), exact, atol=1e-8)
    V_vi, _ = value_iteration(P, R, gamma, tol=1e-12)
    V_pi, pi = policy_iteration(P, R, gamma)
    np.testing.assert_allclose(V_vi, V_pi, atol=1e-9)
    # Bellman optimality: V = max_a q(s, a).
    np.testing.assert_allclose(bellman_backup(P, R, gamma, V_pi).max(1), V_pi, atol=1e-9)


def test_bellman_backup_by_hand():
    # Two states, two actions. From s0: a0 stays (+1), a1 goes to s1 (0). s1 absorbing, +2.
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = P[0, 1, 1] = P[1, :, 1] = 1.0
    R = np.array([[1.0, 0.0], [2.0, 2.0]])
    Q = bellman_backup(P, R, 0.5, np.array([10.0, 20.0]))
    np.testing.assert_allclose(Q, [[1 + 5, 0 + 10], [2 + 10, 2 + 10]])
    V, pi = value_iteration(P, R, 0.5)
    # v*(s1) = 2 / (1 - 0.5) = 4; v*(s0) = max(1 + 0.5 v0, 0.5 * 4) -> v0 = 2 both ways, tie.
    np.testing.assert_allclose(V, [2.0, 4.0], atol=1e-9)


def test_sparse_path_matches_dense():
    env = GridWorldEnv(6, 7, terminal_states=[41], jumps={8: (30, 3.0)})
    P_sparse, R = env.transition_matrix(sparse=True)
    P_dense, _ = env.transition_matrix(sparse=False)
    for gamma in (0.9, 1.0):
        V_s, pi_s = value_iteration(P_sparse, R, gamma)
        V_d, pi_d = value_iteration(P_dense, R, gamma)
        np.testing.assert_allclose(V_s, V_d)
        np.testing.assert_array_equal(pi_s, pi_d)
        for method in ("exact", "iterative", "inplace"):
            np.testing.assert_allclose(
                policy_evaluation(P_sparse, R, gamma, pi_s, method=method),
                policy_evaluation(P_dense, R, gamma, pi_d, method=method),
                atol=1e-8,
            )
        np.testing.assert_allclose(policy_iteration(P_sparse, R, gamma)[0], V_d, atol=1e-8)


def test_mdp_from_env_returns_sparse_for_large_models():
    env = GridWorldEnv(40, 40, terminal_states=[0])
    P, R = mdp_from_env(env)
    assert sp.issparse(P) and P.shape == (6400, 1600) and R.shape == (1600, 4)
    P_ref, R_ref = env.transition_matrix(sparse=True)
    assert (P != P_ref).nnz == 0 and np.array_equal(R, R_ref)


@pytest.mark.parametrize(
    "env_id, kwargs, gamma",
    [
        ("FrozenLake-v1", {}, 0.95),
        ("CliffWalking-v1", {}, 0.95),
        ("Taxi-v4", {}, 0.9),
    ],
)
def test_mdp_from_env_toy_text_values_match_monte_carlo(env_id, kwargs, gamma):
    """v* from the extracted model equals the discounted return measured by running the
    greedy policy in the real environment (an independent check of mdp_from_env)."""
    env = gym.make(env_id, **kwargs)
    P, R = mdp_from_env(env)
    V, pi = value_iteration(P, R, gamma)
    V_pi, pi_pi = policy_iteration(P, R, gamma)
    np.testing.assert_allclose(V, V_pi, atol=1e-6)
    n = 3000 if env_id == "FrozenLake-v1" else 300
    start_states = []
    returns = []
    for i in range(n):
        s0, _ = env.reset(seed=i)
        start_states.append(s0)
        g, discount, done, s = 0.0, 1.0, False, s0
        while not done:
            s, r, term, trunc, _ = env.step(int(pi[s]))
            g += discount * r
            discount *= gamma
            done = term or trunc
        returns.append(g)
    returns = np.array(returns)
    expected = V[np.array(start_states)]
    # Deterministic envs: equal per episode (up to the time limit, far beyond these paths).
    # FrozenLake is slippery: the mean return agrees within 4 standard errors.
    se = returns.std() / np.sqrt(n) + 1e-9
    assert abs(returns.mean() - expected.mean()) < 4 * se + 1e-6


def test_terminal_states_are_absorbing_with_zero_value():
    env = gym.make("FrozenLake-v1")
    P, R = mdp_from_env(env)
    V, _ = value_iteration(P, R, 0.99)
    holes_and_goal = [5, 7, 11, 12, 15]
    np.testing.assert_allclose(V[holes_and_goal], 0.0)
    for s in holes_and_goal:
        np.testing.assert_allclose(P[s, :, s], 1.0)
    assert V[14] > 0.5  # next to the goal


# --- bad input -----------------------------------------------------------------------


def good_mdp():
    P, R = mdp_from_env(gridworld_4x4())
    return P, R


def test_rows_not_summing_to_one():
    P, R = good_mdp()
    P = P.copy()
    P[3, 2, 2] += 0.5
    with pytest.raises(ValueError, match=r"P\[3, 2, :\] sums to 1.5"):
        value_iteration(P, R, 0.9)


def test_negative_probability():
    P, R = good_mdp()
    P = P.copy()
    P[3, 2, 2] -= 0.5
    P[3, 2, 1] += 0.5
    with pytest.raises(ValueError, match="negative"):
        policy_evaluation(P, R, 0.9, np.zeros(16, int))


@pytest.mark.parametrize(
    "bad, match",
    [
        (lambda P, R: (P[:, :3], R), "P must have shape"),
        (lambda P, R: (P, R[:-1]), "P must have shape"),
        (lambda P, R: (P, R.ravel()), "R must have shape"),
        (lambda P, R: (sp.csr_matrix(P.reshape(64, 16))[:60], R), "sparse P must have shape"),
    ],
)
def test_shape_mismatches(bad, match):
    P, R = bad(*good_mdp())
    with pytest.raises(ValueError, match=match):
        value_iteration(P, R, 0.9)


@pytest.mark.parametrize("gamma", [-0.1, 1.5, float("nan"), "0.9x"])
def test_gamma_outside_unit_interval(gamma):
    P, R = good_mdp()
    with pytest.raises(ValueError, match="gamma"):
        value_iteration(P, R, gamma)


def test_gamma_one_with_a_policy_that_never_terminates():
    P, R = good_mdp()
    always_up = np.zeros(16, dtype=int)  # the top row bumps into the wall forever
    with pytest.raises(ValueError, match="gamma=1 diverges"):
        policy_evaluation(P, R, 1.0, always_up)
    with pytest.raises(ValueError, match="gamma=1 diverges"):
        policy_evaluation(P, R, 1.0, always_up, method="iterative")


def test_gamma_one_value_iteration_on_a_continuing_task_fails_clearly():
    P, R = mdp_from_env(gridworld_5x5())
    with pytest.raises(ValueError, match="did not converge"):
        value_iteration(P, R, 1.0, max_sweeps=500)


@pytest.mark.parametrize(
    "policy, match",
    [(np.zeros(15, int), "policy must have shape"), (np.full(16, 7), "actions must be in"),
     (np.full((16, 4), 0.3), "sum to 1")],
)
def test_bad_policies(policy, match):
    P, R = good_mdp()
    with pytest.raises(ValueError, match=match):
        policy_evaluation(P, R, 0.9, policy)


def test_mdp_from_env_rejects_envs_without_a_model():
    with pytest.raises(ValueError, match="toy-text"):
        mdp_from_env(gym.make("CartPole-v1"))
