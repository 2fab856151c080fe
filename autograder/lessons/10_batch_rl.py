"""Hidden grading of lesson 10 (batch RL and BCQ): inputs like those of the source notebook's hidden
tests, and many more.

The grader can send and read back only plain data, and this lesson's functions take torch
tensors, so each question is reached through a wrapper that
``rlcourse.checks.lesson10.expose_to_grader`` defines in the notebook's setup cell (float32
tensors in, values and gradients out; see its docstring). The expected values come from
rlcourse.bcq (the reference, run here in the trusted grader), the gradients from closed forms in
rlcourse.checks.lesson10 (checked against autograd in tests/test_checks_lesson10.py).

* ``perturb_actions`` on random [B, A] and [B, n, A] batches, Φ from 0 to 2 (unconstrained in
  normalised units), raw outputs up to saturation: the value clip(a + Φ·tanh(raw), −1, 1), the
  gradient Φ(1 − tanh²(raw)) into raw where the clip is inactive and 0 where it binds (entries
  within 1e-5 of the bound are not judged), and inputs left unchanged.
* ``bcq_target`` on random batches, n = 1 to 10 samples, λ ∈ {0, ¼, 0.75, 1}, γ ∈ {0, 0.9, 0.99, 1},
  with terminal transitions: eq. 13 of Fujimoto, Meger & Precup (2019), one target per
  transition, carrying no gradient.
* ``vae_loss`` on random batches, latent dimensions 1 to 12, log σ from −4 to 2, w ∈ {0, ½, 1, 2}:
  the value, and its gradients in the reconstruction, μ and log σ.
"""

from __future__ import annotations

import math

import numpy as np

from autograder.spec import Case, GradedQuestion, Mismatch, Output, as_array, as_number, expect_close, single
from rlcourse.checks.lesson10 import perturb_grad_np, vae_loss_grads_np


def _reference(name: str):
    import rlcourse.bcq

    return getattr(rlcourse.bcq, name)


def _f32(x: np.ndarray) -> np.ndarray:
    """The values the notebook's float32 tensors hold."""
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _parts(out: Output, n: int, label: str) -> list:
    value = single(out)
    if not isinstance(value, list) or len(value) != n:
        raise Mismatch(f"{label}: expected a torch tensor as the result")
    return value


# --------------------------------------------------------------------------- perturbation


def perturb_cases() -> list[Case]:
    import torch

    reference = _reference("perturb_actions")
    rng = np.random.default_rng(20240710)
    cases = []
    for k in range(48):
        shape = [(1, 1), (5, 1), (16, 3), (64, 6), (4, 10, 2), (2, 10, 1)][k % 6]
        phi = float([0.0, 0.05, 0.1, 0.25, 0.5, 1.0, 2.0, float(rng.uniform(0.01, 0.8))][k % 8])
        actions = rng.uniform(-1.0, 1.0, size=shape)
        if k % 5 == 0:  # decoded actions close to the bounds, where the clip binds
            actions = np.sign(actions) * rng.uniform(0.9, 1.0, size=shape)
        raw = rng.normal(scale=float(rng.choice([0.5, 2.0, 6.0])), size=shape)
        a32, raw32 = _f32(actions), _f32(raw)
        want = reference(torch.as_tensor(a32, dtype=torch.float32), torch.as_tensor(raw32, dtype=torch.float32),
                         phi).double().numpy()
        want_grad = perturb_grad_np(a32, raw32, phi)
        judged = np.abs(np.abs(a32 + phi * np.tanh(raw32)) - 1.0) > 1e-5  # away from the clip's kink
        label = f"a random batch (shape {list(shape)}, phi={phi:.3g})"

        def check(case: Case, out: Output, want=want, want_grad=want_grad, judged=judged, label=label) -> None:
            value, grad, modified = _parts(out, 3, label)
            got = as_array(value, want.shape, label)
            expect_close(got, want, f"{label}: the perturbed actions", atol=2e-6, rtol=1e-5)
            if modified is not False:
                raise Mismatch(f"{label}: the input tensors were modified (avoid in-place operations)")
            got_grad = as_array(grad, want.shape, f"{label}: the gradient")
            if not np.allclose(got_grad[judged], want_grad[judged], atol=1e-5, rtol=1e-4):
                raise Mismatch(f"{label}: the gradient with respect to raw_perturbation is wrong (it must flow "
                               "through Φ·tanh(raw), and stop where the clip binds)")

        cases.append(Case(label, (actions, raw, phi), check))
    return cases


# --------------------------------------------------------------------------- target


def target_cases() -> list[Case]:
    import torch

    reference = _reference("bcq_target")
    rng = np.random.default_rng(20240711)
    cases = []
    for k in range(60):
        B, n = int(rng.choice([1, 3, 16, 100])), int([1, 2, 4, 10][k % 4])
        reward = rng.normal(scale=2.0, size=B)
        terminated = (rng.random(B) < 0.3).astype(float)
        scale = float(rng.choice([1.0, 10.0, 100.0]))
        q1 = scale * rng.normal(size=(B, n))
        q2 = q1 + scale * rng.normal(scale=0.5, size=(B, n))  # correlated critics, as twins are
        lam = float([0.0, 0.25, 0.75, 1.0][(k // 4) % 4])
        gamma = float(rng.choice([0.0, 0.9, 0.99, 1.0]))
        args32 = [torch.as_tensor(_f32(x), dtype=torch.float32) for x in (reward, terminated, q1, q2)]
        want = reference(*args32, lam, gamma).double().numpy()
        label = f"a random batch (B={B}, n={n}, {int(terminated.sum())} terminal, lam={lam:g}, gamma={gamma:g})"

        def check(case: Case, out: Output, want=want, label=label, scale=scale) -> None:
            value, carries = _parts(out, 2, label)
            got = as_array(value, want.shape, label)
            expect_close(got, want, label, atol=1e-5 * scale, rtol=1e-5)
            if carries is not False:
                raise Mismatch(f"{label}: the target carries gradient (compute it under torch.no_grad() or detach it)")

        cases.append(Case(label, (reward, terminated, q1, q2, lam, gamma), check))
    return cases


# --------------------------------------------------------------------------- VAE loss


def vae_cases() -> list[Case]:
    import torch

    reference = _reference("vae_loss")
    rng = np.random.default_rng(20240712)
    cases = []
    for k in range(48):
        B, A = int(rng.choice([1, 4, 32, 100])), int(rng.choice([1, 2, 6]))
        L = int([2 * A, 1, 3, 12][k % 4])
        actions = rng.uniform(-1.0, 1.0, size=(B, A))
        reconstruction = np.clip(actions + rng.normal(scale=0.3, size=(B, A)), -1.0, 1.0)
        mean = rng.normal(scale=float(rng.choice([0.1, 1.0, 3.0])), size=(B, L))
        log_std = rng.uniform(-4.0, 2.0, size=(B, L))
        w = float([0.5, 0.0, 1.0, 2.0][(k // 4) % 4])
        args32 = [_f32(x) for x in (reconstruction, actions, mean, log_std)]
        want = float(reference(*(torch.as_tensor(x, dtype=torch.float32) for x in args32), w))
        want_grads = vae_loss_grads_np(*args32, w)
        label = f"a random batch (B={B}, A={A}, latent {L}, kl_weight={w:g})"

        def check(case: Case, out: Output, want=want, want_grads=want_grads, label=label, shapes=((B, A), (B, L))):
            value, g_rec, g_mean, g_std = _parts(out, 4, label)
            got = as_number(value, f"{label}: the loss (one number)")
            if not math.isclose(got, want, rel_tol=1e-4, abs_tol=1e-5):
                raise Mismatch(f"{label}: wrong loss")
            for g, w_g, shape, what in zip((g_rec, g_mean, g_std), want_grads, (shapes[0], shapes[1], shapes[1]),
                                           ("reconstruction", "mean", "log_std"), strict=True):
                got_g = as_array(g, shape, f"{label}: the gradient with respect to {what}")
                scale = max(1.0, float(np.abs(w_g).max()))
                if not np.allclose(got_g, w_g, atol=1e-6 * scale, rtol=1e-3):
                    raise Mismatch(f"{label}: the gradient with respect to {what} is wrong (the loss must be "
                                   "differentiable, built with torch operations)")

        cases.append(Case(label, (reconstruction, actions, mean, log_std, w), check))
    return cases


QUESTIONS = [
    GradedQuestion("test_perturb_actions", "grader_perturb_actions", perturb_cases, reference="perturb_actions"),
    GradedQuestion("test_bcq_target", "grader_bcq_target", target_cases, reference="bcq_target"),
    GradedQuestion("test_vae_loss", "grader_vae_loss", vae_cases, reference="vae_loss"),
]
