"""The visible checks of lesson 10 accept the reference and correct variants and reject plausible
mistakes with a message that names the cause; the closed forms and the slow loop agree with
rlcourse.bcq; the grading spec passes the reference, called as the sandbox calls it, and fails
the mistakes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from _lesson_checks import _rejects, _stub
from torch.distributions import Normal, kl_divergence

from autograder.hidden import run_cases
from autograder.spec import Case, Output, Tensor, TensorValue, draw_cases, find_spec, load_spec
from rlcourse.bcq import bcq_target, perturb_actions, vae_loss
from rlcourse.checks import lesson10 as checks

# --- perturb_actions -------------------------------------------------------------------------------


def perturb_where(actions, raw_perturbation, phi):
    """Correct: bounds by hand with torch.where."""
    x = actions + phi * torch.tanh(raw_perturbation)
    x = torch.where(x > 1.0, torch.ones_like(x), x)
    return torch.where(x < -1.0, -torch.ones_like(x), x)


def perturb_min_max(actions, raw_perturbation, phi):
    """Correct: torch.minimum / torch.maximum and a float64 detour."""
    x = actions.double() + phi * raw_perturbation.double().tanh()
    return torch.maximum(torch.minimum(x, torch.tensor(1.0, dtype=x.dtype)), torch.tensor(-1.0, dtype=x.dtype))


def perturb_no_tanh(actions, raw_perturbation, phi):
    return (actions + phi * raw_perturbation).clamp(-1, 1)


def perturb_clip_raw(actions, raw_perturbation, phi):
    return (actions + raw_perturbation.clamp(-phi, phi)).clamp(-1, 1)


def perturb_no_clip(actions, raw_perturbation, phi):
    return actions + phi * torch.tanh(raw_perturbation)


def perturb_no_phi(actions, raw_perturbation, phi):
    return (actions + torch.tanh(raw_perturbation)).clamp(-1, 1)


def perturb_only_xi(actions, raw_perturbation, phi):
    return phi * torch.tanh(raw_perturbation)


def perturb_tanh_of_sum(actions, raw_perturbation, phi):
    return (phi * torch.tanh(actions + raw_perturbation)).clamp(-1, 1)


def perturb_detached(actions, raw_perturbation, phi):
    return perturb_actions(actions, raw_perturbation.detach(), phi)


def perturb_in_place(actions, raw_perturbation, phi):
    actions += phi * torch.tanh(raw_perturbation)
    return actions.clamp(-1, 1)


def perturb_numpy(actions, raw_perturbation, phi):
    return checks.perturb_np(actions.detach().numpy(), raw_perturbation.detach().numpy(), phi)


def perturb_flattens(actions, raw_perturbation, phi):
    return perturb_actions(actions.reshape(-1, actions.shape[-1]), raw_perturbation.reshape(-1, actions.shape[-1]),
                           phi)


@pytest.mark.parametrize("fn", [perturb_actions, perturb_where, perturb_min_max])
def test_perturb_check_accepts_correct_implementations(fn, capsys):
    checks.check_perturb_actions(fn)
    assert capsys.readouterr().out.startswith("✔ perturb_actions")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["perturb_actions is not implemented"]),
        (perturb_no_tanh, ["not bounded by tanh"]),
        (perturb_clip_raw, ["clips the raw output", "Φ·tanh(raw)"]),
        (perturb_no_clip, ["leaves the action box", "clamp"]),
        (perturb_no_phi, ["Φ is missing"]),
        (perturb_only_xi, ["perturbation ξ alone"]),
        (perturb_tanh_of_sum, ["not Φ·tanh(a + raw)"]),
        (perturb_detached, ["no gradient", "raw_perturbation"]),
        (perturb_in_place, ["modified its input actions"]),
        (perturb_numpy, ["carries no gradient"]),
        (perturb_flattens, ["shape (6, 2)", "elementwise"]),
    ],
)
def test_perturb_check_rejects_mistakes(fn, words):
    _rejects(checks.check_perturb_actions, fn, words)


def test_perturb_closed_forms_match_the_reference_and_autograd():
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (200, 3))
    raw = rng.normal(0, 3, (200, 3))
    for phi in (0.0, 0.05, 0.5, 2.0):
        raw_t = torch.tensor(raw, dtype=torch.float64, requires_grad=True)
        out = perturb_actions(torch.tensor(a, dtype=torch.float64), raw_t, phi)
        assert np.allclose(out.detach().numpy(), checks.perturb_np(a, raw, phi), atol=1e-6)
        (grad,) = torch.autograd.grad(out.sum(), raw_t)
        assert np.allclose(grad.numpy(), checks.perturb_grad_np(a, raw, phi), atol=1e-6)
    assert np.allclose(checks.perturb_np(**checks.PERTURB_EXAMPLE), checks.PERTURB_WANT)


# --- bcq_target --------------------------------------------------------------------------------------


def target_stacked(reward, terminated, next_q1, next_q2, lam, gamma):
    """Correct: both critics stacked, min/max over that axis, targets detached afterwards."""
    q = torch.stack([next_q1, next_q2])
    soft = lam * q.min(0).values + (1 - lam) * q.max(0).values
    return (reward + gamma * (1 - terminated) * soft.max(1).values).detach()


def target_amax(reward, terminated, next_q1, next_q2, lam, gamma):
    """Correct: torch.amax, and a boolean mask for terminal transitions."""
    with torch.no_grad():
        soft = lam * torch.minimum(next_q1, next_q2) + (1 - lam) * torch.maximum(next_q1, next_q2)
        boot = torch.where(terminated.bool(), torch.zeros_like(reward), gamma * torch.amax(soft, dim=1))
        return reward + boot


def _soft(q1, q2, lam):
    return lam * torch.minimum(q1, q2) + (1 - lam) * torch.maximum(q1, q2)


def target_swapped(reward, terminated, next_q1, next_q2, lam, gamma):
    return bcq_target(reward, terminated, next_q1, next_q2, 1 - lam, gamma)


def target_max_per_critic(reward, terminated, next_q1, next_q2, lam, gamma):
    m1, m2 = next_q1.max(1).values, next_q2.max(1).values
    soft = lam * torch.minimum(m1, m2) + (1 - lam) * torch.maximum(m1, m2)
    return (reward + gamma * (1 - terminated) * soft).detach()


def target_mean_samples(reward, terminated, next_q1, next_q2, lam, gamma):
    return (reward + gamma * (1 - terminated) * _soft(next_q1, next_q2, lam).mean(1)).detach()


def target_min_only(reward, terminated, next_q1, next_q2, lam, gamma):
    return bcq_target(reward, terminated, next_q1, next_q2, 1.0, gamma)


def target_no_terminal(reward, terminated, next_q1, next_q2, lam, gamma):
    return bcq_target(reward, torch.zeros_like(terminated), next_q1, next_q2, lam, gamma)


def target_no_gamma(reward, terminated, next_q1, next_q2, lam, gamma):
    return bcq_target(reward, terminated, next_q1, next_q2, lam, 1.0)


def target_batch_dim(reward, terminated, next_q1, next_q2, lam, gamma):
    return _soft(next_q1, next_q2, lam).max(0).values.detach()


def target_keepdim(reward, terminated, next_q1, next_q2, lam, gamma):
    return bcq_target(reward, terminated, next_q1, next_q2, lam, gamma).unsqueeze(1)


def target_with_grad(reward, terminated, next_q1, next_q2, lam, gamma):
    return reward + gamma * (1 - terminated) * _soft(next_q1, next_q2, lam).max(1).values


def target_fixed_lambda(reward, terminated, next_q1, next_q2, lam, gamma):
    return bcq_target(reward, terminated, next_q1, next_q2, 0.75, gamma)


@pytest.mark.parametrize("fn", [bcq_target, target_stacked, target_amax])
def test_target_check_accepts_correct_implementations(fn, capsys):
    checks.check_bcq_target(fn)
    assert capsys.readouterr().out.startswith("✔ bcq_target")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["bcq_target is not implemented"]),
        (target_swapped, ["swapped the weights"]),
        (target_max_per_critic, ["for each critic separately", "soft.max(dim=1)"]),
        (target_mean_samples, ["mean over the n samples"]),
        (target_min_only, ["(λ = 0.75)", "only the minimum"]),
        (target_no_terminal, ["terminal", "(1 − terminated)"]),
        (target_no_gamma, ["γ"]),
        (target_batch_dim, ["dimension 0", "dim=1"]),
        (target_keepdim, ["shape (3, 1)", "shape [B]"]),
        (target_with_grad, ["carries gradient", "torch.no_grad()"]),
        (target_fixed_lambda, ["(λ = 1.0)", "lam"]),
    ],
)
def test_target_check_rejects_mistakes(fn, words):
    _rejects(checks.check_bcq_target, fn, words)


@pytest.mark.parametrize("lam", [0.0, 0.3, 0.75, 1.0])
def test_soft_target_loop_matches_the_reference(lam):
    rng = np.random.default_rng(1)
    r, d = rng.normal(size=20), (rng.random(20) < 0.3).astype(float)
    q1, q2 = rng.normal(size=(20, 7)), rng.normal(size=(20, 7))
    want = bcq_target(*(torch.tensor(x, dtype=torch.float64) for x in (r, d, q1, q2)), lam, 0.97).numpy()
    assert np.allclose(checks.soft_target_loop(r, d, q1, q2, lam, 0.97), want)
    ex = checks.TARGET_EXAMPLE
    for lam, want in checks.TARGET_WANT.items():
        assert np.allclose(checks.soft_target_loop(*ex.values(), lam, 0.9), want)


# --- vae_loss ----------------------------------------------------------------------------------------


def vae_distributions(reconstruction, actions, mean, log_std, kl_weight=0.5):
    """Correct: torch.distributions' KL."""
    kl = kl_divergence(Normal(mean, log_std.exp()), Normal(torch.zeros_like(mean), torch.ones_like(mean)))
    return F.mse_loss(reconstruction, actions) + kl_weight * kl.mean()


def vae_authors_form(reconstruction, actions, mean, log_std, kl_weight=0.5):
    """Correct: −½(1 + log σ² − μ² − σ²), as the authors write it."""
    std = log_std.exp()
    kl = -0.5 * (1 + torch.log(std.pow(2)) - mean.pow(2) - std.pow(2)).mean()
    return ((reconstruction - actions) ** 2).mean() + kl_weight * kl


def _kl(mean, log_std):
    return 0.5 * (mean**2 + torch.exp(2 * log_std) - 1 - 2 * log_std)


def _mse(reconstruction, actions):
    return F.mse_loss(reconstruction, actions)


def vae_kl_per_sample(reconstruction, actions, mean, log_std, kl_weight=0.5):
    return _mse(reconstruction, actions) + kl_weight * _kl(mean, log_std).sum(1).mean()


def vae_kl_sum(reconstruction, actions, mean, log_std, kl_weight=0.5):
    return _mse(reconstruction, actions) + kl_weight * _kl(mean, log_std).sum()


def vae_mse_sum(reconstruction, actions, mean, log_std, kl_weight=0.5):
    return ((reconstruction - actions) ** 2).sum() + kl_weight * _kl(mean, log_std).mean()


def vae_log_var(reconstruction, actions, mean, log_std, kl_weight=0.5):
    kl = 0.5 * (mean**2 + log_std.exp() - 1 - log_std)
    return _mse(reconstruction, actions) + kl_weight * kl.mean()


def vae_sign(reconstruction, actions, mean, log_std, kl_weight=0.5):
    return _mse(reconstruction, actions) - kl_weight * _kl(mean, log_std).mean()


def vae_weight_on_mse(reconstruction, actions, mean, log_std, kl_weight=0.5):
    return kl_weight * _mse(reconstruction, actions) + _kl(mean, log_std).mean()


def vae_unweighted(reconstruction, actions, mean, log_std, kl_weight=0.5):
    return _mse(reconstruction, actions) + _kl(mean, log_std).mean()


def vae_no_half(reconstruction, actions, mean, log_std, kl_weight=0.5):
    return _mse(reconstruction, actions) + kl_weight * (2 * _kl(mean, log_std)).mean()


def vae_item(reconstruction, actions, mean, log_std, kl_weight=0.5):
    return vae_loss(reconstruction, actions, mean, log_std, kl_weight).item()


def vae_detached_kl(reconstruction, actions, mean, log_std, kl_weight=0.5):
    return _mse(reconstruction, actions) + kl_weight * _kl(mean.detach(), log_std.detach()).mean()


def vae_per_element(reconstruction, actions, mean, log_std, kl_weight=0.5):
    return ((reconstruction - actions) ** 2).mean(1) + kl_weight * _kl(mean, log_std).mean(1)


@pytest.mark.parametrize("fn", [vae_loss, vae_distributions, vae_authors_form])
def test_vae_check_accepts_correct_implementations(fn, capsys):
    checks.check_vae_loss(fn)
    assert capsys.readouterr().out.startswith("✔ vae_loss")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["vae_loss is not implemented"]),
        (vae_kl_per_sample, ["summed over the latent dimensions"]),
        (vae_kl_sum, ["summed over the whole batch"]),
        (vae_mse_sum, ["squared error is summed"]),
        (vae_log_var, ["log_std is log σ, not log σ²"]),
        (vae_sign, ["wrong sign"]),
        (vae_weight_on_mse, ["weighted the reconstruction instead"]),
        (vae_unweighted, ["not weighted by kl_weight"]),
        (vae_no_half, ["factor ½"]),
        (vae_item, ["float", "loss.backward()"]),
        (vae_detached_kl, ["gradient of the loss with respect to mean"]),
        (vae_per_element, ["one number"]),
    ],
)
def test_vae_check_rejects_mistakes(fn, words):
    _rejects(checks.check_vae_loss, fn, words)


def test_vae_closed_forms_match_the_reference_and_autograd():
    rng = np.random.default_rng(2)
    args = [rng.uniform(-1, 1, (9, 2)), rng.uniform(-1, 1, (9, 2)), rng.normal(size=(9, 4)),
            rng.uniform(-4, 2, (9, 4))]
    for w in (0.0, 0.5, 2.0):
        # the reference computes in float32, as the agent does
        tensors = [torch.tensor(x, dtype=torch.float32, requires_grad=True) for x in args]
        loss = vae_loss(*tensors, w)
        assert math.isclose(loss.item(), checks.vae_loss_np(*args, w), rel_tol=1e-6)
        grads = torch.autograd.grad(loss, [tensors[0], tensors[2], tensors[3]])
        for g, want in zip(grads, checks.vae_loss_grads_np(*args, w), strict=True):
            assert np.allclose(g.double().numpy(), want, atol=1e-6, rtol=1e-5)
    ex = checks.VAE_EXAMPLE
    assert math.isclose(checks.vae_loss_np(*ex.values(), 1.0), checks.VAE_RECON + checks.VAE_KL_MEAN, rel_tol=1e-12)


# --- the grading spec ---------------------------------------------------------------

LESSON = "10_batch_rl"
SPEC = load_spec(find_spec(LESSON))
# the hidden inputs are drawn from the course secret: the spec must hold for any of them
SECRETS = ["tests-a", "tests-b"]


def _grade(namespace, secret):
    """Each question's failures on the hidden cases of ``secret``, calling the functions as the
    sandbox does (tensors, gradients and inputs after the call through the harness's encoding)."""
    return {q.grade_id: run_cases(q, namespace, draw_cases(q, secret, LESSON)) for q in SPEC}


def _namespace(**overrides):
    return {"perturb_actions": perturb_actions, "bcq_target": bcq_target, "vae_loss": vae_loss, **overrides}


def test_spec_names_the_functions_themselves():
    assert [(q.grade_id, q.function, q.reference_name) for q in SPEC] == [
        ("test_perturb_actions", "perturb_actions", "perturb_actions"),
        ("test_bcq_target", "bcq_target", "bcq_target"),
        ("test_vae_loss", "vae_loss", "vae_loss"),
    ]


def test_hidden_inputs_depend_on_the_secret():
    for question in SPEC:
        a, b = (draw_cases(question, secret, LESSON) for secret in SECRETS)
        assert [c.label for c in a] != [c.label for c in b], question.grade_id
        again = draw_cases(question, SECRETS[0], LESSON)
        assert all(np.array_equal(x.args[1].values, y.args[1].values) for x, y in zip(a, again, strict=True)), \
            question.grade_id


@pytest.mark.parametrize("secret", SECRETS)
def test_spec_passes_the_reference_and_correct_variants(secret):
    failures = _grade(_namespace(), secret)
    assert all(not m for m in failures.values()), failures
    variants = _grade(_namespace(perturb_actions=perturb_min_max, bcq_target=target_amax, vae_loss=vae_distributions),
                      secret)
    assert all(not m for m in variants.values()), variants


@pytest.mark.parametrize(
    "overrides, question",
    [
        ({"perturb_actions": perturb_no_tanh}, "test_perturb_actions"),
        ({"perturb_actions": perturb_clip_raw}, "test_perturb_actions"),
        ({"perturb_actions": perturb_no_clip}, "test_perturb_actions"),
        ({"perturb_actions": perturb_detached}, "test_perturb_actions"),
        ({"perturb_actions": perturb_in_place}, "test_perturb_actions"),
        ({"perturb_actions": _stub}, "test_perturb_actions"),
        ({"bcq_target": target_swapped}, "test_bcq_target"),
        ({"bcq_target": target_max_per_critic}, "test_bcq_target"),
        ({"bcq_target": target_mean_samples}, "test_bcq_target"),
        ({"bcq_target": target_fixed_lambda}, "test_bcq_target"),
        ({"bcq_target": target_no_terminal}, "test_bcq_target"),
        ({"bcq_target": target_keepdim}, "test_bcq_target"),
        ({"bcq_target": target_with_grad}, "test_bcq_target"),
        ({"vae_loss": vae_kl_per_sample}, "test_vae_loss"),
        ({"vae_loss": vae_log_var}, "test_vae_loss"),
        ({"vae_loss": vae_unweighted}, "test_vae_loss"),
        ({"vae_loss": vae_item}, "test_vae_loss"),
        ({"vae_loss": vae_detached_kl}, "test_vae_loss"),
    ],
)
@pytest.mark.parametrize("secret", SECRETS)
def test_spec_rejects_mistakes(overrides, question, secret):
    assert _grade(_namespace(**overrides), secret)[question], f"{overrides} passed {question} (secret {secret!r})"


def _outputs(question: str, case: Case, **overrides) -> Output:
    """What the sandbox sends back for one case of ``question``, calling the notebook's function."""
    seen: list[Output] = []
    keep = Case(case.label, case.args, lambda c, out: seen.append(out), case.kwargs, case.repeat, case.report,
                case.grads)
    run_cases(next(q for q in SPEC if q.grade_id == question), _namespace(**overrides), [keep])
    return seen[0]


def test_values_gradients_and_inputs_come_back_as_data():
    """No wrapper in the notebook: the functions get float32 tensors and the sandbox sends back
    their results (values and requires_grad), the inputs after the call and the gradients."""
    actions, raw = Tensor(np.array([[0.5, 0.99]])), Tensor(np.array([[0.0, 5.0]]), requires_grad=True)
    case = Case("one", (actions, raw, 0.1), None, report=(0, 1), grads=(1,))
    out = _outputs("test_perturb_actions", case)
    assert isinstance(out.returns[0], TensorValue) and np.allclose(out.returns[0].array, [[0.5, 1.0]])
    assert np.allclose(out.grads[0].array, [[0.1, 0.0]], atol=1e-6)
    assert [a.array.tolist() for a in out.after] == [[[0.5, float(np.float32(0.99))]], [[0.0, 5.0]]]
    moved = _outputs("test_perturb_actions", case, perturb_actions=perturb_in_place)
    assert moved.after[0].array.tolist() != out.after[0].array.tolist()

    q1, q2 = (Tensor(np.array(q), requires_grad=True) for q in ([[1.0, 3.0]], [[2.0, 1.0]]))
    case = Case("one", (Tensor(np.array([1.0])), Tensor(np.array([0.0])), q1, q2, 0.75, 0.5), None)
    y = _outputs("test_bcq_target", case).returns[0]
    assert np.allclose(y.array, [1.0 + 0.5 * 1.5]) and not y.requires_grad
    assert _outputs("test_bcq_target", case, bcq_target=target_with_grad).returns[0].requires_grad

    case = Case("one", (Tensor(np.zeros((1, 1)), requires_grad=True), Tensor(np.ones((1, 1))),
                        Tensor(np.zeros((1, 2)), requires_grad=True), Tensor(np.zeros((1, 2)), requires_grad=True),
                        0.5), None, grads=(0, 2, 3))
    loss = _outputs("test_vae_loss", case)
    assert loss.returns[0].array.shape == () and math.isclose(float(loss.returns[0].array), 1.0)
    assert np.allclose(loss.grads[0].array, [[-2.0]]) and len(loss.grads) == 3
