"""Visible checks for lesson 06 (TD3): the critic loss, target policy smoothing and the
delayed-update rule. (The soft update of the target networks is lesson 04's question, checked
by rlcourse.checks.lesson04.)

Each ``check_*`` function calls the student's implementation on small inputs whose answers
can be worked out by hand (closed forms, never :mod:`rlcourse`'s reference functions). On
success it prints one line and returns ``None``; on failure it raises
:class:`~rlcourse.checks.CheckFailed` naming the input, the expected and the returned
values, and a hint aimed at the most likely mistake.

Target policy smoothing is random, so it is checked exactly where it is deterministic
(no noise: the action, clipped to the bounds) and statistically elsewhere: the noise of a
large batch must stay within ±c, have mean 0, the standard deviation of a clipped normal and
the right share of clipped values (closed forms below, tolerances ≥ 5 standard errors), be
drawn per sample and per dimension, and come from the ``generator`` argument.

The hidden grader calls the same functions on float32 tensors and seeded ``torch.Generator``
objects (autograder/lessons/06_td3.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rlcourse.checks import CheckFailed, call_student, expect_close, passed
from rlcourse.checks import float_tensor as _tensor

# ---------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------


def _fmt(values) -> str:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0:
        return f"{float(arr):.6g}"
    return "[" + ", ".join(_fmt(row) for row in arr) + "]"


def _numpy(got, call: str, what: str) -> np.ndarray:
    import torch

    if isinstance(got, torch.Tensor):
        return got.detach().double().numpy()
    if isinstance(got, np.ndarray):
        return got.astype(np.float64)
    raise CheckFailed(f"{call} returned {type(got).__name__} {got!r}; expected a torch tensor ({what}).\n"
                      "Hint: compute with torch operations on the input tensors.")


def _phi(x: float) -> float:
    return math.exp(-0.5 * x * x) / math.sqrt(2 * math.pi)


def _Phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2)))


def clipped_normal_moments(noise_std: float, noise_clip: float) -> tuple[float, float]:
    """(standard deviation, P(|ε| = c)) of ε = clip(N(0, σ²), −c, c).

    With k = c/σ: E[ε²] = σ²(2Φ(k) − 1 − 2kφ(k)) + 2c²(1 − Φ(k)) and P(|ε| = c) = 2(1 − Φ(k)).
    """
    if noise_std == 0:
        return 0.0, 0.0
    if noise_clip == 0:
        return 0.0, 1.0
    k = noise_clip / noise_std
    tail = 1.0 - _Phi(k)
    second = noise_std**2 * (2 * _Phi(k) - 1 - 2 * k * _phi(k)) + 2 * noise_clip**2 * tail
    return math.sqrt(second), 2 * tail


# ---------------------------------------------------------------------------------------
# The critic loss
# ---------------------------------------------------------------------------------------

#: Two critics' values on a batch of three transitions and their shared target y.
CRITIC_LOSS_EXAMPLE = dict(q1=[1.0, 2.0, 3.0], q2=[0.0, 2.0, 5.0], target=[1.0, 0.0, 2.0])


def check_td3_critic_loss(td3_critic_loss: Callable) -> None:
    """L = mean (Q₁ − y)² + mean (Q₂ − y)² on a hand-computed batch: a scalar tensor, the same
    for [B] and [B, 1] critic outputs, gradients 2(Q_i − y)/B into each critic, none into y."""
    import torch

    name = "td3_critic_loss"
    ex = CRITIC_LOSS_EXAMPLE
    call = f"{name}(q1={_fmt(ex['q1'])}, q2={_fmt(ex['q2'])}, target={_fmt(ex['target'])})"
    # errors Q1 − y = [0, 2, 1] → 5/3; Q2 − y = [−1, 2, 3] → 14/3; L = 19/3
    want = 19.0 / 3.0
    mistakes = {
        19.0: "you summed the squared errors; average them over the batch (F.mse_loss, or ((q - y) ** 2).mean()).",
        19.0 / 6.0: "you averaged the two critics' losses; TD3 adds them: L = MSE(Q₁, y) + MSE(Q₂, y).",
        5.0 / 3.0: "you used only q1; both critics regress to the same target: add MSE(Q₂, y).",
        14.0 / 3.0: "you used only q2; add the first critic's MSE(Q₁, y) too.",
        2.0: ("you regressed min(Q₁, Q₂) to the target; the minimum belongs in the target y, and each critic "
              "is trained on its own error."),
        2.75: "you regressed the mean of the critics; each critic has its own squared error.",
        3.0: "that is the absolute error; TD3 uses the squared error (Q − y)².",
    }
    q1, q2, target = _tensor(ex["q1"], True), _tensor(ex["q2"], True), _tensor(ex["target"], True)
    got = call_student(td3_critic_loss, q1, q2, target, name=name)
    if not isinstance(got, torch.Tensor):
        raise CheckFailed(
            f"{call} returned {type(got).__name__} {got!r}; expected a scalar torch tensor.\nHint: return the loss "
            "tensor itself, not loss.item() or a float: the optimizer needs its gradient (loss.backward())."
        )
    if got.numel() != 1:
        raise CheckFailed(f"{call} returned a tensor of shape {tuple(got.shape)}; expected one number (a 0-d "
                          "tensor).\nHint: average the squared errors over the batch (.mean()).")
    value = float(got.detach())
    if not math.isclose(value, want, rel_tol=1e-5, abs_tol=1e-5):
        hint = next((text for v, text in mistakes.items() if math.isclose(value, v, rel_tol=1e-5)),
                    "L = mean over the batch of (Q₁ − y)² plus mean of (Q₂ − y)².")
        raise CheckFailed(f"{call} returned {value:.6g}; expected {want:.6g} = 5/3 + 14/3 (errors Q₁ − y = [0, 2, 1], "
                          f"Q₂ − y = [−1, 2, 3]).\nHint: {hint}")
    if not got.requires_grad:
        raise CheckFailed(f"{call} returned a tensor without gradient.\nHint: build the loss from q1 and q2 with torch "
                          "operations (no .item(), .numpy() or torch.tensor(...) in between).")
    got.reshape(()).backward()
    for critic, values, label in ((q1, ex["q1"], "q1"), (q2, ex["q2"], "q2")):
        grad = critic.grad
        expected = 2.0 * (np.array(values) - np.array(ex["target"])) / 3.0
        expect_close(None if grad is None else grad.numpy(), expected, what=f"the gradient of the loss with respect "
                     f"to {label}", inputs=call, atol=1e-5,
                     hint="d/dQ mean (Q − y)² = 2(Q − y)/B for each critic.")
    if target.grad is not None and float(target.grad.abs().sum()) != 0.0:
        raise CheckFailed(
            f"{call}: the gradient reached the target y (target.grad = {_fmt(target.grad.numpy())}).\nHint: the "
            "target is a fixed regression label, computed from the target networks; use target.detach() so "
            "that no gradient flows into it."
        )
    # Critics usually output [B, 1]; the loss must be the same.
    column = call_student(td3_critic_loss, q1.detach().reshape(-1, 1), q2.detach().reshape(-1, 1),
                          target.detach(), name=name)
    value = float(torch.as_tensor(column).detach().reshape(-1)[0]) if torch.as_tensor(column).numel() else math.nan
    if torch.as_tensor(column).numel() != 1 or not math.isclose(value, want, rel_tol=1e-5):
        raise CheckFailed(
            f"{name}(q1, q2 of shape [3, 1] (as critics output them), target of shape [3]) returned "
            f"{column!r}; expected {want:.6g}, as for q1, q2 of shape [3].\nHint: [3, 1] − [3] broadcasts to a "
            "[3, 3] matrix; bring the critics' outputs to the target's shape first "
            "(q1.reshape(target.shape) or .squeeze(1))."
        )
    passed(f"{name}: MSE(Q₁, y) + MSE(Q₂, y), gradients into both critics and none into y, [B, 1] critics too")


# ---------------------------------------------------------------------------------------
# Target policy smoothing
# ---------------------------------------------------------------------------------------

SMOOTHING_BATCH = 20_000


def _smoothing_call(fn: Callable, action, noise_std, noise_clip, low, high, generator, label: str):
    import torch

    before = action.clone()
    low_t = low if isinstance(low, float) else _tensor(low)
    high_t = high if isinstance(high, float) else _tensor(high)
    got = call_student(fn, action, noise_std, noise_clip, low_t, high_t, generator=generator,
                       name="target_policy_smoothing")
    call = f"target_policy_smoothing({label}, noise_std={noise_std:g}, noise_clip={noise_clip:g}, low={_fmt(low)}, " \
           f"high={_fmt(high)}, generator)"
    arr = _numpy(got, call, f"shape {list(action.shape)}")
    if not torch.equal(action, before):
        raise CheckFailed(f"{call} modified next_action.\nHint: build a new tensor (next_action + noise), do not "
                          "add the noise in place (+=, .add_()).")
    if arr.shape != tuple(action.shape):
        hint = ("the noise needs the shape of next_action, one value per sample and per dimension: "
                "torch.randn(next_action.shape, generator=generator).")
        raise CheckFailed(f"{call} returned shape {arr.shape}; expected {tuple(action.shape)}.\nHint: {hint}")
    if not np.all(np.isfinite(arr)):
        raise CheckFailed(f"{call} returned NaN or infinite values.")
    return arr, call


def _check_noise(noise: np.ndarray, noise_std: float, noise_clip: float, call: str) -> None:
    """Statistics of interior noise (bounds never reached) against the clipped normal."""
    n = noise.size
    biggest = float(np.abs(noise).max())
    if biggest > noise_clip + 1e-5:
        if abs(biggest - noise_std) < 1e-4:
            hint = "you clipped the noise at ±noise_std; clip it at ±noise_clip (c)."
        else:
            hint = ("clip the noise, not only the action: ε = clamp(noise_std · randn, −noise_clip, noise_clip), "
                    "then ã = clamp(a′ + ε, low, high).")
        raise CheckFailed(f"{call}: a noise value of {biggest:.4f} was added; the noise must stay within ±noise_clip "
                          f"= ±{noise_clip:g}.\nHint: {hint}")
    at_std = float(np.mean(np.abs(np.abs(noise) - noise_std) < 1e-5))
    if noise_std != noise_clip and at_std > 0.01:
        raise CheckFailed(f"{call}: {at_std:.0%} of the noise sits at ±noise_std = ±{noise_std:g}.\nHint: the noise "
                          "is clipped at ±noise_std; clip it at ±noise_clip (c), and check that noise_std (σ̃, the "
                          "Gaussian's standard deviation) and noise_clip are not swapped.")
    std_want, at_clip_want = clipped_normal_moments(noise_std, noise_clip)
    per_column = noise.std(axis=0)
    if np.any(per_column < 0.1 * std_want):
        raise CheckFailed(
            f"{call}: every sample of the batch got the same noise (its standard deviation over the batch is "
            f"{float(per_column.min()):.3g}).\nHint: draw one noise value per sample and per dimension: "
            "torch.randn(next_action.shape, generator=generator)."
        )
    if noise.shape[1] > 1:
        corr = np.corrcoef(noise[:, 0], noise[:, 1])[0, 1]
        # independent columns: |corr| ≤ 6/√B
        if abs(corr) > 6 / math.sqrt(noise.shape[0]):
            raise CheckFailed(
                f"{call}: the noise of the two action dimensions is correlated ({corr:.2f}); each dimension needs "
                "its own noise.\nHint: torch.randn(next_action.shape) (shape [B, A]), not [B, 1].")
    mean = float(noise.mean())
    # the mean of n values of sd ≤ σ: 6 standard errors
    if abs(mean) > 6 * std_want / math.sqrt(n) + 1e-6:
        raise CheckFailed(
            f"{call}: the noise has mean {mean:.4f}; expected 0.\nHint: the noise is Gaussian with mean 0, "
            "torch.randn (torch.rand is uniform on [0, 1))."
        )
    std = float(noise.std())
    at_clip = float(np.mean(np.abs(np.abs(noise) - noise_clip) < 1e-5))
    # The standard error of a sample standard deviation is sqrt(Var(ε²))/(2σ√n) ≤ 0.87σ/√n
    # (E[ε⁴] ≤ 3σ⁴, a clipped normal has lighter tails than a normal); of a share p, √(p(1−p)/n).
    std_tol = 6 * 0.87 * max(std_want, 1e-3) / math.sqrt(n)
    clip_tol = 6 * math.sqrt(max(at_clip_want * (1 - at_clip_want), 1e-4) / n)
    if abs(std - std_want) > std_tol or abs(at_clip - at_clip_want) > clip_tol:
        raise CheckFailed(
            f"{call}: the noise has standard deviation {std:.4f} and {at_clip:.1%} of it sits at ±noise_clip; "
            f"expected {std_want:.4f} and {at_clip_want:.1%} for ε = clip(N(0, {noise_std:g}²), ±{noise_clip:g}).\n"
            "Hint: noise_std is the standard deviation σ̃ of the Gaussian (noise_std * torch.randn(...)), "
            "noise_clip the bound c it is clipped to; do not swap them."
        )


def check_target_policy_smoothing(target_policy_smoothing: Callable) -> None:
    """ã = clip(a′ + clip(ε, −c, c), low, high), ε ~ N(0, σ̃²) per sample and dimension
    (Fujimoto et al. 2018, eq. 15): exact without noise; noise statistics of a large batch;
    per-dimension bounds; draws from ``generator`` only; the input is not modified."""
    import torch

    fn = target_policy_smoothing
    gen = torch.Generator().manual_seed
    # 1. No noise: the target action itself, clipped to the bounds.
    action = _tensor([[0.5, -0.2], [1.0, -1.0], [1.5, -3.0]])
    got, call = _smoothing_call(fn, action, 0.0, 0.5, -1.0, 1.0, gen(0), "next_action=" + _fmt(action.numpy()))
    expect_close(got, [[0.5, -0.2], [1.0, -1.0], [1.0, -1.0]], what="the result", inputs=call, atol=1e-6,
                 hint="with noise_std = 0 the noise is 0, and the result is next_action clipped to [low, high] "
                      "(the last row lies outside them).")

    # 2. Noise statistics, far from the bounds: TD3's σ̃ = 0.2, c = 0.5, then heavy clipping.
    rng = np.random.default_rng(0)
    for noise_std, noise_clip in ((0.2, 0.5), (0.5, 0.3)):
        base = rng.uniform(-0.5, 0.5, size=(SMOOTHING_BATCH, 2))
        action = _tensor(base)
        got, call = _smoothing_call(fn, action, noise_std, noise_clip, -3.0, 3.0, gen(1),
                                    f"next_action of shape [{SMOOTHING_BATCH}, 2] in [−0.5, 0.5]")
        _check_noise(got - action.double().numpy(), noise_std, noise_clip, call)

    # 3. Per-dimension bounds that bind: dimension 0 in [−2, 2] near its top, dimension 1 in
    #    [−0.5, 0.5] near its bottom. P(ã₀ = 2) = P(ε ≥ 0.1) = 1 − Φ(0.5); P(ã₁ = −0.5) = Φ(−0.25).
    low, high = [-2.0, -0.5], [2.0, 0.5]
    action = _tensor(np.tile([1.9, -0.45], (SMOOTHING_BATCH, 1)))
    got, call = _smoothing_call(fn, action, 0.2, 0.5, low, high, gen(2),
                                f"next_action = [[1.9, −0.45]] × {SMOOTHING_BATCH}")
    if np.any(got < np.array(low) - 1e-6) or np.any(got > np.array(high) + 1e-6):
        raise CheckFailed(
            f"{call}: results fall outside [low, high] (column minima {_fmt(got.min(0))}, maxima {_fmt(got.max(0))})."
            "\nHint: clip the smoothed action to the per-dimension bounds: torch.maximum(torch.minimum(a, high), "
            "low) (torch.clamp also takes tensor bounds)."
        )
    at_bound = [float(np.mean(np.isclose(got[:, 0], 2.0, atol=1e-6))),
                float(np.mean(np.isclose(got[:, 1], -0.5, atol=1e-6)))]
    want_bound = [1 - _Phi(0.1 / 0.2), _Phi(-0.05 / 0.2)]
    tol = 6 * math.sqrt(0.25 / SMOOTHING_BATCH)
    if any(abs(g - w) > tol for g, w in zip(at_bound, want_bound, strict=True)):
        raise CheckFailed(
            f"{call}: {at_bound[0]:.1%} of dimension 0 ended at its bound 2 and {at_bound[1]:.1%} of dimension 1 at "
            f"its bound −0.5; expected {want_bound[0]:.1%} and {want_bound[1]:.1%}.\nHint: add the clipped noise "
            "first, then clip the sum to [low, high], each dimension to its own bounds (low and high are tensors "
            "of shape [A] here)."
        )

    # 4. The generator: the same seed gives the same noise, another seed other noise, and the
    #    global torch generator is left alone.
    action = torch.zeros(64, 3)
    state = torch.get_rng_state()
    first, call = _smoothing_call(fn, action, 0.2, 0.5, -1.0, 1.0, gen(7), "next_action = zeros [64, 3]")
    second, _ = _smoothing_call(fn, action, 0.2, 0.5, -1.0, 1.0, gen(7), "next_action = zeros [64, 3]")
    other, _ = _smoothing_call(fn, action, 0.2, 0.5, -1.0, 1.0, gen(8), "next_action = zeros [64, 3]")
    if not np.array_equal(first, second) or np.array_equal(first, other) or not torch.equal(state,
                                                                                            torch.get_rng_state()):
        raise CheckFailed(
            f"{call}: two generators seeded alike gave {'the same' if np.array_equal(first, second) else 'different'} "
            f"noise, two seeded differently gave {'the same' if np.array_equal(first, other) else 'different'} noise."
            "\nHint: draw the noise from the generator argument, torch.randn(shape, generator=generator), so that "
            "a seed reproduces a run (not from torch's global generator, and do not reseed anything)."
        )
    passed("target_policy_smoothing: exact without noise, clipped N(0, σ̃²) noise per sample and dimension, "
           "per-dimension bounds, draws from generator")


# ---------------------------------------------------------------------------------------
# Delayed policy updates
# ---------------------------------------------------------------------------------------


def _schedule(flags) -> str:
    return "".join("U" if flag else "." for flag in flags)


def check_policy_update_due(policy_update_due: Callable) -> None:
    """True after critic updates d, 2d, 3d, … (counted from 1); every update for d = 1."""
    name = "policy_update_due"
    for delay in (2, 1, 3, 5):
        got = [call_student(policy_update_due, n, delay, name=name) for n in range(1, 16)]
        bad = [g for g in got if not isinstance(g, (bool, np.bool_))]
        if bad:
            raise CheckFailed(f"{name}(critic_updates, policy_delay={delay}) returned {bad[0]!r}; expected True or "
                              "False.\nHint: return a comparison, e.g. `... == 0`.")
        want = [n % delay == 0 for n in range(1, 16)]
        if [bool(g) for g in got] != want:
            if [bool(g) for g in got] == [(n - 1) % delay == 0 for n in range(1, 16)]:
                hint = ("you update after critic updates 1, 1 + d, …; critic_updates counts the updates done so far "
                        "(the first call has critic_updates = 1), and the first policy update comes after the d-th.")
            elif all(got) and delay > 1:
                hint = "with policy_delay = d > 1 the actor is updated on only one in d critic updates."
            else:
                hint = "the actor and the targets are updated once every d critic updates: critic_updates % d == 0."
            raise CheckFailed(
                f"{name}(critic_updates = 1…15, policy_delay={delay}) gave {_schedule(got)} (U = update); "
                f"expected {_schedule(want)}.\nHint: {hint}"
            )
    passed(f"{name}: the actor and the target networks move after every d-th critic update")


__all__ = [
    "CRITIC_LOSS_EXAMPLE",
    "SMOOTHING_BATCH",
    "check_policy_update_due",
    "check_target_policy_smoothing",
    "check_td3_critic_loss",
    "clipped_normal_moments",
]
