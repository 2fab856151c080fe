"""DQN and Double DQN: targets by hand, Q* on a tiny MDP, truncation, determinism, resume."""

import os
import signal

import gymnasium as gym
import numpy as np
import pytest
import torch
from _envs import Forever, TruncationAsTermination
from _runs import metric_rows

import rlcourse
from rlcourse.dqn import DQNAgent, double_dqn_target, dqn_target, td_loss
from rlcourse.run import TrainError, make_config
from rlcourse.tabular import bellman_backup, value_iteration


def test_dqn_target_by_hand():
    reward = torch.tensor([1.0, -1.0, 0.5])
    terminated = torch.tensor([0.0, 1.0, 0.0])
    next_q = torch.tensor([[1.0, 3.0], [5.0, 2.0], [-2.0, -4.0]])
    y = dqn_target(reward, terminated, next_q, 0.5)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.5 * 3.0, -1.0, 0.5 + 0.5 * -2.0]))
    # Bool flags work too and nothing carries a gradient.
    assert not dqn_target(reward, terminated.bool(), next_q.requires_grad_(), 0.5).requires_grad


def test_double_dqn_target_selects_online_evaluates_target():
    reward = torch.tensor([0.0, 1.0])
    terminated = torch.tensor([False, True])
    online = torch.tensor([[1.0, 2.0, 0.0], [9.0, 0.0, 0.0]])  # picks actions 1 and 0
    target = torch.tensor([[10.0, -1.0, 7.0], [3.0, 3.0, 3.0]])
    y = double_dqn_target(reward, terminated, online, target, 0.9)
    torch.testing.assert_close(y, torch.tensor([0.9 * -1.0, 1.0]))
    # Plain DQN on the same input takes the target network's own max: 10 instead of -1.
    torch.testing.assert_close(dqn_target(reward, terminated, target, 0.9), torch.tensor([9.0, 1.0]))


def test_target_shape_errors():
    with pytest.raises(ValueError, match=r"reward \[B\]"):
        dqn_target(torch.zeros(3), torch.zeros(3), torch.zeros(4, 2), 0.9)
    with pytest.raises(ValueError, match="must match"):
        double_dqn_target(torch.zeros(2), torch.zeros(2), torch.zeros(2, 3), torch.zeros(2, 2), 0.9)


def test_td_loss_huber_and_mse():
    q = torch.tensor([[0.0, 2.0], [1.0, 0.0]])
    actions = torch.tensor([1, 0])
    targets = torch.tensor([0.0, 1.5])  # errors 2.0 and -0.5
    assert td_loss(q, actions, targets, "mse").item() == pytest.approx((4.0 + 0.25) / 2)
    assert td_loss(q, actions, targets, "huber").item() == pytest.approx(((2.0 - 0.5) + 0.5 * 0.25) / 2)


class Chain(gym.Env):
    """Four cells in a row, one-hot observations; 'right' from cell 2 reaches the goal (+1)."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(0.0, 1.0, (4,), np.float32)
        self.action_space = gym.spaces.Discrete(2)

    def _obs(self):
        return np.eye(4, dtype=np.float32)[self.s]

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = int(self.np_random.integers(3))
        return self._obs(), {}

    def step(self, action):
        self.s = max(0, self.s - 1) if action == 0 else self.s + 1
        done = self.s == 3
        return self._obs(), float(done), done, False, {}

    @staticmethod
    def model():
        P = np.zeros((4, 2, 4))
        R = np.zeros((4, 2))
        for s in range(3):
            P[s, 0, max(0, s - 1)] = 1
            P[s, 1, s + 1] = 1
        R[2, 1] = 1.0
        P[3, :, 3] = 1
        return P, R


SMALL = {
    "hidden": (32,), "learning_rate": 3e-3, "buffer_size": 5000, "batch_size": 32, "learning_starts": 200,
    "train_freq": 1, "gradient_steps": 1, "target_update_interval": 100, "exploration_fraction": 0.3,
    "exploration_final_eps": 0.2, "gamma": 0.9, "tau": 1.0, "loss": "huber", "eval_every": 1000, "eval_episodes": 2,
    "checkpoint_every": 500,
}


@pytest.mark.parametrize("algo", ["dqn", "ddqn"])
def test_dqn_learns_q_star_on_a_tiny_mdp(algo, tmp_path):
    P, R = Chain.model()
    V, _ = value_iteration(P, R, 0.9)
    q_star = bellman_backup(P, R, 0.9, V)[:3]
    run = rlcourse.train(algo, gym.wrappers.TimeLimit(Chain(), 50), 4000, seed=0, out=tmp_path, overrides=SMALL,
                         progress=False)
    agent_q = torch.load(tmp_path / "checkpoint.pt", weights_only=False)["agent"]["q"]
    net = DQNAgent(Chain().observation_space, Chain().action_space, make_config(algo, SMALL), 1, 0).q
    net.load_state_dict(agent_q)
    with torch.no_grad():
        learned = net(torch.eye(4)[:3]).numpy()
    np.testing.assert_allclose(learned, q_star, atol=0.05)
    assert run.eval["eval_return"][-1] == 1.0


# MSE, not Huber: with Huber the 5% of cut-off targets have bounded influence and the
# fixed point moves from 1/(1 − 0.9·0.95) ≈ 6.9 to ≈ 9.5, too close to 10 to tell apart.
INFINITE_HORIZON = {**SMALL, "learning_rate": 1e-2, "target_update_interval": 20, "loss": "mse"}


def learned_value(env, tmp_path):
    rlcourse.train("dqn", env, 3000, seed=0, out=tmp_path, overrides=INFINITE_HORIZON,
                   progress=False)
    env = Forever()
    q = DQNAgent(env.observation_space, env.action_space, make_config("dqn", SMALL), 1, 0).q
    q.load_state_dict(torch.load(tmp_path / "checkpoint.pt", weights_only=False)["agent"]["q"])
    with torch.no_grad():
        return float(q(torch.zeros(1, 1))[0, 0])


def test_truncation_bootstraps_infinite_horizon_value(tmp_path):
    """stable-baselines3's test: V(s0) of reward 1 forever is 1/(1−γ) = 10 when truncation
    bootstraps; treating the 20-step limit as termination gives 1/(1 − γ·19/20) ≈ 6.9."""
    correct = learned_value(gym.wrappers.TimeLimit(Forever(), 20), tmp_path / "a")
    wrong = learned_value(TruncationAsTermination(gym.wrappers.TimeLimit(Forever(), 20)), tmp_path / "b")
    assert abs(correct - 10.0) < 0.5, correct
    assert wrong < 8.0, wrong


FAST_CARTPOLE = {**SMALL, "gamma": 0.99, "learning_starts": 100, "train_freq": 4, "eval_every": 500,
                 "checkpoint_every": 300}


def test_same_seed_gives_identical_metrics(tmp_path):
    for name in ("a", "b"):
        rlcourse.train("ddqn", "CartPole-v1", 1500, seed=3, out=tmp_path / name, overrides=FAST_CARTPOLE,
                       progress=False)
    assert metric_rows(tmp_path / "a") == metric_rows(tmp_path / "b")
    assert len(metric_rows(tmp_path / "a")) > 10
    rlcourse.train("ddqn", "CartPole-v1", 1500, seed=4, out=tmp_path / "c", overrides=FAST_CARTPOLE,
                   progress=False)
    assert metric_rows(tmp_path / "a") != metric_rows(tmp_path / "c")


def test_resume_after_ctrl_c_matches_an_uninterrupted_run(tmp_path, monkeypatch):
    rlcourse.train("dqn", "CartPole-v1", 1500, seed=1, out=tmp_path / "full", overrides=FAST_CARTPOLE,
                   progress=False)
    original = DQNAgent.update

    def interrupt_once(self, step):
        original(self, step)
        if step == 700:  # mid-episode, between checkpoints: a real SIGINT, as from Ctrl-C
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(DQNAgent, "update", interrupt_once)
    with pytest.raises(KeyboardInterrupt, match="resume"):
        rlcourse.train("dqn", "CartPole-v1", 1500, seed=1, out=tmp_path / "cut", overrides=FAST_CARTPOLE,
                       progress=False)
    monkeypatch.setattr(DQNAgent, "update", original)
    run = rlcourse.train("dqn", "CartPole-v1", 1500, seed=1, out=tmp_path / "cut", overrides=FAST_CARTPOLE,
                         resume=True, progress=False)
    assert metric_rows(tmp_path / "cut") == metric_rows(tmp_path / "full")
    assert run.config["finished"] is True


def test_wrong_spaces_and_unknown_names_are_clear_errors(tmp_path):
    with pytest.raises(TrainError, match="needs a Discrete action space.*ddpg, td3 or sac"):
        rlcourse.train("dqn", "Pendulum-v1", 10, out=tmp_path / "a", progress=False)
    with pytest.raises(TrainError, match="unknown environment"):
        rlcourse.train("dqn", "NoSuchEnv-v9", 10, out=tmp_path / "b", progress=False)
    with pytest.raises(TrainError, match="unknown algorithm 'dqnn'"):
        rlcourse.train("dqnn", "CartPole-v1", 10, out=tmp_path / "c", progress=False)
    with pytest.raises(TrainError, match="ddqn fixes double=True"):
        rlcourse.train("ddqn", "CartPole-v1", 10, out=tmp_path / "d", overrides=["double=false"], progress=False)


def test_resume_refuses_a_checkpoint_or_config_from_another_version_and_keeps_the_logs(tmp_path):
    import json

    from rlcourse.common.runs import RunDirError

    out = tmp_path / "run"
    rlcourse.train("dqn", "CartPole-v1", 1500, seed=0, out=out, overrides=FAST_CARTPOLE, progress=False)
    logs = {name: (out / name).read_bytes() for name in ("metrics.csv", "eval.csv", "config.json")}
    # A checkpoint whose optimizer state has another layout (as an older version wrote it).
    checkpoint = torch.load(out / "checkpoint.pt", weights_only=False)
    checkpoint["step"] = 600  # mid-run, so that a resume would cut the logs back
    checkpoint["agent"]["optimizer"]["param_groups"][0]["params"] = [0, 1, 2]
    torch.save(checkpoint, out / "checkpoint.pt")
    with pytest.raises(RunDirError, match="checkpoint does not fit this agent.*another rlcourse version"):
        rlcourse.train("dqn", "CartPole-v1", 3000, seed=0, out=out, overrides=FAST_CARTPOLE, resume=True,
                       progress=False)  # 3000: a longer run, which would rewrite total_steps
    assert {name: (out / name).read_bytes() for name in logs} == logs  # nothing cut back
    # A config.json without a hyperparameter this version has: the message names it.
    config = json.loads((out / "config.json").read_text())
    del config["hyperparameters"]["loss"]
    (out / "config.json").write_text(json.dumps(config))
    with pytest.raises(RunDirError, match=r"hyperparameters differ .*\(loss: saved '\(none\)', now 'huber'\)"):
        rlcourse.train("dqn", "CartPole-v1", 1500, seed=0, out=out, overrides=FAST_CARTPOLE, resume=True,
                       progress=False)
