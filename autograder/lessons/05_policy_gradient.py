"""Hidden grading of lesson 05 (the source notebook's hidden tests run these cases).

Every input is drawn from the generator each ``cases`` function is given (the course
secret's), so the public spec does not tell which inputs a class is graded on.

* ``discounted_returns`` and ``gae`` are numpy functions: random rollouts, 1-D and time-major
  [T, N], terminations and truncations anywhere (both at once too), flags as bools or as 0/1
  floats or integers, next values per step or one scalar, γ and λ at 0 and 1, compared with
  rlcourse.pg; the inputs must come back unchanged.
* ``reinforce_loss`` takes torch tensors and what counts is its gradient: it gets float64
  tensors (``log_probs`` and ``baseline`` requiring grad), and the sandbox sends back the loss,
  d loss/d log_probs and d loss/d baseline (must be none or zero: the baseline is detached),
  compared with rlcourse.pg.reinforce_loss's on the same inputs.
* ``ppo_clip_loss`` (the PPO part) takes float32 or float64 tensors and returns (loss, clip
  fraction), compared with rlcourse.ppo.ppo_clip_loss's: random batches, ratios from nearly 1
  to far outside [1 − ε, 1 + ε] (never within 1e-3 of an edge, so rounding cannot move a sample
  across it), ε from 0.1 to 0.3, advantages of both signs. Whether gradient flows is read
  from the returned loss's ``requires_grad``: in most cases only ``log_prob`` requires grad (the
  loss must), in the others only ``old_log_prob`` or only ``advantages`` does (the loss must
  not: both are constants of the update). The sandbox's ``Case.grads`` differentiates a tensor
  result only, not the loss inside a tuple, hence the flag.
* ``approx_kl``: random log-probabilities a policy update apart, ``log_prob`` requiring grad as
  in training; a plain number (or a tensor without grad) equal to rlcourse.ppo.approx_kl's.
"""

from __future__ import annotations

import numpy as np

import rlcourse.pg as ref
import rlcourse.ppo as ppo_ref
from autograder.spec import (
    Case,
    GradedQuestion,
    Mismatch,
    Output,
    Tensor,
    TensorValue,
    as_array,
    as_number,
    as_tensor,
    describe,
    expect_close,
    single,
    unchanged,
)
from rlcourse.checks import lesson05 as checks

_GAMMAS = [0.0, 0.5, 0.9, 0.99, 1.0]
_FLAG_KINDS = (np.bool_, np.float64, np.int64)   # terminated/truncated as bools or 0/1 numbers


def _flag_pair(rng: np.random.Generator, shape, p_term: float, p_trunc: float, k: int) -> tuple[np.ndarray, ...]:
    """(terminated, truncated), of one kind; every fifth rollout never has both at one step."""
    terminated, truncated = rng.random(shape) < p_term, rng.random(shape) < p_trunc
    if k % 5 == 0:  # the usual case: a step cannot be both
        truncated &= ~terminated
    kind = _FLAG_KINDS[(k // 3) % 3]  # with _shape's k % 3, every kind in [T] and in [T, N]
    return terminated.astype(kind), truncated.astype(kind)


def _shape(rng: np.random.Generator, k: int) -> tuple[int, ...]:
    """[T] or, every third rollout, [T, N]; T from one step to a long rollout."""
    T = int(rng.choice([1, 2, int(rng.integers(3, 20)), int(rng.integers(20, 65))]))
    return (T,) if k % 3 else (T, int(rng.integers(1, 9)))


def _numpy_case(label: str, args: tuple, kwargs: dict, want: np.ndarray) -> Case:
    originals = [np.copy(a) for a in args if isinstance(a, np.ndarray)]
    report = tuple(i for i, a in enumerate(args) if isinstance(a, np.ndarray))

    def check(case: Case, out: Output) -> None:
        got = as_array(single(out), want.shape, label)
        unchanged(out, originals, f"{label}:")
        expect_close(got, want, label, atol=1e-8, rtol=1e-8)

    return Case(label, args, check, kwargs=kwargs, report=report)


# --------------------------------------------------------------------------- discounted_returns


def returns_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(100):
        shape = _shape(rng, k)
        rewards = rng.normal(scale=float(rng.choice([0.1, 1.0, 10.0])), size=shape)
        terminated, truncated = _flag_pair(rng, shape, float(rng.choice([0.0, 0.1, 0.4])),
                                           float(rng.choice([0.0, 0.1, 0.3])), k)
        gamma = float(rng.choice(_GAMMAS))
        kwargs: dict = {}
        if k % 4:  # next values: V(s_{t+1}) per step, or one scalar for every cut
            kwargs["next_values"] = (rng.normal(scale=5.0, size=shape) if k % 4 != 3
                                     else float(rng.normal(scale=5.0)))
        want = ref.discounted_returns(rewards, terminated, truncated, gamma, **kwargs)
        what = ("[T, N]" if len(shape) == 2 else "[T]") + (", next values" if kwargs else "")
        label = (f"a random rollout ({what}, {int(np.sum(terminated))} terminations, {int(np.sum(truncated))} "
                 f"truncations, gamma={gamma:g})")
        cases.append(_numpy_case(label, (rewards, terminated, truncated, gamma), kwargs, want))
    # CartPole-like: reward 1 per step, three episodes of random lengths back to back
    ends = np.cumsum(rng.integers(5, 40, size=3)) - 1
    T = int(ends[-1]) + 1
    terminated = np.zeros(T, dtype=bool)
    terminated[ends] = True
    args = (np.ones(T), terminated, np.zeros(T, dtype=bool), 0.99)
    cases.append(_numpy_case("three CartPole episodes", args, {}, ref.discounted_returns(*args)))
    # The same, each episode cut by a time limit; the second limit came as that episode ended
    limit = int(rng.integers(5, 16))
    T = 3 * limit
    truncated = np.zeros(T, dtype=bool)
    truncated[[limit - 1, 2 * limit - 1, T - 1]] = True
    terminated = np.zeros(T, dtype=bool)
    terminated[2 * limit - 1] = True  # terminated wins
    low = float(rng.uniform(20.0, 60.0))
    next_values = np.linspace(low, low + float(rng.uniform(10.0, 40.0)), T)
    args = (np.ones(T), terminated, truncated, 0.99)
    cases.append(_numpy_case("three episodes cut by a time limit", args, {"next_values": next_values},
                             ref.discounted_returns(*args, next_values=next_values)))
    # Hand-picked flags (0/1 integers): a cut at t = 0 bootstraps and does not leak into the
    # next episode; at t = 1 both flags are set and terminated wins.
    args = (rng.normal(scale=2.0, size=4), np.array([0, 1, 0, 1]), np.array([1, 1, 0, 0]),
            float(rng.uniform(0.3, 1.0)))
    next_values = rng.normal(scale=5.0, size=4)
    cases.append(_numpy_case("a cut at t = 0, both flags at t = 1", args, {"next_values": next_values},
                             ref.discounted_returns(*args, next_values=next_values)))
    return cases


# --------------------------------------------------------------------------- gae


def gae_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(80):
        shape = _shape(rng, k)
        rewards = rng.normal(size=shape)
        values = rng.normal(scale=3.0, size=shape)
        next_values = rng.normal(scale=3.0, size=shape)
        terminated, truncated = _flag_pair(rng, shape, float(rng.choice([0.0, 0.1, 0.3])),
                                           float(rng.choice([0.0, 0.1, 0.3])), k)
        gamma, lam = float(rng.choice(_GAMMAS)), float(rng.choice([0.0, 0.5, 0.9, 0.95, 1.0]))
        args = (rewards, values, next_values, terminated, truncated, gamma, lam)
        want = ref.gae(*args)
        label = (f"a random rollout ({'[T, N]' if len(shape) == 2 else '[T]'}, {int(np.sum(terminated))} "
                 f"terminations, {int(np.sum(truncated))} truncations, gamma={gamma:g}, lam={lam:g})")
        cases.append(_numpy_case(label, args, {}, want))
    # A rollout whose episodes are only cut by time limits: bootstraps every time.
    T = int(rng.integers(8, 30))
    truncated = np.zeros(T, dtype=bool)
    truncated[rng.choice(T - 1, size=2, replace=False)] = True
    args = (rng.normal(size=T), rng.normal(scale=3.0, size=T), rng.normal(scale=3.0, size=T),
            np.zeros(T, dtype=bool), truncated, float(rng.uniform(0.8, 1.0)), float(rng.uniform(0.8, 1.0)))
    cases.append(_numpy_case("episodes cut only by time limits", args, {}, ref.gae(*args)))
    return cases


# --------------------------------------------------------------------------- reinforce_loss


def _grad(value, shape, what: str) -> np.ndarray | None:
    if value is None:
        return None
    return as_tensor(value, shape, what)


def reinforce_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(60):
        B = int(rng.choice([2, 3, int(rng.integers(4, 20)), int(rng.integers(20, 300))]))
        log_probs = -rng.exponential(scale=1.0, size=B)
        returns = rng.normal(loc=float(rng.choice([0.0, 20.0])), scale=float(rng.choice([0.5, 5.0])), size=B)
        baseline = rng.normal(scale=5.0, size=B) if k % 3 else None
        normalize = bool(k % 4 == 1 or k % 4 == 2)
        import torch

        lp = torch.tensor(log_probs, requires_grad=True)
        loss = ref.reinforce_loss(lp, torch.tensor(returns), None if baseline is None else torch.tensor(baseline),
                                  normalize_weights=normalize)
        loss.backward()
        want_loss, want_grad = float(loss.detach()), lp.grad.numpy().copy()
        label = (f"a random batch (B={B}, {'a baseline' if baseline is not None else 'no baseline'}, "
                 f"normalize_weights={normalize})")

        def check(case: Case, out: Output, want_loss=want_loss, want_grad=want_grad, label=label, B=B) -> None:
            loss_value = single(out)
            if not isinstance(loss_value, TensorValue):
                raise Mismatch(f"{label}: the loss must be a scalar torch tensor")
            got = float(as_tensor(loss_value, (), f"{label}: the loss"))
            grad_lp, grad_b = (out.grads + [None, None])[:2]
            if not np.isclose(got, want_loss, rtol=1e-5, atol=1e-6):
                raise Mismatch(f"{label}: the loss value is wrong")
            grad = _grad(grad_lp, (B,), f"{label}: d loss/d log_probs")
            if grad is None:
                raise Mismatch(f"{label}: no gradient reached log_probs")
            expect_close(grad, want_grad, f"{label}: d loss/d log_probs", rtol=1e-5, atol=1e-7)
            base = _grad(grad_b, (B,), f"{label}: d loss/d baseline")
            if base is not None and np.any(base != 0):
                raise Mismatch(f"{label}: the loss sends gradient into the baseline (detach it)")

        kwargs = {"normalize_weights": normalize}
        args = (Tensor(log_probs, "float64", requires_grad=True), Tensor(returns, "float64"),
                None if baseline is None else Tensor(baseline, "float64", requires_grad=True))
        cases.append(Case(label, args, check, kwargs=kwargs, grads=(0,) if baseline is None else (0, 2)))
    return cases


# --------------------------------------------------------------------------- ppo_clip_loss

_GRAD_INPUTS = ("log_prob", "log_prob", "old_log_prob", "advantages")  # which input requires grad, by k % 4


def _old_log_probs(rng: np.random.Generator, B: int) -> np.ndarray:
    """log π_old(a_t|s_t) of B sampled actions."""
    return np.log(rng.uniform(0.02, 1.0, size=B))


def _log_ratios(rng: np.random.Generator, B: int, scale: float, clip: float) -> np.ndarray:
    """log r_t of one update, each r_t at least 1e-3 away from 1 ± ε (nudged by 1% where not)."""
    log_ratio = rng.normal(scale=scale, size=B)
    near = np.abs(np.abs(np.exp(log_ratio) - 1.0) - clip) < 1e-3
    log_ratio[near] += 0.01
    return log_ratio


def _torch(values: np.ndarray, dtype: str):
    import torch

    return torch.tensor(values, dtype=getattr(torch, dtype))


def _share(value, what: str) -> float:
    """The clip fraction: a number, or the value of a one-element tensor."""
    if isinstance(value, TensorValue):
        if value.array.size != 1:
            raise Mismatch(f"{what}: a tensor of {value.array.size} values, expected one number")
        return float(as_array(value.array.reshape(()), (), what))
    return as_number(value, what)


def _ppo_case(label: str, old: np.ndarray, log_ratio: np.ndarray, advantages: np.ndarray, clip: float,
              dtype: str, with_grad: str) -> Case:
    log_prob = old + log_ratio
    new_log_prob = _torch(log_prob, dtype).requires_grad_()
    want_loss, want_fraction = ppo_ref.ppo_clip_loss(new_log_prob, _torch(old, dtype), _torch(advantages, dtype), clip)
    (want_grad,) = _autograd(want_loss, new_log_prob)
    want_loss, want_grad = float(want_loss), want_grad.double().numpy()
    rtol, atol = (1e-7, 1e-9) if dtype == "float64" else (1e-5, 1e-6)

    def check(case: Case, out: Output) -> None:
        value = single(out)
        if not isinstance(value, list) or len(value) != 2:
            raise Mismatch(f"returned {describe(value)}, expected two values (loss, clip_fraction)")
        loss, fraction = value
        if not isinstance(loss, TensorValue):
            raise Mismatch(f"the loss must be a scalar torch tensor, got {describe(loss)}")
        got = float(as_tensor(loss, (), "the loss"))
        if not np.isclose(got, want_loss, rtol=rtol, atol=atol):
            raise Mismatch("the loss value is wrong")
        if abs(_share(fraction, "the clip fraction") - want_fraction) > 1e-6:  # k/B, in float32 or float64
            raise Mismatch("the clip fraction is wrong")
        if with_grad == "log_prob" and not loss.requires_grad:
            raise Mismatch("no gradient reaches log_prob")
        if with_grad == "log_prob":  # zero exactly where the clip is active and the min takes it
            grad = out.grads[0] if len(out.grads) == 1 else None
            if grad is None:
                raise Mismatch("no gradient reaches log_prob")
            expect_close(as_tensor(grad, want_grad.shape, "d loss / d log_prob"), want_grad,
                         "the gradient with respect to log_prob", atol=atol, rtol=rtol)
        if with_grad != "log_prob" and loss.requires_grad:
            raise Mismatch(f"the loss sends gradient into {with_grad} (a constant of the update: detach it)")

    args = (Tensor(log_prob, dtype, requires_grad=with_grad == "log_prob"),
            Tensor(old, dtype, requires_grad=with_grad == "old_log_prob"),
            Tensor(advantages, dtype, requires_grad=with_grad == "advantages"), clip)
    grads = {"grads": (0,), "grads_of": (0,)} if with_grad == "log_prob" else {}
    return Case(f"{label} ({dtype}, {with_grad} requires grad)", args, check, **grads)


def _autograd(output, *inputs):
    import torch

    return torch.autograd.grad(output, inputs)


def ppo_clip_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(80):
        B = int(rng.choice([1, 2, int(rng.integers(3, 20)), int(rng.integers(20, 300))]))
        clip = float(rng.choice([0.1, 0.2, 0.3]))
        scale = float(rng.choice([0.02, 0.2, 0.6]))   # from nearly on-policy to far outside the clip range
        advantages = rng.normal(loc=float(rng.choice([0.0, 1.0])), scale=float(rng.choice([0.5, 3.0])), size=B)
        if k % 7 == 3:  # every sample on one side: only the gains of one sign are clipped
            advantages = np.abs(advantages) * float(rng.choice([-1.0, 1.0]))
        label = f"a random batch (B={B}, ε={clip:g}, log-ratio scale {scale:g})"
        cases.append(_ppo_case(label, _old_log_probs(rng, B), _log_ratios(rng, B, scale, clip), advantages, clip,
                               "float64" if k % 2 else "float32", _GRAD_INPUTS[k % 4]))
    # The first minibatch of an update: π_θ = π_old, every ratio exactly 1, nothing clipped.
    B = int(rng.integers(10, 100))
    for with_grad in ("log_prob", "old_log_prob"):
        cases.append(_ppo_case("the first minibatch of an update (every ratio 1)", _old_log_probs(rng, B),
                               np.zeros(B), rng.normal(size=B), 0.2, "float32", with_grad))
    # A policy that moved far: ratios up to e^±3, where only the min keeps a bad move in the loss.
    B = int(rng.integers(10, 100))
    cases.append(_ppo_case("ratios far outside the clip range", _old_log_probs(rng, B),
                           _log_ratios(rng, B, 1.5, 0.2), rng.normal(scale=2.0, size=B), 0.2, "float64", "log_prob"))
    return cases


# --------------------------------------------------------------------------- approx_kl


def approx_kl_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(40):
        B = int(rng.choice([1, 2, int(rng.integers(3, 20)), int(rng.integers(20, 300))]))
        scale = float(rng.choice([0.01, 0.1, 0.5, 1.0]))
        old = _old_log_probs(rng, B)
        log_prob = old + rng.normal(scale=scale, size=B) if k else old.copy()  # the first: the same policy
        dtype = "float64" if k % 2 else "float32"
        want = ppo_ref.approx_kl(_torch(log_prob, dtype), _torch(old, dtype))
        rtol, atol = (1e-7, 1e-10) if dtype == "float64" else (1e-4, 1e-6)
        label = (f"a random batch (B={B}, log-ratio scale {scale:g}, {dtype})" if k
                 else f"the same policy twice (B={B}, {dtype})")

        def check(case: Case, out: Output, want=want, rtol=rtol, atol=atol) -> None:
            value = single(out)
            if isinstance(value, TensorValue) and value.requires_grad:
                raise Mismatch("the estimate requires grad; return a plain number")
            if not np.isclose(_share(value, "the estimate"), want, rtol=rtol, atol=atol):
                raise Mismatch("the estimate is wrong")

        args = (Tensor(log_prob, dtype, requires_grad=k % 3 != 2), Tensor(old, dtype))
        cases.append(Case(label, args, check))
    return cases


QUESTIONS = [
    # returns-to-go of one episode, which the plots of value estimates use
    GradedQuestion("test_discounted_returns", "discounted_returns", returns_cases,
                   withhold=("rlcourse.common.evaluation:discounted_returns_to_go",),
                   visible=checks.check_discounted_returns),
    GradedQuestion("test_gae", "gae", gae_cases, visible=checks.check_gae),
    GradedQuestion("test_reinforce_loss", "reinforce_loss", reinforce_cases, visible=checks.check_reinforce_loss),
    GradedQuestion("test_ppo_clip_loss", "ppo_clip_loss", ppo_clip_cases, visible=checks.check_ppo_clip_loss),
    GradedQuestion("test_approx_kl", "approx_kl", approx_kl_cases, visible=checks.check_approx_kl),
]
