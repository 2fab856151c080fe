"""Hidden grading of lesson 04 (the source notebook's hidden tests run these cases).

Every input is drawn from the generator each ``cases`` function is given (the course
secret's), so the public spec does not tell which inputs a class is graded on.

* ``sample_batch`` has no same-named function in rlcourse; its reference is written here:
  every returned row must be one whole stored transition (found by its unique observation),
  from the filled rows ``0 … size − 1`` only; over one large batch the row counts must be
  within six binomial standard errors of uniform; one seed twice must give one batch and
  another seed another. The batch it returns, a dict of arrays, comes back from the sandbox
  as a dict; a call of ``rlcourse.common.replay.ReplayBuffer`` (withheld while answers are
  scored) earns nothing.
* ``dqn_target`` against rlcourse.dqn on float32 tensors, as lesson 03 grades
  ``double_dqn_target``: the answer is a float tensor (or array) of the reference's shape.
* ``td_loss`` against rlcourse.dqn, value *and* gradient with respect to ``q_values`` (a
  float32 tensor requiring grad; the sandbox sends back d loss/d q_values), so a loss that
  does not backpropagate earns nothing.
* ``soft_update`` against rlcourse.common.networks on two modules whose parameters are the
  case's float32 tensors (the target without gradients, as in the agent); the sandbox sends
  back both modules' parameters after the call: the target updated, the online net untouched.
* ``linear_schedule`` against rlcourse.dqn.
"""

from __future__ import annotations

import math

import numpy as np

from autograder.spec import (
    Case,
    GradedQuestion,
    Mismatch,
    Module,
    ModuleValue,
    Output,
    Rejected,
    Rng,
    Tensor,
    as_array,
    as_number,
    as_tensor,
    describe,
    expect_close,
    shown_shape,
    single,
)
from rlcourse.checks import lesson04 as checks
from rlcourse.checks.lesson04 import FIELDS, params_module

# --------------------------------------------------------------------------- sample_batch


def _storage(rng: np.random.Generator, capacity: int, obs_dim: int) -> dict[str, np.ndarray]:
    # Observations are random reals, so each row is identified by its observation. Every float
    # is a float32 value, so a sampler that stores or returns float32 (as the agent does) is exact.
    def reals(shape):
        return rng.normal(size=shape).astype(np.float32).astype(np.float64)

    return {
        "obs": reals((capacity, obs_dim)),
        "actions": rng.integers(0, 4, size=capacity),
        "rewards": reals(capacity),
        "next_obs": reals((capacity, obs_dim)),
        "terminated": rng.random(capacity) < 0.3,
        "truncated": rng.random(capacity) < 0.2,
    }


def _field(value: object, stored: np.ndarray, batch: int, what: str) -> np.ndarray:
    shape = (batch, *stored.shape[1:])
    if stored.dtype == np.bool_:
        if isinstance(value, np.ndarray) and type(value) is np.ndarray and value.dtype == np.bool_:
            if value.shape != shape:
                raise Mismatch(f"{what}: {shown_shape(value.shape, shape)}, expected shape {shape}")
            return value.astype(np.float64)
        if isinstance(value, Rejected) or not isinstance(value, (np.ndarray, list)):
            raise Mismatch(f"{what}: returned {describe(value)}, expected an array of shape {shape}")
    return as_array(value, shape, what)


def _rows(out: Output, storage: dict[str, np.ndarray], size: int, batch: int, label: str) -> np.ndarray:
    """The stored row of every sampled transition; Mismatch unless each is whole and filled."""
    values = single(out)
    if not isinstance(values, dict) or not set(FIELDS) <= set(values):
        raise Mismatch(f"{label}: return a dict with the fields {', '.join(FIELDS)}")
    got = {key: _field(values[key], storage[key], batch, f"{label}: batch[{key!r}]") for key in FIELDS}
    index = {row.tobytes(): i for i, row in enumerate(storage["obs"])}
    rows = np.array([index.get(row.tobytes(), -1) for row in got["obs"]], dtype=np.int64)
    if np.any(rows < 0):
        raise Mismatch(f"{label}: some sampled observations are not stored observations")
    if np.any(rows >= size):
        raise Mismatch(f"{label}: sampled rows that hold no transition yet (draw from the first `size` rows)")
    for key in FIELDS[1:]:
        if not np.array_equal(got[key], storage[key][rows].astype(np.float64)):
            raise Mismatch(f"{label}: batch[{key!r}] belongs to other transitions than batch['obs'] "
                           "(use one index array for every field)")
    return rows


def _seed(rng: np.random.Generator) -> Rng:
    """A fresh generator for the student's function, seeded from the hidden stream."""
    return Rng(int(rng.integers(2**31)))


def sample_cases(rng: np.random.Generator) -> list[Case]:
    # (label, capacity, size, batch): the edge cases first, their sizes drawn too
    full = int(rng.integers(4, 33))
    small = int(rng.integers(2, 7))
    settings = [("a full buffer", full, full, int(rng.integers(1, 2 * full))),
                ("a buffer with 1 transition", int(rng.integers(2, 21)), 1, int(rng.integers(2, 9))),
                ("a batch larger than the buffer", small + int(rng.integers(0, 20)), small,
                 int(rng.integers(small + 1, 4 * small + 1))),
                ("a nearly empty buffer", int(rng.integers(30, 101)), 2, int(rng.integers(2, 9)))]
    for _ in range(16):
        capacity = int(rng.integers(4, 200))
        size = int(rng.integers(1, capacity + 1))
        settings.append((f"a random buffer ({'full' if size == capacity else 'partly filled'})", capacity, size,
                         int(rng.integers(1, 65))))
    cases = []
    for label, capacity, size, batch in settings:
        storage = _storage(rng, capacity, int(rng.choice([1, 4])))

        def check(case: Case, out: Output, storage=storage, size=size, batch=batch, label=label) -> None:
            _rows(out, storage, size, batch, label)

        cases.append(Case(label, (storage, size, batch, _seed(rng)), check))
    # Uniformity (checked in _sample_final): one large batch, 5,000 draws per filled row on
    # average, from a partly filled buffer.
    big_size = int(rng.integers(5, 11))
    big_capacity, big_batch = big_size + int(rng.integers(1, 9)), 5_000 * big_size
    big = _storage(rng, big_capacity, 2)

    def big_check(case: Case, out: Output) -> None:
        _rows(out, big, big_size, big_batch, "a large batch")

    cases.append(Case("a large batch", (big, big_size, big_batch, _seed(rng)), big_check))
    # Reproducibility: the same seed twice, then another seed.
    repro_capacity = int(rng.integers(20, 41))
    repro_size = int(rng.integers(10, repro_capacity + 1))
    repro = _storage(rng, repro_capacity, 3)
    seed = int(rng.integers(2**31))
    for s in (seed, seed, seed + 1):
        def repro_check(case: Case, out: Output) -> None:
            _rows(out, repro, repro_size, 40, "reproducibility")

        cases.append(Case("reproducibility", (repro, repro_size, 40, Rng(s)), repro_check))
    return cases


def _sample_final(cases: list[Case], outputs: list[Output]) -> None:
    big_case, big_out = cases[-4], outputs[-4]
    storage, size, batch = big_case.args[0], big_case.args[1], big_case.args[2]
    counts = np.bincount(_rows(big_out, storage, size, batch, "a large batch"), minlength=size)
    p = 1.0 / size
    if np.any(np.abs(counts - batch * p) > 6 * math.sqrt(batch * p * (1 - p))):
        raise Mismatch("the rows are not drawn uniformly (each filled row with probability 1/size)")
    a, b, c = (single(o)["obs"] for o in outputs[-3:])
    if not np.array_equal(np.asarray(a), np.asarray(b)):
        raise Mismatch("the same seed must give the same batch (draw the indices from rng)")
    if np.array_equal(np.asarray(a), np.asarray(c)):
        raise Mismatch("different seeds should give different batches (draw the indices from rng)")


# --------------------------------------------------------------------------- dqn_target


def dqn_target_cases(rng: np.random.Generator) -> list[Case]:
    import torch

    from rlcourse.dqn import dqn_target as reference

    cases = []
    for _ in range(60):
        B, A = int(rng.choice([1, 2, 5, 32])), int(rng.choice([1, 2, 3, 6]))
        reward = rng.normal(scale=2.0, size=B)
        terminated = (rng.random(B) < 0.3).astype(float)
        next_q = 5.0 * rng.normal(size=(B, A))
        gamma = float(rng.choice([0.0, 0.5, 0.9, 0.99, 1.0]))
        batch = [np.asarray(x, dtype=np.float32) for x in (reward, terminated, next_q)]  # as the agent passes it
        want = reference(*map(torch.tensor, batch), gamma).numpy().astype(np.float64)
        label = f"a random batch (B={B}, A={A}, {int(terminated.sum())} terminal)"

        def check(case: Case, out: Output, want=want, label=label) -> None:
            got = as_tensor(single(out), want.shape, label, or_array=True)  # the agents accept either
            expect_close(got, want, label, atol=1e-4, rtol=1e-5)

        cases.append(Case(label, (*map(Tensor, batch), gamma), check))
    return cases


# --------------------------------------------------------------------------- td_loss


def td_loss_cases(rng: np.random.Generator) -> list[Case]:
    import torch

    from rlcourse.dqn import td_loss as reference

    cases = []
    for k in range(60):
        B, A = int(rng.choice([1, 2, 7, 32])), int(rng.choice([1, 2, 3, 6]))
        scale = float(rng.choice([0.3, 1.0, 4.0]))   # TD errors inside, across and outside Huber's |δ| ≤ 1
        q_values = scale * rng.normal(size=(B, A))
        actions = rng.integers(0, A, size=B)
        targets = q_values[np.arange(B), actions] + scale * rng.normal(size=B)
        loss = "huber" if k % 2 == 0 else "mse"
        q = torch.tensor(q_values, dtype=torch.float32, requires_grad=True)
        value = reference(q, torch.as_tensor(actions), torch.tensor(targets, dtype=torch.float32), loss)
        (grad,) = torch.autograd.grad(value, q)
        want, want_grad = float(value.detach()), grad.double().numpy()
        label = f"a random batch (B={B}, A={A}, loss={loss!r})"

        def check(case: Case, out: Output, want=want, want_grad=want_grad, label=label) -> None:
            got = float(as_tensor(single(out), (), f"{label}: the loss (a scalar tensor)"))
            if not math.isclose(got, want, rel_tol=1e-5, abs_tol=1e-6):
                raise Mismatch(f"{label}: the loss value is wrong")
            grad = out.grads[0] if len(out.grads) == 1 else None
            if grad is None:
                raise Mismatch(f"{label}: no gradient reaches q_values (compute the loss with torch operations)")
            expect_close(as_tensor(grad, want_grad.shape, f"{label}: the gradient"), want_grad,
                         f"{label}: the gradient with respect to q_values", atol=1e-6, rtol=1e-4)

        args = (Tensor(q_values, requires_grad=True), Tensor(actions, "int64"), Tensor(targets))
        cases.append(Case(label, args, check, kwargs={"loss": loss}, grads=(0,)))
    return cases


# --------------------------------------------------------------------------- soft_update


def soft_update_cases(rng: np.random.Generator) -> list[Case]:
    import torch

    from rlcourse.common.networks import soft_update as reference

    cases = []
    taus = [0.0, 1.0, 0.005, 0.1, 0.5, 0.9]
    for k in range(40):
        shapes = [tuple(int(n) for n in rng.integers(1, 6, size=int(rng.integers(1, 3))))
                  for _ in range(int(rng.integers(1, 5)))]
        target = [rng.normal(size=s) for s in shapes]
        online = [rng.normal(size=s) for s in shapes]
        tau = taus[k] if k < len(taus) else float(rng.uniform(0.0, 1.0))
        nets = params_module(target, False), params_module(online, True)
        with torch.no_grad():
            reference(*nets, tau)
        want_target, want_online = ([p.detach().double().numpy() for p in net.parameters()] for net in nets)
        label = f"{len(shapes)} parameter tensors, tau={tau:g}" if k < len(taus) else \
            f"{len(shapes)} parameter tensors, a random tau"

        def check(case: Case, out: Output, want_target=want_target, want_online=want_online, label=label) -> None:
            single(out)  # Mismatch if it raised
            if len(out.after) != 2 or not all(
                    isinstance(v, ModuleValue) and len(v.parameters) == len(want_target) for v in out.after):
                raise Mismatch(f"{label}: the parameters could not be read back")
            for got, want in zip(out.after[1].parameters, want_online, strict=True):
                if not np.array_equal(as_tensor(got, want.shape, f"{label}: the online net"), want):
                    raise Mismatch(f"{label}: the online network was changed")
            for got, want in zip(out.after[0].parameters, want_target, strict=True):
                expect_close(as_tensor(got, want.shape, f"{label}: the target net"), want,
                             f"{label}: the target network after the update", atol=1e-6, rtol=1e-5)
            if any(got.requires_grad for got in out.after[0].parameters):
                raise Mismatch(f"{label}: the target network was attached to the autograd graph "
                               "(update it inside torch.no_grad())")

        modules = (Module(tuple(Tensor(p) for p in target)),   # float32; the target without gradients
                   Module(tuple(Tensor(p, requires_grad=True) for p in online)))
        cases.append(Case(label, (*modules, tau), check, report=(0, 1)))
    return cases


# --------------------------------------------------------------------------- linear_schedule


def schedule_cases(rng: np.random.Generator) -> list[Case]:
    from rlcourse.dqn import linear_schedule as reference

    def uniform(low: float, high: float) -> float:
        return float(rng.uniform(low, high))

    # The edge cases: the steps around the start, the middle and the end of a decay, far after
    # it; an increasing schedule, start == end, duration 0 (at and after step 0), duration 1.
    start, end, duration = uniform(0.5, 1.0), uniform(0.0, 0.1), 2 * int(rng.integers(100, 5_001))
    half = duration // 2
    grid = [(start, end, duration, s) for s in (0, 1, half - 1, half, duration - 1, duration, duration + 1,
                                                50 * duration)]
    same = uniform(0.0, 1.0)
    increasing = int(rng.integers(2, 50))
    grid += [(uniform(0.0, 0.5), uniform(0.5, 1.0), increasing, int(rng.integers(1, increasing))),
             (same, same, int(rng.integers(2, 500)), int(rng.integers(0, 1_000))),
             (uniform(0.0, 1.0), uniform(0.0, 1.0), 0, 0),
             (uniform(0.0, 1.0), uniform(0.0, 1.0), 0, int(rng.integers(1, 100))),
             (uniform(0.0, 1.0), uniform(0.0, 1.0), 1, 1)]
    for _ in range(30):
        duration = int(rng.choice([0, 1, 7, 100, 10_000]))
        grid.append((float(rng.uniform(0, 1)), float(rng.uniform(0, 1)), duration,
                     int(rng.integers(0, 2 * duration + 1))))
    cases = []
    for start, end, duration, step in grid:
        want = reference(start, end, duration, step)
        part = "after the decay" if step >= duration else "during the decay"
        label = f"{part}{' (duration 0)' if duration == 0 else ''}"

        def check(case: Case, out: Output, want=want, label=label) -> None:
            got = as_number(single(out), f"{label}: epsilon")
            if not math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-12):
                raise Mismatch(f"{label}: wrong epsilon (start + (end − start)·min(1, step/duration))")

        cases.append(Case(label, (start, end, duration, step), check))
    return cases


QUESTIONS = [
    GradedQuestion("test_sample_batch", "sample_batch", sample_cases, final=_sample_final,
                   reference="ReplayBuffer", visible=checks.check_sample_batch),
    # r + γ(1 − d)·x with one critic, as DDPG and TD3 without clipping compute it
    GradedQuestion("test_dqn_target", "dqn_target", dqn_target_cases,
                   withhold=("rlcourse.ddpg:ddpg_target", "rlcourse.td3:_single_critic_target"),
                   visible=checks.check_dqn_target),
    GradedQuestion("test_td_loss", "td_loss", td_loss_cases, visible=checks.check_td_loss),
    GradedQuestion("test_soft_update", "soft_update", soft_update_cases, visible=checks.check_soft_update),
    GradedQuestion("test_linear_schedule", "linear_schedule", schedule_cases, visible=checks.check_linear_schedule),
]
