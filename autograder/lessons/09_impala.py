"""Hidden grading of lesson 09.

The inputs are drawn from the generator each ``cases`` function is given (the course secret's).
The three functions take torch tensors, and part of their contract is about gradients: the
sandbox hands them float32 tensors (the ones a learner differentiates require grad) and sends
back the results as tensors (values, dtype, whether they require grad), the inputs after the
call (``Case.report``) and, for the loss, its gradients (``Case.grads``):

* ``importance_weights``: random [T, B] log-probabilities (T up to 32, B up to 8) with ratios
  from e^−3 to e^3, clip 1, None or random from 0.5 to 10, and actions so unlikely under μ that
  exp(log π)/exp(log μ) is 0/0 in float32; compared with rlcourse.impala.importance_weights,
  and the weights (a tensor) must not carry gradient.
* ``vtrace``: random traces, T from 1 to 64, B from 1 to 8, episode ends anywhere (a zero
  discount), γ from 0 to 1, ρ̄ and ρ̄_pg from 0.5 to 100 (set apart), λ from 0 to 1, on- and
  off-policy; compared with rlcourse.impala.vtrace (float32 tolerances). The results must carry
  no gradient and the inputs must be left unchanged. While it runs, ``importance_weights`` in
  the notebook is rlcourse's, so a wrong one costs only its own question.
* ``impala_loss``: the loss value (a scalar tensor) and its gradients with respect to log π,
  the entropy and the values (closed forms: −A/N, −c_e/N, −c_v(v_s − V)/N), and no gradient
  into the targets v_s and A.
"""

from __future__ import annotations

import numpy as np

from autograder.spec import (
    Case,
    GradedQuestion,
    Mismatch,
    Output,
    Tensor,
    TensorValue,
    as_tensor,
    expect_close,
    gradient,
    modified,
    single,
)
from rlcourse.checks import lesson09 as checks


def _float32(x: np.ndarray) -> np.ndarray:
    """What the student's function gets: the float32 value of a float64 input, as float64."""
    return np.asarray(x, dtype=np.float64).astype(np.float32).astype(np.float64)


# --------------------------------------------------------------------------- importance_weights


def weights_cases(rng: np.random.Generator) -> list[Case]:
    import torch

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

        originals = (_float32(log_mu), _float32(log_pi))

        def check(case: Case, out: Output, want=want, label=label, originals=originals) -> None:
            weights = single(out)
            if not isinstance(weights, TensorValue):
                raise Mismatch(f"{label}: return the weights as one tensor")
            got = as_tensor(weights, want.shape, label)
            expect_close(got, want, label, atol=1e-6, rtol=1e-5)
            if weights.requires_grad:
                raise Mismatch(f"{label}: the weights carry gradient (compute them under torch.no_grad())")
            if modified(out, originals):
                raise Mismatch(f"{label}: the input tensors were modified")

        # target_log_probs requires grad, as the learner's do: the weights must not carry it
        args = (Tensor(log_mu), Tensor(log_pi, requires_grad=True), clip)
        cases.append(Case(label, args, check, report=(0, 1)))
    return cases


# --------------------------------------------------------------------------- vtrace


def _trace(rng: np.random.Generator, T: int, B: int, on_policy: bool, p_end: float, gamma: float) -> tuple:
    log_mu = np.log(rng.uniform(0.02, 1.0, size=(T, B)))
    log_pi = log_mu.copy() if on_policy else log_mu + rng.uniform(-2.5, 2.5, size=(T, B))
    scale = float(rng.choice([0.1, 1.0, 3.0]))
    rewards = scale * rng.normal(size=(T, B))
    discounts = gamma * (rng.random((T, B)) >= p_end)
    values = float(rng.choice([1.0, 10.0, 50.0])) * rng.normal(size=(T, B)) / 5
    bootstrap = float(rng.choice([1.0, 10.0, 50.0])) * rng.normal(size=B) / 5
    return log_mu, log_pi, rewards, discounts.astype(np.float64), values, bootstrap


def _truncations(rng: np.random.Generator, k: int) -> tuple[float, float, float]:
    """(clip_rho, clip_pg_rho, lam) of trace k: IMPALA's defaults, no truncation at all (100),
    λ = 0 and 1, then random thresholds from 0.5 to 100, the two set apart by a factor of at least
    1.5 (so that one used for the other shows), and random λ."""
    if k % 8 == 0:
        return 1.0, 1.0, 1.0
    if k % 8 == 4:
        return 100.0, 100.0, 1.0
    clip_rho = float(np.exp(rng.uniform(np.log(0.5), np.log(100.0))))
    while True:
        clip_pg_rho = float(np.exp(rng.uniform(np.log(0.5), np.log(100.0))))
        if max(clip_rho, clip_pg_rho) >= 1.5 * min(clip_rho, clip_pg_rho):
            break
    lam = {2: 0.0, 6: 1.0}.get(k % 8, float(rng.uniform(0.3, 0.99)))
    return clip_rho, clip_pg_rho, lam


def vtrace_cases(rng: np.random.Generator) -> list[Case]:
    import torch

    from rlcourse.impala import vtrace as reference

    cases = []
    for k in range(64):
        T, B = int(rng.choice([1, 2, int(rng.integers(3, 65))])), int(rng.integers(1, 9))
        on_policy = k % 6 == 0
        p_end = float(rng.choice([0.0, 0.05, 0.3]))
        gamma = float(rng.choice([0.0, 0.9, 0.99, 1.0])) if k % 4 else 0.99
        clip_rho, clip_pg_rho, lam = _truncations(rng, k)
        args = _trace(rng, T, B, on_policy, p_end, gamma)
        with torch.no_grad():
            vs, adv = reference(*(torch.as_tensor(a, dtype=torch.float32) for a in args), clip_rho, clip_pg_rho, lam)
        want_vs, want_adv = vs.double().numpy(), adv.double().numpy()
        label = (f"a random trace ([T, B] = [{T}, {B}], {'on' if on_policy else 'off'}-policy, "
                 f"{'episode ends, ' if p_end else ''}gamma={gamma:g}, clip_rho={clip_rho:g}, "
                 f"clip_pg_rho={clip_pg_rho:g}, lam={lam:g})")

        originals = [_float32(a) for a in args]

        def check(case: Case, out: Output, want_vs=want_vs, want_adv=want_adv, label=label,
                  originals=originals) -> None:
            value = single(out)
            if not isinstance(value, list) or len(value) != 2:
                raise Mismatch(f"{label}: return the pair (vs, pg_advantages)")
            vs, adv = value
            expect_close(as_tensor(vs, want_vs.shape, f"{label}: vs"), want_vs, f"{label}: vs", atol=1e-3,
                         rtol=1e-4)
            expect_close(as_tensor(adv, want_adv.shape, f"{label}: pg_advantages"), want_adv,
                         f"{label}: pg_advantages", atol=1e-3, rtol=1e-4)
            if vs.requires_grad or adv.requires_grad:
                raise Mismatch(f"{label}: vs or pg_advantages carry gradient (compute them under torch.no_grad())")
            if modified(out, originals):
                raise Mismatch(f"{label}: the input tensors were modified")

        # log π, the values and the bootstrap value require grad, as the learner's do
        tensors = tuple(Tensor(a, requires_grad=j in (1, 4, 5)) for j, a in enumerate(args))
        cases.append(Case(label, (*tensors, clip_rho, clip_pg_rho, lam), check, report=tuple(range(6))))
    return cases


# --------------------------------------------------------------------------- impala_loss


def loss_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(40):
        T, B = int(rng.choice([1, int(rng.integers(2, 33))])), int(rng.integers(1, 9))
        lp = -rng.exponential(size=(T, B))
        entropy = rng.uniform(0.0, 0.7, size=(T, B))
        values = rng.normal(scale=5.0, size=(T, B))
        vs = values + rng.normal(scale=2.0, size=(T, B))
        adv = rng.normal(scale=float(rng.choice([0.5, 5.0])), size=(T, B))
        value_coef = float(rng.choice([0.0, 0.25, 0.5, 1.0]))
        entropy_coef = float(rng.choice([0.0, 0.01, 0.1]))
        f = [_float32(x) for x in (lp, entropy, values, vs, adv)]
        N = T * B
        want = (-(f[0] * f[4]).mean() + value_coef * 0.5 * ((f[3] - f[2]) ** 2).mean()
                - entropy_coef * f[1].mean())
        want_grads = [-f[4] / N, np.full((T, B), -entropy_coef / N), -value_coef * (f[3] - f[2]) / N]
        label = (f"a random batch ([T, B] = [{T}, {B}], value_coef={value_coef:g}, entropy_coef={entropy_coef:g})")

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
    GradedQuestion("test_importance_weights", "importance_weights", weights_cases,
                   visible=checks.check_importance_weights),
    GradedQuestion("test_vtrace", "vtrace", vtrace_cases,
                   helpers=("importance_weights=rlcourse.impala:importance_weights",), visible=checks.check_vtrace),
    GradedQuestion("test_impala_loss", "impala_loss", loss_cases, visible=checks.check_impala_loss),
]
