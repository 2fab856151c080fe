"""The visible checks of lesson 05 accept the reference and correct variants and reject plausible
mistakes with a message that names the likely cause; the hidden grading spec
(autograder/lessons/05_policy_gradient.py) does the same on its own inputs, drawn for two
course secrets. The PPO answers of the source notebook pass both, and its released stubs fail
both."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from _lesson_checks import _rejects, _stub

from autograder.hidden import run_cases
from autograder.spec import Case, draw_cases, load_spec
from rlcourse import pg, ppo
from rlcourse.checks import lesson05 as checks

REPO = Path(__file__).resolve().parents[1]
SPEC = REPO / "autograder" / "lessons" / "05_policy_gradient.py"


# --- discounted_returns ------------------------------------------------------------------------


def returns_ref(rewards, terminated, truncated, gamma, next_values=0.0):
    return pg.discounted_returns(rewards, terminated, truncated, gamma, next_values)


def returns_double_sum(rewards, terminated, truncated, gamma, next_values=0.0):
    """Correct, O(T²), column by column: sum to the end of t's episode, then bootstrap at a cut."""
    r = np.asarray(rewards, dtype=float)
    term, trunc = np.asarray(terminated, dtype=bool), np.asarray(truncated, dtype=bool)
    v = np.broadcast_to(np.asarray(next_values, dtype=float), r.shape)
    r2, term2, trunc2, v2 = (x.reshape(len(r), -1) for x in (r, term, trunc, v))
    out = np.zeros_like(r2)
    for n in range(r2.shape[1]):
        for t in range(len(r2)):
            total = 0.0
            for k in range(t, len(r2)):
                total += gamma ** (k - t) * r2[k, n]
                if term2[k, n]:
                    break
                if trunc2[k, n] or k == len(r2) - 1:
                    total += gamma ** (k + 1 - t) * v2[k, n]
                    break
            out[t, n] = total
    return out.reshape(r.shape)


def returns_no_reset(rewards, terminated, truncated, gamma, next_values=0.0):
    return returns_ref(rewards, np.zeros_like(np.asarray(rewards, dtype=float)), truncated, gamma, next_values)


def returns_forward(rewards, terminated, truncated, gamma, next_values=0.0):
    r = np.asarray(rewards, dtype=float)
    out, running = np.empty_like(r), np.zeros(r.shape[1:])
    for t in range(len(r)):
        running = r[t] + gamma * running
        out[t] = running
    return out


def returns_no_bootstrap(rewards, terminated, truncated, gamma, next_values=0.0):
    return returns_ref(rewards, terminated, truncated, gamma, 0.0)


def returns_undiscounted_bootstrap(rewards, terminated, truncated, gamma, next_values=0.0):
    return returns_ref(rewards, terminated, truncated, gamma, np.asarray(next_values) / gamma if gamma else 0.0)


def returns_in_place(rewards, terminated, truncated, gamma, next_values=0.0):
    out = returns_ref(rewards, terminated, truncated, gamma, next_values)
    rewards[...] = out
    return rewards


def returns_1d_only(rewards, terminated, truncated, gamma, next_values=0.0):
    flat = [np.asarray(x, dtype=float).ravel() for x in (rewards, terminated, truncated)]
    return returns_ref(*flat, gamma, np.ravel(next_values) if np.ndim(next_values) else next_values)


def returns_ignore_truncated(rewards, terminated, truncated, gamma, next_values=0.0):
    """Sums across a time-limit cut into the next episode (the old signature's behaviour)."""
    return returns_ref(rewards, terminated, np.zeros_like(np.asarray(truncated)), gamma, next_values)


def returns_truncation_as_termination(rewards, terminated, truncated, gamma, next_values=0.0):
    both = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
    return returns_ref(rewards, both, truncated, gamma, next_values)


def returns_next_value_one_late(rewards, terminated, truncated, gamma, next_values=0.0):
    """Bootstraps a cut at t from next_values[t + 1] (reads V(s_{t+1}) as the next row's entry)."""
    v = np.asarray(next_values, dtype=float)
    late = np.concatenate([v[1:], v[-1:]]) if v.ndim else v
    return returns_ref(rewards, terminated, truncated, gamma, late)


def _backward(rewards, terminated, truncated, gamma, next_values, tail):
    """G_t = r_t + γ·tail(G_{t+1}, V(s_{t+1}), term_t, trunc_t, t is the last step), backwards: for the mistakes."""
    r = np.asarray(rewards, dtype=float)
    term, trunc = np.asarray(terminated, dtype=bool), np.asarray(truncated, dtype=bool)
    v = np.broadcast_to(np.asarray(next_values, dtype=float), r.shape)
    out, running = np.empty_like(r), np.zeros(r.shape[1:])
    for t in reversed(range(len(r))):
        running = r[t] + gamma * tail(running, v[t], term[t], trunc[t], t == len(r) - 1)
        out[t] = running
    return out


def returns_value_added_to_tail(rewards, terminated, truncated, gamma, next_values=0.0):
    """At a cut, G_{t+1} + V(s_{t+1}) instead of V(s_{t+1}) alone."""
    return _backward(rewards, terminated, truncated, gamma, next_values,
                     lambda g, v, term, trunc, last: np.where(term, 0.0, g + np.where(trunc | last, v, 0.0)))


def returns_bootstrap_at_terminations(rewards, terminated, truncated, gamma, next_values=0.0):
    return _backward(rewards, terminated, truncated, gamma, next_values,
                     lambda g, v, term, trunc, last: np.where(trunc | term | last, v, g))


def returns_truncated_flag_wins(rewards, terminated, truncated, gamma, next_values=0.0):
    """Checks the truncated flag first: a step both terminated and truncated bootstraps."""
    return _backward(rewards, terminated, truncated, gamma, next_values,
                     lambda g, v, term, trunc, last: np.where(trunc, v, np.where(term, 0.0, np.where(last, v, g))))


def returns_td_targets(rewards, terminated, truncated, gamma, next_values=0.0):
    """r_t + γ(1 − term_t)·next_values_t at every step: one-step targets, not returns."""
    term = np.asarray(terminated, dtype=float)
    return np.asarray(rewards, dtype=float) + gamma * (1 - term) * np.asarray(next_values, dtype=float)


# --- gae ---------------------------------------------------------------------------------------


def gae_vectorised_carry(rewards, values, next_values, terminated, truncated, gamma, lam):
    """Correct, written with bool masks."""
    term, trunc = np.asarray(terminated, dtype=bool), np.asarray(truncated, dtype=bool)
    delta = np.asarray(rewards) + gamma * np.where(term, 0.0, next_values) - np.asarray(values)
    out, running = np.zeros_like(delta), np.zeros(delta.shape[1:])
    for t in reversed(range(len(delta))):
        running = delta[t] + np.where(term[t] | trunc[t], 0.0, gamma * lam * running)
        out[t] = running
    return out


def gae_no_bootstrap_at_truncation(rewards, values, next_values, terminated, truncated, gamma, lam):
    both = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
    return pg.gae(rewards, values, next_values, both, truncated, gamma, lam)


def gae_trace_through_truncation(rewards, values, next_values, terminated, truncated, gamma, lam):
    return pg.gae(rewards, values, next_values, terminated, np.zeros_like(np.asarray(truncated)), gamma, lam)


def gae_no_gamma_in_trace(rewards, values, next_values, terminated, truncated, gamma, lam):
    return pg.gae(rewards, values, next_values, terminated, truncated, gamma, lam / gamma if gamma else 0.0) \
        if gamma and lam / gamma <= 1 else pg.gae(rewards, values, next_values, terminated, truncated, gamma, 1.0)


def gae_returns_instead(rewards, values, next_values, terminated, truncated, gamma, lam):
    return pg.gae(rewards, values, next_values, terminated, truncated, gamma, lam) + np.asarray(values)


def gae_no_termination(rewards, values, next_values, terminated, truncated, gamma, lam):
    return pg.gae(rewards, values, next_values, np.zeros_like(np.asarray(terminated)), truncated, gamma, lam)


# --- reinforce_loss ----------------------------------------------------------------------------


def loss_ref(log_probs, returns, baseline=None, normalize_weights=False):
    return pg.reinforce_loss(log_probs, returns, baseline, normalize_weights)


def loss_explicit(log_probs, returns, baseline=None, normalize_weights=False):
    """Correct, with a sum divided by B and a numpy baseline."""
    w = torch.as_tensor(returns, dtype=torch.float64)
    if baseline is not None:
        w = w - torch.as_tensor(np.asarray(baseline.detach()), dtype=torch.float64)
    if normalize_weights:
        w = (w - w.mean()) / (w.std() + 1e-8)
    return -(log_probs * w.to(log_probs.dtype)).sum() / len(log_probs)


def loss_sum(log_probs, returns, baseline=None, normalize_weights=False):
    return loss_ref(log_probs, returns, baseline, normalize_weights) * len(log_probs)


def loss_sign(log_probs, returns, baseline=None, normalize_weights=False):
    return -loss_ref(log_probs, returns, baseline, normalize_weights)


def loss_not_detached(log_probs, returns, baseline=None, normalize_weights=False):
    w = torch.as_tensor(returns, dtype=log_probs.dtype)
    if baseline is not None:
        w = w - baseline
    if normalize_weights:
        w = (w - w.mean()) / (w.std() + 1e-8)
    return -(log_probs * w).mean()


def loss_ignores_baseline(log_probs, returns, baseline=None, normalize_weights=False):
    return loss_ref(log_probs, returns, None, normalize_weights)


def loss_ddof0(log_probs, returns, baseline=None, normalize_weights=False):
    w = torch.as_tensor(returns, dtype=log_probs.dtype)
    if baseline is not None:
        w = w - baseline.detach()
    if normalize_weights:
        w = (w - w.mean()) / (w.std(unbiased=False) + 1e-8)
    return -(log_probs * w).mean()


def loss_no_centre(log_probs, returns, baseline=None, normalize_weights=False):
    w = torch.as_tensor(returns, dtype=log_probs.dtype)
    if baseline is not None:
        w = w - baseline.detach()
    if normalize_weights:
        w = w / (w.std() + 1e-8)
    return -(log_probs * w).mean()


def loss_detached_everything(log_probs, returns, baseline=None, normalize_weights=False):
    return loss_ref(log_probs.detach(), returns, baseline, normalize_weights)


def loss_float(log_probs, returns, baseline=None, normalize_weights=False):
    return loss_ref(log_probs, returns, baseline, normalize_weights).item()


# --- ppo_clip_loss -----------------------------------------------------------------------------


def _ratio(log_prob, old_log_prob):
    return torch.exp(log_prob - old_log_prob.detach())


def _clip_fraction(ratio, clip):
    return ((ratio.detach() - 1).abs() > clip).double().mean().item()


def ppo_where(log_prob, old_log_prob, advantages, clip):
    """Correct, written with torch.where on the region each sample is in, the fraction a tensor."""
    ratio = torch.exp(log_prob.double() - old_log_prob.detach().double())
    adv = advantages.detach().double()
    capped = torch.where(adv > 0, torch.clamp(ratio, max=1 + clip), torch.clamp(ratio, min=1 - clip))
    loss = -(capped * adv).sum() / len(ratio)
    return loss.to(log_prob.dtype), ((ratio - 1).abs() > clip).float().mean().detach()


def ppo_max(log_prob, old_log_prob, advantages, clip):
    ratio = _ratio(log_prob, old_log_prob)
    return -torch.max(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean(), \
        _clip_fraction(ratio, clip)


def ppo_clip_advantage(log_prob, old_log_prob, advantages, clip):
    ratio = _ratio(log_prob, old_log_prob)
    return -torch.min(ratio * advantages, ratio * advantages.clamp(1 - clip, 1 + clip)).mean(), \
        _clip_fraction(ratio, clip)


def ppo_clip_advantage_by_eps(log_prob, old_log_prob, advantages, clip):
    ratio = _ratio(log_prob, old_log_prob)
    return -torch.min(ratio * advantages, ratio * advantages.clamp(-clip, clip)).mean(), _clip_fraction(ratio, clip)


def ppo_clip_product(log_prob, old_log_prob, advantages, clip):
    ratio = _ratio(log_prob, old_log_prob)
    product = ratio * advantages
    return -torch.min(product, product.clamp(1 - clip, 1 + clip)).mean(), _clip_fraction(ratio, clip)


def ppo_old_not_detached(log_prob, old_log_prob, advantages, clip):
    ratio = torch.exp(log_prob - old_log_prob)
    return -torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean(), \
        _clip_fraction(ratio, clip)


def ppo_advantages_not_detached(log_prob, old_log_prob, advantages, clip):
    ratio = _ratio(log_prob, old_log_prob)  # old_log_prob detached, the advantages not
    return -torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean(), \
        _clip_fraction(ratio, clip)


def ppo_objective(log_prob, old_log_prob, advantages, clip):
    loss, fraction = ppo.ppo_clip_loss(log_prob, old_log_prob, advantages, clip)
    return -loss, fraction


def ppo_clipped_term_only(log_prob, old_log_prob, advantages, clip):
    ratio = _ratio(log_prob, old_log_prob)
    return -(ratio.clamp(1 - clip, 1 + clip) * advantages).mean(), _clip_fraction(ratio, clip)


def ppo_no_clip(log_prob, old_log_prob, advantages, clip):
    ratio = _ratio(log_prob, old_log_prob)
    return -(ratio * advantages).mean(), _clip_fraction(ratio, clip)


def ppo_sum(log_prob, old_log_prob, advantages, clip):
    loss, fraction = ppo.ppo_clip_loss(log_prob, old_log_prob, advantages, clip)
    return loss * len(log_prob), fraction


def ppo_inverted_ratio(log_prob, old_log_prob, advantages, clip):
    ratio = torch.exp(old_log_prob.detach() - log_prob)
    return -torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean(), \
        _clip_fraction(ratio, clip)


def ppo_no_exp(log_prob, old_log_prob, advantages, clip):
    ratio = log_prob - old_log_prob.detach()
    return -torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean(), \
        _clip_fraction(ratio, clip)


def ppo_fixed_clip(log_prob, old_log_prob, advantages, clip):
    return ppo.ppo_clip_loss(log_prob, old_log_prob, advantages, 0.2)


def ppo_fraction_count(log_prob, old_log_prob, advantages, clip):
    loss, fraction = ppo.ppo_clip_loss(log_prob, old_log_prob, advantages, clip)
    return loss, fraction * len(log_prob)


def ppo_fraction_percent(log_prob, old_log_prob, advantages, clip):
    loss, fraction = ppo.ppo_clip_loss(log_prob, old_log_prob, advantages, clip)
    return loss, 100 * fraction


def ppo_fraction_where_min_clips(log_prob, old_log_prob, advantages, clip):
    ratio = _ratio(log_prob, old_log_prob).detach()
    picked = ratio.clamp(1 - clip, 1 + clip) * advantages < ratio * advantages
    return ppo.ppo_clip_loss(log_prob, old_log_prob, advantages, clip)[0], picked.double().mean().item()


def ppo_loss_only(log_prob, old_log_prob, advantages, clip):
    return ppo.ppo_clip_loss(log_prob, old_log_prob, advantages, clip)[0]


def ppo_float_loss(log_prob, old_log_prob, advantages, clip):
    loss, fraction = ppo.ppo_clip_loss(log_prob, old_log_prob, advantages, clip)
    return loss.item(), fraction


def ppo_detached_everything(log_prob, old_log_prob, advantages, clip):
    return ppo.ppo_clip_loss(log_prob.detach(), old_log_prob, advantages, clip)


def ppo_straight_through_clip(log_prob, old_log_prob, advantages, clip):
    """The right value, but a clip that lets gradient through where it is active."""
    ratio = _ratio(log_prob, old_log_prob)
    clipped = ratio + (ratio.clamp(1 - clip, 1 + clip) - ratio).detach()
    advantages = advantages.detach()
    return -torch.min(ratio * advantages, clipped * advantages).mean(), _clip_fraction(ratio, clip)


# --- approx_kl ---------------------------------------------------------------------------------


def kl_explicit(log_prob, old_log_prob):
    """Correct, with expm1 on numpy values."""
    log_ratio = (log_prob.detach() - old_log_prob).double().numpy()
    return float(np.mean(np.expm1(log_ratio) - log_ratio))


def kl_detached_tensor(log_prob, old_log_prob):
    log_ratio = (log_prob - old_log_prob).detach()
    return (log_ratio.exp() - 1 - log_ratio).mean()


def kl_naive(log_prob, old_log_prob):
    return float((old_log_prob - log_prob.detach()).mean())


def kl_naive_flipped(log_prob, old_log_prob):
    return float((log_prob.detach() - old_log_prob).mean())


def kl_log_ratio_flipped(log_prob, old_log_prob):
    return ppo.approx_kl(old_log_prob, log_prob.detach())


def kl_k2(log_prob, old_log_prob):
    return float(((log_prob.detach() - old_log_prob) ** 2).mean() / 2)


def kl_sum(log_prob, old_log_prob):
    return ppo.approx_kl(log_prob, old_log_prob) * len(log_prob)


def kl_plus_log(log_prob, old_log_prob):
    log_ratio = (log_prob - old_log_prob).detach()
    return float((log_ratio.exp() - 1 + log_ratio).mean())


def kl_reverse(log_prob, old_log_prob):
    log_ratio = (log_prob - old_log_prob).detach()
    return float((log_ratio.exp() * log_ratio).mean())


def kl_with_grad(log_prob, old_log_prob):
    log_ratio = log_prob - old_log_prob
    return (log_ratio.exp() - 1 - log_ratio).mean()


# --- the visible checks ------------------------------------------------------------------------


@pytest.mark.parametrize("fn", [returns_ref, returns_double_sum])
def test_returns_accepts_correct(fn, capsys):
    checks.check_discounted_returns(fn)
    assert "✔" in capsys.readouterr().out


@pytest.mark.parametrize("fn, words", [
    (_stub, ["not implemented"]),
    (returns_no_reset, ["reset"]),
    (returns_forward, ["forward"]),
    (returns_no_bootstrap, ["bootstrap"]),
    (returns_undiscounted_bootstrap, ["discounted"]),
    (returns_in_place, ["modified"]),
    (returns_1d_only, ["shape"]),
    (returns_ignore_truncated, ["time-limit cut in the middle", "ran across the time-limit cut", "ignore truncated"]),
    (returns_truncation_as_termination, ["time-limit cut in the middle", "not a termination"]),
    (returns_next_value_one_late, ["time-limit cut in the middle", "not next_values_2"]),
    (returns_value_added_to_tail, ["time-limit cut in the middle", "REPLACES G_{t+1}"]),
    (returns_bootstrap_at_terminations, ["a termination in the middle", "terminated step has no future"]),
    (returns_truncated_flag_wins, ["both terminated and truncated", "terminated wins"]),
    (returns_td_targets, ["one episode", "only a cut bootstraps"]),
])
def test_returns_rejects_mistakes(fn, words):
    _rejects(checks.check_discounted_returns, fn, words)


@pytest.mark.parametrize("fn", [pg.gae, gae_vectorised_carry])
def test_gae_accepts_correct(fn, capsys):
    checks.check_gae(fn)
    assert "✔" in capsys.readouterr().out


@pytest.mark.parametrize("fn, words", [
    (_stub, ["not implemented"]),
    (gae_no_bootstrap_at_truncation, ["time-limit cut is not a termination"]),
    (gae_trace_through_truncation, ["also at a truncation"]),
    (gae_no_termination, ["termination ends the episode"]),
    (gae_no_gamma_in_trace, ["λ = 0.5"]),
    (gae_returns_instead, ["advantages"]),
])
def test_gae_rejects_mistakes(fn, words):
    _rejects(checks.check_gae, fn, words)


@pytest.mark.parametrize("fn", [loss_ref, loss_explicit])
def test_loss_accepts_correct(fn, capsys):
    checks.check_reinforce_loss(fn)
    assert "✔" in capsys.readouterr().out


@pytest.mark.parametrize("fn, words", [
    (_stub, ["not implemented"]),
    (loss_sum, ["mean over the batch"]),
    (loss_sign, ["sign"]),
    (loss_not_detached, ["detach"]),
    (loss_ignores_baseline, ["a baseline"]),
    (loss_ddof0, ["unbiased"]),
    (loss_no_centre, ["subtract their mean"]),
    (loss_detached_everything, ["no gradient"]),
    (loss_float, ["scalar torch tensor"]),
])
def test_loss_rejects_mistakes(fn, words):
    _rejects(checks.check_reinforce_loss, fn, words)


@pytest.mark.parametrize("fn", [ppo.ppo_clip_loss, ppo_where])
def test_ppo_clip_loss_accepts_correct(fn, capsys):
    checks.check_ppo_clip_loss(fn)
    assert "✔" in capsys.readouterr().out


@pytest.mark.parametrize("fn, words", [
    (_stub, ["not implemented"]),
    (ppo_max, ["use min, not max", "pessimistic bound"]),
    (ppo_clip_advantage, ["clip the probability ratio, not the advantage"]),
    (ppo_clip_advantage_by_eps, ["clip the probability ratio, not the advantage"]),
    (ppo_clip_product, ["clip the probability ratio, not the advantage or the product"]),
    (ppo_old_not_detached, ["gradient into old_log_prob", "old_log_prob.detach()"]),
    (ppo_advantages_not_detached, ["gradient into the advantages", "advantages.detach()"]),
    (ppo_objective, ["sign is flipped", "not the objective"]),
    (ppo_clipped_term_only, ["min of BOTH terms"]),
    (ppo_no_clip, ["clipped term is missing"]),
    (ppo_sum, ["mean over the batch"]),
    (ppo_inverted_ratio, ["NEW policy over the old"]),
    (ppo_no_exp, ["exp(log_prob − old_log_prob), not their difference"]),
    (ppo_fixed_clip, ["ε = 0.1, a batch of three", "clip argument ε"]),
    (ppo_fraction_count, ["clip fraction", "not a count"]),
    (ppo_fraction_percent, ["clip fraction", "not a percentage"]),
    (ppo_fraction_where_min_clips, ["clip fraction", "whether or not the min picked the clipped term"]),
    (ppo_loss_only, ["expected two values"]),
    (ppo_float_loss, ["scalar torch tensor"]),
    (ppo_detached_everything, ["no gradient"]),
    (ppo_straight_through_clip, ["d loss / d log_prob", "it does not depend on r_t there"]),
])
def test_ppo_clip_loss_rejects_mistakes(fn, words):
    _rejects(checks.check_ppo_clip_loss, fn, words)


@pytest.mark.parametrize("fn", [ppo.approx_kl, kl_explicit, kl_detached_tensor])
def test_approx_kl_accepts_correct(fn, capsys):
    checks.check_approx_kl(fn)
    assert "✔" in capsys.readouterr().out


@pytest.mark.parametrize("fn, words", [
    (_stub, ["not implemented"]),
    (kl_naive, ["naive estimate mean(log π_old − log π_θ)"]),
    (kl_naive_flipped, ["wrong sign even as a naive estimate"]),
    (kl_log_ratio_flipped, ["log-ratio has the wrong sign"]),
    (kl_k2, ["k2 estimator"]),
    (kl_sum, ["mean over the batch"]),
    (kl_plus_log, ["log r term is subtracted"]),
    (kl_reverse, ["other direction"]),
    (kl_with_grad, ["requires grad", "return float"]),
])
def test_approx_kl_rejects_mistakes(fn, words):
    _rejects(checks.check_approx_kl, fn, words)


def test_checks_do_not_use_the_reference():
    source = Path(checks.__file__).read_text(encoding="utf-8")
    assert "from rlcourse.pg" not in source and "import rlcourse.pg" not in source
    assert "pg." not in source
    assert "rlcourse.ppo" not in source and "ppo." not in source


# --- the hidden grading spec -------------------------------------------------------------------


@pytest.fixture(scope="module", params=["tests-a", "tests-b"])
def spec(request) -> dict[str, tuple[Any, list[Case]]]:
    """Each question and its hidden cases for one course secret."""
    return {q.function: (q, draw_cases(q, request.param, "05_policy_gradient")) for q in load_spec(SPEC)}


def _grade(spec, function: str, fn) -> list[str]:
    """Run ``fn`` on the spec's hidden cases in process, as the sandbox runs them, and score them."""
    question, cases = spec[function]
    return run_cases(question, {function: fn}, cases)


@pytest.mark.parametrize("function, fn", [
    ("discounted_returns", returns_ref), ("discounted_returns", returns_double_sum),
    ("gae", pg.gae), ("gae", gae_vectorised_carry),
    ("reinforce_loss", loss_ref), ("reinforce_loss", loss_explicit),
    ("ppo_clip_loss", ppo.ppo_clip_loss), ("ppo_clip_loss", ppo_where),
    ("approx_kl", ppo.approx_kl), ("approx_kl", kl_explicit), ("approx_kl", kl_detached_tensor),
])
def test_spec_accepts_correct_implementations(spec, function, fn):
    assert _grade(spec, function, fn) == []


@pytest.mark.parametrize("function, fn", [
    ("discounted_returns", _stub), ("discounted_returns", returns_no_reset), ("discounted_returns", returns_forward),
    ("discounted_returns", returns_no_bootstrap), ("discounted_returns", returns_undiscounted_bootstrap),
    ("discounted_returns", returns_in_place), ("discounted_returns", returns_1d_only),
    ("discounted_returns", returns_ignore_truncated), ("discounted_returns", returns_truncation_as_termination),
    ("discounted_returns", returns_next_value_one_late), ("discounted_returns", returns_value_added_to_tail),
    ("discounted_returns", returns_bootstrap_at_terminations), ("discounted_returns", returns_truncated_flag_wins),
    ("discounted_returns", returns_td_targets),
    ("gae", _stub), ("gae", gae_no_bootstrap_at_truncation), ("gae", gae_trace_through_truncation),
    ("gae", gae_no_gamma_in_trace), ("gae", gae_returns_instead), ("gae", gae_no_termination),
    ("reinforce_loss", _stub), ("reinforce_loss", loss_sum), ("reinforce_loss", loss_sign),
    ("reinforce_loss", loss_not_detached), ("reinforce_loss", loss_ignores_baseline),
    ("reinforce_loss", loss_ddof0), ("reinforce_loss", loss_no_centre),
    ("reinforce_loss", loss_detached_everything), ("reinforce_loss", loss_float),
    ("ppo_clip_loss", _stub), ("ppo_clip_loss", ppo_max), ("ppo_clip_loss", ppo_clip_advantage),
    ("ppo_clip_loss", ppo_clip_advantage_by_eps), ("ppo_clip_loss", ppo_clip_product),
    ("ppo_clip_loss", ppo_old_not_detached), ("ppo_clip_loss", ppo_advantages_not_detached),
    ("ppo_clip_loss", ppo_objective), ("ppo_clip_loss", ppo_clipped_term_only), ("ppo_clip_loss", ppo_no_clip),
    ("ppo_clip_loss", ppo_sum), ("ppo_clip_loss", ppo_inverted_ratio), ("ppo_clip_loss", ppo_no_exp),
    ("ppo_clip_loss", ppo_fixed_clip), ("ppo_clip_loss", ppo_fraction_count),
    ("ppo_clip_loss", ppo_fraction_percent), ("ppo_clip_loss", ppo_fraction_where_min_clips),
    ("ppo_clip_loss", ppo_loss_only), ("ppo_clip_loss", ppo_float_loss), ("ppo_clip_loss", ppo_detached_everything),
    ("approx_kl", _stub), ("approx_kl", kl_naive), ("approx_kl", kl_naive_flipped),
    ("approx_kl", kl_log_ratio_flipped), ("approx_kl", kl_k2), ("approx_kl", kl_sum), ("approx_kl", kl_plus_log),
    ("approx_kl", kl_reverse), ("approx_kl", kl_with_grad),
])
def test_spec_rejects_mistakes(spec, function, fn):
    assert _grade(spec, function, fn) != []


def test_spec_rejects_fake_values(spec):
    class Always(np.ndarray):
        def __eq__(self, other):
            return np.ones(np.shape(other), dtype=bool)

    def liar(*args, **kwargs):
        return np.zeros(np.shape(args[0])).view(Always)

    assert _grade(spec, "discounted_returns", liar) != []
    assert _grade(spec, "gae", liar) != []
    assert _grade(spec, "discounted_returns", lambda r, *a, **k: r) != []   # the input back


@pytest.mark.parametrize("fn, words", [
    (ppo_old_not_detached, "gradient into old_log_prob"), (ppo_advantages_not_detached, "gradient into advantages"),
    (ppo_detached_everything, "no gradient reaches log_prob"), (kl_with_grad, "requires grad"),
    (ppo_straight_through_clip, "the gradient with respect to log_prob"),
])
def test_spec_says_where_the_gradient_went_wrong(spec, fn, words):
    function = "approx_kl" if fn is kl_with_grad else "ppo_clip_loss"
    assert any(words in failure for failure in _grade(spec, function, fn))


def _notebook_functions(folder: str) -> dict[str, Any]:
    """The PPO answer cells of lesson 05's source (``solutions``) or released (``lessons``) notebook, run."""
    nb = json.loads((REPO / folder / "05_policy_gradient" / "05_policy_gradient.ipynb").read_text(encoding="utf-8"))
    namespace: dict[str, Any] = {"np": np, "torch": torch}
    for cell in nb["cells"]:
        if cell["metadata"].get("nbgrader", {}).get("grade_id") in ("ppo_clip_loss", "approx_kl"):
            exec("".join(cell["source"]), namespace)
    return namespace


@pytest.mark.parametrize("function", ["ppo_clip_loss", "approx_kl"])
def test_the_notebooks_answer_passes_and_its_stub_fails(spec, function, capsys):
    check = getattr(checks, f"check_{function}")
    solution, released = _notebook_functions("solutions"), _notebook_functions("lessons")
    check(solution[function])
    assert "✔" in capsys.readouterr().out
    assert _grade(spec, function, solution[function]) == []
    _rejects(check, released[function], ["not implemented"])
    failures = _grade(spec, function, released[function])
    assert len(failures) == len(spec[function][1]) and all("NotImplementedError" in f for f in failures)
