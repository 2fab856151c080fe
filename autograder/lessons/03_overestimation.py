"""Hidden grading of lesson 03. The inputs are drawn from the generator each ``cases``
function is given (the course secret's).

* ``max_estimator_bias`` and ``double_estimator_bias`` are Monte Carlo estimates: each is
  compared with its exact expectation, computed here by numerical integration, within six
  standard errors (the exact standard deviation of one sample, also by integration, over
  √n). Two calls with one seed must agree exactly, and a third seed must differ.
* ``double_q_learning_update`` flips a coin: each case must equal one of the two branches
  of rlcourse.tabular's reference (run with a fixed coin), exactly; over all cases Q1 must be
  picked about half the time, repeated seeds must pick the same table, and one input with
  many seeds must see both tables.
* ``double_dqn_target`` and ``clipped_double_q_target`` against rlcourse.dqn and rlcourse.td3,
  on float32 tensors (the sandbox builds them from the grader's numbers and sends the result
  back as plain data): the answer is a float tensor (or array) of the reference's shape.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import numpy as np
from scipy import integrate, special

import rlcourse.tabular as ref
from autograder.spec import (
    Case,
    GradedQuestion,
    Mismatch,
    Output,
    Rng,
    Tensor,
    as_array,
    as_number,
    as_tensor,
    expect_close,
    single,
    unchanged,
)
from rlcourse.checks import lesson03 as checks

# --------------------------------------------------------------------------- exact moments


class _Noise:
    """CDF, density and variance of the errors: normal (σ = scale) or uniform on [−scale, scale]."""

    def __init__(self, noise: str, scale: float) -> None:
        self.normal, self.scale = noise == "normal", scale

    def cdf(self, x: np.ndarray) -> np.ndarray:
        if self.normal:
            return special.ndtr(x / self.scale)
        return np.clip((x + self.scale) / (2 * self.scale), 0.0, 1.0)

    def pdf(self, x: np.ndarray) -> np.ndarray:
        if self.normal:
            return np.exp(-0.5 * (x / self.scale) ** 2) / (self.scale * math.sqrt(2 * math.pi))
        return (np.abs(x) <= self.scale) / (2 * self.scale)

    def var(self) -> float:
        return self.scale**2 if self.normal else self.scale**2 / 3


def _support(mu: np.ndarray, scale: float, noise: str) -> tuple[float, float, list[float]]:
    width = 12.0 * scale if noise == "normal" else scale
    lo, hi = float(mu.min() - width), float(mu.max() + width)
    edges = mu if noise == "normal" else np.concatenate([mu - scale, mu + scale])
    points = sorted({float(p) for p in edges if lo < p < hi})
    return lo, hi, points


def _quad(fn, lo: float, hi: float, points: list[float]):
    # Piecewise over the breakpoints, so that narrow peaks far apart are not missed; fn may
    # return a vector (scipy's quad_vec).
    knots = [lo, *points, hi]
    return sum(integrate.quad_vec(fn, a, b, epsabs=1e-12, epsrel=1e-10)[0]
               for a, b in zip(knots[:-1], knots[1:], strict=True) if b > a)


@cache
def max_moments(mu: tuple[float, ...], scale: float, noise: str) -> tuple[float, float]:
    """Mean and standard deviation of X = max_a (mu_a + ε_a), ε_a iid (normal σ = scale, or
    uniform on [−scale, scale]), from its CDF F(x) = Π_a F_ε(x − mu_a) on [lo, hi]:
    E[X] = lo + ∫(1 − F), E[(X − lo)²] = ∫ 2(x − lo)(1 − F)."""
    mu_arr = np.asarray(mu, dtype=float)
    if scale == 0:
        return float(mu_arr.max()), 0.0
    dist = _Noise(noise, scale)
    lo, hi, points = _support(mu_arr, scale, noise)

    def tail(x: float) -> np.ndarray:
        above = 1.0 - float(np.prod(dist.cdf(x - mu_arr)))
        return np.array([above, 2.0 * (x - lo) * above])

    first, second = _quad(tail, lo, hi, points)
    mean = lo + float(first)
    return mean, math.sqrt(max(float(second) - (mean - lo) ** 2, 0.0))


@cache
def double_moments(mu: tuple[float, ...], scale: float, noise: str) -> tuple[float, float]:
    """Mean and standard deviation of mu_{a*} + ε^B_{a*}, a* = argmax_a (mu_a + ε^A_a), with
    P(a* = a) = ∫ f(x − mu_a) Π_{b≠a} F(x − mu_b) dx."""
    mu_arr = np.asarray(mu, dtype=float)
    if scale == 0:
        return float(mu_arr.max()), 0.0
    dist = _Noise(noise, scale)
    lo, hi, points = _support(mu_arr, scale, noise)

    def density_of_winner(x: float) -> np.ndarray:
        F, f = dist.cdf(x - mu_arr), dist.pdf(x - mu_arr)
        before = np.concatenate([[1.0], np.cumprod(F)[:-1]])            # Π_{b<a} F_b
        after = np.concatenate([np.cumprod(F[::-1])[::-1][1:], [1.0]])  # Π_{b>a} F_b
        return f * before * after

    probs = np.asarray(_quad(density_of_winner, lo, hi, points), dtype=float)
    probs /= probs.sum()
    mean = float(probs @ mu_arr)
    var = float(probs @ mu_arr**2 - mean**2) + float(dist.var())
    return mean, math.sqrt(max(var, 0.0))


# --------------------------------------------------------------------------- estimators


def _estimator_settings(rng: np.random.Generator) -> list[tuple[str, np.ndarray, float, str, int]]:
    """(label, true values, noise scale, noise, n_samples) of the hidden estimator cases: the
    kinds are fixed (ties, far apart, one action, no noise, many actions, close values), the
    numbers drawn."""
    def level() -> float:
        return float(np.round(rng.normal(scale=5.0), 3))

    def spread(lo: float, hi: float) -> float:
        return float(np.round(rng.uniform(lo, hi), 3))

    settings = [
        ("equal values, normal noise", np.full(int(rng.integers(3, 9)), level()), spread(0.5, 2.0), "normal", 30_000),
        ("equal values, uniform noise", np.full(int(rng.integers(5, 13)), level()), spread(0.5, 2.0), "uniform",
         30_000),
        ("2 equal values, small sigma", np.full(2, level()), spread(0.1, 0.5), "normal", 30_000),
        # sigma at most 1.5 against gaps of 20 or more: the largest value wins almost always
        ("well separated values", level() + spread(20.0, 60.0) * rng.permutation(3), spread(0.5, 1.5), "normal",
         20_000),
        ("one action", np.array([level()]), spread(0.5, 3.0), "uniform", 20_000),
        ("no noise", np.round(rng.normal(scale=2.0, size=int(rng.integers(2, 6))), 3), 0.0, "normal", 50),
        ("40 equal values", np.full(40, level()), spread(0.5, 2.0), "normal", 5_000),
        ("close values, uniform noise", level() + spread(0.1, 0.4) * rng.permutation(int(rng.integers(3, 7))),
         spread(0.5, 2.0), "uniform", 30_000),
    ]
    for k in range(8):
        m = int(rng.integers(2, 13))
        mu = np.round(rng.normal(scale=float(rng.choice([0.2, 1.0, 3.0])), size=m), 3)
        scale = float(rng.choice([0.5, 1.0, 2.5]))
        noise = "normal" if k % 2 == 0 else "uniform"
        settings.append((f"random values (m={m}, {noise} noise)", mu, scale, noise, 30_000))
    return settings


def _estimator_cases(rng: np.random.Generator, moments) -> list[Case]:
    cases = []
    for label, mu, scale, noise, n in _estimator_settings(rng):
        mean, sd = moments(tuple(float(v) for v in mu), scale, noise)
        want, tol = mean - float(mu.max()), 6.0 * sd / math.sqrt(n) + 1e-9
        original = mu.copy()

        def check(case: Case, out: Output, mu=original, want=want, tol=tol, label=label) -> None:
            value = as_number(single(out), label)
            unchanged(out, [mu], f"{label}: true_values must not be modified;")
            if abs(value - want) > tol:
                raise Mismatch(f"{label}: the estimated bias is off by more than six standard errors")

        # without noise the noise kind cannot matter: called with the default, as the notebook does
        kwargs = {} if scale == 0 else {"noise": noise}
        cases.append(Case(label, (mu.copy(), scale, n, Rng(int(rng.integers(2**31)))), check, kwargs=kwargs,
                          report=(0,)))
    # Reproducibility: the same seed twice, then another seed (checked in _reproducible), with
    # the default noise.
    seed = int(rng.integers(2**31))
    for label, rng_seed in (("reproducibility", seed), ("reproducibility", seed), ("another seed", seed + 1)):
        def check(case: Case, out: Output, label=label) -> None:
            as_number(single(out), label)

        cases.append(Case(label, (np.zeros(4), 1.0, 300, Rng(rng_seed)), check))
    return cases


def _reproducible(cases: list[Case], outputs: list[Output]) -> None:
    a, b, c = (single(o) for o in outputs[-3:])
    if a != b:
        raise Mismatch("the same seed must give the same estimate (draw every random number from rng)")
    if a == c:
        raise Mismatch("different seeds should give different estimates (draw every random number from rng)")


# --------------------------------------------------------------------------- double Q-learning


class _Coin:
    """Stands in for the generator in the reference: a fixed coin, so both branches are known."""

    def __init__(self, value: float) -> None:
        self.value = value

    def random(self) -> float:
        return self.value


def _branches(Q1, Q2, args) -> list[tuple[np.ndarray, np.ndarray, float]]:
    out = []
    for coin in (0.25, 0.75):  # the reference updates Q1 when rng.random() < 0.5
        A, B = Q1.copy(), Q2.copy()
        td = ref.double_q_learning_update(A, B, *args, _Coin(coin))
        out.append((A, B, td))
    return out


def _branch_of(out: Output, branches, label: str) -> int:
    """1 or 2: the branch the student's call matches exactly; Mismatch otherwise."""
    td = as_number(single(out), f"{label}: the returned TD error")
    if len(out.after) != 2:
        raise Mismatch(f"{label}: Q1 and Q2 could not be read back")
    shape = branches[0][0].shape
    Q1 = as_array(out.after[0], shape, f"{label}: Q1 after the update")
    Q2 = as_array(out.after[1], shape, f"{label}: Q2 after the update")
    for k, (A, B, td_want) in enumerate(branches, start=1):
        if (np.allclose(Q1, A, rtol=1e-9, atol=1e-9) and np.allclose(Q2, B, rtol=1e-9, atol=1e-9)
                and np.isclose(td, td_want, rtol=1e-9, atol=1e-9)):
            return k
    raise Mismatch(f"{label}: the tables (or the TD error) after the update match neither the update of "
                   "Q1 (evaluated by Q2) nor that of Q2 (evaluated by Q1)")


def double_q_cases(rng: np.random.Generator) -> list[Case]:
    inputs = []
    for _ in range(300):
        S, A = int(rng.integers(1, 7)), int(rng.integers(1, 6))
        Q1, Q2 = 5.0 * rng.normal(size=(S, A)), 5.0 * rng.normal(size=(S, A))
        s, a, s2 = int(rng.integers(S)), int(rng.integers(A)), int(rng.integers(S))
        r = float(rng.normal(scale=3.0))
        term = bool(rng.random() < 0.3)
        alpha = float(rng.choice([1.0, float(rng.uniform(0.01, 1.0))]))
        gamma = float(rng.choice([0.0, 0.5, 0.9, 0.99, 1.0]))
        inputs.append((Q1, Q2, (s, a, r, s2, term, alpha, gamma), int(rng.integers(2**31)),
                       f"a random {S}x{A} table pair (terminated={term}, s == s_next: {s == s2})", "main", None))
    # the same inputs and seed again: the same table must be picked
    inputs += [(Q1, Q2, args, seed, "a repeated seed", "repeat", k)
               for k, (Q1, Q2, args, seed, *_) in enumerate(inputs[:30])]
    # one input, many seeds: both tables must be picked sometimes
    Q1, Q2, args, *_ = inputs[0]
    inputs += [(Q1, Q2, args, int(seed), "one input, many seeds", "many", None)
               for seed in rng.choice(2**31, size=40, replace=False)]
    cases: list[Case] = []
    # In an order drawn from the secret: a coin that follows a call counter instead of rng
    # cannot know where a repeated seed comes back.
    for i in rng.permutation(len(inputs)):
        Q1, Q2, args, seed, label, kind, twin = inputs[i]
        branches = _branches(Q1, Q2, args)

        def check(case: Case, out: Output, branches=branches, label=label) -> None:
            _branch_of(out, branches, label)

        case = Case(label, (Q1.copy(), Q2.copy(), *args, Rng(seed)), check, report=(0, 1))
        case.branches, case.kind, case.input, case.twin = branches, kind, int(i), twin  # type: ignore[attr-defined]
        cases.append(case)
    return cases


def double_q_final(cases: list[Case], outputs: list[Output]) -> None:
    picks = {c.input: (c.kind, c.twin, _branch_of(o, c.branches, c.label))  # type: ignore[attr-defined]
             for c, o in zip(cases, outputs, strict=True)}
    main = [pick for kind, _, pick in picks.values() if kind == "main"]
    share = main.count(1) / len(main)
    if abs(share - 0.5) > 5 * math.sqrt(0.25 / len(main)):
        raise Mismatch(f"Q1 was updated in {share:.0%} of the calls; the coin must pick each table with "
                       "probability 1/2")
    if any(pick != picks[twin][2] for kind, twin, pick in picks.values() if kind == "repeat"):
        raise Mismatch("the same seed must pick the same table (draw the coin from rng)")
    if len({pick for kind, _, pick in picks.values() if kind == "many"}) != 2:
        raise Mismatch("with many seeds, both tables must be picked (draw the coin from rng)")


# --------------------------------------------------------------------------- torch targets


def _float32(*arrays: np.ndarray) -> list[Any]:
    import torch

    return [torch.tensor(np.asarray(a, dtype=np.float32)) for a in arrays]


def _distinct_argmax(rng: np.random.Generator, B: int, A: int) -> np.ndarray:
    # Online values whose row maxima lead by > 1e-3 (no float32 ties in the argmax).
    while True:
        q = 5.0 * rng.normal(size=(B, A))
        top = np.sort(q, axis=1)
        if A == 1 or np.all(top[:, -1] - top[:, -2] > 1e-3):
            return q


def _target_case(label: str, args: tuple, want: np.ndarray) -> Case:
    """The target of a float32 batch, as the agents pass it: a tensor (or array) of ``want``'s shape."""
    def check(case: Case, out: Output) -> None:
        got = as_tensor(single(out), want.shape, label, or_array=True)  # the agents accept either
        expect_close(got, want, label, atol=1e-4, rtol=1e-5)

    tensors = tuple(Tensor(np.asarray(a, dtype=np.float32)) if isinstance(a, np.ndarray) else a for a in args)
    return Case(label, tensors, check)


def double_dqn_cases(rng: np.random.Generator) -> list[Case]:
    from rlcourse.dqn import double_dqn_target as reference

    cases = []
    for _ in range(60):
        B, A = int(rng.choice([1, 2, 5, 32])), int(rng.choice([1, 2, 3, 6]))
        reward = rng.normal(scale=2.0, size=B)
        terminated = (rng.random(B) < 0.3).astype(float)
        online, target = _distinct_argmax(rng, B, A), 5.0 * rng.normal(size=(B, A))
        gamma = float(rng.choice([0.0, 0.5, 0.9, 0.99, 1.0]))
        want = reference(*_float32(reward, terminated, online, target), gamma).numpy().astype(np.float64)
        label = f"a random batch (B={B}, A={A}, {int(terminated.sum())} terminal)"
        cases.append(_target_case(label, (reward, terminated, online, target, gamma), want))
    return cases


def clipped_cases(rng: np.random.Generator) -> list[Case]:
    from rlcourse.td3 import clipped_double_q_target as reference

    cases = []
    for k in range(60):
        B = int(rng.choice([1, 3, 16, 64]))
        column = k % 3 == 0  # critics' [B, 1] outputs, as networks give them
        shape = (B, 1) if column else (B,)
        reward = rng.normal(scale=2.0, size=B)
        terminated = (rng.random(B) < 0.3).astype(float)
        q1, q2 = 5.0 * rng.normal(size=shape), 5.0 * rng.normal(size=shape)
        gamma = float(rng.choice([0.0, 0.5, 0.9, 0.99, 1.0]))
        want = reference(*_float32(reward, terminated, q1, q2), gamma).numpy().astype(np.float64)
        label = f"a random batch (B={B}, critics {'[B, 1]' if column else '[B]'}, {int(terminated.sum())} terminal)"
        cases.append(_target_case(label, (reward, terminated, q1, q2, gamma), want))
    return cases


QUESTIONS = [
    GradedQuestion("test_max_estimator_bias", "max_estimator_bias",
                   lambda rng: _estimator_cases(rng, max_moments), final=_reproducible,
                   visible=checks.check_max_estimator_bias),
    GradedQuestion("test_double_estimator_bias", "double_estimator_bias",
                   lambda rng: _estimator_cases(rng, double_moments), final=_reproducible,
                   visible=checks.check_double_estimator_bias),
    GradedQuestion("test_double_q_learning_update", "double_q_learning_update", double_q_cases,
                   final=double_q_final, visible=checks.check_double_q_learning_update),
    GradedQuestion("test_double_dqn_target", "double_dqn_target", double_dqn_cases,
                   visible=checks.check_double_dqn_target),
    GradedQuestion("test_clipped_double_q_target", "clipped_double_q_target", clipped_cases,
                   visible=checks.check_clipped_double_q_target),
]
