"""The visible checks of lesson 09 accept the reference and correct variants and reject plausible
mistakes with a message that names the likely cause; the
hidden grading spec (autograder/lessons/09_impala.py) accepts the same correct functions and
rejects the same mistakes on its own inputs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from _lesson_checks import _rejects, _stub

from autograder.hidden import run_cases
from autograder.spec import Case, Output, TensorValue, draw_cases, load_spec
from rlcourse import impala
from rlcourse.checks import lesson09 as checks

SPEC = Path(__file__).resolve().parents[1] / "autograder" / "lessons" / "09_impala.py"


# --- importance_weights --------------------------------------------------------------------------


def weights_log_space(behaviour_log_probs, target_log_probs, clip=1.0):
    """Correct: truncate in log space, then exponentiate (float64)."""
    with torch.no_grad():
        log_ratio = target_log_probs.double() - behaviour_log_probs.double()
        if clip is not None:
            log_ratio = torch.minimum(log_ratio, torch.tensor(float(np.log(clip)), dtype=torch.float64))
        return log_ratio.exp()


def weights_minimum(behaviour_log_probs, target_log_probs, clip=1.0):
    """Correct: torch.minimum with a full tensor, detached at the end."""
    ratio = torch.exp(target_log_probs - behaviour_log_probs)
    if clip is not None:
        ratio = torch.minimum(ratio, torch.full_like(ratio, clip))
    return ratio.detach()


def weights_inverted(behaviour_log_probs, target_log_probs, clip=1.0):
    return impala.importance_weights(target_log_probs, behaviour_log_probs, clip)


def weights_max(behaviour_log_probs, target_log_probs, clip=1.0):
    ratio = impala.importance_weights(behaviour_log_probs, target_log_probs, None)
    return ratio if clip is None else torch.clamp(ratio, min=clip)


def weights_fixed_clip(behaviour_log_probs, target_log_probs, clip=1.0):
    return impala.importance_weights(behaviour_log_probs, target_log_probs, 1.0)


def weights_none_fails(behaviour_log_probs, target_log_probs, clip=1.0):
    return torch.clamp(torch.exp(target_log_probs - behaviour_log_probs), max=clip).detach()


def weights_unstable(behaviour_log_probs, target_log_probs, clip=1.0):
    with torch.no_grad():
        ratio = target_log_probs.exp() / behaviour_log_probs.exp()
        return ratio if clip is None else ratio.clamp(max=clip)


def weights_with_grad(behaviour_log_probs, target_log_probs, clip=1.0):
    ratio = torch.exp(target_log_probs - behaviour_log_probs)
    return ratio if clip is None else ratio.clamp(max=clip)


def weights_in_place(behaviour_log_probs, target_log_probs, clip=1.0):
    with torch.no_grad():
        target_log_probs.sub_(behaviour_log_probs).exp_()
        return target_log_probs.clone() if clip is None else target_log_probs.clamp(max=clip)


def weights_log(behaviour_log_probs, target_log_probs, clip=1.0):
    with torch.no_grad():
        log_ratio = target_log_probs - behaviour_log_probs
        return log_ratio if clip is None else log_ratio.clamp(max=float(np.log(clip)))


@pytest.mark.parametrize("fn", [impala.importance_weights, weights_log_space, weights_minimum])
def test_weights_check_accepts_correct_implementations(fn, capsys):
    checks.check_importance_weights(fn)
    assert capsys.readouterr().out.startswith("✔ importance_weights")


@pytest.mark.parametrize("fn, words", [
    (_stub, ["importance_weights is not implemented"]),
    (weights_inverted, ["upside down", "TARGET"]),
    (weights_max, ["SMALLER"]),
    (weights_fixed_clip, ["clip argument"]),
    (weights_none_fails, ["clip=None", "no truncation"]),
    (weights_unstable, ["NaN", "exp(log π − log μ)"]),
    (weights_with_grad, ["carry gradient", "torch.no_grad()"]),
    (weights_in_place, ["modified its input target_log_probs"]),
    (weights_log, ["not their logarithm"]),
])
def test_weights_check_rejects_mistakes(fn, words):
    _rejects(checks.check_importance_weights, fn, words)


# --- vtrace --------------------------------------------------------------------------------------


def _ref(*args, **kwargs):
    return impala.vtrace(*args, **kwargs)


def vtrace_float64_loop(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value,
                        clip_rho=1.0, clip_pg_rho=1.0, lam=1.0):
    """Correct: the backward recursion in float64, on detached inputs, step by step."""
    log_mu, log_pi, r, g, v = (x.detach().double() for x in (behaviour_log_probs, target_log_probs, rewards,
                                                              discounts, values))
    boot = bootstrap_value.detach().double()
    ratio = torch.exp(log_pi - log_mu)
    rho, c = ratio.clamp(max=clip_rho), lam * ratio.clamp(max=1.0)
    T = v.shape[0]
    vs = torch.empty_like(v)
    next_vs, next_v = boot, boot
    for t in reversed(range(T)):
        vs[t] = v[t] + rho[t] * (r[t] + g[t] * next_v - v[t]) + g[t] * c[t] * (next_vs - next_v)
        next_vs, next_v = vs[t], v[t]
    after = torch.cat([vs[1:], boot[None]])
    return vs, ratio.clamp(max=clip_pg_rho) * (r + g * after - v)


def vtrace_from_checks(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value,
                       clip_rho=1.0, clip_pg_rho=1.0, lam=1.0):
    """Correct: the checks' double sum, as torch tensors."""
    vs, adv = checks.vtrace_double_sum(*(x.detach().numpy() for x in (behaviour_log_probs, target_log_probs, rewards,
                                                                      discounts, values, bootstrap_value)),
                                       clip_rho, clip_pg_rho, lam)
    return torch.as_tensor(vs, dtype=torch.float32), torch.as_tensor(adv, dtype=torch.float32)


def _variant(**switches):
    def fn(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value, clip_rho=1.0,
           clip_pg_rho=1.0, lam=1.0):
        args = [x.detach().numpy() for x in (behaviour_log_probs, target_log_probs, rewards, discounts, values,
                                             bootstrap_value)]
        kwargs = dict(clip_rho=clip_rho, clip_pg_rho=clip_pg_rho, lam=lam)
        kwargs.update({k: v(kwargs) if callable(v) else v for k, v in switches.items()})
        vs, adv = checks.vtrace_double_sum(*args, **kwargs)
        return torch.as_tensor(vs, dtype=torch.float32), torch.as_tensor(adv, dtype=torch.float32)

    return fn


def vtrace_no_bootstrap(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value,
                        clip_rho=1.0, clip_pg_rho=1.0, lam=1.0):
    return _ref(behaviour_log_probs, target_log_probs, rewards, discounts, values, torch.zeros_like(bootstrap_value),
                clip_rho, clip_pg_rho, lam)


def vtrace_with_grad(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value,
                     clip_rho=1.0, clip_pg_rho=1.0, lam=1.0):
    vs, adv = _ref(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value, clip_rho,
                   clip_pg_rho, lam)
    return vs + 0 * values, adv


def vtrace_in_place(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value,
                    clip_rho=1.0, clip_pg_rho=1.0, lam=1.0):
    vs, adv = _ref(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value, clip_rho,
                   clip_pg_rho, lam)
    with torch.no_grad():
        rewards.mul_(1.0)
        rewards.add_(0.0)
        discounts.clamp_(max=0.5)
    return vs, adv


def vtrace_one_tensor(*args, **kwargs):
    return _ref(*args, **kwargs)[0]


def vtrace_flat(*args, **kwargs):
    vs, adv = _ref(*args, **kwargs)
    return vs.reshape(-1), adv.reshape(-1)


def vtrace_forward(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value,
                   clip_rho=1.0, clip_pg_rho=1.0, lam=1.0):
    with torch.no_grad():
        ratio = torch.exp(target_log_probs - behaviour_log_probs)
        rho, c = ratio.clamp(max=clip_rho), lam * ratio.clamp(max=1.0)
        next_values = torch.cat([values[1:], bootstrap_value[None]])
        deltas = rho * (rewards + discounts * next_values - values)
        acc, out = torch.zeros_like(bootstrap_value), torch.empty_like(values)
        for t in range(len(values)):  # forward: sums the past, not the future
            acc = deltas[t] + discounts[t] * c[t] * acc
            out[t] = values[t] + acc
        after = torch.cat([out[1:], bootstrap_value[None]])
        return out, ratio.clamp(max=clip_pg_rho) * (rewards + discounts * after - values)


@pytest.mark.parametrize("fn", [impala.vtrace, vtrace_float64_loop, vtrace_from_checks])
def test_vtrace_check_accepts_correct_implementations(fn, capsys):
    checks.check_vtrace(fn)
    assert capsys.readouterr().out.startswith("✔ vtrace")


VTRACE_MISTAKES = [
    (_variant(invert=True), ["upside down"]),
    (_variant(return_corrections=True), ["v_s − V(x_s), the correction"]),
    (_variant(discount_in_trace=False), ["missing the discount", "cuts the trace"]),
    (_variant(lambda_on_rho=True), ["not in ρ_t"]),
    (_variant(lam=1.0), ["multiply the truncated ratio by lam"]),
    (_variant(clip_c=lambda kw: kw["clip_rho"]), ["c̄ = 1, not at clip_rho"]),
    (_variant(truncate_delta=False), ["not the raw ratio"]),
    (_variant(pg_next="values"), ["v_{s+1}, not from V(x_{s+1})"]),
    (_variant(pg_clip="rho"), ["its own threshold"]),
    (_variant(pg_clip=None), ["weighted by ρ^pg_s"]),
    (vtrace_no_bootstrap, ["bootstrap_value = V(x_T)"]),
    (vtrace_forward, ["vs", "from the last step backwards"]),
]


@pytest.mark.parametrize("fn, words", [
    (_stub, ["vtrace is not implemented"]),
    *VTRACE_MISTAKES,
    (vtrace_with_grad, ["carry gradient", "torch.no_grad()"]),
    (vtrace_in_place, ["modified its input discounts"]),
    (vtrace_one_tensor, ["expected a pair (vs, pg_advantages)"]),
    (vtrace_flat, ["shape", "[T, B]"]),
])
def test_vtrace_check_rejects_mistakes(fn, words):
    _rejects(checks.check_vtrace, fn, words)


def test_double_sum_matches_the_reference_on_random_traces():
    for seed in range(5):
        case = checks._vtrace_case(9, 3, seed, 0.2, 0.9)
        for clip_rho, clip_pg_rho, lam in [(1.0, 1.0, 1.0), (0.5, 2.0, 0.7), (3.0, 1.0, 0.0)]:
            want = impala.vtrace(*(torch.as_tensor(v, dtype=torch.float32) for v in case.values()), clip_rho,
                                 clip_pg_rho, lam)
            got = checks.vtrace_double_sum(**case, clip_rho=clip_rho, clip_pg_rho=clip_pg_rho, lam=lam)
            for g, w in zip(got, want, strict=True):
                np.testing.assert_allclose(g, w.numpy(), rtol=1e-5, atol=1e-5)


# --- impala_loss ---------------------------------------------------------------------------------


def loss_ref(target_log_probs, entropy, values, vs, pg_advantages, value_coef=0.5, entropy_coef=0.01):
    """Correct: as rlcourse.impala.IMPALALearner.update combines its terms."""
    policy_loss = -(target_log_probs * pg_advantages.detach()).mean()
    value_loss = 0.5 * ((vs.detach() - values) ** 2).mean()
    return policy_loss + value_coef * value_loss - entropy_coef * entropy.mean()


def loss_mse(target_log_probs, entropy, values, vs, pg_advantages, value_coef=0.5, entropy_coef=0.01):
    """Correct: F.mse_loss and a sum divided by N, in float64."""
    n = values.numel()
    policy_loss = -(target_log_probs.double() * pg_advantages.detach().double()).sum() / n
    value_loss = 0.5 * torch.nn.functional.mse_loss(values.double(), vs.detach().double())
    return policy_loss + value_coef * value_loss - entropy_coef * entropy.double().sum() / n


def _loss_variant(policy=-1.0, value_half=0.5, entropy_sign=-1.0, reduce="mean", detach=True, coef=True):
    def fn(target_log_probs, entropy, values, vs, pg_advantages, value_coef=0.5, entropy_coef=0.01):
        red = torch.mean if reduce == "mean" else torch.sum
        a, v = (pg_advantages.detach(), vs.detach()) if detach else (pg_advantages, vs)
        c = value_coef if coef else 1.0
        return (policy * red(target_log_probs * a) + c * value_half * red((v - values) ** 2)
                + entropy_sign * entropy_coef * red(entropy))

    return fn


def loss_float(*args, **kwargs):
    return float(loss_ref(*args, **kwargs).detach())


def loss_values_detached(target_log_probs, entropy, values, vs, pg_advantages, value_coef=0.5, entropy_coef=0.01):
    return loss_ref(target_log_probs, entropy, values.detach(), vs, pg_advantages, value_coef, entropy_coef)


def loss_per_step(target_log_probs, entropy, values, vs, pg_advantages, value_coef=0.5, entropy_coef=0.01):
    return (-(target_log_probs * pg_advantages.detach()) + value_coef * 0.5 * (vs.detach() - values) ** 2
            - entropy_coef * entropy)


@pytest.mark.parametrize("fn", [loss_ref, loss_mse])
def test_loss_check_accepts_correct_implementations(fn, capsys):
    checks.check_impala_loss(fn)
    assert capsys.readouterr().out.startswith("✔ impala_loss")


LOSS_MISTAKES = [
    (_loss_variant(policy=1.0), ["wrong sign", "−mean(log π·A)"]),
    (_loss_variant(entropy_sign=1.0), ["SUBTRACTED"]),
    (_loss_variant(value_half=1.0), ["left out the ½"]),
    (_loss_variant(reduce="sum"), ["do not sum"]),
    (_loss_variant(coef=False), ["value_coef weights the value loss"]),
    (_loss_variant(detach=False), ["sends gradient into", "detach"]),
    (loss_float, ["scalar torch tensor", "not .item()"]),
    (loss_values_detached, ["no gradient reached values"]),
    (loss_per_step, ["scalar torch tensor"]),
]


@pytest.mark.parametrize("fn, words", [(_stub, ["impala_loss is not implemented"]), *LOSS_MISTAKES])
def test_loss_check_rejects_mistakes(fn, words):
    _rejects(checks.check_impala_loss, fn, words)


def test_loss_example_matches_the_learner_formula():
    ex = {k: torch.tensor(v) for k, v in checks.LOSS_EXAMPLE.items()}
    assert float(loss_ref(*ex.values(), 0.25, 0.01)) == pytest.approx(0.307)
    assert float(loss_ref(*ex.values(), 1.0, 0.1)) == pytest.approx(0.82)


# --- the checks are written without the reference -----------------------------------------------


def test_checks_do_not_use_the_reference():
    import ast

    tree = ast.parse(Path(checks.__file__).read_text(encoding="utf-8"))
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    imported |= {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    assert not any("impala" in (name or "") for name in imported), imported
    assert not any(isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "impala"
                   for node in ast.walk(tree))


# --- the hidden grading spec, in-process -------------------------------------------------------


@pytest.fixture(scope="module", params=["tests-a", "tests-b"])
def spec(request) -> dict[str, tuple[Any, list[Case]]]:
    """The hidden cases as two course secrets draw them (each mistake must fail both)."""
    return {q.grade_id: (q, draw_cases(q, request.param, "09_impala")) for q in load_spec(SPEC)}


def _grade(spec, grade_id: str, **functions) -> list[str]:
    """Run the notebook's functions on the spec's hidden cases in process, as the sandbox runs
    them (tensors, gradients and the inputs after the call crossing as data), and score them
    (run_cases points the question's helpers at rlcourse, as the harness does)."""
    question, cases = spec[grade_id]
    namespace: dict[str, Any] = {"importance_weights": impala.importance_weights, "vtrace": impala.vtrace,
                                 "impala_loss": loss_ref, **functions}
    return run_cases(question, namespace, cases)


def _outputs(spec, grade_id: str, fn, count: int = 1) -> list[Output]:
    """What the sandbox sends back for the first ``count`` hidden cases of a question."""
    question, cases = spec[grade_id]
    seen: list[Output] = []
    keep = [Case(c.label, c.args, lambda case, out: seen.append(out), c.kwargs, c.repeat, c.report, c.grads)
            for c in cases[:count]]
    run_cases(question, {question.function: fn}, keep)
    return seen


def test_spec_grades_the_notebook_functions_and_reads_tensors_back(spec):
    """No wrapper in the notebook: the grader calls the three functions on float32 tensors and
    reads back the results' values and requires_grad, vtrace's inputs after the call and the
    loss's gradients into each of its five inputs."""
    assert [(q.function, q.reference_name) for q, _ in spec.values()] == [
        (name, name) for name in ("importance_weights", "vtrace", "impala_loss")]
    weights = _outputs(spec, "test_importance_weights", impala.importance_weights)[0].returns[0]
    assert isinstance(weights, TensorValue) and weights.dtype == "float32" and not weights.requires_grad
    assert _outputs(spec, "test_importance_weights", weights_with_grad)[0].returns[0].requires_grad

    out = _outputs(spec, "test_vtrace", impala.vtrace)[0]
    vs, adv = out.returns[0]
    assert not vs.requires_grad and not adv.requires_grad and len(out.after) == 6
    assert [t.requires_grad for t in out.after] == [False, True, False, False, True, True]
    changed = _outputs(spec, "test_vtrace", vtrace_in_place)[0]
    assert changed.after[3].array.max() <= 0.5  # the discounts, clamped in place, come back so
    assert not isinstance(_outputs(spec, "test_vtrace", vtrace_one_tensor)[0].returns[0], list)

    _, cases = spec["test_impala_loss"]
    out = _outputs(spec, "test_impala_loss", loss_ref)[0]
    adv_in = cases[0].args[4]  # a Tensor, sent as float32
    assert out.returns[0].array.shape == () and len(out.grads) == 5
    assert np.allclose(out.grads[0].array, -_f32(adv_in.values) / np.size(adv_in.values), atol=1e-7)
    assert out.grads[3] is None and out.grads[4] is None
    leaky = _outputs(spec, "test_impala_loss", _loss_variant(detach=False))[0]
    assert leaky.grads[4] is not None and leaky.grads[4].array.any()


def _f32(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float64)


@pytest.mark.parametrize("grade_id, functions", [
    ("test_importance_weights", {}),
    ("test_importance_weights", {"importance_weights": weights_log_space}),
    ("test_importance_weights", {"importance_weights": weights_minimum}),
    ("test_vtrace", {}),
    ("test_vtrace", {"vtrace": vtrace_float64_loop}),
    ("test_impala_loss", {}),
    ("test_impala_loss", {"impala_loss": loss_mse}),
])
def test_spec_accepts_correct_implementations(spec, grade_id, functions):
    assert _grade(spec, grade_id, **functions) == []


def test_spec_grades_vtrace_with_rlcourse_weights(spec):
    """While vtrace runs on the hidden inputs, the notebook's importance_weights is rlcourse's, so a
    wrong helper costs only its own question (the harness swaps it in; _grade does the same)."""
    question, _ = spec["test_vtrace"]
    assert question.helpers == ("importance_weights=rlcourse.impala:importance_weights",)
    assert _grade(spec, "test_vtrace", importance_weights=_stub) == []


@pytest.mark.parametrize("grade_id, functions", [
    ("test_importance_weights", {"importance_weights": _stub}),
    ("test_importance_weights", {"importance_weights": weights_inverted}),
    ("test_importance_weights", {"importance_weights": weights_max}),
    ("test_importance_weights", {"importance_weights": weights_fixed_clip}),
    ("test_importance_weights", {"importance_weights": weights_none_fails}),
    ("test_importance_weights", {"importance_weights": weights_unstable}),
    ("test_importance_weights", {"importance_weights": weights_with_grad}),
    ("test_importance_weights", {"importance_weights": weights_log}),
    ("test_importance_weights", {"importance_weights": weights_in_place}),
    ("test_vtrace", {"vtrace": _stub}),
    *[("test_vtrace", {"vtrace": fn}) for fn, _ in VTRACE_MISTAKES],
    ("test_vtrace", {"vtrace": vtrace_with_grad}),
    ("test_vtrace", {"vtrace": vtrace_in_place}),
    ("test_vtrace", {"vtrace": vtrace_one_tensor}),
    ("test_vtrace", {"vtrace": vtrace_flat}),
    ("test_impala_loss", {"impala_loss": _stub}),
    *[("test_impala_loss", {"impala_loss": fn}) for fn, _ in LOSS_MISTAKES],
])
def test_spec_rejects_mistakes(spec, grade_id, functions):
    assert _grade(spec, grade_id, **functions) != []


def test_spec_rejects_inputs_sent_back_and_fake_values(spec):
    from autograder.hardened import score_question

    assert _grade(spec, "test_importance_weights", importance_weights=lambda m, p, c=1.0: p.detach()) != []
    assert _grade(spec, "test_vtrace", vtrace=lambda *a, **k: (a[4].detach(), a[2])) != []
    assert _grade(spec, "test_impala_loss", impala_loss=lambda *a, **k: torch.zeros(())) != []
    for grade_id in ("test_importance_weights", "test_vtrace", "test_impala_loss"):
        question, cases = spec[grade_id]
        fake = {k: {"returns": [{"__reject__": "numpy.ndarray subclass"}], "after": [], "error": None}
                for k in range(len(cases))}
        assert score_question(question, cases, fake) != []
