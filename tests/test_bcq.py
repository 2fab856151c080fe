"""BCQ and offline DDPG/TD3: pure functions against computations written here, the VAE on a
tiny dataset, BCQ against offline DDPG on a bandit with a known answer, determinism, resume,
bad input."""

from __future__ import annotations

import math
import os
import signal

import gymnasium as gym
import numpy as np
import pytest
import torch
from _envs import Bandit2D
from _hooks import counting
from _runs import metric_rows
from torch.distributions import Normal, kl_divergence

import rlcourse
from rlcourse.bcq import BCQAgent, BCQConfig, ConditionalVAE, bcq_target, perturb_actions, vae_loss
from rlcourse.cli import main
from rlcourse.common.continuous import ActionScaler
from rlcourse.common.seeding import seed_everything, set_torch_threads
from rlcourse.datasets import Dataset, collect_dataset, save_dataset
from rlcourse.run import TrainError, load_agent

# --- pure functions ----------------------------------------------------------------------


def test_perturb_actions_is_bounded_by_phi_and_clipped_to_the_box():
    torch.manual_seed(0)
    actions = torch.rand(500, 3) * 2 - 1
    raw = torch.randn(500, 3) * 5
    out = perturb_actions(actions, raw, 0.05)
    expected = torch.clamp(actions + 0.05 * torch.tanh(raw), -1.0, 1.0)
    assert torch.allclose(out, expected)
    assert torch.all(out.abs() <= 1.0)
    assert torch.all((out - actions).abs() <= 0.05 + 1e-6)
    edge = perturb_actions(torch.tensor([[0.99, -0.99, 0.0]]), torch.tensor([[100.0, -100.0, 100.0]]), 0.05)
    assert torch.allclose(edge, torch.tensor([[1.0, -1.0, 0.05]]))  # saturated: exactly ±Φ, then the clip
    assert torch.equal(perturb_actions(actions, raw, 0.0), actions)  # Φ = 0: the VAE's samples unchanged
    raw.requires_grad_(True)
    perturb_actions(actions * 0.5, raw, 0.05).sum().backward()
    assert torch.allclose(raw.grad, 0.05 * (1 - torch.tanh(raw.detach()) ** 2))
    with pytest.raises(ValueError, match="phi must be >= 0"):
        perturb_actions(actions, raw, -0.1)
    with pytest.raises(ValueError, match="shape"):
        perturb_actions(actions, raw[:, :2], 0.05)


@pytest.mark.parametrize("lam", [0.0, 0.75, 1.0])
def test_bcq_target_against_a_loop_over_samples(lam):
    torch.manual_seed(1)
    batch, n, gamma = 6, 10, 0.9
    reward, terminated = torch.randn(batch), torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0, 0.0])
    q1, q2 = torch.randn(batch, n), torch.randn(batch, n)
    y = bcq_target(reward, terminated, q1, q2, lam, gamma)
    assert y.shape == (batch,) and not y.requires_grad
    for b in range(batch):
        best = -math.inf
        for i in range(n):
            low, high = min(q1[b, i].item(), q2[b, i].item()), max(q1[b, i].item(), q2[b, i].item())
            best = max(best, lam * low + (1 - lam) * high)
        expected = reward[b].item() + (0.0 if terminated[b] else gamma * best)
        assert math.isclose(y[b].item(), expected, rel_tol=1e-6, abs_tol=1e-6)


def test_bcq_target_by_hand_and_bad_shapes():
    # state 0: samples (Q1, Q2) = (1, 3) and (2, 2): soft values 0.75·1 + 0.25·3 = 1.5 and 2 → max 2
    y = bcq_target([1.0, 5.0], [False, True], [[1.0, 2.0], [9.0, 9.0]], [[3.0, 2.0], [9.0, 9.0]], 0.75, 0.5)
    assert torch.allclose(y, torch.tensor([1.0 + 0.5 * 2.0, 5.0]))
    with pytest.raises(ValueError, match=r"\[B, n\]"):
        bcq_target(torch.zeros(3), torch.zeros(3), torch.zeros(3), torch.zeros(3), 0.75, 0.99)
    with pytest.raises(ValueError, match=r"\[B, n\]"):
        bcq_target(torch.zeros(3), torch.zeros(3), torch.zeros(2, 4), torch.zeros(2, 4), 0.75, 0.99)
    with pytest.raises(ValueError, match="lam"):
        bcq_target(torch.zeros(2), torch.zeros(2), torch.zeros(2, 4), torch.zeros(2, 4), 1.5, 0.99)


def test_vae_loss_is_reconstruction_plus_half_the_closed_form_kl():
    torch.manual_seed(2)
    recon, actions = torch.rand(8, 2) * 2 - 1, torch.rand(8, 2) * 2 - 1
    mean, log_std = torch.randn(8, 4), torch.randn(8, 4) * 0.5
    kl = kl_divergence(Normal(mean, log_std.exp()), Normal(torch.zeros(8, 4), torch.ones(8, 4))).mean()
    mse = ((recon - actions) ** 2).mean()
    assert math.isclose(float(vae_loss(recon, actions, mean, log_std)), float(mse + 0.5 * kl), rel_tol=1e-5)
    assert math.isclose(float(vae_loss(recon, actions, mean, log_std, kl_weight=2.0)), float(mse + 2 * kl),
                        rel_tol=1e-5)
    # by hand: μ = 1, σ = 1 → KL = ½(1 + 1 − 1 − 0) = ½ per dimension; a perfect reconstruction
    one = torch.ones(1, 1)
    assert math.isclose(float(vae_loss(one, one, one, torch.zeros(1, 1))), 0.5 * 0.5)
    assert float(vae_loss(one, one, torch.zeros(1, 1), torch.zeros(1, 1))) == 0.0  # the prior itself
    mean.requires_grad_(True)
    vae_loss(recon, actions, mean, log_std).backward()
    assert torch.allclose(mean.grad, 0.5 * mean.detach() / mean.numel())


def test_prior_samples_are_clipped_to_half():
    torch.manual_seed(3)
    vae = ConditionalVAE(2, 1, 2, [8])
    obs = torch.randn(1000, 2)
    gen = torch.Generator().manual_seed(4)
    out = vae.decode(obs, generator=gen)
    z = torch.randn((1000, 2), generator=torch.Generator().manual_seed(4)).clamp(-0.5, 0.5)
    assert torch.allclose(out, vae.decode(obs, z))
    assert out.shape == (1000, 1) and torch.all(out.abs() < 1)


def test_config_defaults_are_the_papers_and_validate():
    c = BCQConfig()
    assert (c.n_action_samples, c.target_lambda, c.phi, c.tau, c.gamma, c.kl_weight) == (
        10, 0.75, 0.05, 0.005, 0.99, 0.5)
    assert c.latent_dim is None and c.batch_size == 100 and c.hidden == (400, 300) and c.vae_hidden == (750, 750)
    with pytest.raises(Exception, match="target_lambda must be in"):
        BCQConfig(target_lambda=1.5)
    with pytest.raises(Exception, match="vae_hidden"):
        BCQConfig(vae_hidden=())


# --- the generative model and the agent on tiny tasks ----------------------------------------

BANDIT_CENTRE = np.array([0.0, 5.0], np.float32)  # normalised (0, 0); Bandit2D's best is normalised (0.5, 0.5)


def _behaviour(s):
    """A state-dependent behaviour action in normalised units."""
    return np.stack([0.8 * np.tanh(2 * (s[:, 0] - s[:, 1])), 0.5 * s[:, 0] * s[:, 1]], 1)


def test_vae_reconstructs_the_behaviour_action():
    set_torch_threads()  # one thread, as train() sets it: more threads on a busy CI core crawl
    seed_everything(0)
    space = Bandit2D.action_space
    scaler = ActionScaler(space, "test")
    rng = np.random.default_rng(0)
    s = rng.uniform(-1, 1, (500, 2)).astype(np.float32)
    data = Dataset(s, scaler.to_env(_behaviour(s)), np.zeros(500), s, np.ones(500, bool), np.zeros(500, bool))
    agent = BCQAgent(Bandit2D.observation_space, space, BCQConfig(hidden=(32, 32), vae_hidden=(64, 64),
                                                                  batch_size=64, vae_lr=3e-3), 1, 0)
    agent.load_dataset(data)
    for _ in range(300):
        agent.gradient_step()
    test = rng.uniform(-1, 1, (300, 2)).astype(np.float32)
    with torch.no_grad():
        decoded = agent.vae.decode(torch.from_numpy(test), generator=torch.Generator().manual_seed(0)).numpy()
    error = np.abs(decoded - _behaviour(test)).mean()
    spread = np.abs(_behaviour(test) - _behaviour(test).mean(0)).mean()  # ≈ 0.36: what ignoring s costs
    assert error < 0.06, (error, spread)


@pytest.fixture(scope="module")
def bandit_dataset(tmp_path_factory):
    """1,000 one-step transitions of a narrow behaviour: the box's centre, normalised (0, 0),
    plus N(0, 0.1²) noise; mean reward −0.52, far from the best action (0.5, 0.5)."""
    path = tmp_path_factory.mktemp("bandit") / "bandit.npz"
    data = collect_dataset(lambda obs: BANDIT_CENTRE, gym.wrappers.TimeLimit(Bandit2D(), 1), 1000, noise=0.1, seed=0)
    save_dataset(data, path)
    return path, data


OFFLINE_SMALL = {"hidden": (32, 32), "batch_size": 64, "eval_every": 400, "log_every": 200, "checkpoint_every": 400,
                 "eval_episodes": 5, "actor_lr": 1e-2, "critic_lr": 1e-2}


def _chosen(agent, n=50):
    obs = np.random.default_rng(1).uniform(-1, 1, (n, 2)).astype(np.float32)
    actions = np.stack([agent.greedy(o) for o in obs])
    true = -np.sum(((actions - Bandit2D.best_action) / np.array([2.0, 5.0])) ** 2, 1)  # the bandit's reward
    normalised = (actions - BANDIT_CENTRE) / np.array([2.0, 5.0])
    return normalised, true, agent.q_estimate(obs)


def test_bcq_stays_near_the_data_where_offline_ddpg_overestimates(bandit_dataset, tmp_path):
    """Offline DDPG's actor climbs the critic's extrapolation out of the data to the box's corner,
    where its estimate exceeds the true reward; BCQ moves at most Φ from behaviour-like actions,
    improves on the behaviour's mean return (−0.52) to nearly the best within Φ of its mode
    (−2·0.45² ≈ −0.405), and its estimate matches the truth."""
    path, data = bandit_dataset
    env = gym.wrappers.TimeLimit(Bandit2D(), 1)
    behaviour_return = float(data.rewards.mean())
    rlcourse.train("bcq", env, 400, seed=0, out=tmp_path / "bcq", dataset=path, progress=False,
                   overrides={**OFFLINE_SMALL, "vae_hidden": (32, 32), "vae_lr": 1e-2})
    actions, true, q = _chosen(load_agent(tmp_path / "bcq", env=env))
    assert np.linalg.norm(actions, axis=1).max() < 0.2  # data: N(0, 0.1²) per dimension
    assert true.mean() > behaviour_return + 0.08 and true.mean() > -0.405 - 0.03, true.mean()
    assert abs(np.mean(q - true)) < 0.05
    rlcourse.train("ddpg", env, 400, seed=0, out=tmp_path / "ddpg", dataset=path, progress=False,
                   overrides=OFFLINE_SMALL)
    actions, true, q = _chosen(load_agent(tmp_path / "ddpg", env=env))
    assert np.linalg.norm(actions, axis=1).mean() > 0.5  # far outside the data
    assert np.mean(q - true) > 0.2, np.mean(q - true)  # its Q at its own action exceeds the true reward


@pytest.fixture(scope="module")
def pendulum_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("pendulum") / "random.npz"
    collect_dataset("random", "Pendulum-v1", 500, seed=0, out=path)
    return path


# γ = 0.9 keeps the Monte-Carlo rollouts of values.csv short (51 steps; rlcourse.common.values)
TINY_PENDULUM = {"hidden": (16, 16), "batch_size": 32, "eval_every": 100, "log_every": 50, "checkpoint_every": 100,
                 "eval_episodes": 1, "value_every": 100, "value_states": 2, "gamma": 0.9}
TINY_BCQ = {**TINY_PENDULUM, "vae_hidden": (16, 16)}


@pytest.mark.parametrize("algo", ["bcq", "ddpg"])
def test_offline_same_seed_gives_identical_logs_and_no_env_steps_train(algo, pendulum_dataset, tmp_path,
                                                                        monkeypatch):
    from rlcourse.common.continuous import ActorCriticAgent

    def no_learning_from_the_env(self, *args):
        raise AssertionError("an offline agent observed an env transition")

    monkeypatch.setattr(ActorCriticAgent, "observe", no_learning_from_the_env)
    over = TINY_BCQ if algo == "bcq" else TINY_PENDULUM
    for name in ("a", "b"):
        rlcourse.train(algo, "Pendulum-v1", 200, seed=3, out=tmp_path / name, overrides=over, dataset=pendulum_dataset,
                       progress=False)
    for file in ("metrics.csv", "eval.csv", "values.csv"):
        assert metric_rows(tmp_path / "a", file) == metric_rows(tmp_path / "b", file)
    rows = metric_rows(tmp_path / "a")
    assert [r[0] for r in rows[1:]] == ["50", "100", "150", "200"]  # one row per log_every updates
    assert rows[0][:3] == ["step", "episode_return", "episode_length"] and rows[1][2] == "200"
    assert [r[0] for r in metric_rows(tmp_path / "a", "eval.csv")[1:]] == ["100", "200"]
    run = rlcourse.Run.load(tmp_path / "a")
    assert run.config["dataset"]["transitions"] == 500 and run.config["summary"]["updates"] == 200
    assert run.config["dataset"]["behaviour"]["policy"] == "random"
    assert np.all(np.isfinite(run.metrics["q_mean"])) and np.all(run.metrics["updates"] == [50, 100, 150, 200])
    rlcourse.train(algo, "Pendulum-v1", 200, seed=4, out=tmp_path / "c", overrides=over, dataset=pendulum_dataset,
                   progress=False)
    assert metric_rows(tmp_path / "a") != metric_rows(tmp_path / "c")


def test_offline_resume_after_ctrl_c_matches_an_uninterrupted_run(pendulum_dataset, tmp_path, monkeypatch):
    rlcourse.train("bcq", "Pendulum-v1", 200, seed=1, out=tmp_path / "full", overrides=TINY_BCQ,
                   dataset=pendulum_dataset, progress=False)
    original = BCQAgent.gradient_step

    def interrupt_once(self):
        original(self)
        if self.updates == 130:  # between checkpoints and metrics rows
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(BCQAgent, "gradient_step", interrupt_once)
    with pytest.raises(KeyboardInterrupt, match="resume"):
        rlcourse.train("bcq", "Pendulum-v1", 200, seed=1, out=tmp_path / "cut", overrides=TINY_BCQ,
                       dataset=pendulum_dataset, progress=False)
    monkeypatch.setattr(BCQAgent, "gradient_step", original)
    run = rlcourse.train("bcq", "Pendulum-v1", 200, seed=1, out=tmp_path / "cut", overrides=TINY_BCQ,
                         dataset=pendulum_dataset, resume=True, progress=False)
    for file in ("metrics.csv", "eval.csv", "values.csv"):
        assert metric_rows(tmp_path / "cut", file) == metric_rows(tmp_path / "full", file)
    assert run.config["finished"] is True
    other = tmp_path / "other.npz"
    collect_dataset("random", "Pendulum-v1", 100, seed=9, out=other)
    with pytest.raises(TrainError, match="cannot resume .* dataset"):
        rlcourse.train("bcq", "Pendulum-v1", 300, seed=1, out=tmp_path / "cut", overrides=TINY_BCQ, dataset=other,
                       resume=True, progress=False)


def test_a_trained_bcq_agent_loads_from_its_run_and_acts(pendulum_dataset, tmp_path):
    rlcourse.train("bcq", "Pendulum-v1", 50, seed=0, out=tmp_path / "run", overrides=TINY_BCQ,
                   dataset=pendulum_dataset, progress=False)
    agent = load_agent(tmp_path / "run")
    assert isinstance(agent, BCQAgent)
    action = agent.greedy(np.zeros(3, np.float32))
    assert action.shape == (1,) and -2.0 <= action[0] <= 2.0
    assert agent.q_estimate(np.zeros((4, 3), np.float32)).shape == (4,)
    data = collect_dataset(tmp_path / "run", "Pendulum-v1", 20, seed=0)  # a BCQ policy as behaviour
    assert data.metadata["behaviour"]["algo"] == "bcq"


def test_students_functions_plug_into_bcq(pendulum_dataset, tmp_path):
    from rlcourse import bcq

    calls = {}

    counted = counting(calls)

    config = BCQConfig(**{**TINY_BCQ, "value_every": 0, "eval_every": 1000})
    plain = bcq.train("Pendulum-v1", 30, seed=0, out=tmp_path / "a", config=config, dataset=pendulum_dataset,
                      progress=False)
    plugged = bcq.train("Pendulum-v1", 30, seed=0, out=tmp_path / "b", config=config, dataset=pendulum_dataset,
                        progress=False, target_fn=counted(bcq.bcq_target), perturb_fn=counted(bcq.perturb_actions),
                        vae_loss_fn=counted(bcq.vae_loss))
    assert calls["bcq_target"] == 30 and calls["vae_loss"] == 30
    assert calls["perturb_actions"] >= 60  # target and actor update, plus acting
    assert np.array_equal(plain.metrics["critic_loss"], plugged.metrics["critic_loss"])


# --- bad input ----------------------------------------------------------------------------


def test_offline_bad_input_is_one_clear_error(pendulum_dataset, tmp_path):
    with pytest.raises(TrainError, match="bcq learns from a fixed dataset only"):
        rlcourse.train("bcq", "Pendulum-v1", 10, out=tmp_path / "a", progress=False)
    with pytest.raises(TrainError, match="sac does not learn from a dataset"):
        rlcourse.train("sac", "Pendulum-v1", 10, out=tmp_path / "b", dataset=pendulum_dataset, progress=False)
    with pytest.raises(TrainError, match="collected on 'Pendulum-v1', not 'MountainCarContinuous-v0'"):
        rlcourse.train("td3", "MountainCarContinuous-v0", 10, out=tmp_path / "c", dataset=pendulum_dataset,
                       progress=False)
    with pytest.raises(TrainError, match="no dataset file"):
        rlcourse.train("bcq", "Pendulum-v1", 10, out=tmp_path / "d", dataset=tmp_path / "none.npz", progress=False)
    wide = gym.make("Pendulum-v1")
    wide = gym.wrappers.RescaleAction(wide, np.array([-1.0], np.float32), np.array([1.0], np.float32))
    with pytest.raises(TrainError, match="action bounds"):
        rlcourse.train("bcq", wide, 10, out=tmp_path / "e", dataset=pendulum_dataset, progress=False)
    assert not any((tmp_path / name).exists() for name in "abcde")


@pytest.mark.parametrize(
    "args, message",
    [
        (["train", "bcq", "--env", "Pendulum-v1", "--steps", "10"], "bcq learns from a fixed dataset only"),
        (["train", "dqn", "--env", "CartPole-v1", "--steps", "10", "--dataset", "DATA"],
         "dqn does not learn from a dataset"),
        (["train", "ddpg", "--env", "MountainCarContinuous-v0", "--steps", "10", "--dataset", "DATA"],
         "the dataset was collected on 'Pendulum-v1'"),
        (["train", "bcq", "--env", "Pendulum-v1", "--steps", "10", "--dataset", "missing.npz"], "no dataset file"),
    ],
)
def test_cli_offline_errors_are_one_line_and_exit_2(args, message, pendulum_dataset, tmp_path, capsys):
    args = [str(pendulum_dataset) if a == "DATA" else a for a in args]
    assert main([*args, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "Traceback" not in err and len(err.splitlines()) == 1, err


def test_cli_trains_td3_offline_and_says_updates(pendulum_dataset, tmp_path, capsys):
    out = tmp_path / "run"
    args = ["train", "td3", "--env", "Pendulum-v1", "--steps", "60", "--dataset", str(pendulum_dataset), "--out",
            str(out), "--no-progress", "--set", "hidden=16,16", "--set", "batch_size=16", "--set", "log_every=30",
            "--set", "eval_every=60", "--set", "eval_episodes=1"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "60 gradient updates from 500 transitions" in printed
    assert len((out / "metrics.csv").read_text().splitlines()) == 3
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    assert "gradient updates" in capsys.readouterr().out
