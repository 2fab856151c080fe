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
"""

from __future__ import annotations

import numpy as np

import rlcourse.pg as ref
from autograder.spec import (
    Case,
    GradedQuestion,
    Mismatch,
    Output,
    Tensor,
    TensorValue,
    as_array,
    as_tensor,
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


QUESTIONS = [
    # returns-to-go of one episode, which the plots of value estimates use
    GradedQuestion("test_discounted_returns", "discounted_returns", returns_cases,
                   withhold=("rlcourse.common.evaluation:discounted_returns_to_go",),
                   visible=checks.check_discounted_returns),
    GradedQuestion("test_gae", "gae", gae_cases, visible=checks.check_gae),
    GradedQuestion("test_reinforce_loss", "reinforce_loss", reinforce_cases, visible=checks.check_reinforce_loss),
]
