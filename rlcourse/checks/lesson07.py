"""Visible checks for lesson 07 (SAC): the tanh-squashed Gaussian's log-density, reparameterised
sampling, the soft Q target and the temperature loss.

Each ``check_*`` function calls the student's implementation on small inputs whose answers are
worked out here in closed form with numpy in float64 (never with :mod:`rlcourse.sac`, the
reference). On success it prints one line and returns ``None``; on failure it raises
:class:`~rlcourse.checks.CheckFailed` naming the input, the expected and the returned values,
and a hint aimed at the most likely mistake.

Sampling is random, so :func:`check_sample_squashed_gaussian` checks what any correct
implementation satisfies: the log-probability matches the action it came with, the gradients
are the pathwise ones of a = tanh(μ + σ·ε), the standardised noise ε looks standard normal
(within five standard errors) and a seeded ``generator`` reproduces the draw.

The hidden grader calls the student's functions themselves on float32 tensors (and a seeded
``torch.Generator``) that the sandbox builds, and reads back the results and their gradients
(autograder/lessons/07_sac.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rlcourse.checks import CheckFailed, call_student, expect_close, passed
from rlcourse.checks import check_inputs_unchanged as _check_unchanged
from rlcourse.checks import float_tensor as _tensor
from rlcourse.checks import tensor_result as _as_numpy

HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)

# ---------------------------------------------------------------------------------------
# Closed forms (float64 numpy) and helpers
# ---------------------------------------------------------------------------------------


def log1m_tanh2(u) -> np.ndarray:
    """log(1 − tanh(u)²) = 2·(log 2 − u − softplus(−2u)), stable for any finite u (float64)."""
    u = np.asarray(u, dtype=np.float64)
    return 2.0 * (math.log(2.0) - u - np.logaddexp(0.0, -2.0 * u))


def squashed_log_prob_np(u, mean, log_std) -> np.ndarray:
    """log N(u; μ, σ²) − log(1 − tanh(u)²), summed over the last axis, in float64."""
    u, mean, log_std = (np.asarray(x, dtype=np.float64) for x in (u, mean, log_std))
    normal = -0.5 * ((u - mean) / np.exp(log_std)) ** 2 - log_std - HALF_LOG_2PI
    return (normal - log1m_tanh2(u)).sum(-1)


def _fmt(values) -> str:
    arr = np.asarray(values, dtype=float)
    if arr.ndim <= 1:
        return "[" + ", ".join(f"{v:g}" for v in arr.ravel()) + "]"
    return "[" + ", ".join(_fmt(row) for row in arr) + "]"


def _first_matching(arr: np.ndarray, mistakes: dict[str, np.ndarray], atol: float = 1e-4) -> str | None:
    for text, values in mistakes.items():
        values = np.asarray(values, dtype=np.float64)
        if values.shape == arr.shape and np.allclose(arr, values, atol=atol, rtol=1e-5, equal_nan=True):
            return text
    return None


# ---------------------------------------------------------------------------------------
# The log-density of the tanh-squashed Gaussian
# ---------------------------------------------------------------------------------------

#: (name, u, mean, log_std): [B, A] inputs. "moderate" has |u| < 3; "saturated" has tanh(u) = ±1
#: in float32 (|u| ≥ 9.01), where log(1 − tanh(u)²) computed naively is log(0) = −inf.
LOG_PROB_CASES = [
    ("moderate, one action dimension", [[0.0], [0.5], [-1.0], [2.0]], [[0.0], [0.0], [0.5], [1.0]],
     [[0.0], [0.0], [-0.5], [0.3]]),
    ("moderate, two action dimensions", [[0.3, -0.7], [1.5, 0.1]], [[0.0, -1.0], [1.0, 0.5]],
     [[-1.0, 0.2], [0.0, -0.3]]),
    ("saturated: tanh(u) rounds to ±1 in float32", [[12.0], [-20.0], [50.0]], [[11.0], [-20.5], [50.0]],
     [[0.0], [0.0], [0.0]]),
]


def _log_prob_mistakes(u, mean, log_std) -> dict[str, np.ndarray]:
    with np.errstate(all="ignore"):
        return _log_prob_mistakes_raw(u, mean, log_std)


def _log_prob_mistakes_raw(u, mean, log_std) -> dict[str, np.ndarray]:
    u, mean, log_std = (np.asarray(x, dtype=np.float64) for x in (u, mean, log_std))
    std = np.exp(log_std)
    normal = -0.5 * ((u - mean) / std) ** 2 - log_std - HALF_LOG_2PI
    corr = log1m_tanh2(u)
    return {
        ("that is the Gaussian log-density alone: a = tanh(u) changes the density, subtract "
         "Σ log(1 − tanh(u)²) (the log |det| of the Jacobian of tanh)."): normal.sum(-1),
        ("the correction has the wrong sign: log π(a) = log N(u; μ, σ²) − Σ log(1 − tanh(u)²); "
         "squashing concentrates the density, so log π(a) ≥ log N(u)."): (normal + corr).sum(-1),
        ("log_std is log σ: the standard deviation is exp(log_std), not log_std itself, and the "
         "normaliser is −log σ − ½ log 2π."): (-0.5 * ((u - mean) / log_std) ** 2 - np.log(np.abs(log_std))
                                                - HALF_LOG_2PI - corr).sum(-1),
        ("σ² was used where σ belongs: (u − μ)/σ with σ = exp(log_std), normaliser −log σ."):
            (-0.5 * ((u - mean) / std**2) ** 2 - 2 * log_std - HALF_LOG_2PI - corr).sum(-1),
        ("that is the mean over the action dimensions; the joint log-density is the SUM over the "
         "last dimension (the dimensions are independent)."): (normal - corr).mean(-1),
        ("a 1e-6 inside the log (log(1 − tanh(u)² + 1e-6)) caps the correction at log(1e-6) = −13.8; "
         "near saturation it is then far off. Use the exact identity "
         "log(1 − tanh(u)²) = 2·(log 2 − u − softplus(−2u)) (torch.nn.functional.softplus)."):
            (normal - np.log(1 - np.tanh(u.astype(np.float32)).astype(np.float64) ** 2 + 1e-6)).sum(-1),
    }


def check_squashed_gaussian_log_prob(squashed_gaussian_log_prob: Callable) -> None:
    """log N(u; μ, σ²) − Σ log(1 − tanh(u)²) against float64 closed forms: one and two action
    dimensions, shape [B], finite and exact where tanh saturates, differentiable, inputs untouched."""
    import torch

    name = "squashed_gaussian_log_prob"
    for label, u, mean, log_std in LOG_PROB_CASES:
        inputs = {"u": _tensor(u), "mean": _tensor(mean), "log_std": _tensor(log_std)}
        originals = {k: v.clone() for k, v in inputs.items()}
        call = f"{name}(u={_fmt(u)}, mean={_fmt(mean)}, log_std={_fmt(log_std)})"
        got = call_student(squashed_gaussian_log_prob, *inputs.values(), name=name)
        arr = _as_numpy(got, call, "a torch tensor of shape [B]")
        _check_unchanged(inputs, originals, call)
        want = squashed_log_prob_np(u, mean, log_std)
        if arr.shape != want.shape:
            hint = ("sum over the last dimension (.sum(-1)): one log-probability per sample, shape [B]."
                    if arr.shape == np.shape(u) else f"return one log-probability per row: shape [{len(u)}].")
            raise CheckFailed(f"{call} returned shape {arr.shape}; expected {want.shape} ({label}).\nHint: {hint}")
        if not np.all(np.isfinite(arr)):
            raise CheckFailed(
                f"{call} returned {_fmt(arr)} ({label}); expected the finite values {_fmt(want)}.\n"
                "Hint: in float32, tanh(u) is exactly ±1 once |u| > 9, so log(1 − tanh(u)²) = log(0) = −inf "
                "(and −inf − (−inf) = NaN in gradients). Use the identity log(1 − tanh(u)²) = "
                "2·(log 2 − u − softplus(−2u)), exact and finite for every u (torch.nn.functional.softplus)."
            )
        hint = _first_matching(arr, _log_prob_mistakes(u, mean, log_std)) or (
            "log π(a) = Σ_i [log N(u_i; μ_i, σ_i²) − log(1 − tanh(u_i)²)], σ = exp(log_std).")
        expect_close(arr, want, what="the log-probability", inputs=f"{call} ({label})", hint=hint,
                     atol=1e-4, rtol=1e-5)

    # The actor's loss needs gradients through log π: d/du = −(u − μ)/σ² + 2·tanh(u).
    u = _tensor([[0.5, -1.0], [2.0, 0.0]], grad=True)
    mean, log_std = _tensor([[0.0, 0.5], [1.0, 0.0]]), _tensor([[0.0, -0.5], [0.3, 0.0]])
    call = f"{name}(u={_fmt(u.detach())}, mean=..., log_std=...)"
    got = call_student(squashed_gaussian_log_prob, u, mean, log_std, name=name)
    if not isinstance(got, torch.Tensor) or not got.requires_grad:
        raise CheckFailed(f"{call}: the result carries no gradient with respect to u.\nHint: stay in torch "
                          "(no .numpy(), .item(), .detach() or torch.no_grad()): SAC's actor loss "
                          "α·log π(a|s) − Q(s, a) is differentiated through it.")
    (grad,) = torch.autograd.grad(got.sum(), u)
    u64, m64, s64 = (x.detach().double().numpy() for x in (u, mean, log_std))
    want_grad = -(u64 - m64) / np.exp(2 * s64) + 2 * np.tanh(u64)
    expect_close(grad.double().numpy(), want_grad, what="the gradient d log π / du", inputs=call,
                 hint="d/du [log N(u; μ, σ²) − log(1 − tanh²u)] = −(u − μ)/σ² + 2·tanh(u).", atol=1e-4, rtol=1e-4)
    passed(f"{name}: Gaussian minus Σ log(1 − tanh²u), summed over actions, finite where tanh saturates, "
           "differentiable")


# ---------------------------------------------------------------------------------------
# Reparameterised sampling
# ---------------------------------------------------------------------------------------


def _sample(fn: Callable, mean, log_std, seed: int | None, grad: bool = True):
    import torch

    m, s = _tensor(mean, grad=grad), _tensor(log_std, grad=grad)
    generator = None if seed is None else torch.Generator().manual_seed(seed)
    args = (m, s) if generator is None else (m, s, generator)
    out = call_student(fn, *args, name="sample_squashed_gaussian")
    call = f"sample_squashed_gaussian(mean [{len(mean)}, {len(mean[0])}], log_std, generator)"
    if not isinstance(out, tuple | list) or len(out) != 2:
        raise CheckFailed(f"{call} returned {type(out).__name__}; expected a pair (action, log_prob).\n"
                          "Hint: `return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std)`.")
    return m, s, out[0], out[1], call


def check_sample_squashed_gaussian(sample_squashed_gaussian: Callable) -> None:
    """(a, log π(a)) with a = tanh(μ + σ·ε): a in [−1, 1] of shape [B, A]; log π of [B] equal to
    the closed form at u = atanh(a); pathwise gradients; ε standard normal, independent across
    rows and columns; reproducible from ``generator``."""
    import torch

    rng = np.random.default_rng(7)
    B, A = 4000, 2
    mean = np.round(rng.uniform(-1.0, 1.0, (B, A)), 3).tolist()
    log_std = np.round(rng.uniform(-1.5, 0.0, (B, A)), 3).tolist()
    m, s, action, log_prob, call = _sample(sample_squashed_gaussian, mean, log_std, seed=1)
    a = _as_numpy(action, call + "[0]")
    lp = _as_numpy(log_prob, call + "[1]")
    if a.shape != (B, A):
        raise CheckFailed(f"{call}: the action has shape {a.shape}; expected ({B}, {A}), one per mean entry.\n"
                          "Hint: draw ε with the shape of mean: torch.randn(mean.shape, generator=generator).")
    if lp.shape != (B,):
        raise CheckFailed(f"{call}: log_prob has shape {lp.shape}; expected ({B},).\nHint: return your "
                          "squashed_gaussian_log_prob(u, mean, log_std), summed over the action dimension.")
    if np.abs(a).max() > 1.0:
        raise CheckFailed(f"{call}: actions reach {np.abs(a).max():.3g}; they must lie in [−1, 1].\n"
                          "Hint: squash the Gaussian sample: a = torch.tanh(u).")
    m64, s64 = np.asarray(mean), np.asarray(log_std)
    u = np.arctanh(np.clip(a, -1 + 1e-7, 1 - 1e-7))
    z = (u - m64) / np.exp(s64)
    ok = np.all(np.abs(a) < 0.999, axis=1)  # atanh of a float32 action is accurate here
    if not np.isclose(z[ok].std(), 1.0, atol=5 / math.sqrt(2 * ok.sum())):
        hint = ("the spread of u = atanh(a) around mean is not exp(log_std): u = mean + exp(log_std)·ε, "
                "ε ~ N(0, I).")
        if np.isclose((u - m64)[ok].std() / np.abs(s64[ok]).mean(), 1.0, atol=0.1):
            hint = "log_std is log σ: multiply ε by exp(log_std), not by log_std."
        raise CheckFailed(f"{call}: (atanh(a) − mean)/exp(log_std) has standard deviation {z[ok].std():.3f}; "
                          f"expected 1 ± {5 / math.sqrt(2 * ok.sum()):.3f}.\nHint: {hint}")
    if abs(z[ok].mean()) > 5 / math.sqrt(ok.sum()):
        raise CheckFailed(f"{call}: (atanh(a) − mean)/exp(log_std) has mean {z[ok].mean():.3f}; expected 0.\n"
                          "Hint: u = mean + exp(log_std)·ε with ε ~ N(0, I) (torch.randn), then a = tanh(u).")
    corr = float(np.corrcoef(z[ok, 0], z[ok, 1])[0, 1])
    if abs(corr) > 5 / math.sqrt(ok.sum()) or len(np.unique(z[ok, 0])) < ok.sum() // 2:
        raise CheckFailed(f"{call}: the noise is shared between rows or action dimensions (correlation "
                          f"{corr:.2f}).\nHint: draw one independent ε per entry of mean: "
                          "torch.randn(mean.shape, generator=generator).")
    want_lp = squashed_log_prob_np(u, m64, s64)
    bad = ok & ~np.isclose(lp, want_lp, atol=2e-3, rtol=1e-4)
    if bad.any():
        i = int(np.argmax(bad))
        hint = "log_prob must be log π(a) of the action you return: squashed_gaussian_log_prob(u, mean, log_std)."
        gauss = (-0.5 * z[i] ** 2 - s64[i] - HALF_LOG_2PI).sum()
        if np.isclose(lp[i], gauss, atol=2e-3):
            hint = ("that is the Gaussian log-density of u only: use your squashed_gaussian_log_prob, which "
                    "subtracts Σ log(1 − tanh(u)²).")
        raise CheckFailed(f"{call}: for row {i} (mean {_fmt(m64[i])}, log_std {_fmt(s64[i])}) the action is "
                          f"{_fmt(a[i])} and log_prob {lp[i]:.5g}, but log π of that action is "
                          f"{want_lp[i]:.5g}.\nHint: {hint}")

    # Pathwise gradients: da/dμ = 1 − a², da/d log σ = (1 − a²)·σε.
    if not isinstance(action, torch.Tensor) or not action.requires_grad:
        raise CheckFailed(
            f"{call}: the action carries no gradient with respect to mean and log_std.\nHint: this is the "
            "reparameterisation trick: compute u = mean + exp(log_std)·ε yourself (ε from torch.randn, "
            "which needs no gradient). Distribution.sample(), torch.normal(...) and .detach() cut the path.")
    g_mean, g_std = torch.autograd.grad(action.sum(), (m, s), retain_graph=True, allow_unused=True)
    if g_mean is None or g_std is None:
        raise CheckFailed(f"{call}: the action does not depend on {'mean' if g_mean is None else 'log_std'} "
                          "through autograd.\nHint: u = mean + exp(log_std)·ε, a = tanh(u).")
    sq = 1 - a**2
    expect_close(g_mean.double().numpy()[ok], sq[ok], what="d a / d mean", inputs=call, atol=1e-4, rtol=1e-3,
                 hint="for a = tanh(μ + σε), da/dμ = 1 − a²; sample ε without gradient and build u from mean.")
    expect_close(g_std.double().numpy()[ok], (sq * (u - m64))[ok], what="d a / d log_std", inputs=call,
                 atol=1e-3, rtol=1e-3, hint="for a = tanh(μ + exp(log σ)·ε), da/d log σ = (1 − a²)·σε.")
    if not isinstance(log_prob, torch.Tensor) or not log_prob.requires_grad:
        raise CheckFailed(f"{call}: log_prob carries no gradient.\nHint: compute it from the same u "
                          "(not u.detach()): the entropy term of the actor loss is differentiated through it.")
    g_mean, g_std = torch.autograd.grad(log_prob.sum(), (m, s), allow_unused=True)
    g_mean = np.zeros((B, A)) if g_mean is None else g_mean.double().numpy()
    g_std = np.zeros((B, A)) if g_std is None else g_std.double().numpy()
    expect_close(g_mean[ok], 2 * a[ok], what="d log π(a) / d mean (pathwise, through u)", inputs=call,
                 atol=2e-3, rtol=1e-3,
                 hint="pass the u = mean + σε you built (with its graph) to squashed_gaussian_log_prob; "
                      "with ε fixed, d log π/dμ = 2·tanh(u).")
    expect_close(g_std[ok], (-1 + 2 * a * (u - m64))[ok], what="d log π(a) / d log_std (pathwise)", inputs=call,
                 atol=2e-3, rtol=1e-3, hint="with ε fixed, d log π/d log σ = −1 + 2·tanh(u)·σε.")

    # Reproducible from generator; works without one.
    small_mean, small_std = [[0.0, 0.5], [1.0, -1.0], [0.2, 0.0]], [[0.0, -1.0], [-0.5, 0.2], [0.0, 0.0]]
    first = _as_numpy(_sample(sample_squashed_gaussian, small_mean, small_std, seed=5)[2], call)
    again = _as_numpy(_sample(sample_squashed_gaussian, small_mean, small_std, seed=5)[2], call)
    other = _as_numpy(_sample(sample_squashed_gaussian, small_mean, small_std, seed=6)[2], call)
    if not np.array_equal(first, again):
        raise CheckFailed("two generators seeded alike gave different actions.\nHint: draw ε from the "
                          "generator argument: torch.randn(mean.shape, generator=generator).")
    if np.array_equal(first, other):
        raise CheckFailed("generators with different seeds gave the same actions.\nHint: the noise must be "
                          "random, drawn from generator.")
    none = _as_numpy(_sample(sample_squashed_gaussian, small_mean, small_std, seed=None)[2], call)
    if none.shape != (3, 2):
        raise CheckFailed("sample_squashed_gaussian(mean, log_std) without a generator failed.\nHint: "
                          "torch.randn(..., generator=None) uses torch's global generator.")
    passed("sample_squashed_gaussian: a = tanh(μ + σε) in [−1, 1], matching log π, pathwise gradients, "
           "standard normal ε, reproducible from generator")


# ---------------------------------------------------------------------------------------
# The soft Q target
# ---------------------------------------------------------------------------------------

#: A batch of four transitions, the third terminal.
SOFT_Q_EXAMPLE = dict(
    reward=[1.0, 0.5, -1.0, 2.0],
    terminated=[0.0, 0.0, 1.0, 0.0],
    next_q1=[2.0, -1.0, 3.0, 0.0],
    next_q2=[1.0, 1.0, 5.0, -2.0],
    next_log_prob=[-1.0, 0.5, 2.0, -3.0],
)
#: min(Q1′, Q2′) = [1, −1, 3, −2]; minus α log π = 0.5·[−1, 0.5, 2, −3] → [1.5, −1.25, 2, −0.5];
#: y = r + 0.9·(1 − d)·that = [2.35, −0.625, −1, 1.55].
SOFT_Q_WANT = [2.35, -0.625, -1.0, 1.55]


def _soft_q_mistakes(ex: dict, alpha: float, gamma: float) -> dict[str, np.ndarray]:
    r, d, q1, q2, lp = (np.asarray(ex[k], dtype=float).reshape(-1) for k in SOFT_Q_EXAMPLE)
    lo, hi = np.minimum(q1, q2), np.maximum(q1, q2)
    boot = gamma * (1 - d)
    return {
        ("the entropy bonus has the wrong sign: the soft value is min Q′ − α·log π(a′|s′) (log π is "
         "negative for a spread-out policy, so −α log π is a bonus)."): r + boot * (lo + alpha * lp),
        ("that is TD3's clipped target without the entropy term: subtract α·log π(a′|s′) from the "
         "minimum of the critics."): r + boot * lo,
        ("−α·log π was added outside the bootstrap: it belongs to the NEXT state's soft value, "
         "r + γ(1 − d)·(min Q′ − α log π′), so it is discounted and dropped at termination."):
            r + boot * lo - alpha * lp,
        "that is max(Q1′, Q2′): SAC uses the SMALLER of the two target critics, as TD3.": r + boot * (hi - alpha * lp),
        "that is the mean of the two critics; take their minimum.": r + boot * ((q1 + q2) / 2 - alpha * lp),
        ("the third transition is terminal (terminated = 1): its target is just r = −1; multiply the "
         "whole bootstrap by (1 − terminated)."): r + gamma * (lo - alpha * lp),
        "did you leave out γ? y = r + γ(1 − terminated)·(min Q′ − α log π′).": r + (1 - d) * (lo - alpha * lp),
        "α multiplies log π: y = r + γ(1 − d)·(min Q′ − α·log π′), not (min Q′ − log π′).":
            r + boot * (lo - lp),
    }


def check_soft_q_target(soft_q_target: Callable) -> None:
    """Soft Q target (Haarnoja et al. 2018b, eqs. 3 and 7 with twin critics) on a hand-computed
    batch: minimum of the critics minus α log π′, no bootstrap at termination; shape [B] also for
    [B, 1] critics and a 0-d tensor α; inputs untouched."""
    import torch

    name = "soft_q_target"
    alpha, gamma = 0.5, 0.9
    for variant in ("floats", "[B, 1] critics and a tensor alpha"):
        inputs = {k: _tensor(v) for k, v in SOFT_Q_EXAMPLE.items()}
        a = alpha
        if variant != "floats":
            inputs["next_q1"] = inputs["next_q1"].reshape(-1, 1)
            inputs["next_q2"] = inputs["next_q2"].reshape(-1, 1)
            a = torch.tensor(alpha)
        originals = {k: v.clone() for k, v in inputs.items()}
        shapes = ", ".join(f"{k}={_fmt(v.numpy())}" for k, v in inputs.items())
        call = f"{name}({shapes}, alpha={alpha}, gamma={gamma}) ({variant})"
        got = call_student(soft_q_target, *inputs.values(), a, gamma, name=name)
        arr = _as_numpy(got, call, "a torch tensor of shape [4]")
        _check_unchanged(inputs, originals, call)
        if arr.shape != (4,):
            hint = ("a [B] tensor was combined with a [B, 1] one and broadcast to [B, B]; reshape every term "
                    "to [B] first (.reshape(-1))." if arr.shape == (4, 4) else
                    "return one target per transition, shape [B] (.reshape(-1) the [B, 1] critic outputs).")
            raise CheckFailed(f"{call} returned shape {arr.shape}; expected (4,).\nHint: {hint}")
        hint = _first_matching(arr, _soft_q_mistakes(SOFT_Q_EXAMPLE, alpha, gamma)) or (
            "y = r + γ(1 − terminated)·(min(Q1′, Q2′) − α·log π(a′|s′)).")
        expect_close(arr, SOFT_Q_WANT, what="the soft target", inputs=call, hint=hint, atol=1e-5, rtol=1e-5)
    passed(f"{name}: min of the critics minus α log π′, no bootstrap after termination, [B] also from "
           "[B, 1] critics")


# ---------------------------------------------------------------------------------------
# The temperature loss
# ---------------------------------------------------------------------------------------


def check_alpha_loss(alpha_loss: Callable) -> None:
    """J = −mean(log α · (log π + H̄)) (Haarnoja et al. 2018b, eq. 18 in log α): value, its
    gradient with respect to log α (sign: α falls when the entropy is above target, rises when
    below), a scalar, and no gradient into log_prob."""
    import torch

    name = "alpha_loss"
    cases = [
        # entropy estimate −mean(log π) = 0.95 > H̄ = −1: α must fall (positive gradient on log α)
        ("entropy above the target", 0.5, [-0.5, -1.5, 0.2, -2.0], -1.0),
        # −mean(log π) = −2.5 < H̄ = −1: α must rise
        ("entropy below the target", 0.1, [2.0, 3.0, 2.5], -1.0),
        ("two action dimensions, H̄ = −2", 2.0, [1.0, -4.0], -2.0),
    ]
    for label, alpha, lp, target in cases:
        log_alpha = torch.tensor(math.log(alpha), dtype=torch.float32, requires_grad=True)
        log_prob = _tensor(lp, grad=True)
        call = f"{name}(log_alpha=log({alpha:g}), log_prob={_fmt(lp)}, target_entropy={target:g}) ({label})"
        got = call_student(alpha_loss, log_alpha, log_prob, target, name=name)
        if not isinstance(got, torch.Tensor):
            raise CheckFailed(f"{call} returned {type(got).__name__}; expected a 0-d torch tensor (the loss to "
                              "call .backward() on).\nHint: compute it with torch operations on log_alpha.")
        if got.ndim != 0:
            raise CheckFailed(f"{call} returned shape {tuple(got.shape)}; expected a scalar.\nHint: average over "
                              "the batch with .mean().")
        inner = float(np.mean(lp)) + target
        want, want_grad = -math.log(alpha) * inner, -inner
        if not got.requires_grad:
            raise CheckFailed(f"{call}: the loss carries no gradient with respect to log_alpha.\nHint: compute it "
                              "from the log_alpha tensor (no .item(), .detach(), float(...)).")
        g_alpha, g_lp = torch.autograd.grad(got, (log_alpha, log_prob), allow_unused=True)
        value, grad = float(got.detach()), float(g_alpha) if g_alpha is not None else 0.0
        hint = "J(α) = −mean(log α · (log π(a|s) + H̄)), with log π treated as a constant."
        if math.isclose(value, -alpha * inner, rel_tol=1e-4, abs_tol=1e-6) and alpha != 1:
            hint = ("that is the loss in α, −mean(α·(log π + H̄)) (eq. 18 as printed); this course's agent "
                    "optimises log α, and the loss is written in log α: −mean(log α · (log π + H̄)).")
        elif math.isclose(value, -want, rel_tol=1e-4, abs_tol=1e-6):
            hint = ("the sign is flipped: with the minus sign, gradient descent lowers α when the entropy "
                    "−log π is above the target H̄ and raises it when below.")
        elif math.isclose(value, -math.log(alpha) * (float(np.mean(lp)) - target), rel_tol=1e-4, abs_tol=1e-6):
            hint = "it is log π + H̄ (H̄ = target_entropy is negative, e.g. −|A|), not log π − H̄."
        elif math.isclose(value, want * len(lp), rel_tol=1e-4, abs_tol=1e-6):
            hint = "average over the batch (.mean()), not .sum()."
        expect_close(value, want, what="the loss", inputs=call, hint=hint, atol=1e-5, rtol=1e-5)
        expect_close(grad, want_grad, what="d loss / d log_alpha", inputs=call, atol=1e-5, rtol=1e-5,
                     hint="the gradient with respect to log α is −mean(log π + H̄).")
        if g_lp is not None and float(g_lp.abs().max()) > 0:
            raise CheckFailed(f"{call}: the loss sends gradients into log_prob.\nHint: treat log π as a constant "
                              "(log_prob.detach()): the temperature loss must not change the actor.")
    passed(f"{name}: −mean(log α·(log π + H̄)), α falls above the target entropy and rises below, "
           "no gradient into log_prob")


__all__ = [
    "LOG_PROB_CASES",
    "SOFT_Q_EXAMPLE",
    "SOFT_Q_WANT",
    "check_alpha_loss",
    "check_sample_squashed_gaussian",
    "check_soft_q_target",
    "check_squashed_gaussian_log_prob",
    "log1m_tanh2",
    "squashed_log_prob_np",
]
