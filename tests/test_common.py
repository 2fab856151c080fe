"""Shared deep-RL infrastructure: config validation, replay buffer, run directory."""

import json
from dataclasses import dataclass

import numpy as np
import pytest

from rlcourse.common.config import Config, ConfigError, hp, positive, positive_int
from rlcourse.common.evaluation import discounted_returns_to_go
from rlcourse.common.networks import (
    EnsembleBackprop,
    EnsembleMLP,
    FlatParameters,
    MLPBackprop,
    NumpyMLP,
    mlp,
    soft_update,
)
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


def test_numpy_mlp_is_the_network_to_the_bit_and_leaves_its_input_alone():
    import torch

    torch.manual_seed(3)
    net = torch.nn.Sequential(*mlp(5, 2, [16, 8]), torch.nn.Tanh())
    x = np.random.default_rng(1).standard_normal((4, 5)).astype(np.float32)
    x_before = x.copy()
    mirror = NumpyMLP(net)
    got = mirror(x)
    # Out of place, layer by layer: h = act(h Wᵀ + b).
    (w1, b1), (w2, b2), (w3, b3) = [(m.weight.detach().numpy(), m.bias.detach().numpy())
                                    for m in net if isinstance(m, torch.nn.Linear)]
    h = np.maximum(x @ w1.T + b1, 0.0)
    h = np.maximum(h @ w2.T + b2, 0.0)
    np.testing.assert_array_equal(got, np.tanh(h @ w3.T + b3))
    np.testing.assert_array_equal(x, x_before)
    assert mirror(x) is not got  # each call its own array: in-place work never reaches a caller's result
    np.testing.assert_allclose(got, net(torch.from_numpy(x)).detach().numpy(), rtol=1e-5, atol=1e-6)
    # An activation before any Linear layer must not overwrite the input either.
    leading = torch.nn.Sequential(torch.nn.Tanh(), torch.nn.Linear(5, 2))
    want = leading(torch.from_numpy(x)).detach().numpy()
    np.testing.assert_allclose(NumpyMLP(leading)(x), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(x, x_before)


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
    # The same on parameter lists (what DQN passes), and mismatched networks are an error.
    target = mlp(2, 1, [3])
    before = [p.clone() for p in target.parameters()]
    soft_update(list(target.parameters()), list(online.parameters()), 0.5)
    for t, b, o in zip(target.parameters(), before, online.parameters(), strict=True):
        torch.testing.assert_close(t, 0.5 * o + 0.5 * b)
    with pytest.raises(ValueError, match="target_net has 4 parameters, online_net 6"):
        soft_update(target, mlp(2, 1, [3, 3]), 0.5)


def _loss(net, x, y):
    import torch.nn.functional as F

    return F.mse_loss(net(x), y)


def test_flat_parameters_keep_the_network_and_gather_its_gradients():
    import copy

    import torch

    torch.manual_seed(0)
    plain = mlp(3, 2, [5, 4])
    net = copy.deepcopy(plain)
    flat = FlatParameters(net)
    # Same names, shapes and values; every parameter is a view into the one flat tensor.
    assert list(net.state_dict()) == list(plain.state_dict())
    for p, q in zip(net.parameters(), plain.parameters(), strict=True):
        assert torch.equal(p, q) and p.untyped_storage().data_ptr() == flat.data.untyped_storage().data_ptr()
    assert flat.data.numel() == sum(p.numel() for p in plain.parameters()) == 3 * 5 + 5 + 5 * 4 + 4 + 4 * 2 + 2
    x, y = torch.randn(7, 3), torch.randn(7, 2)
    _loss(plain, x, y).backward()
    for _ in range(2):  # zero_grad really zeroes: the second backward gives the same gradient
        flat.zero_grad()
        _loss(net, x, y).backward()
        torch.testing.assert_close(flat.data.grad, torch.cat([p.grad.flatten() for p in plain.parameters()]))
    # Clipping: torch's clip_grad_norm_ to the bit, below and above the limit, at many scales.
    for max_norm in (1e-3, 1e3, *np.geomspace(1e-2, 1e2, 40)):
        flat.zero_grad()
        _loss(net, x, y).backward()
        reference = [torch.nn.Parameter(p.detach().clone()) for p in plain.parameters()]
        for r, p in zip(reference, plain.parameters(), strict=True):
            r.grad = p.grad.clone()
        want_norm = torch.nn.utils.clip_grad_norm_(reference, float(max_norm))
        assert flat.clip_grad_norm_(float(max_norm)) == float(want_norm)
        assert torch.equal(flat.data.grad, torch.cat([r.grad.flatten() for r in reference])), max_norm
    assert want_norm > 1e-2 and want_norm < 1e2  # the scales above do cover clipping and not clipping
    # In-place changes of the flat tensor are the network's; load_state_dict writes into it.
    mirror = NumpyMLP(net)
    with torch.no_grad():
        flat.data.mul_(0.5)
    torch.testing.assert_close(net[0].weight, 0.5 * plain[0].weight)
    np.testing.assert_allclose(mirror(x.numpy()), net(x).detach().numpy(), rtol=1e-5, atol=1e-6)
    net.load_state_dict(plain.state_dict())
    torch.testing.assert_close(flat.data, torch.cat([p.detach().flatten() for p in plain.parameters()]))
    # A gradient-free copy (a target network) has no gradient buffer.
    target = FlatParameters(copy.deepcopy(plain).requires_grad_(False), requires_grad=False)
    assert target.data.grad is None and not target.data.requires_grad


@pytest.mark.parametrize("activation", ["ReLU", "Tanh"])
def test_mlp_backprop_gives_autograds_gradients(activation):
    import copy

    import torch

    torch.manual_seed(2)
    plain = mlp(5, 3, [16, 8], activation=getattr(torch.nn, activation))
    net = copy.deepcopy(plain)
    flat = FlatParameters(net)
    backprop = MLPBackprop(net)
    x = torch.randn(32, 5)
    grad_output = torch.randn(32, 3)
    out = plain(x)
    out.backward(grad_output)  # autograd: ∂(Σ out · grad_output)/∂θ
    flat.data.grad.fill_(123.0)  # backward overwrites, it does not accumulate
    outputs = backprop.forward(x)
    torch.testing.assert_close(outputs[-1], out.detach(), rtol=0, atol=1e-6)
    assert [o.shape[1] for o in outputs] == [5, 16, 8, 3]
    backprop.backward(outputs, grad_output)
    for (name, p), q in zip(net.named_parameters(), plain.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-5, atol=1e-6, msg=name)
    # A second call on other data gives that data's gradient, not a sum.
    plain.zero_grad()
    plain(2 * x).backward(grad_output)
    backprop.backward(backprop.forward(2 * x), grad_output)
    torch.testing.assert_close(flat.data.grad, torch.cat([q.grad.flatten() for q in plain.parameters()]),
                               rtol=1e-5, atol=1e-6)


def test_mlp_backprop_refuses_what_it_cannot_differentiate():
    import torch

    with pytest.raises(ValueError, match="Linear layers with ReLU or Tanh"):
        MLPBackprop(torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ELU(), torch.nn.Linear(4, 1)))
    with pytest.raises(ValueError, match="Linear layers with ReLU or Tanh"):
        MLPBackprop(torch.nn.Linear(3, 4))
    with pytest.raises(ValueError, match="allocate them first"):
        MLPBackprop(mlp(3, 1, [4]))


@pytest.mark.parametrize("activation", ["ReLU", "Tanh"])
def test_ensemble_backprop_gives_autograds_gradients_to_the_bit(activation):
    import copy

    import torch

    torch.manual_seed(3)
    plain = EnsembleMLP(2, 5, 1, [16, 8], activation=getattr(torch.nn, activation))
    net = copy.deepcopy(plain)
    flat = FlatParameters(net)  # built after the EnsembleBackprop below would be too: it sees the Parameters
    backprop = EnsembleBackprop(net)
    x = torch.randn(32, 5)
    grad_output = torch.randn(2, 32, 1)
    out = plain(x)
    out.backward(grad_output)  # autograd: ∂(Σ out · grad_output)/∂θ for both members
    flat.data.grad.fill_(123.0)  # backward overwrites, it does not accumulate
    outputs = backprop.forward(x)
    assert torch.equal(outputs[-1], out.detach())
    assert [tuple(o.shape) for o in outputs] == [(32, 5), (2, 32, 16), (2, 32, 8), (2, 32, 1)]
    backprop.backward(outputs, grad_output)
    for (name, p), q in zip(net.named_parameters(), plain.parameters(), strict=True):
        assert torch.equal(p.grad, q.grad), name
    # ∂L/∂x through every member (their shared input) and through member 1 alone.
    for member, grad in ((None, grad_output), (1, grad_output[1])):
        x_leaf = x.clone().requires_grad_(True)
        plain(x_leaf, member=member).backward(grad)
        member_outputs = backprop.forward(x, member=member)
        assert torch.equal(member_outputs[-1], plain(x, member=member).detach())
        assert torch.equal(backprop.input_grad(member_outputs, grad, member=member), x_leaf.grad), member


def test_ensemble_backprop_as_one_autograd_node_passes_gradients_to_its_input_only():
    import copy

    import torch

    torch.manual_seed(4)
    actor, critic = mlp(3, 2, [8]), EnsembleMLP(2, 5, 1, [16, 16])
    critic_copy = copy.deepcopy(critic)
    FlatParameters(critic_copy)
    backprop = EnsembleBackprop(critic_copy)
    obs = torch.randn(20, 3)
    for member in (None, 0):
        # An actor's loss through the critics: −mean min_i Q_i(s, μ(s)), or −mean Q₁(s, μ(s)).
        losses = []
        for fn in (critic, backprop.differentiable):
            actor.zero_grad()
            q = fn(torch.cat([obs, torch.tanh(actor(obs))], 1), member=member)
            loss = -(q.min(0).values if member is None else q).mean()
            loss.backward(inputs=list(actor.parameters()))
            losses.append((loss.detach(), [p.grad.clone() for p in actor.parameters()]))
        assert torch.equal(losses[0][0], losses[1][0])
        assert all(torch.equal(a, b) for a, b in zip(losses[0][1], losses[1][1], strict=True)), member
    assert all(p.grad is None or not p.grad.any() for p in critic_copy.parameters())  # the critic got none


def test_ensemble_backprop_refuses_what_it_cannot_differentiate():
    import torch

    with pytest.raises(ValueError, match="EnsembleMLP with ReLU or Tanh"):
        EnsembleBackprop(mlp(3, 1, [4]))
    with pytest.raises(ValueError, match="EnsembleMLP with ReLU or Tanh"):
        EnsembleBackprop(EnsembleMLP(2, 3, 1, [4], activation=torch.nn.ELU))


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
