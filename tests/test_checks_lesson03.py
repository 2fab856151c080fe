"""The visible checks of lesson 03 accept the reference and correct variants, and reject
plausible mistakes with a message that names the input and the likely cause. The hidden cases
of the grading spec, drawn from two course secrets, accept and reject the same."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from _lesson_checks import _rejects, _stub

from autograder.hidden import run_cases
from autograder.spec import draw_cases, find_spec, load_spec
from rlcourse.checks import lesson03 as checks
from rlcourse.dqn import double_dqn_target, dqn_target
from rlcourse.tabular import double_q_learning_update, q_learning_update
from rlcourse.td3 import clipped_double_q_target

# --- the estimators: correct implementations -------------------------------------------------


def _errors(rng, noise, scale, shape):
    if noise == "normal":
        return rng.normal(0.0, scale, size=shape)
    return rng.uniform(-scale, scale, size=shape)


def max_bias(true_values, noise_scale, n_samples, rng, noise="normal"):
    """The lesson's solution."""
    mu = np.asarray(true_values, dtype=float)
    noisy = mu + _errors(rng, noise, noise_scale, (n_samples, mu.size))
    return float(noisy.max(axis=1).mean() - mu.max())


def max_bias_loop(true_values, noise_scale, n_samples, rng, noise="normal"):
    """Correct, one draw at a time, with standard normals scaled by hand."""
    total = 0.0
    for _ in range(n_samples):
        if noise == "normal":
            errors = noise_scale * rng.standard_normal(len(true_values))
        else:
            errors = noise_scale * (2.0 * rng.random(len(true_values)) - 1.0)
        total += max(q + e for q, e in zip(true_values, errors, strict=True))
    return total / n_samples - max(true_values)


def double_bias(true_values, noise_scale, n_samples, rng, noise="normal"):
    """The lesson's solution."""
    mu = np.asarray(true_values, dtype=float)
    q_a = mu + _errors(rng, noise, noise_scale, (n_samples, mu.size))
    q_b = mu + _errors(rng, noise, noise_scale, (n_samples, mu.size))
    return float(q_b[np.arange(n_samples), q_a.argmax(axis=1)].mean() - mu.max())


def double_bias_evaluate_first(true_values, noise_scale, n_samples, rng, noise="normal"):
    """Correct, drawing the evaluating copy first and picking with take_along_axis."""
    mu = np.asarray(true_values, dtype=float)
    q_b = mu + _errors(rng, noise, noise_scale, (n_samples, mu.size))
    q_a = mu + _errors(rng, noise, noise_scale, (n_samples, mu.size))
    picked = np.take_along_axis(q_b, q_a.argmax(axis=1)[:, None], axis=1)
    return float(np.mean(picked) - np.max(mu))


# --- the estimators: mistakes ------------------------------------------------------------------


def max_no_subtraction(true_values, noise_scale, n_samples, rng, noise="normal"):
    return max_bias(true_values, noise_scale, n_samples, rng, noise) + float(np.max(true_values))


def max_minus_mean(true_values, noise_scale, n_samples, rng, noise="normal"):
    mu = np.asarray(true_values, dtype=float)
    return max_bias(mu, noise_scale, n_samples, rng, noise) + mu.max() - mu.mean()


def max_shared_noise(true_values, noise_scale, n_samples, rng, noise="normal"):
    mu = np.asarray(true_values, dtype=float)
    noisy = mu[None, :] + _errors(rng, noise, noise_scale, (n_samples, 1))   # one error for all actions
    return float(noisy.max(axis=1).mean() - mu.max())


def max_over_samples(true_values, noise_scale, n_samples, rng, noise="normal"):
    mu = np.asarray(true_values, dtype=float)
    noisy = mu + _errors(rng, noise, noise_scale, (n_samples, mu.size))
    return float(noisy.max(axis=0).mean() - mu.max())


def max_scale_as_variance(true_values, noise_scale, n_samples, rng, noise="normal"):
    return max_bias(true_values, math.sqrt(noise_scale), n_samples, rng, noise)


def max_uniform_from_zero(true_values, noise_scale, n_samples, rng, noise="normal"):
    mu = np.asarray(true_values, dtype=float)
    if noise == "uniform":
        errors = rng.uniform(0.0, noise_scale, size=(n_samples, mu.size))
    else:
        errors = rng.normal(0.0, noise_scale, size=(n_samples, mu.size))
    return float((mu + errors).max(axis=1).mean() - mu.max())


def max_always_normal(true_values, noise_scale, n_samples, rng, noise="normal"):
    return max_bias(true_values, noise_scale, n_samples, rng, "normal")


def max_global_rng(true_values, noise_scale, n_samples, rng, noise="normal"):
    return max_bias(true_values, noise_scale, n_samples, np.random.default_rng(), noise)


def max_returns_samples(true_values, noise_scale, n_samples, rng, noise="normal"):
    mu = np.asarray(true_values, dtype=float)
    return (mu + _errors(rng, noise, noise_scale, (n_samples, mu.size))).max(axis=1) - mu.max()


def max_modifies_input(true_values, noise_scale, n_samples, rng, noise="normal"):
    true_values -= true_values.max()    # "normalise" in place
    return max_bias(true_values, noise_scale, n_samples, rng, noise)


def double_is_single(true_values, noise_scale, n_samples, rng, noise="normal"):
    return max_bias(true_values, noise_scale, n_samples, rng, noise)


def double_evaluator_max(true_values, noise_scale, n_samples, rng, noise="normal"):
    mu = np.asarray(true_values, dtype=float)
    _errors(rng, noise, noise_scale, (n_samples, mu.size))
    q_b = mu + _errors(rng, noise, noise_scale, (n_samples, mu.size))
    return float(q_b.max(axis=1).mean() - mu.max())


def double_global_rng(true_values, noise_scale, n_samples, rng, noise="normal"):
    return double_bias(true_values, noise_scale, n_samples, np.random.default_rng(), noise)


def double_no_subtraction(true_values, noise_scale, n_samples, rng, noise="normal"):
    return double_bias(true_values, noise_scale, n_samples, rng, noise) + float(np.max(true_values))


@pytest.mark.parametrize("fn", [max_bias, max_bias_loop])
def test_max_bias_check_accepts_correct_implementations(fn, capsys):
    checks.check_max_estimator_bias(fn)
    assert capsys.readouterr().out.startswith("✔ max_estimator_bias")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["max_estimator_bias is not implemented"]),
        (max_no_subtraction, ["true_values=[3, 3, 3]", "estimate E[max_a (Q(a) + ε_a)] itself"]),
        (max_minus_mean, ["true_values=[0, 100]", "not the mean"]),
        (max_shared_noise, ["true_values=[0, 0]", "independent error for every action", "(n_samples, m)"]),
        (max_over_samples, ["max over the actions of each sample", "axis=1"]),
        (max_scale_as_variance, ["noise_scale=2", "not the variance"]),
        (max_uniform_from_zero, ["noise='uniform'", "centred at 0"]),
        (max_always_normal, ["noise='uniform'", "uniform errors, not normal"]),
        (max_global_rng, ["seeded alike", "rng"]),
        (max_returns_samples, ["one number", "np.mean"]),
        (max_modifies_input, ["changed true_values", "do not modify"]),
    ],
)
def test_max_bias_check_rejects_mistakes(fn, words):
    _rejects(checks.check_max_estimator_bias, fn, words)


@pytest.mark.parametrize("fn", [double_bias, double_bias_evaluate_first])
def test_double_bias_check_accepts_correct_implementations(fn, capsys):
    checks.check_double_estimator_bias(fn)
    assert capsys.readouterr().out.startswith("✔ double_estimator_bias")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["double_estimator_bias is not implemented"]),
        (double_is_single, ["true_values=[0, 0, 0]", "single (max) estimator", "same noisy copy"]),
        (double_evaluator_max, ["[0, 0, 0]"]),
        (double_no_subtraction, ["true_values=[0, 0.5]", "subtract the true maximum"]),
        (double_global_rng, ["seeded alike"]),
    ],
)
def test_double_bias_check_rejects_mistakes(fn, words):
    _rejects(checks.check_double_estimator_bias, fn, words)


def test_estimator_tolerances_are_five_standard_errors():
    """Each tolerance covers ≥ 5 standard errors of a correct estimate (SD of one sample from
    a large simulation), and each expected value agrees with that simulation."""
    rng = np.random.default_rng(0)
    for table, kind in ((checks.MAX_BIAS_CASES, "max"), (checks.DOUBLE_BIAS_CASES, "double")):
        for name, (mu, scale, noise, n, _seed, want, tol) in table.items():
            mu = np.asarray(mu, dtype=float)
            big = 400_000
            q_a = mu + _errors(rng, noise, scale, (big, mu.size))
            if kind == "max":
                samples = q_a.max(axis=1)
            else:
                q_b = mu + _errors(rng, noise, scale, (big, mu.size))
                samples = q_b[np.arange(big), q_a.argmax(axis=1)]
            sd = samples.std()
            assert tol >= 5 * sd / math.sqrt(n) - 1e-12, (name, tol, sd)
            assert abs(samples.mean() - mu.max() - want) <= 6 * sd / math.sqrt(big) + 1e-12, (name, want)


# --- Double Q-learning --------------------------------------------------------------------------


def dq_integer_coin(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng):
    """Correct, with the opposite coin convention (rng.integers(2) == 1 updates Q1)."""
    learner, evaluator = (Q1, Q2) if rng.integers(2) == 1 else (Q2, Q1)
    target = r if terminated else r + gamma * evaluator[s_next, np.argmax(learner[s_next])]
    td = target - learner[s, a]
    learner[s, a] = learner[s, a] + alpha * td
    return td


def dq_random_ties(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng):
    """Correct, breaking argmax ties at random (there are none in the check's tables)."""
    first = rng.random() >= 0.5
    learner, evaluator = (Q1, Q2) if first else (Q2, Q1)
    best = np.flatnonzero(learner[s_next] == learner[s_next].max())
    a_star = int(rng.choice(best))
    target = r + (0.0 if terminated else gamma * evaluator[s_next, a_star])
    td = float(target - learner[s, a])
    learner[s, a] += alpha * td
    return td


def _dq(select_with_learner=True, evaluate_with_other=True, bootstrap_terminal=False, coin=None):
    def update(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng):
        heads = coin() if coin is not None else rng.random() < 0.5
        learner, other = (Q1, Q2) if heads else (Q2, Q1)
        chooser = learner if select_with_learner else other
        evaluator = other if evaluate_with_other else learner
        a_star = int(np.argmax(chooser[s_next]))
        target = r if (terminated and not bootstrap_terminal) else r + gamma * evaluator[s_next, a_star]
        td = float(target - learner[s, a])
        learner[s, a] += alpha * td
        return td

    return update


def dq_other_max(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng):
    learner, other = (Q1, Q2) if rng.random() < 0.5 else (Q2, Q1)
    target = r if terminated else r + gamma * np.max(other[s_next])
    td = float(target - learner[s, a])
    learner[s, a] += alpha * td
    return td


def dq_updates_both(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng):
    td = q_learning_update(Q1, s, a, r, s_next, terminated, alpha, gamma)
    q_learning_update(Q2, s, a, r, s_next, terminated, alpha, gamma)
    return td


def dq_copies(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng):
    return double_q_learning_update(Q1.copy(), Q2.copy(), s, a, r, s_next, terminated, alpha, gamma, rng)


def dq_returns_nothing(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng):
    double_q_learning_update(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng)


def dq_returns_new_value(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng):
    before1 = Q1.copy()
    double_q_learning_update(Q1, Q2, s, a, r, s_next, terminated, alpha, gamma, rng)
    return Q1[s, a] if not np.array_equal(Q1, before1) else Q2[s, a]


_counter = itertools.count()


@pytest.mark.parametrize("fn", [double_q_learning_update, dq_integer_coin, dq_random_ties])
def test_double_q_check_accepts_correct_implementations(fn, capsys):
    checks.check_double_q_learning_update(fn)
    assert capsys.readouterr().out.startswith("✔ double_q_learning_update")


def test_double_q_check_calls_positionally():
    def renamed(table_a, table_b, state, action, reward, next_state, done, lr, discount, generator):
        return double_q_learning_update(table_a, table_b, state, action, reward, next_state, done, lr, discount,
                                        generator)

    checks.check_double_q_learning_update(renamed)


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["double_q_learning_update is not implemented"]),
        (_dq(evaluate_with_other=False), ["plain Q-learning on one table", "OTHER table"]),
        (_dq(select_with_learner=False, evaluate_with_other=False), ["reverse"]),
        (dq_other_max, ["other table's own max"]),
        (_dq(bootstrap_terminal=True), ["terminated=True", "just r"]),
        (_dq(coin=lambda: True), ["Q1 was updated in 100.0%", "probability ½"]),
        (_dq(coin=lambda: np.random.random() < 0.5), ["seeded alike", "rng"]),  # noqa: NPY002
        (_dq(coin=lambda: next(_counter) % 2 == 0), ["different seeds", "counter"]),
        (dq_updates_both, ["changed both Q1 and Q2"]),
        (dq_copies, ["left both tables unchanged", "in place"]),
        (dq_returns_nothing, ["returned None", "TD error"]),
        (dq_returns_new_value, ["the TD error double_q_learning_update returned", "Expected:"]),
    ],
)
def test_double_q_check_rejects_mistakes(fn, words):
    _rejects(checks.check_double_q_learning_update, fn, words)


def test_double_q_hand_computed_numbers_match_the_reference():
    class Coin:
        def __init__(self, value):
            self.value = value

        def random(self):
            return self.value

    for case in checks.DOUBLE_Q_CASES:
        kw = case["kwargs"]
        for which, coin in ((1, 0.25), (2, 0.75)):   # the reference updates Q1 when random() < 0.5
            Q1, Q2 = checks.Q1_EXAMPLE.copy(), checks.Q2_EXAMPLE.copy()
            td = double_q_learning_update(Q1, Q2, *kw.values(), Coin(coin))
            table = Q1 if which == 1 else Q2
            new_value, td_want = case[f"Q{which}"]
            assert table[kw["s"], kw["a"]] == pytest.approx(new_value)
            assert td == pytest.approx(td_want)
        # every listed mistake differs from the right answer, so its hint cannot fire on a correct update
        for values in case["mistakes"].values():
            if values is not None:
                assert not np.isclose(values[0], case["Q1"][0]) and not np.isclose(values[1], case["Q2"][0])


# --- torch targets ------------------------------------------------------------------------------


def ddqn_take_along(reward, terminated, next_q_online, next_q_target, gamma):
    """Correct, with take_along_dim and a boolean mask."""
    best = torch.take_along_dim(next_q_target, next_q_online.argmax(1, keepdim=True), dim=1)[:, 0]
    return torch.where(terminated.bool(), reward, reward + gamma * best)


def ddqn_float64(reward, terminated, next_q_online, next_q_target, gamma):
    """Correct, computing in float64 and returning numpy (the agent accepts arrays)."""
    online, target = next_q_online.double().numpy(), next_q_target.double().numpy()
    idx = online.argmax(axis=1)
    return reward.double().numpy() + gamma * (1 - terminated.double().numpy()) * target[np.arange(len(idx)), idx]


def ddqn_is_dqn(reward, terminated, next_q_online, next_q_target, gamma):
    return dqn_target(reward, terminated, next_q_target, gamma)


def ddqn_swapped(reward, terminated, next_q_online, next_q_target, gamma):
    return double_dqn_target(reward, terminated, next_q_target, next_q_online, gamma)


def ddqn_online_only(reward, terminated, next_q_online, next_q_target, gamma):
    return dqn_target(reward, terminated, next_q_online, gamma)


def ddqn_bootstraps_terminal(reward, terminated, next_q_online, next_q_target, gamma):
    return double_dqn_target(reward, torch.zeros_like(terminated), next_q_online, next_q_target, gamma)


def ddqn_no_gamma(reward, terminated, next_q_online, next_q_target, gamma):
    return double_dqn_target(reward, terminated, next_q_online, next_q_target, 1.0)


def ddqn_keeps_dim(reward, terminated, next_q_online, next_q_target, gamma):
    value = next_q_target.gather(1, next_q_online.argmax(dim=1, keepdim=True))
    return reward[:, None] + gamma * (1 - terminated[:, None]) * value


def ddqn_broadcasts(reward, terminated, next_q_online, next_q_target, gamma):
    value = next_q_target.gather(1, next_q_online.argmax(dim=1, keepdim=True))
    return reward + gamma * (1 - terminated) * value


def ddqn_returns_all_actions(reward, terminated, next_q_online, next_q_target, gamma):
    return reward[:, None] + gamma * (1 - terminated[:, None]) * next_q_target


def ddqn_in_place(reward, terminated, next_q_online, next_q_target, gamma):
    next_q_target.mul_(gamma)
    best = next_q_target.gather(1, next_q_online.argmax(dim=1, keepdim=True)).squeeze(1)
    return reward + (1 - terminated) * best


def ddqn_returns_list(reward, terminated, next_q_online, next_q_target, gamma):
    return double_dqn_target(reward, terminated, next_q_online, next_q_target, gamma).tolist()


@pytest.mark.parametrize("fn", [double_dqn_target, ddqn_take_along, ddqn_float64])
def test_ddqn_check_accepts_correct_implementations(fn, capsys):
    checks.check_double_dqn_target(fn)
    assert capsys.readouterr().out.startswith("✔ double_dqn_target")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["double_dqn_target is not implemented"]),
        (ddqn_is_dqn, ["DQN target", "ONLINE net"]),
        (ddqn_swapped, ["reverse: online selects, target evaluates"]),
        (ddqn_online_only, ["online net's own max"]),
        (ddqn_bootstraps_terminal, ["terminal", "(1 − terminated)"]),
        (ddqn_no_gamma, ["leave out γ"]),
        (ddqn_keeps_dim, ["shape (3, 1)", "squeeze"]),
        (ddqn_broadcasts, ["shape (3, 3)", "broadcasting"]),
        (ddqn_returns_all_actions, ["shape (3, 3)"]),
        (ddqn_in_place, ["modified its input next_q_target", "in-place"]),
        (ddqn_returns_list, ["list", "torch tensor"]),
    ],
)
def test_ddqn_check_rejects_mistakes(fn, words):
    _rejects(checks.check_double_dqn_target, fn, words)


def clipped_stack(reward, terminated, next_q1, next_q2, gamma):
    """Correct, with torch.stack(...).min(0)."""
    both = torch.stack([next_q1.flatten(), next_q2.flatten()])
    return reward + gamma * (1 - terminated) * both.min(dim=0).values


def clipped_max(reward, terminated, next_q1, next_q2, gamma):
    return reward + gamma * (1 - terminated) * torch.maximum(next_q1.reshape(-1), next_q2.reshape(-1))


def clipped_mean(reward, terminated, next_q1, next_q2, gamma):
    return reward + gamma * (1 - terminated) * (next_q1.reshape(-1) + next_q2.reshape(-1)) / 2


def clipped_bootstraps_terminal(reward, terminated, next_q1, next_q2, gamma):
    return clipped_double_q_target(reward, torch.zeros_like(terminated), next_q1, next_q2, gamma)


def clipped_only_q1(reward, terminated, next_q1, next_q2, gamma):
    return reward + gamma * (1 - terminated) * next_q1.reshape(-1)


def clipped_only_q2(reward, terminated, next_q1, next_q2, gamma):
    return reward + gamma * (1 - terminated) * next_q2.reshape(-1)


def clipped_no_gamma(reward, terminated, next_q1, next_q2, gamma):
    return clipped_double_q_target(reward, terminated, next_q1, next_q2, 1.0)


def clipped_broadcasts(reward, terminated, next_q1, next_q2, gamma):
    return reward + gamma * (1 - terminated) * torch.minimum(next_q1, next_q2)


def clipped_keeps_column(reward, terminated, next_q1, next_q2, gamma):
    smaller = torch.minimum(next_q1, next_q2)
    if smaller.ndim == 2:
        return reward[:, None] + gamma * (1 - terminated[:, None]) * smaller
    return reward + gamma * (1 - terminated) * smaller


@pytest.mark.parametrize("fn", [clipped_double_q_target, clipped_stack])
def test_clipped_check_accepts_correct_implementations(fn, capsys):
    checks.check_clipped_double_q_target(fn)
    assert capsys.readouterr().out.startswith("✔ clipped_double_q_target")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["clipped_double_q_target is not implemented"]),
        (clipped_max, ["max(Q1′, Q2′)", "SMALLER"]),
        (clipped_mean, ["mean of the two critics"]),
        (clipped_bootstraps_terminal, ["terminal", "(1 − terminated)"]),
        (clipped_only_q1, ["only next_q1"]),
        (clipped_only_q2, ["only next_q2"]),
        (clipped_no_gamma, ["leave out γ"]),
        (clipped_broadcasts, ["shape (4, 4)", "broadcasting"]),
        (clipped_keeps_column, ["shape (4, 1)", "squeeze"]),
    ],
)
def test_clipped_check_rejects_mistakes(fn, words):
    _rejects(checks.check_clipped_double_q_target, fn, words)


def test_target_hand_computed_numbers_match_the_reference():
    ex = {k: torch.tensor(v) for k, v in checks.DDQN_EXAMPLE.items()}
    assert double_dqn_target(*ex.values(), 0.9).tolist() == pytest.approx([1.9, 1.35, -1.0])
    ex = {k: torch.tensor(v) for k, v in checks.CLIPPED_EXAMPLE.items()}
    assert clipped_double_q_target(*ex.values(), 0.99).tolist() == pytest.approx([1.99, -0.49, -1.0, 0.02])


# --- the hidden cases (autograder/lessons/03_overestimation.py) ----------------------------------
# Drawn from two course secrets: whatever the secret, they pass correct implementations and
# catch the mistakes above. The torch targets get float32 tensors and must return one.

LESSON = "03_overestimation"
SECRETS = ["tests-a", "tests-b"]
HIDDEN = {q.function: q for q in load_spec(find_spec(LESSON))}


def hidden_failures(function, fn, secret):
    question = HIDDEN[function]
    return run_cases(question, {function: fn}, draw_cases(question, secret, LESSON))


@pytest.mark.parametrize("secret", SECRETS)
@pytest.mark.parametrize(
    "function, fn",
    [
        ("max_estimator_bias", max_bias),
        ("double_estimator_bias", double_bias),
        ("double_estimator_bias", double_bias_evaluate_first),
        ("double_q_learning_update", double_q_learning_update),
        ("double_q_learning_update", dq_integer_coin),
        ("double_q_learning_update", dq_random_ties),
        ("double_dqn_target", double_dqn_target),
        ("double_dqn_target", ddqn_take_along),
        ("double_dqn_target", ddqn_float64),
        ("clipped_double_q_target", clipped_double_q_target),
        ("clipped_double_q_target", clipped_stack),
    ],
)
def test_hidden_cases_pass_correct_implementations(secret, function, fn):
    assert hidden_failures(function, fn, secret) == []


@pytest.mark.parametrize("secret", SECRETS)
@pytest.mark.parametrize(
    "function, wrong",
    [
        *[("max_estimator_bias", fn) for fn in (
            max_no_subtraction, max_minus_mean, max_shared_noise, max_over_samples, max_scale_as_variance,
            max_uniform_from_zero, max_always_normal, max_global_rng, max_returns_samples, max_modifies_input)],
        *[("double_estimator_bias", fn) for fn in (
            double_is_single, double_evaluator_max, double_global_rng, double_no_subtraction)],
        *[("double_q_learning_update", fn) for fn in (
            _dq(evaluate_with_other=False), _dq(select_with_learner=False, evaluate_with_other=False), dq_other_max,
            _dq(bootstrap_terminal=True), _dq(coin=lambda: True),
            _dq(coin=lambda: np.random.random() < 0.5),  # noqa: NPY002
            _dq(coin=lambda: next(_counter) % 2 == 0),  # a fair share and "reproducible" at even offsets
            _dq(coin=lambda: next(_counter) % 4 < 2),
            dq_updates_both, dq_copies, dq_returns_nothing, dq_returns_new_value)],
        *[("double_dqn_target", fn) for fn in (
            ddqn_is_dqn, ddqn_swapped, ddqn_online_only, ddqn_bootstraps_terminal, ddqn_no_gamma, ddqn_keeps_dim,
            ddqn_broadcasts, ddqn_returns_all_actions)],
        *[("clipped_double_q_target", fn) for fn in (
            clipped_max, clipped_mean, clipped_bootstraps_terminal, clipped_only_q1, clipped_only_q2,
            clipped_no_gamma, clipped_broadcasts, clipped_keeps_column)],
    ],
)
def test_hidden_cases_fail_typical_mistakes(secret, function, wrong):
    assert hidden_failures(function, wrong, secret)
