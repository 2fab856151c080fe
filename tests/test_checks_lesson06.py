"""The visible checks of lesson 06 accept the reference and correct variants, and reject
plausible mistakes with a message that names the input and the likely cause; the hidden
grading spec, which calls the torch functions on float32 tensors, does too. (soft_update is
lesson 04's question: test_checks_lesson04.py.)"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from _lesson_checks import _rejects, _stub

from autograder.hidden import run_cases
from autograder.spec import draw_cases, find_spec, load_spec
from rlcourse.checks import lesson06 as checks
from rlcourse.td3 import target_policy_smoothing, td3_critic_loss

# --- td3_critic_loss ---------------------------------------------------------------------------


def loss_by_hand(q1, q2, target):
    """Correct: squeeze the critics, detach the target, two explicit means."""
    y = target.detach()
    return ((q1.reshape(-1) - y) ** 2).mean() + ((q2.reshape(-1) - y) ** 2).mean()


def loss_stacked(q1, q2, target):
    """Correct: both critics as one [2, B] tensor."""
    q = torch.stack([q1.reshape(target.shape), q2.reshape(target.shape)])
    return F.mse_loss(q, target.detach().expand_as(q), reduction="none").mean(1).sum()


def loss_sum(q1, q2, target):
    return ((q1 - target.detach()) ** 2).sum() + ((q2 - target.detach()) ** 2).sum()


def loss_average(q1, q2, target):
    return (F.mse_loss(q1, target.detach()) + F.mse_loss(q2, target.detach())) / 2


def loss_only_q1(q1, q2, target):
    return F.mse_loss(q1.reshape(-1), target.detach())


def loss_min(q1, q2, target):
    return F.mse_loss(torch.minimum(q1, q2).reshape(-1), target.detach())


def loss_item(q1, q2, target):
    return float(td3_critic_loss(q1, q2, target).detach())


def loss_no_detach(q1, q2, target):
    return F.mse_loss(q1.reshape(-1), target) + F.mse_loss(q2.reshape(-1), target)


def loss_broadcasts(q1, q2, target):
    return ((q1 - target.detach()) ** 2).mean() + ((q2 - target.detach()) ** 2).mean()


def loss_per_sample(q1, q2, target):
    return (q1.reshape(-1) - target.detach()) ** 2 + (q2.reshape(-1) - target.detach()) ** 2


@pytest.mark.parametrize("fn", [td3_critic_loss, loss_by_hand, loss_stacked])
def test_critic_loss_check_accepts_correct_implementations(fn, capsys):
    checks.check_td3_critic_loss(fn)
    assert capsys.readouterr().out.startswith("✔ td3_critic_loss")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["td3_critic_loss is not implemented"]),
        (loss_sum, ["summed the squared errors"]),
        (loss_average, ["averaged the two critics' losses"]),
        (loss_only_q1, ["only q1"]),
        (loss_min, ["min(Q₁, Q₂)", "belongs in the target"]),
        (loss_item, ["float", "not loss.item()"]),
        (loss_no_detach, ["reached the target", "detach"]),
        (loss_broadcasts, ["[3, 3] matrix", "reshape"]),
        (loss_per_sample, ["shape (3,)", "average"]),
    ],
)
def test_critic_loss_check_rejects_mistakes(fn, words):
    _rejects(checks.check_td3_critic_loss, fn, words)


# --- target_policy_smoothing -------------------------------------------------------------------


def smoothing_clamp(next_action, noise_std, noise_clip, low, high, generator=None):
    """Correct: torch.normal, and torch.clamp with tensor or float bounds."""
    noise = torch.normal(0.0, noise_std, size=next_action.shape, generator=generator).clamp(-noise_clip, noise_clip)
    low = torch.as_tensor(low, dtype=next_action.dtype)
    high = torch.as_tensor(high, dtype=next_action.dtype)
    return torch.clamp(next_action + noise, low, high)


def smoothing_float64(next_action, noise_std, noise_clip, low, high, generator=None):
    """Correct: draws in float64, returns float64."""
    noise = torch.randn(next_action.shape, generator=generator, dtype=torch.float64) * noise_std
    noisy = next_action.double() + noise.clamp(-noise_clip, noise_clip)
    return torch.maximum(torch.minimum(noisy, torch.as_tensor(high).double()), torch.as_tensor(low).double())


def _smooth(next_action, noise, low, high):
    return torch.maximum(torch.minimum(next_action + noise, torch.as_tensor(high)), torch.as_tensor(low))


def smoothing_no_noise_clip(next_action, noise_std, noise_clip, low, high, generator=None):
    return _smooth(next_action, noise_std * torch.randn(next_action.shape, generator=generator), low, high)


def smoothing_clip_at_std(next_action, noise_std, noise_clip, low, high, generator=None):
    noise = (noise_std * torch.randn(next_action.shape, generator=generator)).clamp(-noise_std, noise_std)
    return _smooth(next_action, noise, low, high)


def smoothing_swapped(next_action, noise_std, noise_clip, low, high, generator=None):
    return target_policy_smoothing(next_action, noise_clip, noise_std, low, high, generator=generator)


def smoothing_shared_over_batch(next_action, noise_std, noise_clip, low, high, generator=None):
    noise = (noise_std * torch.randn(next_action.shape[1:], generator=generator)).clamp(-noise_clip, noise_clip)
    return _smooth(next_action, noise, low, high)


def smoothing_shared_over_dims(next_action, noise_std, noise_clip, low, high, generator=None):
    noise = (noise_std * torch.randn(next_action.shape[0], 1, generator=generator)).clamp(-noise_clip, noise_clip)
    return _smooth(next_action, noise, low, high)


def smoothing_uniform(next_action, noise_std, noise_clip, low, high, generator=None):
    noise = (noise_std * torch.rand(next_action.shape, generator=generator)).clamp(-noise_clip, noise_clip)
    return _smooth(next_action, noise, low, high)


def smoothing_no_bounds(next_action, noise_std, noise_clip, low, high, generator=None):
    noise = (noise_std * torch.randn(next_action.shape, generator=generator)).clamp(-noise_clip, noise_clip)
    return next_action + noise


def smoothing_unit_bounds(next_action, noise_std, noise_clip, low, high, generator=None):
    return target_policy_smoothing(next_action, noise_std, noise_clip, -1.0, 1.0, generator=generator)


def smoothing_global_rng(next_action, noise_std, noise_clip, low, high, generator=None):
    return target_policy_smoothing(next_action, noise_std, noise_clip, low, high)


def smoothing_reseeds(next_action, noise_std, noise_clip, low, high, generator=None):
    return target_policy_smoothing(next_action, noise_std, noise_clip, low, high,
                                   generator=torch.Generator().manual_seed(0))


def smoothing_in_place(next_action, noise_std, noise_clip, low, high, generator=None):
    noise = (noise_std * torch.randn(next_action.shape, generator=generator)).clamp(-noise_clip, noise_clip)
    next_action += noise
    return _smooth(next_action, torch.zeros_like(next_action), low, high)


@pytest.mark.parametrize("fn", [target_policy_smoothing, smoothing_clamp, smoothing_float64])
def test_smoothing_check_accepts_correct_implementations(fn, capsys):
    checks.check_target_policy_smoothing(fn)
    assert capsys.readouterr().out.startswith("✔ target_policy_smoothing")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["target_policy_smoothing is not implemented"]),
        (smoothing_no_noise_clip, ["within ±noise_clip", "clip the noise"]),
        (smoothing_clip_at_std, ["sits at ±noise_std", "clip it at ±noise_clip"]),
        (smoothing_swapped, ["sits at ±noise_std", "not swapped"]),
        (smoothing_shared_over_batch, ["same noise", "per sample"]),
        (smoothing_shared_over_dims, ["correlated", "own noise"]),
        (smoothing_uniform, ["mean", "torch.randn"]),
        (smoothing_no_bounds, ["clipped to [low, high]"]),
        (smoothing_unit_bounds, ["outside [low, high]", "per-dimension bounds"]),
        (smoothing_global_rng, ["generator argument"]),
        (smoothing_reseeds, ["seeded differently gave the same"]),
        (smoothing_in_place, ["modified next_action"]),
    ],
)
def test_smoothing_check_rejects_mistakes(fn, words):
    _rejects(checks.check_target_policy_smoothing, fn, words)


def test_clipped_normal_moments_match_simulation():
    rng = np.random.default_rng(0)
    for std, clip in [(0.2, 0.5), (0.5, 0.3), (1.0, 1.0)]:
        x = np.clip(rng.normal(0.0, std, 400_000), -clip, clip)
        sd, at_clip = checks.clipped_normal_moments(std, clip)
        assert sd == pytest.approx(x.std(), abs=3e-3)
        assert at_clip == pytest.approx(np.mean(np.abs(x) == clip), abs=3e-3)
    assert checks.clipped_normal_moments(0.0, 0.5) == (0.0, 0.0)


# --- policy_update_due ---------------------------------------------------------------------------


@pytest.mark.parametrize("fn", [lambda n, d: n % d == 0, lambda n, d: np.bool_(n % d == 0),
                                lambda n, d: (n // d) * d == n])
def test_delay_check_accepts_correct_implementations(fn, capsys):
    checks.check_policy_update_due(fn)
    assert capsys.readouterr().out.startswith("✔ policy_update_due")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["policy_update_due is not implemented"]),
        (lambda n, d: (n - 1) % d == 0, ["1, 1 + d", "after the d-th"]),
        (lambda n, d: True, ["one in d"]),
        (lambda n, d: n % d, ["expected True or False"]),
        (lambda n, d: n % (d + 1) == 0, ["critic_updates % d == 0", "U = update"]),
    ],
)
def test_delay_check_rejects_mistakes(fn, words):
    _rejects(checks.check_policy_update_due, fn, words)


# --- the hidden grading spec (autograder/lessons/06_td3.py), in-process -------------------------

SPEC = {q.grade_id: q for q in load_spec(find_spec("06_td3"))}
# The hidden cases are drawn from the course secret: the spec must hold for any of them.
SECRETS = ["tests-a", "tests-b"]


def _failures(grade_id, fn, secret):
    """The question's cases for ``secret``, run in-process as the sandbox runs them (float32
    tensors and seeded torch generators in, the returned tensor and its gradients back)."""
    question = SPEC[grade_id]
    return run_cases(question, {question.function: fn}, draw_cases(question, secret, "06_td3"))


REFERENCES = {
    "test_td3_critic_loss": td3_critic_loss,
    "test_target_policy_smoothing": target_policy_smoothing,
    "test_policy_update_due": lambda n, d: n % d == 0,
}


@pytest.mark.parametrize("secret", SECRETS)
@pytest.mark.parametrize("grade_id", sorted(SPEC))
def test_spec_accepts_the_references(grade_id, secret):
    assert _failures(grade_id, REFERENCES[grade_id], secret) == []


@pytest.mark.parametrize("grade_id, fn", [
    ("test_td3_critic_loss", loss_by_hand),
    ("test_td3_critic_loss", loss_stacked),
    ("test_target_policy_smoothing", smoothing_float64),
    ("test_target_policy_smoothing", smoothing_clamp),
])
@pytest.mark.parametrize("secret", SECRETS)
def test_spec_accepts_correct_variants(grade_id, fn, secret):
    assert _failures(grade_id, fn, secret) == []


@pytest.mark.parametrize("grade_id, fn", [
    ("test_td3_critic_loss", loss_broadcasts),
    ("test_td3_critic_loss", loss_average),
    ("test_td3_critic_loss", loss_min),
    ("test_td3_critic_loss", loss_sum),
    ("test_td3_critic_loss", loss_only_q1),
    ("test_td3_critic_loss", loss_per_sample),
    # caught now that the result itself and its gradients come back: a float, gradient into y, none into Q
    ("test_td3_critic_loss", loss_item),
    ("test_td3_critic_loss", loss_no_detach),
    ("test_td3_critic_loss", lambda q1, q2, target: td3_critic_loss(q1.detach(), q2.detach(), target)),
    ("test_target_policy_smoothing", smoothing_no_noise_clip),
    ("test_target_policy_smoothing", smoothing_clip_at_std),
    ("test_target_policy_smoothing", smoothing_swapped),
    ("test_target_policy_smoothing", smoothing_shared_over_batch),
    ("test_target_policy_smoothing", smoothing_shared_over_dims),
    ("test_target_policy_smoothing", smoothing_uniform),
    ("test_target_policy_smoothing", smoothing_no_bounds),
    ("test_target_policy_smoothing", smoothing_unit_bounds),
    ("test_target_policy_smoothing", smoothing_global_rng),
    ("test_target_policy_smoothing", smoothing_reseeds),
    ("test_target_policy_smoothing", lambda a, s, c, low, high, generator=None: a),
    ("test_policy_update_due", lambda n, d: (n - 1) % d == 0),
    ("test_policy_update_due", lambda n, d: int(n % d == 0)),
])
@pytest.mark.parametrize("secret", SECRETS)
def test_spec_rejects_mistakes(grade_id, fn, secret):
    assert _failures(grade_id, fn, secret) != []
