"""Shared deep-RL infrastructure: config validation, replay buffer, run directory."""

import json
from dataclasses import dataclass

import numpy as np
import pytest

from rlcourse.common.config import Config, ConfigError, hp, positive, positive_int
from rlcourse.common.evaluation import discounted_returns_to_go
from rlcourse.common.networks import EnsembleMLP, mlp, soft_update
from rlcourse.common.replay import ReplayBuffer
from rlcourse.common.runs import RunDir, RunDirError, load_run
from rlcourse.dqn import DQNConfig


@dataclass
class ToyConfig(Config):
    lr: float = hp(0.1, "step size", positive)
    batch: int = hp(4, "batch", positive_int)
    flag: bool = hp(False, "a switch")
    hidden: tuple = hp((8, 8), "widths")


def test_config_validates_at_construction():
    with pytest.raises(ConfigError, match=r"lr must be > 0, got -1.0"):
        ToyConfig(lr=-1.0)
    with pytest.raises(ConfigError, match="batch must be an integer >= 1"):
        ToyConfig(batch=0)
    with pytest.raises(ConfigError, match="lr must be a number"):
        ToyConfig(lr="fast")


def test_config_overrides_parse_types_and_reject_unknown_keys():
    cfg = ToyConfig().with_overrides(["lr=3e-4", "batch=32", "flag=true", "hidden=64,64"])
    assert (cfg.lr, cfg.batch, cfg.flag, cfg.hidden) == (3e-4, 32, True, (64, 64))
    with pytest.raises(ConfigError, match="unknown hyperparameter 'lrr'.*known: lr, batch"):
        ToyConfig().with_overrides(["lrr=1"])
    with pytest.raises(ConfigError, match="batch: expected an integer"):
        ToyConfig().with_overrides(["batch=2.5"])
    with pytest.raises(ConfigError, match="key=value"):
        ToyConfig().with_overrides(["lr"])
    assert ToyConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_dqn_config_cross_field_checks():
    with pytest.raises(ConfigError, match="batch_size .* must not exceed buffer_size"):
        DQNConfig(batch_size=128, buffer_size=64)
    with pytest.raises(ConfigError, match="learning_rate must be > 0"):
        DQNConfig().with_overrides(["learning_rate=-0.001"])
    with pytest.raises(ConfigError, match="gamma must be in"):
        DQNConfig(gamma=1.5)
    assert "learning_rate" in DQNConfig.help_text()


@pytest.mark.parametrize("algo", ["dqn", "reinforce", "a2c", "ppo", "ddpg", "td3", "sac", "impala", "bcq"])
def test_every_algorithms_layer_widths_are_checked_by_one_rule(algo):
    from rlcourse.run import make_config

    for bad in ((), (64, 0)):
        with pytest.raises(ConfigError, match=r"hidden must be a non-empty list of positive widths, got \("):
            make_config(algo, {"hidden": bad})
    assert make_config(algo, {"hidden": (16, 8)}).hidden == (16, 8)


def test_replay_buffer_ring_flags_and_seeded_sampling():
    buf = ReplayBuffer(3, (2,), seed=0)
    for i in range(5):
        buf.add([i, i], i, float(i), [i + 1, i + 1], terminated=(i == 3), truncated=(i == 4))
    assert len(buf) == 3
    # The oldest two were overwritten: slots hold transitions 3, 4, 2.
    assert sorted(buf.actions.tolist()) == [2, 3, 4]
    by_action = {int(a): (bool(t), bool(u)) for a, t, u in zip(buf.actions, buf.terminated, buf.truncated, strict=True)}
    assert by_action == {2: (False, False), 3: (True, False), 4: (False, True)}
    a = ReplayBuffer(10, (1,), seed=5)
    b = ReplayBuffer(10, (1,), seed=5)
    for buffer in (a, b):
        for i in range(10):
            buffer.add([i], i, 0.0, [i], False, False)
    np.testing.assert_array_equal(a.sample(32).actions, b.sample(32).actions)
    counts = np.bincount(a.sample(20_000).actions, minlength=10) / 20_000
    np.testing.assert_allclose(counts, 0.1, atol=0.01)


def test_replay_buffer_state_round_trip():
    a = ReplayBuffer(8, (1,), seed=1)
    for i in range(11):
        a.add([i], i, float(i), [i], False, i % 2 == 0)
    b = ReplayBuffer(8, (1,), seed=99)
    b.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(a.sample(16).actions, b.sample(16).actions)
    assert (a.position, a.size) == (b.position, b.size) == (3, 8)
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(4, (1,)).sample(1)


def test_replay_buffer_sample_draws_its_rows_with_its_generator():
    buf = ReplayBuffer(64, (2, 3), action_shape=(2,), action_dtype=np.float32, seed=7)
    rng = np.random.default_rng(0)
    for _ in range(40):
        buf.add(rng.standard_normal((2, 3)), rng.standard_normal(2), rng.standard_normal(), rng.standard_normal((2, 3)),
                rng.random() < 0.2, rng.random() < 0.2)
    idx = np.random.default_rng(7).integers(0, 40, size=50)  # the buffer's generator, replayed
    batch = buf.sample(50)
    for name in ("obs", "actions", "rewards", "next_obs", "terminated", "truncated"):
        want = getattr(buf, name)[idx]
        got = getattr(batch, name)
        assert got.dtype == want.dtype and got.shape == want.shape, name
        np.testing.assert_array_equal(got, want, err_msg=name)


def test_discounted_returns_to_go_by_hand():
    np.testing.assert_allclose(discounted_returns_to_go([1.0, 0.0, 2.0], 0.5), [1 + 0 + 0.5, 0 + 1.0, 2.0])


def test_soft_update_polyak_and_copy():
    import torch

    online, target = mlp(2, 1, [3]), mlp(2, 1, [3])
    before = [p.clone() for p in target.parameters()]
    soft_update(target, online, 0.25)
    for t, b, o in zip(target.parameters(), before, online.parameters(), strict=True):
        torch.testing.assert_close(t, 0.25 * o + 0.75 * b)
    soft_update(target, online, 1.0)
    for t, o in zip(target.parameters(), online.parameters(), strict=True):
        torch.testing.assert_close(t, o)
    target = mlp(2, 1, [3])
    with pytest.raises(ValueError, match="target_net has 4 parameters, online_net 6"):
        soft_update(target, mlp(2, 1, [3, 3]), 0.5)


@pytest.mark.parametrize("activation", ["ReLU", "Tanh"])
def test_ensemble_members_are_independent_mlps(activation):
    """Member i of an EnsembleMLP computes what an nn.Linear network with member i's weights
    computes (weights [n, in, out] are nn.Linear's [out, in] transposed), for all members at
    once and for one alone, with gradients reaching member i's weights only."""
    import torch

    torch.manual_seed(3)
    act = getattr(torch.nn, activation)
    net = EnsembleMLP(3, 5, 2, [16, 8], activation=act)
    x = torch.randn(32, 5)
    out = net(x)
    assert out.shape == (3, 32, 2)
    for i in range(3):
        h = x
        for j, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
            h = torch.nn.functional.linear(h, w[i].t(), b[i, 0])
            if j < 2:
                h = act()(h)
        torch.testing.assert_close(out[i], h, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(net(x, member=i), h, rtol=1e-5, atol=1e-6)
    net(x, member=1).sum().backward()
    assert not net.weights[0].grad[0].any() and net.weights[0].grad[1].any() and not net.weights[0].grad[2].any()
    # Initialised as nn.Linear is: U(−1/√in, 1/√in) per layer.
    assert net.weights[0].abs().max() <= 1 / np.sqrt(5) and net.weights[1].abs().max() <= 1 / np.sqrt(16)
    with pytest.raises(ValueError, match="at least one member"):
        EnsembleMLP(0, 5, 1, [4])


def test_run_dir_refuses_to_overwrite_and_records_versions(tmp_path):
    run = RunDir(tmp_path / "r", {"algo": "x", "env_id": "E", "seed": 1, "hyperparameters": {"a": 1}}, ["loss"])
    run.metrics.write({"step": 10, "episode_return": 1.5, "episode_length": 10, "wall_time": 0.1, "loss": 0.2})
    run.finish({"steps": 10})
    data = load_run(tmp_path / "r")
    assert data["metrics"][0]["episode_return"] == "1.5"
    assert {"python", "rlcourse", "torch", "gymnasium", "mujoco", "numpy"} <= set(data["config"]["versions"])
    assert data["config"]["finished"] is True
    with pytest.raises(RunDirError, match="already holds a run"):
        RunDir(tmp_path / "r", {"algo": "x"}, [])
    with pytest.raises(RunDirError, match="seed differ"):
        RunDir(tmp_path / "r", {"algo": "x", "env_id": "E", "seed": 2, "hyperparameters": {"a": 1}}, [],
               resume=True)
    with pytest.raises(RunDirError, match="not a run directory"):
        load_run(tmp_path)
