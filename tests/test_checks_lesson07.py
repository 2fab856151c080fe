"""The visible checks of lesson 07 accept the reference and correct variants and reject plausible
mistakes with a message that names the cause; the grading spec's closed forms agree with
rlcourse.sac, and its hidden cases, run in-process as the sandbox runs them, accept the references
and reject mistakes."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from _lesson_checks import _rejects, _stub

from autograder.hidden import run_cases
from autograder.spec import draw_cases
from rlcourse.checks import lesson07 as checks
from rlcourse.sac import alpha_loss, sample_squashed_gaussian, soft_q_target, squashed_gaussian_log_prob

SPEC = Path(__file__).resolve().parents[1] / "autograder" / "lessons" / "07_sac.py"
# The hidden cases are drawn from the course secret: the spec must hold for any of them.
SECRETS = ["tests-a", "tests-b"]
HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def _spec():
    spec = importlib.util.spec_from_file_location("_spec07", SPEC)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# --- the log-density -----------------------------------------------------------------------------


def _gauss(u, mean, log_std):
    return -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - HALF_LOG_2PI


def lp_torch_distributions(u, mean, log_std):
    """Correct: torch's TanhTransform uses the stable log-det."""
    normal = torch.distributions.Normal(mean, log_std.exp())
    log_det = torch.distributions.TanhTransform().log_abs_det_jacobian(u, torch.tanh(u))
    return (normal.log_prob(u) - log_det).sum(-1)


def lp_naive(u, mean, log_std):
    return (_gauss(u, mean, log_std) - torch.log(1 - torch.tanh(u) ** 2)).sum(-1)


def lp_eps(u, mean, log_std):
    return (_gauss(u, mean, log_std) - torch.log(1 - torch.tanh(u) ** 2 + 1e-6)).sum(-1)


def lp_no_correction(u, mean, log_std):
    return _gauss(u, mean, log_std).sum(-1)


def lp_wrong_sign(u, mean, log_std):
    return (_gauss(u, mean, log_std) + 2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)


def lp_no_sum(u, mean, log_std):
    return _gauss(u, mean, log_std) - 2 * (math.log(2) - u - F.softplus(-2 * u))


def lp_mean(u, mean, log_std):
    return (_gauss(u, mean, log_std) - 2 * (math.log(2) - u - F.softplus(-2 * u))).mean(-1)


def lp_numpy(u, mean, log_std):
    return torch.as_tensor(checks.squashed_log_prob_np(u.detach().numpy(), mean.numpy(), log_std.numpy()))


@pytest.mark.parametrize("fn", [squashed_gaussian_log_prob, lp_torch_distributions])
def test_log_prob_check_accepts_correct_implementations(fn, capsys):
    checks.check_squashed_gaussian_log_prob(fn)
    assert capsys.readouterr().out.startswith("✔ squashed_gaussian_log_prob")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["not implemented"]),
        (lp_naive, ["finite", "softplus"]),
        (lp_eps, ["1e-6", "softplus"]),
        (lp_no_correction, ["Gaussian log-density alone"]),
        (lp_wrong_sign, ["wrong sign"]),
        (lp_no_sum, ["shape (4, 1)"]),
        (lp_mean, ["SUM over the last dimension"]),
        (lp_numpy, ["no gradient"]),
    ],
)
def test_log_prob_check_rejects_mistakes(fn, words):
    _rejects(checks.check_squashed_gaussian_log_prob, fn, words)


def test_closed_form_matches_the_reference():
    rng = np.random.default_rng(0)
    u, mean, log_std = rng.normal(scale=3, size=(50, 3)), rng.normal(size=(50, 3)), rng.uniform(-2, 1, (50, 3))
    want = squashed_gaussian_log_prob(*(torch.tensor(x, dtype=torch.float32) for x in (u, mean, log_std)))
    assert np.allclose(checks.squashed_log_prob_np(u, mean, log_std), want.double().numpy(), atol=1e-3)
    assert np.allclose(checks.log1m_tanh2([0.0, 1.0, 5.0]), np.log(1 - np.tanh([0.0, 1.0, 5.0]) ** 2))


# --- sampling --------------------------------------------------------------------------------------


def sample_with_normal(mean, log_std, generator=None):
    """Correct: the noise drawn in place with normal_(generator=...)."""
    eps = torch.empty(mean.shape).normal_(generator=generator)
    u = mean + log_std.exp() * eps
    return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std)


def sample_detached(mean, log_std, generator=None):
    with torch.no_grad():
        u = mean + log_std.exp() * torch.randn(mean.shape, generator=generator)
    return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std)


def sample_global_rng(mean, log_std, generator=None):
    u = mean + log_std.exp() * torch.randn(mean.shape)
    return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std)


def sample_log_std_as_std(mean, log_std, generator=None):
    u = mean + log_std * torch.randn(mean.shape, generator=generator)
    return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std)


def sample_no_tanh(mean, log_std, generator=None):
    u = mean + log_std.exp() * torch.randn(mean.shape, generator=generator)
    return u, squashed_gaussian_log_prob(u, mean, log_std)


def sample_gaussian_log_prob(mean, log_std, generator=None):
    u = mean + log_std.exp() * torch.randn(mean.shape, generator=generator)
    return torch.tanh(u), _gauss(u, mean, log_std).sum(-1)


def sample_shared_noise(mean, log_std, generator=None):
    u = mean + log_std.exp() * torch.randn(mean.shape[0], 1, generator=generator)
    return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std)


def sample_detached_u_in_log_prob(mean, log_std, generator=None):
    u = mean + log_std.exp() * torch.randn(mean.shape, generator=generator)
    return torch.tanh(u), squashed_gaussian_log_prob(u.detach(), mean, log_std)


@pytest.mark.parametrize("fn", [sample_squashed_gaussian, sample_with_normal])
def test_sample_check_accepts_correct_implementations(fn, capsys):
    checks.check_sample_squashed_gaussian(fn)
    assert capsys.readouterr().out.startswith("✔ sample_squashed_gaussian")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["not implemented"]),
        (sample_detached, ["no gradient", "reparameterisation"]),
        (sample_global_rng, ["seeded alike", "generator"]),
        (sample_log_std_as_std, ["exp(log_std)"]),
        (sample_no_tanh, ["[−1, 1]", "tanh"]),
        (sample_gaussian_log_prob, ["Gaussian log-density of u only"]),
        (sample_shared_noise, ["shared"]),
        (sample_detached_u_in_log_prob, ["d log π(a) / d mean"]),
    ],
)
def test_sample_check_rejects_mistakes(fn, words):
    _rejects(checks.check_sample_squashed_gaussian, fn, words)


# --- soft target -------------------------------------------------------------------------------------


def soft_entropy_sign(reward, terminated, next_q1, next_q2, next_log_prob, alpha, gamma):
    return soft_q_target(reward, terminated, next_q1, next_q2, -next_log_prob, alpha, gamma)


def soft_no_entropy(reward, terminated, next_q1, next_q2, next_log_prob, alpha, gamma):
    return soft_q_target(reward, terminated, next_q1, next_q2, next_log_prob, 0.0, gamma)


def soft_entropy_outside(reward, terminated, next_q1, next_q2, next_log_prob, alpha, gamma):
    return soft_q_target(reward, terminated, next_q1, next_q2, 0 * next_log_prob, alpha, gamma) - alpha * next_log_prob


def soft_max(reward, terminated, next_q1, next_q2, next_log_prob, alpha, gamma):
    larger = torch.maximum(next_q1.reshape(-1), next_q2.reshape(-1))
    return reward + gamma * (1 - terminated) * (larger - alpha * next_log_prob)


def soft_terminal(reward, terminated, next_q1, next_q2, next_log_prob, alpha, gamma):
    return soft_q_target(reward, torch.zeros_like(terminated), next_q1, next_q2, next_log_prob, alpha, gamma)


def soft_broadcast(reward, terminated, next_q1, next_q2, next_log_prob, alpha, gamma):
    return reward + gamma * (1 - terminated) * (torch.minimum(next_q1, next_q2) - alpha * next_log_prob)


def soft_no_alpha(reward, terminated, next_q1, next_q2, next_log_prob, alpha, gamma):
    return soft_q_target(reward, terminated, next_q1, next_q2, next_log_prob, 1.0, gamma)


@pytest.mark.parametrize("fn", [soft_q_target])
def test_soft_check_accepts_correct_implementations(fn, capsys):
    checks.check_soft_q_target(fn)
    assert capsys.readouterr().out.startswith("✔ soft_q_target")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["not implemented"]),
        (soft_entropy_sign, ["wrong sign"]),
        (soft_no_entropy, ["without the entropy term"]),
        (soft_entropy_outside, ["outside the bootstrap"]),
        (soft_max, ["SMALLER"]),
        (soft_terminal, ["terminal"]),
        (soft_broadcast, ["shape (4, 4)", "broadcast"]),
        (soft_no_alpha, ["α multiplies log π"]),
    ],
)
def test_soft_check_rejects_mistakes(fn, words):
    _rejects(checks.check_soft_q_target, fn, words)


def test_soft_example_matches_the_reference():
    ex = [torch.tensor(v) for v in checks.SOFT_Q_EXAMPLE.values()]
    assert soft_q_target(*ex, 0.5, 0.9).tolist() == pytest.approx(checks.SOFT_Q_WANT)


# --- temperature -------------------------------------------------------------------------------------


def alpha_in_alpha(log_alpha, log_prob, target_entropy):
    return -(log_alpha.exp() * (log_prob.detach() + target_entropy)).mean()


def alpha_sign(log_alpha, log_prob, target_entropy):
    return -alpha_loss(log_alpha, log_prob, target_entropy)


def alpha_minus_target(log_alpha, log_prob, target_entropy):
    return -(log_alpha * (log_prob.detach() - target_entropy)).mean()


def alpha_sum(log_alpha, log_prob, target_entropy):
    return -(log_alpha * (log_prob.detach() + target_entropy)).sum()


def alpha_not_detached(log_alpha, log_prob, target_entropy):
    return -(log_alpha * (log_prob + target_entropy)).mean()


def alpha_float(log_alpha, log_prob, target_entropy):
    return alpha_loss(log_alpha, log_prob, target_entropy).item()


def test_alpha_check_accepts_the_reference(capsys):
    checks.check_alpha_loss(alpha_loss)
    assert capsys.readouterr().out.startswith("✔ alpha_loss")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["not implemented"]),
        (alpha_in_alpha, ["loss in α"]),
        (alpha_sign, ["sign is flipped"]),
        (alpha_minus_target, ["not log π − H̄"]),
        (alpha_sum, [".sum()"]),
        (alpha_not_detached, ["gradients into log_prob"]),
        (alpha_float, ["0-d torch tensor"]),
    ],
)
def test_alpha_check_rejects_mistakes(fn, words):
    _rejects(checks.check_alpha_loss, fn, words)


# --- the grading spec ------------------------------------------------------------------------------------


def _grade(namespace, secret):
    """grade_id → the failures of each spec question on the hidden cases of ``secret``, the
    functions called on float32 tensors and plain data as the sandbox calls them
    (autograder.hidden.run_cases)."""
    return {q.grade_id: run_cases(q, namespace, draw_cases(q, secret, "07_sac")) for q in _spec().QUESTIONS}


def _namespace(**overrides):
    return {"squashed_gaussian_log_prob": squashed_gaussian_log_prob,
            "sample_squashed_gaussian": sample_squashed_gaussian,
            "soft_q_target": soft_q_target, "alpha_loss": alpha_loss, **overrides}


@pytest.mark.parametrize("secret", SECRETS)
def test_spec_passes_the_reference(secret):
    failures = _grade(_namespace(), secret)
    assert all(not m for m in failures.values()), failures


@pytest.mark.parametrize("secret", SECRETS)
def test_spec_passes_correct_variants(secret):
    failures = _grade(_namespace(squashed_gaussian_log_prob=lp_torch_distributions,
                                 sample_squashed_gaussian=sample_with_normal), secret)
    assert all(not m for m in failures.values()), failures


@pytest.mark.parametrize(
    "overrides, question",
    [
        ({"squashed_gaussian_log_prob": lp_naive}, "test_squashed_gaussian_log_prob"),
        ({"squashed_gaussian_log_prob": lp_eps}, "test_squashed_gaussian_log_prob"),
        ({"squashed_gaussian_log_prob": lp_no_sum}, "test_squashed_gaussian_log_prob"),
        ({"squashed_gaussian_log_prob": lp_mean}, "test_squashed_gaussian_log_prob"),
        ({"sample_squashed_gaussian": sample_detached}, "test_sample_squashed_gaussian"),
        ({"sample_squashed_gaussian": sample_global_rng}, "test_sample_squashed_gaussian"),
        ({"sample_squashed_gaussian": sample_shared_noise}, "test_sample_squashed_gaussian"),
        ({"sample_squashed_gaussian": sample_detached_u_in_log_prob}, "test_sample_squashed_gaussian"),
        ({"sample_squashed_gaussian": sample_no_tanh}, "test_sample_squashed_gaussian"),
        ({"soft_q_target": soft_entropy_outside}, "test_soft_q_target"),
        ({"soft_q_target": soft_broadcast}, "test_soft_q_target"),
        ({"soft_q_target": soft_max}, "test_soft_q_target"),
        ({"soft_q_target": soft_terminal}, "test_soft_q_target"),
        ({"alpha_loss": alpha_in_alpha}, "test_alpha_loss"),
        ({"alpha_loss": alpha_not_detached}, "test_alpha_loss"),
        ({"alpha_loss": alpha_sum}, "test_alpha_loss"),
        ({"alpha_loss": alpha_float}, "test_alpha_loss"),
    ],
)
@pytest.mark.parametrize("secret", SECRETS)
def test_spec_rejects_mistakes(overrides, question, secret):
    assert _grade(_namespace(**overrides), secret)[question], f"{overrides} passed {question}"
