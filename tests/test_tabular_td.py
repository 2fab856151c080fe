"""TD control: single steps by hand, ε-greedy statistics, convergence and maximization bias."""

import gymnasium as gym
import numpy as np
import pytest

import rlcourse  # noqa: F401
from rlcourse.envs import gridworld_4x4
from rlcourse.tabular import (
    bellman_backup,
    double_q_learning,
    double_q_learning_update,
    epsilon_greedy,
    mdp_from_env,
    q_learning,
    q_learning_update,
    sarsa,
    sarsa_update,
    td_control,
    value_iteration,
)

MAX_BIAS = "rlcourse/MaximizationBias-v0"


def test_q_learning_update_by_hand():
    Q = np.array([[0.0, 1.0], [2.0, 5.0]])
    td = q_learning_update(Q, 0, 0, r=1.0, s_next=1, terminated=False, alpha=0.5, gamma=0.9)
    # target = 1 + 0.9 * max(2, 5) = 5.5; δ = 5.5 - 0 ; Q = 0 + 0.5 * 5.5
    assert td == pytest.approx(5.5) and Q[0, 0] == pytest.approx(2.75)
    td = q_learning_update(Q, 0, 1, r=-1.0, s_next=1, terminated=True, alpha=0.5, gamma=0.9)
    assert td == pytest.approx(-2.0) and Q[0, 1] == pytest.approx(0.0)
    assert Q[1].tolist() == [2.0, 5.0]


def test_sarsa_update_uses_the_next_action_taken():
    Q = np.array([[0.0, 1.0], [2.0, 5.0]])
    td = sarsa_update(Q, 0, 0, 1.0, 1, 0, False, 0.5, 0.9)
    assert td == pytest.approx(1 + 0.9 * 2.0) and Q[0, 0] == pytest.approx(0.5 * 2.8)
    td = sarsa_update(Q, 0, 1, 3.0, 1, 1, True, 1.0, 0.9)
    assert td == pytest.approx(2.0) and Q[0, 1] == pytest.approx(3.0)


def test_double_q_update_selects_with_one_table_and_evaluates_with_the_other():
    rng = np.random.default_rng(0)
    coin = np.random.default_rng(0).random()  # the first draw decides which table learns
    Q1 = np.array([[0.0, 0.0], [1.0, 9.0]])
    Q2 = np.array([[0.0, 0.0], [4.0, -3.0]])
    td = double_q_learning_update(Q1, Q2, 0, 1, 0.5, 1, False, 1.0, 1.0, rng)
    if coin < 0.5:  # Q1 learns: argmax Q1[1] = 1, valued by Q2 -> -3
        assert td == pytest.approx(-2.5) and Q1[0, 1] == pytest.approx(-2.5) and Q2[0, 1] == 0
    else:  # Q2 learns: argmax Q2[1] = 0, valued by Q1 -> 1
        assert td == pytest.approx(1.5) and Q2[0, 1] == pytest.approx(1.5) and Q1[0, 1] == 0


def test_double_q_update_picks_each_table_half_the_time():
    rng = np.random.default_rng(1)
    Q1, Q2 = np.zeros((1, 1)), np.zeros((1, 1))
    n, picked_q1 = 4000, 0
    for i in range(1, n + 1):
        # α = 1 and a terminal target: the table that learns now holds exactly r = i.
        double_q_learning_update(Q1, Q2, 0, 0, float(i), 0, True, 1.0, 0.9, rng)
        assert (Q1[0, 0] == i) != (Q2[0, 0] == i)
        picked_q1 += Q1[0, 0] == i
    assert abs(picked_q1 / n - 0.5) < 4 * 0.5 / np.sqrt(n)


def test_epsilon_greedy_statistics():
    rng = np.random.default_rng(0)
    q = np.array([0.0, 2.0, 2.0, -1.0])
    n = 20_000
    greedy = np.bincount([epsilon_greedy(q, 0.0, rng) for _ in range(n)], minlength=4) / n
    # Ties between actions 1 and 2 are split evenly; never a non-maximal action.
    assert greedy[0] == greedy[3] == 0 and abs(greedy[1] - 0.5) < 0.02
    explore = np.bincount([epsilon_greedy(q, 1.0, rng) for _ in range(n)], minlength=4) / n
    np.testing.assert_allclose(explore, 0.25, atol=0.02)
    mixed = np.bincount([epsilon_greedy(q, 0.2, rng) for _ in range(n)], minlength=4) / n
    np.testing.assert_allclose(mixed, [0.05, 0.45, 0.45, 0.05], atol=0.02)
    assert isinstance(epsilon_greedy(q, 0.1, rng), int)


@pytest.mark.parametrize("epsilon", [-0.1, 1.1])
def test_epsilon_greedy_rejects_bad_epsilon(epsilon):
    with pytest.raises(ValueError, match="epsilon"):
        epsilon_greedy(np.zeros(3), epsilon, np.random.default_rng(0))


def test_q_learning_converges_to_q_star_on_a_deterministic_mdp():
    """Off-policy learning from uniformly random behaviour recovers Q* of value iteration."""
    gamma = 0.9
    P, R = mdp_from_env(gridworld_4x4())
    V, _ = value_iteration(P, R, gamma)
    q_star = bellman_backup(P, R, gamma, V)
    result = q_learning(gym.make("rlcourse/GridWorld4x4-v0"), 600, alpha=0.5, epsilon=1.0, gamma=gamma, seed=3)
    non_terminal = np.arange(1, 15)
    np.testing.assert_allclose(result.Q[non_terminal], q_star[non_terminal], atol=1e-3)


def test_sarsa_and_q_learning_on_the_cliff():
    """S&B Example 6.6: with ε = 0.1 Sarsa's online return beats Q-learning's (safe path)."""
    kw = dict(alpha=0.5, epsilon=0.1, gamma=1.0)
    s = np.mean([sarsa("CliffWalking-v1", 300, seed=i, **kw).episode_returns[-100:].mean() for i in range(3)])
    q = np.mean([q_learning("CliffWalking-v1", 300, seed=i, **kw).episode_returns[-100:].mean() for i in range(3)])
    assert s > q + 5, (s, q)
    assert -40 < s < -15 and q < -25


def left_fractions(algorithm, n_seeds, n_episodes=300):
    runs = [
        td_control(MAX_BIAS, algorithm, n_episodes, alpha=0.1, epsilon=0.1, gamma=1.0, seed=s).left_from_a
        for s in range(n_seeds)
    ]
    return np.array(runs, dtype=float)


def test_double_q_learning_has_less_maximization_bias():
    """S&B Figure 6.5. Over 60 seeded runs, the share of 'left' in the first 100 episodes is
    far higher for Q-learning. Per-run shares have std ≈ 0.2, so the standard error of
    each mean is ≈ 0.03: a gap of 0.3 is ~7 standard errors below the observed ≈ 0.55."""
    q = left_fractions("q_learning", 60)
    dq = left_fractions("double_q", 60)
    assert q[:, :100].mean() - dq[:, :100].mean() > 0.3
    # Late in training Double Q is near the ε-greedy optimum of 5% left (ε/2).
    assert dq[:, 200:].mean() < 0.15
    # And Q-learning's peak (around episode 10-20) is far above 5%.
    assert q.mean(axis=0)[5:30].max() > 0.6


def test_same_seed_same_results_different_seed_different():
    a = double_q_learning(MAX_BIAS, 200, seed=7)
    b = double_q_learning(MAX_BIAS, 200, seed=7)
    c = double_q_learning(MAX_BIAS, 200, seed=8)
    np.testing.assert_array_equal(a.Q, b.Q)
    np.testing.assert_array_equal(a.episode_returns, b.episode_returns)
    assert not np.array_equal(a.episode_returns, c.episode_returns)


def test_masked_actions_never_taken_or_bootstrapped():
    result = q_learning(MAX_BIAS, 200, seed=0, epsilon=0.5)
    assert set(np.unique(result.first_actions)) <= {0, 1}
    assert np.all(np.isneginf(result.Q[0, 2:]))
    # With one action in B the env's action space still has two; the invalid one must not
    # inflate max_a Q(B, a).
    env = gym.make(MAX_BIAS, n_b_actions=1)
    result = q_learning(env, 300, seed=0, alpha=0.1, epsilon=0.1)
    assert np.isneginf(result.Q[1, 1]) and result.Q[0, 0] < 0.2


def test_student_functions_plug_into_the_loop():
    calls = []

    def my_update(Q, s, a, r, s_next, terminated, alpha, gamma):
        calls.append(s)
        return q_learning_update(Q, s, a, r, s_next, terminated, alpha, gamma)

    ref = q_learning(MAX_BIAS, 50, seed=1)
    mine = q_learning(MAX_BIAS, 50, seed=1, update=my_update)
    np.testing.assert_array_equal(ref.Q, mine.Q)
    assert len(calls) == ref.episode_lengths.sum()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"algorithm": "expected_sarsa"}, "algorithm must be one of"),
        ({"alpha": 0.0}, "alpha"),
        ({"epsilon": 2.0}, "epsilon"),
        ({"gamma": 1.2}, "gamma"),
        ({"n_episodes": 0}, "n_episodes"),
    ],
)
def test_td_control_bad_hyperparameters(kwargs, match):
    args = {"env": MAX_BIAS, "algorithm": "q_learning", "n_episodes": 5, **kwargs}
    with pytest.raises(ValueError, match=match):
        td_control(**args)


def test_td_control_rejects_continuous_envs_and_unknown_ids():
    with pytest.raises(ValueError, match="Discrete observation and action spaces"):
        q_learning("CartPole-v1", 1)
    with pytest.raises(ValueError, match="unknown environment id"):
        q_learning("rlcourse/NoSuchEnv-v0", 1)
