"""Hidden grading of lesson 10 (batch RL and BCQ): random batches drawn from the generator each
``cases`` function is given (the course secret's), with the edge values fixed.

This lesson's functions take torch tensors, and part of their contract is about gradients: the
sandbox hands them float32 tensors (those the agent differentiates require grad) and sends back
the results as tensors (values, dtype, whether they require grad), the inputs after the call
(``Case.report``) and the gradients a question needs (``Case.grads``). The expected values
come from rlcourse.bcq (the reference, run here in the trusted grader), the gradients from
closed forms in rlcourse.checks.lesson10 (checked against autograd in
tests/test_checks_lesson10.py).

* ``perturb_actions`` on random [B, A] and [B, n, A] batches (and one 1×1), Φ = 0, Φ = 2
  (unconstrained in normalised units) and random Φ in between, raw outputs up to saturation:
  the value clip(a + Φ·tanh(raw), −1, 1), the gradient Φ(1 − tanh²(raw)) into raw where the
  clip is inactive and 0 where it binds (entries within 1e-5 of the bound are not judged), and
  inputs left unchanged.
* ``bcq_target`` on random batches (and B = 1), n = 1 to 12 samples, λ ∈ {0, 0.75, 1} and random λ,
  γ ∈ {0, 1} and random γ, correlated or independent critics, with terminal transitions: eq. 13
  of Fujimoto, Meger & Precup (2019), one target per transition, carrying no gradient.
* ``vae_loss`` on random batches (and B = 1), latent dimensions 1, 2·A and random, log σ from −4
  to 2, w ∈ {0, ½} and random w, reconstructions near the actions or unrelated to them: the
  value, and its gradients in the reconstruction, μ and log σ.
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
    as_tensor,
    expect_close,
    gradient,
    modified,
    single,
)
from rlcourse.checks import lesson10 as checks
from rlcourse.checks.lesson10 import perturb_grad_np, vae_loss_grads_np


def _reference(name: str):
    import rlcourse.bcq

    return getattr(rlcourse.bcq, name)


def _f32(x: np.ndarray) -> np.ndarray:
    """The values the notebook's float32 tensors hold."""
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _tensor_result(out: Output, label: str) -> TensorValue:
    value = single(out)
    if not isinstance(value, TensorValue):
        raise Mismatch(f"{label}: expected a torch tensor as the result")
    return value


# --------------------------------------------------------------------------- perturbation


def _perturb_shape(k: int, rng: np.random.Generator) -> tuple[int, ...]:
    """A [B, A] batch, or [B, n, A] (n decoded samples per state, as BCQ's policy perturbs them);
    the first case is a single number."""
    if k == 0:
        return (1, 1)
    if k % 2:
        return (int(rng.integers(1, 65)), int(rng.integers(1, 9)))
    return (int(rng.integers(1, 9)), int(rng.integers(1, 13)), int(rng.integers(1, 5)))


def _perturb_phi(k: int, rng: np.random.Generator) -> float:
    """Φ = 0 (no perturbation) and Φ = 2 (any action reachable) fixed, small, medium and large Φ random."""
    return [0.0, 2.0, float(rng.uniform(0.01, 0.1)), float(rng.uniform(0.1, 1.0)), float(rng.uniform(1.0, 2.0)),
            float(rng.uniform(0.0, 2.0))][k % 6]


def perturb_cases(rng: np.random.Generator) -> list[Case]:
    import torch

    reference = _reference("perturb_actions")
    cases = []
    for k in range(48):
        shape, phi = _perturb_shape(k, rng), _perturb_phi(k, rng)
        actions = rng.uniform(-1.0, 1.0, size=shape)
        if k % 5 == 0:  # decoded actions close to the bounds, where the clip binds
            actions = np.sign(actions) * rng.uniform(0.9, 1.0, size=shape)
        # from raw outputs in tanh's linear range to saturated ones (log-uniform scale 0.3 to 8)
        raw = rng.normal(scale=float(np.exp(rng.uniform(np.log(0.3), np.log(8.0)))), size=shape)
        a32, raw32 = _f32(actions), _f32(raw)
        want = reference(torch.as_tensor(a32, dtype=torch.float32), torch.as_tensor(raw32, dtype=torch.float32),
                         phi).double().numpy()
        want_grad = perturb_grad_np(a32, raw32, phi)
        judged = np.abs(np.abs(a32 + phi * np.tanh(raw32)) - 1.0) > 1e-5  # away from the clip's kink
        label = f"a random batch (shape {list(shape)}, phi={phi:.3g})"

        def check(case: Case, out: Output, want=want, want_grad=want_grad, judged=judged, label=label,
                  originals=(a32, raw32)) -> None:
            got = as_tensor(_tensor_result(out, label), want.shape, label)
            expect_close(got, want, f"{label}: the perturbed actions", atol=2e-6, rtol=1e-5)
            if modified(out, originals):
                raise Mismatch(f"{label}: the input tensors were modified (avoid in-place operations)")
            got_grad = gradient((out.grads + [None])[0], want.shape, f"{label}: the gradient")
            if not np.allclose(got_grad[judged], want_grad[judged], atol=1e-5, rtol=1e-4):
                raise Mismatch(f"{label}: the gradient with respect to raw_perturbation is wrong (it must flow "
                               "through Φ·tanh(raw), and stop where the clip binds)")

        # raw_perturbation requires grad (the perturbation network's output): d Σ result / d raw comes back
        args = (Tensor(actions), Tensor(raw, requires_grad=True), phi)
        cases.append(Case(label, args, check, report=(0, 1), grads=(1,)))
    return cases


# --------------------------------------------------------------------------- target


def target_cases(rng: np.random.Generator) -> list[Case]:
    import torch

    reference = _reference("bcq_target")
    cases = []
    for k in range(60):
        B = 1 if k % 10 == 0 else int(rng.integers(2, 129))
        n = 1 if k % 4 == 0 else int(rng.integers(2, 13))  # a single sample: no maximum to take
        reward = rng.normal(scale=float(rng.uniform(0.5, 3.0)), size=B)
        terminated = (rng.random(B) < rng.uniform(0.1, 0.5)).astype(float)
        scale = float(10.0 ** rng.uniform(0.0, 2.0))
        q1 = scale * rng.normal(size=(B, n))
        if k % 3 == 0:  # independent critics: large disagreements
            q2 = scale * rng.normal(size=(B, n))
        else:  # correlated critics, as twins are
            q2 = q1 + scale * rng.normal(scale=float(rng.uniform(0.1, 1.0)), size=(B, n))
        # λ = 0 (the maximum), 0.75 (BCQ's), 1 (TD3's minimum) and a random λ
        lam = [0.0, 0.75, 1.0, float(rng.uniform(0.05, 0.95))][(k // 4) % 4]
        gamma = [0.0, 1.0, float(rng.uniform(0.5, 0.999))][int(rng.integers(3))]
        args32 = [torch.as_tensor(_f32(x), dtype=torch.float32) for x in (reward, terminated, q1, q2)]
        want = reference(*args32, lam, gamma).double().numpy()
        label = f"a random batch (B={B}, n={n}, {int(terminated.sum())} terminal, lam={lam:.3g}, gamma={gamma:.3g})"

        def check(case: Case, out: Output, want=want, label=label, scale=scale) -> None:
            value = single(out)
            got = as_tensor(value, want.shape, label, or_array=True)  # the visible check takes an array too
            expect_close(got, want, label, atol=1e-5 * scale, rtol=1e-5)
            if isinstance(value, TensorValue) and value.requires_grad:
                raise Mismatch(f"{label}: the target carries gradient (compute it under torch.no_grad() or detach it)")

        # the critics' values require grad, as if computed with it: the target must not carry it
        args = (Tensor(reward), Tensor(terminated), Tensor(q1, requires_grad=True), Tensor(q2, requires_grad=True),
                lam, gamma)
        cases.append(Case(label, args, check))
    return cases


# --------------------------------------------------------------------------- VAE loss


def vae_cases(rng: np.random.Generator) -> list[Case]:
    import torch

    reference = _reference("vae_loss")
    cases = []
    for k in range(48):
        B = 1 if k % 8 == 0 else int(rng.integers(2, 129))
        A = int(rng.integers(1, 7))
        # a single latent dimension, BCQ's 2·A, and a random size
        L = [2 * A, 1, int(rng.integers(2, 17)), int(rng.integers(2, 17))][k % 4]
        actions = rng.uniform(-1.0, 1.0, size=(B, A))
        if k % 3 == 0:  # a decoder that has learnt nothing yet
            reconstruction = rng.uniform(-1.0, 1.0, size=(B, A))
        else:
            reconstruction = np.clip(actions + rng.normal(scale=float(rng.uniform(0.05, 0.5)), size=(B, A)), -1.0, 1.0)
        mean = rng.normal(scale=float(10.0 ** rng.uniform(-1.0, 0.5)), size=(B, L))
        log_std = rng.uniform(-4.0, 2.0, size=(B, L))
        # w = ½ (BCQ's), w = 0 (no KL term) and random weights
        w = [0.5, 0.0, float(rng.uniform(0.05, 3.0)), float(rng.uniform(0.05, 3.0))][(k // 4) % 4]
        args32 = [_f32(x) for x in (reconstruction, actions, mean, log_std)]
        want = float(reference(*(torch.as_tensor(x, dtype=torch.float32) for x in args32), w))
        want_grads = vae_loss_grads_np(*args32, w)
        label = f"a random batch (B={B}, A={A}, latent {L}, kl_weight={w:.3g})"

        def check(case: Case, out: Output, want=want, want_grads=want_grads, label=label, shapes=((B, A), (B, L))):
            got = float(as_tensor(_tensor_result(out, label), (), f"{label}: the loss (one number)"))
            g_rec, g_mean, g_std = (out.grads + [None] * 3)[:3]
            if not math.isclose(got, want, rel_tol=1e-4, abs_tol=1e-5):
                raise Mismatch(f"{label}: wrong loss")
            for g, w_g, shape, what in zip((g_rec, g_mean, g_std), want_grads, (shapes[0], shapes[1], shapes[1]),
                                           ("reconstruction", "mean", "log_std"), strict=True):
                got_g = gradient(g, shape, f"{label}: the gradient with respect to {what}")
                scale = max(1.0, float(np.abs(w_g).max()))
                if not np.allclose(got_g, w_g, atol=1e-6 * scale, rtol=1e-3):
                    raise Mismatch(f"{label}: the gradient with respect to {what} is wrong (the loss must be "
                                   "differentiable, built with torch operations)")

        # the decoder's and the encoder's outputs require grad; the actions are data
        args = (Tensor(reconstruction, requires_grad=True), Tensor(actions), Tensor(mean, requires_grad=True),
                Tensor(log_std, requires_grad=True), w)
        cases.append(Case(label, args, check, grads=(0, 2, 3)))
    return cases


QUESTIONS = [
    GradedQuestion("test_perturb_actions", "perturb_actions", perturb_cases, visible=checks.check_perturb_actions),
    GradedQuestion("test_bcq_target", "bcq_target", target_cases, visible=checks.check_bcq_target),
    GradedQuestion("test_vae_loss", "vae_loss", vae_cases, visible=checks.check_vae_loss),
]
