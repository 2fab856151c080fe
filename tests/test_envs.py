import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rlcourse  # noqa: F401  (registers the envs)
from rlcourse.envs import GridWorldEnv, MaximizationBiasEnv

ENV_IDS = ["rlcourse/GridWorld4x4-v0", "rlcourse/GridWorld5x5-v0", "rlcourse/MaximizationBias-v0"]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_registered_envs_pass_the_gymnasium_checker(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


def test_gridworld_4x4_dynamics():
    env = gym.make("rlcourse/GridWorld4x4-v0")
    env.reset(seed=0, options={"start_state": 1})
    # From state 1 (top row), "up" bumps into the wall: stay, -1.
    s, r, term, trunc, _ = env.step(0)
    assert (s, r, term, trunc) == (1, -1.0, False, False)
    # "left" reaches the terminal corner 0.
    s, r, term, _, _ = env.step(3)
    assert (s, r, term) == (0, -1.0, True)


def test_gridworld_5x5_jumps_and_walls():
    env = gym.make("rlcourse/GridWorld5x5-v0")
    env.reset(seed=0, options={"start_state": 1})  # A
    assert env.step(2)[:2] == (21, 10.0)  # any action: A -> A', +10
    env.reset(options={"start_state": 3})  # B
    assert env.step(0)[:2] == (13, 5.0)
    env.reset(options={"start_state": 0})
    assert env.step(0)[:2] == (0, -1.0)  # off the grid
    assert env.step(1)[:2] == (1, 0.0)


def test_gridworld_5x5_truncates_not_terminates():
    env = gym.make("rlcourse/GridWorld5x5-v0")
    env.reset(seed=1)
    steps = 0
    trunc = False
    while not trunc:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        steps += 1
        assert not term
    assert steps == 100


def test_sparse_and_dense_models_agree_with_the_toy_text_model():
    env = GridWorldEnv(3, 4, terminal_states=[11], jumps={5: (0, 2.0)})
    P_sparse, R = env.transition_matrix(sparse=True)
    P_dense, R2 = env.transition_matrix(sparse=False)
    np.testing.assert_array_equal(P_sparse.toarray().reshape(P_dense.shape), P_dense)
    for s in range(12):
        for a in range(4):
            ((p, s2, r, _),) = env.P[s][a]
            assert P_dense[s, a, s2] == p == 1.0 and R[s, a] == r == R2[s, a]


def test_maximization_bias_env():
    env = gym.make("rlcourse/MaximizationBias-v0")
    obs, info = env.reset(seed=0)
    assert obs == 0 and list(info["action_mask"]) == [1, 1] + [0] * 8
    obs, r, term, _, info = env.step(0)
    assert (obs, r, term) == (1, 0.0, False) and info["action_mask"].sum() == 10
    rewards = []
    for _ in range(4000):
        env.reset()
        env.step(0)
        rewards.append(env.step(3)[1])
    # N(-0.1, 1): the mean of 4000 draws is within 4 standard errors of -0.1.
    assert abs(np.mean(rewards) + 0.1) < 4 / np.sqrt(4000)
    assert abs(np.std(rewards) - 1.0) < 0.05
    env.reset()
    _, r, term, _, _ = env.step(1)
    assert (r, term) == (0.0, True)


def test_maximization_bias_strict_rejects_invalid_actions_in_a():
    env = MaximizationBiasEnv(strict=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="not valid in state A"):
        env.step(5)


@pytest.mark.parametrize("kwargs", [{"n_b_actions": 0}, {"b_reward_std": -1.0}])
def test_maximization_bias_bad_kwargs(kwargs):
    with pytest.raises(ValueError):
        MaximizationBiasEnv(**kwargs)


def test_gridworld_rejects_states_outside_the_grid():
    with pytest.raises(ValueError, match="outside"):
        GridWorldEnv(2, 2, terminal_states=[4])
