"""REINFORCE and A2C: returns and GAE by hand and against slow loops, autoreset masking,
truncation bootstrapping, determinism, resume, learning."""

import os
import signal

import gymnasium as gym
import numpy as np
import pytest
import torch
from _envs import Forever, TruncationAsTermination
from _hooks import counting
from _runs import metric_rows

import rlcourse
from rlcourse.common.config import ConfigError
from rlcourse.common.onpolicy import Rollout, run_on_policy
from rlcourse.common.runs import RunDir
from rlcourse.pg import (
    A2CAgent,
    A2CConfig,
    REINFORCEAgent,
    REINFORCEConfig,
    a2c_loss,
    discounted_returns,
    gae,
    reinforce_loss,
)
from rlcourse.run import TrainError, make_config

# --- discounted_returns ------------------------------------------------------------------


def test_discounted_returns_by_hand():
    r = [1.0, 2.0, 3.0]
    no = [0, 0, 0]
    # The last step counts as a cut: G2 = 3 + 0.5·4, G1 = 2 + 0.5·G2, G0 = 1 + 0.5·G1
    np.testing.assert_allclose(discounted_returns(r, no, no, 0.5, next_values=4.0), [3.25, 4.5, 5.0])
    # A termination at t = 1 resets the sum: G1 = 2, G0 = 1 + 0.5·2; G2 still bootstraps.
    np.testing.assert_allclose(discounted_returns(r, [0, 1, 0], no, 0.5, next_values=4.0), [2.0, 2.0, 5.0])
    # A terminated last step ignores the next value.
    np.testing.assert_allclose(discounted_returns(r, [0, 0, 1], no, 0.5, next_values=4.0), [2.75, 3.5, 3.0])
    np.testing.assert_allclose(discounted_returns(r, [False] * 3, [False] * 3, 1.0), [6.0, 5.0, 3.0])


def test_discounted_returns_bootstrap_at_a_truncation_and_do_not_leak_by_hand():
    r = [1.0, 2.0, 3.0, 4.0]
    term, trunc = [0, 0, 0, 1], [0, 1, 0, 0]   # episode one cut by a time limit at t = 1, episode two terminates
    v_next = [9.0, 10.0, 9.0, 9.0]             # 10: V of the real final observation of episode one
    # G3 = 4, G2 = 3 + 0.5·4 = 5 (episode two); G1 = 2 + 0.5·10 = 7, G0 = 1 + 0.5·7 = 4.5 (episode one)
    np.testing.assert_allclose(discounted_returns(r, term, trunc, 0.5, v_next), [4.5, 7.0, 5.0, 4.0])
    # next_values 0: plain Monte-Carlo, the cut simply ends episode one's sum.
    np.testing.assert_allclose(discounted_returns(r, term, trunc, 0.5), [2.0, 2.0, 5.0, 4.0])
    # Terminated and truncated at once: terminated wins, no bootstrap.
    np.testing.assert_allclose(discounted_returns(r, [0, 1, 0, 1], trunc, 0.5, v_next), [2.0, 2.0, 5.0, 4.0])
    # Only the values at cuts (truncations, the last step) are read.
    np.testing.assert_allclose(discounted_returns(r, term, trunc, 0.5, [-5.0, 10.0, -5.0, -5.0]),
                               [4.5, 7.0, 5.0, 4.0])


def slow_returns(rewards, terminated, truncated, gamma, next_values):
    """G_t = Σ_{k=t}^{e} γ^{k−t} r_k, e the end of t's episode (first terminated or truncated
    step ≥ t, or the last step), + γ^{e+1−t}·next_values[e] unless step e terminated."""
    T = len(rewards)
    v_next = np.broadcast_to(np.asarray(next_values, dtype=float), (T,))
    out = []
    for t in range(T):
        total = 0.0
        for k in range(t, T):
            total += gamma ** (k - t) * rewards[k]
            if terminated[k]:
                break
            if truncated[k] or k == T - 1:
                total += gamma ** (k + 1 - t) * v_next[k]
                break
        out.append(total)
    return np.array(out)


def test_discounted_returns_match_the_double_sum():
    rng = np.random.default_rng(0)
    for i in range(40):
        T = int(rng.integers(1, 30))
        r = rng.normal(size=T)
        term, trunc = rng.random(T) < 0.2, rng.random(T) < 0.2
        v_next = float(rng.normal()) if i % 4 == 0 else rng.normal(size=T)
        gamma = float(rng.uniform(0.5, 1.0))
        np.testing.assert_allclose(discounted_returns(r, term, trunc, gamma, v_next),
                                   slow_returns(r, term, trunc, gamma, v_next))


def test_discounted_returns_torch_and_time_major_batches():
    rng = np.random.default_rng(1)
    r, term, trunc = rng.normal(size=(12, 3)), rng.random((12, 3)) < 0.25, rng.random((12, 3)) < 0.25
    v_next = rng.normal(size=(12, 3))
    batched = discounted_returns(r, term, trunc, 0.9, v_next)
    for n in range(3):
        np.testing.assert_allclose(batched[:, n], slow_returns(r[:, n], term[:, n], trunc[:, n], 0.9, v_next[:, n]))
    out = discounted_returns(torch.tensor(r, dtype=torch.float32, requires_grad=True), torch.tensor(term),
                             torch.tensor(trunc), 0.9, torch.tensor(v_next, requires_grad=True))
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32 and not out.requires_grad
    np.testing.assert_allclose(out.numpy(), batched, rtol=1e-5, atol=1e-5)
    lists = discounted_returns(r.tolist(), term.astype(float).tolist(), trunc.tolist(), 0.9, v_next.tolist())
    np.testing.assert_allclose(lists, batched)
    with pytest.raises(ValueError, match="equal shapes"):
        discounted_returns(np.zeros(3), np.zeros(4), np.zeros(3), 0.9)
    with pytest.raises(ValueError, match="next_values must be a scalar or have the shape"):
        discounted_returns(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)), 0.9, np.zeros(2))
    with pytest.raises(ValueError, match="gamma must be in"):
        discounted_returns(np.zeros(3), np.zeros(3), np.zeros(3), 1.5)


def test_discounted_returns_of_a_whole_rollout_equal_its_episodes_apart():
    rng = np.random.default_rng(4)
    r, v_next = rng.normal(size=15), rng.normal(size=15)
    term, trunc = np.zeros(15, bool), np.zeros(15, bool)
    term[3], trunc[8], term[11], trunc[11] = True, True, True, True   # ends at 3, 8 (cut), 11 (both), 14 (cut)
    whole = discounted_returns(r, term, trunc, 0.95, v_next)
    apart = [discounted_returns(r[s], term[s], trunc[s], 0.95, v_next[s])
             for s in (slice(0, 4), slice(4, 9), slice(9, 12), slice(12, 15))]
    np.testing.assert_allclose(whole, np.concatenate(apart))


# --- GAE ---------------------------------------------------------------------------------


def test_gae_by_hand_termination_and_truncation():
    gamma, lam = 0.5, 0.5
    r = np.array([1.0, 1.0, 1.0, 1.0])
    v = np.array([0.0, 2.0, 4.0, 6.0])
    v_next = np.array([2.0, 10.0, 6.0, 8.0])  # V of the real next states (10: the real final obs at t = 1)
    term = np.array([0, 0, 0, 1])
    trunc = np.array([0, 1, 0, 0])  # t = 1 ends episode one by a time limit, t = 3 terminates episode two
    delta = np.array([
        1 + 0.5 * 2 - 0,      # 2
        1 + 0.5 * 10 - 2,     # 4: bootstraps from the real final observation
        1 + 0.5 * 6 - 4,      # 0
        1 + 0 - 6,            # -5: terminal, next value ignored
    ])
    expected = np.array([delta[0] + 0.25 * delta[1], delta[1], delta[2] + 0.25 * delta[3], delta[3]])
    np.testing.assert_allclose(gae(r, v, v_next, term, trunc, gamma, lam), expected)
    np.testing.assert_allclose(expected, [3.0, 4.0, -1.25, -5.0])


def slow_gae(r, v, v_next, term, trunc, gamma, lam):
    """Â_t = Σ_{l=0}^{e−t} (γλ)^l δ_{t+l}, e the first episode end (term or trunc) at or after t."""
    T = len(r)
    delta = [r[t] + gamma * (1 - term[t]) * v_next[t] - v[t] for t in range(T)]
    out = []
    for t in range(T):
        total = 0.0
        for k in range(t, T):
            total += (gamma * lam) ** (k - t) * delta[k]
            if term[k] or trunc[k]:
                break
        out.append(total)
    return np.array(out)


def random_trace(rng, shape):
    return (rng.normal(size=shape), rng.normal(size=shape), rng.normal(size=shape), rng.random(shape) < 0.15,
            rng.random(shape) < 0.15)


def test_gae_matches_the_double_sum_and_batches():
    rng = np.random.default_rng(2)
    for _ in range(20):
        T = int(rng.integers(1, 25))
        gamma, lam = float(rng.uniform(0.5, 1)), float(rng.uniform(0, 1))
        trace = random_trace(rng, T)
        np.testing.assert_allclose(gae(*trace, gamma, lam), slow_gae(*trace, gamma, lam))
    trace = random_trace(rng, (15, 4))
    batched = gae(*trace, 0.99, 0.95)
    for n in range(4):
        np.testing.assert_allclose(batched[:, n], slow_gae(*(x[:, n] for x in trace), 0.99, 0.95))
    torch_out = gae(*(torch.as_tensor(x) for x in trace), 0.99, 0.95)
    assert isinstance(torch_out, torch.Tensor)
    np.testing.assert_allclose(torch_out.numpy(), batched)
    with pytest.raises(ValueError, match="next_values"):
        gae(np.zeros(3), np.zeros(3), np.zeros(2), np.zeros(3), np.zeros(3), 0.9, 0.9)
    with pytest.raises(ValueError, match="lam must be in"):
        gae(*random_trace(rng, 3), 0.9, -0.1)


def test_gae_special_cases_and_two_episodes_computed_apart():
    rng = np.random.default_rng(3)
    r, v, v_next, term, trunc = random_trace(rng, 12)
    # λ = 0: the one-step TD error.
    np.testing.assert_allclose(gae(r, v, v_next, term, trunc, 0.9, 0.0), r + 0.9 * (1 - term) * v_next - v)
    # λ = 1 on one episode cut by a time limit: G_t − V(s_t) with G bootstrapped from V(final obs).
    no = np.zeros(12, bool)
    cut = no.copy()
    cut[-1] = True
    v_next = np.append(v[1:], 3.7)  # a consistent trajectory: V(s_{t+1}) is the next row's value
    np.testing.assert_allclose(gae(r, v, v_next, no, cut, 0.9, 1.0) + v,
                               discounted_returns(r, no, cut, 0.9, v_next))
    # A trace holding two episodes equals the two episodes computed apart (rlax's consistency test).
    for flags in ((term, trunc), (no, cut)):
        t_end, u_end = flags[0].copy(), flags[1].copy()
        t_end[4], u_end[4] = False, True
        whole = gae(r, v, v_next, t_end, u_end, 0.9, 0.8)
        apart = [gae(r[s], v[s], v_next[s], t_end[s], u_end[s], 0.9, 0.8) for s in (slice(0, 5), slice(5, 12))]
        np.testing.assert_allclose(whole, np.concatenate(apart))


def test_gae_at_lambda_one_plus_values_are_the_bootstrapped_returns():
    """With consistent values (V(s_{t+1}) = values[t+1] inside an episode) the TD errors telescope,
    across terminations and truncations alike."""
    rng = np.random.default_rng(5)
    for _ in range(10):
        r, v, v_next, term, trunc = random_trace(rng, 20)
        ends = term | trunc
        v_next[:-1] = np.where(ends[:-1], v_next[:-1], v[1:])
        np.testing.assert_allclose(gae(r, v, v_next, term, trunc, 0.9, 1.0) + v,
                                   discounted_returns(r, term, trunc, 0.9, v_next))


# --- losses ------------------------------------------------------------------------------


def test_reinforce_loss_by_hand_and_baseline_carries_no_gradient():
    log_probs = torch.tensor([-0.5, -1.0, -2.0], requires_grad=True)
    returns = torch.tensor([3.0, 2.0, 1.0])
    baseline = torch.tensor([1.0, 1.0, 1.0], requires_grad=True)
    loss = reinforce_loss(log_probs, returns, baseline)
    assert loss.item() == pytest.approx(-(-0.5 * 2 + -1.0 * 1 + 0) / 3)
    loss.backward()
    torch.testing.assert_close(log_probs.grad, -torch.tensor([2.0, 1.0, 0.0]) / 3)
    assert baseline.grad is None
    assert reinforce_loss(log_probs.detach(), returns).item() == pytest.approx((0.5 * 3 + 2 + 2) / 3)
    weights = -reinforce_loss(torch.ones(3), returns, normalize_weights=True) * 3
    assert weights.item() == pytest.approx(0.0, abs=1e-6)  # standardised weights sum to 0


def test_a2c_loss_by_hand():
    log_probs = torch.tensor([-1.0, -0.5])
    entropy = torch.tensor([0.6, 0.4])
    values = torch.tensor([1.0, 2.0], requires_grad=True)
    loss, parts = a2c_loss(log_probs, entropy, values, torch.tensor([2.0, -1.0]), torch.tensor([3.0, 1.0]),
                           value_coef=0.5, entropy_coef=0.1)
    assert parts["policy_loss"] == pytest.approx(-(-2.0 + 0.5) / 2)
    assert parts["value_loss"] == pytest.approx((4.0 + 1.0) / 2)
    assert parts["entropy"] == pytest.approx(0.5)
    assert loss.item() == pytest.approx(0.75 + 0.5 * 2.5 - 0.1 * 0.5)
    loss.backward()
    torch.testing.assert_close(values.grad, 0.5 * 2 * (values.detach() - torch.tensor([3.0, 1.0])) / 2)


# --- the on-policy loop and next-step autoreset -------------------------------------------


class Countdown(gym.Env):
    """Episodes of 2-4 steps (drawn at reset), obs [steps taken, episode length], reward =
    steps taken after the step; terminates at the drawn length."""

    observation_space = gym.spaces.Box(0.0, 10.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.length = 0, int(self.np_random.integers(2, 5))
        return self._obs(), {}

    def _obs(self):
        return np.array([self.t, self.length], np.float32)

    def step(self, action):
        self.t += 1
        return self._obs(), float(self.t), self.t == self.length, False, {}


class Recorder:
    """An agent that records every rollout it is handed (all but its last, partial one)."""

    METRIC_COLUMNS = ["updates"]

    def __init__(self, num_envs, n_steps=5):
        self.num_envs, self.n_steps, self.rollouts = num_envs, n_steps, []

    def act(self, obs):
        return np.zeros(len(obs), np.int64)

    def greedy(self, obs):
        return 0

    def to_env(self, actions):
        return actions

    def ready(self, rollout):
        return len(rollout) == self.n_steps

    def update(self, rollout):
        self.rollouts.append(rollout.arrays())

    def metrics(self):
        return {"updates": len(self.rollouts)}

    def state_dict(self):
        return {}


def test_next_step_autoreset_slots_are_masked_and_truncation_keeps_the_real_final_obs(tmp_path):
    agent = Recorder(num_envs=3)
    env = gym.wrappers.TimeLimit(Countdown(), 3)  # length-4 episodes are truncated after 3 steps
    run = RunDir(tmp_path, {"algo": "test"}, Recorder.METRIC_COLUMNS)
    summary = run_on_policy(agent, env, env, run, 60, 0, 1000, 1, 1000, progress=False)
    a = {k: np.concatenate([r[k] for r in agent.rollouts]) for k in agent.rollouts[0]}
    done = a["terminated"] | a["truncated"]
    assert a["terminated"].any() and a["truncated"].any()
    # The slot after every episode end is the autoreset: invalid, reward 0, no flags, and it
    # returns the reset observation (0 steps taken), which the next slot starts from.
    np.testing.assert_array_equal(a["valid"][1:], ~done[:-1])
    assert a["valid"][0].all()
    reset_slots = ~a["valid"]
    assert (a["rewards"][reset_slots] == 0).all() and not done[reset_slots].any()
    assert (a["next_obs"][reset_slots][:, 0] == 0).all()
    np.testing.assert_array_equal(a["obs"][1:], a["next_obs"][:-1])
    # Every valid slot is a real transition: one step further, reward = steps taken.
    valid = a["valid"]
    np.testing.assert_array_equal(a["next_obs"][valid][:, 0], a["obs"][valid][:, 0] + 1)
    np.testing.assert_array_equal(a["rewards"][valid], a["next_obs"][valid][:, 0])
    # A truncated step's next_obs is the real final observation (3 steps into a length-4 episode).
    cut = a["truncated"] & ~a["terminated"]
    assert cut.any()
    np.testing.assert_array_equal(a["next_obs"][cut], [[3.0, 4.0]] * int(cut.sum()))
    # A length-3 episode terminates exactly at the limit: both flags, and GAE treats it as terminal.
    both = a["truncated"] & a["terminated"]
    assert both.any()
    np.testing.assert_array_equal(a["next_obs"][both], [[3.0, 3.0]] * int(both.sum()))
    assert gae([1.0], [0.0], [5.0], [True], [True], 0.9, 0.9)[0] == 1.0
    # Steps count transitions only; the metrics rows see each finished episode once.
    assert summary["steps"] >= 60 and summary["steps"] - 60 < 3
    rows = rlcourse.run.Run.load(tmp_path).metrics
    lengths = rows["episode_length"]
    assert set(lengths) <= {2, 3} and len(lengths) == summary["episodes"]
    np.testing.assert_array_equal(rows["episode_return"], lengths * (lengths + 1) / 2)


def handmade_rollout(garbage: float) -> Rollout:
    """Two sub-envs, three steps; sub-env 0's episode ends at t = 0, so its t = 1 is an autoreset
    slot whose observation and action are ``garbage`` (they must not matter)."""
    ro = Rollout()
    o = np.array([[0.1, 0.2, 0.3, 0.4], [0.5, 0.6, 0.7, 0.8]], np.float32)
    ro.add(o, np.array([1, 0]), np.array([1.0, 1.0]), o + 1, [True, False], [False, False], [True, True])
    junk = o.copy()
    junk[0] += garbage
    ro.add(junk, np.array([int(garbage) % 2, 1]), np.array([5.0, 1.0]), o - 1, [False, False],
           [False, True], [False, True])
    ro.add(o - 1, np.array([0, 1]), np.array([1.0, 1.0]), o, [False, False], [False, False], [True, True])
    return ro


def test_a2c_update_ignores_autoreset_slots():
    space = gym.spaces.Box(-10.0, 10.0, (4,), np.float32)
    params = []
    for garbage in (0.0, 7.0):
        torch.manual_seed(0)
        agent = A2CAgent(space, gym.spaces.Discrete(2), A2CConfig(num_envs=2, n_steps=3, entropy_coef=0.01), 10, 0)
        agent.update(handmade_rollout(garbage))
        params.append(torch.cat([p.detach().flatten() for p in agent.params]))
    torch.testing.assert_close(params[0], params[1], rtol=0, atol=0)
    assert handmade_rollout(7.0).arrays()["rewards"][1, 0] == 0.0  # the autoreset reward is stored as 0


def two_episode_rollout() -> Rollout:
    """One env, five steps: an episode cut by a time limit at t = 1, then one that terminates at t = 4
    (REINFORCE sees no autoreset slots here: the loop masks them before it updates)."""
    ro = Rollout()
    obs = np.arange(6 * 4, dtype=np.float32).reshape(6, 1, 4) / 10
    for t in range(5):
        ro.add(obs[t], np.array([t % 2]), np.array([1.0 + t]), obs[t + 1], [t == 4], [t == 1], [True])
    return ro


@pytest.mark.parametrize("baseline, bootstrap", [(True, True), (True, False), (False, True)])
def test_reinforce_computes_the_returns_of_a_rollout_in_one_call(baseline, bootstrap):
    space = gym.spaces.Box(-10.0, 10.0, (4,), np.float32)
    seen = []

    def spy(*args):
        seen.append(args)
        return discounted_returns(*args)

    config = REINFORCEConfig(baseline=baseline, bootstrap_truncated=bootstrap, episodes_per_update=2)
    agent = REINFORCEAgent(space, gym.spaces.Discrete(2), config, 10, 0, returns_fn=spy)
    ro = two_episode_rollout()
    next_obs = torch.as_tensor(ro.arrays()["next_obs"][:, 0])
    with torch.no_grad():
        v_cut = float(agent.value(next_obs[1])) if baseline else 0.0
    agent.update(ro)
    assert len(seen) == 1
    rewards, terminated, truncated, gamma, next_values = seen[0]
    assert rewards.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0] and gamma == config.gamma
    assert terminated.tolist() == [False, False, False, False, True]
    assert truncated.tolist() == [False, True, False, False, False]
    # V(real final obs) at the cut, only with a baseline and bootstrap_truncated; 0 everywhere else
    want = [0.0, v_cut if bootstrap else 0.0, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(next_values.numpy(), want, rtol=1e-6)
    ro.add(np.zeros((1, 4), np.float32), np.array([0]), np.array([1.0]), np.zeros((1, 4), np.float32), [False],
           [False], [True])
    with pytest.raises(ValueError, match="whole episodes"):
        agent.update(ro)


# --- truncation bootstrapping (stable-baselines3's infinite-horizon test) -----------------


INFINITE_HORIZON = {
    "a2c": {"gamma": 0.9, "num_envs": 4, "n_steps": 5, "gae_lambda": 0.95, "optimizer": "adam",
            "learning_rate": 1e-2, "max_grad_norm": 0.0, "hidden": (16,), "eval_every": 10_000,
            "eval_episodes": 1, "checkpoint_every": 10_000},
    "reinforce": {"gamma": 0.9, "value_learning_rate": 1e-2, "episodes_per_update": 1, "hidden": (16,),
                  "eval_every": 10_000,
                  "eval_episodes": 1, "checkpoint_every": 10_000},
}


def learned_value(algo, env, tmp_path):
    rlcourse.train(algo, env, 3000, seed=0, out=tmp_path, overrides=INFINITE_HORIZON[algo], progress=False)
    config = make_config(algo, INFINITE_HORIZON[algo])
    agent = (A2CAgent if algo == "a2c" else REINFORCEAgent)(Forever(2).observation_space, Forever(2).action_space,
                                                            config, 1, 0)
    agent.value.load_state_dict(torch.load(tmp_path / "checkpoint.pt", weights_only=False)["agent"]["value"])
    with torch.no_grad():
        return float(agent.value(torch.zeros(1, 1)))


@pytest.mark.parametrize("algo", ["a2c", "reinforce"])
def test_truncation_bootstraps_infinite_horizon_value(algo, tmp_path):
    """V(s0) of reward 1 forever is 1/(1−γ) = 10 when the 20-step time limit bootstraps from
    V(final obs); treating it as termination fits the truncated returns (≈ 6 to 7) instead."""
    correct = learned_value(algo, gym.wrappers.TimeLimit(Forever(2), 20), tmp_path / "a")
    wrong = learned_value(algo, TruncationAsTermination(gym.wrappers.TimeLimit(Forever(2), 20)), tmp_path / "b")
    assert abs(correct - 10.0) < 0.5, correct
    assert wrong < 8.0, wrong


# --- determinism, resume, errors ---------------------------------------------------------

FAST = {
    "a2c": {"eval_every": 1000, "eval_episodes": 2, "checkpoint_every": 700},
    "reinforce": {"eval_every": 1000, "eval_episodes": 2, "checkpoint_every": 700},
}


@pytest.mark.parametrize("algo", ["a2c", "reinforce"])
def test_same_seed_gives_identical_metrics(algo, tmp_path):
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        rlcourse.train(algo, "CartPole-v1", 2000, seed=seed, out=tmp_path / name, overrides=FAST[algo],
                       progress=False)
    assert metric_rows(tmp_path / "a") == metric_rows(tmp_path / "b")
    assert metric_rows(tmp_path / "a", "eval.csv") == metric_rows(tmp_path / "b", "eval.csv")
    assert len(metric_rows(tmp_path / "a")) > 20
    assert metric_rows(tmp_path / "a") != metric_rows(tmp_path / "c")


@pytest.mark.parametrize("algo", ["a2c", "reinforce"])
def test_students_functions_plug_into_training(algo, tmp_path):
    """A student's returns, GAE and loss go down the reference's path: each is called, and
    correct ones give the reference's run."""
    from rlcourse import pg

    calls = {}

    counted = counting(calls)

    config = make_config(algo, FAST[algo])
    hooks = ({"returns_fn": counted(pg.discounted_returns), "loss_fn": counted(pg.reinforce_loss)}
             if algo == "reinforce" else {"gae_fn": counted(pg.gae), "loss_fn": counted(pg.a2c_loss)})
    pg.train("CartPole-v1", 1500, seed=0, out=tmp_path / "a", config=config, progress=False)
    plugged = pg.train("CartPole-v1", 1500, seed=0, out=tmp_path / "b", config=config, progress=False, **hooks)
    updates = int(plugged.metrics["updates"][-1])
    loss_name = "reinforce_loss" if algo == "reinforce" else "a2c_loss"
    assert updates >= 5 and calls[loss_name] >= updates
    assert calls["discounted_returns" if algo == "reinforce" else "gae"] >= updates
    assert metric_rows(tmp_path / "a") == metric_rows(tmp_path / "b")
    with pytest.raises(TrainError, match=f"{algo} takes"):
        pg.train("CartPole-v1", 10, out=tmp_path / "c", config=config, progress=False,
                 **({"gae_fn": pg.gae} if algo == "reinforce" else {"returns_fn": pg.discounted_returns}))


@pytest.mark.parametrize("algo", ["a2c", "reinforce"])
def test_resume_after_ctrl_c_matches_an_uninterrupted_run(algo, tmp_path, monkeypatch):
    rlcourse.train(algo, "CartPole-v1", 2000, seed=1, out=tmp_path / "full", overrides=FAST[algo], progress=False)
    agent_cls = A2CAgent if algo == "a2c" else REINFORCEAgent
    original = agent_cls.act
    calls = {"n": 0}
    at = 123 if algo == "a2c" else 777  # vector steps: about 1000 and 777 env steps, after a few updates

    def interrupt_once(self, obs):
        calls["n"] += 1
        if calls["n"] == at:  # mid-rollout and mid-episode, between checkpoints: a real SIGINT
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, obs)

    monkeypatch.setattr(agent_cls, "act", interrupt_once)
    with pytest.raises(KeyboardInterrupt, match="resume"):
        rlcourse.train(algo, "CartPole-v1", 2000, seed=1, out=tmp_path / "cut", overrides=FAST[algo],
                       progress=False)
    monkeypatch.setattr(agent_cls, "act", original)
    run = rlcourse.train(algo, "CartPole-v1", 2000, seed=1, out=tmp_path / "cut", overrides=FAST[algo],
                         resume=True, progress=False)
    assert metric_rows(tmp_path / "cut") == metric_rows(tmp_path / "full")
    assert metric_rows(tmp_path / "cut", "eval.csv") == metric_rows(tmp_path / "full", "eval.csv")
    assert run.config["finished"] is True
    assert {"policy_loss", "value_loss", "entropy", "grad_norm"} <= set(run.metrics)


def test_resume_without_a_picklable_env_starts_fresh_episodes(tmp_path, monkeypatch):
    """MuJoCo-like envs cannot be restored mid-episode: the resumed run resets them and drops
    the partial rollout, then finishes normally."""
    import rlcourse.common.onpolicy as onpolicy

    monkeypatch.setattr(onpolicy, "env_snapshot", lambda envs: None)
    original = A2CAgent.act
    calls = {"n": 0}

    def interrupt_once(self, obs):
        calls["n"] += 1
        if calls["n"] == 100:
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, obs)

    monkeypatch.setattr(A2CAgent, "act", interrupt_once)
    with pytest.raises(KeyboardInterrupt):
        rlcourse.train("a2c", "CartPole-v1", 1500, seed=0, out=tmp_path, overrides=FAST["a2c"], progress=False)
    monkeypatch.setattr(A2CAgent, "act", original)
    run = rlcourse.train("a2c", "CartPole-v1", 1500, seed=0, out=tmp_path, overrides=FAST["a2c"], resume=True,
                         progress=False)
    assert run.config["finished"] is True and run.config["summary"]["steps"] >= 1500
    assert np.all(np.diff(run.metrics["step"]) >= 0)


def test_wrong_spaces_and_bad_hyperparameters_are_clear_errors(tmp_path):
    for algo in ("reinforce", "a2c"):
        with pytest.raises(TrainError, match="needs a Discrete action space.*ddpg, td3 or sac"):
            rlcourse.train(algo, "Pendulum-v1", 10, out=tmp_path / algo, progress=False)
    with pytest.raises(ConfigError, match="n_steps must be an integer >= 1"):
        make_config("a2c", ["n_steps=0"])
    with pytest.raises(ConfigError, match="optimizer must be one of"):
        make_config("a2c", ["optimizer=sgd"])
    with pytest.raises(ConfigError, match="unknown hyperparameter 'num_envs' for REINFORCEConfig"):
        make_config("reinforce", ["num_envs=4"])
    assert "gae_lambda" in A2CConfig.help_text()


# --- learning ----------------------------------------------------------------------------


class Identity(gym.Env):
    """stable-baselines3's identity env: observe a one-hot target among 4, reward 1 for naming
    it; episodes of 10 steps."""

    observation_space = gym.spaces.Box(0.0, 1.0, (4,), np.float32)
    action_space = gym.spaces.Discrete(4)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.target = int(self.np_random.integers(4))
        return np.eye(4, dtype=np.float32)[self.target], {}

    def step(self, action):
        reward = float(action == self.target)
        self.t += 1
        self.target = int(self.np_random.integers(4))
        return np.eye(4, dtype=np.float32)[self.target], reward, self.t == 10, False, {}


@pytest.mark.parametrize("algo,steps,overrides", [
    ("reinforce", 4000, {"learning_rate": 1e-2, "episodes_per_update": 1, "hidden": (16,)}),
    ("a2c", 5000, {"learning_rate": 7e-3, "hidden": (16,)}),
])
def test_learns_the_identity_env(algo, steps, overrides, tmp_path):
    run = rlcourse.train(algo, Identity(), steps, seed=0, out=tmp_path,
                         overrides={**overrides, "eval_every": steps, "eval_episodes": 5}, progress=False)
    assert run.metrics["episode_return"][:10].mean() < 5  # chance is 2.5 of 10
    assert run.metrics["episode_return"][-20:].mean() >= 8.5  # the sampled policy (seeds 0-3 reach 9.0-9.7)
    assert run.eval["eval_return"][-1] >= 9.0  # the greedy policy


def test_a2c_learns_cartpole_in_25k_steps(tmp_path):
    """Default hyperparameters; seeds 0-2 reach a last-20 mean of 215-257 (random play: ~22)."""
    run = rlcourse.train("a2c", "CartPole-v1", 25_000, seed=0, out=tmp_path, overrides={"eval_every": 25_000},
                         progress=False)
    returns = run.metrics["episode_return"]
    assert returns[:20].mean() < 40
    assert returns[-20:].mean() >= 150
