"""Lesson 04 (DQN): the question file. Hidden inputs are drawn from the generator each ``cases`` function is
given (the course secret's). ``sample_batch`` (rlcourse samples in ``ReplayBuffer``): every row a whole stored
transition (found by its unique observation) from the filled rows; one large batch uniform within six binomial
standard errors; one seed twice gives one batch, another seed another. ``dqn_target``, ``td_loss`` (value and
gradient) and ``linear_schedule`` against rlcourse.dqn. ``soft_update`` on modules of float32 tensors, the target's
requiring grad or not: updated in place (each parameter still the object the module was built with, its
``requires_grad`` as before), the online net untouched."""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from autograder import spec
from autograder.spec import Case, Example, GradedQuestion, Mismatch, Output, Tensor, as_tensor, same_as, single
from autograder.visible import run_examples
from rlcourse.checks import CheckFailed, call_student, passed
from rlcourse.checks import expect_close as expect_near
from rlcourse.checks.lesson04 import FIELDS, params_module, random_storage

# --------------------------------------------------------------------------- sample_batch


def _rows(batch, storage: dict, size: int, n: int, what: str) -> np.ndarray:
    """The stored row of each sampled transition (its observation is unique among the filled rows), or
    Mismatch: for the decoded output of a hidden case and the visible check's batch alike."""
    if not isinstance(batch, dict):
        raise Mismatch(f"{what} returned {spec.describe(batch)}; expected a dict with the keys {sorted(storage)}.\n"
                       "Hint: return {key: storage[key][indices] for key in storage}.")
    if set(batch) != set(storage):
        raise Mismatch(f"{what} returned the keys {sorted(batch)}; expected {sorted(storage)}.\n"
                       "Hint: keep every field of the stored transitions, terminated and truncated too.")
    got = {}
    for key, stored in storage.items():
        value, shape = batch[key], (n, *stored.shape[1:])
        if type(value) is np.ndarray and value.shape != shape:
            raise Mismatch(f"{what}: batch[{key!r}] has {spec.shown_shape(value.shape, shape)}; expected {shape}.\n"
                           "Hint: index each stored array with one array of batch_size row indices.")
        boolean = stored.dtype == np.bool_ and type(value) is np.ndarray and value.dtype == np.bool_
        got[key] = value.astype(np.float64) if boolean else spec.as_array(value, shape, f"{what}: batch[{key!r}]")
    index = {row.tobytes(): i for i, row in enumerate(storage["obs"].astype(np.float64))}
    rows = np.array([index.get(row.tobytes(), -1) for row in got["obs"]], dtype=np.int64)
    if np.any(rows < 0):
        raise Mismatch(f"{what}: some sampled observations are not stored observations")
    if np.any(rows >= size):
        raise Mismatch(f"{what} sampled a row that holds no transition yet.\nHint: only the first `size` rows are "
                       "filled; draw indices from range(size), not range(capacity) (len(storage['obs']) is the "
                       "capacity).")
    for key in FIELDS[1:]:
        if not np.array_equal(got[key], storage[key][rows].astype(np.float64)):
            raise Mismatch(f"{what}: batch[{key!r}] does not belong to the same transitions as batch['obs'].\n"
                           "Hint: draw ONE array of indices and use it for every field; separate draws per field "
                           "pair an observation with another transition's action, reward and next state.")
    return rows


def _uniform_and_seeded(rows: np.ndarray, size: int, batches: list, what: str) -> None:
    """Mismatch unless ``rows`` (of one large batch) are uniform over the filled rows, each count within six
    binomial standard errors, and of ``batches`` (one seed twice, then another) only the first two agree."""
    n, p = len(rows), 1.0 / size
    if np.any(np.abs(np.bincount(rows, minlength=size) - n * p) > 6 * math.sqrt(n * p * (1 - p))):
        raise Mismatch(f"{what}: the filled rows were not drawn uniformly (each with probability 1/size).\n"
                       "Hint: sample uniformly, rng.integers(0, size, size=batch_size).")
    if not np.array_equal(batches[0], batches[1]):
        raise Mismatch("sample_batch gave two different batches from two generators seeded alike.\nHint: draw "
                       "the indices from the rng argument (rng.integers), never np.random.* or random.")
    if np.array_equal(batches[0], batches[2]):
        raise Mismatch("sample_batch gave the same batch for two different seeds.\nHint: the indices must come "
                       "from the rng argument.")


def check_sample_batch(sample_batch) -> None:
    """Whole transitions from the filled rows only, the storage untouched, with replacement, uniform, from
    ``rng`` (one seed twice gives one batch, two seeds two)."""

    def draw(storage, size, n, seed):
        call = (f"sample_batch(storage (capacity {len(storage['obs'])}, rows 0–{size - 1} filled), size={size}, "
                f"batch_size={n}, rng)")
        batch = call_student(sample_batch, storage, size, n, np.random.default_rng(seed), name="sample_batch")
        return _rows(batch, storage, size, n, call)

    storage = random_storage(np.random.default_rng(0), 8, 2)
    try:
        draw(storage, 5, 4, 0)
        for key, value in storage.items():
            if not np.array_equal(value, random_storage(np.random.default_rng(0), 8, 2)[key]):
                raise Mismatch(f"sample_batch modified storage[{key!r}].\nHint: index the arrays; do not write to "
                               "them.")
        draw(storage, 2, 6, 2)  # a batch larger than the buffer: Mnih et al. sample with replacement
        _uniform_and_seeded(draw(storage, 5, 20_000, 1), 5, [draw(storage, 5, 50, seed) for seed in (3, 3, 4)],
                            "sample_batch(storage, size=5, batch_size=20000, rng)")
    except Mismatch as exc:
        raise CheckFailed(str(exc)) from None
    passed("sample_batch: whole transitions from the filled rows, uniform with replacement, reproducible from rng")


def sample_cases(rng: np.random.Generator) -> list[Case]:
    def case(label, capacity, size, batch, obs_dim=None, storage=None, seed=None) -> Case:
        storage = storage or random_storage(rng, capacity, obs_dim or int(rng.choice([1, 4])))
        seed = int(rng.integers(2**31)) if seed is None else seed
        return Case(label, (storage, size, batch, spec.Rng(seed)),
                    lambda c, out: _rows(single(out), *c.args[:3], label))

    # (label, capacity, size, batch): the edge cases first, their sizes drawn too
    full, small = int(rng.integers(4, 33)), int(rng.integers(2, 7))
    settings = [("a full buffer", full, full, int(rng.integers(1, 2 * full))),
                ("a buffer with 1 transition", int(rng.integers(2, 21)), 1, int(rng.integers(2, 9))),
                ("a batch larger than the buffer", small + int(rng.integers(0, 20)), small,
                 int(rng.integers(small + 1, 4 * small + 1))),
                ("a nearly empty buffer", int(rng.integers(30, 101)), 2, int(rng.integers(2, 9)))]
    for capacity in (int(rng.integers(4, 200)) for _ in range(16)):
        size = int(rng.integers(1, capacity + 1))
        settings.append((f"a random buffer ({'full' if size == capacity else 'partly filled'})", capacity, size,
                         int(rng.integers(1, 65))))
    cases = [case(*setting) for setting in settings]
    # Checked in _sample_final: uniformity over one large batch (5,000 draws per filled row on average,
    # a partly filled buffer), then reproducibility (the same seed twice, then another seed).
    big = int(rng.integers(5, 11))
    cases.append(case("a large batch", big + int(rng.integers(1, 9)), big, 5_000 * big, 2))
    capacity = int(rng.integers(20, 41))
    cases.append(case("reproducibility", capacity, int(rng.integers(10, capacity + 1)), 40, 3))
    storage, size, _, seed = cases[-1].args
    return cases + [case(label, capacity, size, 40, 3, storage, s) for label, s in
                    (("reproducibility", seed.seed), ("another seed", seed.seed + 1))]


def _sample_final(cases: list[Case], outputs: list[Output]) -> None:
    rows = [_rows(single(out), *case.args[:3], case.label) for case, out in zip(cases[-4:], outputs[-4:], strict=True)]
    _uniform_and_seeded(rows[0], cases[-4].args[1], rows[1:], "a large batch")


# --------------------------------------------------------------------------- dqn_target


def check_dqn_target(dqn_target) -> None:
    """On the first example's inputs a tensor (or array) comes back and the inputs are left as they were;
    then the worked examples."""
    args = copy.deepcopy(DQN_EXAMPLES[0].args)
    got = call_student(dqn_target, *args, name="dqn_target")
    call = "dqn_target(reward, terminated, next_q_target, gamma) on the first example"
    if not isinstance(got, torch.Tensor | np.ndarray):
        raise CheckFailed(f"{call} returned {type(got).__name__} {got!r}; expected a torch tensor.\nHint: compute "
                          "with torch operations on the input tensors (+, *, .max, .gather, torch.minimum).")
    for k, key in enumerate(("reward", "terminated", "next_q_target")):
        if not torch.equal(DQN_EXAMPLES[0].args[k], args[k]):
            raise CheckFailed(f"{call} modified its input {key}.\nHint: avoid in-place operations (+=, .mul_(), "
                              "masked_fill_) on the inputs; build new tensors.")
    run_examples("dqn_target", dqn_target, DQN_EXAMPLES)


def _dqn(r, d, q, gamma):
    return r + gamma * (1 - d) * q.max(dim=1).values


_DQN_HINT = "y = r + γ(1 − terminated)·max_a′ Q(s′, a′; θ⁻), with no bootstrap where terminated = 1."
DQN_EXAMPLES = [
    # Four transitions; the third terminal, the fourth cut by the time limit (truncated, terminated = 0:
    # it bootstraps). max_a′ Q = [3, −1, 6, 10]; y = [1 + 0.9·3, 0 + 0.9·(−1), −1 (r alone), 1 + 0.9·10]
    Example((torch.tensor([1.0, 0.0, -1.0, 1.0]), torch.tensor([0.0, 0.0, 1.0, 0.0]),
             torch.tensor([[2.0, 3.0], [-1.0, -4.0], [5.0, 6.0], [10.0, 8.0]]), 0.9), [3.7, -0.9, -1.0, 10.0],
            hint=_DQN_HINT, atol=1e-5, mistakes={
                "the third transition is terminal (terminated = 1): its target is just r = −1; multiply the "
                "bootstrap by (1 − terminated).": lambda r, d, q, g: _dqn(r, 0 * d, q, g),
                "that bootstraps from the mean over actions; Q-learning's target takes the max over a′ "
                "(.max(dim=1).values).": lambda r, d, q, g: r + g * (1 - d) * q.mean(dim=1),
                "that is the min over actions; the target takes the max (.max(dim=1).values).":
                    lambda r, d, q, g: r + g * (1 - d) * q.min(dim=1).values,
                "did you leave out γ? y = r + γ(1 − terminated)·max_a′ Q(s′, a′; θ⁻).":
                    lambda r, d, q, g: _dqn(r, d, q, 1.0),
                "the fourth transition was only truncated (terminated = 0): a time limit does not make s′ "
                "terminal, so it must bootstrap. Use the terminated flag alone.":  # done = terminated or truncated
                    lambda r, d, q, g: torch.cat([_dqn(r, d, q, g)[:-1], r[-1:]]),
                "squeeze the last dimension (.squeeze(1) after .gather, or .reshape(-1)).":
                    lambda r, d, q, g: _dqn(r, d, q, g)[:, None],
                "a [B] tensor was combined with a [B, 1] one, and broadcasting made a [B, B] matrix; bring every "
                "term to shape [B] first (.reshape(-1) / .squeeze(1)).":
                    lambda r, d, q, g: r + g * (1 - d) * q.max(dim=1, keepdim=True).values,
                "reduce over the action dimension (dim=1) to get one value per transition.":
                    lambda r, d, q, g: r[:, None] + g * (1 - d[:, None]) * q,
                "return one target per transition: shape [4].": lambda r, d, q, g: _dqn(r, d, q, g).mean()}),
    # one transition, one action, γ = 1: y = 0.5 + 1·(−2) = −1.5
    Example((torch.tensor([0.5]), torch.tensor([0.0]), torch.tensor([[-2.0]]), 1.0), [-1.5], hint=_DQN_HINT,
            atol=1e-5),
]
check_dqn_target.examples = DQN_EXAMPLES  # their mistakes are tested as a list's are (tests/test_checks_lesson04.py)


def dqn_target_cases(rng: np.random.Generator) -> list[Case]:
    from rlcourse.dqn import dqn_target as reference

    cases = []
    for _ in range(60):
        B, A = int(rng.choice([1, 2, 5, 32])), int(rng.choice([1, 2, 3, 6]))
        reward, terminated = rng.normal(scale=2.0, size=B), (rng.random(B) < 0.3).astype(float)
        batch = [np.asarray(x, dtype=np.float32) for x in (reward, terminated, 5.0 * rng.normal(size=(B, A)))]
        gamma = float(rng.choice([0.0, 0.5, 0.9, 0.99, 1.0]))  # float32 tensors, as the agent passes them
        want = reference(*map(torch.tensor, batch), gamma).numpy().astype(np.float64)
        label = f"a random batch (B={B}, A={A}, {int(terminated.sum())} terminal)"

        def check(case: Case, out: Output, want=want, label=label) -> None:
            got = as_tensor(single(out), want.shape, label, or_array=True)  # the agents accept either
            spec.expect_close(got, want, label, atol=1e-4, rtol=1e-5)

        cases.append(Case(label, (*map(Tensor, batch), gamma), check))
    return cases


# --------------------------------------------------------------------------- td_loss


def _taken(q, a):
    return q.gather(1, a.view(-1, 1)).squeeze(1)


def _ell(d, loss):
    return torch.where(d.abs() <= 1, 0.5 * d**2, d.abs() - 0.5) if loss == "huber" else d**2


# Three transitions, two actions; Q(s, a) at the taken actions is [2.5, 0, 3], so the TD errors
# δ = Q − y are [0.5, −2, 3]: one inside Huber's quadratic zone, two outside.
_TD = (torch.tensor([[1.0, 2.5], [0.0, -1.0], [4.0, 3.0]]), torch.tensor([1, 0, 1]), torch.tensor([2.0, 2.0, 0.0]))
_TD_MISTAKES = {
    "that is the SUM over the batch; the loss is the mean over the B transitions (so the step size does not "
    "depend on the batch size).": lambda q, a, y, loss: _ell(_taken(q, a) - y, loss).sum(),
    "that uses every action's value; only the taken action's Q(s, a) has a target: pick it with "
    "q_values.gather(1, actions.view(-1, 1)).squeeze(1).": lambda q, a, y, loss: _ell(q - y[:, None], loss).mean(),
    "that uses max_a Q(s, a); the loss is on the value of the action actually taken, Q(s_t, a_t), picked by "
    "`actions`.": lambda q, a, y, loss: _ell(q.max(dim=1).values - y, loss).mean(),
    "you picked the other action in each row: gather along dim 1 at `actions`.":
        lambda q, a, y, loss: _ell(_taken(q, (a + 1) % q.shape[1]) - y, loss).mean(),
    "average the per-transition losses (.mean()).": lambda q, a, y, loss: _ell(_taken(q, a) - y, loss),
}
TD_EXAMPLES = [
    # Huber: ½·0.5² = 0.125, 2 − ½ = 1.5, 3 − ½ = 2.5 → mean 4.125/3 = 1.375
    Example((*_TD, "huber"), 1.375, atol=1e-5,
            hint="Huber (smooth L1, δ = 1): ½(Q − y)² where |Q − y| ≤ 1, |Q − y| − ½ elsewhere, averaged",
            mistakes={**_TD_MISTAKES, "that is the MSE loss, but loss='huber' was asked for.":
                      lambda q, a, y, loss: _ell(_taken(q, a) - y, "mse").mean()}),
    # MSE: 0.25 + 4 + 9 = 13.25 → mean 13.25/3 = 4.41667
    Example((*_TD, "mse"), 13.25 / 3, atol=1e-5, hint="mean of (Q(s, a) − y)² over the batch",
            mistakes={**_TD_MISTAKES, "that is the Huber loss, but loss='mse' was asked for.":
                      lambda q, a, y, loss: _ell(_taken(q, a) - y, "huber").mean(),
                      "that is half the squared error; the mse loss is mean((Q − y)²), as "
                      "torch.nn.functional.mse_loss.":
                      lambda q, a, y, loss: _ell(_taken(q, a) - y, loss).mean() / (2 if loss == "mse" else 1)}),
]
# d loss/d q_values at the taken actions, over B = 3: Huber clip(δ, −1, 1) = [0.5, −1, 1]; MSE 2δ = [1, −4, 6]
_TD_GRADS = {"huber": [[0.0, 0.5 / 3], [-1 / 3, 0.0], [0.0, 1 / 3]], "mse": [[0.0, 1 / 3], [-4 / 3, 0.0], [0.0, 2.0]]}


def check_td_loss(td_loss) -> None:
    """The worked examples; then, for both losses, a scalar tensor whose gradient reaches q_values (clipped to
    [−1, 1]/B for Huber) and not the targets."""
    run_examples("td_loss", td_loss, TD_EXAMPLES, quiet=True)
    for loss, want_grad in _TD_GRADS.items():
        q, actions, targets = (x.clone() for x in _TD)
        call = f"td_loss(q_values={q.tolist()}, actions={actions.tolist()}, targets={targets.tolist()}, loss={loss!r})"
        value = call_student(td_loss, q.requires_grad_(), actions, targets, loss=loss, name="td_loss")
        if not isinstance(value, torch.Tensor):
            raise CheckFailed(f"{call} returned {type(value).__name__} {value!r}; expected a scalar torch tensor.\n"
                              "Hint: the optimiser needs a tensor to call .backward() on; do not use .item() "
                              "or float() inside the loss.")
        if not value.requires_grad or value.grad_fn is None:
            raise CheckFailed(f"{call} returned a loss with no gradient.\nHint: compute it with torch operations on "
                              "q_values (no .detach(), .numpy(), .item() or torch.tensor(...) of the values on the "
                              "way).")
        expect_near(torch.autograd.grad(value, q)[0].numpy(), want_grad, inputs=call, atol=1e-6, rtol=1e-5,
                    what="the gradient d loss / d q_values of td_loss",
                    hint="only the taken actions' entries may get a gradient; for Huber it is clip(Q − y, −1, 1)/B.")
        if targets.requires_grad:
            raise CheckFailed(f"{call} changed targets to require gradients.\nHint: the targets are constants.")
    passed("td_loss: mean Huber and MSE of the taken actions' TD errors, gradient clipped to [−1, 1]/B for Huber")


check_td_loss.examples = TD_EXAMPLES


def td_loss_cases(rng: np.random.Generator) -> list[Case]:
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
        want, want_grad = float(value.detach()), torch.autograd.grad(value, q)[0].double().numpy()
        label = f"a random batch (B={B}, A={A}, loss={loss!r})"

        def check(case: Case, out: Output, want=want, want_grad=want_grad, label=label) -> None:
            if not math.isclose(float(as_tensor(single(out), (), f"{label}: the loss (a scalar tensor)")), want,
                                rel_tol=1e-5, abs_tol=1e-6):
                raise Mismatch(f"{label}: the loss value is wrong")
            if len(out.grads) != 1 or out.grads[0] is None:
                raise Mismatch(f"{label}: no gradient reaches q_values (compute the loss with torch operations)")
            spec.expect_close(as_tensor(out.grads[0], want_grad.shape, f"{label}: the gradient"), want_grad,
                              f"{label}: the gradient with respect to q_values", atol=1e-6, rtol=1e-4)

        args = (Tensor(q_values, requires_grad=True), Tensor(actions, "int64"), Tensor(targets))
        cases.append(Case(label, args, check, kwargs={"loss": loss}, grads=(0,)))
    return cases


# --------------------------------------------------------------------------- soft_update

_IN_PLACE = ("Hint: update them in place (p_target.mul_(1 − tau).add_(tau * p_online), or .lerp_, or .copy_), so "
             "that everything holding the target network sees the new values.")


def _soft_verdict(target: list, online: list, before: tuple[list, list], tau: float, grad: bool, what: str) -> None:
    """Mismatch unless the target's parameters (values, requires_grad), after the call, are
    τθ + (1 − τ)θ⁻ of their values ``before`` and still require grad as they did (``grad``), and the
    online network's are unchanged: for the visible check's networks and a hidden case's alike."""
    old_target, old_online = before
    if not all(np.array_equal(v, w) for (v, _), w in zip(online, old_online, strict=True)):
        raise Mismatch(f"{what} changed the online network.\nHint: only the target network is updated; read the "
                       "online parameters, write the target's.")

    def near(rate):
        return all(np.allclose(v, rate * o + (1 - rate) * t, atol=1e-6, rtol=1e-5)
                   for (v, _), t, o in zip(target, old_target, old_online, strict=True))

    if not near(tau):
        hint = "θ⁻ ← τ·θ + (1 − τ)·θ⁻ for every parameter pair, in place."
        if tau != 0.5 and near(1 - tau):
            hint = "the weights are swapped: τ multiplies the ONLINE parameters θ, (1 − τ) the target's θ⁻."
        elif tau > 0 and near(0.0):
            hint = ("the target network did not change: update the parameters of the module you were given, in "
                    "place; rebinding a local name (target_net = ...) changes nothing for the caller.")
        raise Mismatch(f"{what}: the target network after the update is wrong.\nHint: {hint}")
    if any(g != grad for _, g in target):
        raise Mismatch(f"{what} replaced the target network's parameters (they no longer require grad).\n{_IN_PLACE}"
                       if grad else f"{what} attached the target network to the autograd graph (requires_grad or "
                       "grad_fn on its parameters).\nHint: wrap the update in `with torch.no_grad():`.")


def check_soft_update(soft_update) -> None:
    """θ⁻ ← τθ + (1 − τ)θ⁻ in place, for every parameter; τ = 1 copies, τ = 0 keeps; the online
    network untouched; no autograd graph attached to the target network."""
    name = "soft_update"
    before = [np.zeros((2, 3)), np.full(3, 4.0)], [np.arange(6.0).reshape(2, 3), np.full(3, -4.0)]
    # τ = 0.25: weights 0.25·[0..5], biases 0.25·(−4) + 0.75·4 = 2; τ = 1: the online's; τ = 0: the target's
    for tau in (0.25, 1.0, 0.0):
        target, online = params_module(before[0], requires_grad=False), params_module(before[1], requires_grad=True)
        ids = [id(p) for p in target.parameters()]
        call = (f"{name}(target_net (weights 0, biases 4), online_net (weights [[0, 1, 2], [3, 4, 5]], biases −4), "
                f"tau={tau:g})")
        call_student(soft_update, target, online, tau, name=name)
        if [id(p) for p in target.parameters()] != ids:
            raise CheckFailed(f"{call} replaced the target network's parameters.\n{_IN_PLACE}")
        try:
            _soft_verdict(*([(p.detach().double().numpy(), p.requires_grad or p.grad_fn is not None)
                             for p in net.parameters()] for net in (target, online)), before, tau, False, call)
        except Mismatch as exc:
            raise CheckFailed(str(exc)) from None
    passed(f"{name}: θ⁻ ← τθ + (1 − τ)θ⁻ in place, τ = 1 copies, τ = 0 keeps, online net untouched")


def soft_update_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    taus = [0.0, 1.0, 0.005, 0.1, 0.5, 0.9]
    for k in range(40):
        shapes = [tuple(int(n) for n in rng.integers(1, 6, size=int(rng.integers(1, 3))))
                  for _ in range(int(rng.integers(1, 5)))]
        # float32 values, as the sandbox's tensors hold them
        before = tuple([rng.normal(size=s).astype(np.float32).astype(np.float64) for s in shapes] for _ in range(2))
        tau = taus[k] if k < len(taus) else float(rng.uniform(0.0, 1.0))
        grad = k % 3 == 2  # a target made by deep-copying the online net keeps requires_grad
        label = (f"{len(shapes)} parameter tensors, tau={tau:g}" if k < len(taus) else
                 f"{len(shapes)} parameter tensors, a random tau") + (", a target that requires grad" if grad else "")

        def check(case: Case, out: Output, before=before, tau=tau, grad=grad, label=label) -> None:
            single(out)  # Mismatch if it raised
            if len(out.after) != 2 or not all(isinstance(v, spec.ModuleValue) and len(v.parameters) == len(before[0])
                                              for v in out.after):
                raise Mismatch(f"{label}: the parameters could not be read back")
            _soft_verdict(*([(as_tensor(p, w.shape, f"{label}: a parameter"), p.requires_grad)
                             for p, w in zip(v.parameters, before[0], strict=True)] for v in out.after),
                          before, tau, grad, label)
            if not all(out.after[0].kept):
                raise Mismatch(f"{label}: soft_update replaced the target network's parameters.\n{_IN_PLACE}")

        modules = (spec.Module(tuple(Tensor(p, requires_grad=grad) for p in before[0])),
                   spec.Module(tuple(Tensor(p, requires_grad=True) for p in before[1])))
        cases.append(Case(label, (*modules, tau), check, report=(0, 1)))
    return cases


# --------------------------------------------------------------------------- linear_schedule

_DURATION_0 = "with duration 0 there is no decay: return `end` (and do not divide by zero)."
_SCHEDULE = "ε = start + (end − start)·min(1, step/duration)."
SCHEDULE_EXAMPLES = [
    Example((1.0, 0.05, 100, 0), 1.0, hint=_SCHEDULE, atol=1e-9),             # step 0: start
    # half way: 1 + (0.05 − 1)·50/100 = 1 − 0.475 = 0.525
    Example((1.0, 0.05, 100, 50), 0.525, hint=_SCHEDULE, atol=1e-9,
            mistakes={"use true division, step / duration (step // duration is 0 until the end).":
                      lambda start, end, duration, step: start + (end - start) * min(1, step // duration)
                      if duration else end}),
    Example((1.0, 0.05, 100, 100), 0.05, hint=_SCHEDULE, atol=1e-9),          # the end of the decay: end
    Example((1.0, 0.05, 100, 250), 0.05, atol=1e-9,                           # after it: still end
            hint="after `duration` steps ε stays at `end`: clip the fraction step/duration at 1."),
    Example((0.0, 1.0, 4, 1), 0.25, hint=_SCHEDULE, atol=1e-9),               # increasing: 0 + 1·1/4
    Example((0.5, 0.1, 0, 0), 0.1, hint=_DURATION_0, atol=1e-9),              # no decay at all: end at once
    Example((0.5, 0.1, 0, 7), 0.1, hint=_DURATION_0, atol=1e-9),
]


def schedule_cases(rng: np.random.Generator) -> list[Case]:
    from rlcourse.dqn import linear_schedule as reference

    def u(low: float = 0.0, high: float = 1.0) -> float:
        return float(rng.uniform(low, high))

    # The edge cases: the steps around the start, the middle and the end of a decay, far after it;
    # an increasing schedule, start == end, duration 0 (at and after step 0), duration 1.
    start, end, duration = u(0.5), u(0.0, 0.1), 2 * int(rng.integers(100, 5_001))
    half, same, increasing = duration // 2, u(), int(rng.integers(2, 50))
    grid = [(start, end, duration, s) for s in (0, 1, half - 1, half, duration - 1, duration, duration + 1,
                                                50 * duration)]
    grid += [(u(0.0, 0.5), u(0.5), increasing, int(rng.integers(1, increasing))),
             (same, same, int(rng.integers(2, 500)), int(rng.integers(0, 1_000))), (u(), u(), 0, 0),
             (u(), u(), 0, int(rng.integers(1, 100))), (u(), u(), 1, 1)]
    grid += [(u(), u(), d, int(rng.integers(0, 2 * d + 1))) for d in (int(rng.choice([0, 1, 7, 100, 10_000]))
                                                                      for _ in range(30))]
    kinds: dict[str, list] = {}
    for args in grid:
        label = "during the decay" if args[3] < args[2] else "after the decay" + " (duration 0)" * (args[2] == 0)
        kinds.setdefault(label, []).append(args)
    return [case for label, inputs in kinds.items() for case in same_as(reference, inputs, label, 1e-12, 1e-9)]


QUESTIONS = [
    GradedQuestion("test_sample_batch", "sample_batch", sample_cases, final=_sample_final,
                   reference="ReplayBuffer", visible=check_sample_batch),
    # r + γ(1 − d)·x with one critic, as DDPG and TD3 without clipping compute it
    GradedQuestion("test_dqn_target", "dqn_target", dqn_target_cases,
                   withhold=("rlcourse.ddpg:ddpg_target", "rlcourse.td3:_single_critic_target"),
                   visible=check_dqn_target),
    GradedQuestion("test_td_loss", "td_loss", td_loss_cases, visible=check_td_loss),
    GradedQuestion("test_soft_update", "soft_update", soft_update_cases, visible=check_soft_update),
    GradedQuestion("test_linear_schedule", "linear_schedule", schedule_cases, visible=SCHEDULE_EXAMPLES),
]
