"""DDPG, TD3 and SAC: pure functions against computations written here, agents on tiny tasks
with known answers, determinism, resume, bad input."""

from __future__ import annotations

import math
import os
import signal

import gymnasium as gym
import numpy as np
import pytest
import torch
from _envs import Bandit2D, ForeverContinuous, TruncationAsTermination
from _hooks import counting
from _runs import metric_rows
from torch.distributions import Normal, TanhTransform, TransformedDistribution

import rlcourse
from rlcourse.common.continuous import ActionScaler
from rlcourse.common.networks import EnsembleMLP, soft_update
from rlcourse.common.values import ValueTracker, default_horizon
from rlcourse.ddpg import ddpg_target
from rlcourse.run import TrainError
from rlcourse.sac import SACAgent, alpha_loss, sample_squashed_gaussian, soft_q_target, squashed_gaussian_log_prob
from rlcourse.td3 import TD3Agent, clipped_double_q_target, target_policy_smoothing, td3_critic_loss

# --- pure functions ----------------------------------------------------------------------


def test_clipped_double_q_target_takes_the_minimum_and_stops_at_termination():
    y = clipped_double_q_target(torch.tensor([1.0, 0.5, -1.0]), torch.tensor([0.0, 1.0, 0.0]),
                                torch.tensor([4.0, 9.0, -2.0]), torch.tensor([3.0, 8.0, 5.0]), 0.9)
    # 1 + 0.9·min(4, 3); 0.5 (terminal); −1 + 0.9·min(−2, 5)
    assert torch.allclose(y, torch.tensor([3.7, 0.5, -2.8]))
    assert not y.requires_grad
    y2 = clipped_double_q_target([1.0], [False], torch.tensor([[2.0]]), torch.tensor([[3.0]]), 0.5)
    assert torch.allclose(y2, torch.tensor([2.0]))  # [B, 1] critic outputs accepted
    with pytest.raises(ValueError, match="one shape"):
        clipped_double_q_target(torch.zeros(3), torch.zeros(3), torch.zeros(2), torch.zeros(3), 0.9)


def test_ddpg_target_uses_its_single_critic():
    y = ddpg_target([1.0, 2.0], [0.0, 1.0], [10.0, 10.0], 0.5)
    assert torch.allclose(y, torch.tensor([6.0, 2.0]))


def test_target_policy_smoothing_per_sample_noise_within_clip_and_bounds():
    low, high = torch.tensor([-1.0, -0.2, 0.0]), torch.tensor([1.0, 0.2, 5.0])
    action = torch.tensor([[0.0, 0.0, 2.5]]).repeat(4000, 1)
    out = target_policy_smoothing(action, 0.3, 0.5, low, high, generator=torch.Generator().manual_seed(0))
    assert out.shape == action.shape
    assert torch.all(out >= low) and torch.all(out <= high)
    noise = out - action
    assert torch.all(noise[:, 0].abs() <= 0.5 + 1e-6)  # clipped noise, inside the bounds here
    assert torch.all(noise[:, 2].abs() <= 0.5 + 1e-6)
    assert noise[:, 0].std() > 0.2 and noise[:, 0].std() < 0.3  # N(0, 0.3²) clipped at ±0.5 has std ≈ 0.27
    assert torch.unique(noise[:, 0]).numel() > 3000  # a fresh draw per sample
    assert not torch.allclose(noise[:, 0], noise[:, 2])  # and per dimension
    assert torch.all(out[:, 1].abs() <= 0.2) and (out[:, 1].abs() == 0.2).float().mean() > 0.3  # bound bites
    same = target_policy_smoothing(action, 0.3, 0.5, low, high, generator=torch.Generator().manual_seed(0))
    assert torch.equal(out, same)
    with pytest.raises(ValueError, match=">= 0"):
        target_policy_smoothing(action, 0.3, -0.1, low, high)


def test_td3_critic_loss_is_the_sum_of_two_mses():
    q1, q2, y = torch.tensor([1.0, 2.0]), torch.tensor([0.0, 4.0]), torch.tensor([1.0, 1.0])
    assert math.isclose(float(td3_critic_loss(q1, q2, y)), (0 + 1) / 2 + (1 + 9) / 2)


def test_soft_update_arithmetic_on_twin_critics():
    torch.manual_seed(0)
    online, target = EnsembleMLP(2, 3, 1, [4]), EnsembleMLP(2, 3, 1, [4])
    before = [p.detach().clone() for p in target.parameters()]
    soft_update(target, online, 0.1)
    for b, t, o in zip(before, target.parameters(), online.parameters(), strict=True):
        assert torch.allclose(t, 0.9 * b + 0.1 * o)


def test_ensemble_members_are_independent_mlps():
    torch.manual_seed(1)
    net = EnsembleMLP(2, 5, 1, [8, 8])
    x = torch.randn(7, 5)
    out = net(x)
    assert out.shape == (2, 7, 1)
    for m in range(2):
        h = x
        for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
            h = h @ w[m] + b[m]
            if i < 2:
                h = torch.relu(h)
        assert torch.allclose(out[m], h, atol=1e-6)
        assert torch.allclose(net(x, member=m), h, atol=1e-6)
    assert not torch.allclose(out[0], out[1])


@pytest.mark.parametrize("out_dim", [1, 3])  # a scalar output takes another path (multiply and sum)
def test_ensemble_gradients_match_each_member_computed_alone(out_dim):
    torch.manual_seed(3)
    net = EnsembleMLP(2, 5, out_dim, [8, 8])
    x = torch.randn(7, 5)
    weights = torch.randn(2, 7, out_dim)
    (net(x) * weights).sum().backward()
    for m in range(2):
        ws = [w[m].detach().clone().requires_grad_() for w in net.weights]
        bs = [b[m].detach().clone().requires_grad_() for b in net.biases]
        h = x
        for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
            h = h @ w + b
            if i < 2:
                h = torch.relu(h)
        (h * weights[m]).sum().backward()
        for alone, together in zip(ws + bs, [*net.weights, *net.biases], strict=True):
            assert torch.allclose(together.grad[m], alone.grad, atol=1e-5)


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_updates_move_the_networks_and_their_targets_by_polyak(algo):
    """Every update moves the actor, and the targets by τ towards the online networks."""
    obs_space, act_space = gym.spaces.Box(-1, 1, (3,), np.float32), gym.spaces.Box(-2, 2, (2,), np.float32)
    if algo == "td3":
        agent = TD3Agent(obs_space, act_space, rlcourse.td3.TD3Config(hidden=(16, 16), batch_size=8,
                                                                       policy_delay=1, tau=0.1), 1000, 0)
        pairs = [(agent.critic_target, agent.critic), (agent.actor_target, agent.actor)]
    else:
        agent = SACAgent(obs_space, act_space, rlcourse.sac.SACConfig(hidden=(16, 16), batch_size=8, tau=0.1),
                         1000, 0)
        pairs = [(agent.critic_target, agent.critic)]
    rng = np.random.default_rng(0)
    for _ in range(20):
        agent.buffer.add(rng.normal(size=3), rng.uniform(-1, 1, 2), rng.normal(), rng.normal(size=3), False, False)
    obs = torch.from_numpy(rng.normal(size=(4, 3)).astype(np.float32))
    for _ in range(3):
        actor_before = agent.actor(obs).detach()
        targets_before = [[p.detach().clone() for p in target.parameters()] for target, _ in pairs]
        agent.gradient_step()
        assert not torch.allclose(agent.actor(obs), actor_before)  # the actor module sees its steps
        for (target, online), before in zip(pairs, targets_before, strict=True):
            for b, t, o in zip(before, target.parameters(), online.parameters(), strict=True):
                assert torch.allclose(t, 0.9 * b + 0.1 * o, atol=1e-6)


@pytest.mark.parametrize("scale", [0.3, 1.0, 2.0])
def test_squashed_gaussian_log_prob_matches_torch_transformed_distribution(scale):
    torch.manual_seed(2)
    mean, log_std = torch.randn(64, 3) * scale, torch.randn(64, 3) * 0.5 - 0.5
    u = mean + log_std.exp() * torch.randn(64, 3)
    u = u.clamp(-3, 3)  # away from the saturation edge, where the reference loses precision
    ref = TransformedDistribution(Normal(mean, log_std.exp()), TanhTransform()).log_prob(torch.tanh(u)).sum(-1)
    ours = squashed_gaussian_log_prob(u, mean, log_std)
    assert ours.shape == (64,)
    assert torch.allclose(ours, ref, atol=1e-4)


def test_squashed_gaussian_log_prob_is_finite_when_tanh_saturates():
    u = torch.tensor([[12.0], [-12.0], [30.0]])
    out = squashed_gaussian_log_prob(u, torch.zeros(3, 1), torch.zeros(3, 1))
    assert torch.all(torch.isfinite(out))
    # log N(12; 0, 1) − log(1 − tanh²12), with 1 − tanh²u = 4e^{−2u}/(1 + e^{−2u})² computed here in float64
    u64 = torch.tensor(12.0, dtype=torch.float64)
    exact = -0.5 * u64**2 - 0.5 * math.log(2 * math.pi) - (math.log(4) - 2 * u64 - 2 * torch.log1p(torch.exp(-2 * u64)))
    assert math.isclose(float(out[0]), float(exact), rel_tol=1e-5)
    naive = Normal(0.0, 1.0).log_prob(u) - torch.log(1 - torch.tanh(u) ** 2)
    assert not torch.all(torch.isfinite(naive))  # what the stable form avoids


def test_sample_squashed_gaussian_is_reparameterised_and_seeded():
    mean = torch.zeros(2000, 2, requires_grad=True)
    log_std = torch.full((2000, 2), -1.0, requires_grad=True)
    a, logp = sample_squashed_gaussian(mean, log_std, generator=torch.Generator().manual_seed(3))
    assert a.shape == (2000, 2) and logp.shape == (2000,)
    assert torch.all(a.abs() < 1)
    a.sum().backward()
    assert mean.grad is not None and mean.grad.abs().sum() > 0 and log_std.grad.abs().sum() > 0
    u = torch.atanh(a.detach().clamp(-1 + 1e-6, 1 - 1e-6))
    assert torch.allclose(logp.detach(), squashed_gaussian_log_prob(u, mean.detach(), log_std.detach()), atol=1e-3)
    assert abs(float(u.std()) - math.exp(-1.0)) < 0.02
    b, _ = sample_squashed_gaussian(mean, log_std, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)


def test_soft_q_target_by_hand():
    y = soft_q_target([1.0, 1.0], [0.0, 1.0], [5.0, 5.0], [4.0, 6.0], [-2.0, -2.0], 0.5, 0.9)
    assert torch.allclose(y, torch.tensor([1 + 0.9 * (4.0 + 1.0), 1.0]))


def test_alpha_loss_raises_alpha_when_entropy_is_below_target():
    log_alpha = torch.tensor(0.0, requires_grad=True)
    # log π = 1 means entropy ≈ −1, below the target H̄ = 0 → gradient descent increases α
    alpha_loss(log_alpha, torch.ones(8), 0.0).backward()
    assert log_alpha.grad < 0


def test_action_scaler_per_dimension_bounds_round_trip_and_errors():
    space = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 10.0], np.float32))
    scaler = ActionScaler(space, "td3")
    assert np.allclose(scaler.to_env([-1, -1]), [-2, 0]) and np.allclose(scaler.to_env([1, 0.5]), [2, 7.5])
    assert np.allclose(scaler.from_env(scaler.to_env([0.3, -0.7])), [0.3, -0.7], atol=1e-6)
    with pytest.raises(ValueError, match="continuous .*dqn"):
        ActionScaler(gym.spaces.Discrete(3), "td3")
    with pytest.raises(ValueError, match="finite action bounds.*RescaleAction"):
        ActionScaler(gym.spaces.Box(-np.inf, np.inf, (2,)), "sac")


# --- agents --------------------------------------------------------------------------------

SMALL = {"hidden": (32, 32), "batch_size": 32, "learning_starts": 200, "eval_every": 500,
         "checkpoint_every": 500, "eval_episodes": 3}
ALGOS = ["ddpg", "td3", "sac"]


@pytest.mark.parametrize("algo", ALGOS)
def test_learns_the_best_action_within_per_dimension_bounds(algo, tmp_path):
    """One-step episodes (the critic regresses on the reward): the greedy action must reach
    a* = (1.0, 7.5) inside bounds [−2, 2] × [0, 10]; random actions average −0.67."""
    lr = {"learning_rate": 3e-3} if algo == "sac" else {"actor_lr": 3e-3, "critic_lr": 3e-3}
    run = rlcourse.train(algo, gym.wrappers.TimeLimit(Bandit2D(), 1), 2500, seed=0, out=tmp_path,
                         overrides={**SMALL, **lr}, progress=False)
    assert run.eval["eval_return"][-1] > -0.02, run.eval["eval_return"]


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_truncation_bootstraps_infinite_horizon_value(algo, tmp_path):
    """V(s0) of reward 1 forever is 1/(1−γ) = 10 (γ = 0.9) when the 20-step time limit is
    bootstrapped through; reporting it as termination gives ≈ 6.9 at most."""
    rates = ({"learning_rate": 1e-3, "learn_alpha": False, "alpha": 1e-3} if algo == "sac"
             else {"actor_lr": 1e-3, "critic_lr": 1e-3})
    over = {**SMALL, "gamma": 0.9, "learning_starts": 100, "tau": 0.05, **rates}

    def value(env, out):
        rlcourse.train(algo, env, 2500, seed=0, out=out, overrides=over, progress=False)
        agent = _load_agent(algo, out, env)
        return float(agent.q_estimate(np.zeros((1, 1), np.float32))[0])

    correct = value(gym.wrappers.TimeLimit(ForeverContinuous(), 20), tmp_path / "a")
    wrong = value(TruncationAsTermination(gym.wrappers.TimeLimit(ForeverContinuous(), 20)), tmp_path / "b")
    assert abs(correct - 10.0) < 0.7, correct
    assert wrong < 8.0, wrong


def _load_agent(algo, out, env):
    from rlcourse.run import load_agent

    return load_agent(out, env=env)


FAST_PENDULUM = {**SMALL, "learning_starts": 100, "checkpoint_every": 300}


@pytest.mark.parametrize("algo", ALGOS)
def test_same_seed_gives_identical_metrics_and_values(algo, tmp_path):
    over = {**FAST_PENDULUM, "value_every": 300, "value_states": 2}
    for name in ("a", "b"):
        rlcourse.train(algo, "Pendulum-v1", 600, seed=5, out=tmp_path / name, overrides=over, progress=False)
    for file in ("metrics.csv", "eval.csv", "values.csv"):
        assert metric_rows(tmp_path / "a", file) == metric_rows(tmp_path / "b", file)
    assert len(metric_rows(tmp_path / "a", "values.csv")) == 3  # header, step 300, step 600
    rlcourse.train(algo, "Pendulum-v1", 600, seed=6, out=tmp_path / "c", overrides=over, progress=False)
    assert metric_rows(tmp_path / "a") != metric_rows(tmp_path / "c")


def test_torch_threads_is_set_recorded_and_repeatable(tmp_path, monkeypatch):
    import json

    from rlcourse.common.config import ConfigError
    from rlcourse.td3 import TD3Config

    # Two threads where the batch is large enough to split, and the same numbers twice over.
    over = {**FAST_PENDULUM, "hidden": (64, 64), "batch_size": 128, "torch_threads": 2}
    try:
        for name in ("a", "b"):
            rlcourse.train("td3", "Pendulum-v1", 500, seed=2, out=tmp_path / name, overrides=over, progress=False)
            assert torch.get_num_threads() == 2
        config = json.loads((tmp_path / "a" / "config.json").read_text())
        assert config["torch_threads"] == 2 and config["hyperparameters"]["torch_threads"] == 2
        assert metric_rows(tmp_path / "a") == metric_rows(tmp_path / "b")
        # Unset, the environment variable decides (else 1), and the count used is recorded.
        monkeypatch.setenv("RLCOURSE_TORCH_THREADS", "1")
        rlcourse.train("td3", "Pendulum-v1", 300, seed=2, out=tmp_path / "c", overrides=FAST_PENDULUM, progress=False)
        config = json.loads((tmp_path / "c" / "config.json").read_text())
        assert config["torch_threads"] == 1 and config["hyperparameters"]["torch_threads"] is None
    finally:
        torch.set_num_threads(1)
    with pytest.raises(ConfigError, match="torch_threads must be an integer >= 1, got 0"):
        TD3Config(torch_threads=0)


def test_training_treats_subnormal_floats_as_zero_and_restores_torchs_default(tmp_path):
    # Adam's moments decay into subnormals at dead ReLU units, where CPU arithmetic is slow:
    # a training run flushes them (torch.set_flush_denormal), and leaves torch as it found it.
    from rlcourse import td3

    subnormal = torch.tensor([1e-39])  # below float32's smallest normal, 1.18e-38
    seen = []

    def spy(target_net, online_net, tau):
        seen.append(float(subnormal * 1.0))
        soft_update(target_net, online_net, tau)

    td3.train("Pendulum-v1", 200, seed=0, out=tmp_path / "r", progress=False, soft_update_fn=spy,
              config=td3.TD3Config(**{**FAST_PENDULUM, "hidden": (16, 16)}))
    assert seen and set(seen) == {0.0}
    assert float(subnormal * 1.0) == pytest.approx(1e-39)


@pytest.mark.parametrize("agent_cls,algo", [(TD3Agent, "td3"), (SACAgent, "sac")])
def test_resume_after_ctrl_c_matches_an_uninterrupted_run(agent_cls, algo, tmp_path, monkeypatch):
    over = {**FAST_PENDULUM, "value_every": 250, "value_states": 2}
    rlcourse.train(algo, "Pendulum-v1", 700, seed=1, out=tmp_path / "full", overrides=over, progress=False)
    original = agent_cls.update

    def interrupt_once(self, step):
        original(self, step)
        if step == 450:  # mid-episode, between checkpoints
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(agent_cls, "update", interrupt_once)
    with pytest.raises(KeyboardInterrupt, match="resume"):
        rlcourse.train(algo, "Pendulum-v1", 700, seed=1, out=tmp_path / "cut", overrides=over, progress=False)
    monkeypatch.setattr(agent_cls, "update", original)
    run = rlcourse.train(algo, "Pendulum-v1", 700, seed=1, out=tmp_path / "cut", overrides=over, resume=True,
                         progress=False)
    for file in ("metrics.csv", "eval.csv", "values.csv"):
        assert metric_rows(tmp_path / "cut", file) == metric_rows(tmp_path / "full", file)
    assert run.config["finished"] is True


def test_ddpg_to_td3_is_one_flag_at_a_time():
    from rlcourse.run import make_config

    ddpg = make_config("ddpg")
    td3 = make_config("td3")
    assert (ddpg.twin_critics, ddpg.policy_delay, ddpg.target_policy_noise) == (False, 1, 0.0)
    assert (td3.twin_critics, td3.policy_delay, td3.target_policy_noise) == (True, 2, 0.2)
    stepwise = make_config("ddpg", ["twin_critics=true", "policy_delay=2", "target_policy_noise=0.2"])
    assert stepwise.to_dict() == td3.to_dict()


def test_bad_input_is_one_clear_error(tmp_path):
    with pytest.raises(TrainError, match="td3 cannot train on CartPole-v1: td3 needs a continuous"):
        rlcourse.train("td3", "CartPole-v1", 10, out=tmp_path / "a", progress=False)
    unbounded = gym.wrappers.TimeLimit(ForeverContinuous(), 5)
    unbounded.unwrapped.action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    with pytest.raises(TrainError, match="finite action bounds"):
        rlcourse.train("sac", unbounded, 10, out=tmp_path / "b", progress=False)
    with pytest.raises(Exception, match="actor_lr must be > 0"):
        rlcourse.train("ddpg", "Pendulum-v1", 10, out=tmp_path / "c", overrides=["actor_lr=-1"], progress=False)
    with pytest.raises(Exception, match="batch_size .* must not exceed buffer_size"):
        rlcourse.train("sac", "Pendulum-v1", 10, out=tmp_path / "d", overrides=["buffer_size=10"], progress=False)


# --- value tracking ------------------------------------------------------------------------


def test_monte_carlo_value_of_a_constant_reward_ignores_the_time_limit():
    tracker = ValueTracker(gym.wrappers.TimeLimit(ForeverContinuous(), 20), 3, 0.9, seed=0)
    returns = tracker.monte_carlo_returns(lambda obs: np.zeros(1, np.float32))
    h = default_horizon(0.9)
    assert 0.9**h <= 0.005 < 0.9 ** (h - 1)
    assert np.allclose(returns, (1 - 0.9**h) / (1 - 0.9))  # not (1 − 0.9²⁰)/(1 − 0.9)


def test_mujoco_states_are_restored_exactly():
    """A rollout from a saved qpos/qvel equals the rollout continued in the original env."""
    env = gym.make("InvertedPendulum-v5")
    tracker = ValueTracker(env, 2, 0.99, seed=3, horizon=40, random_steps=5)
    assert tracker.mujoco

    def policy(obs):
        return np.array([0.5 * np.tanh(obs[1] * 3 + obs[3])], np.float32)

    first = tracker.monte_carlo_returns(policy)
    second = tracker.monte_carlo_returns(policy)
    assert np.array_equal(first, second)
    # replay the way state 0 was made, in a fresh env, then continue with the policy
    fresh = gym.make("InvertedPendulum-v5")
    rng_tracker = ValueTracker(fresh, 1, 0.99, seed=3, horizon=40, random_steps=5)
    obs = rng_tracker.observations[0]
    total, discount = 0.0, 1.0
    for _ in range(40):
        obs, r, terminated, _, _ = fresh.unwrapped.step(policy(obs))
        total += discount * r
        discount *= 0.99
        if terminated:
            break
    assert math.isclose(total, first[0], rel_tol=1e-9)


# --- plots, videos, CLI -------------------------------------------------------------------


def test_value_estimate_plot_draws_estimate_and_truth_per_group():
    import matplotlib

    matplotlib.use("Agg")
    from rlcourse.plotting import plot_value_estimates

    steps = np.array([1000.0, 2000.0, 3000.0])
    runs = [{"step": steps, "q_estimate": steps / 100 + k, "mc_return": -steps / 100 - k} for k in range(3)]
    ax = plot_value_estimates({"DDPG": runs, "TD3": runs[:2]})
    lines = ax.get_lines()
    assert len(lines) == 4 and len(ax.collections) == 4
    assert np.allclose(lines[0].get_ydata()[[0, -1]], [11.0, 31.0])  # mean over runs of q_estimate
    assert np.allclose(lines[1].get_ydata()[[0, -1]], [-11.0, -31.0])
    with pytest.raises(ValueError, match="value_every"):
        plot_value_estimates({"x": [{"step": steps}]})


def test_train_video_and_cli_errors(tmp_path, capsys):
    from rlcourse.cli import main

    out = tmp_path / "run"
    code = main(["train", "td3", "--env", "Pendulum-v1", "--steps", "300", "--out", str(out), "--no-progress",
                 "--video", "--set", "learning_starts=100", "--set", "hidden=16,16", "--set", "batch_size=16"])
    assert code == 0
    from PIL import Image

    with Image.open(out / "video.gif") as gif:
        assert gif.n_frames == 201  # the reset frame and Pendulum's 200 steps
        assert gif.size == (500, 500)
    assert main(["train", "sac", "--env", "CartPole-v1", "--steps", "10", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rlcourse train: error: sac cannot train on CartPole-v1: sac needs a continuous (Box) action "
                   "space, got Discrete; for discrete actions use dqn, ddqn, reinforce or a2c"]


def test_students_functions_plug_into_training(tmp_path):
    """Lessons train with a student's pure functions: each is called, and a correct one
    gives the same run as the reference."""
    from rlcourse import sac, td3

    calls = {}

    counted = counting(calls)

    over = td3.TD3Config(**{**FAST_PENDULUM, "hidden": (16, 16)})
    plain = td3.train("Pendulum-v1", 300, seed=0, out=tmp_path / "a", config=over, progress=False)
    plugged = td3.train("Pendulum-v1", 300, seed=0, out=tmp_path / "b", config=over, progress=False,
                        target_fn=counted(td3.clipped_double_q_target),
                        smoothing_fn=counted(td3.target_policy_smoothing), soft_update_fn=counted(td3.soft_update))
    assert calls == {"clipped_double_q_target": 200, "target_policy_smoothing": 200, "soft_update": 200}
    assert np.array_equal(plain.metrics["critic_loss"], plugged.metrics["critic_loss"])
    calls.clear()
    config = sac.SACConfig(**{**FAST_PENDULUM, "hidden": (16, 16)})
    plain = sac.train("Pendulum-v1", 300, seed=0, out=tmp_path / "c", config=config, progress=False)
    plugged = sac.train("Pendulum-v1", 300, seed=0, out=tmp_path / "d", config=config, progress=False,
                        target_fn=counted(sac.soft_q_target), sample_fn=counted(sac.sample_squashed_gaussian),
                        alpha_loss_fn=counted(sac.alpha_loss))
    # Sampling: 200 exploratory actions after the 100 random ones, and two per update (s′ and s).
    assert calls == {"soft_q_target": 200, "sample_squashed_gaussian": 600, "alpha_loss": 200}
    assert np.array_equal(plain.metrics["critic_loss"], plugged.metrics["critic_loss"])


def test_td3_updates_its_actor_when_policy_update_due_says_so(monkeypatch):
    """Delayed policy updates (§5.1): the schedule is policy_update_due's, by name, called with
    the critic updates so far; DDPG's target is ddpg_target's."""
    from rlcourse import ddpg, td3

    assert [td3.policy_update_due(n, 3) for n in range(1, 8)] == [False, False, True, False, False, True, False]
    seen = []

    def due(critic_updates, policy_delay):
        seen.append((critic_updates, policy_delay))
        return critic_updates == 2

    monkeypatch.setattr(td3, "policy_update_due", due)
    obs_space, act_space = gym.spaces.Box(-1, 1, (3,), np.float32), gym.spaces.Box(-2, 2, (2,), np.float32)
    agent = TD3Agent(obs_space, act_space, td3.TD3Config(hidden=(8, 8), batch_size=4, policy_delay=5), 100, 0)
    rng = np.random.default_rng(0)
    for _ in range(10):
        agent.buffer.add(rng.normal(size=3), rng.uniform(-1, 1, 2), rng.normal(), rng.normal(size=3), False, False)
    actor = [p.detach().clone() for p in agent.actor.parameters()]
    agent.gradient_step()
    assert all(torch.equal(a, p) for a, p in zip(actor, agent.actor.parameters(), strict=True))
    agent.gradient_step()
    assert seen == [(1, 5), (2, 5)]
    assert not all(torch.equal(a, p) for a, p in zip(actor, agent.actor.parameters(), strict=True))
    targets = []
    monkeypatch.setattr(ddpg, "ddpg_target", lambda *args: targets.append(args) or ddpg_target(*args))
    agent = ddpg.DDPGAgent(obs_space, act_space, ddpg.DDPGConfig(hidden=(8, 8), batch_size=4), 100, 0)
    for _ in range(10):
        agent.buffer.add(rng.normal(size=3), rng.uniform(-1, 1, 2), rng.normal(), rng.normal(size=3), False, False)
    agent.gradient_step()
    assert len(targets) == 1 and len(targets[0]) == 4  # (reward, terminated, next_q, gamma): one critic
