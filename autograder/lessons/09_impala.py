"""Lesson 09 (IMPALA): the question file, one declaration per question.

Visible: worked examples (by hand in the comments, or for random traces by rlcourse.checks.lesson09's double
sum, never rlcourse.impala), run by check functions that also check what is more than a value: [T, B] torch
tensors without gradient, the inputs unchanged, the loss's gradients.

Hidden: drawn from the course secret's generator; the sandbox hands the functions float32 tensors (those a
learner differentiates require grad) and sends back the results as tensors, the inputs after the call
(``Case.report``) and the loss's gradients (``Case.grads``). importance_weights: [T, B] up to [32, 8], ratios
from e^−3 to e^3, clip 1, None or 0.5 to 10, actions so unlikely under μ that exp(log π)/exp(log μ) is 0/0 in
float32. vtrace: T from 1 to 64, B to 8, episode ends anywhere, γ from 0 to 1, ρ̄ and ρ̄_pg from 0.5 to 100 (set
apart), c̄ 1 or, set apart from ρ̄, from 0.5 to 100, λ from 0 to 1, on- and off-policy, with rlcourse's
importance_weights in the notebook. impala_loss: the value and the gradients into log π, H and V (−A/N, −c_e/N,
−c_v(v_s − V)/N), none into v_s and A. Results are compared with rlcourse.impala's, in float32 tolerances.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from autograder.spec import (
    Case,
    Example,
    GradedQuestion,
    Mismatch,
    Output,
    Tensor,
    as_tensor,
    expect_close,
    gradient,
    modified,
    single,
)
from autograder.visible import run_examples
from rlcourse.checks import CheckFailed, call_student, passed
from rlcourse.checks import float_tensor as _t
from rlcourse.checks import lesson09 as checks


def _float32(x: np.ndarray) -> np.ndarray:
    """What the student's function gets: the float32 value of a float64 input, as float64."""
    return np.asarray(x, dtype=np.float64).astype(np.float32).astype(np.float64)


def _tensors_check(label: str, wants: dict[str, np.ndarray], inputs: list[np.ndarray], atol: float, rtol: float):
    """A hidden case's check: the results (named as ``wants``, one or a pair) are tensors of these values,
    without gradient, and the tensor ``inputs`` (sent back, ``Case.report``) are unchanged."""

    def check(case: Case, out: Output) -> None:
        got = [single(out)] if len(wants) == 1 else single(out)
        if not isinstance(got, list) or len(got) != len(wants):
            raise Mismatch(f"{label}: return the pair ({', '.join(wants)})")
        for g, (what, want) in zip(got, wants.items(), strict=True):
            expect_close(as_tensor(g, want.shape, f"{label}: {what}"), want, f"{label}: {what}", atol=atol, rtol=rtol)
        if any(g.requires_grad for g in got):
            raise Mismatch(f"{label}: {' or '.join(wants)} carry gradient (compute them under torch.no_grad())")
        if modified(out, inputs):
            raise Mismatch(f"{label}: the input tensors were modified")

    return check


def _checked(fn, name: str, inputs: tuple[str, ...], outputs: tuple[str, ...], grad_hint: str, error_hint=None):
    """``fn`` as the worked examples call it: its tensors ``outputs`` as one float64 array, after the checks
    that they are [T, B] tensors without gradient and that the tensor ``inputs`` are unchanged."""

    def call(*args):
        tensors = dict(zip(inputs, args, strict=False))
        before = {k: x.detach().clone() for k, x in tensors.items()}
        shown = f"{name}(<[T, B] = {list(args[0].shape)}>, {', '.join(map(repr, args[len(inputs):]))})"
        try:
            out = call_student(fn, *args, name=name)
        except CheckFailed:
            raise
        except Exception as exc:
            if error_hint is None:
                raise
            raise CheckFailed(f"{shown} raised {type(exc).__name__}: {exc}\nHint: {error_hint(*args)}") from None
        parts = (out,) if len(outputs) == 1 else out
        if not isinstance(parts, (tuple, list)) or len(parts) != len(outputs):
            raise CheckFailed(f"{shown} returned {type(out).__name__}; expected a pair ({', '.join(outputs)}).\nHint: "
                              f"return {', '.join(outputs)} (two [T, B] tensors).")
        shape = list(args[0].shape)
        for x, what in zip(parts, outputs, strict=True):
            if not isinstance(x, torch.Tensor):
                raise CheckFailed(f"{shown} returned {type(x).__name__} for {what}; expected a torch tensor of shape "
                                  f"{shape}.\nHint: compute with torch operations on the input tensors.")
            if list(x.shape) != shape:
                raise CheckFailed(f"{shown}: {what} has shape {list(x.shape)}; expected {shape} (time-major [T, B], "
                                  "the shape of rewards).\nHint: one value per time step and per unroll; keep axis 0 "
                                  "as time and do not reduce over it.")
            if not torch.isfinite(x).all():
                raise CheckFailed(f"{shown}: NaN or infinity in {what}.\nHint: compute the ratio as exp(log π − "
                                  "log μ); exp(log π) / exp(log μ) is 0/0 for very unlikely actions.")
        for key, x in tensors.items():
            if not torch.equal(x.detach(), before[key]):
                raise CheckFailed(f"{shown} modified its input {key}.\nHint: build new tensors (x = x * c, not x *= c "
                                  "or x.clamp_(...)); the learner still needs its inputs, and in-place changes to "
                                  "tensors autograd saved make backward() fail.")
        if any(x.requires_grad for x in parts):
            raise CheckFailed(f"{shown} returned {grad_hint}")
        return np.stack([x.detach().double().numpy() for x in parts])[0 if len(parts) == 1 else slice(None)]

    return call


# --------------------------------------------------------------------------- importance_weights
def _clamp(x: torch.Tensor, clip) -> torch.Tensor:
    return x if clip is None else x.clamp(max=clip)


# μ and π of the actions taken, [T, B] = [2, 2]: the ratios π/μ are [[0.25/0.5, 1/0.5], [0.6/0.2, 0.9/0.9]]
# = [[0.5, 2], [3, 1]], below, above and at the clip of 1; log π requires grad, as the learner's does. Each
# mistake (a whole wrong importance_weights) is declared on the first example it fails.
_MU, _PI = np.log([[0.5, 0.5], [0.2, 0.9]]), np.log([[0.25, 1.0], [0.6, 0.9]])
_RATIOS = "π/μ = [[0.5, 2], [3, 1]]: w = min(clip, exp(target_log_probs − behaviour_log_probs))."
WEIGHTS = [
    # clip = 1: min(1, [[0.5, 2], [3, 1]]) = [[0.5, 1], [1, 1]]
    Example((_t(_MU), _t(_PI, grad=True), 1.0), [[0.5, 1.0], [1.0, 1.0]], atol=1e-5, hint=_RATIOS, mistakes={
        "the ratio is upside down: the weight of an action is π(a|x)/μ(a|x), the TARGET (learner's) probability "
        "over the BEHAVIOUR (actor's) one, i.e. exp(target_log_probs − behaviour_log_probs).":
            lambda m, p, clip=1.0: _clamp(torch.exp(m - p).detach(), clip),
        "truncation keeps the SMALLER of the two: min(clip, π/μ) (torch.clamp(ratio, max=clip)), so that no weight "
        "exceeds clip.": lambda m, p, clip=1.0: torch.exp(p - m).detach().clamp(min=clip),
        "return the weights, not their logarithm: exp(log π − log μ), then truncate.":
            lambda m, p, clip=1.0: _clamp((p - m).detach(), None if clip is None else math.log(clip))}),
    # clip = 2.5: min(2.5, [[0.5, 2], [3, 1]]) = [[0.5, 2], [2.5, 1]]
    Example((_t(_MU), _t(_PI, grad=True), 2.5), [[0.5, 2.0], [2.5, 1.0]], atol=1e-5, hint=_RATIOS, mistakes={
        "use the clip argument, not a fixed 1: min(clip, π/μ).":
            lambda m, p, clip=1.0: _clamp(torch.exp(p - m).detach(), 1.0)}),
    # clip = None: no truncation, the ratios themselves
    Example((_t(_MU), _t(_PI, grad=True), None), [[0.5, 2.0], [3.0, 1.0]], atol=1e-5, hint=_RATIOS, mistakes={
        "clip=None means no truncation: return π/μ itself.":
            lambda m, p, clip=1.0: _clamp(torch.exp(p - m).detach(), 1.0 if clip is None else clip)}),
    # an action the behaviour policy almost never takes: log μ = −300 (μ ≈ 5e−131, 0 in float32):
    # exp(−299 − (−300)) = e, and exp(−0.1 + 0.1) = 1
    Example((_t([[-300.0], [-0.1]]), _t([[-299.0], [-0.1]], grad=True), None), [[math.e], [1.0]], atol=1e-4,
            hint="compute the ratio as exp(log π − log μ): exp(−299)/exp(−300) is 0/0 in float32, while "
                 "exp(−299 − (−300)) = e."),
]


def check_importance_weights(importance_weights) -> None:
    """min(clip, π/μ) from log-probabilities on hand-computed ratios (WEIGHTS), for clip = 1, 2.5 and None (no
    truncation); stable for very unlikely actions; a tensor without gradient; inputs unchanged."""
    run_examples("importance_weights", _checked(
        importance_weights, "importance_weights", ("behaviour_log_probs", "target_log_probs"), ("the weights",),
        "weights that carry gradient (requires_grad=True; target_log_probs did).\nHint: importance weights are "
        "constants in IMPALA's losses: the gradient of the policy loss must flow through log π only. Compute them "
        "under `with torch.no_grad():` or .detach() the result.",
        lambda m, p, clip: ("clip=None means no truncation: return the ratio itself (torch.clamp(x, max=None) "
                            "raises)." if clip is None else "compute exp(target_log_probs − behaviour_log_probs) and "
                            "truncate it.")), WEIGHTS)


check_importance_weights.examples = WEIGHTS


def weights_cases(rng: np.random.Generator) -> list[Case]:
    from rlcourse.impala import importance_weights as reference

    cases = []
    for k in range(50):
        T, B = int(rng.choice([1, int(rng.integers(2, 33))])), int(rng.integers(1, 9))
        log_mu = np.log(rng.uniform(0.01, 1.0, size=(T, B)))
        log_pi = log_mu + rng.uniform(-3.0, 3.0, size=(T, B))
        unlikely = k % 10 in (8, 9)
        if unlikely:  # actions the actor almost never takes: e^−300 is 0 in float32
            log_mu, log_pi = log_mu - 300.0, log_pi - 300.0
        if k % 7 == 3:   # on-policy
            log_pi = log_mu.copy()
        clip = [1.0, None][k % 5] if k % 5 < 2 else round(float(np.exp(rng.uniform(np.log(0.5), np.log(10.0)))), 3)
        want = reference(torch.as_tensor(log_mu, dtype=torch.float32), torch.as_tensor(log_pi, dtype=torch.float32),
                         clip=clip).double().numpy()
        label = (f"random log-probabilities ([T, B] = [{T}, {B}], clip={clip}"
                 f"{', very unlikely actions' if unlikely else ''}{', on-policy' if k % 7 == 3 else ''})")
        check = _tensors_check(label, {"the weights": want}, [_float32(log_mu), _float32(log_pi)], 1e-6, 1e-5)
        # target_log_probs requires grad, as the learner's do: the weights must not carry it
        cases.append(Case(label, (Tensor(log_mu), Tensor(log_pi, requires_grad=True), clip), check, report=(0, 1)))
    return cases


# --------------------------------------------------------------------------- vtrace

_VTRACE_INPUTS = ("behaviour_log_probs", "target_log_probs", "rewards", "discounts", "values", "bootstrap_value")


def _variant(**switches):
    """vtrace by rlcourse.checks.lesson09.vtrace_double_sum with its switches (each a value or a function of the
    clips and λ; ``no_bootstrap``: V(x_T) taken as 0), as float32 tensors: a typical mistake."""

    def vtrace(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value, clip_rho=1.0,
               clip_pg_rho=1.0, lam=1.0, clip_c=1.0):
        arrays = [x.detach().double().numpy() for x in (behaviour_log_probs, target_log_probs, rewards, discounts,
                                                        values, bootstrap_value)]
        kwargs = dict(clip_rho=clip_rho, clip_pg_rho=clip_pg_rho, lam=lam, clip_c=clip_c)
        kwargs.update({k: v(kwargs) if callable(v) else v for k, v in switches.items()})
        arrays[5] = arrays[5] * (0.0 if kwargs.pop("no_bootstrap", False) else 1.0)
        return tuple(torch.as_tensor(x, dtype=torch.float32) for x in checks.vtrace_double_sum(*arrays, **kwargs))

    return vtrace


_VTRACE_DEFAULT = ("v_s − V(x_s) = δ_s + γ_s c_s (v_{s+1} − V(x_{s+1})) from the last step backwards, with "
                   "δ_s = ρ_s (r_s + γ_s V(x_{s+1}) − V(x_s)) and V(x_T) = bootstrap_value; A_s = min(clip_pg_rho, "
                   "π/μ)·(r_s + γ_s v_{s+1} − V(x_s)), with v_T = bootstrap_value.")


def _vtrace_example(label: str, case: dict, vs, advantages, clip_rho=1.0, clip_pg_rho=1.0, lam=1.0, clip_c=1.0,
                    mistakes=None) -> Example:
    """A worked example of vtrace on ``case``'s [T, B] arrays (log π, V and V(x_T) requiring grad), with the
    mistakes it is the first to tell apart."""
    tensors = [_t(case[k], grad=k in ("log_pi", "values", "bootstrap_value")) for k in
               ("log_mu", "log_pi", "rewards", "discounts", "values", "bootstrap_value")]
    return Example((*tensors, clip_rho, clip_pg_rho, lam, clip_c), np.array([vs, advantages], dtype=float), atol=1e-4,
                   mistakes=mistakes or {}, hint=f"{label}: {_VTRACE_DEFAULT}")


def _trace(log_mu, log_pi, rewards, discounts, values, bootstrap_value) -> dict:
    return dict(log_mu=np.log(log_mu), log_pi=np.log(log_pi), rewards=rewards, discounts=discounts, values=values,
                bootstrap_value=bootstrap_value)


_C_AT_RHO = ("the traces c_i are truncated at clip_c (c̄), not at clip_rho: ρ̄ (clip_rho) only truncates the ρ_t in "
             "δ_t (Remark 1 of the paper: ρ̄ chooses the fixed point, c̄ the speed of convergence).")
# Off-policy, two steps: π/μ = 2 at t = 0 (ρ_0 = c_0 = 1 after truncation), 0.5 at t = 1 (ρ_1 = c_1 = 0.5);
# r = [1, 1], γ = 0.9, V = [2, 2], V(x_2) = 2.
_TWO_STEPS = _trace([[0.25], [0.5]], [[0.5], [0.25]], [[1.0], [1.0]], [[0.9], [0.9]], [[2.0], [2.0]], [2.0])
VTRACE = [
    # On-policy (π = μ), λ = 1: the n-step bootstrapped return. γ = 0.5, r = [1, 2, 3], V = [1, 2, 3], V(x_3) = 4:
    # v_2 = 3 + 0.5·4 = 5, v_1 = 2 + 0.5·5 = 4.5, v_0 = 1 + 0.5·4.5 = 3.25;
    # A_s = r_s + γ v_{s+1} − V(x_s): A_0 = 1 + 2.25 − 1 = 2.25, A_1 = 2 + 2.5 − 2 = 2.5, A_2 = 3 + 2 − 3 = 2.
    _vtrace_example("on-policy (π = μ), γ = 0.5", _trace(
        [[0.5], [0.3], [0.8]], [[0.5], [0.3], [0.8]], [[1.0], [2.0], [3.0]], [[0.5], [0.5], [0.5]],
        [[1.0], [2.0], [3.0]], [4.0]), [[3.25], [4.5], [5.0]], [[2.25], [2.5], [2.0]], mistakes={
            "you returned v_s − V(x_s), the correction; add V(x_s): v_s = V(x_s) + Σ_t (…) δ_t.":
                _variant(return_corrections=True),
            "the last step bootstraps from bootstrap_value = V(x_T), the state after the unroll: "
            "δ_{T−1} = ρ_{T−1} (r_{T−1} + γ_{T−1} V(x_T) − V(x_{T−1})).": _variant(no_bootstrap=True),
            "the traces are missing the discount: v_s − V(x_s) = δ_s + γ_s c_s (v_{s+1} − V(x_{s+1})), with "
            "γ_s = discounts[s] (a 0 there cuts the trace at an episode end).": _variant(discount_in_trace=False),
            "the advantage bootstraps from the V-TRACE target of the next state, v_{s+1}, not from V(x_{s+1}): "
            "A_s = ρ^pg_s (r_s + γ_s v_{s+1} − V(x_s)), with v_T = bootstrap_value.": _variant(pg_next="values")}),
    # δ_1 = 0.5·(1 + 1.8 − 2) = 0.4, v_1 = 2.4; δ_0 = 1·(1 + 1.8 − 2) = 0.8, v_0 = 2 + 0.8 + 0.9·1·0.4 = 3.16.
    # A_1 = 0.5·(1 + 1.8 − 2) = 0.4; A_0 = 1·(1 + 0.9·2.4 − 2) = 1.16.
    _vtrace_example("off-policy, π/μ = [2, 0.5], γ = 0.9", _TWO_STEPS, [[3.16], [2.4]], [[1.16], [0.4]], mistakes={
        "the ratio is upside down: ρ_t and c_i use π(a_t|x_t)/μ(a_t|x_t), target over behaviour, i.e. "
        "exp(target_log_probs − behaviour_log_probs).": _variant(invert=True),
        "δ_t must use the truncated weight ρ_t = min(clip_rho, π/μ), not the raw ratio.":
            _variant(truncate_delta=False),
        "the advantage is weighted by ρ^pg_s = min(clip_pg_rho, π/μ): the actor's sample of a_s must be corrected "
        "towards π (section 4.2 of the paper).": _variant(pg_clip=None)}),
    # An episode ends at t = 1 (discounts[1] = 0), on-policy; r = 1, V = 5, V(x_3) = 5, γ = 0.9:
    # v_2 = 1 + 4.5 = 5.5; v_1 = 1 (nothing after the end); v_0 = 1 + 0.9·1 = 1.9;
    # A_2 = 0.5, A_1 = 1 − 5 = −4, A_0 = 1 + 0.9 − 5 = −3.1.
    _vtrace_example("an episode end at t = 1 (discounts = [0.9, 0, 0.9])", _trace(
        [[0.5]] * 3, [[0.5]] * 3, [[1.0]] * 3, [[0.9], [0.0], [0.9]], [[5.0]] * 3, [5.0]),
        [[1.9], [1.0], [5.5]], [[-3.1], [-4.0], [0.5]]),
    # λ = 0.5: c_0 = 0.5·1, so v_0 = 2 + 0.8 + 0.9·0.5·0.4 = 2.98 (v_1 = 2.4, A as before with v_1)
    _vtrace_example("the same two steps with λ = 0.5", _TWO_STEPS, [[2.98], [2.4]], [[1.16], [0.4]], lam=0.5, mistakes={
        "λ belongs in the traces c_i = λ·min(1, π/μ) only, not in ρ_t.": _variant(lambda_on_rho=True),
        "c_i = λ·min(1, π/μ): multiply the truncated ratio by lam.": _variant(lam=1.0)}),
    # clip_pg_rho = 2: ρ^pg_0 = min(2, 2) = 2, A_0 = 2·1.16 = 2.32 (A_1 = min(2, 0.5)·0.8 = 0.4)
    _vtrace_example("the same two steps with clip_pg_rho = 2", _TWO_STEPS, [[3.16], [2.4]], [[2.32], [0.4]],
                    clip_pg_rho=2.0, mistakes={"the advantage is truncated at clip_pg_rho (ρ̄_pg), its own threshold, "
                                               "not at clip_rho.": _variant(pg_clip="rho")}),
    # clip_rho = 1.5, clip_c = 2: ρ_0 = 1.5, δ_0 = 1.5·0.8 = 1.2, c_0 = min(2, 2) = 2, so v_0 = 2 + 1.2 + 0.9·2·0.4
    # = 3.92 (v_1 = 2.4 and the advantages as before; c̄ = 1 would give 3.56, c̄ = ρ̄ = 1.5 3.74)
    _vtrace_example("the same two steps with clip_rho = 1.5 and clip_c = 2", _TWO_STEPS, [[3.92], [2.4]],
                    [[1.16], [0.4]], clip_rho=1.5, clip_c=2.0, mistakes={
                        "the traces are truncated at clip_c (c̄): c_i = λ·min(c̄, π/μ), not λ·min(1, π/μ).":
                            _variant(clip_c=1.0), _C_AT_RHO: _variant(clip_c=lambda kw: kw["clip_rho"])}),
    # random traces, against the double sum of eq. 1 (the first with clip_rho = 1.5 ≠ c̄)
    *(_vtrace_example(label, case, *checks.vtrace_double_sum(**case, clip_rho=clip_rho, clip_pg_rho=clip_pg_rho,
                                                             lam=lam), clip_rho, clip_pg_rho, lam, mistakes={
        _C_AT_RHO: _variant(clip_c=lambda kw: kw["clip_rho"])} if k == 0 else None)
      for k, (label, case, clip_rho, clip_pg_rho, lam) in enumerate(checks.VTRACE_RANDOM)),
]


def check_vtrace(vtrace) -> None:
    """V-trace (Espeholt et al. 2018, eq. 1) on the worked examples VTRACE: three cases by hand (on-policy n-step
    return, truncated off-policy weights, an episode end), then λ, separate ρ̄ and ρ̄_pg, and random [T, B] traces
    against the double sum; results without gradient; inputs unchanged."""
    run_examples("vtrace", _checked(
        vtrace, "vtrace", _VTRACE_INPUTS, ("vs", "pg_advantages"),
        "tensors that carry gradient (values and target_log_probs did).\nHint: V-trace targets and advantages are "
        "constants: the value loss regresses V(x_s) TOWARDS v_s, and the policy loss weights ∇log π by A_s; a "
        "gradient through them would be a different, wrong update. Compute them under `with torch.no_grad():` (or "
        "detach the inputs)."), VTRACE)


check_vtrace.examples = VTRACE


def vtrace_cases(rng: np.random.Generator) -> list[Case]:
    from rlcourse.impala import vtrace as reference

    cases = []
    for k in range(64):
        T, B = int(rng.choice([1, 2, int(rng.integers(3, 65))])), int(rng.integers(1, 9))
        on_policy, p_end = k % 6 == 0, float(rng.choice([0.0, 0.05, 0.3]))
        gamma = float(rng.choice([0.0, 0.9, 0.99, 1.0])) if k % 4 else 0.99
        # (clip_rho, clip_pg_rho, lam, clip_c): IMPALA's defaults, no truncation at all (100), λ = 0 and 1, then
        # random thresholds from 0.5 to 100, ρ̄_pg and c̄ (every other case; else 1) each set apart from ρ̄ by a
        # factor of at least 1.5 (so that one used for the other shows), and random λ
        if k % 8 in (0, 4):
            clip_rho, clip_pg_rho, lam, clip_c = (1.0, 1.0, 1.0, 1.0) if k % 8 == 0 else (100.0, 100.0, 1.0, 100.0)
        else:
            clip_rho = float(np.exp(rng.uniform(np.log(0.5), np.log(100.0))))
            clip_pg_rho = clip_c = clip_rho
            while max(clip_rho, clip_pg_rho) < 1.5 * min(clip_rho, clip_pg_rho):
                clip_pg_rho = float(np.exp(rng.uniform(np.log(0.5), np.log(100.0))))
            while max(clip_rho, clip_c) < 1.5 * min(clip_rho, clip_c):
                clip_c = float(np.exp(rng.uniform(np.log(0.5), np.log(100.0))))
            clip_c = clip_c if k % 2 else 1.0
            lam = {2: 0.0, 6: 1.0}.get(k % 8, float(rng.uniform(0.3, 0.99)))
        log_mu = np.log(rng.uniform(0.02, 1.0, size=(T, B)))
        log_pi = log_mu.copy() if on_policy else log_mu + rng.uniform(-2.5, 2.5, size=(T, B))
        rewards = float(rng.choice([0.1, 1.0, 3.0])) * rng.normal(size=(T, B))
        discounts = gamma * (rng.random((T, B)) >= p_end).astype(np.float64)
        values = float(rng.choice([1.0, 10.0, 50.0])) * rng.normal(size=(T, B)) / 5
        bootstrap = float(rng.choice([1.0, 10.0, 50.0])) * rng.normal(size=B) / 5
        args = (log_mu, log_pi, rewards, discounts, values, bootstrap)
        with torch.no_grad():
            vs, adv = reference(*(torch.as_tensor(a, dtype=torch.float32) for a in args), clip_rho, clip_pg_rho, lam,
                                clip_c)
        label = (f"a random trace ([T, B] = [{T}, {B}], {'on' if on_policy else 'off'}-policy, "
                 f"{'episode ends, ' if p_end else ''}gamma={gamma:g}, clip_rho={clip_rho:g}, "
                 f"clip_pg_rho={clip_pg_rho:g}, lam={lam:g}, clip_c={clip_c:g})")
        check = _tensors_check(label, {"vs": vs.double().numpy(), "pg_advantages": adv.double().numpy()},
                               [_float32(a) for a in args], 1e-3, 1e-4)
        # log π, the values and the bootstrap value require grad, as the learner's do
        tensors = tuple(Tensor(a, requires_grad=j in (1, 4, 5)) for j, a in enumerate(args))
        cases.append(Case(label, (*tensors, clip_rho, clip_pg_rho, lam, clip_c), check, report=tuple(range(6))))
    return cases


# --------------------------------------------------------------------------- impala_loss
def _loss_variant(policy=-1.0, value_half=0.5, entropy_sign=-1.0, reduce=torch.mean, detach=True, coef=True):
    """impala_loss with one term changed (the defaults: the right one)."""

    def impala_loss(target_log_probs, entropy, values, vs, pg_advantages, value_coef=0.5, entropy_coef=0.01):
        a, v = (pg_advantages.detach(), vs.detach()) if detach else (pg_advantages, vs)
        return (policy * reduce(target_log_probs * a) + (value_coef if coef else 1.0) * value_half
                * reduce((v - values) ** 2) + entropy_sign * entropy_coef * reduce(entropy))

    return impala_loss


# [T, B] = [2, 2]: log π·A = [[−0.5, 2], [−1, −1]] → policy loss −mean = 0.125; (v_s − V)² = [[1, 0], [4, 1]] →
# value loss ½·mean = 0.75; mean entropy 0.55. log π, H, V, v_s and A all require grad.
_BATCH = tuple(_t(x, grad=True) for x in ([[-0.5, -1.0], [-2.0, -0.25]], [[0.6, 0.4], [0.7, 0.5]], [[1.0, 2.0],
                                          [3.0, 0.0]], [[2.0, 2.0], [1.0, 1.0]], [[1.0, -2.0], [0.5, 4.0]]))
LOSS = [
    # value_coef = 0.25, entropy_coef = 0.01: L = 0.125 + 0.25·0.75 − 0.01·0.55 = 0.307
    Example((*_BATCH, 0.25, 0.01), 0.307, atol=1e-5,
            hint="L = −mean(log π·A) + value_coef·½·mean((v_s − V)²) − entropy_coef·mean(H).", mistakes={
                "the policy term has the wrong sign: the optimiser MINIMISES the loss, so it is −mean(log π·A).":
                    _loss_variant(policy=1.0),
                "the entropy bonus is SUBTRACTED from the loss (−entropy_coef·mean H): minimising the loss must raise "
                "the entropy.": _loss_variant(entropy_sign=1.0),
                "the value loss is ½·mean((v_s − V(x_s))²): its gradient is −(v_s − V(x_s)), the update of the "
                "paper; you left out the ½.": _loss_variant(value_half=1.0),
                "average over all T·B steps (.mean()), do not sum.": _loss_variant(reduce=torch.sum),
                "value_coef weights the value loss: L = policy + value_coef·value − entropy_coef·entropy.":
                    _loss_variant(coef=False)}),
    # value_coef = 1, entropy_coef = 0.1: L = 0.125 + 0.75 − 0.055 = 0.82
    Example((*_BATCH, 1.0, 0.1), 0.82, atol=1e-5,
            hint="L = −mean(log π·A) + value_coef·½·mean((v_s − V)²) − entropy_coef·mean(H)."),
]


def check_impala_loss(impala_loss) -> None:
    """L = −mean(log π·A) + c_v·½·mean((v_s − V)²) − c_e·mean(H) on a hand-computed batch (LOSS), for two
    settings of the coefficients: a scalar tensor, its value, its gradients −A/N into log π, −c_e/N into H and
    −c_v(v_s − V)/N into V, and none into the targets v_s and A."""

    def scalar(*args):
        loss = call_student(impala_loss, *args, name="impala_loss")
        if not isinstance(loss, torch.Tensor) or loss.numel() != 1:
            raise CheckFailed(f"impala_loss(<the [2, 2] example>, {args[5]:g}, {args[6]:g}) returned "
                              f"{type(loss).__name__} {loss!r}; expected a scalar torch tensor.\nHint: return the loss "
                              "tensor itself (not .item()): the optimiser needs its gradient; average over time and "
                              "batch with .mean().")
        return loss

    run_examples("impala_loss", scalar, LOSS, quiet=True)
    for example in LOSS:
        inputs, (value_coef, entropy_coef) = [x.detach().clone().requires_grad_() for x in _BATCH], example.args[5:]
        call = f"impala_loss(<the [2, 2] example>, value_coef={value_coef:g}, entropy_coef={entropy_coef:g})"
        loss = impala_loss(*inputs, value_coef, entropy_coef)
        if not loss.requires_grad:
            raise CheckFailed(f"{call}: the loss has no gradient.\nHint: build it from target_log_probs, values and "
                              "entropy with torch operations (no .item(), .numpy() or .detach() on them).")
        grads = torch.autograd.grad(loss.reshape(()), inputs, allow_unused=True)
        lp, entropy, values, vs, adv = (x.detach().double().numpy() for x in _BATCH)
        for g, key in zip(grads[3:], ("vs", "pg_advantages"), strict=True):
            if g is not None and bool((g != 0).any()):
                raise CheckFailed(f"{call}: the loss sends gradient into {key} (d loss/d {key} = {g.numpy().tolist()})."
                                  f"\nHint: {key} is a target, a constant of the update: use .detach() on it (the "
                                  "learner computes it under torch.no_grad(), but the loss must not rely on that).")
        for g, key, want, text in zip(grads[:3], ("target_log_probs", "entropy", "values"), (
                -adv / lp.size, np.full(lp.shape, -entropy_coef / lp.size), -value_coef * (vs - values) / lp.size), (
                "d L/d log π(a_s|x_s) = −A_s/N", "d L/d H_s = −entropy_coef/N",
                "d L/d V(x_s) = −value_coef·(v_s − V(x_s))/N"), strict=True):
            if g is None:
                raise CheckFailed(f"{call}: no gradient reached {key}.\nHint: {text}; do not detach {key}.")
            if not np.allclose(g.numpy(), want, atol=1e-6, rtol=1e-5):
                raise CheckFailed(f"{call}: d loss/d {key} = {g.numpy().tolist()}, expected {want.tolist()}.\n"
                                  f"Hint: {text}")
    passed("impala_loss: −mean(log π·A) + c_v·½·mean((v_s − V)²) − c_e·mean(H); targets detached")


check_impala_loss.examples = LOSS


def loss_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(40):
        T, B = int(rng.choice([1, int(rng.integers(2, 33))])), int(rng.integers(1, 9))
        lp, entropy = -rng.exponential(size=(T, B)), rng.uniform(0.0, 0.7, size=(T, B))
        values = rng.normal(scale=5.0, size=(T, B))
        vs = values + rng.normal(scale=2.0, size=(T, B))
        adv = rng.normal(scale=float(rng.choice([0.5, 5.0])), size=(T, B))
        value_coef, entropy_coef = float(rng.choice([0.0, 0.25, 0.5, 1.0])), float(rng.choice([0.0, 0.01, 0.1]))
        f = [_float32(x) for x in (lp, entropy, values, vs, adv)]
        want = -(f[0] * f[4]).mean() + value_coef * 0.5 * ((f[3] - f[2]) ** 2).mean() - entropy_coef * f[1].mean()
        n = T * B
        want_grads = [-f[4] / n, np.full((T, B), -entropy_coef / n), -value_coef * (f[3] - f[2]) / n]
        label = f"a random batch ([T, B] = [{T}, {B}], value_coef={value_coef:g}, entropy_coef={entropy_coef:g})"

        def check(case: Case, out: Output, want=want, want_grads=want_grads, label=label, shape=(T, B)) -> None:
            got = float(as_tensor(single(out), (), f"{label}: the loss"))
            grads = (out.grads + [None] * 5)[:5]
            if not np.isclose(got, want, rtol=1e-4, atol=1e-5):
                raise Mismatch(f"{label}: the loss value is wrong")
            for g, w, what in zip(grads[:3], want_grads, ("log π", "the entropy", "the values"), strict=True):
                expect_close(gradient(g, shape, f"{label}: d loss/d {what}"), w, f"{label}: d loss/d {what}",
                             atol=1e-7, rtol=1e-4)
            for g, what in zip(grads[3:], ("vs", "pg_advantages"), strict=True):
                if np.any(gradient(g, shape, f"{label}: d loss/d {what}") != 0):
                    raise Mismatch(f"{label}: the loss sends gradient into {what} (detach it)")

        # every input requires grad: the gradients must reach the first three and not the targets
        args = (*(Tensor(x, requires_grad=True) for x in (lp, entropy, values, vs, adv)), value_coef, entropy_coef)
        cases.append(Case(label, args, check, grads=(0, 1, 2, 3, 4)))
    return cases


QUESTIONS = [
    GradedQuestion("test_importance_weights", "importance_weights", weights_cases, visible=check_importance_weights),
    GradedQuestion("test_vtrace", "vtrace", vtrace_cases, visible=check_vtrace,
                   helpers=("importance_weights=rlcourse.impala:importance_weights",)),
    GradedQuestion("test_impala_loss", "impala_loss", loss_cases, visible=check_impala_loss),
]
