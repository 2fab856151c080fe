"""Visible checks for lesson 09 (IMPALA): truncated importance weights, V-trace targets and
policy-gradient advantages, and the IMPALA loss.

Each ``check_*`` function calls the student's implementation on small inputs whose answers are
worked out by hand (in the comments) or by :func:`vtrace_double_sum`, a slow loop written here
straight from the double sum of Espeholt et al. (2018), eq. 1, never with :mod:`rlcourse.impala`
(the reference the hidden tests use). On success it prints one line; on failure it raises
:class:`~rlcourse.checks.CheckFailed` naming the input, the expected and the returned values, and
a hint aimed at the likely mistake (the ratio upside down, λ or γ missing from the traces, c̄
confused with ρ̄, V(x_{s+1}) instead of v_{s+1} in the advantage, targets that carry gradient,
a loss that is summed or has a sign flipped, ...).

The hidden grader calls the student's functions themselves on float32 tensors; the sandbox
sends back the results, whether they require grad, the inputs after the call and the loss's
gradients (autograder/lessons/09_impala.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from rlcourse.checks import CheckFailed, call_student, expect_close, passed
from rlcourse.checks import float_tensor as _tensor

# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------


def _fmt(x: Any) -> str:
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0:
        return f"{float(arr):.4g}"
    return "[" + ", ".join(_fmt(v) for v in arr) + "]"


def _as_numpy(got: Any, call: str, shape: tuple[int, ...], what: str) -> np.ndarray:
    """The student's tensor as float64 numpy of ``shape``, or a CheckFailed saying why not."""
    import torch

    if got is None:
        raise CheckFailed(f"{call} returned None for {what}.\nHint: return a torch tensor of shape {list(shape)}.")
    if not isinstance(got, torch.Tensor):
        raise CheckFailed(f"{call} returned {type(got).__name__} for {what}; expected a torch tensor of shape "
                          f"{list(shape)}.\nHint: compute with torch operations on the input tensors.")
    if tuple(got.shape) != shape:
        raise CheckFailed(f"{call}: {what} has shape {list(got.shape)}; expected {list(shape)} (time-major [T, B], "
                          "the shape of rewards).\nHint: one value per time step and per unroll; keep axis 0 as "
                          "time and do not reduce over it.")
    arr = got.detach().double().numpy()
    if not np.all(np.isfinite(arr)):
        raise CheckFailed(f"{call}: NaN or infinity in {what}: {_fmt(arr)}.\nHint: compute the ratio as "
                          "exp(log π − log μ); exp(log π) / exp(log μ) is 0/0 for very unlikely actions.")
    return arr


def _requires_grad(*values: Any) -> bool:
    import torch

    return any(isinstance(v, torch.Tensor) and v.requires_grad for v in values)


def _first_hint(got: np.ndarray, mistakes: list[tuple[str, Any]], default: str, atol: float = 1e-4) -> str:
    for text, values in mistakes:
        values = np.asarray(values, dtype=float)
        if values.shape == got.shape and np.allclose(got, values, atol=atol, rtol=1e-4):
            return text
    return default


def _unchanged(tensors: dict[str, Any], before: dict[str, np.ndarray], call: str) -> None:
    for name, t in tensors.items():
        if not np.array_equal(t.detach().double().numpy(), before[name]):
            raise CheckFailed(f"{call} modified its input {name}.\nHint: build new tensors (x = x * c, not x *= c "
                              "or x.clamp_(...)); the learner still needs its inputs, and in-place changes to "
                              "tensors autograd saved make backward() fail.")


# ---------------------------------------------------------------------------------------
# importance_weights
# ---------------------------------------------------------------------------------------

#: μ(a_t|x_t) and π(a_t|x_t) of the actions taken, [T, B] = [2, 2]; the ratios π/μ are
#: [[0.5, 2], [3, 1]]: below, above and at the clip of 1.
WEIGHTS_MU = [[0.5, 0.5], [0.2, 0.9]]
WEIGHTS_PI = [[0.25, 1.0], [0.6, 0.9]]


def check_importance_weights(importance_weights: Callable) -> None:
    """min(clip, π/μ) from log-probabilities on hand-computed ratios, for clip = 1, 2.5 and None
    (no truncation); stable for very unlikely actions; no gradient; inputs unchanged."""
    name = "importance_weights"
    ratios = np.array(WEIGHTS_PI) / np.array(WEIGHTS_MU)  # [[0.5, 2], [3, 1]]
    for clip, want in ((1.0, [[0.5, 1.0], [1.0, 1.0]]), (2.5, [[0.5, 2.0], [2.5, 1.0]]), (None, ratios)):
        log_mu, log_pi = _tensor(np.log(WEIGHTS_MU)), _tensor(np.log(WEIGHTS_PI), grad=True)
        before = {"behaviour_log_probs": log_mu.detach().double().numpy().copy(),
                  "target_log_probs": log_pi.detach().double().numpy().copy()}
        call = (f"{name}(behaviour_log_probs=log {np.asarray(WEIGHTS_MU).tolist()}, target_log_probs=log "
                f"{np.asarray(WEIGHTS_PI).tolist()}, clip={clip})")
        try:
            got = call_student(importance_weights, log_mu, log_pi, clip, name=name)
        except CheckFailed:
            raise
        except Exception as exc:
            hint = ("clip=None means no truncation: return the ratio itself (torch.clamp(x, max=None) raises)."
                    if clip is None else "compute exp(target_log_probs − behaviour_log_probs) and truncate it.")
            raise CheckFailed(f"{call} raised {type(exc).__name__}: {exc}\nHint: {hint}") from None
        arr = _as_numpy(got, call, (2, 2), "the weights")
        mistakes = [
            ("the ratio is upside down: the weight of an action is π(a|x)/μ(a|x), the TARGET (learner's) "
             "probability over the BEHAVIOUR (actor's) one, i.e. exp(target_log_probs − behaviour_log_probs).",
             np.minimum(clip if clip is not None else np.inf, 1.0 / ratios)),
            ("truncation keeps the SMALLER of the two: min(clip, π/μ) (torch.clamp(ratio, max=clip)), so that "
             "no weight exceeds clip.", np.maximum(ratios, clip if clip is not None else -np.inf)),
            ("clip=None means no truncation: return π/μ itself.", np.minimum(1.0, ratios) if clip is None else None),
            ("use the clip argument, not a fixed 1: min(clip, π/μ).", np.minimum(1.0, ratios)),
            ("return the weights, not their logarithm: exp(log π − log μ), then truncate.",
             np.minimum(np.log(clip) if clip else np.inf, np.log(ratios))),
        ]
        mistakes = [(t, v) for t, v in mistakes if v is not None]
        hint = _first_hint(arr, mistakes, "w = min(clip, exp(target_log_probs − behaviour_log_probs)).", atol=1e-5)
        expect_close(arr, want, what=f"the weights (clip={clip})", inputs=call, hint=hint, atol=1e-5, rtol=1e-5)
        _unchanged({"behaviour_log_probs": log_mu, "target_log_probs": log_pi}, before, call)
        if _requires_grad(got):
            raise CheckFailed(
                f"{call} returned weights that carry gradient (requires_grad=True; target_log_probs did).\n"
                "Hint: importance weights are constants in IMPALA's losses: the gradient of the policy loss must "
                "flow through log π only. Compute them under `with torch.no_grad():` or .detach() the result.")
    # An action the behaviour policy almost never takes: log μ = −300 (μ ≈ 5e−131, 0 in float32).
    log_mu, log_pi = _tensor([[-300.0], [-0.1]]), _tensor([[-299.0], [-0.1]])
    call = f"{name}(behaviour_log_probs=[[−300], [−0.1]], target_log_probs=[[−299], [−0.1]], clip=None)"
    got = call_student(importance_weights, log_mu, log_pi, None, name=name)
    arr = _as_numpy(got, call, (2, 1), "the weights")
    expect_close(arr, [[math.e], [1.0]], what="the weights", inputs=call, atol=1e-4, rtol=1e-5,
                 hint="compute the ratio as exp(log π − log μ): exp(−299)/exp(−300) is 0/0 in float32, while "
                      "exp(−299 − (−300)) = e.")
    passed(f"{name}: min(clip, π/μ) = min(clip, exp(log π − log μ)), clip=None untruncated, stable, no gradient")


# ---------------------------------------------------------------------------------------
# vtrace
# ---------------------------------------------------------------------------------------


def vtrace_double_sum(log_mu, log_pi, rewards, discounts, values, bootstrap_value, clip_rho=1.0, clip_pg_rho=1.0,
                      lam=1.0, *, clip_c=1.0, invert=False, lambda_on_rho=False, discount_in_trace=True,
                      truncate_delta=True, pg_next="vs", pg_clip="pg", return_corrections=False):
    """V-trace targets and advantages in float64, one explicit sum per s (Espeholt et al. 2018, eq. 1):

        v_s = V(x_s) + Σ_{t=s}^{T−1} (Π_{k=s}^{t−1} γ_k) (Π_{i=s}^{t−1} c_i) δ_t,
        δ_t = ρ_t (r_t + γ_t V(x_{t+1}) − V(x_t)),  ρ_t = min(ρ̄, π/μ),  c_i = λ min(c̄, π/μ),
        A_s = ρ^pg_s (r_s + γ_s v_{s+1} − V(x_s)),  ρ^pg_s = min(ρ̄_pg, π/μ),  v_T = V(x_T).

    The keyword switches produce the answers of plausible mistakes (for the hints): the ratio
    upside down, λ on ρ as well, no γ in the traces, untruncated δ, V(x_{s+1}) instead of v_{s+1}
    in the advantage (``pg_next="values"``), the advantage truncated at ρ̄ (``pg_clip="rho"``) or
    not weighted (``pg_clip=None``), or v_s − V(x_s) returned instead of v_s.
    """
    log_mu, log_pi, r, g, v = (np.asarray(x, dtype=float) for x in (log_mu, log_pi, rewards, discounts, values))
    boot = np.asarray(bootstrap_value, dtype=float)
    T, B = v.shape
    ratio = np.exp((log_mu - log_pi) if invert else (log_pi - log_mu))
    rho = np.minimum(clip_rho, ratio) if truncate_delta else ratio
    if lambda_on_rho:
        rho = lam * rho
    c = lam * np.minimum(clip_c, ratio)
    v_next = np.concatenate([v[1:], boot[None]], 0)
    vs = np.zeros((T, B))
    for b in range(B):
        for s in range(T):
            total = 0.0
            for t in range(s, T):
                weight = 1.0
                for i in range(s, t):
                    weight *= (g[i, b] if discount_in_trace else 1.0) * c[i, b]
                total += weight * rho[t, b] * (r[t, b] + g[t, b] * v_next[t, b] - v[t, b])
            vs[s, b] = (0.0 if return_corrections else v[s, b]) + total
    full_vs = vs + v if return_corrections else vs
    after = np.concatenate([full_vs[1:], boot[None]], 0) if pg_next == "vs" else v_next
    weight = {"pg": np.minimum(clip_pg_rho, ratio), "rho": np.minimum(clip_rho, ratio), None: 1.0}[pg_clip]
    return vs, weight * (r + g * after - v)


def _vtrace_mistakes(case: dict) -> tuple[list[tuple[str, Any]], list[tuple[str, Any]]]:
    """(hints for v_s, hints for the advantages): each with the answer that mistake gives."""
    def variant(**switches):
        return vtrace_double_sum(**{**case, **switches})

    vs_mistakes = [
        ("the ratio is upside down: ρ_t and c_i use π(a_t|x_t)/μ(a_t|x_t), target over behaviour, i.e. "
         "exp(target_log_probs − behaviour_log_probs).", variant(invert=True)[0]),
        ("you returned v_s − V(x_s), the correction; add V(x_s): v_s = V(x_s) + Σ_t (…) δ_t.",
         variant(return_corrections=True)[0]),
        ("the last step bootstraps from bootstrap_value = V(x_T), the state after the unroll: "
         "δ_{T−1} = ρ_{T−1} (r_{T−1} + γ_{T−1} V(x_T) − V(x_{T−1})).",
         variant(bootstrap_value=np.zeros_like(np.asarray(case["bootstrap_value"], dtype=float)))[0]),
        ("the traces are missing the discount: v_s − V(x_s) = δ_s + γ_s c_s (v_{s+1} − V(x_{s+1})), with "
         "γ_s = discounts[s] (a 0 there cuts the trace at an episode end).", variant(discount_in_trace=False)[0]),
        ("λ belongs in the traces c_i = λ·min(1, π/μ) only, not in ρ_t.", variant(lambda_on_rho=True)[0]),
        ("c_i = λ·min(1, π/μ): multiply the truncated ratio by lam.", variant(lam=1.0)[0]),
        ("the traces c_i are truncated at c̄ = 1, not at clip_rho: ρ̄ (clip_rho) only truncates the ρ_t in δ_t "
         "(Remark 1 of the paper: ρ̄ chooses the fixed point, c̄ the speed of convergence).",
         variant(clip_c=case["clip_rho"])[0]),
        ("δ_t must use the truncated weight ρ_t = min(clip_rho, π/μ), not the raw ratio.",
         variant(truncate_delta=False)[0]),
    ]
    adv_mistakes = [
        ("the advantage bootstraps from the V-TRACE target of the next state, v_{s+1}, not from V(x_{s+1}): "
         "A_s = ρ^pg_s (r_s + γ_s v_{s+1} − V(x_s)), with v_T = bootstrap_value.", variant(pg_next="values")[1]),
        ("the advantage is truncated at clip_pg_rho (ρ̄_pg), its own threshold, not at clip_rho.",
         variant(pg_clip="rho")[1]),
        ("the advantage is weighted by ρ^pg_s = min(clip_pg_rho, π/μ): the actor's sample of a_s must be "
         "corrected towards π (section 4.2 of the paper).", variant(pg_clip=None)[1]),
        ("the ratio is upside down: ρ^pg_s = min(clip_pg_rho, π/μ), target over behaviour.", variant(invert=True)[1]),
    ]
    return vs_mistakes, adv_mistakes


def _vtrace_case(T: int, B: int, seed: int, p_end: float, gamma: float) -> dict:
    rng = np.random.default_rng(seed)
    log_mu = np.log(rng.uniform(0.05, 0.95, size=(T, B)))
    log_pi = log_mu + rng.uniform(-2.0, 2.0, size=(T, B))  # ratios from e^−2 to e^2: every clip bites
    discounts = gamma * (rng.random((T, B)) >= p_end)
    return dict(log_mu=log_mu, log_pi=log_pi, rewards=rng.normal(size=(T, B)), discounts=discounts,
                values=rng.normal(scale=2.0, size=(T, B)), bootstrap_value=rng.normal(scale=2.0, size=B))


#: (label, inputs, vs, advantages): the first three worked by hand (comments), [T, B] = [T, 1].
VTRACE_HAND_CASES = [
    # On-policy (π = μ), λ = 1: the n-step bootstrapped return. γ = 0.5, r = [1, 2, 3], V = [1, 2, 3],
    # V(x_3) = 4: v_2 = 3 + 0.5·4 = 5, v_1 = 2 + 0.5·5 = 4.5, v_0 = 1 + 0.5·4.5 = 3.25;
    # A_s = r_s + γ v_{s+1} − V(x_s): A_0 = 1 + 2.25 − 1 = 2.25, A_1 = 2 + 2.5 − 2 = 2.5, A_2 = 3 + 2 − 3 = 2.
    ("on-policy (π = μ), γ = 0.5",
     dict(log_mu=np.log([[0.5], [0.3], [0.8]]), log_pi=np.log([[0.5], [0.3], [0.8]]), rewards=[[1.0], [2.0], [3.0]],
          discounts=[[0.5], [0.5], [0.5]], values=[[1.0], [2.0], [3.0]], bootstrap_value=[4.0]),
     [[3.25], [4.5], [5.0]], [[2.25], [2.5], [2.0]]),
    # Off-policy, two steps: π/μ = 2 at t = 0 (ρ_0 = c_0 = 1 after truncation), 0.5 at t = 1
    # (ρ_1 = c_1 = 0.5); r = [1, 1], γ = 0.9, V = [2, 2], V(x_2) = 2.
    # δ_1 = 0.5·(1 + 1.8 − 2) = 0.4, v_1 = 2.4; δ_0 = 1·(1 + 1.8 − 2) = 0.8,
    # v_0 = 2 + 0.8 + 0.9·1·0.4 = 3.16. A_1 = 0.5·(1 + 1.8 − 2) = 0.4; A_0 = 1·(1 + 0.9·2.4 − 2) = 1.16.
    ("off-policy, π/μ = [2, 0.5], γ = 0.9",
     dict(log_mu=np.log([[0.25], [0.5]]), log_pi=np.log([[0.5], [0.25]]), rewards=[[1.0], [1.0]],
          discounts=[[0.9], [0.9]], values=[[2.0], [2.0]], bootstrap_value=[2.0]),
     [[3.16], [2.4]], [[1.16], [0.4]]),
    # An episode ends at t = 1 (discounts[1] = 0), on-policy; r = 1, V = 5, V(x_3) = 5, γ = 0.9:
    # v_2 = 1 + 4.5 = 5.5; v_1 = 1 (nothing after the end); v_0 = 1 + 0.9·1 = 1.9;
    # A_2 = 0.5, A_1 = 1 − 5 = −4, A_0 = 1 + 0.9 − 5 = −3.1.
    ("an episode end at t = 1 (discounts = [0.9, 0, 0.9])",
     dict(log_mu=np.log([[0.5], [0.5], [0.5]]), log_pi=np.log([[0.5], [0.5], [0.5]]), rewards=[[1.0], [1.0], [1.0]],
          discounts=[[0.9], [0.0], [0.9]], values=[[5.0], [5.0], [5.0]], bootstrap_value=[5.0]),
     [[1.9], [1.0], [5.5]], [[-3.1], [-4.0], [0.5]]),
]

#: (label, case, clip_rho, clip_pg_rho, lam) checked against vtrace_double_sum.
VTRACE_LOOP_CASES = [
    ("the same two steps with λ = 0.5 (c_0 = 0.5: v_0 = 2 + 0.8 + 0.9·0.5·0.4 = 2.98)",
     dict(VTRACE_HAND_CASES[1][1]), 1.0, 1.0, 0.5),
    ("the same two steps with clip_pg_rho = 2 (A_0 = min(2, 2)·1.16 = 2.32)", dict(VTRACE_HAND_CASES[1][1]), 1.0,
     2.0, 1.0),
    ("random [T, B] = [7, 3] with episode ends, clip_rho = 1.5, clip_pg_rho = 0.8, λ = 0.9",
     _vtrace_case(7, 3, 0, 0.2, 0.95), 1.5, 0.8, 0.9),
    ("random [T, B] = [6, 2], λ = 0 (one-step targets v_s = V(x_s) + δ_s)", _vtrace_case(6, 2, 1, 0.1, 0.9), 1.0,
     1.0, 0.0),
    ("random [T, B] = [5, 4], clip_rho = 0.7, clip_pg_rho = 3, λ = 1", _vtrace_case(5, 4, 2, 0.0, 0.99), 0.7, 3.0,
     1.0),
]


def _vtrace_call(vtrace: Callable, case: dict, clip_rho: float, clip_pg_rho: float, lam: float, label: str):
    """Call the student's vtrace on ``case``; returns (vs, adv, call) after the generic checks."""
    name = "vtrace"
    T, B = np.shape(case["values"])
    tensors = {"behaviour_log_probs": _tensor(case["log_mu"]), "target_log_probs": _tensor(case["log_pi"], True),
               "rewards": _tensor(case["rewards"]), "discounts": _tensor(case["discounts"]),
               "values": _tensor(case["values"], True), "bootstrap_value": _tensor(case["bootstrap_value"], True)}
    before = {k: t.detach().double().numpy().copy() for k, t in tensors.items()}
    call = f"{name}(<{label}>, clip_rho={clip_rho:g}, clip_pg_rho={clip_pg_rho:g}, lam={lam:g})"
    out = call_student(vtrace, *tensors.values(), clip_rho=clip_rho, clip_pg_rho=clip_pg_rho, lam=lam,
                       name=name)
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise CheckFailed(f"{call} returned {type(out).__name__}; expected a pair (vs, pg_advantages).\nHint: "
                          "return vs, pg_advantages (two [T, B] tensors).")
    vs = _as_numpy(out[0], call, (T, B), "vs")
    adv = _as_numpy(out[1], call, (T, B), "pg_advantages")
    _unchanged(tensors, before, call)
    if _requires_grad(*out):
        raise CheckFailed(
            f"{call} returned tensors that carry gradient (values and target_log_probs did).\nHint: V-trace targets "
            "and advantages are constants: the value loss regresses V(x_s) TOWARDS v_s, and the policy loss "
            "weights ∇log π by A_s; a gradient through them would be a different, wrong update. Compute them "
            "under `with torch.no_grad():` (or detach the inputs).")
    return vs, adv, call


def _explain(case: dict) -> str:
    ratio = np.exp(np.asarray(case["log_pi"], float) - np.asarray(case["log_mu"], float))
    return (f"\nInputs: π/μ = {_fmt(ratio)}, rewards = {_fmt(case['rewards'])}, discounts = {_fmt(case['discounts'])}"
            f", values = {_fmt(case['values'])}, bootstrap_value = {_fmt(case['bootstrap_value'])}.")


def _compare_vtrace(vs, adv, want_vs, want_adv, case, clip_rho, clip_pg_rho, lam, call) -> None:
    full = dict(case, clip_rho=clip_rho, clip_pg_rho=clip_pg_rho, lam=lam)
    vs_mistakes, adv_mistakes = _vtrace_mistakes(full)
    shown = _explain(case) if np.size(vs) <= 4 else ""
    hint = _first_hint(vs, vs_mistakes, "v_s − V(x_s) = δ_s + γ_s c_s (v_{s+1} − V(x_{s+1})) from the last step "
                                        "backwards, with δ_s = ρ_s (r_s + γ_s V(x_{s+1}) − V(x_s)) and "
                                        "V(x_T) = bootstrap_value.")
    try:
        expect_close(vs, want_vs, what="vs", inputs=call, hint=hint, atol=1e-4, rtol=1e-4)
        hint = _first_hint(adv, adv_mistakes, "A_s = min(clip_pg_rho, π/μ)·(r_s + γ_s v_{s+1} − V(x_s)), with "
                                              "v_T = bootstrap_value.")
        expect_close(adv, want_adv, what="pg_advantages", inputs=call, hint=hint, atol=1e-4, rtol=1e-4)
    except CheckFailed as exc:
        raise CheckFailed(f"{exc}{shown}") from None


def check_vtrace(vtrace: Callable) -> None:
    """V-trace (Espeholt et al. 2018, eq. 1): three cases by hand (on-policy n-step return,
    truncated off-policy weights, an episode end), then λ, separate ρ̄ and ρ̄_pg, and random
    [T, B] traces against the double sum; results without gradient; inputs unchanged."""
    for label, case, want_vs, want_adv in VTRACE_HAND_CASES:
        vs, adv, call = _vtrace_call(vtrace, case, 1.0, 1.0, 1.0, label)
        _compare_vtrace(vs, adv, want_vs, want_adv, case, 1.0, 1.0, 1.0, call)
    for label, case, clip_rho, clip_pg_rho, lam in VTRACE_LOOP_CASES:
        want_vs, want_adv = vtrace_double_sum(**case, clip_rho=clip_rho, clip_pg_rho=clip_pg_rho, lam=lam)
        vs, adv, call = _vtrace_call(vtrace, case, clip_rho, clip_pg_rho, lam, label)
        _compare_vtrace(vs, adv, want_vs, want_adv, case, clip_rho, clip_pg_rho, lam, call)
    # The hand-worked λ and ρ̄_pg variants, asserted so that the comments stay true.
    assert np.allclose(vtrace_double_sum(**VTRACE_LOOP_CASES[0][1], lam=0.5)[0], [[2.98], [2.4]])
    assert np.allclose(vtrace_double_sum(**VTRACE_LOOP_CASES[1][1], clip_pg_rho=2.0)[1], [[2.32], [0.4]])
    passed("vtrace: eq. 1 of Espeholt et al. with ρ̄, c̄ = 1, λ and a separate ρ̄_pg; episode ends cut the "
           "trace; no gradient")


# ---------------------------------------------------------------------------------------
# impala_loss
# ---------------------------------------------------------------------------------------

#: [T, B] = [2, 2]. Worked by hand:
#:   log π·A = [[−0.5, 2], [−1, −1]] → policy loss −mean = 0.125;
#:   (v_s − V)² = [[1, 0], [4, 1]] → value loss ½·mean = 0.75; mean entropy 0.55;
#:   value_coef = 0.25, entropy_coef = 0.01: L = 0.125 + 0.25·0.75 − 0.01·0.55 = 0.307;
#:   value_coef = 1, entropy_coef = 0.1: L = 0.125 + 0.75 − 0.055 = 0.82.
LOSS_EXAMPLE = dict(target_log_probs=[[-0.5, -1.0], [-2.0, -0.25]], entropy=[[0.6, 0.4], [0.7, 0.5]],
                    values=[[1.0, 2.0], [3.0, 0.0]], vs=[[2.0, 2.0], [1.0, 1.0]],
                    pg_advantages=[[1.0, -2.0], [0.5, 4.0]])


def check_impala_loss(impala_loss: Callable) -> None:
    """L = −mean(log π·A) + c_v·½·mean((v_s − V)²) − c_e·mean(H) on a hand-computed batch, for
    two settings of the coefficients: its value, its gradients −A/N into log π, −c_v(v_s − V)/N
    into V and −c_e/N into H, and none into the targets v_s and A."""
    import torch

    name = "impala_loss"
    ex = {k: np.asarray(v) for k, v in LOSS_EXAMPLE.items()}
    N = ex["values"].size
    policy, value, entropy = 0.125, 0.75, 0.55
    for value_coef, entropy_coef in ((0.25, 0.01), (1.0, 0.1)):
        want = policy + value_coef * value - entropy_coef * entropy  # 0.307, then 0.82
        inputs = {k: _tensor(v, grad=True) for k, v in ex.items()}
        call = f"{name}(<the [2, 2] example>, value_coef={value_coef:g}, entropy_coef={entropy_coef:g})"
        loss = call_student(impala_loss, *inputs.values(), value_coef, entropy_coef, name=name)
        if not isinstance(loss, torch.Tensor) or loss.numel() != 1:
            raise CheckFailed(f"{call} returned {type(loss).__name__} {loss!r}; expected a scalar torch tensor.\n"
                              "Hint: return the loss tensor itself (not .item()): the optimiser needs its gradient; "
                              "average over time and batch with .mean().")
        got = float(loss.detach())
        mistakes = [
            ("the policy term has the wrong sign: the optimiser MINIMISES the loss, so it is −mean(log π·A).",
             -policy + value_coef * value - entropy_coef * entropy),
            ("the entropy bonus is SUBTRACTED from the loss (−entropy_coef·mean H): minimising the loss must raise "
             "the entropy.", policy + value_coef * value + entropy_coef * entropy),
            ("the value loss is ½·mean((v_s − V(x_s))²): its gradient is −(v_s − V(x_s)), the update of the "
             "paper; you left out the ½.", policy + 2 * value_coef * value - entropy_coef * entropy),
            ("average over all T·B steps (.mean()), do not sum.", N * want),
            ("value_coef weights the value loss: L = policy + value_coef·value − entropy_coef·entropy.",
             policy + value - entropy_coef * entropy),
        ]
        hint = _first_hint(np.asarray(got), mistakes, "L = −mean(log π·A) + value_coef·½·mean((v_s − V)²) − "
                                                      "entropy_coef·mean(H).", atol=1e-5)
        expect_close(got, want, what=f"the loss (value_coef={value_coef:g}, entropy_coef={entropy_coef:g})",
                     inputs=call, hint=hint, atol=1e-5, rtol=1e-5)
        if not loss.requires_grad:
            raise CheckFailed(f"{call}: the loss has no gradient.\nHint: build it from target_log_probs, values and "
                              "entropy with torch operations (no .item(), .numpy() or .detach() on them).")
        grads = dict(zip(inputs, torch.autograd.grad(loss.reshape(()), list(inputs.values()), allow_unused=True),
                         strict=True))
        for key in ("vs", "pg_advantages"):
            g = grads[key]
            if g is not None and bool((g != 0).any()):
                raise CheckFailed(
                    f"{call}: the loss sends gradient into {key} (d loss/d {key} = {_fmt(g.numpy())}).\nHint: {key} "
                    "is a target, a constant of the update: use .detach() on it (the learner computes it under "
                    "torch.no_grad(), but the loss must not rely on that).")
        for key, expected, text in (
            ("target_log_probs", -ex["pg_advantages"] / N, "d L/d log π(a_s|x_s) = −A_s/N"),
            ("values", -value_coef * (ex["vs"] - ex["values"]) / N, "d L/d V(x_s) = −value_coef·(v_s − V(x_s))/N"),
            ("entropy", np.full(ex["values"].shape, -entropy_coef / N), "d L/d H_s = −entropy_coef/N"),
        ):
            g = grads[key]
            if g is None:
                raise CheckFailed(f"{call}: no gradient reached {key}.\nHint: {text}; do not detach {key}.")
            expect_close(g.numpy(), expected, what=f"d loss/d {key}", inputs=call, hint=text, atol=1e-6, rtol=1e-5)
    passed(f"{name}: −mean(log π·A) + c_v·½·mean((v_s − V)²) − c_e·mean(H); targets detached")


__all__ = [
    "LOSS_EXAMPLE",
    "VTRACE_HAND_CASES",
    "VTRACE_LOOP_CASES",
    "WEIGHTS_MU",
    "WEIGHTS_PI",
    "check_importance_weights",
    "check_impala_loss",
    "check_vtrace",
    "vtrace_double_sum",
]
