"""The visible checks of lesson 04 accept the reference and correct variants and reject
plausible mistakes with a message that names the cause; the hidden spec's cases, drawn for
two course secrets and run in-process through the harness's encoding, accept the references
and reject mistakes."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from _lesson_checks import _rejects, _stub

from autograder.hidden import run_cases
from autograder.spec import draw_cases, find_spec, load_spec
from rlcourse.checks import lesson04 as checks
from rlcourse.common.networks import soft_update
from rlcourse.common.replay import ReplayBuffer
from rlcourse.dqn import dqn_target, linear_schedule, td_loss

# --- sample_batch ---------------------------------------------------------------------------


def sample(storage, size, batch_size, rng):
    """The lesson's solution."""
    idx = rng.integers(0, size, size=batch_size)
    return {key: value[idx] for key, value in storage.items()}


def sample_choice(storage, size, batch_size, rng):
    """Correct, with rng.choice."""
    idx = rng.choice(size, size=batch_size, replace=True)
    return {key: np.take(value, idx, axis=0) for key, value in storage.items()}


def sample_capacity(storage, size, batch_size, rng):
    idx = rng.integers(0, len(storage["obs"]), size=batch_size)
    return {key: value[idx] for key, value in storage.items()}


def sample_per_field(storage, size, batch_size, rng):
    return {key: value[rng.integers(0, size, size=batch_size)] for key, value in storage.items()}


def sample_global(storage, size, batch_size, rng):
    idx = np.random.randint(0, size, size=batch_size)  # noqa: NPY002 - the mistake under test
    return {key: value[idx] for key, value in storage.items()}


def sample_fixed_seed(storage, size, batch_size, rng):
    return sample(storage, size, batch_size, np.random.default_rng(0))


def sample_drops_truncated(storage, size, batch_size, rng):
    batch = sample(storage, size, batch_size, rng)
    del batch["truncated"]
    return batch


def sample_skewed(storage, size, batch_size, rng):
    # the older of two uniform draws: old transitions twice as likely as recent ones
    idx = np.minimum(rng.integers(0, size, size=batch_size), rng.integers(0, size, size=batch_size))
    return {key: value[idx] for key, value in storage.items()}


def sample_no_replacement(storage, size, batch_size, rng):
    idx = rng.choice(size, size=batch_size, replace=False)
    return {key: value[idx] for key, value in storage.items()}


@pytest.mark.parametrize("fn", [sample, sample_choice])
def test_sample_check_accepts_correct_implementations(fn, capsys):
    checks.check_sample_batch(fn)
    assert capsys.readouterr().out.startswith("✔ sample_batch")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["sample_batch is not implemented"]),
        (sample_capacity, ["holds no transition yet", "range(size)"]),
        (sample_per_field, ["same transitions", "ONE array of indices"]),
        (sample_global, ["seeded alike", "rng"]),
        (sample_fixed_seed, ["same batch for two different seeds"]),
        (sample_drops_truncated, ["keys", "truncated"]),
        (sample_skewed, ["uniformly"]),
        (sample_no_replacement, ["Cannot take a larger sample"]),
    ],
)
def test_sample_check_rejects_mistakes(fn, words):
    if fn is sample_no_replacement:  # numpy's own error, unchanged
        with pytest.raises(ValueError, match=words[0]):
            checks.check_sample_batch(fn)
        return
    _rejects(checks.check_sample_batch, fn, words)


def test_example_storage_rows_are_whole_transitions():
    storage = checks.example_storage(8, 5)
    assert storage["obs"][:5, 0].tolist() == [0, 1, 2, 3, 4] and np.all(storage["obs"][5:] == -1)
    assert storage["terminated"][:5].tolist() == [False, False, True, False, False]
    assert storage["truncated"][:5].tolist() == [False, False, False, True, False]


# --- dqn_target -------------------------------------------------------------------------------


def dqn_where(reward, terminated, next_q_target, gamma):
    """Correct, with torch.where and amax."""
    return torch.where(terminated.bool(), reward, reward + gamma * next_q_target.amax(dim=1))


def dqn_numpy(reward, terminated, next_q_target, gamma):
    """Correct, in float64 numpy."""
    return reward.double().numpy() + gamma * (1 - terminated.double().numpy()) * next_q_target.double().numpy().max(1)


def dqn_bootstraps_terminal(reward, terminated, next_q_target, gamma):
    return dqn_target(reward, torch.zeros_like(terminated), next_q_target, gamma)


def dqn_mean(reward, terminated, next_q_target, gamma):
    return reward + gamma * (1 - terminated) * next_q_target.mean(dim=1)


def dqn_min(reward, terminated, next_q_target, gamma):
    return reward + gamma * (1 - terminated) * next_q_target.min(dim=1).values


def dqn_no_gamma(reward, terminated, next_q_target, gamma):
    return dqn_target(reward, terminated, next_q_target, 1.0)


def dqn_truncation_terminates(reward, terminated, next_q_target, gamma):
    # "done = terminated or truncated": here the last transition stands for the truncated one
    done = terminated.clone()
    done[-1] = 1.0
    return dqn_target(reward, done, next_q_target, gamma)


def dqn_keeps_dim(reward, terminated, next_q_target, gamma):
    return reward[:, None] + gamma * (1 - terminated[:, None]) * next_q_target.max(dim=1, keepdim=True).values


def dqn_in_place(reward, terminated, next_q_target, gamma):
    reward += gamma * (1 - terminated) * next_q_target.max(dim=1).values
    return reward


@pytest.mark.parametrize("fn", [dqn_target, dqn_where, dqn_numpy])
def test_dqn_check_accepts_correct_implementations(fn, capsys):
    checks.check_dqn_target(fn)
    assert capsys.readouterr().out.startswith("✔ dqn_target")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["dqn_target is not implemented"]),
        (dqn_bootstraps_terminal, ["terminal", "(1 − terminated)"]),
        (dqn_mean, ["mean over actions"]),
        (dqn_min, ["min over actions"]),
        (dqn_no_gamma, ["leave out γ"]),
        (dqn_truncation_terminates, ["truncated", "must bootstrap"]),
        (dqn_keeps_dim, ["shape (4, 1)", "squeeze"]),
        (dqn_in_place, ["modified its input reward"]),
    ],
)
def test_dqn_check_rejects_mistakes(fn, words):
    _rejects(checks.check_dqn_target, fn, words)


def test_dqn_hand_computed_numbers_match_the_reference():
    ex = [torch.tensor(v) for v in checks.DQN_EXAMPLE.values()]
    assert dqn_target(*ex, 0.9).tolist() == pytest.approx([3.7, -0.9, -1.0, 10.0])


# --- td_loss ----------------------------------------------------------------------------------


def loss_by_hand(q_values, actions, targets, loss="huber"):
    """Correct, written out with torch.where."""
    delta = q_values[torch.arange(len(actions)), actions] - targets
    if loss == "mse":
        return (delta**2).mean()
    return torch.where(delta.abs() <= 1, 0.5 * delta**2, delta.abs() - 0.5).mean()


def loss_sum(q_values, actions, targets, loss="huber"):
    return td_loss(q_values, actions, targets, loss) * len(actions)


def loss_all_actions(q_values, actions, targets, loss="huber"):
    fn = F.smooth_l1_loss if loss == "huber" else F.mse_loss
    return fn(q_values, targets[:, None].expand_as(q_values))


def loss_max(q_values, actions, targets, loss="huber"):
    fn = F.smooth_l1_loss if loss == "huber" else F.mse_loss
    return fn(q_values.max(dim=1).values, targets)


def loss_always_mse(q_values, actions, targets, loss="huber"):
    return td_loss(q_values, actions, targets, "mse")


def loss_half_mse(q_values, actions, targets, loss="huber"):
    return td_loss(q_values, actions, targets, loss) / (2 if loss == "mse" else 1)


def loss_item(q_values, actions, targets, loss="huber"):
    return td_loss(q_values, actions, targets, loss).item()


def loss_detached(q_values, actions, targets, loss="huber"):
    return torch.tensor(td_loss(q_values, actions, targets, loss).item())


def loss_per_sample(q_values, actions, targets, loss="huber"):
    q_taken = q_values.gather(1, actions.view(-1, 1)).squeeze(1)
    return F.smooth_l1_loss(q_taken, targets, reduction="none")


@pytest.mark.parametrize("fn", [td_loss, loss_by_hand])
def test_td_loss_check_accepts_correct_implementations(fn, capsys):
    checks.check_td_loss(fn)
    assert capsys.readouterr().out.startswith("✔ td_loss")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["td_loss is not implemented"]),
        (loss_sum, ["SUM over the batch"]),
        (loss_all_actions, ["every action's value", "gather"]),
        (loss_max, ["max_a Q(s, a)"]),
        (loss_always_mse, ["MSE loss, but loss='huber'"]),
        (loss_half_mse, ["half the squared error"]),
        (loss_item, ["returned float", "scalar torch tensor"]),
        (loss_detached, ["no gradient"]),
        (loss_per_sample, ["shape (3,)", ".mean()"]),
    ],
)
def test_td_loss_check_rejects_mistakes(fn, words):
    _rejects(checks.check_td_loss, fn, words)


def test_td_loss_hand_computed_numbers_match_the_reference():
    q = torch.tensor(checks.TD_EXAMPLE["q_values"], requires_grad=True)
    a, y = torch.tensor(checks.TD_EXAMPLE["actions"]), torch.tensor(checks.TD_EXAMPLE["targets"])
    assert float(td_loss(q, a, y, "huber").detach()) == pytest.approx(1.375)
    assert float(td_loss(q, a, y, "mse").detach()) == pytest.approx(13.25 / 3)


# --- soft_update ------------------------------------------------------------------------------


def soft_by_hand(target_net, online_net, tau):
    """Correct, with mul_/add_ under no_grad, through the state dicts' tensors."""
    with torch.no_grad():
        for t, o in zip(target_net.parameters(), online_net.parameters(), strict=True):
            t.mul_(1 - tau).add_(tau * o)


def soft_data(target_net, online_net, tau):
    """Correct, through .data (the pre-no_grad idiom)."""
    for t, o in zip(target_net.parameters(), online_net.parameters(), strict=True):
        t.data.copy_(tau * o.data + (1 - tau) * t.data)


def soft_swapped(target_net, online_net, tau):
    soft_update(target_net, online_net, 1 - tau)


def soft_rebinds(target_net, online_net, tau):
    target_net = copy.deepcopy(online_net)  # noqa: F841 - the mistake under test


def soft_new_parameters(target_net, online_net, tau):
    for (name, t), o in zip(list(target_net.params.named_parameters()), online_net.parameters(), strict=True):
        setattr(target_net.params, name, torch.nn.Parameter((tau * o + (1 - tau) * t).detach(), requires_grad=False))


def soft_moves_online(target_net, online_net, tau):
    with torch.no_grad():
        for t, o in zip(target_net.parameters(), online_net.parameters(), strict=True):
            t.lerp_(o, tau)
            o.copy_(t)


def soft_graph(target_net, online_net, tau):
    for t, o in zip(target_net.parameters(), online_net.parameters(), strict=True):
        t.copy_(tau * o + (1 - tau) * t)


@pytest.mark.parametrize("fn", [soft_update, soft_by_hand, soft_data])
def test_soft_update_check_accepts_correct_implementations(fn, capsys):
    checks.check_soft_update(fn)
    assert capsys.readouterr().out.startswith("✔ soft_update")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["soft_update is not implemented"]),
        (soft_swapped, ["swapped"]),
        (soft_rebinds, ["did not change", "in place"]),
        (soft_new_parameters, ["replaced the target network's parameters"]),
        (soft_moves_online, ["changed the online network"]),
        (soft_graph, ["autograd graph", "torch.no_grad()"]),
    ],
)
def test_soft_update_check_rejects_mistakes(fn, words):
    _rejects(checks.check_soft_update, fn, words)


# --- linear_schedule --------------------------------------------------------------------------


def schedule_unclipped(start, end, duration, step):
    return start + (end - start) * step / duration if duration else end


def schedule_floor(start, end, duration, step):
    return start + (end - start) * min(1, step // duration) if duration else end


def schedule_divides(start, end, duration, step):
    return start + (end - start) * min(1.0, step / duration)


@pytest.mark.parametrize("fn, words", [
    (_stub, ["linear_schedule is not implemented"]),
    (schedule_unclipped, ["stays at `end`"]),
    (schedule_floor, ["true division"]),
])
def test_schedule_check_rejects_mistakes(fn, words):
    _rejects(checks.check_linear_schedule, fn, words)


def test_schedule_check_accepts_the_reference_and_refuses_division_by_zero(capsys):
    checks.check_linear_schedule(linear_schedule)
    assert capsys.readouterr().out.startswith("✔ linear_schedule")
    with pytest.raises(ZeroDivisionError):
        checks.check_linear_schedule(schedule_divides)


# --- the hidden spec, in-process ---------------------------------------------------------------


def _namespace():
    return {"sample_batch": sample, "td_loss": td_loss, "soft_update": soft_update,
            "dqn_target": dqn_target, "linear_schedule": linear_schedule}


SECRETS = ["tests-a", "tests-b"]


def _failures(question, ns, secret):
    """The question's cases for ``secret``, run in-process as the sandbox runs them."""
    return run_cases(question, ns, draw_cases(question, secret, "04_dqn"))


QUESTIONS = {q.grade_id: q for q in load_spec(find_spec("04_dqn"))}


@pytest.mark.parametrize("secret", SECRETS)
@pytest.mark.parametrize("grade_id", sorted(QUESTIONS))
def test_spec_accepts_the_references(grade_id, secret):
    assert _failures(QUESTIONS[grade_id], _namespace(), secret) == []


@pytest.mark.parametrize("grade_id, name, wrong", [
    ("test_sample_batch", "sample_batch", sample_capacity),
    ("test_sample_batch", "sample_batch", sample_per_field),
    ("test_sample_batch", "sample_batch", sample_fixed_seed),
    ("test_sample_batch", "sample_batch", sample_skewed),
    ("test_sample_batch", "sample_batch", sample_drops_truncated),
    ("test_dqn_target", "dqn_target", dqn_mean),
    ("test_td_loss", "td_loss", loss_sum),
    ("test_td_loss", "td_loss", loss_detached),
    ("test_td_loss", "td_loss", loss_all_actions),
    ("test_td_loss", "td_loss", loss_item),
    ("test_td_loss", "td_loss", loss_per_sample),
    ("test_soft_update", "soft_update", soft_swapped),
    ("test_soft_update", "soft_update", soft_moves_online),
    ("test_soft_update", "soft_update", soft_rebinds),
    ("test_soft_update", "soft_update", soft_graph),
    ("test_linear_schedule", "linear_schedule", schedule_unclipped),
])
@pytest.mark.parametrize("secret", SECRETS)
def test_spec_rejects_mistakes(grade_id, name, wrong, secret):
    ns = _namespace()
    ns[name] = wrong
    assert _failures(QUESTIONS[grade_id], ns, secret) != []


def test_sample_reference_agrees_with_the_replay_buffer():
    # The spec's sampler and rlcourse's ReplayBuffer draw the same indices from one seed.
    buffer = ReplayBuffer(6, (2,), seed=5)
    storage = checks.example_storage(6, 4)
    for i in range(4):
        buffer.add(storage["obs"][i], storage["actions"][i], storage["rewards"][i], storage["next_obs"][i],
                   storage["terminated"][i], storage["truncated"][i])
    ours = sample(storage, 4, 32, np.random.default_rng(5))
    theirs = buffer.sample(32)
    assert np.array_equal(ours["obs"], theirs.obs) and np.array_equal(ours["terminated"], theirs.terminated)


def test_spec_accepts_a_float32_sampler():
    # The agent stores float32; a sampler that converts is still exact on the hidden inputs.
    def sample_float32(storage, size, batch_size, rng):
        idx = rng.integers(0, size, size=batch_size)
        return {k: (v.astype(np.float32) if v.dtype.kind == "f" else v)[idx] for k, v in storage.items()}

    ns = _namespace()
    ns["sample_batch"] = sample_float32
    for secret in SECRETS:
        assert _failures(QUESTIONS["test_sample_batch"], ns, secret) == []
