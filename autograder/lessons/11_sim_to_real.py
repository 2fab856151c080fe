"""Lesson 11 (from simulation to the robot): the question file, one declaration per question.

Every hidden input is drawn from the generator each ``cases`` function is given (the course
secret's), so the public spec does not tell which inputs a class is graded on.

* ``cartpole_accelerations``: random states (every angle, fast spins), forces of both signs and
  zero, random physics far from CartPole-v1's (so stale derived quantities show), compared with
  rlcourse.sim2real's; a tuple, a list or an array of the two accelerations is accepted.
* ``sample_parameters``: random ranges (uniform and log-uniform, wide and narrow) and a seeded
  generator, the function called 600 times in a row on it (``Case.repeat``): every draw within
  its range, fresh draws at every call, each parameter's draws passing a Kolmogorov-Smirnov test
  against its distribution (and failing it against the other scale); across cases
  (``final``), the same seed gives the same draws and another seed others.
* ``cvar``: random returns (ties, one return, hundreds), α from 0.01 to 1 with α·n never within
  1e-6 of a whole number unless exactly whole, compared with rlcourse.sim2real.cvar.
* ``identify_cartpole``: trajectories of random physics and force (random actions, resets when
  the pole falls), observations rounded to float32 as gymnasium returns them, from 60 to 600
  transitions: every estimate within 1% of the physics that made them.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.stats

from autograder.spec import (
    Case,
    Example,
    Forbidden,
    GradedQuestion,
    Mismatch,
    Output,
    Rng,
    as_number,
    describe,
    same_as,
)
from rlcourse import sim2real as ref
from rlcourse.checks import lesson11 as checks

# --------------------------------------------------------------------------- cartpole_accelerations


def _accelerations(state, force, masscart, masspole, length, gravity, total_mass=None, polemass_length=None):
    """gymnasium's equations of motion, with the derived quantities as given (for the mistakes; the
    visible checks do not call rlcourse.sim2real, which is withheld where answers are scored)."""
    x, x_dot, theta, theta_dot = (float(v) for v in state)
    total = masscart + masspole if total_mass is None else total_mass
    pl = masspole * length if polemass_length is None else polemass_length
    sin, cos = math.sin(theta), math.cos(theta)
    temp = (force + pl * theta_dot**2 * sin) / total
    theta_acc = (gravity * sin - cos * temp) / (length * (4.0 / 3.0 - masspole * cos**2 / total))
    return temp - pl * theta_acc * cos / total, theta_acc


def _stale_total_mass(state, force, masscart, masspole, length, gravity):
    """CartPole-v1's total mass 1.1 kg kept, whatever the masses."""
    return _accelerations(state, force, masscart, masspole, length, gravity, total_mass=1.1)


def _stale_polemass_length(state, force, masscart, masspole, length, gravity):
    """CartPole-v1's polemass_length 0.05 kg·m kept."""
    return _accelerations(state, force, masscart, masspole, length, gravity, polemass_length=0.05)


def _halved_length(state, force, masscart, masspole, length, gravity):
    """``length`` taken for the whole pole and halved."""
    return _accelerations(state, force, masscart, masspole, length / 2, gravity)


def _doubled_length(state, force, masscart, masspole, length, gravity):
    """The whole pole's length (2 · length) where the half is meant."""
    return _accelerations(state, force, masscart, masspole, 2 * length, gravity)


def _accelerations_inputs(rng: np.random.Generator) -> list[tuple]:
    inputs = []
    for k in range(60):
        theta = float(rng.uniform(-0.25, 0.25) if k % 3 else rng.uniform(-math.pi, math.pi))
        state = np.array([rng.normal(scale=1.5), rng.normal(scale=1.5), theta, rng.normal(scale=2.0)])
        force = 0.0 if k % 10 == 7 else float(rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 30.0))
        physics = (float(np.exp(rng.uniform(np.log(0.3), np.log(5.0)))),    # masscart
                   float(np.exp(rng.uniform(np.log(0.03), np.log(2.0)))),   # masspole
                   float(rng.uniform(0.1, 2.0)),                            # length (half the pole)
                   float(rng.uniform(1.6, 25.0)))                           # gravity (Moon to Jupiter)
        inputs.append((state, force, *physics))
    return inputs


def accelerations_cases(rng: np.random.Generator) -> list[Case]:
    return same_as(ref.cartpole_accelerations, _accelerations_inputs(rng), "a random cart-pole state and physics",
                   atol=1e-8, rtol=1e-8)


# --------------------------------------------------------------------------- sample_parameters

_NAMES = ("masscart", "masspole", "length", "force_mag", "gravity")
_REPEAT = 600
_KS_P = 1e-6   # a correct sampler fails a case with this probability, per parameter


def _cdf(low: float, high: float, scale: str):
    if scale == "log":
        return lambda x: np.clip((np.log(x) - math.log(low)) / (math.log(high) - math.log(low)), 0.0, 1.0)
    return lambda x: np.clip((x - low) / (high - low), 0.0, 1.0)


def _draws(out: Output, ranges: dict, label: str) -> dict[str, np.ndarray]:
    if out.error:
        raise Mismatch(f"raised {out.error}")
    if len(out.returns) != _REPEAT:
        raise Mismatch("no value came back")
    values: dict[str, list[float]] = {name: [] for name in ranges}
    for got in out.returns:
        if not isinstance(got, dict):
            raise Mismatch(f"returned {describe(got)}, expected a dict name → value")
        if sorted(got) != sorted(ranges):
            raise Mismatch("the dict's keys are not the names of ranges")
        for name, value in got.items():
            values[name].append(as_number(value, f"the value of {name}"))
    out_values = {name: np.array(v) for name, v in values.items()}
    for name, (low, high, _) in ranges.items():
        v = out_values[name]
        if np.any(v < low) or np.any(v > high):
            raise Mismatch(f"a draw of {name} lies outside its range")
    return out_values


def _sampler_case(label: str, ranges: dict, seed: int) -> Case:
    def check(case: Case, out: Output) -> None:
        draws = _draws(out, ranges, label)
        for name, (low, high, scale) in ranges.items():
            values = draws[name]
            if len(np.unique(values)) < _REPEAT // 2:
                raise Mismatch(f"{name}: the same value at many calls (draw anew at every call)")
            if scipy.stats.kstest(values, _cdf(low, high, scale)).pvalue < _KS_P:
                raise Mismatch(f"{name} ({'log-uniform' if scale == 'log' else 'uniform'}): its draws do not "
                               "follow that distribution")

    return Case(label, (ranges, Rng(seed)), check, repeat=_REPEAT)


def sampler_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(6):
        names = rng.choice(_NAMES, size=int(rng.integers(1, 4)), replace=False)
        ranges = {}
        for j, name in enumerate(names):
            scale = "log" if (k + j) % 2 else "uniform"
            low = float(np.exp(rng.uniform(np.log(0.05), np.log(5.0))))
            ratio = float(rng.uniform(8.0, 40.0)) if scale == "log" or k % 3 == 0 else float(rng.uniform(5.0, 20.0))
            ranges[str(name)] = (low, low * ratio, scale)
        seed = int(rng.integers(2**31))
        label = f"random ranges ({', '.join(s for *_, s in ranges.values())})"
        # each range twice with one seed (the same draws), then with another seed (other draws)
        cases += [_sampler_case(label, ranges, seed), _sampler_case(label + ", the same seed again", ranges, seed),
                  _sampler_case(label + ", another seed", ranges, seed + 1)]
    return cases


def sampler_final(cases: list[Case], outputs: list[Output]) -> None:
    for first in range(0, len(cases), 3):
        same, again, other = outputs[first:first + 3]
        if same.returns != again.returns:
            raise Mismatch("the same seed of rng gave other draws: draw from the rng you are given")
        if same.returns == other.returns:
            raise Mismatch("another seed of rng gave the same draws: draw from the rng you are given")


# --------------------------------------------------------------------------- cvar


def _ceil_exact(alpha: float, n: int) -> bool:
    """α·n far from a whole number, or exactly whole in floating point."""
    product = alpha * n
    return product == round(product) or abs(product - round(product)) > 1e-6


def cvar_cases(rng: np.random.Generator) -> list[Case]:
    inputs = []
    while len(inputs) < 60:
        n = int(rng.choice([1, 2, 3, int(rng.integers(4, 30)), int(rng.integers(30, 400))]))
        returns = rng.normal(loc=float(rng.uniform(0, 500)), scale=float(rng.choice([1.0, 50.0, 200.0])), size=n)
        if len(inputs) % 5 == 2:  # CartPole returns: whole numbers with ties, many at the cap of 500
            returns = np.minimum(np.round(rng.uniform(8, 700, size=n)), 500.0)
        alpha = float(rng.choice([0.05, 0.1, 0.2, 0.25, 0.5, 1.0, rng.uniform(0.01, 1.0), rng.uniform(0.01, 0.2)]))
        if _ceil_exact(alpha, n):
            inputs.append((returns if len(inputs) % 2 else returns.tolist(), alpha))
    return same_as(ref.cvar, inputs, "random returns and alpha", atol=1e-9, rtol=1e-9)


_BEST_HINT = "the worst returns are the smallest: average the lowest ⌈α·n⌉, not the highest."


def _cvar_best(returns, alpha):
    """The best α-fraction."""
    return float(np.mean(sorted(returns)[-math.ceil(alpha * len(returns)):]))


def _cvar_percent(returns, alpha):
    """α read as a percentage."""
    return float(np.mean(sorted(returns)[:max(1, math.ceil(alpha / 100 * len(returns)))]))


def _cvar_floor(returns, alpha):
    """⌊α·n⌋ returns."""
    return float(np.mean(sorted(returns)[:max(1, math.floor(alpha * len(returns)))]))


# --------------------------------------------------------------------------- identify_cartpole


def _log(physics: dict, force_mag: float, transitions: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """A log of the Euler cart-pole (float32 observations, as gymnasium's), random actions."""
    states, actions, next_states = [], [], []
    state = rng.uniform(-0.05, 0.05, size=4)
    while len(states) < transitions:
        action = int(rng.integers(2))
        x_acc, theta_acc = ref.cartpole_accelerations(state, force_mag if action else -force_mag, **physics)
        x, x_dot, theta, theta_dot = state
        new = np.array([x + ref.TAU * x_dot, x_dot + ref.TAU * x_acc, theta + ref.TAU * theta_dot,
                        theta_dot + ref.TAU * theta_acc])
        states.append(state.astype(np.float32))
        actions.append(action)
        next_states.append(new.astype(np.float32))
        fell = abs(new[0]) > 2.4 or abs(new[2]) > 12 * 2 * math.pi / 360
        state = rng.uniform(-0.05, 0.05, size=4) if fell else new
    return (np.array(states, dtype=np.float64), np.array(actions, dtype=np.int64),
            np.array(next_states, dtype=np.float64))


def identify_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(12):
        physics = {"masscart": float(rng.uniform(0.5, 3.0)), "masspole": float(rng.uniform(0.05, 1.0)),
                   "length": float(rng.uniform(0.25, 1.5)), "gravity": float(rng.uniform(9.0, 10.5))}
        force_mag = float(rng.uniform(5.0, 20.0))
        transitions = int(rng.choice([60, 150, 600]))
        states, actions, next_states = _log(physics, force_mag, transitions, rng)
        label = f"a logged trajectory ({transitions} transitions)"

        def check(case: Case, out: Output, physics=physics) -> None:
            got = single_dict(out)
            for name, true in physics.items():
                if name not in got:
                    raise Mismatch(f"no {name} in the returned dict")
                value = as_number(got[name], name)
                if abs(value - true) > 0.01 * true:
                    raise Mismatch(f"{name}: more than 1% from the physics that made the log")

        cases.append(Case(label, (states, actions, next_states, force_mag), check))
    return cases


def single_dict(out: Output) -> dict:
    if out.error:
        raise Mismatch(f"raised {out.error}")
    if len(out.returns) != 1 or not isinstance(out.returns[0], dict):
        raise Mismatch(f"returned {describe(out.returns[0]) if out.returns else 'nothing'}, expected a dict")
    return out.returns[0]


# --------------------------------------------------------------------------- the questions

# The simulator computes cartpole_accelerations' answer: stepping it (and dividing the velocity change
# by τ) is not writing the equations. The visible checks step it themselves, which the rule allows.
FORBIDDEN = Forbidden(
    calls=("gymnasium.envs.classic_control.cartpole:CartPoleEnv.step",),
    rule="write the equations of motion with numpy and math; do not step a gymnasium cart-pole (the lesson's "
         "Allowed tools)",
)

_LENGTH_HINT = "length is already half the pole (pivot to centre of mass), as in gymnasium: use it as it is."

QUESTIONS = [
    GradedQuestion(
        "test_cartpole_accelerations", "cartpole_accelerations", accelerations_cases,
        withhold=("rlcourse.envs.real_robot:CartPoleRealEnv._accelerations",),   # the robot's, friction set to 0
        visible=[
            # θ = 0, at rest, F = 10, m_c = m_p = l = 1: M = 2, m_p l = 1; temp = 10/2 = 5;
            # θ̈ = (0 − 1·5)/(1·(4/3 − 1/2)) = −5/(5/6) = −6; ẍ = 5 − 1·(−6)·1/2 = 8
            Example((np.array([0.0, 0.0, 0.0, 0.0]), 10.0, 1.0, 1.0, 1.0, 9.8), (8.0, -6.0),
                    hint="temp = (F + m_p l θ̇² sin θ)/M, θ̈ = (g sin θ − cos θ·temp)/(l(4/3 − m_p cos²θ/M)), "
                         "ẍ = temp − m_p l θ̈ cos θ/M.",
                    mistakes={"total_mass = masscart + masspole: recompute it from the arguments, not CartPole-v1's "
                              "1.1 kg.": _stale_total_mass,
                              "polemass_length = masspole · length: recompute it from the arguments, not "
                              "CartPole-v1's 0.05 kg·m.": _stale_polemass_length,
                              _LENGTH_HINT: _halved_length,
                              "length is half the pole already: do not double it.": _doubled_length}),
            # θ = π/2 (pole horizontal), at rest, F = 0: cos θ = 0, so temp = 0 and
            # θ̈ = g/(l·4/3) = 9.8/(0.5·4/3) = 14.7; ẍ = 0 − m_p l θ̈ · 0 / M = 0
            Example((np.array([0.0, 0.0, math.pi / 2, 0.0]), 0.0, 1.0, 0.1, 0.5, 9.8), (0.0, 14.7),
                    hint="at θ = π/2 the pole falls with θ̈ = g/((4/3) l): gravity on a rod about its end.",
                    mistakes={_LENGTH_HINT: _halved_length,
                              "length is half the pole already: do not double it.": _doubled_length}),
            # θ = π/2, θ̇ = 2, F = 0, m_c = m_p = l = 1: temp = (0 + 1·4·1)/2 = 2;
            # θ̈ = (9.8 − 0)/(1·(4/3 − 0)) = 7.35; ẍ = 2 − 0 = 2 (the spinning pole pulls the cart)
            Example((np.array([0.0, 0.0, math.pi / 2, 2.0]), 0.0, 1.0, 1.0, 1.0, 9.8), (2.0, 7.35),
                    hint="the centrifugal term m_p l θ̇² sin θ pushes the cart: temp = (F + m_p l θ̇² sin θ)/M.",
                    mistakes={"total_mass = masscart + masspole: recompute it from the arguments, not CartPole-v1's "
                              "1.1 kg.": _stale_total_mass,
                              "polemass_length = masspole · length: recompute it from the arguments, not "
                              "CartPole-v1's 0.05 kg·m.": _stale_polemass_length}),
        ],
    ),
    GradedQuestion("test_sample_parameters", "sample_parameters", sampler_cases, final=sampler_final,
                   withhold=("rlcourse.envs.randomization:ParameterRange.sample",),
                   visible=checks.check_sample_parameters),
    GradedQuestion(
        "test_cvar", "cvar", cvar_cases,
        visible=[
            # n = 4, α = 0.5: ⌈0.5·4⌉ = 2 worst returns, 10 and 20: (10 + 20)/2 = 15
            Example(([10.0, 40.0, 20.0, 30.0], 0.5), 15.0,
                    hint="sort the returns and average the ⌈α·n⌉ smallest.",
                    mistakes={_BEST_HINT: _cvar_best, "alpha is a fraction (0.5 is half the returns), not a "
                              "percentage.": _cvar_percent}),
            # n = 8, α = 0.3: α·n = 2.4, ⌈2.4⌉ = 3 worst of 3 1 4 1 5 9 2 6: 1, 1, 2 → 4/3
            Example(([3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0], 0.3), 4.0 / 3.0,
                    hint="k = ⌈α·n⌉ = ⌈2.4⌉ = 3 returns.",
                    mistakes={"round α·n up (⌈2.4⌉ = 3 returns): a fraction of a return counts as a whole one.":
                              _cvar_floor, _BEST_HINT: _cvar_best}),
            # α = 1: every return, the mean (10 + 40 + 20 + 30)/4 = 25
            Example(([10.0, 40.0, 20.0, 30.0], 1.0), 25.0, hint="α = 1 averages every return: the mean."),
        ],
    ),
    GradedQuestion("test_identify_cartpole", "identify_cartpole", identify_cases,
                   visible=checks.check_identify_cartpole),
]
