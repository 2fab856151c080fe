"""IMPALA (Espeholt et al. 2018): V-trace, the off-policy correction of its learner.

Reads top to bottom: the pure functions a lesson asks for (importance weights, V-trace).
The distributed agent (actor processes, an asynchronous learner, the Ray backend) is not
written yet; see the project's issue list.

Actors run a behaviour policy μ (a lagging copy of the learner's policy π) and send
unrolls x_s, a_s, r_s of length n. With truncated importance weights

    ρ_t = min(ρ̄, π(a_t|x_t)/μ(a_t|x_t)),   c_i = λ·min(c̄, π(a_i|x_i)/μ(a_i|x_i)),

the n-step V-trace target (Espeholt et al. 2018, eq. 1) is

    v_s = V(x_s) + Σ_{t=s}^{s+n−1} γ^{t−s} (Π_{i=s}^{t−1} c_i) δ_t V,
    δ_t V = ρ_t (r_t + γ V(x_{t+1}) − V(x_t)),

computed backwards by v_s − V(x_s) = δ_s V + γ c_s (v_{s+1} − V(x_{s+1})) (Remark 1). Here
γ is per step (``discounts[t]`` = γ·(1 − terminated_t)), so a zero cuts the trace at an
episode end and a time-limit truncation keeps bootstrapping. The policy gradient uses the
advantage ρ^pg_s (r_s + γ_s v_{s+1} − V(x_s)) with its own truncation ρ̄_pg and the V-trace
target v_{s+1} of the next state, not V(x_{s+1}) (section 4.2).
"""

from __future__ import annotations

import torch

__all__ = ["importance_weights", "vtrace"]


def importance_weights(behaviour_log_probs, target_log_probs, clip: float | None = 1.0) -> torch.Tensor:
    """min(clip, π/μ) from log-probabilities, computed as exp(log π − log μ); ``clip=None``
    leaves the ratio untruncated. Detached."""
    with torch.no_grad():
        ratio = torch.exp(torch.as_tensor(target_log_probs, dtype=torch.float32)
                          - torch.as_tensor(behaviour_log_probs, dtype=torch.float32))
        return ratio if clip is None else torch.clamp(ratio, max=clip)


def vtrace(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value,
           clip_rho: float = 1.0, clip_pg_rho: float = 1.0, lambda_: float = 1.0, clip_c: float = 1.0):
    """V-trace targets and policy-gradient advantages (Espeholt et al. 2018, eq. 1, Remarks 1–2).

    Args:
        behaviour_log_probs, target_log_probs: [T, B] log μ(a_t|x_t) and log π(a_t|x_t).
        rewards: [T, B].
        discounts: [T, B], γ·(1 − terminated_t): 0 cuts the trace after step t.
        values: [T, B] V(x_t) of the learner's critic.
        bootstrap_value: [B] V(x_T), the state after the last step.
        clip_rho: ρ̄ of the value target; clip_pg_rho: ρ̄ of the advantage; clip_c: c̄.
        lambda_: λ ∈ [0, 1] of the traces c_i = λ·min(c̄, π/μ).
    Returns:
        ``(vs, pg_advantages)``, both [T, B], without gradient.
    """
    as_t = {"dtype": torch.float32}
    with torch.no_grad():
        log_mu = torch.as_tensor(behaviour_log_probs, **as_t)
        log_pi = torch.as_tensor(target_log_probs, **as_t)
        rewards = torch.as_tensor(rewards, **as_t)
        discounts = torch.as_tensor(discounts, **as_t)
        values = torch.as_tensor(values, **as_t)
        bootstrap_value = torch.as_tensor(bootstrap_value, **as_t)
        shapes = {t.shape for t in (log_mu, log_pi, rewards, discounts, values)}
        if len(shapes) != 1 or values.ndim != 2 or bootstrap_value.shape != values.shape[1:]:
            raise ValueError(
                "vtrace expects time-major [T, B] log-probs, rewards, discounts and values and a [B] "
                f"bootstrap_value; got {[tuple(s) for s in shapes]} and {tuple(bootstrap_value.shape)}"
            )
        if not 0.0 <= lambda_ <= 1.0:
            raise ValueError(f"lambda_ must be in [0, 1], got {lambda_}")
        if min(clip_rho, clip_pg_rho, clip_c) <= 0:
            raise ValueError("clip_rho, clip_pg_rho and clip_c must be > 0")
        ratio = torch.exp(log_pi - log_mu)
        rho = torch.clamp(ratio, max=clip_rho)
        cs = lambda_ * torch.clamp(ratio, max=clip_c)
        next_values = torch.cat([values[1:], bootstrap_value[None]], 0)
        deltas = rho * (rewards + discounts * next_values - values)
        corrections = torch.empty_like(values)  # v_s − V(x_s)
        acc = torch.zeros_like(bootstrap_value)
        for t in range(values.shape[0] - 1, -1, -1):
            acc = deltas[t] + discounts[t] * cs[t] * acc
            corrections[t] = acc
        vs = values + corrections
        next_vs = torch.cat([vs[1:], bootstrap_value[None]], 0)
        pg_advantages = torch.clamp(ratio, max=clip_pg_rho) * (rewards + discounts * next_vs - values)
        return vs, pg_advantages
