"""Hidden grading of lesson 07 (the source notebook's hidden tests run these cases too).

Every input is drawn from the generator each ``cases`` function is given (the course secret's).

* ``squashed_gaussian_log_prob`` and ``soft_q_target`` against float64 closed forms (checked
  against rlcourse.sac in tests/test_checks_lesson07.py), on float32 tensors (the sandbox
  builds them from the grader's numbers and sends the result back as plain data): the answer
  is a float tensor (or array) of the closed form's shape. A quarter of the log-density cases
  are saturated (|u| ≥ 9.5, where tanh(u) is ±1 in float32): the naive log(1 − tanh²u) is −inf
  there, and the ε = 1e-6 variant far off.
* ``sample_squashed_gaussian`` is random and takes a ``torch.Generator``: it gets float32
  ``mean`` and ``log_std`` requiring grad and a seeded generator (``TorchRng``), and the
  sandbox sends back the sample, its log-density and the gradients of each with respect to
  mean and log_std (None where none flows: graded as zero). Any correct implementation satisfies,
  per entry with |a| < 0.999 (where atanh of a float32 action is accurate): log π matches the
  closed form at u = atanh(a); ∂a/∂μ = 1 − a², ∂a/∂log σ = (1 − a²)(u − μ) (the pathwise
  gradients); ∂log π/∂μ = 2a, ∂log π/∂log σ = −1 + 2a(u − μ) (through u, ε fixed). Over all
  entries, ε = (u − μ)/σ has mean 0 and standard deviation 1 within five standard errors, and
  is uncorrelated across action dimensions. One seed twice gives one sample; another seed,
  another.
* ``alpha_loss`` on a 0-d ``log_alpha`` and a ``log_prob``, float32 tensors that both require
  grad: the loss value (a 0-d tensor), its gradient in log α, and no gradient into log_prob.
"""

from __future__ import annotations

import math

import numpy as np

from autograder.spec import (
    Case,
    GradedQuestion,
    Mismatch,
    Output,
    Tensor,
    TensorValue,
    TorchRng,
    as_tensor,
    expect_close,
    gradient,
    single,
)
from rlcourse.checks import lesson07 as checks
from rlcourse.checks.lesson07 import squashed_log_prob_np


def _float32(*arrays: np.ndarray) -> tuple[Tensor, ...]:
    # float32 tensors, as the agent passes them
    return tuple(Tensor(np.asarray(a, dtype=np.float32)) for a in arrays)


# --------------------------------------------------------------------------- log-density


def log_prob_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(60):
        B, A = int(rng.choice([1, 3, 16, 64])), int(rng.choice([1, 2, 6]))
        mean = rng.normal(scale=1.5, size=(B, A))
        log_std = rng.uniform(-3.0, 1.0, size=(B, A))
        u = mean + np.exp(log_std) * rng.normal(size=(B, A))
        saturated = k % 4 == 0
        if saturated:
            u = rng.choice([-1.0, 1.0], size=(B, A)) * rng.uniform(9.5, 60.0, size=(B, A))
            mean = u + rng.normal(size=(B, A))
        want = squashed_log_prob_np(u, mean, log_std)
        label = f"a random batch (B={B}, A={A}{', tanh saturated' if saturated else ''})"

        def check(case: Case, out: Output, want=want, label=label) -> None:
            got = as_tensor(single(out), want.shape, label, or_array=True)  # the visible check accepts either
            expect_close(got, want, label, atol=2e-3, rtol=1e-5)

        cases.append(Case(label, _float32(u, mean, log_std), check))
    return cases


# --------------------------------------------------------------------------- sampling

_SAMPLE_B = 1500


def _seed(rng: np.random.Generator) -> int:
    return int(rng.integers(2**31))


def _sample_inputs(rng: np.random.Generator) -> list[tuple[str, np.ndarray, np.ndarray, int]]:
    # |mean| ≤ 1.5 and σ ≤ 1 keep saturated rows (left out of the statistics) rare enough that
    # leaving them out biases ε's mean and spread by well under one standard error
    out = []
    for _ in range(6):
        A = int(rng.choice([1, 2, 3]))
        mean = rng.uniform(-1.5, 1.5, (_SAMPLE_B, A))
        log_std = rng.uniform(-2.5, 0.0, (_SAMPLE_B, A))
        out.append((f"random means and scales (A={A})", mean, log_std, _seed(rng)))
    # every row the same distribution: one (mean, log_std) per dimension, repeated
    mean_row, log_std_row = rng.uniform(-1.0, 1.0, 2), rng.uniform(-1.5, -0.3, 2)
    out.append(("equal rows", np.tile(mean_row, (_SAMPLE_B, 1)), np.tile(log_std_row, (_SAMPLE_B, 1)), _seed(rng)))
    return out


def _parts(out: Output, shape: tuple[int, int], label: str) -> list[np.ndarray]:
    """The action, log_prob and (Case.grads_of=(0, 1), grads=(0, 1)) d Σaction/d mean,
    d Σaction/d log_std, d Σlog_prob/d mean, d Σlog_prob/d log_std; zeros where no gradient flows."""
    value = single(out)
    if not isinstance(value, list) or len(value) != 2 or len(out.grads) != 4:
        raise Mismatch(f"{label}: return (action, log_prob)")
    B, _ = shape
    names = ["the action", "log_prob", "d action/d mean", "d action/d log_std", "d log_prob/d mean",
             "d log_prob/d log_std"]
    shapes = [shape, (B,), shape, shape, shape, shape]
    return [gradient(v, s, f"{label}: {n}") if k >= 2 else as_tensor(v, s, f"{label}: {n}")
            for k, (v, s, n) in enumerate(zip([*value, *out.grads], shapes, names, strict=True))]


def _sample_args(mean: np.ndarray, log_std: np.ndarray, seed: int) -> tuple[Tensor, Tensor, TorchRng]:
    return (Tensor(np.asarray(mean, dtype=np.float32), requires_grad=True),
            Tensor(np.asarray(log_std, dtype=np.float32), requires_grad=True), TorchRng(seed))


def sample_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for label, mean, log_std, seed in _sample_inputs(rng):

        def check(case: Case, out: Output, mean=mean, log_std=log_std, label=label) -> None:
            a, lp, ga_m, ga_s, gl_m, gl_s = _parts(out, mean.shape, label)
            if np.abs(a).max() > 1.0:
                raise Mismatch(f"{label}: actions outside [-1, 1] (squash with tanh)")
            ok = np.all(np.abs(a) < 0.999, axis=1)
            u = np.arctanh(np.clip(a, -1 + 1e-7, 1 - 1e-7))
            z = ((u - mean) / np.exp(log_std))[ok]
            n = z.size
            if abs(z.mean()) > 5 / math.sqrt(n) or abs(z.std() - 1) > 5 / math.sqrt(2 * n):
                raise Mismatch(f"{label}: atanh(action) is not distributed as N(mean, exp(log_std)^2)")
            if mean.shape[1] > 1 and abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) > 5 / math.sqrt(len(z)):
                raise Mismatch(f"{label}: the noise is shared between action dimensions")
            if not np.allclose(lp[ok], squashed_log_prob_np(u, mean, log_std)[ok], atol=2e-3, rtol=1e-4):
                raise Mismatch(f"{label}: log_prob is not log pi of the returned action")
            sq = 1 - a**2
            if not np.allclose(ga_m[ok], sq[ok], atol=1e-4, rtol=1e-3) or \
                    not np.allclose(ga_s[ok], (sq * (u - mean))[ok], atol=1e-3, rtol=1e-3):
                raise Mismatch(f"{label}: the action's gradients are not the reparameterised (pathwise) ones")
            if not np.allclose(gl_m[ok], 2 * a[ok], atol=2e-3, rtol=1e-3) or \
                    not np.allclose(gl_s[ok], (-1 + 2 * a * (u - mean))[ok], atol=2e-3, rtol=1e-3):
                raise Mismatch(f"{label}: log_prob's gradients do not flow through the sample u")

        cases.append(Case(label, _sample_args(mean, log_std, seed), check, grads=(0, 1), grads_of=(0, 1)))
    # Reproducibility: one seed twice, then another seed (checked in sample_final).
    small_mean, small_std = rng.normal(size=(3, 2)), rng.uniform(-1.0, 0.3, size=(3, 2))
    first = _seed(rng)
    for label, seed in (("reproducibility", first), ("reproducibility", first), ("another seed", first + 1)):

        def small_check(case: Case, out: Output, label=label) -> None:
            _parts(out, (3, 2), label)

        cases.append(Case(label, _sample_args(small_mean, small_std, seed), small_check, grads=(0, 1),
                          grads_of=(0, 1)))
    return cases


def sample_final(cases: list[Case], outputs: list[Output]) -> None:
    first, again, other = (as_tensor(single(o)[0], (3, 2), "the action") for o in outputs[-3:])
    if not np.array_equal(first, again):
        raise Mismatch("the same seed must give the same sample (draw the noise from generator)")
    if np.array_equal(first, other):
        raise Mismatch("different seeds should give different samples (draw the noise from generator)")


# --------------------------------------------------------------------------- soft target


def soft_q_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(60):
        B = int(rng.choice([1, 3, 16, 64]))
        column = k % 3 == 0
        shape = (B, 1) if column else (B,)
        reward = rng.normal(scale=2.0, size=B)
        terminated = (rng.random(B) < 0.3).astype(float)
        q1, q2 = 5.0 * rng.normal(size=shape), 5.0 * rng.normal(size=shape)
        log_prob = 2.0 * rng.normal(size=B)
        # the edges (no entropy bonus; no bootstrap, no discount) among ordinary values
        alpha = float(rng.choice([0.0, rng.uniform(0.01, 0.3), rng.uniform(0.3, 1.5)]))
        gamma = float(rng.choice([0.0, rng.uniform(0.8, 0.999), 1.0], p=[0.15, 0.7, 0.15]))
        tensor_alpha = k % 4 == 1  # as the agent passes it: a 0-d tensor
        want = reward + gamma * (1 - terminated) * (np.minimum(q1, q2).reshape(-1) - alpha * log_prob)
        label = (f"a random batch (B={B}, critics {'[B, 1]' if column else '[B]'}, "
                 f"{int(terminated.sum())} terminal{', alpha a tensor' if tensor_alpha else ''})")

        def check(case: Case, out: Output, want=want, label=label) -> None:
            got = as_tensor(single(out), want.shape, label, or_array=True)  # the visible check accepts either
            expect_close(got, want, label, atol=1e-4, rtol=1e-5)

        a = _float32(np.array(alpha))[0] if tensor_alpha else alpha
        cases.append(Case(label, (*_float32(reward, terminated, q1, q2, log_prob), a, gamma), check))
    return cases


# --------------------------------------------------------------------------- temperature


def alpha_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(40):
        log_alpha = float(rng.uniform(-5.0, 1.0))
        log_prob = rng.normal(loc=float(rng.choice([-2.0, 0.0, 2.0])), scale=2.0, size=int(rng.choice([1, 8, 256])))
        target = float(-rng.integers(1, 7))
        inner = float(np.mean(log_prob.astype(np.float32).astype(np.float64))) + target
        above = inner < 0  # the entropy −mean(log π) is above the target
        label = f"a batch of {log_prob.size} (entropy {'above' if above else 'below'} the target)"

        def check(case: Case, out: Output, inner=inner, log_alpha=log_alpha, n=log_prob.size, label=label) -> None:
            value = single(out)
            if not isinstance(value, TensorValue) or len(out.grads) != 2:
                raise Mismatch(f"{label}: return the loss as a 0-d tensor")
            loss = float(as_tensor(value, (), f"{label}: the loss (a scalar)"))
            # no gradient reaching an input comes back as None: zero
            grad_alpha, grad_lp = out.grads
            grad = 0.0 if grad_alpha is None else float(as_tensor(grad_alpha, (), f"{label}: d loss/d log_alpha"))
            grad_lp = gradient(grad_lp, (n,), f"{label}: d loss/d log_prob")
            if not math.isclose(loss, -log_alpha * inner, rel_tol=1e-4, abs_tol=1e-4):
                raise Mismatch(f"{label}: the loss is wrong (-mean(log alpha * (log pi + target entropy)))")
            if not math.isclose(grad, -inner, rel_tol=1e-4, abs_tol=1e-4):
                raise Mismatch(f"{label}: the gradient with respect to log alpha is wrong")
            if np.any(grad_lp != 0):
                raise Mismatch(f"{label}: the loss sends gradients into log_prob (treat it as a constant)")

        args = (Tensor(np.float32(log_alpha), requires_grad=True),
                Tensor(log_prob.astype(np.float32), requires_grad=True), target)
        cases.append(Case(label, args, check, grads=(0, 1)))
    return cases


QUESTIONS = [
    GradedQuestion("test_squashed_gaussian_log_prob", "squashed_gaussian_log_prob", log_prob_cases,
                   visible=checks.check_squashed_gaussian_log_prob),
    GradedQuestion("test_sample_squashed_gaussian", "sample_squashed_gaussian", sample_cases, final=sample_final,
                   # sampling returns the log-prob too: graded with a correct one, so a wrong
                   # log-prob costs only its own question
                   helpers=("squashed_gaussian_log_prob=rlcourse.sac:squashed_gaussian_log_prob",),
                   visible=checks.check_sample_squashed_gaussian),
    GradedQuestion("test_soft_q_target", "soft_q_target", soft_q_cases, visible=checks.check_soft_q_target),
    GradedQuestion("test_alpha_loss", "alpha_loss", alpha_cases, visible=checks.check_alpha_loss),
]
