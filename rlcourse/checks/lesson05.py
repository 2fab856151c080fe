"""Visible checks for lesson 05 (policy gradient): returns-to-go, GAE and the REINFORCE loss.

Each ``check_*`` function calls the student's implementation on small inputs whose answers are
worked out by hand (in the comments) or by an explicit double sum written here from the
definition, never with :mod:`rlcourse.pg` (the reference the hidden tests use). On success it
prints one line; on failure it raises :class:`~rlcourse.checks.CheckFailed` naming the input,
the expected and the returned values, and a hint aimed at the likely mistake (no reset at a
termination, a forward instead of a backward sum, a return that ignores a time-limit cut or
does not bootstrap there, a bootstrap at a termination, a λ-trace that runs across episodes, a
loss that is summed or has the wrong sign, a baseline that passes gradient, ...).

The PPO part has two more: the clipped surrogate ``ppo_clip_loss`` (its value, clip fraction
and gradients on a batch worked out by hand; hints for max instead of min, a clipped advantage,
old log-probabilities that pass gradient, the objective returned instead of the loss, ...) and
the KL estimate ``approx_kl`` (hints for the naive mean(log π_old − log π_θ), a log-ratio of
the wrong sign, ...).

The hidden grader reads ``reinforce_loss``'s value *and its gradients* (the sandbox computes
them; autograder/lessons/05_policy_gradient.py).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from rlcourse.checks import CheckFailed, call_student, expect_close, passed

# ---------------------------------------------------------------------------------------
# For the hardened grader
# ---------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------


def _fmt(x: Any) -> str:
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0:
        return f"{float(arr):g}"
    return "[" + ", ".join(_fmt(v) for v in arr) + "]"


def _numpy_result(got: Any, call: str, shape: tuple[int, ...], name: str) -> np.ndarray:
    if got is None:
        raise CheckFailed(f"{call} returned None.\nHint: {name} must return an array of shape {shape}.")
    try:
        import torch

        if isinstance(got, torch.Tensor):
            got = got.detach().double().numpy()
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    try:
        arr = np.asarray(got, dtype=np.float64)
    except (TypeError, ValueError):
        raise CheckFailed(f"{call} returned {type(got).__name__} {got!r}; expected numbers of shape {shape}.") from None
    if arr.shape != shape:
        raise CheckFailed(f"{call} returned shape {arr.shape}; expected {shape} (the shape of rewards).\n"
                          "Hint: one value per time step (and per environment for [T, N] input).")
    return arr


def _hint(got: np.ndarray, mistakes: dict[str, Any], default: str) -> str:
    for text, values in mistakes.items():
        values = np.asarray(values, dtype=float)
        if values.shape == got.shape and np.allclose(got, values, atol=1e-6):
            return text
    return default


# ---------------------------------------------------------------------------------------
# discounted_returns
# ---------------------------------------------------------------------------------------

#: (label, kwargs, expected, mistakes). Worked by hand, with
#: G_t = r_t + γ(1 − term_t)·[trunc_t·next_values_t + (1 − trunc_t)·G_{t+1}], the last step a cut:
#:   one episode of three rewards 1, γ = 0.9: G = [1 + 0.9·1.9, 1 + 0.9·1, 1] = [2.71, 1.9, 1].
#:   rewards [1, 2, 3, 4], terminated at t = 1, γ = 0.5, next value 10: G_3 = 4 + 0.5·10 = 9,
#:   G_2 = 3 + 0.5·9 = 7.5, G_1 = 2 (terminal: no future), G_0 = 1 + 0.5·2 = 2.
#:   rewards [1, 2, 3, 4], cut by a time limit at t = 1 (V of its real final state 10), the next
#:   episode terminated at t = 3, γ = 0.5: G_3 = 4, G_2 = 3 + 0.5·4 = 5 (episode two);
#:   G_1 = 2 + 0.5·10 = 7, G_0 = 1 + 0.5·7 = 4.5 (episode one, bootstrapped at the cut).
#:   rewards [1, 2, 3], step 1 terminated and truncated at once, γ = 0.5: G_2 = 3 + 0.5·6 = 6,
#:   G_1 = 2 (terminated wins), G_0 = 1 + 0.5·2 = 2.
_NO_CUT_3, _NO_CUT_4 = np.zeros(3, dtype=bool), np.zeros(4, dtype=bool)
_AT_TERMINATIONS = ("a terminated step has no future: G_t = r_t there (multiply by 1 − terminated_t); "
                    "next_values is never read at a termination.")
_ONLY_AT_CUTS = ("only a cut bootstraps (a truncated step, or the last step): elsewhere the tail is G_{t+1}, the "
                 "sampled rewards, not γ·next_values_t.")
RETURNS_CASES = [
    ("one episode", dict(rewards=np.array([1.0, 1.0, 1.0]), terminated=np.array([False, False, True]),
                         truncated=_NO_CUT_3, gamma=0.9),
     [2.71, 1.9, 1.0],
     {"that is the forward cumulative sum: G_t sums the rewards from t ON (r_t + γ r_{t+1} + …), so loop "
      "backwards from the last step.": [1.0, 1.9, 2.71],
      "did you leave out γ? G_t = r_t + γ(1 − d_t) G_{t+1}.": [3.0, 2.0, 1.0],
      _ONLY_AT_CUTS: [1.0, 1.0, 1.0]}),
    ("a termination in the middle and a bootstrap value",
     dict(rewards=np.array([1.0, 2.0, 3.0, 4.0]), terminated=np.array([0.0, 1.0, 0.0, 0.0]), truncated=_NO_CUT_4,
          gamma=0.5, next_values=10.0),
     [2.0, 2.0, 7.5, 9.0],
     {"the return must reset at a termination: G_1 = r_1 = 2 because step 1 ends its episode; "
      "multiply G_{t+1} by (1 − terminated_t).": [3.875, 5.75, 7.5, 9.0],
      "the last step counts as a cut: G_{T−1} = r_{T−1} + γ·next_values_{T−1} unless it terminated "
      "(it is the value of the state AFTER the last step).": [2.0, 2.0, 5.0, 4.0],
      "the bootstrap value is discounted: G_{T−1} = r_{T−1} + γ·next_values_{T−1}, not r_{T−1} + "
      "next_values_{T−1}.": [2.0, 2.0, 10.0, 14.0],
      _AT_TERMINATIONS: [4.5, 7.0, 7.5, 9.0],
      _ONLY_AT_CUTS: [6.0, 2.0, 8.0, 9.0]}),
    ("γ = 0", dict(rewards=np.array([3.0, -1.0, 2.0]), terminated=np.array([False, False, False]),
                   truncated=_NO_CUT_3, gamma=0.0, next_values=5.0), [3.0, -1.0, 2.0], {}),
    ("γ = 1, two episodes", dict(rewards=np.array([1.0, 1.0, 1.0, 1.0, 1.0]),
                                 terminated=np.array([False, True, False, False, True]),
                                 truncated=np.zeros(5, dtype=bool), gamma=1.0),
     [2.0, 1.0, 3.0, 2.0, 1.0], {}),
    # time-major [T, N] = [3, 2]: env 0 terminates at t = 1, env 1 runs on and is bootstrapped from 4.
    #   env 0 (γ = 0.5, next value 2): G_2 = 1 + 0.5·2 = 2, G_1 = 1, G_0 = 1 + 0.5·1 = 1.5
    #   env 1 (next value 4): G_2 = 0 + 0.5·4 = 2, G_1 = 2 + 0.5·2 = 3, G_0 = 0 + 0.5·3 = 1.5
    ("time-major [T, N] input with one bootstrap value per env",
     dict(rewards=np.array([[1.0, 0.0], [1.0, 2.0], [1.0, 0.0]]),
          terminated=np.array([[False, False], [True, False], [False, False]]),
          truncated=np.zeros((3, 2), dtype=bool), gamma=0.5,
          next_values=np.array([[0.0, 0.0], [0.0, 0.0], [2.0, 4.0]])),
     [[1.5, 1.5], [1.0, 3.0], [2.0, 2.0]],
     {"with [T, N] input, time is axis 0 and each column is one environment: loop over t = T−1 … 0 "
      "and update all N running returns at once.": [[1.5, 1.0], [2.0, 2.0], [2.0, 2.0]]}),
    ("a time-limit cut in the middle",
     dict(rewards=np.array([1.0, 2.0, 3.0, 4.0]), terminated=np.array([0.0, 0.0, 0.0, 1.0]),
          truncated=np.array([0.0, 1.0, 0.0, 0.0]), gamma=0.5, next_values=np.array([5.0, 10.0, 6.0, 8.0])),
     [4.5, 7.0, 5.0, 4.0],
     {"the return ran across the time-limit cut at t = 1 into the next episode (G_1 used G_2): did you "
      "ignore truncated? At a truncated step the tail is γ·next_values_t, the value of the real state after "
      "the cut, not G_{t+1}.": [3.25, 4.5, 5.0, 4.0],
      "a time-limit cut is not a termination: the episode would have gone on, so bootstrap there, "
      "G_1 = r_1 + γ·next_values_1 = 2 + 0.5·10.": [2.0, 2.0, 5.0, 4.0],
      "next_values_t is already V(s_{t+1}), the value of the state after step t: at the cut at t = 1 use "
      "next_values_1, not next_values_2.": [3.5, 5.0, 5.0, 4.0],
      "at a cut next_values_t REPLACES G_{t+1} (the rest of the episode is unknown); it is not added to "
      "it.": [5.75, 9.5, 5.0, 4.0],
      _AT_TERMINATIONS: [4.5, 7.0, 7.0, 8.0],
      _ONLY_AT_CUTS: [3.5, 7.0, 6.0, 4.0]}),
    ("a step both terminated and truncated",
     dict(rewards=np.array([1.0, 2.0, 3.0]), terminated=np.array([False, True, False]),
          truncated=np.array([False, True, False]), gamma=0.5, next_values=np.array([5.0, 10.0, 6.0])),
     [2.0, 2.0, 6.0],
     {"step 1 is terminated AND truncated (the time limit came as the episode ended): the state is "
      "terminal, so terminated wins and G_1 = r_1 = 2, without γ·next_values_1.": [4.5, 7.0, 6.0]}),
]


def check_discounted_returns(discounted_returns: Callable) -> None:
    """Returns-to-go on hand-computed inputs: backward sum, reset at terminations, a discounted
    bootstrap at the last step, γ = 0 and 1, time-major [T, N] input, a bootstrap at a time-limit
    cut that must not leak into the next episode, terminated winning over truncated, inputs left
    unchanged."""
    name = "discounted_returns"
    for label, kwargs, want, mistakes in RETURNS_CASES:
        originals = {k: np.copy(v) for k, v in kwargs.items()}
        call = f"{name}(" + ", ".join(f"{k}={_fmt(v) if np.ndim(v) < 2 else np.asarray(v).tolist()}"
                                      for k, v in kwargs.items()) + ")"
        given = {k: np.copy(v) if isinstance(v, np.ndarray) else v for k, v in kwargs.items()}
        got = call_student(discounted_returns, **given, name=name)
        arr = _numpy_result(got, call, np.shape(want), name)
        hint = _hint(arr, mistakes, "G_t = r_t + γ(1 − terminated_t)·[truncated_t·next_values_t + (1 − truncated_t)·"
                                    "G_{t+1}], computed from the last step backwards; the last step bootstraps "
                                    "from next_values_{T−1} unless it terminated.")
        expect_close(arr, want, what=f"the returns ({label})", inputs=call, hint=hint, atol=1e-6)
        for k, v in originals.items():
            if isinstance(v, np.ndarray) and not np.array_equal(given[k], v):
                raise CheckFailed(f"{call} modified {k}.\nHint: build a new array for the result.")
    passed(f"{name}: backward sum, resets at terminations, bootstraps at time-limit cuts and the end, [T] and [T, N]")


# ---------------------------------------------------------------------------------------
# gae
# ---------------------------------------------------------------------------------------


def _gae_by_double_sum(rewards, values, next_values, terminated, truncated, gamma, lam) -> np.ndarray:
    """Â_t = Σ_{l=0}^{L} (γλ)^l δ_{t+l}, L the steps left in t's episode, straight from the definition."""
    r, v, v2 = (np.asarray(x, dtype=float) for x in (rewards, values, next_values))
    term, trunc = np.asarray(terminated, dtype=float), np.asarray(truncated, dtype=float)
    delta = r + gamma * (1 - term) * v2 - v
    out = np.zeros_like(r)
    for t in range(len(r)):
        for k in range(t, len(r)):
            out[t] += (gamma * lam) ** (k - t) * delta[k]
            if term[k] or trunc[k]:
                break
    return out


#: One rollout of five steps: an episode terminates at t = 1, the next one is cut by a time
#: limit at t = 3 (its real final state has value next_values[3] = 5), then a new one starts.
GAE_ROLLOUT = dict(
    rewards=np.array([1.0, 1.0, 1.0, 1.0, 0.5]),
    values=np.array([2.0, 1.0, 3.0, 2.0, 1.0]),
    next_values=np.array([1.0, 7.0, 2.0, 5.0, 2.0]),
    terminated=np.array([False, True, False, False, False]),
    truncated=np.array([False, False, False, True, False]),
)


def _gae_mistakes(case: dict, gamma: float, lam: float) -> dict[str, np.ndarray]:
    c = {k: np.asarray(v, dtype=float) for k, v in case.items()}
    no_bootstrap_at_trunc = dict(c, terminated=np.maximum(c["terminated"], c["truncated"]))
    trace_through_trunc = dict(c, truncated=np.zeros_like(c["truncated"]))
    trace_through_all = dict(trace_through_trunc, terminated=np.zeros_like(c["terminated"]))
    return {
        "a time-limit cut is not a termination: at a truncated step δ_t still bootstraps, "
        "δ_t = r_t + γ·next_values_t − values_t (only terminated steps drop the next value); the "
        "λ-sum stops there all the same.": _gae_by_double_sum(**no_bootstrap_at_trunc, gamma=gamma, lam=lam),
        "the λ-sum must stop at the end of an episode, also at a truncation: carry Â_{t+1} only with the "
        "factor γλ(1 − terminated_t)(1 − truncated_t).": _gae_by_double_sum(**trace_through_trunc, gamma=gamma,
                                                                            lam=lam),
        "a termination ends the episode: δ_t must drop next_values_t there (multiply it by "
        "1 − terminated_t), and the λ-sum must stop at terminations and truncations.":
            _gae_by_double_sum(**trace_through_all, gamma=gamma, lam=lam),
    }


def check_gae(gae: Callable) -> None:
    """GAE on a rollout with a termination and a truncation, for λ = 0, 0.5, 1 and γ = 0.9, against
    the double sum Σ_l (γλ)^l δ_{t+l}; λ = 0 is δ_t, λ = 1 is G_t − V(s_t); also [T, N] input."""
    name = "gae"
    for gamma, lam, note in ((0.9, 0.0, "λ = 0 (one-step TD errors)"), (0.9, 1.0, "λ = 1 (G_t − V(s_t))"),
                             (0.9, 0.5, "λ = 0.5"), (1.0, 0.95, "γ = 1, λ = 0.95")):
        case = {k: v.copy() for k, v in GAE_ROLLOUT.items()}
        call = f"{name}({', '.join(f'{k}={_fmt(v)}' for k, v in case.items())}, gamma={gamma:g}, lam={lam:g})"
        got = call_student(gae, *case.values(), gamma, lam, name=name)
        arr = _numpy_result(got, call, (5,), name)
        for k, v in case.items():
            if not np.array_equal(v, GAE_ROLLOUT[k]):
                raise CheckFailed(f"{call} modified {k}.\nHint: build a new array for the result.")
        want = _gae_by_double_sum(**GAE_ROLLOUT, gamma=gamma, lam=lam)
        hint = _hint(arr, _gae_mistakes(GAE_ROLLOUT, gamma, lam),
                     "δ_t = r_t + γ(1 − terminated_t)·next_values_t − values_t, and Â_t = δ_t + "
                     "γλ(1 − terminated_t)(1 − truncated_t)·Â_{t+1}, from the last step backwards with Â_T = 0.")
        expect_close(arr, want, what=f"the advantages for {note}", inputs=call, hint=hint, atol=1e-6)
    # λ = 0 worked by hand: δ = [1 + 0.9·1 − 2, 1 − 1 (terminal), 1 + 0.9·2 − 3, 1 + 0.9·5 − 2, 0.5 + 0.9·2 − 1]
    assert np.allclose(_gae_by_double_sum(**GAE_ROLLOUT, gamma=0.9, lam=0.0), [-0.1, 0.0, -0.2, 3.5, 1.3])
    # time-major [T, N]: two copies of the rollout side by side, the second with rewards doubled.
    stacked = {k: np.stack([v, 2 * v if k == "rewards" else v], axis=1) for k, v in GAE_ROLLOUT.items()}
    got = call_student(gae, *stacked.values(), 0.9, 0.5, name=name)
    call = f"{name}(the same rollout as [T, N] = [5, 2], the second column with doubled rewards, gamma=0.9, lam=0.5)"
    arr = _numpy_result(got, call, (5, 2), name)
    columns = [{k: v[:, j] for k, v in stacked.items()} for j in range(2)]
    want = np.stack([_gae_by_double_sum(**c, gamma=0.9, lam=0.5) for c in columns], axis=1)
    expect_close(arr, want, what="the advantages", inputs=call, atol=1e-6,
                 hint="with [T, N] input, time is axis 0 and each column is one environment; loop over t only.")
    passed(f"{name}: δ bootstraps through truncation but not termination, the λ-sum stops at both, "
           "λ = 0 and 1 are the limits, [T] and [T, N]")


# ---------------------------------------------------------------------------------------
# reinforce_loss
# ---------------------------------------------------------------------------------------


def check_reinforce_loss(reinforce_loss: Callable) -> None:
    """The REINFORCE surrogate on a batch of three: its value −mean(log π · (G − b)), its gradient
    −(G − b)/B with respect to log π, no gradient into the baseline, and the normalised weights."""
    import torch

    name = "reinforce_loss"
    log_probs = [-0.5, -1.0, -2.0]
    returns = [3.0, 1.0, 2.0]
    baseline = [1.0, 2.0, 0.5]
    cases = [
        # weights G = [3, 1, 2]: loss = −(−1.5 − 1 − 4)/3 = 6.5/3; d loss/d log π = −G/3
        ("no baseline", None, False, 6.5 / 3, [-1.0, -1 / 3, -2 / 3]),
        # weights G − b = [2, −1, 1.5]: loss = −(−1 + 1 − 3)/3 = 1; gradient −(G − b)/3
        ("a baseline", baseline, False, 1.0, [-2 / 3, 1 / 3, -0.5]),
    ]
    # normalised weights: w = (G − b − mean)/std (unbiased std, as torch's .std()), mean 0.8333
    w = np.array([2.0, -1.0, 1.5])
    w = (w - w.mean()) / (w.std(ddof=1) + 1e-8)
    cases.append(("a baseline, normalize_weights=True", baseline, True, float(-(np.array(log_probs) * w).mean()),
                  list(-w / 3)))
    for label, base, normalize, want_loss, want_grad in cases:
        lp = torch.tensor(log_probs, requires_grad=True)
        b = None if base is None else torch.tensor(base, requires_grad=True)
        call = (f"{name}(log_probs={_fmt(log_probs)}, returns={_fmt(returns)}, baseline="
                f"{'None' if base is None else _fmt(base)}, normalize_weights={normalize})")
        loss = call_student(reinforce_loss, lp, torch.tensor(returns), b, normalize_weights=normalize, name=name)
        if not isinstance(loss, torch.Tensor) or loss.numel() != 1:
            raise CheckFailed(f"{call} returned {type(loss).__name__} {loss!r}; expected a scalar torch tensor.\n"
                              "Hint: compute with torch operations on log_probs, so that the loss has a gradient.")
        mistakes = {
            "the sign is flipped: the optimiser MINIMISES the loss, so it must be −mean(log π·(G − b)).":
                -want_loss,
            "use the mean over the batch, not the sum.": 3 * want_loss,
        }
        value = float(loss.detach())
        hint = _hint(np.asarray(value), mistakes, "loss = −mean_t log π(a_t|s_t)·(G_t − b(s_t)).")
        if normalize and np.isclose(value, want_loss, atol=1e-4):
            hint = ""
        elif normalize:
            w0 = np.array([2.0, -1.0, 1.5])
            w0 = (w0 - w0.mean()) / w0.std(ddof=0)
            if np.isclose(value, -(np.array(log_probs) * w0).mean(), atol=1e-5):
                hint = "standardise with the unbiased standard deviation (torch's x.std(), ddof 1) plus 1e-8."
            else:
                hint = "normalize_weights standardises the weights G_t − b(s_t): subtract their mean, divide by " \
                       "(their std + 1e-8)."
        expect_close(value, want_loss, what=f"the loss ({label})", inputs=call, hint=hint, atol=1e-5)
        if not loss.requires_grad:
            raise CheckFailed(f"{call}: the loss has no gradient.\nHint: do not detach log_probs, do not "
                              "convert to numpy; only the weights G − b are constants.")
        loss.backward()
        if lp.grad is None:
            raise CheckFailed(f"{call}: no gradient reached log_probs.")
        expect_close(lp.grad.numpy(), want_grad, what=f"d loss / d log_probs ({label})", inputs=call, atol=1e-5,
                     hint="the gradient with respect to log π(a_t|s_t) is −(G_t − b(s_t))/B.")
        if b is not None and b.grad is not None and torch.any(b.grad != 0):
            raise CheckFailed(
                f"{call}: the loss sends gradient into the baseline (d loss/d baseline = {_fmt(b.grad.numpy())}).\n"
                "Hint: the baseline is a constant in the policy loss (it is fitted by its own value loss); "
                "use baseline.detach() — the returns too."
            )
    passed(f"{name}: −mean log π·(G − b), gradient −(G − b)/B, baseline detached, normalised weights")


# ---------------------------------------------------------------------------------------
# ppo_clip_loss
# ---------------------------------------------------------------------------------------


def _clipped_objective(ratio: np.ndarray, advantages: np.ndarray, clip: float) -> np.ndarray:
    """min(r_t Â_t, clip(r_t, 1 − ε, 1 + ε) Â_t) per sample, from the definition (Schulman et al. 2017, eq. 7)."""
    return np.minimum(ratio * advantages, np.clip(ratio, 1 - clip, 1 + clip) * advantages)


_CLIP_THE_RATIO = ("clip the probability ratio, not the advantage or the product: the second term is "
                   "clip(r_t, 1 − ε, 1 + ε)·Â_t.")

def _ppo_loss_mistakes(r: np.ndarray, a: np.ndarray, e: float) -> list[tuple[str, float]]:
    """(hint, loss) of each typical mistake on ratios r, advantages Â and ε; the first whose loss the
    answer returns names the hint (a fixed ε = 0.2 first: it gives the right loss on the first case,
    so it can only name the hint of the second)."""
    clipped_ratio = np.clip(r, 1 - e, 1 + e)
    return [
        ("use the clip argument ε, not a fixed number.", -float(_clipped_objective(r, a, 0.2).mean())),
        ("the sign is flipped: the optimiser MINIMISES, so return the loss −mean_t min(…), not the objective "
         "L^CLIP itself.", float(_clipped_objective(r, a, e).mean())),
        ("use min, not max: the objective is the smaller of the two terms (the pessimistic bound), so a ratio "
         "that made things worse is never clipped.", -float(np.maximum(r * a, clipped_ratio * a).mean())),
        (_CLIP_THE_RATIO, -float(np.minimum(r * a, r * np.clip(a, 1 - e, 1 + e)).mean())),
        (_CLIP_THE_RATIO, -float(np.minimum(r * a, r * np.clip(a, -e, e)).mean())),
        (_CLIP_THE_RATIO, -float(np.minimum(r * a, np.clip(r * a, 1 - e, 1 + e)).mean())),
        ("take the min of BOTH terms, min(r_t Â_t, clip(r_t, 1 − ε, 1 + ε) Â_t): the clipped term alone also "
         "clips a ratio that made things worse, and the loss would no longer pull it back.",
         -float((clipped_ratio * a).mean())),
        ("the clipped term is missing: −mean_t r_t Â_t is the plain surrogate, which rewards moving r_t without "
         "limit.", -float((r * a).mean())),
        ("use the mean over the batch, not the sum.", -float(_clipped_objective(r, a, e).sum())),
        ("the ratio is the NEW policy over the old one: r_t = exp(log_prob_t − old_log_prob_t).",
         -float(_clipped_objective(1 / r, a, e).mean())),
        ("log_prob and old_log_prob are log-probabilities: the ratio is exp(log_prob − old_log_prob), not their "
         "difference.", -float(_clipped_objective(np.log(r), a, e).mean())),
    ]


#: (label, old log-probabilities, ratios r, advantages Â, ε, loss, clip fraction, d loss/d log_prob).
#: Worked by hand, L^CLIP = mean_t min(r_t Â_t, clip(r_t, 1 − ε, 1 + ε) Â_t), loss = −L^CLIP:
#:   ε = 0.2, r = [1.5, 0.6, 0.5, 1.25, 1], Â = [1, 1, −2, −2, 3]:
#:     r = 1.5,  Â = 1:  min(1.5, 1.2·1) = 1.2    (clipped: the gain stops at 1 + ε)
#:     r = 0.6,  Â = 1:  min(0.6, 0.8·1) = 0.6    (not clipped: this ratio made things worse)
#:     r = 0.5,  Â = −2: min(−1, 0.8·−2) = −1.6   (clipped: the gain stops at 1 − ε)
#:     r = 1.25, Â = −2: min(−2.5, 1.2·−2) = −2.5 (not clipped: worse)
#:     r = 1,    Â = 3:  3                        (inside [0.8, 1.2])
#:   L^CLIP = (1.2 + 0.6 − 1.6 − 2.5 + 3)/5 = 0.14, loss −0.14; |r − 1| > 0.2 for four of five: 0.8.
#:   d loss/d log π_t = −r_t Â_t/5 where the unclipped term is the minimum, 0 where the clipped
#:   one is (flat in r_t): [0, −0.12, 0, 0.5, −0.6].
#:   ε = 0.1, r = [1.15, 1.3, 1.05], Â = [2, −4, 1]: min(2.3, 1.1·2) = 2.2 (clipped),
#:   min(−5.2, 1.1·−4) = −5.2 (worse: not clipped), 1.05 (inside); loss −(2.2 − 5.2 + 1.05)/3 = 0.65,
#:   clip fraction 2/3; gradient [0, −1.3·(−4)/3, −1.05·1/3] = [0, 1.7333, −0.35].
PPO_CASES = [
    ("ε = 0.2, a batch of five", [-1.0, -2.0, -0.5, -1.5, -0.7], [1.5, 0.6, 0.5, 1.25, 1.0],
     [1.0, 1.0, -2.0, -2.0, 3.0], 0.2, -0.14, 0.8, [0.0, -0.12, 0.0, 0.5, -0.6]),
    ("ε = 0.1, a batch of three", [-0.3, -1.2, -0.9], [1.15, 1.3, 1.05], [2.0, -4.0, 1.0], 0.1, 0.65, 2 / 3,
     [0.0, 5.2 / 3, -0.35]),
]


def _fraction_mistakes(ratio: np.ndarray, advantages: np.ndarray, clip: float) -> dict[str, float]:
    outside = np.abs(ratio - 1) > clip
    picked = _clipped_objective(ratio, advantages, clip) < ratio * advantages  # min took the clipped term
    return {
        "the clip fraction is a share of the batch, between 0 and 1, not a count.": float(outside.sum()),
        "the clip fraction is a share between 0 and 1, not a percentage.": 100 * float(outside.mean()),
        "count every sample whose ratio is outside [1 − ε, 1 + ε], |r_t − 1| > ε, whether or not the min "
        "picked the clipped term.": float(picked.mean()),
    }


def _as_number(value: Any, call: str, what: str) -> float:
    """A Python/numpy number, or the value of a one-element tensor, else CheckFailed."""
    import torch

    if isinstance(value, torch.Tensor) and value.numel() == 1:
        return float(value.detach())
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return float(value)
    raise CheckFailed(f"{call} returned {type(value).__name__} {value!r} as {what}; expected a number.")


def check_ppo_clip_loss(ppo_clip_loss: Callable) -> None:
    """The clipped surrogate on two batches worked out by hand: the loss −mean min(r Â, clip(r) Â), the
    clip fraction, the gradient with respect to log_prob (zero where the clip is active), and no gradient
    into old_log_prob or the advantages."""
    import torch

    from rlcourse.checks import check_inputs_unchanged, input_grads

    name = "ppo_clip_loss"
    for label, old, ratio, adv, clip, want_loss, want_fraction, want_grad in PPO_CASES:
        r, a = np.array(ratio), np.array(adv)
        old_t = torch.tensor(old, dtype=torch.float64)
        log_prob = (old_t + torch.log(torch.tensor(ratio, dtype=torch.float64))).requires_grad_()
        old_t.requires_grad_()     # held constant by the loss: no gradient may reach these two
        adv_t = torch.tensor(adv, dtype=torch.float64, requires_grad=True)
        inputs = {"log_prob": log_prob, "old_log_prob": old_t, "advantages": adv_t}
        originals = {k: v.detach().clone() for k, v in inputs.items()}
        call = (f"{name}(log_prob={_fmt(log_prob.detach())}, old_log_prob={_fmt(old)}, advantages={_fmt(adv)}, "
                f"clip={clip:g}) (ratios r = {_fmt(ratio)})")
        got = call_student(ppo_clip_loss, log_prob, old_t, adv_t, clip, name=name)
        check_inputs_unchanged(inputs, originals, call)
        if not isinstance(got, (tuple, list)) or len(got) != 2:
            raise CheckFailed(f"{call} returned {type(got).__name__}; expected two values.\n"
                              "Hint: return (loss, clip_fraction).")
        loss, fraction = got
        if not isinstance(loss, torch.Tensor) or loss.shape != ():
            raise CheckFailed(f"{call} returned a loss of type {type(loss).__name__}"
                              f"{f' and shape {tuple(loss.shape)}' if isinstance(loss, torch.Tensor) else ''}; "
                              "expected a scalar torch tensor (shape ()).\nHint: compute with torch operations "
                              "on the inputs and average with .mean(), so that the loss has a gradient.")
        value = float(loss.detach())
        hint = next((text for text, loss_of_mistake in _ppo_loss_mistakes(r, a, clip)
                     if np.isclose(value, loss_of_mistake, atol=1e-6)),
                    "loss = −mean_t min(r_t Â_t, clip(r_t, 1 − ε, 1 + ε) Â_t), r_t = exp(log_prob_t − old_log_prob_t).")
        expect_close(value, want_loss, what=f"the loss ({label})", inputs=call, hint=hint, atol=1e-6)
        share = _as_number(fraction, call, "the clip fraction")
        hint = next((text for text, v in _fraction_mistakes(r, a, clip).items() if np.isclose(share, v)),
                    "the clip fraction is the share of samples with |r_t − 1| > ε.")
        expect_close(share, want_fraction, what=f"the clip fraction ({label})", inputs=call, hint=hint, atol=1e-6)
        if not loss.requires_grad:
            raise CheckFailed(f"{call}: the loss has no gradient.\nHint: do not detach log_prob or convert it to "
                              "numpy; only old_log_prob and the advantages are constants.")
        grad_lp, grad_old, grad_adv = input_grads(loss, [log_prob, old_t, adv_t])
        if np.any(grad_old != 0):
            raise CheckFailed(
                f"{call}: the loss sends gradient into old_log_prob (d loss/d old_log_prob = {_fmt(grad_old)}).\n"
                "Hint: π_old is the policy that collected the data, a constant of the update: use "
                "old_log_prob.detach() in the ratio.")
        if np.any(grad_adv != 0):
            raise CheckFailed(
                f"{call}: the loss sends gradient into the advantages (d loss/d advantages = {_fmt(grad_adv)}).\n"
                "Hint: Â_t are constants of the policy loss (the critic has its own loss): use advantages.detach().")
        expect_close(grad_lp, want_grad, what=f"d loss / d log_prob ({label})", inputs=call, atol=1e-6,
                     hint="d loss/d log π_t = −r_t Â_t / B where the unclipped term is the minimum, and 0 where "
                          "the clipped term is (it does not depend on r_t there): clip with torch.clamp.")
    passed(f"{name}: −mean min(r Â, clip(r, 1 ± ε) Â), the clip fraction, no gradient where clipped, "
           "old_log_prob and advantages detached")


# ---------------------------------------------------------------------------------------
# approx_kl
# ---------------------------------------------------------------------------------------

#: (label, old log-probabilities, log-probabilities, expected). Worked by hand with
#: k3 = mean_t[(r_t − 1) − log r_t]:
#:   π_old(a_t|s_t) = [0.25, 0.2, 0.5], π_θ(a_t|s_t) = [0.5, 0.8, 0.25]: r = [2, 4, 0.5],
#:   log r = [ln 2, 2 ln 2, −ln 2], so k3 = ((1 − ln 2) + (3 − 2 ln 2) + (−0.5 + ln 2))/3
#:   = (3.5 − 2 ln 2)/3 = 0.70457 (ln 2 = 0.69315).
#:   one sample with log r = 1: (e − 1) − 1 = e − 2 = 0.71828.
KL_CASES = [
    ("three samples, r = [2, 4, 0.5]", np.log([0.25, 0.2, 0.5]), np.log([0.5, 0.8, 0.25]),
     (3.5 - 2 * np.log(2)) / 3),
    ("one sample, log r = 1", [-2.0], [-1.0], np.e - 2),
]

#: The estimate a typical mistake gives, as a function of the log-ratios log r (hint, mistake).
KL_MISTAKES: list[tuple[str, Callable[[np.ndarray], float]]] = [
    ("that is the naive estimate mean(log π_old − log π_θ) = mean(−log r): unbiased, but noisy and often "
     "negative; use mean((r − 1) − log r).", lambda lr: float(np.mean(-lr))),
    ("mean(log π_θ − log π_old) has the wrong sign even as a naive estimate; use mean((r − 1) − log r) with "
     "r = π_θ/π_old.", lambda lr: float(np.mean(lr))),
    ("the log-ratio has the wrong sign: log r_t = log_prob_t − old_log_prob_t (new minus old), and "
     "r_t = exp(log r_t).", lambda lr: float(np.mean(np.exp(-lr) - 1 + lr))),
    ("that is ½·mean((log r)²), the k2 estimator (biased); use mean((r − 1) − log r).",
     lambda lr: float(np.mean(lr**2) / 2)),
    ("use the mean over the batch, not the sum.", lambda lr: float(np.sum(np.exp(lr) - 1 - lr))),
    ("the log r term is subtracted: (r − 1) − log r, which is never negative since log r ≤ r − 1.",
     lambda lr: float(np.mean(np.exp(lr) - 1 + lr))),
    ("that is mean(r log r), an estimate of the other direction, KL(π_θ‖π_old); the lesson asks for "
     "KL(π_old‖π_θ) ≈ mean((r − 1) − log r).", lambda lr: float(np.mean(np.exp(lr) * lr))),
]


def check_approx_kl(approx_kl: Callable) -> None:
    """The k3 estimate mean((r − 1) − log r) of KL(π_old‖π_θ) on two samples worked out by hand, with
    log_prob requiring grad as in training: a plain number comes back."""
    import torch

    name = "approx_kl"
    for label, old, new, want in KL_CASES:
        log_prob = torch.tensor(new, dtype=torch.float64, requires_grad=True)
        old_t = torch.tensor(old, dtype=torch.float64)
        call = f"{name}(log_prob={_fmt(new)}, old_log_prob={_fmt(old)}) ({label})"
        got = call_student(approx_kl, log_prob, old_t, name=name)
        if isinstance(got, torch.Tensor) and got.requires_grad:
            raise CheckFailed(f"{call} returned a tensor that requires grad.\nHint: the estimate is a diagnostic "
                              "of the update, not a loss: compute it on detached tensors and return float(...).")
        value = _as_number(got, call, "the estimate")
        log_ratio = np.asarray(new) - np.asarray(old)
        hint = next((text for text, mistake in KL_MISTAKES if np.isclose(value, mistake(log_ratio), atol=1e-6)),
                    "KL(π_old‖π_θ) ≈ mean_t[(r_t − 1) − log r_t], r_t = exp(log_prob_t − old_log_prob_t).")
        expect_close(value, want, what=f"the KL estimate ({label})", inputs=call, hint=hint, atol=1e-6)
    passed(f"{name}: mean((r − 1) − log r), a plain number")


__all__ = [
    "GAE_ROLLOUT",
    "KL_CASES",
    "PPO_CASES",
    "RETURNS_CASES",
    "check_approx_kl",
    "check_discounted_returns",
    "check_gae",
    "check_ppo_clip_loss",
    "check_reinforce_loss",
]
