"""Lesson 09's questions (autograder/lessons/09_impala.py): the correct variants pass the visible checks and the
hidden cases, each typical mistake fails both with its hint (tests/_lesson_checks.py); the checks' double sum is
the reference's V-trace, c̄ included; the grader reads tensors, inputs and gradients back."""

from __future__ import annotations

import ast
import runpy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from _lesson_checks import Wrong, _stub, lesson_tests, questions

from autograder.hardened import score_question
from autograder.hidden import run_cases
from autograder.spec import Case, Output, TensorValue, draw_cases
from rlcourse import impala
from rlcourse.checks import lesson09 as checks

LESSON = "09_impala"
QUESTION_FILE = Path(__file__).resolve().parents[1] / "autograder" / "lessons" / f"{LESSON}.py"
SPEC = runpy.run_path(str(QUESTION_FILE))


# --- importance_weights ----------------------------------------------------------------------------
def weights_log_space(behaviour_log_probs, target_log_probs, clip=1.0):
    """Correct: truncate in log space, then exponentiate (float64)."""
    with torch.no_grad():
        log_ratio = target_log_probs.double() - behaviour_log_probs.double()
        return (log_ratio if clip is None else torch.minimum(log_ratio, torch.tensor(np.log(clip)))).exp()


def weights_minimum(behaviour_log_probs, target_log_probs, clip=1.0):
    """Correct: torch.minimum with a full tensor, detached at the end."""
    ratio = torch.exp(target_log_probs - behaviour_log_probs)
    return (ratio if clip is None else torch.minimum(ratio, torch.full_like(ratio, clip))).detach()


def weights_in_place(behaviour_log_probs, target_log_probs, clip=1.0):
    with torch.no_grad():
        target_log_probs.sub_(behaviour_log_probs).exp_()
        return target_log_probs.clone() if clip is None else target_log_probs.clamp(max=clip)


def weights_with_grad(behaviour_log_probs, target_log_probs, clip=1.0):
    ratio = torch.exp(target_log_probs - behaviour_log_probs)
    return ratio if clip is None else ratio.clamp(max=clip)


# --- vtrace -----------------------------------------------------------------------------------------
def vtrace_float64_loop(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value,
                        clip_rho=1.0, clip_pg_rho=1.0, lam=1.0, clip_c=1.0, forward=False):
    """Correct: the backward recursion in float64, on detached inputs, step by step (``forward``: the
    mistake of summing the past instead of the future)."""
    log_mu, log_pi, r, g, v, boot = (x.detach().double() for x in (behaviour_log_probs, target_log_probs, rewards,
                                                                    discounts, values, bootstrap_value))
    ratio = torch.exp(log_pi - log_mu)
    rho, c, vs = ratio.clamp(max=clip_rho), lam * ratio.clamp(max=clip_c), torch.empty_like(v)
    if forward:
        acc, next_v = torch.zeros_like(boot), torch.cat([v[1:], boot[None]])
        for t in range(len(v)):
            acc = rho[t] * (r[t] + g[t] * next_v[t] - v[t]) + g[t] * c[t] * acc
            vs[t] = v[t] + acc
    else:
        next_vs, next_v = boot, boot
        for t in reversed(range(len(v))):
            vs[t] = v[t] + rho[t] * (r[t] + g[t] * next_v - v[t]) + g[t] * c[t] * (next_vs - next_v)
            next_vs, next_v = vs[t], v[t]
    return vs, ratio.clamp(max=clip_pg_rho) * (r + g * torch.cat([vs[1:], boot[None]]) - v)


def vtrace_with_grad(*args, **kwargs):
    vs, adv = impala.vtrace(*args, **kwargs)
    return vs + 0 * args[4], adv


def vtrace_in_place(behaviour_log_probs, target_log_probs, rewards, discounts, *args, **kwargs):
    out = impala.vtrace(behaviour_log_probs, target_log_probs, rewards, discounts, *args, **kwargs)
    with torch.no_grad():
        rewards.mul_(1.0)
        discounts.clamp_(max=0.5)
    return out


def vtrace_one_tensor(*args, **kwargs):
    return impala.vtrace(*args, **kwargs)[0]


def test_double_sum_is_the_reference_vtrace():
    """vtrace_double_sum, the visible checks' V-trace, agrees with rlcourse.impala.vtrace on random traces, also
    with c̄ ≠ 1 (0.5 and 2)."""
    for seed in range(5):
        case = checks._vtrace_case(9, 3, seed, 0.2, 0.9)
        for clip_rho, clip_pg_rho, lam, clip_c in [(1.0, 1.0, 1.0, 1.0), (0.5, 2.0, 0.7, 1.0), (3.0, 1.0, 0.0, 1.0),
                                                   (1.0, 1.0, 0.9, 0.5), (3.0, 0.8, 1.0, 2.0), (0.7, 1.5, 0.8, 2.0)]:
            want = impala.vtrace(*(torch.as_tensor(v, dtype=torch.float32) for v in case.values()), clip_rho,
                                 clip_pg_rho, lam, clip_c=clip_c)
            got = checks.vtrace_double_sum(**case, clip_rho=clip_rho, clip_pg_rho=clip_pg_rho, lam=lam, clip_c=clip_c)
            for g, w in zip(got, want, strict=True):
                np.testing.assert_allclose(g, w.numpy(), rtol=1e-5, atol=1e-5)
    case = checks._vtrace_case(9, 3, 0, 0.2, 0.9)  # and c̄ matters on these traces
    assert not np.allclose(checks.vtrace_double_sum(**case, clip_c=0.5)[0], checks.vtrace_double_sum(**case)[0])


# --- impala_loss -------------------------------------------------------------------------------------
def loss_mse(target_log_probs, entropy, values, vs, pg_advantages, value_coef=0.5, entropy_coef=0.01):
    """Correct: F.mse_loss and a sum divided by N, in float64."""
    n = values.numel()
    policy_loss = -(target_log_probs.double() * pg_advantages.detach().double()).sum() / n
    value_loss = 0.5 * torch.nn.functional.mse_loss(values.double(), vs.detach().double())
    return policy_loss + value_coef * value_loss - entropy_coef * entropy.double().sum() / n


def test_the_reference_loss_gives_the_worked_examples():
    for example in SPEC["LOSS"]:
        assert float(impala.impala_loss(*example.args).detach()) == pytest.approx(example.expected)


CORRECT = {
    "importance_weights": [impala.importance_weights, weights_log_space, weights_minimum],
    "vtrace": [impala.vtrace, vtrace_float64_loop, SPEC["_variant"]()],  # the last: the checks' double sum
    "impala_loss": [impala.impala_loss, SPEC["_loss_variant"](), loss_mse],
}
WRONG = {
    "importance_weights": [
        Wrong(lambda m, p, clip=1.0: torch.clamp(torch.exp(p - m), max=clip).detach(), ["clip=None", "no truncation"]),
        Wrong(lambda m, p, clip=1.0: (p.exp() / m.exp()).detach().clamp(max=clip if clip else float("inf")),
              ["NaN", "exp(log π − log μ)"]),
        Wrong(weights_with_grad, ["carry gradient", "torch.no_grad()"]),
        Wrong(weights_in_place, ["modified its input target_log_probs"]),
    ],
    "vtrace": [
        Wrong(lambda *args, **kwargs: vtrace_float64_loop(*args, **kwargs, forward=True),
              ["from the last step backwards"]),
        Wrong(vtrace_with_grad, ["carry gradient", "torch.no_grad()"]),
        Wrong(vtrace_in_place, ["modified its input discounts"]),
        Wrong(vtrace_one_tensor, ["expected a pair (vs, pg_advantages)"]),
        Wrong(lambda *args, **kwargs: tuple(x.reshape(-1) for x in impala.vtrace(*args, **kwargs)),
              ["shape", "[T, B]"]),
        Wrong(lambda m, p, r, d, v, b, clip_rho=1.0, clip_pg_rho=1.0, lam=1.0, clip_c=1.0: impala.vtrace(
            m, p, r, d, v, b, clip_rho, clip_pg_rho, lam), ["truncated at clip_c", "λ·min(c̄, π/μ)"]),  # c̄ ignored
    ],
    "impala_loss": [
        Wrong(SPEC["_loss_variant"](detach=False), ["sends gradient into", "detach"]),
        Wrong(lambda *args, **kwargs: float(impala.impala_loss(*args, **kwargs).detach()),
              ["scalar torch tensor", "not .item()"]),
        Wrong(lambda lp, h, v, *args: impala.impala_loss(lp, h, v.detach(), *args), ["no gradient reached values"]),
        Wrong(lambda lp, h, v, vs, adv, value_coef=0.5, entropy_coef=0.01: -(lp * adv.detach()) + value_coef * 0.5 * (
            vs.detach() - v) ** 2 - entropy_coef * h, ["scalar torch tensor"]),  # the loss of each step
    ],
}

(test_correct_answers_pass, test_mistakes_fail_with_their_hints, test_declared_mistakes_fail,
 test_notebook_answer_passes_and_stub_fails) = lesson_tests(LESSON, CORRECT, WRONG)


def test_visible_checks_do_not_use_the_reference():
    """rlcourse.impala, the reference, is imported only by the hidden cases' functions."""
    for path in (Path(checks.__file__), QUESTION_FILE):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        users = {getattr(top, "name", "") for top in tree.body for node in ast.walk(top)
                 if isinstance(node, (ast.Import, ast.ImportFrom)) and "impala" in ast.unparse(node)}
        assert users <= {"weights_cases", "vtrace_cases"}, (path, users)


# --- the hidden grading spec, in-process -----------------------------------------------------------
@pytest.fixture(scope="module", params=["tests-a", "tests-b"])
def spec(request) -> dict[str, tuple[Any, list[Case]]]:
    """The hidden cases as two course secrets draw them."""
    return {f: (q, draw_cases(q, request.param, LESSON)) for f, q in questions(LESSON).items()}


def _outputs(spec, function: str, fn) -> Output:
    """What the sandbox sends back for the first hidden case of a question."""
    question, cases = spec[function]
    seen: list[Output] = []
    c = cases[0]
    run_cases(question, {function: fn}, [Case(c.label, c.args, lambda case, out: seen.append(out), c.kwargs, c.repeat,
                                              c.report, c.grads)])
    return seen[0]


def test_spec_grades_the_notebook_functions_and_reads_tensors_back(spec):
    """No wrapper in the notebook: the grader calls the three functions on float32 tensors and reads back the
    results' values and requires_grad, vtrace's inputs after the call and the loss's gradients into its inputs."""
    assert [(q.function, q.reference_name) for q, _ in spec.values()] == [
        (name, name) for name in ("importance_weights", "vtrace", "impala_loss")]
    weights = _outputs(spec, "importance_weights", impala.importance_weights).returns[0]
    assert isinstance(weights, TensorValue) and weights.dtype == "float32" and not weights.requires_grad
    assert _outputs(spec, "importance_weights", weights_with_grad).returns[0].requires_grad

    out = _outputs(spec, "vtrace", impala.vtrace)
    vs, adv = out.returns[0]
    assert not vs.requires_grad and not adv.requires_grad and len(out.after) == 6
    assert [t.requires_grad for t in out.after] == [False, True, False, False, True, True]
    assert _outputs(spec, "vtrace", vtrace_in_place).after[3].array.max() <= 0.5  # the discounts, clamped in place
    assert not isinstance(_outputs(spec, "vtrace", vtrace_one_tensor).returns[0], list)

    out = _outputs(spec, "impala_loss", impala.impala_loss)
    adv_in = spec["impala_loss"][1][0].args[4]  # a Tensor, sent as float32
    assert out.returns[0].array.shape == () and len(out.grads) == 5
    f32 = np.asarray(adv_in.values, dtype=np.float32).astype(np.float64)
    assert np.allclose(out.grads[0].array, -f32 / np.size(adv_in.values), atol=1e-7)
    assert out.grads[3] is None and out.grads[4] is None
    leaky = _outputs(spec, "impala_loss", SPEC["_loss_variant"](detach=False))
    assert leaky.grads[4] is not None and leaky.grads[4].array.any()


def test_spec_grades_vtrace_with_rlcourse_weights(spec):
    """While vtrace runs on the hidden inputs, the notebook's importance_weights is rlcourse's, so a wrong helper
    costs only its own question (the harness swaps it in; run_cases does the same)."""
    question, cases = spec["vtrace"]
    assert question.helpers == ("importance_weights=rlcourse.impala:importance_weights",)
    assert run_cases(question, {"vtrace": impala.vtrace, "importance_weights": _stub}, cases) == []


def test_spec_rejects_inputs_sent_back_and_fake_values(spec):
    for function, fn in (("importance_weights", lambda m, p, c=1.0: p.detach()),
                         ("vtrace", lambda *a, **k: (a[4].detach(), a[2])),
                         ("impala_loss", lambda *a, **k: torch.zeros(()))):
        question, cases = spec[function]
        assert run_cases(question, {function: fn}, cases) != []
        fake = {k: {"returns": [{"__reject__": "numpy.ndarray subclass"}], "after": [], "error": None}
                for k in range(len(cases))}
        assert score_question(question, cases, fake) != []
