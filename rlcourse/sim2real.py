"""From simulation to the robot (lesson 11): the reference implementations, small pure functions first.

* :func:`cartpole_accelerations`: the cart-pole's equations of motion for any physics, as gymnasium's
  CartPole-v1 integrates them (Barto, Sutton & Anderson 1983, corrected by Florian 2007);
* :func:`sample_parameters`: one draw of a randomised simulator's parameters (the randomising reset of
  :class:`rlcourse.envs.randomization.DomainRandomization`; Tobin et al. 2017, Peng et al. 2018);
* :func:`cvar`: the mean of the worst fraction of returns, EPOpt's objective (Rajeswaran et al. 2017);
* :func:`identify_cartpole`: least-squares system identification of the cart-pole's physics from a
  logged trajectory;
* :func:`linearized_cartpole` and :func:`lqr_gain`: the linear-quadratic regulator of the upright
  cart-pole, designed on a model (the optimal-control baseline the lesson sets against RL).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

TAU = 0.02
"""CartPole-v1's time step (s): gymnasium integrates with explicit Euler steps of this length."""


def cartpole_accelerations(state, force, masscart, masspole, length, gravity):
    """(ẍ, θ̈) of the frictionless cart-pole in ``state`` = (x, ẋ, θ, θ̇) pushed by ``force`` (N).

    ``length`` is *half* the pole's length (pivot to centre of mass), as in gymnasium. With the
    total mass M = masscart + masspole and m_p l = masspole · length (derived from the arguments,
    never CartPole-v1's 1.1 kg and 0.05 kg·m):

        temp = (F + m_p l θ̇² sin θ) / M
        θ̈ = (g sin θ − cos θ · temp) / (l (4/3 − m_p cos² θ / M))
        ẍ = temp − m_p l θ̈ cos θ / M
    """
    _, _, theta, theta_dot = np.asarray(state, dtype=np.float64)
    total_mass = masscart + masspole
    polemass_length = masspole * length
    sin, cos = np.sin(theta), np.cos(theta)
    temp = (force + polemass_length * theta_dot**2 * sin) / total_mass
    theta_acc = (gravity * sin - cos * temp) / (length * (4.0 / 3.0 - masspole * cos**2 / total_mass))
    x_acc = temp - polemass_length * theta_acc * cos / total_mass
    return float(x_acc), float(theta_acc)


def sample_parameters(ranges, rng):
    """One draw of every parameter: ``ranges`` maps a name to (low, high, "uniform" | "log").

    "uniform" draws from U(low, high); "log" draws log-uniformly, exp(U(log low, log high)), so that
    each factor of 2 in the range is as likely as any other. Every call draws anew from ``rng``
    (a numpy Generator), in the order of ``ranges``: the same seed gives the same draws.
    """
    draws = {}
    for name, spec in ranges.items():
        low, high = float(spec[0]), float(spec[1])
        scale = spec[2] if len(spec) > 2 else "uniform"
        if scale == "log":
            draws[name] = float(math.exp(rng.uniform(math.log(low), math.log(high))))
        elif scale == "uniform":
            draws[name] = float(rng.uniform(low, high))
        else:
            raise ValueError(f"unknown scale {scale!r} for {name}: use 'uniform' or 'log'")
    return draws


def cvar(returns, alpha):
    """Conditional value at risk: the mean of the worst ⌈α·n⌉ of the n ``returns`` (α in (0, 1]).

    α = 1 is the mean return, α → 0 the worst one. EPOpt (Rajeswaran et al. 2017) trains on the
    worst α-fraction of sampled simulators, i.e. maximises this. An α·n that is a whole number up to
    rounding counts as whole (0.3 · 10 is 3 worst returns, not 4).
    """
    values = np.sort(np.asarray(returns, dtype=np.float64).ravel())
    if values.size == 0:
        raise ValueError("cvar of no returns")
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha is a fraction in (0, 1], got {alpha!r}")
    k = max(1, math.ceil(alpha * values.size - 1e-9))
    return float(values[:k].mean())


def identify_cartpole(states, actions, next_states, force_mag, tau=TAU):
    """Least-squares estimates of the cart-pole's masscart, masspole, length (half the pole) and gravity.

    ``states``, ``next_states``: [T, 4] arrays (x, ẋ, θ, θ̇) of T logged transitions of CartPole-v1's
    Euler integrator; ``actions``: [T] actions, 0 (push −force_mag) or 1 (push +force_mag). The force
    must be known: masses and force appear in the equations only through their ratios.

    An Euler step gives the accelerations exactly: ẍ = (ẋ' − ẋ)/τ, θ̈ = (θ̇' − θ̇)/τ. Then

    * the pole equation (4/3) l θ̈ = g sin θ − ẍ cos θ, i.e. θ̈ = (3g/4l) sin θ − (3/4l) ẍ cos θ, is
      linear in a = 3g/(4l) and b = 3/(4l): l = 3/(4b), g = a/b;
    * the cart equation M ẍ = F + m_p l (θ̇² sin θ − θ̈ cos θ), with F = ±force_mag, divided by the
      total mass M = masscart + masspole, is linear in 1/M and m_p l/M: masspole = (m_p l/M)·M / l,
      masscart = M − masspole. (The measured ẍ stays on the left, where its noise does least harm.)

    Returns a dict of floats with the keys "masscart", "masspole", "length" and "gravity".
    """
    s = np.asarray(states, dtype=np.float64)
    s_next = np.asarray(next_states, dtype=np.float64)
    force = np.where(np.asarray(actions) == 1, float(force_mag), -float(force_mag))
    x_acc = (s_next[:, 1] - s[:, 1]) / tau
    theta_acc = (s_next[:, 3] - s[:, 3]) / tau
    theta, theta_dot = s[:, 2], s[:, 3]
    sin, cos = np.sin(theta), np.cos(theta)
    (a, b), *_ = np.linalg.lstsq(np.column_stack([sin, -x_acc * cos]), theta_acc, rcond=None)
    length, gravity = 3.0 / (4.0 * b), a / b
    # The cart equation divided by M, the measured ẍ on the left: ẍ = F/M + (m_p l/M)(θ̇² sin θ − θ̈ cos θ).
    pole_terms = theta_dot**2 * sin - theta_acc * cos
    (inverse_mass, ratio), *_ = np.linalg.lstsq(np.column_stack([force, pole_terms]), x_acc, rcond=None)
    total_mass = 1.0 / inverse_mass
    masspole = ratio * total_mass / length
    return {"masscart": float(total_mass - masspole), "masspole": float(masspole), "length": float(length),
            "gravity": float(gravity)}


def linearized_cartpole(masscart, masspole, length, gravity, tau=TAU):
    """(A, B) of x_{t+1} = A x_t + B F_t: the cart-pole's Euler step linearised about the upright
    pole at rest (sin θ ≈ θ, cos θ ≈ 1, θ̇² ≈ 0), state (x, ẋ, θ, θ̇) and force F in N."""
    total_mass = masscart + masspole
    denominator = length * (4.0 / 3.0 - masspole / total_mass)
    # θ̈ = (g θ − F/M) / denominator;  ẍ = F/M − m_p l θ̈ / M
    theta_theta, theta_force = gravity / denominator, -1.0 / (total_mass * denominator)
    ratio = masspole * length / total_mass
    continuous = np.array([[0.0, 1.0, 0.0, 0.0],
                           [0.0, 0.0, -ratio * theta_theta, 0.0],
                           [0.0, 0.0, 0.0, 1.0],
                           [0.0, 0.0, theta_theta, 0.0]])
    force = np.array([0.0, 1.0 / total_mass - ratio * theta_force, 0.0, theta_force])
    return np.eye(4) + tau * continuous, (tau * force).reshape(4, 1)


def lqr_gain(A, B, Q, R):
    """K of the infinite-horizon discrete LQR, u = −K x minimising Σ x'Qx + u'Ru (Kalman 1960):
    K = (R + B'PB)⁻¹ B'PA with P the solution of the discrete algebraic Riccati equation."""
    from scipy.linalg import solve_discrete_are

    A, B, Q, R = (np.atleast_2d(np.asarray(m, dtype=np.float64)) for m in (A, B, Q, R))
    P = solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def bang_bang(gain) -> Callable[[np.ndarray], int]:
    """The discrete CartPole action of the linear law u = −K x: push right (1) when u > 0, else left (0)."""
    K = np.asarray(gain, dtype=np.float64).reshape(-1)

    def act(obs: np.ndarray) -> int:
        return int(-(K @ np.asarray(obs, dtype=np.float64)) > 0.0)

    return act


__all__ = ["TAU", "bang_bang", "cartpole_accelerations", "cvar", "identify_cartpole",
           "linearized_cartpole", "lqr_gain", "sample_parameters"]
