"""Visible checks for lesson 03 (overestimation): the bias of the max and double estimators,
the Double Q-learning update, and the Double DQN and clipped double Q targets.

Each ``check_*`` function calls the student's implementation on small inputs whose answers
can be worked out by hand (closed forms, never :mod:`rlcourse`'s reference functions). On
success it prints one line and returns ``None``; on failure it raises
:class:`~rlcourse.checks.CheckFailed` naming the input, the expected and the returned
values, and a hint aimed at the most likely mistake.

The two estimator functions are Monte Carlo estimates, so they are checked statistically:
a correct implementation may draw its random numbers in any order, and the tolerances are
at least five standard errors σ_max/√n of the estimate (σ_max: the standard deviation of one
sample of the maximum, in closed form in the comments). The Double Q-learning update flips a
coin: the check accepts whichever table the coin picks, verifies that update exactly, and
checks the coin's frequency and that it comes from ``rng``.

The two torch targets are checked on torch tensors, as the grader's hidden cases are.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rlcourse.checks import CheckFailed, call_student, expect_close, passed

SQRT_PI = math.sqrt(math.pi)


def _fmt(values) -> str:
    return "[" + ", ".join(f"{v:g}" for v in np.asarray(values, dtype=float).ravel()) + "]"


def _one_number(got, call: str, name: str) -> float:
    """The student's return value as a float, or a CheckFailed explaining why not."""
    if got is None:
        raise CheckFailed(f"{call} returned None.\nHint: {name} must return the estimated bias (a float).")
    if isinstance(got, (bool, np.bool_)) or np.ndim(got) != 0:
        raise CheckFailed(
            f"{call} returned {got!r}; it must return one number, the estimated bias.\n"
            "Hint: average over the samples (np.mean of a 1-D array of n_samples values) and "
            "return float(...), not the array of samples or a value per action."
        )
    try:
        value = float(got)
    except (TypeError, ValueError):
        raise CheckFailed(f"{call} returned {type(got).__name__} {got!r}; it must return a float.") from None
    if not math.isfinite(value):
        raise CheckFailed(f"{call} returned {value}; expected a finite number.")
    return value


# ---------------------------------------------------------------------------------------
# The bias of the max (single) estimator
# ---------------------------------------------------------------------------------------

#: name -> (true_values, noise_scale, noise, n_samples, seed, expected bias, tolerance).
#: Expected values in closed form: E[max of 2 standard normals] = 1/√π, of 3 = 3/(2√π);
#: E[max of m iid U(−1, 1)] = (m − 1)/(m + 1). Tolerances are ≥ 5 standard errors, from the
#: standard deviation of one maximum: sqrt(1 − 1/π) = 0.826 for 2 standard normals,
#: sqrt(1 + √3/(2π) − 9/(4π)) = 0.748 for 3, sqrt(4·m/((m+1)²(m+2))) = 0.327 for 4 uniforms.
MAX_BIAS_CASES = {
    # SE = 0.826 / 200 = 0.0041
    "two_equal": ([0.0, 0.0], 1.0, "normal", 40_000, 1, 1 / SQRT_PI, 0.025),
    # bias = 2 · 3/(2√π) = 1.6926; SE = 2 · 0.748 / 200 = 0.0075
    "three_equal_scaled": ([3.0, 3.0, 3.0], 2.0, "normal", 40_000, 2, 3 / SQRT_PI, 0.045),
    # the bias does not depend on where the equal values sit: 1/√π again
    "negative_values": ([-1.0, -1.0], 1.0, "normal", 40_000, 3, 1 / SQRT_PI, 0.025),
    # (4 − 1)/(4 + 1) = 0.6; SE = 0.327 / 200 = 0.0016
    "uniform_four": ([0.0, 0.0, 0.0, 0.0], 1.0, "uniform", 40_000, 4, 0.6, 0.01),
    # action 1 always wins: max = 100 + ε, bias 0; SE = 1 / 200 = 0.005
    "separated": ([0.0, 100.0], 1.0, "normal", 40_000, 5, 0.0, 0.03),
    # one action: E[μ + ε] − μ = 0; SE = 3 / 200 = 0.015
    "single_action": ([5.0], 3.0, "normal", 40_000, 6, 0.0, 0.09),
    # no noise, no bias
    "no_noise": ([1.0, 2.0], 0.0, "normal", 100, 7, 0.0, 1e-12),
}


def _max_bias_hints(name: str, mu: np.ndarray, scale: float, got: float, want: float, tol: float) -> str:
    def near(value: float) -> bool:
        return abs(got - value) <= max(tol, 1e-9)

    if mu.max() != 0 and near(want + mu.max()):
        return ("you returned the estimate E[max_a (Q(a) + ε_a)] itself; the bias is that minus the "
                "true maximum max_a Q(a).")
    if mu.max() != mu.mean() and near(want + mu.max() - mu.mean()):
        return "subtract the largest true value, max_a Q(a), not the mean of the true values."
    if name in ("two_equal", "three_equal_scaled", "negative_values", "uniform_four") and near(0.0):
        return ("a bias of ≈ 0 with equal true values means every action got the same error: draw an "
                "independent error for every action and every sample, an (n_samples, m) array.")
    if name == "uniform_four":
        if near(1.0294):
            return "noise='uniform' must draw uniform errors, not normal ones (1.03 is E[max] of 4 normals)."
        return ("noise='uniform' means ε ~ U(−noise_scale, noise_scale), centred at 0 with half-width "
                "noise_scale: rng.uniform(-noise_scale, noise_scale, size=...).")
    if name == "three_equal_scaled" and near(math.sqrt(2) * 1.5 / SQRT_PI):
        return ("noise_scale is the standard deviation of the normal errors (rng.normal(0, noise_scale)), "
                "not the variance.")
    if got > want + 1.0:
        return ("take the max over the actions of each sample (axis=1 of the (n_samples, m) array), "
                "then the mean over the samples, not the other way round.")
    return ("for each of n_samples draws add independent noise to every true value, take the max over "
            "actions, average over draws, and subtract max_a Q(a).")


def check_max_estimator_bias(max_estimator_bias: Callable) -> None:
    """E[max_a (Q(a) + ε_a)] − max_a Q(a) against closed forms; reproducible from ``rng``;
    ``true_values`` untouched; returns one float."""
    name_fn = "max_estimator_bias"
    for name, (mu, scale, noise, n, seed, want, tol) in MAX_BIAS_CASES.items():
        mu_arr = np.array(mu, dtype=np.float64)
        before = mu_arr.copy()
        call = f"{name_fn}(true_values={_fmt(mu)}, noise_scale={scale:g}, n_samples={n}, rng, noise={noise!r})"
        got = call_student(max_estimator_bias, mu_arr, scale, n, np.random.default_rng(seed), noise=noise,
                           name=name_fn)
        value = _one_number(got, call, name_fn)
        if not np.array_equal(mu_arr, before):
            raise CheckFailed(f"{call} changed true_values to {_fmt(mu_arr)}.\nHint: add the noise to a new "
                              "array (true_values + noise); do not modify the caller's array.")
        if abs(value - want) > tol:
            raise CheckFailed(
                f"{call} returned {value:.4f}; expected {want:.4f} ± {tol:g} (≥ 5 standard errors of a "
                f"correct Monte Carlo estimate).\nHint: {_max_bias_hints(name, mu_arr, scale, value, want, tol)}"
            )
    _check_reproducible(max_estimator_bias, name_fn)
    passed(f"{name_fn}: matches 1/√π, 3/(2√π), (m−1)/(m+1) and 0 where it should, reproducible from rng")


def _check_reproducible(fn: Callable, name: str) -> None:
    mu = np.zeros(3)
    first = float(call_student(fn, mu.copy(), 1.0, 500, np.random.default_rng(21), noise="normal", name=name))
    second = float(call_student(fn, mu.copy(), 1.0, 500, np.random.default_rng(21), noise="normal", name=name))
    other = float(call_student(fn, mu.copy(), 1.0, 500, np.random.default_rng(22), noise="normal", name=name))
    if first != second:
        raise CheckFailed(
            f"{name}(true_values=[0, 0, 0], noise_scale=1, n_samples=500, rng) gave {first:.6f} and "
            f"{second:.6f} with two generators seeded alike.\nHint: draw every random number from the "
            "rng argument (rng.normal, rng.uniform), never np.random.* or the random module."
        )
    if first == other:
        raise CheckFailed(
            f"{name}(true_values=[0, 0, 0], ...) gave exactly {first:.6f} for two different seeds.\n"
            "Hint: the noise must come from the rng argument."
        )


# ---------------------------------------------------------------------------------------
# The double estimator
# ---------------------------------------------------------------------------------------

#: name -> (true_values, noise_scale, noise, n_samples, seed, expected bias, tolerance).
#: With independent copies A and B, E[Q^B(a*)] = Σ_a P(a* = a) Q(a) where a* = argmax Q^A.
#: For [0, 0.5] and σ = 1: P(a* = 1) = P(ε₀ − ε₁ < 0.5) = Φ(0.5/√2) = (1 + erf(0.25))/2, so
#: the bias is 0.5·Φ(0.5/√2) − 0.5. One sample has variance Var(Q(a*)) + σ² ≤ 1.06 there.
DOUBLE_BIAS_CASES = {
    # every action is worth 0, so whatever A picks, B's value has mean 0; SE = 1/200
    "three_equal": ([0.0, 0.0, 0.0], 1.0, "normal", 40_000, 11, 0.0, 0.03),
    # -0.1809; SE = 1.03/200 = 0.0051
    "close_pair": ([0.0, 0.5], 1.0, "normal", 40_000, 12, 0.25 * (1 + math.erf(0.25)) - 0.5, 0.032),
    # uniform errors, equal values: 0; SE = (1/√3)/200 = 0.0029
    "uniform_equal": ([1.0, 1.0], 1.0, "uniform", 40_000, 13, 0.0, 0.02),
    # A always picks action 1, B values it at 100 + ε: bias 0; SE = 1/200
    "separated": ([0.0, 100.0], 1.0, "normal", 40_000, 14, 0.0, 0.03),
    # no noise: A picks the true best action
    "no_noise": ([1.0, 2.0, 0.0], 0.0, "normal", 100, 15, 0.0, 1e-12),
}


def check_double_estimator_bias(double_estimator_bias: Callable) -> None:
    """E[Q^B(argmax_a Q^A(a))] − max_a Q(a) with independent noisy copies A and B, against
    closed forms; reproducible from ``rng``; ``true_values`` untouched; one float."""
    name_fn = "double_estimator_bias"
    for name, (mu, scale, noise, n, seed, want, tol) in DOUBLE_BIAS_CASES.items():
        mu_arr = np.array(mu, dtype=np.float64)
        before = mu_arr.copy()
        call = f"{name_fn}(true_values={_fmt(mu)}, noise_scale={scale:g}, n_samples={n}, rng, noise={noise!r})"
        got = call_student(double_estimator_bias, mu_arr, scale, n, np.random.default_rng(seed), noise=noise,
                           name=name_fn)
        value = _one_number(got, call, name_fn)
        if not np.array_equal(mu_arr, before):
            raise CheckFailed(f"{call} changed true_values to {_fmt(mu_arr)}.\nHint: do not modify the "
                              "caller's array.")
        if abs(value - want) <= tol:
            continue
        mu_max = mu_arr.max()
        if name == "three_equal" and abs(value - 1.5 / SQRT_PI) <= 0.05:
            hint = ("≈ 3/(2√π) = 0.846 is the bias of the single (max) estimator: you selected and evaluated "
                    "with the same noisy copy. Draw two independent copies Q^A = Q + ε^A and "
                    "Q^B = Q + ε^B; pick a* = argmax Q^A and read Q^B at a*.")
        elif mu_max != 0 and abs(value - want - mu_max) <= tol:
            hint = "you returned E[Q^B(a*)] itself; subtract the true maximum max_a Q(a)."
        elif name == "close_pair" and value > 0:
            hint = ("the double estimator should *under*estimate here (the best action is sometimes "
                    "not the one A picks). Use B's value at A's argmax, not B's own max.")
        else:
            hint = ("per sample: a* = argmax_a (Q(a) + ε^A_a), estimate Q(a*) + ε^B_{a*} with fresh noise "
                    "ε^B; average over samples and subtract max_a Q(a).")
        raise CheckFailed(f"{call} returned {value:.4f}; expected {want:.4f} ± {tol:g}.\nHint: {hint}")
    _check_reproducible(double_estimator_bias, name_fn)
    passed(f"{name_fn}: unbiased for equal values, below 0 for [0, 0.5] as Φ(0.5/√2) predicts, reproducible")


# ---------------------------------------------------------------------------------------
# Double Q-learning
# ---------------------------------------------------------------------------------------

#: The two tables the Double Q-learning check starts from (3 states, 3 actions). In state 1
#: Q1 prefers action 1 and Q2 prefers action 0, so selecting with one table and evaluating
#: with the other gives different numbers from every common mistake.
Q1_EXAMPLE = np.array([[0.0, 1.0, -1.0], [2.0, 5.0, 1.0], [0.0, 0.0, 0.0]])
Q2_EXAMPLE = np.array([[0.5, -0.5, 2.0], [4.0, 1.0, 3.0], [0.0, 0.0, 0.0]])

#: Each case: the transition and, per branch (which table the coin picks), the hand-computed
#: new value of the updated entry, the TD error, and the value each mistake would give.
DOUBLE_Q_CASES = [
    dict(
        kwargs=dict(s=0, a=1, r=1.0, s_next=1, terminated=False, alpha=0.5, gamma=0.9),
        # Q1: a* = argmax Q1[1] = 1, target = 1 + 0.9·Q2[1, 1] = 1.9, δ = 1.9 − 1 = 0.9, Q1[0, 1] = 1.45
        # Q2: a* = argmax Q2[1] = 0, target = 1 + 0.9·Q1[1, 0] = 2.8, δ = 2.8 + 0.5 = 3.3, Q2[0, 1] = 1.15
        Q1=(1.45, 0.9), Q2=(1.15, 3.3),
        mistakes={
            "same": (3.25, 2.05),      # 1 + 0.9·max of the updated table
            "swapped": (1.9, 0.7),     # argmax of the other table, value of the updated one
            "other_max": (2.8, 2.5),   # the other table's own max
            "terminal": None,
        },
    ),
    dict(
        kwargs=dict(s=0, a=0, r=-1.0, s_next=1, terminated=True, alpha=0.5, gamma=0.9),
        # terminal: target = r = −1. Q1: δ = −1 − 0 = −1, Q1[0, 0] = −0.5; Q2: δ = −1 − 0.5 = −1.5, Q2[0, 0] = −0.25
        Q1=(-0.5, -1.0), Q2=(-0.25, -1.5),
        mistakes={
            # bootstrapping anyway: Q1: −1 + 0.9·Q2[1, 1] = −0.1, δ = −0.1 → −0.05;
            # Q2: −1 + 0.9·Q1[1, 0] = 0.8, δ = 0.3 → 0.65
            "terminal": (-0.05, 0.65),
        },
    ),
    dict(
        kwargs=dict(s=1, a=1, r=0.5, s_next=1, terminated=False, alpha=0.1, gamma=1.0),
        # self-loop. Q1: target = 0.5 + Q2[1, argmax Q1[1] = 1] = 1.5, δ = 1.5 − 5 = −3.5, Q1[1, 1] = 4.65
        #            Q2: target = 0.5 + Q1[1, argmax Q2[1] = 0] = 2.5, δ = 2.5 − 1 = 1.5, Q2[1, 1] = 1.15
        Q1=(4.65, -3.5), Q2=(1.15, 1.5),
        mistakes={"same": (5.05, 1.35), "swapped": (4.75, 1.05)},
    ),
]

_DOUBLE_Q_HINTS = {
    "same": ("you selected *and* evaluated a′ with the table being updated: that is plain Q-learning on "
             "one table. Select a* = argmax of the updated table at s_next, but read its value from the "
             "OTHER table."),
    "swapped": ("you selected a* with the other table and evaluated it with the updated one; it is the "
                "reverse: a* = argmax_a Q_updated[s_next, a], target r + γ·Q_other[s_next, a*] "
                "(S&B eq. 6.10)."),
    "other_max": ("you used the other table's own max; use the other table's value at the action the "
                  "updated table prefers."),
    "terminal": ("terminated=True: s_next is terminal, there is no future value, so the target is just r "
                 "(no γ·Q[s_next, ·])."),
}


def _double_q_call(update: Callable, case: dict, seed: int) -> tuple[np.ndarray, np.ndarray, object, str]:
    Q1, Q2 = Q1_EXAMPLE.copy(), Q2_EXAMPLE.copy()
    kw = case["kwargs"]
    got = call_student(update, Q1, Q2, *kw.values(), np.random.default_rng(seed), name="double_q_learning_update")
    return Q1, Q2, got, ", ".join(f"{k}={v}" for k, v in kw.items())


def _which_table(Q1: np.ndarray, Q2: np.ndarray, s: int, a: int, inputs: str) -> int:
    """1 or 2: the table the call changed; CheckFailed unless exactly one entry of one table changed."""
    changed1, changed2 = not np.array_equal(Q1, Q1_EXAMPLE), not np.array_equal(Q2, Q2_EXAMPLE)
    call = f"double_q_learning_update(Q1, Q2, {inputs}, rng)"
    if not changed1 and not changed2:
        raise CheckFailed(
            f"{call} left both tables unchanged.\nHint: update the chosen table in place "
            "(Q1[s, a] += alpha * td_error); a copy or `Q1 = ...` inside the function changes nothing "
            "for the caller."
        )
    if changed1 and changed2:
        raise CheckFailed(
            f"{call} changed both Q1 and Q2.\nHint: flip one coin per call (rng.random() < 0.5) and "
            "update only the table it picks; the other one only provides the evaluation."
        )
    table, example = (Q1, Q1_EXAMPLE) if changed1 else (Q2, Q2_EXAMPLE)
    diff = np.argwhere(table != example)
    others = [tuple(int(i) for i in d) for d in diff if tuple(d) != (s, a)]
    if others:
        raise CheckFailed(
            f"{call} changed Q{1 if changed1 else 2}{list(others[0])}; only entry [{s}, {a}] (the pair "
            f"that was visited) may change."
        )
    return 1 if changed1 else 2


def check_double_q_learning_update(double_q_learning_update: Callable) -> None:
    """Double Q-learning (S&B eq. 6.10): whichever table the coin picks is updated exactly;
    no bootstrap at termination; the coin is fair and drawn from ``rng``; returns δ."""
    for k, case in enumerate(DOUBLE_Q_CASES):
        Q1, Q2, got, inputs = _double_q_call(double_q_learning_update, case, seed=100 + k)
        s, a = case["kwargs"]["s"], case["kwargs"]["a"]
        which = _which_table(Q1, Q2, s, a, inputs)
        new_value, td_error = case[f"Q{which}"]
        table = Q1 if which == 1 else Q2
        if not np.isclose(table[s, a], new_value, atol=1e-9):
            hint = "the target is r + γ·Q_other[s_next, argmax_a Q_updated[s_next, a]] and Q moves by α·δ."
            for mistake, values in case["mistakes"].items():
                if values is not None and np.isclose(table[s, a], values[which - 1], atol=1e-9):
                    hint = _DOUBLE_Q_HINTS[mistake]
                    break
            other = 2 if which == 1 else 1
            raise CheckFailed(
                f"double_q_learning_update(Q1={Q1_EXAMPLE.tolist()}, Q2={Q2_EXAMPLE.tolist()}, {inputs}, rng): "
                f"the coin picked Q{which}, and Q{which}[{s}, {a}] became {table[s, a]:.6g}; expected "
                f"{new_value:.6g} (Q{which} selects a*, Q{other} evaluates it).\nHint: {hint}"
            )
        if got is None or np.ndim(got) != 0:
            raise CheckFailed(
                f"double_q_learning_update({inputs}, rng) returned {got!r}; it must return the TD error "
                f"{td_error:.6g} of the updated table (one number)."
            )
        expect_close(got, td_error, what="the TD error double_q_learning_update returned",
                     inputs=f"{inputs} (the coin picked Q{which})", atol=1e-9,
                     hint="return δ = target − Q_updated[s, a], with Q_updated[s, a] read before the update.")

    # The coin: fair, and taken from rng.
    n = 2000
    case = DOUBLE_Q_CASES[0]
    rng = np.random.default_rng(7)
    picks = []
    for _ in range(n):
        Q1, Q2 = Q1_EXAMPLE.copy(), Q2_EXAMPLE.copy()
        call_student(double_q_learning_update, Q1, Q2, *case["kwargs"].values(), rng, name="double_q_learning_update")
        picks.append(1 if not np.array_equal(Q1, Q1_EXAMPLE) else 2)
    share = picks.count(1) / n
    # 5 binomial standard errors: 5·sqrt(0.25/2000) = 0.056
    if abs(share - 0.5) > 0.056:
        raise CheckFailed(
            f"over {n} calls with one seeded rng, Q1 was updated in {share:.1%} of them; expected 50% "
            "(± 5.6%).\nHint: update Q1 with probability ½ and Q2 otherwise, e.g. "
            "`if rng.random() < 0.5:` — one fresh coin per call."
        )
    first = _coin_sequence(double_q_learning_update, seed=8)
    if first != _coin_sequence(double_q_learning_update, seed=8):
        raise CheckFailed(
            "two generators seeded alike picked different tables.\nHint: draw the coin from the rng "
            "argument (rng.random()), not np.random.* or the random module, so a seed reproduces a run."
        )
    if first == _coin_sequence(double_q_learning_update, seed=9):
        raise CheckFailed(
            "generators with different seeds picked the same 60 tables in the same order.\nHint: the coin "
            "must be random and drawn from rng (rng.random() < 0.5), not a fixed alternation or a counter."
        )
    passed("double_q_learning_update: one table selects, the other evaluates, none after termination, "
           "fair coin from rng, returns δ")


def _coin_sequence(update: Callable, seed: int, n: int = 60) -> list[int]:
    rng = np.random.default_rng(seed)
    kw = DOUBLE_Q_CASES[0]["kwargs"]
    out = []
    for _ in range(n):
        Q1, Q2 = Q1_EXAMPLE.copy(), Q2_EXAMPLE.copy()
        call_student(update, Q1, Q2, *kw.values(), rng, name="double_q_learning_update")
        out.append(1 if not np.array_equal(Q1, Q1_EXAMPLE) else 2)
    return out


# ---------------------------------------------------------------------------------------
# Torch targets: Double DQN and clipped double Q
# ---------------------------------------------------------------------------------------


def _tensor(values):
    import torch

    return torch.tensor(values, dtype=torch.float32)


def _as_numpy(got, call: str, batch: int) -> np.ndarray:
    import torch

    if isinstance(got, torch.Tensor):
        if got.requires_grad:
            got = got.detach()
        return got.double().numpy()
    if isinstance(got, np.ndarray):
        return got.astype(np.float64)
    raise CheckFailed(
        f"{call} returned {type(got).__name__} {got!r}; expected a torch tensor of shape [{batch}].\n"
        "Hint: compute with torch operations on the input tensors (+, *, .max, .gather, torch.minimum)."
    )


def _check_unchanged(inputs: dict, originals: dict, call: str) -> None:
    import torch

    for key, tensor in inputs.items():
        if isinstance(tensor, torch.Tensor) and not torch.equal(tensor, originals[key]):
            raise CheckFailed(f"{call} modified its input {key}.\nHint: avoid in-place operations "
                              "(+=, .mul_(), masked_fill_) on the inputs; build new tensors.")


def _check_target(fn: Callable, name: str, inputs: dict, gamma: float, want, mistakes: dict[str, list[float]],
                  what: str) -> None:
    originals = {k: v.clone() for k, v in inputs.items()}
    shapes = ", ".join(f"{k}={_fmt(v.numpy()) if v.ndim == 1 else v.tolist()}" for k, v in inputs.items())
    call = f"{name}({shapes}, gamma={gamma:g})"
    got = call_student(fn, *inputs.values(), gamma, name=name)
    batch = len(want)
    arr = _as_numpy(got, call, batch)
    _check_unchanged(inputs, originals, call)
    if arr.shape != (batch,):
        if arr.shape == (batch, 1):
            hint = "squeeze the last dimension (.squeeze(1) after .gather, or .reshape(-1))."
        elif arr.shape == (batch, batch):
            hint = ("a [B] tensor was combined with a [B, 1] one, and broadcasting made a [B, B] matrix; "
                    "bring every term to shape [B] first (.reshape(-1) / .squeeze(1)).")
        elif arr.ndim == 2:
            hint = "reduce over the action dimension (dim=1) to get one value per transition."
        else:
            hint = f"return one target per transition: shape [{batch}]."
        raise CheckFailed(f"{call} returned shape {tuple(arr.shape)}; expected [{batch}].\nHint: {hint}")
    hint = f"y = {what}, with no bootstrap where terminated = 1."
    for text, values in mistakes.items():
        if np.allclose(arr, values, atol=1e-5):
            hint = text
            break
    expect_close(arr, want, what="the result", inputs=call, hint=hint, atol=1e-5, rtol=1e-5)


#: A batch of three transitions for Double DQN, the last one terminal. The online net prefers
#: action 1 in row 0 and action 0 in row 1; the target net prefers others.
DDQN_EXAMPLE = dict(
    reward=[1.0, 0.0, -1.0],
    terminated=[0.0, 0.0, 1.0],
    next_q_online=[[1.0, 3.0, 2.0], [0.5, -1.0, 0.0], [2.0, 1.0, 0.0]],
    next_q_target=[[2.0, 1.0, 4.0], [1.5, 3.0, -2.0], [5.0, 5.0, 5.0]],
)


def check_double_dqn_target(double_dqn_target: Callable) -> None:
    """Double DQN (van Hasselt et al. 2016, eq. 4) on a hand-computed batch: the online net
    selects, the target net evaluates, no bootstrap at termination, shape [B], inputs untouched."""
    name = "double_dqn_target"
    inputs = {k: _tensor(v) for k, v in DDQN_EXAMPLE.items()}
    # row 0: argmax online = 1 → target-net value 1.0 → 1 + 0.9·1.0 = 1.9
    # row 1: argmax online = 0 → target-net value 1.5 → 0 + 0.9·1.5 = 1.35
    # row 2: terminal → −1
    want = [1.9, 1.35, -1.0]
    mistakes = {
        ("that is the DQN target r + γ·max_a Q_target(s′, a): Double DQN picks a* with the ONLINE net "
         "(argmax of next_q_online) and reads next_q_target at a*."): [4.6, 2.7, -1.0],
        ("you selected a* with the target net and evaluated it with the online net; it is the reverse: "
         "online selects, target evaluates."): [2.8, -0.9, -1.0],
        ("you used the online net's own max; the value must come from next_q_target at the online "
         "net's argmax."): [3.7, 0.45, -1.0],
        ("the last transition is terminal (terminated = 1): its target is just r = −1, multiply the "
         "bootstrap by (1 − terminated)."): [1.9, 1.35, 3.5],
        ("did you leave out γ? y = r + γ(1 − terminated)·Q_target(s′, a*)."): [2.0, 1.5, -1.0],
    }
    _check_target(double_dqn_target, name, inputs, 0.9, want, mistakes,
                  "r + γ(1 − terminated)·Q_target(s′, argmax_a Q_online(s′, a))")
    # One transition, one action, γ = 1: y = 0.5 + 1·(−2) = −1.5
    single = {"reward": _tensor([0.5]), "terminated": _tensor([0.0]), "next_q_online": _tensor([[7.0]]),
              "next_q_target": _tensor([[-2.0]])}
    _check_target(double_dqn_target, name, single, 1.0, [-1.5], {}, "r + γ(1 − terminated)·Q_target(s′, a*)")
    passed(f"{name}: online net selects, target net evaluates, no bootstrap after termination, shape [B]")


#: A batch of four transitions for the clipped double Q target, the third one terminal.
CLIPPED_EXAMPLE = dict(
    reward=[1.0, 0.5, -1.0, 2.0],
    terminated=[0.0, 0.0, 1.0, 0.0],
    next_q1=[2.0, -1.0, 3.0, 0.0],
    next_q2=[1.0, 1.0, 5.0, -2.0],
)


def check_clipped_double_q_target(clipped_double_q_target: Callable) -> None:
    """Clipped double Q (Fujimoto et al. 2018, eq. 10) on a hand-computed batch: the smaller
    critic, no bootstrap at termination, shape [B] also for [B, 1] critic outputs."""
    name = "clipped_double_q_target"
    gamma = 0.99
    # min(Q1′, Q2′) = [1, −1, 3, −2] → y = [1 + 0.99, 0.5 − 0.99, −1 (terminal), 2 − 1.98]
    want = [1.99, -0.49, -1.0, 0.02]
    mistakes = {
        ("that is max(Q1′, Q2′): the clipped target takes the SMALLER of the two critics "
         "(torch.minimum), so that an overestimating critic cannot inflate the target."): [2.98, 1.49, -1.0, 2.0],
        "that is the mean of the two critics; take their minimum.": [2.485, 0.5, -1.0, 1.01],
        ("the third transition is terminal (terminated = 1): its target is just r = −1; multiply the "
         "bootstrap by (1 − terminated)."): [1.99, -0.49, 1.97, 0.02],
        "you used only next_q1; the target uses min(next_q1, next_q2).": [2.98, -0.49, -1.0, 2.0],
        "you used only next_q2; the target uses min(next_q1, next_q2).": [1.99, 1.49, -1.0, 0.02],
        "did you leave out γ? y = r + γ(1 − terminated)·min(Q1′, Q2′).": [2.0, -0.5, -1.0, 0.0],
    }
    inputs = {k: _tensor(v) for k, v in CLIPPED_EXAMPLE.items()}
    _check_target(clipped_double_q_target, name, inputs, gamma, want, mistakes,
                  "r + γ(1 − terminated)·min(Q1′, Q2′)")
    # Critics usually output [B, 1]; the target must still be [B].
    column = dict(inputs)
    column["next_q1"] = inputs["next_q1"].reshape(-1, 1)
    column["next_q2"] = inputs["next_q2"].reshape(-1, 1)
    _check_target(clipped_double_q_target, name, column, gamma, want, mistakes,
                  "r + γ(1 − terminated)·min(Q1′, Q2′), with the [B, 1] critic outputs reshaped to [B]")
    passed(f"{name}: min of the two critics, no bootstrap after termination, [B] also from [B, 1] critics")


__all__ = [
    "CLIPPED_EXAMPLE",
    "DDQN_EXAMPLE",
    "DOUBLE_BIAS_CASES",
    "DOUBLE_Q_CASES",
    "MAX_BIAS_CASES",
    "Q1_EXAMPLE",
    "Q2_EXAMPLE",
    "check_clipped_double_q_target",
    "check_double_dqn_target",
    "check_double_estimator_bias",
    "check_double_q_learning_update",
    "check_max_estimator_bias",
]
