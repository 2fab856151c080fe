"""Visible checks for lesson 10 (batch RL and BCQ): the bounded perturbation, the soft clipped
double-Q target, and the loss of BCQ's conditional VAE.

Each ``check_*`` function calls the student's implementation on small inputs whose answers are
worked out by hand (in the comments), by closed forms in numpy float64, or by
:func:`soft_target_loop`, a slow loop written here from eq. 13 of Fujimoto, Meger & Precup (2019)
-- never with :mod:`rlcourse.bcq`, the reference the hidden tests use. On success a check
prints one line; on failure it raises :class:`~rlcourse.checks.CheckFailed` naming the input,
the expected and the returned values, and a hint aimed at the likely mistake (no tanh, no clip,
λ on the wrong term, the maximum over samples taken per critic, a KL summed instead of
averaged, log σ read as log σ², ...).

The hidden grader calls the student's functions themselves on float32 tensors; the sandbox
sends back the results, whether they require grad, the inputs after the call and the
gradients a question needs (autograder/lessons/10_batch_rl.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from rlcourse.checks import CheckFailed, call_student, expect_close, passed
from rlcourse.checks import check_inputs_unchanged as _check_unchanged
from rlcourse.checks import float_tensor as _tensor
from rlcourse.checks import tensor_result as _as_numpy

# ---------------------------------------------------------------------------------------
# Closed forms (numpy float64) and helpers
# ---------------------------------------------------------------------------------------


def perturb_np(actions, raw_perturbation, phi: float) -> np.ndarray:
    """clip(a + Φ·tanh(raw), −1, 1), float64."""
    a, raw = np.asarray(actions, dtype=np.float64), np.asarray(raw_perturbation, dtype=np.float64)
    return np.clip(a + phi * np.tanh(raw), -1.0, 1.0)


def perturb_grad_np(actions, raw_perturbation, phi: float) -> np.ndarray:
    """d clip(a + Φ tanh(raw), −1, 1) / d raw = Φ(1 − tanh²(raw)) where the clip is inactive, else 0."""
    a, raw = np.asarray(actions, dtype=np.float64), np.asarray(raw_perturbation, dtype=np.float64)
    inside = np.abs(a + phi * np.tanh(raw)) <= 1.0
    return np.where(inside, phi * (1.0 - np.tanh(raw) ** 2), 0.0)


def soft_target_loop(reward, terminated, next_q1, next_q2, lam: float, gamma: float) -> np.ndarray:
    """Eq. 13 of Fujimoto et al. (2019), one transition and one sample at a time (float64).

    For transition b: the best over samples i of λ·min(Q1′, Q2′) + (1 − λ)·max(Q1′, Q2′),
    discounted, and nothing after a termination.
    """
    reward, terminated = np.asarray(reward, dtype=np.float64), np.asarray(terminated, dtype=np.float64)
    q1, q2 = np.asarray(next_q1, dtype=np.float64), np.asarray(next_q2, dtype=np.float64)
    out = np.empty(len(reward))
    for b in range(len(reward)):
        best = -math.inf
        for i in range(q1.shape[1]):
            low, high = min(q1[b, i], q2[b, i]), max(q1[b, i], q2[b, i])
            best = max(best, lam * low + (1.0 - lam) * high)
        out[b] = reward[b] + gamma * (1.0 - terminated[b]) * best
    return out


def gaussian_kl_np(mean, log_std) -> np.ndarray:
    """D_KL(N(μ, σ²) ‖ N(0, 1)) = ½(μ² + σ² − 1 − log σ²) per element, σ = exp(log_std)."""
    mean, log_std = np.asarray(mean, dtype=np.float64), np.asarray(log_std, dtype=np.float64)
    return 0.5 * (mean**2 + np.exp(2.0 * log_std) - 1.0 - 2.0 * log_std)


def vae_loss_np(reconstruction, actions, mean, log_std, kl_weight: float = 0.5) -> float:
    """mean (ã − a)² + w·mean D_KL (both means over all elements), float64."""
    rec, act = np.asarray(reconstruction, dtype=np.float64), np.asarray(actions, dtype=np.float64)
    return float(np.mean((rec - act) ** 2) + kl_weight * np.mean(gaussian_kl_np(mean, log_std)))


def vae_loss_grads_np(reconstruction, actions, mean, log_std, kl_weight: float = 0.5) -> list[np.ndarray]:
    """[d/d reconstruction, d/d mean, d/d log_std] of :func:`vae_loss_np`:
    2(ã − a)/(B·A), w·μ/(B·L) and w·(σ² − 1)/(B·L)."""
    rec, act = np.asarray(reconstruction, dtype=np.float64), np.asarray(actions, dtype=np.float64)
    mean, log_std = np.asarray(mean, dtype=np.float64), np.asarray(log_std, dtype=np.float64)
    return [2.0 * (rec - act) / rec.size, kl_weight * mean / mean.size,
            kl_weight * (np.exp(2.0 * log_std) - 1.0) / mean.size]


def _fmt(values) -> str:
    arr = np.asarray(values, dtype=float)
    if arr.ndim <= 1:
        return "[" + ", ".join(f"{v:.4g}" for v in arr.ravel()) + "]"
    return "[" + ", ".join(_fmt(row) for row in arr) + "]"


def _first_matching(arr: np.ndarray, mistakes: dict[str, Any], atol: float = 1e-4) -> str | None:
    for text, values in mistakes.items():
        values = np.asarray(values, dtype=np.float64)
        if values.shape == arr.shape and np.allclose(arr, values, atol=atol, rtol=1e-5):
            return text
    return None


# ---------------------------------------------------------------------------------------
# The perturbation ξ_φ(s, a, Φ)
# ---------------------------------------------------------------------------------------

#: (actions, raw perturbations, Φ): [3, 2] inputs. Row 1 is pushed past the bounds (0.95 + 0.0995
#: and −0.98 − 0.0995), so the clip binds there.
PERTURB_EXAMPLE = dict(
    actions=[[0.0, 0.5], [0.95, -0.98], [-0.2, 0.3]],
    raw_perturbation=[[0.0, math.atanh(0.5)], [3.0, -3.0], [-1.0, 2.0]],
    phi=0.1,
)
#: clip(a + 0.1·tanh(raw), −1, 1): [[0, 0.55], [1, −1], [−0.2 − 0.07616, 0.3 + 0.09640]]
PERTURB_WANT = [[0.0, 0.55], [1.0, -1.0], [-0.2 - 0.1 * math.tanh(1.0), 0.3 + 0.1 * math.tanh(2.0)]]


def _perturb_mistakes(actions, raw, phi) -> dict[str, np.ndarray]:
    a, r = np.asarray(actions, dtype=np.float64), np.asarray(raw, dtype=np.float64)
    return {
        ("the perturbation is not bounded by tanh: ξ = Φ·tanh(raw) lies in [−Φ, Φ] whatever the network "
         "outputs; Φ·raw alone is unbounded."): np.clip(a + phi * r, -1, 1),
        ("that clips the raw output to [−Φ, Φ] instead of squashing it: use Φ·tanh(raw), which is smooth and "
         "passes gradient everywhere (a clip passes none once it binds)."): np.clip(a + np.clip(r, -phi, phi), -1, 1),
        ("the result leaves the action box: clip a + Φ·tanh(raw) to [−1, 1] (the normalised action bounds), "
         "e.g. with .clamp(-1.0, 1.0)."): a + phi * np.tanh(r),
        "Φ is missing: the perturbation is Φ·tanh(raw), at most Φ in each dimension.": np.clip(a + np.tanh(r), -1, 1),
        ("that is the perturbation ξ alone; return the perturbed ACTION a + ξ (clipped to [−1, 1])."):
            phi * np.tanh(r),
        ("tanh belongs to the raw output only: a + Φ·tanh(raw), not Φ·tanh(a + raw)."):
            np.clip(phi * np.tanh(a + r), -1, 1),
    }


def check_perturb_actions(perturb_actions: Callable) -> None:
    """clip(a + Φ·tanh(raw), −1, 1) on a hand-computed batch (the clip binds in one row); Φ = 0
    returns the actions; [B, n, A] inputs; gradient Φ(1 − tanh²) into raw where the clip is
    inactive; inputs untouched."""
    import torch

    name = "perturb_actions"
    ex = PERTURB_EXAMPLE
    inputs = {"actions": _tensor(ex["actions"]), "raw_perturbation": _tensor(ex["raw_perturbation"])}
    originals = {k: v.clone() for k, v in inputs.items()}
    call = f"{name}(actions={_fmt(ex['actions'])}, raw_perturbation={_fmt(ex['raw_perturbation'])}, phi={ex['phi']})"
    got = call_student(perturb_actions, *inputs.values(), ex["phi"], name=name)
    arr = _as_numpy(got, call, "a torch tensor of shape [3, 2]")
    _check_unchanged(inputs, originals, call)
    if arr.shape != (3, 2):
        raise CheckFailed(f"{call} returned shape {arr.shape}; expected (3, 2), the shape of actions.\nHint: the "
                          "perturbation acts elementwise: one perturbed value per action dimension.")
    hint = _first_matching(arr, _perturb_mistakes(ex["actions"], ex["raw_perturbation"], ex["phi"])) or (
        "a + ξ_φ(s, a, Φ) = clip(a + Φ·tanh(raw), −1, 1), elementwise.")
    expect_close(arr, PERTURB_WANT, what="the perturbed actions", inputs=call, hint=hint, atol=1e-5, rtol=1e-5)

    # Φ = 0: BCQ picks among the VAE's samples unchanged, whatever the network says.
    actions, raw = _tensor([[0.3, -0.7], [0.99, -0.1]]), _tensor([[50.0, -50.0], [8.0, 0.3]])
    call = f"{name}(actions={_fmt(actions.numpy())}, raw_perturbation={_fmt(raw.numpy())}, phi=0.0)"
    got = _as_numpy(call_student(perturb_actions, actions, raw, 0.0, name=name), call)
    expect_close(got, actions.numpy(), what="the result for Φ = 0", inputs=call, atol=1e-7,
                 hint="with Φ = 0 the perturbation Φ·tanh(raw) is 0 and the actions come back unchanged.")

    # Any leading shape: the agent perturbs [B·n, A]; the visible check also tries [B, n, A].
    rng = np.random.default_rng(10)
    a3 = np.round(rng.uniform(-0.9, 0.9, (2, 3, 2)), 3)
    r3 = np.round(rng.normal(0.0, 2.0, (2, 3, 2)), 3)
    call = f"{name}(actions of shape [2, 3, 2], raw_perturbation of shape [2, 3, 2], phi=0.25)"
    got = _as_numpy(call_student(perturb_actions, _tensor(a3), _tensor(r3), 0.25, name=name), call)
    if got.shape != (2, 3, 2):
        raise CheckFailed(f"{call} returned shape {got.shape}; expected (2, 3, 2).\nHint: use elementwise "
                          "operations only (no reshape to [B, A], no indexing of a batch dimension).")
    expect_close(got, perturb_np(a3, r3, 0.25), what="the perturbed actions", inputs=call, atol=1e-5, rtol=1e-5,
                 hint="clip(a + Φ·tanh(raw), −1, 1), elementwise, for inputs of any shape.")

    # The perturbation network learns through this function: dΣ/d raw = Φ(1 − tanh²(raw)) inside the box.
    ex_raw = _tensor(ex["raw_perturbation"], grad=True)
    call = f"{name}(actions={_fmt(ex['actions'])}, raw_perturbation (requires grad), phi={ex['phi']})"
    out = call_student(perturb_actions, _tensor(ex["actions"]), ex_raw, ex["phi"], name=name)
    if not isinstance(out, torch.Tensor) or not out.requires_grad:
        raise CheckFailed(f"{call}: the result carries no gradient with respect to raw_perturbation.\nHint: the "
                          "perturbation network ξ_φ is trained through this function (it ascends Q₁(s, a + ξ)); stay "
                          "in torch: no .detach(), .numpy(), .item() or torch.no_grad() here.")
    (grad,) = torch.autograd.grad(out.sum(), ex_raw)
    want = perturb_grad_np(ex["actions"], ex["raw_perturbation"], ex["phi"])
    expect_close(grad.double().numpy(), want, what="the gradient dΣ(perturbed)/d raw_perturbation", inputs=call,
                 atol=1e-5, rtol=1e-4,
                 hint="d/d raw of a + Φ·tanh(raw) is Φ(1 − tanh²(raw)); where the clip to [−1, 1] binds (row 1) "
                      "the gradient is 0.")
    passed(f"{name}: clip(a + Φ·tanh(raw), −1, 1), Φ = 0 keeps the actions, any shape, gradient into raw")


# ---------------------------------------------------------------------------------------
# The soft clipped double-Q target
# ---------------------------------------------------------------------------------------

#: Three transitions (the third terminal), n = 4 perturbed samples of s′ each.
TARGET_EXAMPLE = dict(
    reward=[1.0, -0.5, 2.0],
    terminated=[0.0, 0.0, 1.0],
    next_q1=[[1.0, 4.0, 2.0, 0.0], [-2.0, 0.0, -1.0, -3.0], [5.0, 6.0, 7.0, 0.0]],
    next_q2=[[3.0, 0.0, 2.0, -1.0], [-1.0, -1.2, -1.0, -2.0], [1.0, 2.0, 3.0, 0.0]],
)
#: λ = 0.75, γ = 0.9. Row 0: min = [1, 0, 2, −1], max = [3, 4, 2, 0], soft = [1.5, 1, 2, −0.75] → 2,
#: y = 1 + 0.9·2 = 2.8. Row 1: min = [−2, −1.2, −1, −3], max = [−1, 0, −1, −2],
#: soft = [−1.75, −0.9, −1, −2.75] → −0.9, y = −0.5 + 0.9·(−0.9) = −1.31. Row 2 is terminal: y = r = 2.
TARGET_WANT = {0.75: [2.8, -1.31, 2.0], 1.0: [2.8, -1.4, 2.0], 0.0: [4.6, -0.5, 2.0]}


def _target_mistakes(ex: dict, lam: float, gamma: float) -> dict[str, np.ndarray]:
    r, d = np.asarray(ex["reward"], dtype=float), np.asarray(ex["terminated"], dtype=float)
    q1, q2 = np.asarray(ex["next_q1"], dtype=float), np.asarray(ex["next_q2"], dtype=float)
    lo, hi = np.minimum(q1, q2), np.maximum(q1, q2)
    boot = gamma * (1 - d)
    soft = lam * lo + (1 - lam) * hi
    return {
        ("λ weights the MINIMUM of the two critics: λ·min + (1 − λ)·max (λ = 1 is TD3's clipped target); "
         "you swapped the weights."): r + boot * ((1 - lam) * lo + lam * hi).max(1),
        ("the maximum over the samples was taken for each critic separately; eq. 13 first combines the two "
         "critics at EACH sample a_i, λ·min_j Q′_j(s′, a_i) + (1 − λ)·max_j Q′_j(s′, a_i), then takes the best "
         "sample: soft.max(dim=1)."): r + boot * (lam * np.minimum(q1.max(1), q2.max(1))
                                                  + (1 - lam) * np.maximum(q1.max(1), q2.max(1))),
        ("that is the mean over the n samples; BCQ's target takes the best of them (max over dim 1): the "
         "policy acts with the best perturbed sample, and the target values that choice."): r + boot * soft.mean(1),
        ("that uses only the minimum of the critics (λ = 1); weight it by λ and add (1 − λ)·max(Q′₁, Q′₂)."):
            r + boot * lo.max(1),
        ("that is the mean of the two critics (λ = ½); use the given lam: λ·min + (1 − λ)·max."):
            r + boot * (0.5 * (q1 + q2)).max(1),
        ("the third transition is terminal (terminated = 1): its target is just r = 2; multiply the bootstrap by "
         "(1 − terminated)."): r + gamma * soft.max(1),
        "did you leave out γ? y = r + γ(1 − terminated)·max_i [...].": r + (1 - d) * soft.max(1),
    }


def check_bcq_target(bcq_target: Callable) -> None:
    """Eq. 13 on a hand-computed batch with λ = 0.75, 1 and 0, γ = 0.9 and a terminal transition;
    shape [B]; no gradient; inputs untouched."""
    import torch

    name = "bcq_target"
    ex = TARGET_EXAMPLE
    gamma = 0.9
    for lam in (0.75, 1.0, 0.0):
        inputs = {k: _tensor(v) for k, v in ex.items()}
        originals = {k: v.clone() for k, v in inputs.items()}
        call = (f"{name}(reward={_fmt(ex['reward'])}, terminated={_fmt(ex['terminated'])}, "
                f"next_q1={_fmt(ex['next_q1'])}, next_q2={_fmt(ex['next_q2'])}, lam={lam}, gamma={gamma})")
        got = call_student(bcq_target, *inputs.values(), lam, gamma, name=name)
        arr = _as_numpy(got, call, "a torch tensor of shape [3]")
        _check_unchanged(inputs, originals, call)
        if arr.shape != (3,):
            if arr.shape == (4,):
                hint = ("you reduced over dimension 0 (the batch); the n samples of each s′ lie along dimension 1: "
                        ".max(dim=1).values.")
            elif arr.shape in ((3, 1), (1, 3)):
                hint = "return one target per transition, shape [B] (no keepdim, or .reshape(-1))."
            elif arr.shape == (3, 4):
                hint = "take the best of the n samples of each s′ (max over dim 1) before adding the reward."
            else:
                hint = "one target per transition: shape [B]."
            raise CheckFailed(f"{call} returned shape {arr.shape}; expected (3,).\nHint: {hint}")
        hint = _first_matching(arr, _target_mistakes(ex, lam, gamma)) or (
            "y = r + γ(1 − terminated)·max_i [λ·min(Q′₁, Q′₂) + (1 − λ)·max(Q′₁, Q′₂)] at each sample i, with "
            "the lam and gamma passed in.")
        expect_close(arr, TARGET_WANT[lam], what=f"the target (λ = {lam})", inputs=call, hint=hint,
                     atol=1e-5, rtol=1e-5)

    # A regression label: the target critics get no gradient from it.
    q1, q2 = _tensor(ex["next_q1"], grad=True), _tensor(ex["next_q2"], grad=True)
    call = f"{name}(reward, terminated, next_q1 and next_q2 that require grad, lam=0.75, gamma=0.9)"
    out = call_student(bcq_target, _tensor(ex["reward"]), _tensor(ex["terminated"]), q1, q2, 0.75, gamma, name=name)
    if isinstance(out, torch.Tensor) and out.requires_grad:
        raise CheckFailed(f"{call}: the target carries gradient.\nHint: y is a regression label for the critics, "
                          "built from the TARGET networks (which follow by Polyak averaging, not by gradients): "
                          "compute it under `with torch.no_grad():` or return it .detach()ed.")
    passed(f"{name}: r + γ(1 − d)·max_i [λ·min + (1 − λ)·max of the two critics], one per transition, no gradient")


# ---------------------------------------------------------------------------------------
# The VAE loss
# ---------------------------------------------------------------------------------------

#: B = 2, A = 2, latent dimension L = 4 (2|A|, as in the paper); σ = exp(log_std) ∈ {1, 2, ½}.
VAE_EXAMPLE = dict(
    reconstruction=[[0.5, -0.5], [0.0, 1.0]],
    actions=[[0.25, -0.25], [0.5, 0.5]],
    mean=[[0.0, 1.0, 0.0, 0.5], [-1.0, 0.5, 2.0, 0.0]],
    log_std=[[0.0, 0.0, math.log(2.0), -math.log(2.0)], [math.log(2.0), -math.log(2.0), 0.0, 0.0]],
)
#: Reconstruction: errors [0.25, −0.25, −0.5, 0.5] → mean square (2·0.0625 + 2·0.25)/4 = 0.15625.
#: KL per latent entry ½(μ² + σ² − 1 − log σ²), with log σ² = 2·log_std:
#:   row 0: 0, ½, ½(4 − 1 − 2 log 2), ½(¼ + ¼ − 1 + 2 log 2)  → sum 1.75 (the logs cancel)
#:   row 1: ½(1 + 4 − 1 − 2 log 2), ½(¼ + ¼ − 1 + 2 log 2), ½(4 + 1 − 1), 0  → sum 3.75
#: mean over the 8 entries 5.5/8 = 0.6875. Loss = 0.15625 + w·0.6875.
VAE_RECON, VAE_KL_MEAN = 0.15625, 0.6875


def _vae_mistakes(ex: dict, w: float) -> dict[str, float]:
    rec, act = np.asarray(ex["reconstruction"]), np.asarray(ex["actions"])
    mean, log_std = np.asarray(ex["mean"]), np.asarray(ex["log_std"])
    kl = gaussian_kl_np(mean, log_std)
    se = (rec - act) ** 2
    kl_logvar = 0.5 * (mean**2 + np.exp(log_std) - 1.0 - log_std)  # log_std read as log σ²
    return {
        ("the KL term is summed over the latent dimensions (per sample, then averaged over the batch); the loss "
         "here averages it over every element, batch × latent, as the authors' code does, so that the weight ½ "
         "trades one reconstructed action dimension against one latent dimension."): se.mean() + w * kl.sum(1).mean(),
        "the KL term is summed over the whole batch; average it (.mean()).": se.mean() + w * kl.sum(),
        "the squared error is summed; average it over batch × action dimensions (F.mse_loss).":
            se.sum() + w * kl.mean(),
        ("the squared error is summed over the action dimensions and averaged over the batch; this loss averages "
         "it over every element (F.mse_loss(reconstruction, actions))."): se.sum(1).mean() + w * kl.mean(),
        ("log_std is log σ, not log σ²: σ² = exp(2·log_std) and log σ² = 2·log_std in "
         "½(μ² + σ² − 1 − log σ²)."): se.mean() + w * kl_logvar.mean(),
        ("the KL term has the wrong sign: D_KL(q ‖ p) ≥ 0 is a penalty, ADDED to the reconstruction error: "
         "+ w·½(μ² + σ² − 1 − log σ²)."): se.mean() - w * kl.mean(),
        "kl_weight multiplies the KL term: L = MSE + w·KL (you weighted the reconstruction instead).":
            w * se.mean() + kl.mean(),
        "the KL term is not weighted by kl_weight: L = MSE + w·KL.": se.mean() + kl.mean(),
        "the closed form is ½(μ² + σ² − 1 − log σ²); the −1 is missing.": se.mean() + w * (kl + 0.5).mean(),
        "the closed form has a factor ½: ½(μ² + σ² − 1 − log σ²).": se.mean() + w * (2 * kl).mean(),
        "that is the reconstruction error alone; add the weighted KL term w·mean ½(μ² + σ² − 1 − log σ²).": se.mean(),
    }


def check_vae_loss(vae_loss: Callable) -> None:
    """mean (ã − a)² + w·mean ½(μ² + σ² − 1 − log σ²) on a hand-computed batch for w = ½, 2 and 0; a
    differentiable scalar with gradients 2(ã − a)/(B·A), w·μ/(B·L), w·(σ² − 1)/(B·L)."""
    import torch

    name = "vae_loss"
    ex = VAE_EXAMPLE
    for w in (2.0, 0.5, 0.0):  # w = 2 first: at w = ½ a missing ½ and a missing w look alike
        inputs = {"reconstruction": _tensor(ex["reconstruction"], grad=True), "actions": _tensor(ex["actions"]),
                  "mean": _tensor(ex["mean"], grad=True), "log_std": _tensor(ex["log_std"], grad=True)}
        originals = {k: v.detach().clone() for k, v in inputs.items()}
        call = (f"{name}(reconstruction={_fmt(ex['reconstruction'])}, actions={_fmt(ex['actions'])}, "
                f"mean={_fmt(ex['mean'])}, log_std=[[0, 0, log 2, −log 2], [log 2, −log 2, 0, 0]], kl_weight={w})")
        got = call_student(vae_loss, *inputs.values(), w, name=name)
        if not isinstance(got, torch.Tensor):
            raise CheckFailed(f"{call} returned {type(got).__name__} {got!r}; expected a 0-d torch tensor.\nHint: "
                              "return the loss tensor itself (not .item() or a float): the optimizer needs "
                              "loss.backward().")
        if got.numel() != 1:
            raise CheckFailed(f"{call} returned a tensor of shape {tuple(got.shape)}; expected one number.\nHint: "
                              "average both terms over all their elements (.mean()).")
        _check_unchanged(inputs, originals, call)
        value = float(got.detach().reshape(()))
        want = VAE_RECON + w * VAE_KL_MEAN
        if not math.isclose(value, want, rel_tol=1e-5, abs_tol=1e-6):
            mistakes = _vae_mistakes(ex, w)
            hint = next((text for text, v in mistakes.items() if math.isclose(value, v, rel_tol=1e-5, abs_tol=1e-6)),
                        "L = mean (ã − a)² + w·mean over batch × latent of ½(μ² + σ² − 1 − log σ²), σ = exp(log_std).")
            raise CheckFailed(f"{call} returned {value:.6g}; expected {want:.6g} = {VAE_RECON} (mean squared error) + "
                              f"{w} × {VAE_KL_MEAN} (mean KL).\nHint: {hint}")
        if not got.requires_grad:
            raise CheckFailed(f"{call}: the loss carries no gradient.\nHint: build it from the input tensors with "
                              "torch operations (no .item(), .numpy(), .detach() or torch.no_grad()).")
        grads = torch.autograd.grad(got.reshape(()), (inputs["reconstruction"], inputs["mean"], inputs["log_std"]),
                                    allow_unused=True)
        wanted = vae_loss_grads_np(ex["reconstruction"], ex["actions"], ex["mean"], ex["log_std"], w)
        labels = ("reconstruction", "mean", "log_std")
        hints = ("d/dã mean (ã − a)² = 2(ã − a)/(B·A).", "d/dμ of w·mean ½μ² is w·μ/(B·L).",
                 "d/d log σ of w·mean ½(σ² − 2 log σ) is w·(σ² − 1)/(B·L), σ = exp(log_std).")
        for g, want_g, label, hint in zip(grads, wanted, labels, hints, strict=True):
            expect_close(np.zeros_like(want_g) if g is None else g.double().numpy(), want_g,
                         what=f"the gradient of the loss with respect to {label}", inputs=call, atol=1e-5, rtol=1e-4,
                         hint=hint)
    passed(f"{name}: mean squared error + w·mean KL(N(μ, σ²) ‖ N(0, 1)), differentiable in ã, μ and log σ")


__all__ = [
    "PERTURB_EXAMPLE",
    "PERTURB_WANT",
    "TARGET_EXAMPLE",
    "TARGET_WANT",
    "VAE_EXAMPLE",
    "check_bcq_target",
    "check_perturb_actions",
    "check_vae_loss",
    "gaussian_kl_np",
    "perturb_grad_np",
    "perturb_np",
    "soft_target_loop",
    "vae_loss_grads_np",
    "vae_loss_np",
]
