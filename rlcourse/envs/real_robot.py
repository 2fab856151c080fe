"""A stand-in for a real cart-pole robot: ``rlcourse/CartPoleReal-v0``.

What a simulator trained on CartPole-v1 does not capture, each in the form it takes on hardware:

- **other physics**: the cart, pole and motor are not the nominal 1 kg, 0.1 kg, 0.5 m and 10 N;
- **friction**: Coulomb friction between cart and track, viscous friction at the pivot, in the
  equations of motion of Florian (2007), "Correct equations for the dynamics of the cart-pole
  system" (Barto, Sutton & Anderson 1983 modelled the same frictions with a sign error);
- **actuation delay**: each action reaches the motor one step (0.02 s) late; the first step of an
  episode pushes with no force, as nothing was commanded before it;
- **sensor noise**: each observation is the state plus Gaussian noise.

The spaces, the time step, the thresholds, the reward and the 500-step limit are CartPole-v1's, so a
CartPole policy runs on it unchanged. ``reset(seed=s)`` fixes the initial state and every noise draw.

The parameters are hidden from the student: ``info`` holds none, and the env has no ``masspole``,
``length``, ... attributes (gymnasium's are removed, since they would describe the wrong pole). The
lesson's system identification estimates them from logged trajectories. Instructors and tests find
the true values in :data:`REAL_CARTPOLE` (documented there, not shown to students).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleEnv


@dataclass(frozen=True)
class RealCartPoleParameters:
    """The robot's physics. Units: kg, m (``length`` is half the pole, as in gymnasium), N, m/s²;
    ``cart_friction`` is a Coulomb coefficient (dimensionless), ``pole_friction`` a viscous one
    (N·m·s/rad); ``observation_noise`` the standard deviations of x, ẋ, θ, θ̇; ``delay_steps`` 0 or 1."""

    masscart: float
    masspole: float
    length: float
    force_mag: float
    gravity: float
    cart_friction: float
    pole_friction: float
    observation_noise: tuple[float, float, float, float]
    delay_steps: int = 1

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


REAL_CARTPOLE = RealCartPoleParameters(
    masscart=1.3, masspole=0.3, length=0.9, force_mag=8.0, gravity=9.81,
    cart_friction=0.02, pole_friction=0.005, observation_noise=(0.005, 0.02, 0.003, 0.02), delay_steps=1)
"""The true parameters of ``rlcourse/CartPoleReal-v0``: for instructors and tests only."""

# gymnasium's CartPoleEnv sets these in __init__; on the robot they would describe the nominal pole.
_SIMULATOR_ATTRIBUTES = ("gravity", "masscart", "masspole", "total_mass", "length", "polemass_length", "force_mag")


class CartPoleRealEnv(CartPoleEnv):
    """CartPole-v1's interface over hidden physics with friction, a one-step delay and sensor noise
    (see the module docstring). ``physics`` replaces :data:`REAL_CARTPOLE`, for tests and instructors."""

    def __init__(self, render_mode: str | None = None, physics: RealCartPoleParameters = REAL_CARTPOLE) -> None:
        super().__init__(render_mode=render_mode)
        for name in _SIMULATOR_ATTRIBUTES:
            delattr(self, name)
        if physics.delay_steps not in (0, 1):
            raise ValueError(f"delay_steps must be 0 or 1, got {physics.delay_steps}")
        self._physics = physics
        self._noise_std = np.asarray(physics.observation_noise, dtype=np.float64)
        self._pending_action: int | None = None  # commanded last step, applied this step

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed, options=options)
        self._pending_action = None
        return self._observe(), {}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"{action!r} ({type(action).__name__}) is not a valid action: 0 (left) or 1 (right)")
        if self.state is None:
            raise RuntimeError("call reset before step")
        if self._physics.delay_steps:
            applied, self._pending_action = self._pending_action, int(action)
        else:
            applied = int(action)
        p = self._physics
        force = 0.0 if applied is None else (p.force_mag if applied == 1 else -p.force_mag)
        x, x_dot, theta, theta_dot = self.state
        x_acc, theta_acc = self._accelerations(force, x_dot, theta, theta_dot)
        # Explicit Euler, as CartPole-v1's default integrator.
        x, x_dot = x + self.tau * x_dot, x_dot + self.tau * x_acc
        theta, theta_dot = theta + self.tau * theta_dot, theta_dot + self.tau * theta_acc
        self.state = np.array((x, x_dot, theta, theta_dot), dtype=np.float64)

        terminated = bool(abs(x) > self.x_threshold or abs(theta) > self.theta_threshold_radians)
        if self.steps_beyond_terminated is None:
            reward = 1.0
            if terminated:
                self.steps_beyond_terminated = 0
        else:  # stepping on after the pole fell (gymnasium's env warns; the episode is over either way)
            self.steps_beyond_terminated += 1
            reward = 0.0
        if self.render_mode == "human":
            self.render()
        return self._observe(), reward, terminated, False, {}

    def _accelerations(self, force: float, x_dot: float, theta: float, theta_dot: float) -> tuple[float, float]:
        """(ẍ, θ̈) of Florian (2007) with Coulomb cart friction μc and viscous pivot friction μp.

        The cart friction acts against the cart's velocity with a sign that depends on the normal force
        N_c of the track, itself a function of θ̈: assume N_c > 0, and solve again if it is not.
        """
        p = self._physics
        total_mass, mp_l = p.masscart + p.masspole, p.masspole * p.length
        sin, cos = math.sin(theta), math.cos(theta)
        direction = float(np.sign(x_dot))  # sgn(N_c ẋ) with N_c > 0
        for _ in range(2):
            mu_c = p.cart_friction * direction
            push = (-force - mp_l * theta_dot**2 * (sin + mu_c * cos)) / total_mass + mu_c * p.gravity
            numerator = p.gravity * sin + cos * push - p.pole_friction * theta_dot / mp_l
            theta_acc = numerator / (p.length * (4.0 / 3.0 - p.masspole * cos / total_mass * (cos - mu_c)))
            normal_force = total_mass * p.gravity - mp_l * (theta_acc * sin + theta_dot**2 * cos)
            if normal_force >= 0:
                break
            direction = float(np.sign(normal_force * x_dot))  # the cart presses up on the track: solve again
        x_acc = (force + mp_l * (theta_dot**2 * sin - theta_acc * cos) - mu_c * normal_force) / total_mass
        return x_acc, theta_acc

    def _observe(self) -> np.ndarray:
        noisy = self.state + self._noise_std * self.np_random.standard_normal(4)
        return noisy.astype(np.float32)

    def render(self):
        # gymnasium's drawing reads the pole's half-length; lend it the true one for this frame only.
        self.length = self._physics.length
        try:
            return super().render()
        finally:
            del self.length


__all__ = ["REAL_CARTPOLE", "CartPoleRealEnv", "RealCartPoleParameters"]
