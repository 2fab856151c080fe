"""Visible checks for lesson 04 (DQN): replay sampling, the DQN target, the TD loss, the
target-network update and the ε schedule.

Each ``check_*`` function calls the student's implementation on small inputs whose answers
can be worked out by hand (never :mod:`rlcourse`'s reference functions). On success it prints
one line and returns ``None``; on failure it raises :class:`~rlcourse.checks.CheckFailed`
naming the input, the expected and the returned values, and a hint aimed at the most likely
mistake.

Sampling is random, so :func:`check_sample_batch` checks properties any correct sampler has:
every sampled row is one whole stored transition from the filled part of the buffer, the
indices are uniform (counts within six binomial standard errors), and the draws come from
``rng`` (one seed twice gives one batch, two seeds two batches).

The hidden grader calls the student's functions themselves, on tensors, modules and arrays the
sandbox builds from the grader's numbers; it reads back the returned tensor or batch, the TD
loss's gradient and the networks after ``soft_update`` (autograder/lessons/04_dqn.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rlcourse.checks import CheckFailed, call_student, expect_close, passed
from rlcourse.checks.lesson03 import _check_target, _tensor

#: The fields of a stored transition.
FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------


def params_module(arrays, requires_grad: bool):
    """A torch module whose ``parameters()`` are ``arrays`` (float32), in order."""
    import torch

    module = torch.nn.Module()
    module.params = torch.nn.ParameterList(
        [torch.nn.Parameter(torch.tensor(np.asarray(a), dtype=torch.float32), requires_grad=requires_grad)
         for a in arrays])
    return module


def _fmt(values) -> str:
    return "[" + ", ".join(f"{v:g}" for v in np.asarray(values, dtype=float).ravel()) + "]"


# ---------------------------------------------------------------------------------------
# Replay sampling
# ---------------------------------------------------------------------------------------


def example_storage(capacity: int = 8, size: int = 5) -> dict[str, np.ndarray]:
    """A replay buffer's arrays with ``size`` of ``capacity`` rows filled. Row i holds
    obs = [i, 10 + i], action i mod 2, reward i/10, next_obs = [i + 1, 11 + i], terminated
    where i mod 3 = 2 and truncated where i = 3; unfilled rows hold −1 (never a valid row)."""
    i = np.arange(capacity)
    storage = {
        "obs": np.stack([i, 10 + i], axis=1).astype(np.float32),
        "actions": (i % 2).astype(np.int64),
        "rewards": (i / 10).astype(np.float32),
        "next_obs": np.stack([i + 1, 11 + i], axis=1).astype(np.float32),
        "terminated": i % 3 == 2,
        "truncated": i == 3,
    }
    for value in storage.values():
        value[size:] = -1 if value.dtype != np.bool_ else True
    return storage


def _sampled_rows(batch, storage: dict[str, np.ndarray], size: int, batch_size: int, call: str) -> np.ndarray:
    """The stored row index of each sampled transition, or a CheckFailed saying what is wrong."""
    if not isinstance(batch, dict):
        raise CheckFailed(f"{call} returned {type(batch).__name__}; expected a dict with the keys "
                          f"{sorted(storage)}.\nHint: return {{key: storage[key][indices] for key in storage}}.")
    if set(batch) != set(storage):
        raise CheckFailed(f"{call} returned the keys {sorted(batch)}; expected {sorted(storage)}.\n"
                          "Hint: keep every field of the stored transitions, terminated and truncated too.")
    arrays = {}
    for key, stored in storage.items():
        got = np.asarray(batch[key])
        if got.shape != (batch_size, *stored.shape[1:]):
            raise CheckFailed(f"{call}: batch[{key!r}] has shape {got.shape}; expected "
                              f"{(batch_size, *stored.shape[1:])}.\nHint: index each stored array with one "
                              "array of batch_size row indices.")
        arrays[key] = got
    # obs = [i, 10 + i] identifies the row
    rows = arrays["obs"][:, 0].astype(np.int64)
    if np.any(rows < 0) or np.any(rows >= size):
        raise CheckFailed(
            f"{call} sampled a row that holds no transition yet (obs "
            f"{_fmt(arrays['obs'][(rows < 0) | (rows >= size)][0])}).\nHint: only the first `size` rows are "
            "filled; draw indices from range(size), not range(capacity) (len(storage['obs']) is the capacity).")
    for key, stored in storage.items():
        if not np.array_equal(arrays[key], stored[rows]):
            raise CheckFailed(
                f"{call}: batch[{key!r}] does not belong to the same transitions as batch['obs'].\n"
                "Hint: draw ONE array of indices and use it for every field; separate draws per field "
                "pair an observation with another transition's action, reward and next state.")
    return rows


def check_sample_batch(sample_batch: Callable) -> None:
    """Whole transitions from the filled rows only, uniform, with replacement, from ``rng``;
    the storage untouched."""
    name = "sample_batch"
    storage = example_storage(8, 5)
    originals = {k: v.copy() for k, v in storage.items()}
    call = f"{name}(storage (capacity 8, rows 0–4 filled), size=5, batch_size=4, rng)"
    batch = call_student(sample_batch, storage, 5, 4, np.random.default_rng(0), name=name)
    _sampled_rows(batch, storage, 5, 4, call)
    for key, value in storage.items():
        if not np.array_equal(value, originals[key]):
            raise CheckFailed(f"{call} modified storage[{key!r}].\nHint: index the arrays; do not write to them.")
    # Uniform over the filled rows: each count is Binomial(n, 1/5); allow six standard errors.
    n = 20_000
    call = f"{name}(storage, size=5, batch_size={n}, rng)"
    rows = _sampled_rows(call_student(sample_batch, storage, 5, n, np.random.default_rng(1), name=name),
                         storage, 5, n, call)
    counts = np.bincount(rows, minlength=5)
    tol = 6 * math.sqrt(n * 0.2 * 0.8)
    if np.any(np.abs(counts - n / 5) > tol):
        raise CheckFailed(f"{call}: rows 0–4 were drawn {counts.tolist()} times; expected about {n // 5} each "
                          f"(± {tol:.0f}).\nHint: sample uniformly, rng.integers(0, size, size=batch_size).")
    # With replacement: a batch larger than the buffer is allowed (Mnih et al. sample uniformly at random).
    call = f"{name}(storage, size=2, batch_size=6, rng)"
    rows = _sampled_rows(call_student(sample_batch, example_storage(4, 2), 2, 6, np.random.default_rng(2), name=name),
                         example_storage(4, 2), 2, 6, call)
    first = call_student(sample_batch, storage, 5, 50, np.random.default_rng(3), name=name)
    again = call_student(sample_batch, storage, 5, 50, np.random.default_rng(3), name=name)
    other = call_student(sample_batch, storage, 5, 50, np.random.default_rng(4), name=name)
    if not np.array_equal(np.asarray(first["obs"]), np.asarray(again["obs"])):
        raise CheckFailed(f"{name} gave two different batches from two generators seeded alike.\nHint: draw "
                          "the indices from the rng argument (rng.integers), never np.random.* or random.")
    if np.array_equal(np.asarray(first["obs"]), np.asarray(other["obs"])):
        raise CheckFailed(f"{name} gave the same batch for two different seeds.\nHint: the indices must come "
                          "from the rng argument.")
    passed(f"{name}: whole transitions from the filled rows, uniform with replacement, reproducible from rng")


# ---------------------------------------------------------------------------------------
# The DQN target
# ---------------------------------------------------------------------------------------

#: Four transitions; the third reached a terminal state, the fourth was cut by the time limit
#: (truncated, not terminated: its terminated flag is 0, so it bootstraps).
DQN_EXAMPLE = dict(
    reward=[1.0, 0.0, -1.0, 1.0],
    terminated=[0.0, 0.0, 1.0, 0.0],
    next_q_target=[[2.0, 3.0], [-1.0, -4.0], [5.0, 6.0], [10.0, 8.0]],
)


def check_dqn_target(dqn_target: Callable) -> None:
    """y = r + γ(1 − terminated)·max_a′ Q(s′, a′; θ⁻) on a hand-computed batch: max over actions,
    no bootstrap after termination (but after truncation), shape [B], inputs untouched."""
    name = "dqn_target"
    inputs = {k: _tensor(v) for k, v in DQN_EXAMPLE.items()}
    # max_a′ = [3, −1, 6, 10] → y = [1 + 0.9·3, 0 − 0.9, −1 (terminal), 1 + 0.9·10]
    want = [3.7, -0.9, -1.0, 10.0]
    mistakes = {
        ("the third transition is terminal (terminated = 1): its target is just r = −1; multiply the "
         "bootstrap by (1 − terminated)."): [3.7, -0.9, 4.4, 10.0],
        ("that bootstraps from the mean over actions; Q-learning's target takes the max over a′ "
         "(.max(dim=1).values)."): [3.25, -2.25, -1.0, 9.1],
        "that is the min over actions; the target takes the max (.max(dim=1).values).": [2.8, -3.6, -1.0, 8.2],
        "did you leave out γ? y = r + γ(1 − terminated)·max_a′ Q(s′, a′; θ⁻).": [4.0, -1.0, -1.0, 11.0],
        ("the fourth transition was only truncated (terminated = 0): a time limit does not make s′ "
         "terminal, so it must bootstrap. Use the terminated flag alone."): [3.7, -0.9, -1.0, 1.0],
    }
    _check_target(dqn_target, name, inputs, 0.9, want, mistakes, "r + γ(1 − terminated)·max_a′ Q(s′, a′; θ⁻)")
    single = {"reward": _tensor([0.5]), "terminated": _tensor([0.0]), "next_q_target": _tensor([[-2.0]])}
    _check_target(dqn_target, name, single, 1.0, [-1.5], {}, "r + γ(1 − terminated)·max_a′ Q(s′, a′; θ⁻)")
    passed(f"{name}: max over next actions, no bootstrap after termination, bootstrap after truncation, shape [B]")


# ---------------------------------------------------------------------------------------
# The TD loss
# ---------------------------------------------------------------------------------------

#: Three transitions, two actions; Q(s, a) at the taken actions is [2.5, 0, 3], so the TD
#: errors Q − y are [0.5, −2, 3]: one inside Huber's quadratic zone, two outside.
TD_EXAMPLE = dict(
    q_values=[[1.0, 2.5], [0.0, -1.0], [4.0, 3.0]],
    actions=[1, 0, 1],
    targets=[2.0, 2.0, 0.0],
)


def _huber(d: np.ndarray) -> np.ndarray:
    return np.where(np.abs(d) <= 1, 0.5 * d**2, np.abs(d) - 0.5)


def _td_mistakes(loss: str) -> dict[str, tuple[float, list[list[float]] | None]]:
    """Hint → (loss value, gradient or None) of the likely mistakes on TD_EXAMPLE."""
    q, a, y = (np.array(TD_EXAMPLE[k], dtype=float) for k in ("q_values", "actions", "targets"))
    a = a.astype(int)
    f = _huber if loss == "huber" else np.square
    other = np.square if loss == "huber" else _huber
    d = q[np.arange(3), a] - y
    all_actions = q - y[:, None]
    wrong_action = q[np.arange(3), 1 - a] - y
    return {
        ("that is the SUM over the batch; the loss is the mean over the B transitions "
         "(so the step size does not depend on the batch size)."): (float(f(d).sum()), None),
        ("that uses every action's value; only the taken action's Q(s, a) has a target: pick it with "
         "q_values.gather(1, actions.view(-1, 1)).squeeze(1)."): (float(f(all_actions).mean()), None),
        ("that uses max_a Q(s, a); the loss is on the value of the action actually taken, "
         "Q(s_t, a_t), picked by `actions`."): (float(f(q.max(axis=1) - y).mean()), None),
        "you picked the other action in each row: gather along dim 1 at `actions`.": (float(f(wrong_action).mean()),
                                                                                         None),
        (f"that is the {'MSE' if loss == 'huber' else 'Huber'} loss, but loss={loss!r} was asked for."):
            (float(other(d).mean()), None),
    } | ({"that is half the squared error; the mse loss is mean((Q − y)²), as torch.nn.functional.mse_loss.":
          (float((0.5 * d**2).mean()), None)} if loss == "mse" else {})


def check_td_loss(td_loss: Callable) -> None:
    """Mean Huber (δ = 1) or squared TD error of the taken actions on a hand-computed batch; a
    scalar tensor whose gradient reaches q_values (clipped to [−1, 1]/B for Huber); no gradient
    through the targets."""
    import torch

    name = "td_loss"
    # Huber: [0.125, 1.5, 2.5] → mean 1.375; gradient clip(δ, −1, 1)/3 at the taken actions.
    # MSE: [0.25, 4, 9] → mean 4.41667; gradient 2δ/3.
    cases = {
        "huber": (1.375, [[0.0, 0.5 / 3], [-1 / 3, 0.0], [0.0, 1 / 3]]),
        "mse": (13.25 / 3, [[0.0, 1 / 3], [-4 / 3, 0.0], [0.0, 2.0]]),
    }
    for loss, (want, want_grad) in cases.items():
        q = torch.tensor(TD_EXAMPLE["q_values"], requires_grad=True)
        actions = torch.tensor(TD_EXAMPLE["actions"], dtype=torch.int64)
        targets = torch.tensor(TD_EXAMPLE["targets"])
        call = (f"{name}(q_values={TD_EXAMPLE['q_values']}, actions={TD_EXAMPLE['actions']}, "
                f"targets={TD_EXAMPLE['targets']}, loss={loss!r})")
        got = call_student(td_loss, q, actions, targets, loss=loss, name=name)
        if not isinstance(got, torch.Tensor):
            raise CheckFailed(f"{call} returned {type(got).__name__} {got!r}; expected a scalar torch tensor.\n"
                              "Hint: the optimiser needs a tensor to call .backward() on; do not use .item() "
                              "or float() inside the loss.")
        if got.ndim != 0:
            raise CheckFailed(f"{call} returned shape {tuple(got.shape)}; expected a scalar (shape ()).\n"
                              "Hint: average the per-transition losses (.mean()).")
        value = float(got.detach())
        if not math.isclose(value, want, rel_tol=1e-5, abs_tol=1e-6):
            hint = ("Huber (smooth L1, δ = 1): ½(Q − y)² where |Q − y| ≤ 1, |Q − y| − ½ elsewhere, averaged"
                    if loss == "huber" else "mean of (Q(s, a) − y)² over the batch")
            for text, (mistake, _) in _td_mistakes(loss).items():
                if math.isclose(value, mistake, rel_tol=1e-5, abs_tol=1e-6):
                    hint = text
                    break
            raise CheckFailed(f"{call} returned {value:.6g}; expected {want:.6g}.\nHint: {hint}")
        if not got.requires_grad or got.grad_fn is None:
            raise CheckFailed(f"{call} returned a loss with no gradient.\nHint: compute it with torch "
                              "operations on q_values (no .detach(), .numpy(), .item() or torch.tensor(...) "
                              "of the values on the way).")
        (grad,) = torch.autograd.grad(got, q)
        expect_close(grad.numpy(), want_grad, what=f"the gradient d loss / d q_values of {name}", inputs=call,
                     hint="only the taken actions' entries may get a gradient; for Huber it is clip(Q − y, −1, 1)/B.",
                     atol=1e-6, rtol=1e-5)
        if targets.requires_grad:
            raise CheckFailed(f"{call} changed targets to require gradients.\nHint: the targets are constants.")
    passed(f"{name}: mean Huber and MSE of the taken actions' TD errors, gradient clipped to [−1, 1]/B for Huber")


# ---------------------------------------------------------------------------------------
# The target-network update
# ---------------------------------------------------------------------------------------


def check_soft_update(soft_update: Callable) -> None:
    """θ⁻ ← τθ + (1 − τ)θ⁻ in place, for every parameter; τ = 1 copies, τ = 0 keeps; the online
    network untouched; no autograd graph attached to the target network."""
    name = "soft_update"

    def nets():
        target = params_module([np.zeros((2, 3)), np.full(3, 4.0)], requires_grad=False)
        online = params_module([np.arange(6.0).reshape(2, 3), np.full(3, -4.0)], requires_grad=True)
        return target, online

    # τ = 0.25: 0.25·θ + 0.75·θ⁻ → weights 0.25·[0..5], biases 0.25·(−4) + 0.75·4 = 2
    cases = [
        (0.25, [0.25 * np.arange(6.0).reshape(2, 3), np.full(3, 2.0)]),
        (1.0, [np.arange(6.0).reshape(2, 3), np.full(3, -4.0)]),
        (0.0, [np.zeros((2, 3)), np.full(3, 4.0)]),
    ]
    for tau, want in cases:
        target, online = nets()
        ids = [id(p) for p in target.parameters()]
        call = (f"{name}(target_net (weights 0, biases 4), online_net (weights [[0, 1, 2], [3, 4, 5]], biases −4), "
                f"tau={tau:g})")
        call_student(soft_update, target, online, tau, name=name)
        got = [p.detach().double().numpy() for p in target.parameters()]
        if [id(p) for p in target.parameters()] != ids:
            raise CheckFailed(f"{call} replaced the target network's parameters.\nHint: update them in place "
                              "(p_target.mul_(1 − tau).add_(tau * p_online), or .lerp_, or .copy_), so that "
                              "everything holding the target network sees the new values.")
        online_after = [p.detach().double().numpy() for p in online.parameters()]
        if not (np.array_equal(online_after[0], np.arange(6.0).reshape(2, 3))
                and np.array_equal(online_after[1], np.full(3, -4.0))):
            raise CheckFailed(f"{call} changed the online network.\nHint: only the target network is updated; "
                              "read the online parameters, write the target's.")
        hint = "θ⁻ ← τ·θ + (1 − τ)·θ⁻ for every parameter pair, in place."
        if tau == 0.25 and np.allclose(got[0], 0.75 * np.arange(6.0).reshape(2, 3)):
            hint = "the weights are swapped: τ multiplies the ONLINE parameters θ, (1 − τ) the target's θ⁻."
        elif np.array_equal(got[0], np.zeros((2, 3))) and tau > 0:
            hint = ("the target network did not change: update the parameters of the module you were given, in "
                    "place; rebinding a local name (target_net = ...) changes nothing for the caller.")
        for k, (g, w) in enumerate(zip(got, want, strict=True)):
            expect_close(g, w, what=f"target parameter {k} after the update", inputs=call, hint=hint,
                         atol=1e-6, rtol=1e-6)
        if any(p.grad_fn is not None or p.requires_grad for p in target.parameters()):
            raise CheckFailed(f"{call} attached the target network to the autograd graph (requires_grad or "
                              "grad_fn on its parameters).\nHint: wrap the update in `with torch.no_grad():`.")
    passed(f"{name}: θ⁻ ← τθ + (1 − τ)θ⁻ in place, τ = 1 copies, τ = 0 keeps, online net untouched")


# ---------------------------------------------------------------------------------------
# The ε schedule
# ---------------------------------------------------------------------------------------

#: (start, end, duration, step) → expected ε.
SCHEDULE_CASES = [
    ((1.0, 0.05, 100, 0), 1.0),
    ((1.0, 0.05, 100, 50), 0.525),
    ((1.0, 0.05, 100, 100), 0.05),
    ((1.0, 0.05, 100, 250), 0.05),
    ((0.0, 1.0, 4, 1), 0.25),       # increasing schedules work too
    ((0.5, 0.1, 0, 0), 0.1),        # no decay at all: the end value at once
    ((0.5, 0.1, 0, 7), 0.1),
]


def check_linear_schedule(linear_schedule: Callable) -> None:
    """Linear from start to end over duration steps, then constant; duration 0 gives end."""
    name = "linear_schedule"
    for args, want in SCHEDULE_CASES:
        call = f"{name}(start={args[0]:g}, end={args[1]:g}, duration={args[2]}, step={args[3]})"
        got = call_student(linear_schedule, *args, name=name)
        if isinstance(got, (bool, np.bool_)) or np.ndim(got) != 0:
            raise CheckFailed(f"{call} returned {got!r}; expected one number.")
        value = float(got)
        if math.isclose(value, want, abs_tol=1e-9):
            continue
        if args[3] > args[2] > 0:
            hint = "after `duration` steps ε stays at `end`: clip the fraction step/duration at 1."
        elif args[2] == 0:
            hint = "with duration 0 there is no decay: return `end` (and do not divide by zero)."
        elif value in (args[0], args[1]):
            hint = "use true division, step / duration (step // duration is 0 until the end)."
        else:
            hint = "ε = start + (end − start)·min(1, step/duration)."
        raise CheckFailed(f"{call} returned {value:g}; expected {want:g}.\nHint: {hint}")
    passed(f"{name}: linear from start to end over duration steps, then constant")


__all__ = [
    "DQN_EXAMPLE",
    "FIELDS",
    "SCHEDULE_CASES",
    "TD_EXAMPLE",
    "check_dqn_target",
    "check_linear_schedule",
    "check_sample_batch",
    "check_soft_update",
    "check_td_loss",
    "example_storage",
    "params_module",
]
