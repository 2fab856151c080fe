"""PPO: the clipped objective, KL estimate and value loss by hand; one update against a plain
re-implementation; the reward scale against its definition; Box actions; determinism,
resume and learning."""

import copy
import os
import signal

import gymnasium as gym
import numpy as np
import pytest
import torch
from _hooks import counting
from _runs import metric_rows

import rlcourse
from rlcourse import ppo
from rlcourse.common.config import ConfigError
from rlcourse.common.onpolicy import Rollout
from rlcourse.ppo import PPOAgent, PPOConfig, approx_kl, ppo_clip_loss, value_loss
from rlcourse.run import TrainError, make_config

# --- pure functions ----------------------------------------------------------------------


def test_ppo_clip_loss_by_hand():
    # ratios e^{log π − log π_old}: 1.5, 0.5, 1.1, 0.7 with ε = 0.2 and advantages +2, +2, −1, −1.
    #   r=1.5, Â=+2: min(3.0, 1.2·2=2.4) = 2.4 (clipped: the gain stops at 1 + ε)
    #   r=0.5, Â=+2: min(1.0, 0.8·2=1.6) = 1.0 (not clipped: the ratio made things worse)
    #   r=1.1, Â=−1: min(−1.1, −1.1) = −1.1 (inside the range)
    #   r=0.7, Â=−1: min(−0.7, −0.8) = −0.8 (clipped: the gain stops at 1 − ε)
    # loss = −mean(2.4, 1.0, −1.1, −0.8) = −0.375; |r − 1| > 0.2 for 1.5, 0.5, 0.7: 3 of 4.
    old = torch.tensor([-1.0, -2.0, -0.5, -3.0])
    ratios = torch.tensor([1.5, 0.5, 1.1, 0.7])
    log_prob = (old + ratios.log()).requires_grad_()
    advantages = torch.tensor([2.0, 2.0, -1.0, -1.0])
    loss, clip_fraction = ppo_clip_loss(log_prob, old, advantages, 0.2)
    assert loss.item() == pytest.approx(-0.375, abs=1e-6)
    assert clip_fraction == pytest.approx(0.75)
    loss.backward()
    # Gradient −(1/4)·r·Â where not clipped, 0 where clipped: for sample 2, −0.25·0.5·2; sample 3, 0.25·1.1.
    assert log_prob.grad.tolist() == pytest.approx([0.0, -0.25, 0.275, 0.0], abs=1e-6)


def test_ppo_clip_loss_catches_the_typical_mistakes():
    old = torch.zeros(4)
    log_prob = torch.log(torch.tensor([1.5, 0.5, 1.1, 0.7]))
    advantages = torch.tensor([2.0, 2.0, -1.0, -1.0])
    right = ppo_clip_loss(log_prob, old, advantages, 0.2)[0].item()
    ratio = log_prob.exp()
    clipped_advantage = -torch.min(ratio * advantages, ratio * advantages.clamp(-0.2, 0.2)).mean().item()
    with_max = -torch.max(ratio * advantages, ratio.clamp(0.8, 1.2) * advantages).mean().item()
    assert abs(right - clipped_advantage) > 0.1 and abs(right - with_max) > 0.1
    # old log-probs are held constant: no gradient reaches them
    old_with_grad = torch.zeros(4, requires_grad=True)
    ppo_clip_loss(log_prob.clone().requires_grad_(), old_with_grad, advantages, 0.2)[0].backward()
    assert old_with_grad.grad is None
    with pytest.raises(ValueError, match="clip must be positive"):
        ppo_clip_loss(log_prob, old, advantages, 0.0)
    with pytest.raises(ValueError, match="one shape"):
        ppo_clip_loss(log_prob, old[:3], advantages, 0.2)


def test_approx_kl_by_hand_and_against_the_exact_kl():
    # r = 2: (2 − 1) − log 2 = 0.30685; r = 1: 0.
    assert approx_kl(torch.log(torch.tensor([2.0, 1.0])), torch.zeros(2)) == pytest.approx(0.5 * (1 - np.log(2)))
    # Samples from p = N(0, 1) with q = N(0.3, 1): KL(p‖q) = 0.3²/2 = 0.045.
    p, q = torch.distributions.Normal(0.0, 1.0), torch.distributions.Normal(0.3, 1.0)
    a = torch.randn(200_000, generator=torch.Generator().manual_seed(0))
    assert approx_kl(q.log_prob(a), p.log_prob(a)) == pytest.approx(0.045, abs=2e-3)


def test_value_loss_by_hand_with_and_without_clipping():
    values = torch.tensor([1.0, 3.0], requires_grad=True)
    old, returns = torch.tensor([0.0, 2.5]), torch.tensor([2.0, 2.0])
    # unclipped: ((1 − 2)² + (3 − 2)²)/2 = 1
    assert value_loss(values, old, returns).item() == pytest.approx(1.0)
    # ε_V = 0.5: the clipped predictions are 0.5 and 3.0; max(1, 2.25) and max(1, 1): (2.25 + 1)/2
    assert value_loss(values, old, returns, clip=0.5).item() == pytest.approx(1.625)


# --- one update against a plain re-implementation ----------------------------------------


def _rollout(obs_dim, actions_of, T=24, N=2, seed=0):
    """A rollout of random transitions with episode ends and the autoreset slots after them."""
    rng = np.random.default_rng(seed)
    rollout, resetting = Rollout(), np.zeros(N, dtype=bool)
    obs = rng.standard_normal((N, obs_dim)).astype(np.float32)
    for _ in range(T):
        next_obs = rng.standard_normal((N, obs_dim)).astype(np.float32)
        terminated, truncated = rng.random(N) < 0.1, rng.random(N) < 0.1
        terminated &= ~resetting
        truncated &= ~resetting & ~terminated
        rollout.add(obs, actions_of(obs), rng.standard_normal(N), next_obs, terminated, truncated, ~resetting)
        resetting, obs = terminated | truncated, next_obs
    return rollout


def _plain_ppo_update(agent, before, rollout, c):
    """One PPO update written out from the paper with plain autograd, on copies of the networks."""
    policy, value = copy.deepcopy(before["policy"]), copy.deepcopy(before["value"])
    log_std = before["log_std"].clone().requires_grad_() if before["log_std"] is not None else None
    params = [*policy.parameters(), *value.parameters()] + ([log_std] if log_std is not None else [])
    opt = torch.optim.Adam(params, lr=c.learning_rate, eps=1e-5)
    a = rollout.arrays()
    T, N = a["rewards"].shape

    def log_pi(obs, actions):
        out = policy(obs)
        if log_std is None:
            return torch.log_softmax(out, -1).gather(-1, actions[..., None]).squeeze(-1)
        var = torch.exp(2 * log_std)
        return (-(actions - out) ** 2 / (2 * var) - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)

    obs, next_obs = torch.as_tensor(a["obs"]), torch.as_tensor(a["next_obs"])
    actions = torch.as_tensor(a["actions"]) if log_std is not None else torch.as_tensor(a["actions"]).long()
    with torch.no_grad():
        v, v_next = value(obs).squeeze(-1).double(), value(next_obs).squeeze(-1).double()
        old = log_pi(obs, actions)
    adv = torch.zeros(T, N, dtype=torch.float64)
    for i in range(N):  # GAE by the loop of Schulman et al. 2016, eq. 16
        running = 0.0
        for t in reversed(range(T)):
            term, trunc = float(a["terminated"][t, i]), float(a["truncated"][t, i])
            delta = a["rewards"][t, i] + c.gamma * (1 - term) * v_next[t, i] - v[t, i]
            running = delta + c.gamma * c.gae_lambda * (1 - term) * (1 - trunc) * running
            adv[t, i] = running
    valid = torch.as_tensor(a["valid"])
    adv, ret = adv.float()[valid], (adv + v).float()[valid]
    obs, actions, old, v = obs[valid], actions[valid], old[valid], v.float()[valid]
    for _ in range(c.n_epochs):
        for idx in torch.randperm(len(obs), generator=before["generator"]).split(c.batch_size):
            ratio = torch.exp(log_pi(obs[idx], actions[idx]) - old[idx])
            A = (adv[idx] - adv[idx].mean()) / (adv[idx].std() + 1e-8)
            policy_loss = -torch.min(ratio * A, ratio.clamp(1 - c.clip_range, 1 + c.clip_range) * A).mean()
            v_loss = ((value(obs[idx]).squeeze(-1) - ret[idx]) ** 2).mean()
            opt.zero_grad()
            (policy_loss + c.value_coef * v_loss).backward()
            torch.nn.utils.clip_grad_norm_(params, c.max_grad_norm)
            opt.step()
    return [*policy.parameters(), *value.parameters()] + ([log_std] if log_std is not None else [])


@pytest.mark.parametrize("space", ["discrete", "box"])
def test_one_update_matches_a_plain_re_implementation(space):
    obs_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    action_space = gym.spaces.Discrete(3) if space == "discrete" else gym.spaces.Box(-1, 1, (2,), np.float32)
    c = PPOConfig(num_envs=2, n_steps=24, batch_size=10, n_epochs=3, learning_rate=1e-2, hidden=(16, 16),
                  anneal_lr=False, max_grad_norm=0.5)
    agent = PPOAgent(obs_space, action_space, c, 10_000, seed=0)
    rollout = _rollout(3, agent.act)
    before = {"policy": copy.deepcopy(agent.policy), "value": copy.deepcopy(agent.value),
              "log_std": None if space == "discrete" else agent.log_std.detach().clone(),
              "generator": torch.Generator().manual_seed(0)}
    before["generator"].set_state(agent.generator.get_state())
    expected = _plain_ppo_update(agent, before, rollout, c)
    start = [p.detach().clone() for p in agent.params]
    agent.update(rollout)
    got = [*agent.policy.parameters(), *agent.value.parameters()] + ([agent.log_std] if space == "box" else [])
    assert min(float((g.detach() - s).abs().max()) for g, s in zip(got, start, strict=True)) > 1e-4  # all moved
    for g, e in zip(got, expected, strict=True):
        torch.testing.assert_close(g, e, atol=1e-6, rtol=1e-5)


def test_learning_rate_anneals_linearly_to_zero():
    c = PPOConfig(n_steps=8, batch_size=8, n_epochs=1, hidden=(8,))
    agent = PPOAgent(gym.spaces.Box(-1, 1, (2,), np.float32), gym.spaces.Discrete(2), c, total_steps=32, seed=0)
    rollouts = [_rollout(2, agent.act, T=8, N=1, seed=k) for k in range(4)]
    rates = []
    for rollout in rollouts:
        agent.update(rollout)
        rates.append(agent.last["learning_rate"])
    seen_before = np.cumsum([0] + [int(r.arrays()["valid"].sum()) for r in rollouts[:3]])
    assert rates == pytest.approx([c.learning_rate * (1 - s / 32) for s in seen_before])


def test_reward_scale_is_the_running_std_of_the_discounted_return():
    """SB3's VecNormalize: R ← γR + r, the scale is the std of every R so far, R = 0 after an end."""
    c = PPOConfig(normalize_rewards=True, gamma=0.9, num_envs=1, hidden=(4,))
    agent = PPOAgent(gym.spaces.Box(-1, 1, (2,), np.float32), gym.spaces.Discrete(2), c, 1000, 0)
    rng = np.random.default_rng(1)
    rewards = rng.normal(1.0, 2.0, (200, 1))
    done = rng.random((200, 1)) < 0.05
    scaled = agent._scaled_rewards(rewards, done, np.ones_like(done))
    seen, R = [], 0.0
    for t in range(200):
        R = 0.9 * R + rewards[t, 0]
        seen.append(R)
        if t >= 10:  # past the wrapper's prior (count 1e-4), the scale is the plain std of what was seen
            assert scaled[t, 0] == pytest.approx(rewards[t, 0] / np.std(seen), rel=1e-3)
        if done[t, 0]:
            R = 0.0


def test_box_actions_are_clipped_and_scaled_at_the_env_only():
    space = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))
    agent = PPOAgent(gym.spaces.Box(-1, 1, (3,), np.float32), space, PPOConfig(log_std_init=1.0), 1000, 0)
    samples = agent.act(np.zeros((500, 3), np.float32))
    assert samples.shape == (500, 2) and (np.abs(samples) > 1).mean() > 0.2  # σ = e: many outside [−1, 1]
    sent = agent.to_env(samples)
    assert np.all(sent >= space.low) and np.all(sent <= space.high)
    assert agent.to_env(np.array([[-5.0, 0.0]])).tolist() == [[-2.0, 0.5]]
    assert space.contains(agent.greedy(np.zeros(3, np.float32)).astype(np.float32))


def test_wrong_spaces_and_bad_hyperparameters_are_clear_errors(tmp_path):
    with pytest.raises(TrainError, match="ppo cannot train on .*bounded 1-D Box"):
        rlcourse.train("ppo", _Unbounded(), 10, out=tmp_path / "u", progress=False)
    with pytest.raises(ConfigError, match="clip_range must be > 0"):
        make_config("ppo", ["clip_range=0"])
    with pytest.raises(ConfigError, match="hidden must be a non-empty list"):
        make_config("ppo", {"hidden": ()})


class _Unbounded(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)


# --- training ----------------------------------------------------------------------------

FAST = {"num_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 2, "hidden": (16,), "eval_every": 500}


@pytest.mark.parametrize("env_id,overrides", [("CartPole-v1", {}),
                                              ("Pendulum-v1", {"normalize_observations": True,
                                                               "normalize_rewards": True})])
def test_same_seed_gives_identical_metrics(env_id, overrides, tmp_path):
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        rlcourse.train("ppo", env_id, 1000, seed=seed, out=tmp_path / name, overrides={**FAST, **overrides},
                       progress=False, tuned=False)
    assert metric_rows(tmp_path / "a") == metric_rows(tmp_path / "b") and len(metric_rows(tmp_path / "a")) > 3
    assert metric_rows(tmp_path / "a", "eval.csv") == metric_rows(tmp_path / "b", "eval.csv")
    assert metric_rows(tmp_path / "a") != metric_rows(tmp_path / "c")


def test_students_loss_plugs_into_training(tmp_path):
    calls = {}
    config = make_config("ppo", FAST)
    ppo.train("CartPole-v1", 600, seed=0, out=tmp_path / "a", config=config, progress=False)
    plugged = ppo.train("CartPole-v1", 600, seed=0, out=tmp_path / "b", config=config, progress=False,
                        loss_fn=counting(calls)(ppo_clip_loss))
    assert int(plugged.metrics["updates"][-1]) >= 3 and calls["ppo_clip_loss"] >= 3 * 2 * 2
    assert metric_rows(tmp_path / "a") == metric_rows(tmp_path / "b")


def test_resume_after_ctrl_c_matches_an_uninterrupted_run(tmp_path, monkeypatch):
    overrides = {**FAST, "normalize_observations": True, "normalize_rewards": True}
    rlcourse.train("ppo", "Pendulum-v1", 1500, seed=1, out=tmp_path / "full", overrides=overrides, progress=False)
    original, calls = PPOAgent.act, {"n": 0}

    def interrupt_once(self, obs):
        calls["n"] += 1
        if calls["n"] == 300:  # mid-rollout, after a few updates, between checkpoints
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, obs)

    monkeypatch.setattr(PPOAgent, "act", interrupt_once)
    with pytest.raises(KeyboardInterrupt, match="resume"):
        rlcourse.train("ppo", "Pendulum-v1", 1500, seed=1, out=tmp_path / "cut", overrides=overrides,
                       progress=False)
    monkeypatch.setattr(PPOAgent, "act", original)
    run = rlcourse.train("ppo", "Pendulum-v1", 1500, seed=1, out=tmp_path / "cut", overrides=overrides,
                         resume=True, progress=False)
    assert metric_rows(tmp_path / "cut") == metric_rows(tmp_path / "full")
    assert metric_rows(tmp_path / "cut", "eval.csv") == metric_rows(tmp_path / "full", "eval.csv")
    assert run.config["finished"] is True


def test_learns_cartpole_with_the_tuned_settings(tmp_path):
    """RL Zoo's CartPole-v1 settings (rlcourse.tuned): in benchmarks.ppo, 10/10 seeds pass 475 in the
    last 20 episodes within 100k steps (median 30k); here the bar is a mean of 200 by 30k steps."""
    run = rlcourse.train("ppo", "CartPole-v1", 30_000, seed=0, out=tmp_path, overrides={"eval_every": 30_000},
                         progress=False)
    assert run.config["tuned"]["settings"]["n_steps"] == 32
    assert run.metrics["episode_return"][:20].mean() < 40  # random play: about 22
    assert run.metrics["episode_return"][-20:].mean() >= 200
