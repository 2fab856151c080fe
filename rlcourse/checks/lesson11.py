"""Visible checks for lesson 11 (sim to real) that need more than worked examples.

``cartpole_accelerations`` and ``cvar`` are checked by hand-computed examples declared in the
question file (autograder/lessons/11_sim_to_real.py). Here:

* :func:`check_sample_parameters` checks a sampler by its statistics: every draw inside its
  range, a fresh draw at every call (not one draw kept), the same draws for the same seed of the
  generator it is given (and others for another seed), and the share of draws below the range's
  geometric mean (half of them for a log-uniform range) or its midpoint (half, uniform);
* :func:`check_identify_cartpole` runs the answer on a trajectory logged from gymnasium's
  CartPole dynamics with other physics (rlcourse.envs.physical; random actions, Euler steps): the
  estimates must come within
  2% of the true masscart, masspole, length and gravity.

Neither calls rlcourse.sim2real (the reference the hidden tests use).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from rlcourse.checks import CheckFailed, call_student, passed

# ---------------------------------------------------------------------------------------
# sample_parameters
# ---------------------------------------------------------------------------------------

_RANGES = {"masspole": (0.05, 1.0, "log"), "length": (0.25, 1.0, "uniform")}
_DRAWS = 2000


def _draw(sample_parameters: Callable, rng: np.random.Generator, call: str) -> dict[str, float]:
    got = call_student(sample_parameters, dict(_RANGES), rng, name="sample_parameters")
    if not isinstance(got, dict):
        raise CheckFailed(f"{call} returned {type(got).__name__}, expected a dict name → value.")
    if sorted(got) != sorted(_RANGES):
        raise CheckFailed(f"{call} returned the keys {sorted(got)}, expected {sorted(_RANGES)}: one value per "
                          "parameter of ranges.")
    out = {}
    for name, value in got.items():
        try:
            out[name] = float(value)
        except (TypeError, ValueError):
            raise CheckFailed(f"{call}: the value of {name} is {value!r}, expected a number.") from None
        low, high, _ = _RANGES[name]
        if not low <= out[name] <= high:
            raise CheckFailed(f"{call}: {name} = {out[name]:g} lies outside its range [{low:g}, {high:g}].")
    return out


def check_sample_parameters(sample_parameters: Callable) -> None:
    """Statistics of 2000 draws with ``_RANGES`` from one seeded generator (see the module docstring)."""
    call = f"sample_parameters({_RANGES}, rng)"
    rng = np.random.default_rng(11)
    draws = [_draw(sample_parameters, rng, call) for _ in range(_DRAWS)]
    for name in _RANGES:
        values = np.array([d[name] for d in draws])
        if len(np.unique(values)) < _DRAWS // 2:
            raise CheckFailed(f"{_DRAWS} calls of {call} with one generator gave only {len(np.unique(values))} "
                              f"different values of {name}.\nHint: draw anew at every call (every reset of a "
                              "randomised env): do not draw once and keep the result.")
    again = [_draw(sample_parameters, np.random.default_rng(11), call) for _ in range(2)]
    first = _draw(sample_parameters, np.random.default_rng(11), call)
    if any(d != first for d in again):
        raise CheckFailed(f"{call} with rng = np.random.default_rng(11) gave different values on two calls with a "
                          "fresh generator of the same seed.\nHint: draw from rng (rng.uniform), not from "
                          "np.random or a generator of your own: the seed must decide the draws.")
    if _draw(sample_parameters, np.random.default_rng(12), call) == first:
        raise CheckFailed(f"{call} gave the same values for the seeds 11 and 12.\nHint: draw from the rng you are "
                          "given, not from a generator of your own with a fixed seed.")
    for name, (low, high, scale) in _RANGES.items():
        values = np.array([d[name] for d in draws])
        middle = math.sqrt(low * high) if scale == "log" else (low + high) / 2
        share = float(np.mean(values < middle))
        # half of the draws, within 5.5 standard errors (sqrt(1/4 / 2000) = 0.011)
        if abs(share - 0.5) > 0.06:
            what = "geometric mean √(low·high)" if scale == "log" else "midpoint (low + high)/2"
            hint = ("a log-uniform draw is exp(u) with u uniform between log(low) and log(high): as many draws below "
                    "the geometric mean as above it." if scale == "log" else
                    "a uniform draw is rng.uniform(low, high), not log-uniform: 'uniform' means uniform in the value.")
            raise CheckFailed(f"{call}: {share:.0%} of {_DRAWS} draws of {name} ({scale}, range [{low:g}, {high:g}]) "
                              f"fell below the {what} {middle:.4g}; expected about half.\nHint: {hint}")
    passed(f"sample_parameters: {_DRAWS} draws in range, fresh at each call, decided by the seed, "
           "uniform and log-uniform as asked")


# ---------------------------------------------------------------------------------------
# identify_cartpole
# ---------------------------------------------------------------------------------------

_TRUE = {"masscart": 2.0, "masspole": 0.4, "length": 0.8, "gravity": 9.5}
_FORCE = 12.0


def log_random_actions(env, transitions: int, seed: int) -> tuple[np.ndarray, ...]:
    """(states, actions, next_states) of ``transitions`` steps of random actions on ``env``, a new
    episode whenever one ends: what a log of the robot would hold."""
    rng = np.random.default_rng(seed)
    states, actions, next_states = [], [], []
    obs, _ = env.reset(seed=seed)
    while len(states) < transitions:
        action = int(rng.integers(2))
        next_obs, _, terminated, truncated, _ = env.step(action)
        states.append(obs)
        actions.append(action)
        next_states.append(next_obs)
        obs = env.reset()[0] if terminated or truncated else next_obs
    return np.array(states, dtype=np.float64), np.array(actions), np.array(next_states, dtype=np.float64)


def logged_cartpole(physics: dict[str, float], force_mag: float, transitions: int, seed: int) -> tuple[np.ndarray, ...]:
    """A log (:func:`log_random_actions`) of CartPole-v1's dynamics with ``physics`` and ``force_mag``."""
    from rlcourse.envs.physical import CartPoleVariableEnv

    env = CartPoleVariableEnv(**physics, force_mag=force_mag)
    try:
        return log_random_actions(env, transitions, seed)
    finally:
        env.close()


def check_identify_cartpole(identify_cartpole: Callable) -> None:
    """The estimates from 400 logged transitions within 2% of the physics that made them."""
    states, actions, next_states = logged_cartpole(_TRUE, _FORCE, 400, seed=0)
    call = "identify_cartpole(states, actions, next_states, force_mag=12.0)"
    got = call_student(identify_cartpole, states, actions, next_states, _FORCE, name="identify_cartpole")
    if not isinstance(got, dict):
        raise CheckFailed(f"{call} returned {type(got).__name__}, expected a dict with the keys {sorted(_TRUE)}.")
    missing = sorted(set(_TRUE) - set(got))
    if missing:
        raise CheckFailed(f"{call} returned no {', '.join(missing)}: return the keys {sorted(_TRUE)}.")
    wrong = {}
    for name, true in _TRUE.items():
        try:
            value = float(got[name])
        except (TypeError, ValueError):
            raise CheckFailed(f"{call}: {name} is {got[name]!r}, expected a number.") from None
        if not (math.isfinite(value) and abs(value - true) <= 0.02 * true):
            wrong[name] = value
    if wrong:
        told = ", ".join(f"{n} = {v:.4g} (true {_TRUE[n]:g})" for n, v in wrong.items())
        raise CheckFailed(f"{call} on 400 noise-free transitions of a cart-pole with {_TRUE} and force_mag 12: "
                          f"{told}.\nHint: {_identify_hint(wrong, got)}")
    passed("identify_cartpole: masscart, masspole, length and gravity within 2% from 400 noise-free transitions")


def _identify_hint(wrong: dict[str, float], got: dict[str, Any]) -> str:
    value = {n: float(got[n]) for n in _TRUE}
    if "length" in wrong and abs(value["length"] - 2 * _TRUE["length"]) < 0.02 * _TRUE["length"]:
        return "length is half the pole (pivot to centre of mass), as in gymnasium: l = 3/(4b), not twice that."
    if "gravity" in wrong and "length" not in wrong and abs(value["gravity"] / _TRUE["gravity"] - 0.02) < 0.005:
        return "the accelerations are the velocity differences divided by tau: ẍ = (ẋ' − ẋ)/τ."
    if ("masscart" in wrong or "masspole" in wrong) and not {"length", "gravity"} & set(wrong):
        return ("the pole equation came out right, the cart equation did not: it needs the force of each step, "
                "F = +force_mag for action 1 and −force_mag for action 0 (not 0 for action 0, not the same push "
                "for both).")
    return ("ẍ = (ẋ' − ẋ)/τ and θ̈ = (θ̇' − θ̇)/τ from the logged velocities; fit θ̈ = a sin θ − b ẍ cos θ and "
            "ẍ = F/M + (m_p l/M)(θ̇² sin θ − θ̈ cos θ) by least squares (np.linalg.lstsq), with the "
            "angles and velocities of the state the step started from.")


__all__ = ["check_identify_cartpole", "check_sample_parameters", "log_random_actions", "logged_cartpole"]
