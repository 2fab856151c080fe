"""The visible checks of lesson 02 accept the reference and reject plausible mistakes
with a message that names the input and the likely cause."""

from __future__ import annotations

import numpy as np
import pytest
from _lesson_checks import _stub

from rlcourse.checks import CheckFailed
from rlcourse.checks import lesson02 as checks
from rlcourse.tabular import epsilon_greedy, q_learning_update, sarsa_update

# --- ε-greedy: correct variants that draw differently from the reference ------------------


def eg_choice_first(q_values, epsilon, rng):
    """Correct, but draws the tie-break before deciding whether to explore."""
    q = np.asarray(q_values)
    greedy = int(rng.choice(np.flatnonzero(q == q.max())))
    if rng.random() < epsilon:
        return int(rng.integers(q.size))
    return greedy


def eg_probabilities(q_values, epsilon, rng):
    """Correct, by sampling from the action probabilities in one draw."""
    q = np.asarray(q_values)
    best = q == q.max()
    probs = epsilon / q.size + (1 - epsilon) * best / best.sum()
    return int(rng.choice(q.size, p=probs))


# --- ε-greedy: mistakes ------------------------------------------------------------------


def eg_argmax(q_values, epsilon, rng):
    if rng.random() < epsilon:
        return int(rng.integers(len(q_values)))
    return int(np.argmax(q_values))


def eg_explore_excludes_greedy(q_values, epsilon, rng):
    q = np.asarray(q_values)
    greedy = int(rng.choice(np.flatnonzero(q == q.max())))
    if rng.random() < epsilon:
        return int(rng.choice([a for a in range(q.size) if a != greedy]))
    return greedy


def eg_global_random(q_values, epsilon, rng):
    # The mistake under test: numpy's global generator instead of the rng argument.
    q = np.asarray(q_values)
    if np.random.random() < epsilon:  # noqa: NPY002
        return int(np.random.randint(q.size))  # noqa: NPY002
    return int(np.random.choice(np.flatnonzero(q == q.max())))  # noqa: NPY002


def eg_inverted(q_values, epsilon, rng):
    q = np.asarray(q_values)
    if rng.random() < 1 - epsilon:
        return int(rng.integers(q.size))
    return int(rng.choice(np.flatnonzero(q == q.max())))


def eg_returns_array(q_values, epsilon, rng):
    q = np.asarray(q_values)
    return rng.choice(np.flatnonzero(q == q.max()), size=1)


def eg_returns_float(q_values, epsilon, rng):
    return float(eg_choice_first(q_values, epsilon, rng))


def eg_argmin(q_values, epsilon, rng):
    return int(np.argmin(q_values))


def eg_modifies_input(q_values, epsilon, rng):
    q_values += 1e-9 * rng.random(len(q_values))  # tie-breaking noise, in place
    return int(np.argmax(q_values)) if rng.random() >= epsilon else int(rng.integers(len(q_values)))


@pytest.mark.parametrize("fn", [epsilon_greedy, eg_choice_first, eg_probabilities])
def test_epsilon_greedy_accepts_correct_implementations(fn, capsys):
    checks.check_epsilon_greedy(fn)
    assert capsys.readouterr().out.startswith("✔ epsilon_greedy")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["not implemented", "NotImplementedError"]),
        (eg_argmax, ["[1, 3, 3, 0]", "np.argmax", "half"]),
        (eg_explore_excludes_greedy, ["epsilon=1", "greedy one included"]),
        (eg_global_random, ["seeded alike", "rng"]),
        (eg_inverted, ["epsilon=0", "never explore"]),
        (eg_returns_array, ["ndarray", "int(...)"]),
        (eg_returns_float, ["float", "int"]),
        (eg_argmin, ["Expected probabilities", "Got frequencies"]),
        (eg_modifies_input, ["changed q_values", "don't modify"]),
    ],
)
def test_epsilon_greedy_rejects_mistakes(fn, words):
    with pytest.raises(CheckFailed) as info:
        checks.check_epsilon_greedy(fn)
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in:\n{message}"


def test_epsilon_greedy_mixture_hint_names_the_exploration_mistake():
    def excludes_greedy_from_mixture(q_values, epsilon, rng):
        # Right at ε = 0 and (for two or more actions) wrong only when mixing.
        q = np.asarray(q_values)
        if epsilon in (0.0, 1.0):
            return eg_choice_first(q, epsilon, rng)
        return eg_explore_excludes_greedy(q, epsilon, rng)

    with pytest.raises(CheckFailed) as info:
        checks.check_epsilon_greedy(excludes_greedy_from_mixture)
    message = str(info.value)
    assert "epsilon=0.3" in message and "1 - eps" in message and "greedy one too" in message


def test_epsilon_greedy_tolerances_are_five_standard_errors():
    for q, _eps, n, _seed, probs, tol in checks.EPSILON_GREEDY_CASES.values():
        p = np.asarray(probs)
        assert len(p) == len(q) and np.isclose(p.sum(), 1.0)
        assert np.all(tol >= 5 * np.sqrt(p * (1 - p) / n) - 1e-12)


# --- update rules --------------------------------------------------------------------------


def ql_bootstraps_on_terminal(Q, s, a, r, s_next, terminated, alpha, gamma):
    td = r + gamma * np.max(Q[s_next]) - Q[s, a]
    Q[s, a] += alpha * td
    return td


def ql_uses_q_of_a(Q, s, a, r, s_next, terminated, alpha, gamma):
    td = (r if terminated else r + gamma * Q[s_next, a]) - Q[s, a]
    Q[s, a] += alpha * td
    return td


def ql_copies_table(Q, s, a, r, s_next, terminated, alpha, gamma):
    Q = Q.copy()
    return q_learning_update(Q, s, a, r, s_next, terminated, alpha, gamma)


def ql_returns_new_value(Q, s, a, r, s_next, terminated, alpha, gamma):
    q_learning_update(Q, s, a, r, s_next, terminated, alpha, gamma)
    return Q[s, a]


def ql_returns_nothing(Q, s, a, r, s_next, terminated, alpha, gamma):
    q_learning_update(Q, s, a, r, s_next, terminated, alpha, gamma)


def ql_no_alpha(Q, s, a, r, s_next, terminated, alpha, gamma):
    target = r if terminated else r + gamma * np.max(Q[s_next])
    td = target - Q[s, a]
    Q[s, a] = target
    return td


def ql_error_after_update(Q, s, a, r, s_next, terminated, alpha, gamma):
    target = r if terminated else r + gamma * np.max(Q[s_next])
    Q[s, a] += alpha * (target - Q[s, a])
    return target - Q[s, a]


def ql_updates_whole_row(Q, s, a, r, s_next, terminated, alpha, gamma):
    target = r if terminated else r + gamma * np.max(Q[s_next])
    td = target - Q[s, a]
    Q[s] += alpha * td
    return td


def ql_no_gamma(Q, s, a, r, s_next, terminated, alpha, gamma):
    return q_learning_update(Q, s, a, r, s_next, terminated, alpha, 1.0)


@pytest.mark.parametrize("fn", [q_learning_update])
def test_q_learning_check_accepts_reference(fn, capsys):
    checks.check_q_learning_update(fn)
    assert capsys.readouterr().out.startswith("✔ q_learning_update")


def test_update_checks_call_positionally():
    """Students may name the parameters differently; td_control calls them positionally."""

    def renamed(table, state, action, reward, next_state, done, lr, discount):
        return q_learning_update(table, state, action, reward, next_state, done, lr, discount)

    checks.check_q_learning_update(renamed)


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["q_learning_update is not implemented"]),
        (ql_bootstraps_on_terminal, ["terminated=True", "Q[0, 0] to 1.8, expected 0", "just r"]),
        (ql_uses_q_of_a, ["s_next=1", "max over a′", "expected 1.8"]),
        (ql_copies_table, ["left Q unchanged", "in place"]),
        (ql_returns_new_value, ["Expected:\n1.6", "Got:\n1.8", "new Q[s, a]"]),
        (ql_returns_nothing, ["returned None", "1.6"]),
        (ql_no_alpha, ["replaced Q[s, a] by the target"]),
        (ql_error_after_update, ["Expected:\n1.6", "Got:\n0.8", "returned"]),
        (ql_updates_whole_row, ["changed Q[0, 1] too", "only Q[0, 0]"]),
        (ql_no_gamma, ["gamma"]),
    ],
)
def test_q_learning_check_rejects_mistakes(fn, words):
    with pytest.raises(CheckFailed) as info:
        checks.check_q_learning_update(fn)
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in:\n{message}"


def sarsa_uses_max(Q, s, a, r, s_next, a_next, terminated, alpha, gamma):
    return q_learning_update(Q, s, a, r, s_next, terminated, alpha, gamma)


def sarsa_bootstraps_on_terminal(Q, s, a, r, s_next, a_next, terminated, alpha, gamma):
    return sarsa_update(Q, s, a, r, s_next, a_next, False, alpha, gamma)


def sarsa_uses_a_not_a_next(Q, s, a, r, s_next, a_next, terminated, alpha, gamma):
    return sarsa_update(Q, s, a, r, s_next, a, terminated, alpha, gamma)


def sarsa_returns_target(Q, s, a, r, s_next, a_next, terminated, alpha, gamma):
    td = sarsa_update(Q, s, a, r, s_next, a_next, terminated, alpha, gamma)
    return td + (Q[s, a] - alpha * td)  # the old Q[s, a] + δ = the target


def test_sarsa_check_accepts_reference(capsys):
    checks.check_sarsa_update(sarsa_update)
    assert capsys.readouterr().out.startswith("✔ sarsa_update")


@pytest.mark.parametrize(
    "fn, words",
    [
        (_stub, ["sarsa_update is not implemented"]),
        (sarsa_uses_max, ["a_next=2", "Q[0, 1] to 0.8, expected 0.35", "would be Q-learning"]),
        (sarsa_bootstraps_on_terminal, ["terminated=True", "just r"]),
        (sarsa_uses_a_not_a_next, ["a_next"]),
        (sarsa_returns_target, ["you returned the target"]),
    ],
)
def test_sarsa_check_rejects_mistakes(fn, words):
    with pytest.raises(CheckFailed) as info:
        checks.check_sarsa_update(fn)
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in:\n{message}"


def test_checks_do_not_touch_the_example_table():
    before = checks.Q_EXAMPLE.copy()
    checks.check_q_learning_update(q_learning_update)
    checks.check_sarsa_update(sarsa_update)
    with pytest.raises(CheckFailed):
        checks.check_q_learning_update(ql_bootstraps_on_terminal)
    np.testing.assert_array_equal(checks.Q_EXAMPLE, before)


def test_hand_computed_numbers_match_the_reference():
    """The comments in the checks give hand-computed results; the reference agrees."""
    Q = checks.Q_EXAMPLE.copy()
    assert q_learning_update(Q, 0, 0, -1.0, 1, False, 0.5, 0.9) == pytest.approx(1.6)
    assert Q[0, 0] == pytest.approx(1.8)
    Q = checks.Q_EXAMPLE.copy()
    assert q_learning_update(Q, 0, 0, -1.0, 1, True, 0.5, 0.9) == pytest.approx(-2.0)
    assert Q[0, 0] == pytest.approx(0.0)
    Q = checks.Q_EXAMPLE.copy()
    assert sarsa_update(Q, 0, 1, -1.0, 1, 2, False, 0.5, 0.9) == pytest.approx(2.7)
    assert Q[0, 1] == pytest.approx(0.35)
    Q = checks.Q_EXAMPLE.copy()
    assert sarsa_update(Q, 1, 1, 2.0, 1, 0, False, 0.25, 0.8) == pytest.approx(-0.4)
    assert Q[1, 1] == pytest.approx(3.9)
