"""Hidden grading of lesson 06 (the source notebook's hidden tests run these cases too).

Every input is drawn from the generator each ``cases`` function is given (the course secret's).

* ``td3_critic_loss`` against rlcourse.td3 on random float32 batches (float32 tolerances): a
  0-d float tensor, whose gradients with respect to the critics' values are the reference's
  (2(Q_i − y)/B) and which sends none into the target y.
* ``target_policy_smoothing`` is random: without noise it must return the clipped action
  exactly; with noise, on large batches far from the bounds, the noise ã − a′ must stay within
  ±c and match the clipped normal's mean, standard deviation and share at ±c (closed forms in
  rlcourse.checks.lesson06, six standard errors), with uncorrelated dimensions and a spread over
  the batch; where the bounds bind, every result must lie within them and the share at each
  bound must match P(a′ + ε beyond it). Repeated seeds must repeat, another seed must differ.
* ``policy_update_due`` on the first 35 critic updates for delays 1, 2 and three random ones,
  and on large update counts (multiples of the delay and not).

The torch functions get float32 tensors and, for the noise, a seeded ``torch.Generator`` (the
sandbox builds them from the grader's numbers and sends the tensor they return back as plain
data); the smoothed action may be a float tensor or array of the action's shape.

The soft (Polyak) update is graded once, in lesson 04 (autograder/lessons/04_dqn.py); lesson 06
imports rlcourse.common.networks.soft_update.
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
    TorchRng,
    as_tensor,
    expect_close,
    single,
)
from rlcourse.checks import lesson06 as checks
from rlcourse.checks.lesson06 import clipped_normal_moments

# --------------------------------------------------------------------------- critic loss


def critic_loss_cases(rng: np.random.Generator) -> list[Case]:
    import torch

    from rlcourse.td3 import td3_critic_loss as reference

    cases = []
    for k in range(60):
        B = int(rng.choice([1, 2, 7, 64, 256]))
        column = k % 3 == 0  # critics' [B, 1] outputs, as networks give them
        shape = (B, 1) if column else (B,)
        scale = float(rng.choice([0.1, 1.0, 30.0]))
        q1, q2 = scale * rng.normal(size=shape), scale * rng.normal(size=shape)
        target = scale * rng.normal(size=B)
        batch = [np.asarray(x, dtype=np.float32) for x in (q1, q2, target)]  # as the agent passes it
        inputs = [torch.tensor(x, requires_grad=True) for x in batch]
        loss = reference(*inputs)
        loss.backward()
        want = float(loss.detach())
        # the reference's gradients: 2(Q_i − y)/B into each critic (none into y: it is detached)
        want_grads = [x.grad.numpy().astype(np.float64) for x in inputs[:2]]
        label = f"a random batch (B={B}, critics {'[B, 1]' if column else '[B]'})"

        def check(case: Case, out: Output, want=want, want_grads=want_grads, B=B, label=label) -> None:
            got = float(as_tensor(single(out), (), label))
            if not math.isclose(got, want, rel_tol=1e-4, abs_tol=1e-5):
                raise Mismatch(f"{label}: wrong loss")
            if len(out.grads) != 3:
                raise Mismatch(f"{label}: the gradients could not be read back")
            for grad, want_grad in zip(out.grads[:2], want_grads, strict=True):
                if grad is None:
                    raise Mismatch(f"{label}: no gradient reaches the critics "
                                   "(build the loss from q1 and q2 with torch operations)")
                got_grad = as_tensor(grad, want_grad.shape, f"{label}: the gradient with respect to a critic")
                expect_close(got_grad, want_grad, f"{label}: the gradient with respect to a critic",
                             atol=1e-5, rtol=1e-4)
            if out.grads[2] is not None:
                got_grad = as_tensor(out.grads[2], (B,), f"{label}: the gradient with respect to the target")
                if np.any(got_grad != 0):
                    raise Mismatch(f"{label}: the gradient reaches the target y (detach it)")

        cases.append(Case(label, tuple(Tensor(x, requires_grad=True) for x in batch), check, grads=(0, 1, 2)))
    return cases


# --------------------------------------------------------------------------- target policy smoothing

BIG = 20_000


# Ranges of noise_clip / noise_std: the share of the noise clipped to ±c is 2(1 − Φ(ratio)).
_CLIP_REGIMES = [
    ("noise mostly clipped", 0.3, 0.7),
    ("noise_clip near noise_std", 0.9, 1.1),
    ("noise sometimes clipped", 1.5, 3.0),
    ("noise never clipped", 6.0, 9.0),
]


def _smoothing_settings(rng: np.random.Generator) -> list[dict]:
    """Statistical cases: actions far inside the bounds, so only the noise shapes the result.
    Every clipping regime once with one action dimension and once with several (2 to 4)."""
    settings = []
    for name, lo, hi in _CLIP_REGIMES:
        for A in (1, int(rng.integers(2, 5))):
            noise_std = float(np.exp(rng.uniform(np.log(0.05), np.log(1.0))))
            noise_clip = noise_std * float(rng.uniform(lo, hi))
            action = rng.uniform(-0.5, 0.5, size=(BIG // A, A))
            bound = 0.5 + noise_clip + float(rng.uniform(0.5, 3.0))  # never reached
            settings.append({"label": f"a large batch, {name}, A={A}", "action": action, "noise_std": noise_std,
                             "noise_clip": noise_clip, "low": -bound, "high": bound})
    return settings


def _binding_bounds(rng: np.random.Generator, A: int, noise_std: float,
                    noise_clip: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One action row and per-dimension bounds, each dimension near its upper bound, its lower
    bound, both (an interval narrower than 2c), or neither. A bound in reach lies between 0.1σ
    and min(2σ, 0.9c) from the action, so P(clipped to it) is at least 2%, far from the
    Poisson regime where six standard errors would not hold; one out of reach lies beyond c."""
    def near() -> float:
        return min(noise_std * float(rng.uniform(0.1, 2.0)), 0.9 * noise_clip)

    def far() -> float:
        return noise_clip + float(rng.uniform(0.05, 1.5))

    kinds = rng.choice(["high", "low", "both", "neither"], size=A)
    kinds[int(rng.integers(A))] = rng.choice(["high", "low", "both"])  # at least one bound binds
    a = rng.uniform(-1.5, 1.5, size=A)
    high = a + np.array([near() if k in ("high", "both") else far() for k in kinds])
    low = a - np.array([near() if k in ("low", "both") else far() for k in kinds])
    return a, low, high


def _smoothed(out: Output, shape: tuple[int, ...], label: str) -> np.ndarray:
    # a float tensor (or array, as the visible check accepts) of the action's shape
    return as_tensor(single(out), shape, label, or_array=True)


def _noise_check(action: np.ndarray, noise_std: float, noise_clip: float, label: str):
    std_want, at_clip_want = clipped_normal_moments(noise_std, noise_clip)

    def check(case: Case, out: Output) -> None:
        got = _smoothed(out, action.shape, label)
        noise = got - action
        n = noise.size
        if np.abs(noise).max() > noise_clip + 1e-5:
            raise Mismatch(f"{label}: the noise exceeds ±noise_clip")
        if abs(noise.mean()) > 6 * std_want / math.sqrt(n) + 1e-6:
            raise Mismatch(f"{label}: the noise does not have mean 0")
        if abs(noise.std() - std_want) > 6 * 0.87 * std_want / math.sqrt(n) + 1e-6:
            raise Mismatch(f"{label}: the noise has the wrong standard deviation")
        at_clip = float(np.mean(np.abs(np.abs(noise) - noise_clip) < 1e-5))
        if abs(at_clip - at_clip_want) > 6 * math.sqrt(max(at_clip_want * (1 - at_clip_want), 1e-4) / n):
            raise Mismatch(f"{label}: the wrong share of the noise is clipped to ±noise_clip")
        if np.any(noise.std(axis=0) < 0.5 * std_want):
            raise Mismatch(f"{label}: the noise does not vary over the batch (one draw per sample)")
        if action.shape[1] > 1:
            corr = np.corrcoef(noise, rowvar=False)
            off = np.abs(corr[~np.eye(len(corr), dtype=bool)])
            if off.max() > 6 / math.sqrt(noise.shape[0]):
                raise Mismatch(f"{label}: the action dimensions share their noise (one draw per dimension)")

    return check


def _exact_check(want: np.ndarray, label: str):
    def check(case: Case, out: Output) -> None:
        got = _smoothed(out, want.shape, label)
        expect_close(got, want, label, atol=1e-6, rtol=1e-6)

    return check


def _bounds_check(action: np.ndarray, noise_std: float, noise_clip: float, low: np.ndarray, high: np.ndarray,
                  label: str):
    # P(result = high_j) = P(ε ≥ high_j − a_j) for a clipped normal ε (0 if that exceeds c).
    def tail(x: float) -> float:
        if x > noise_clip:
            return 0.0
        return 0.5 * math.erfc(x / (noise_std * math.sqrt(2)))

    a = action[0]
    want_high = np.array([tail(h - x) for h, x in zip(high, a, strict=True)])
    want_low = np.array([tail(x - lo) for lo, x in zip(low, a, strict=True)])

    def check(case: Case, out: Output) -> None:
        got = _smoothed(out, action.shape, label)
        if np.any(got < low - 1e-6) or np.any(got > high + 1e-6):
            raise Mismatch(f"{label}: results outside [low, high]")
        inside = (got > low + 1e-6) & (got < high - 1e-6)
        if np.any(np.abs(got - action)[inside] > noise_clip + 1e-5):
            raise Mismatch(f"{label}: the noise exceeds ±noise_clip")
        n = got.shape[0]
        for share, want in ((np.isclose(got, high, atol=1e-6).mean(0), want_high),
                            (np.isclose(got, low, atol=1e-6).mean(0), want_low)):
            if np.any(np.abs(share - want) > 6 * np.sqrt(np.maximum(want * (1 - want), 1e-4) / n)):
                raise Mismatch(f"{label}: the wrong share of results is clipped to the bounds")

    return check


def _tensors(args: tuple) -> tuple:
    # the arrays as float32 tensors, as the agent passes them (float bounds stay floats)
    return tuple(Tensor(np.asarray(a, dtype=np.float32)) if isinstance(a, np.ndarray) else a for a in args)


def smoothing_cases(rng: np.random.Generator) -> list[Case]:
    cases: list[Case] = []

    def next_seed() -> TorchRng:
        return TorchRng(int(rng.integers(2**31)))

    # 1. no noise: the action clipped to the bounds, exactly (scalar and per-dimension bounds);
    #    every third case without a generator (torch's global one), as the notebook calls it
    for k in range(12):
        B, A = int(rng.choice([1, 4, 32])), int(rng.choice([1, 2, 6]))
        if k % 2:
            low, high = -rng.uniform(0.5, 3.0, size=A), rng.uniform(0.5, 3.0, size=A)
        else:
            low, high = -float(rng.uniform(0.5, 3.0)), float(rng.uniform(0.5, 3.0))
        action = 1.3 * rng.uniform(np.broadcast_to(low, (A,)), np.broadcast_to(high, (A,)), size=(B, A))
        want = np.clip(action, low, high).astype(np.float32).astype(np.float64)
        label = f"noise_std=0 (B={B}, A={A}, {'per-dimension' if k % 2 else 'scalar'} bounds)"
        kwargs = {} if k % 3 == 2 else {"generator": next_seed()}
        if not kwargs:
            label += ", no generator"
        cases.append(Case(label, _tensors((action, 0.0, float(rng.choice([0.0, rng.uniform(0.1, 1.0)])), low, high)),
                          _exact_check(want, label), kwargs=kwargs))
    # 2. noise statistics far from the bounds
    for s in _smoothing_settings(rng):
        cases.append(Case(s["label"], _tensors((s["action"], s["noise_std"], s["noise_clip"], s["low"], s["high"])),
                          _noise_check(s["action"], s["noise_std"], s["noise_clip"], s["label"]),
                          kwargs={"generator": next_seed()}))
    # 3. bounds that bind, per dimension (noise_clip below, near and above noise_std)
    for ratio in (rng.uniform(0.6, 0.9), rng.uniform(1.1, 1.6), rng.uniform(2.0, 3.0)):
        A = int(rng.integers(2, 4))
        noise_std = float(rng.uniform(0.1, 0.4))
        noise_clip = noise_std * float(ratio)
        a, low_arr, high_arr = _binding_bounds(rng, A, noise_std, noise_clip)
        action = np.tile(a, (BIG // A, 1))
        label = f"per-dimension bounds that bind (A={A})"
        cases.append(Case(label, _tensors((action, noise_std, noise_clip, low_arr, high_arr)),
                          _bounds_check(action, noise_std, noise_clip, low_arr, high_arr, label),
                          kwargs={"generator": next_seed()}))
    # 4. without a generator (torch's global one): still a valid smoothed action
    action = rng.uniform(-0.5, 0.5, size=(BIG // 2, 2))
    noise_std = float(rng.uniform(0.1, 0.5))
    noise_clip = noise_std * float(rng.uniform(1.5, 3.0))
    label = "no generator given"
    cases.append(Case(label, _tensors((action, noise_std, noise_clip, -5.0, 5.0)),
                      _noise_check(action, noise_std, noise_clip, label)))
    # 5. reproducibility: the same seed twice, then another (checked in smoothing_final)
    action = rng.uniform(-0.5, 0.5, size=(256, 3))
    seed = int(rng.integers(2**31))
    for label, rng_seed in (("reproducibility", seed), ("reproducibility", seed), ("another seed", seed + 1)):
        def check(case: Case, out: Output, label=label) -> None:
            _smoothed(out, (256, 3), label)

        cases.append(Case(label, _tensors((action, 0.2, 0.5, -1.0, 1.0)), check,
                          kwargs={"generator": TorchRng(rng_seed)}))
    return cases


def smoothing_final(cases: list[Case], outputs: list[Output]) -> None:
    a, b, c = (_smoothed(o, (256, 3), "reproducibility") for o in outputs[-3:])
    if not np.array_equal(a, b):
        raise Mismatch("the same generator seed must give the same noise (draw it from the generator argument)")
    if np.array_equal(a, c):
        raise Mismatch("different generator seeds must give different noise (draw it from the generator argument)")


# --------------------------------------------------------------------------- delayed updates


def delay_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    # every count of the first 35 updates, where an off-by-one shows; 1 and 2 always (no delay,
    # the paper's), then three other delays
    delays = [1, 2, *(int(d) for d in rng.choice(np.arange(3, 11), size=3, replace=False))]
    for delay in delays:
        for n in range(1, 36):
            label = f"policy_delay={delay}"

            def check(case: Case, out: Output, want=(n % delay == 0), label=label) -> None:
                got = single(out)
                if type(got) is not bool:
                    raise Mismatch(f"{label}: expected True or False")
                if got != want:
                    raise Mismatch(f"{label}: wrong decision for some critic update counts")

            cases.append(Case(label, (n, delay), check))
    # large counts: a multiple of the delay, and (for delays above 1) one that is not
    large = []
    for delay in delays:
        multiple = delay * int(rng.integers(500, 10**6))
        large.append((multiple, delay))
        if delay > 1:
            large.append((multiple + int(rng.integers(1, delay)), delay))
    for n, delay in large:
        def check(case: Case, out: Output, want=(n % delay == 0)) -> None:
            if single(out) is not want:
                raise Mismatch("large update counts: wrong decision")

        cases.append(Case("large update counts", (n, delay), check))
    return cases


QUESTIONS = [
    GradedQuestion("test_td3_critic_loss", "td3_critic_loss", critic_loss_cases, visible=checks.check_td3_critic_loss),
    GradedQuestion("test_target_policy_smoothing", "target_policy_smoothing", smoothing_cases,
                   final=smoothing_final, visible=checks.check_target_policy_smoothing),
    GradedQuestion("test_policy_update_due", "policy_update_due", delay_cases, visible=checks.check_policy_update_due),
]
