"""Hidden grading of lesson 05 (the inputs of the source notebook's hidden tests, and more).

* ``discounted_returns`` and ``gae`` are numpy functions: random rollouts, 1-D and time-major
  [T, N], terminations and truncations anywhere (both at once too), bools or 0/1 floats, next
  values per step or one scalar, γ and λ at 0 and 1, compared with rlcourse.pg; the inputs must
  come back unchanged.
* ``reinforce_loss`` takes torch tensors and what counts is its gradient: the grader calls
  ``grader_reinforce_loss``, the plain-data wrapper that
  ``rlcourse.checks.lesson05.expose_to_grader`` defines in the notebook's setup cell. It returns
  the loss, d loss/d log_probs and d loss/d baseline (must be none or zero: the baseline is
  detached), compared with rlcourse.pg.reinforce_loss's on the same float64 inputs.
"""

from __future__ import annotations

import numpy as np

import rlcourse.pg as ref
from autograder.spec import (
    Case,
    GradedQuestion,
    Mismatch,
    Output,
    Rejected,
    as_array,
    as_number,
    expect_close,
    single,
    unchanged,
)

_GAMMAS = [0.0, 0.5, 0.9, 0.99, 1.0]


def _flags(rng: np.random.Generator, shape, p: float, as_bool: bool) -> np.ndarray:
    flags = rng.random(shape) < p
    return flags if as_bool else flags.astype(np.float64)


def _shape(rng: np.random.Generator, k: int) -> tuple[int, ...]:
    T = int(rng.choice([1, 2, 5, 17, 64]))
    return (T,) if k % 3 else (T, int(rng.choice([1, 3, 8])))


def _numpy_case(label: str, args: tuple, kwargs: dict, want: np.ndarray) -> Case:
    originals = [np.copy(a) for a in args if isinstance(a, np.ndarray)]
    report = tuple(i for i, a in enumerate(args) if isinstance(a, np.ndarray))

    def check(case: Case, out: Output) -> None:
        got = as_array(single(out), want.shape, label)
        unchanged(out, originals, f"{label}:")
        expect_close(got, want, label, atol=1e-8, rtol=1e-8)

    return Case(label, args, check, kwargs=kwargs, report=report)


# --------------------------------------------------------------------------- discounted_returns


def returns_cases() -> list[Case]:
    rng = np.random.default_rng(20240501)
    cases = []
    for k in range(100):
        shape = _shape(rng, k)
        rewards = rng.normal(scale=float(rng.choice([0.1, 1.0, 10.0])), size=shape)
        terminated = _flags(rng, shape, float(rng.choice([0.0, 0.1, 0.4])), as_bool=k % 2 == 0)
        truncated = _flags(rng, shape, float(rng.choice([0.0, 0.1, 0.3])), as_bool=k % 2 == 0)
        if k % 5 == 0:  # the usual case: a step cannot be both
            truncated = truncated * (1 - terminated) if k % 2 else truncated & ~terminated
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
    # CartPole-like: reward 1 per step, episodes back to back; then the same cut by a 10-step limit
    terminated = np.zeros(30, dtype=bool)
    terminated[[9, 21, 29]] = True
    cases.append(_numpy_case("three CartPole episodes", (np.ones(30), terminated, np.zeros(30, dtype=bool), 0.99),
                             {}, ref.discounted_returns(np.ones(30), terminated, np.zeros(30, dtype=bool), 0.99)))
    truncated = np.zeros(30, dtype=bool)
    truncated[[9, 19, 29]] = True
    terminated = np.zeros(30, dtype=bool)
    terminated[[19]] = True  # the limit came as that episode ended: terminated wins
    next_values = np.linspace(50.0, 80.0, 30)
    args = (np.ones(30), terminated, truncated, 0.99)
    cases.append(_numpy_case("three episodes cut by a 10-step time limit", args, {"next_values": next_values},
                             ref.discounted_returns(*args, next_values=next_values)))
    return cases


# --------------------------------------------------------------------------- gae


def gae_cases() -> list[Case]:
    rng = np.random.default_rng(20240502)
    cases = []
    for k in range(80):
        shape = _shape(rng, k)
        rewards = rng.normal(size=shape)
        values = rng.normal(scale=3.0, size=shape)
        next_values = rng.normal(scale=3.0, size=shape)
        terminated = _flags(rng, shape, float(rng.choice([0.0, 0.1, 0.3])), as_bool=k % 2 == 0)
        truncated = _flags(rng, shape, float(rng.choice([0.0, 0.1, 0.3])), as_bool=k % 2 == 0)
        if k % 5 == 0:  # the usual case: a step cannot be both
            truncated = truncated * (1 - terminated) if k % 2 else truncated & ~terminated
        gamma, lam = float(rng.choice(_GAMMAS)), float(rng.choice([0.0, 0.5, 0.9, 0.95, 1.0]))
        args = (rewards, values, next_values, terminated, truncated, gamma, lam)
        want = ref.gae(*args)
        label = (f"a random rollout ({'[T, N]' if len(shape) == 2 else '[T]'}, {int(np.sum(terminated))} "
                 f"terminations, {int(np.sum(truncated))} truncations, gamma={gamma:g}, lam={lam:g})")
        cases.append(_numpy_case(label, args, {}, want))
    # A rollout whose episodes are only cut by time limits: bootstraps every time.
    T = 12
    truncated = np.zeros(T, dtype=bool)
    truncated[[3, 7]] = True
    args = (np.ones(T), np.full(T, 5.0), np.full(T, 6.0), np.zeros(T, dtype=bool), truncated, 0.9, 0.95)
    cases.append(_numpy_case("episodes cut only by time limits", args, {}, ref.gae(*args)))
    return cases


# --------------------------------------------------------------------------- reinforce_loss


def _grad(value, shape, what: str) -> np.ndarray | None:
    if value is None:
        return None
    return as_array(value, shape, what)


def reinforce_cases() -> list[Case]:
    rng = np.random.default_rng(20240503)
    cases = []
    for k in range(60):
        B = int(rng.choice([2, 3, 8, 50, 257]))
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
            value = single(out)
            if not isinstance(value, list) or len(value) != 3:
                raise Mismatch(f"{label}: no loss came back")
            loss_value, grad_lp, grad_b = value
            if isinstance(loss_value, Rejected):
                raise Mismatch(f"{label}: the loss must be a scalar torch tensor")
            got = as_number(loss_value, f"{label}: the loss")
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
        cases.append(Case(label, (log_probs, returns, baseline), check, kwargs=kwargs))
    return cases


QUESTIONS = [
    # returns-to-go of one episode, which the plots of value estimates use
    GradedQuestion("test_discounted_returns", "discounted_returns", returns_cases,
                   withhold=("rlcourse.common.evaluation:discounted_returns_to_go",)),
    GradedQuestion("test_gae", "gae", gae_cases),
    GradedQuestion("test_reinforce_loss", "grader_reinforce_loss", reinforce_cases, reference="reinforce_loss"),
]
