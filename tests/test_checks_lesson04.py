"""Lesson 04 (DQN): the correct variants and typical mistakes below become the lesson's tests
(tests/_lesson_checks.py): visible checks and hidden cases under two course secrets, the source
notebook's answers and the released stubs. The worked examples of autograder/lessons/04_dqn.py
declare the other mistakes (the DQN target's, the TD loss's values, the schedule's floor division)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from _lesson_checks import Wrong, lesson_tests, questions, visible_check

from rlcourse.checks.lesson04 import FIELDS, random_storage
from rlcourse.common.networks import soft_update
from rlcourse.common.replay import ReplayBuffer
from rlcourse.dqn import dqn_target, linear_schedule, td_loss

LESSON = "04_dqn"

# --- the answers, right and wrong -------------------------------------------------------------------
# sample_batch(storage, size, batch_size, rng)


def sample(s, size, n, rng, idx=None):
    """The lesson's solution (or the rows ``idx``)."""
    idx = rng.integers(0, size, size=n) if idx is None else idx
    return {key: value[idx] for key, value in s.items()}


def sample_capacity(s, size, n, rng): return sample(s, len(s["obs"]), n, rng)
def sample_global(s, size, n, rng): return sample(s, size, n, np.random.default_rng())  # a fresh generator, not rng
def sample_fixed_seed(s, size, n, rng): return sample(s, size, n, np.random.default_rng(0))
def sample_per_field(s, size, n, rng): return {k: v[rng.integers(0, size, size=n)] for k, v in s.items()}
def sample_no_replacement(s, size, n, rng): return sample(s, size, n, rng, rng.choice(size, size=n, replace=False))


def sample_choice(s, size, n, rng):
    idx = rng.choice(size, size=n)
    return {key: np.take(value, idx, axis=0) for key, value in s.items()}


def sample_drops_truncated(s, size, n, rng):
    batch = sample(s, size, n, rng)
    return {key: batch[key] for key in FIELDS if key != "truncated"}


def sample_float32(s, size, n, rng):  # stored as float32, as the agent does: exact on the hidden inputs
    return sample({k: v.astype(np.float32) if v.dtype.kind == "f" else v for k, v in s.items()}, size, n, rng)


def sample_skewed(s, size, n, rng):  # the older of two uniform draws: old transitions twice as likely as recent ones
    return sample(s, size, n, rng, np.minimum(rng.integers(0, size, size=n), rng.integers(0, size, size=n)))


# dqn_target(reward, terminated, next_q_target, gamma); td_loss(q_values, actions, targets, loss)
def dqn_where(r, d, q, gamma): return torch.where(d.bool(), r, r + gamma * q.amax(dim=1))
def dqn_numpy(r, d, q, gamma): return r.double().numpy() + gamma * (1 - d.double().numpy()) * q.double().numpy().max(1)
def loss_item(q, a, y, loss="huber"): return td_loss(q, a, y, loss).item()
def loss_detached(q, a, y, loss="huber"): return torch.tensor(loss_item(q, a, y, loss))


def dqn_in_place(r, d, q, gamma):
    r += gamma * (1 - d) * q.max(dim=1).values
    return r


def loss_by_hand(q, a, y, loss="huber"):
    delta = q[torch.arange(len(a)), a] - y
    return (delta**2 if loss == "mse" else torch.where(delta.abs() <= 1, 0.5 * delta**2, delta.abs() - 0.5)).mean()


# soft_update(target_net, online_net, tau); linear_schedule(start, end, duration, step)
def soft_swapped(target, online, tau): soft_update(target, online, 1 - tau)
def soft_rebinds(target, online, tau): target = copy.deepcopy(online)  # noqa: F841 - the mistake under test


def each(name, update, no_grad=False):
    """An answer that calls ``update(p_target, p_online, tau)`` on each pair of parameters (in torch.no_grad())."""

    def answer(target, online, tau):
        with torch.no_grad() if no_grad else torch.enable_grad():
            for t, o in zip(target.parameters(), online.parameters(), strict=True):
                update(t, o, tau)

    answer.__name__ = name
    return answer


soft_by_hand = each("soft_by_hand", lambda t, o, tau: t.mul_(1 - tau).add_(tau * o), no_grad=True)
soft_data = each("soft_data", lambda t, o, tau: t.data.copy_(tau * o.data + (1 - tau) * t.data))  # pre-no_grad idiom
soft_moves_online = each("soft_moves_online", lambda t, o, tau: o.copy_(t.lerp_(o, tau)), no_grad=True)
soft_graph = each("soft_graph", lambda t, o, tau: t.copy_(tau * o + (1 - tau) * t))


def soft_new_parameters(target, online, tau):
    for (name, t), o in zip(list(target.params.named_parameters()), online.parameters(), strict=True):
        setattr(target.params, name, torch.nn.Parameter((tau * o + (1 - tau) * t).detach(), requires_grad=False))


def soft_new_parameters_keeping_grad(target, online, tau):  # new objects, requires_grad as before: looks alike
    for (name, t), o in zip(list(target.params.named_parameters()), online.parameters(), strict=True):
        setattr(target.params, name, torch.nn.Parameter((tau * o + (1 - tau) * t).detach(), t.requires_grad))


def schedule_unclipped(start, end, duration, step): return start + (end - start) * step / duration if duration else end
def schedule_divides(start, end, duration, step): return start + (end - start) * min(1.0, step / duration)


# --- what the generated tests check (tests/_lesson_checks.py) -----------------------------------------

CORRECT = {
    "sample_batch": [sample, sample_choice, sample_float32],
    "dqn_target": [dqn_target, dqn_where, dqn_numpy],
    "td_loss": [td_loss, loss_by_hand],
    "soft_update": [soft_update, soft_by_hand, soft_data],
    "linear_schedule": [linear_schedule],
}
WRONG = {
    "sample_batch": [
        Wrong(sample_capacity, ["holds no transition yet", "range(size)"]),
        Wrong(sample_per_field, ["same transitions", "ONE array of indices"]),
        Wrong(sample_global, ["seeded alike", "rng"]), Wrong(sample_fixed_seed, ["same batch for two different seeds"]),
        Wrong(sample_drops_truncated, ["keys", "truncated"]), Wrong(sample_skewed, ["uniformly"]),
        Wrong(sample_no_replacement, visible=False),  # the visible check lets numpy's ValueError through: see below
    ],
    # the hidden cases run on the sandbox's own tensors: an input changed in place goes unseen there
    "dqn_target": [Wrong(dqn_in_place, ["modified its input reward"], hidden=False)],
    "td_loss": [Wrong(loss_item, ["returned float", "scalar torch tensor"]), Wrong(loss_detached, ["no gradient"])],
    "soft_update": [
        Wrong(soft_swapped, ["swapped"]), Wrong(soft_rebinds, ["did not change", "in place"]),
        # the hidden cases see both: the target's parameters are no longer the objects it was built with
        Wrong(soft_new_parameters, ["replaced the target network's parameters"]),
        Wrong(soft_new_parameters_keeping_grad, ["replaced the target network's parameters"]),
        Wrong(soft_moves_online, ["changed the online network"]),
        Wrong(soft_graph, ["autograd graph", "torch.no_grad()"]),
    ],
    "linear_schedule": [Wrong(schedule_unclipped, ["stays at `end`"]),
                        Wrong(schedule_divides, visible=False)],  # ZeroDivisionError, let through: see below
}
(test_correct_answers_pass, test_mistakes_fail_with_their_hints, test_declared_mistakes_fail,
 test_notebook_answer_passes_and_stub_fails) = lesson_tests(LESSON, CORRECT, WRONG)

@pytest.mark.parametrize("function, fn, error", [("sample_batch", sample_no_replacement, ValueError),
                                                 ("linear_schedule", schedule_divides, ZeroDivisionError)])
def test_the_answers_own_errors_reach_the_student(function, fn, error):
    with pytest.raises(error):
        visible_check(questions(LESSON)[function])(fn)


def test_the_solution_samples_as_the_replay_buffer_does():
    buffer, storage = ReplayBuffer(6, (2,), seed=5), random_storage(np.random.default_rng(0), 6, 2)
    for i in range(4):
        buffer.add(*(storage[key][i] for key in FIELDS))
    ours, theirs = sample(storage, 4, 32, np.random.default_rng(5)), buffer.sample(32)
    assert np.array_equal(ours["obs"], theirs.obs) and np.array_equal(ours["terminated"], theirs.terminated)
