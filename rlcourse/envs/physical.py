"""Classic-control tasks whose physics can be changed: the simulators of the sim-to-real lesson.

:class:`CartPoleVariableEnv` and :class:`PendulumVariableEnv` are gymnasium's CartPole-v1 and
Pendulum-v1 (subclassed, not copied: the equations of motion are gymnasium's) with their physical
parameters set at construction, by :meth:`~PhysicalParameters.set_parameters`, or per episode by
``reset(options={"parameters": {...}})``. Every reset reports the episode's parameters in
``info["parameters"]``. With the defaults each is exactly its gymnasium task.

Registered as ``rlcourse/CartPoleVariable-v0`` (500 steps, as CartPole-v1) and
``rlcourse/PendulumVariable-v0`` (200 steps, as Pendulum-v1); ``gym.make(id, masspole=0.5)`` fixes a
parameter, ``gym.make(id, randomize={"masspole": [0.05, 1.0]})`` draws it anew at every reset
(:class:`rlcourse.envs.randomization.DomainRandomization`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from gymnasium.envs.classic_control.pendulum import PendulumEnv


def positive_parameter(name: str, value: Any) -> float:
    """``value`` as a float, or a ValueError: every physical parameter here is a positive, finite number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number) or number <= 0:
        raise ValueError(f"{name} must be a positive, finite number, got {value!r}")
    return number


class PhysicalParameters:
    """Mixin for a gymnasium env whose named physical parameters are attributes read by its ``step``.

    A subclass lists them in ``PARAMETERS`` (attribute names of the gymnasium env) and recomputes in
    :meth:`_update_derived` whatever its parent precomputed from them in ``__init__``.
    """

    PARAMETERS: ClassVar[tuple[str, ...]] = ()

    @property
    def parameters(self) -> dict[str, float]:
        """The current physical parameters, by name (a copy)."""
        return {name: float(getattr(self, name)) for name in self.PARAMETERS}

    def set_parameters(self, **parameters: float) -> None:
        """Change some physical parameters; the others keep their values. They take effect at the
        next step, so call this before ``reset`` (as :class:`DomainRandomization` does) to change a
        whole episode. A ValueError for an unknown name or a value that is not positive."""
        unknown = sorted(set(parameters) - set(self.PARAMETERS))
        if unknown:
            raise ValueError(f"unknown physical parameter {', '.join(map(repr, unknown))} of {type(self).__name__}; "
                             f"its parameters are {', '.join(self.PARAMETERS)}")
        checked = {name: positive_parameter(name, value) for name, value in parameters.items()}
        for name, value in checked.items():  # all checked first: a refused call changes nothing
            setattr(self, name, value)
        self._update_derived()

    def _update_derived(self) -> None:
        """Recompute the quantities the parent env derives from the parameters (none by default)."""

    def reset(self, *, seed: int | None = None, options: Mapping[str, Any] | None = None):
        if options and "parameters" in options:
            self.set_parameters(**options["parameters"])
        obs, info = super().reset(seed=seed, options=options)
        return obs, {**info, "parameters": self.parameters}


class CartPoleVariableEnv(PhysicalParameters, CartPoleEnv):
    """CartPole-v1 with settable physics: a pole hinged on a cart pushed left or right by a fixed force.

    The task is Barto, Sutton & Anderson (1983), "Neuronlike adaptive elements that can solve
    difficult learning control problems", IEEE Trans. SMC 13(5); gymnasium integrates the frictionless
    equations of motion (as written correctly by Florian 2007, "Correct equations for the dynamics of
    the cart-pole system") with Euler steps of ``tau`` = 0.02 s.

    Parameters (gymnasium's attribute names): ``masscart`` (kg, 1.0), ``masspole`` (kg, 0.1),
    ``length`` (m, 0.5: *half* the pole's length, pivot to centre of mass), ``force_mag`` (N, 10.0,
    the push of either action) and ``gravity`` (m/s², 9.8). gymnasium's ``step`` reads two derived
    quantities, ``total_mass`` = masscart + masspole and ``polemass_length`` = masspole · length,
    which are recomputed whenever a parameter changes (stale ones would silently simulate the old
    cart-pole). The spaces, thresholds and reward are CartPole-v1's.
    """

    PARAMETERS = ("masscart", "masspole", "length", "force_mag", "gravity")

    def __init__(self, render_mode: str | None = None, sutton_barto_reward: bool = False, *, masscart: float = 1.0,
                 masspole: float = 0.1, length: float = 0.5, force_mag: float = 10.0, gravity: float = 9.8) -> None:
        super().__init__(render_mode=render_mode, sutton_barto_reward=sutton_barto_reward)
        self.set_parameters(masscart=masscart, masspole=masspole, length=length, force_mag=force_mag,
                            gravity=gravity)

    def _update_derived(self) -> None:
        self.total_mass = self.masspole + self.masscart
        self.polemass_length = self.masspole * self.length


class PendulumVariableEnv(PhysicalParameters, PendulumEnv):
    """Pendulum-v1 with settable physics: swing a rod up and hold it with a torque at its pivot.

    gymnasium's pendulum is a uniform rod of mass ``m`` (kg, 1.0) and length ``l`` (m, 1.0) turning
    about one end (moment of inertia m l²/3), so θ̈ = 3g/(2l) sin θ + 3u/(m l²), integrated with
    semi-implicit Euler steps of 0.05 s; ``g`` (m/s², 10.0) is gravity and ``max_torque`` (N·m, 2.0)
    the motor's limit, where the applied torque u saturates.

    The action space is [-max_torque, max_torque] *of construction* and stays so (an agent's spaces
    do not change between episodes): a smaller ``max_torque`` set later is a weaker motor that
    saturates inside the action space; a larger one changes nothing unless the env was built with it.
    gymnasium derives nothing else from the parameters, so nothing else needs recomputing.
    """

    PARAMETERS = ("m", "l", "g", "max_torque")

    def __init__(self, render_mode: str | None = None, *, m: float = 1.0, l: float = 1.0,  # noqa: E741 (gymnasium's name)
                 g: float = 10.0, max_torque: float = 2.0) -> None:
        super().__init__(render_mode=render_mode, g=g)
        self.set_parameters(m=m, l=l, g=g, max_torque=max_torque)
        self.action_space = spaces.Box(-self.max_torque, self.max_torque, shape=(1,), dtype=np.float32)


def cartpole_variable(randomize: Mapping[str, Any] | None = None, **kwargs: Any) -> gym.Env:
    """Entry point of ``rlcourse/CartPoleVariable-v0``: a :class:`CartPoleVariableEnv`, drawing the
    parameters named in ``randomize`` at every reset when given (see :class:`DomainRandomization`).
    As a keyword of ``gym.make``, ``randomize`` is part of the env's spec, so a run's config.json
    records it and copies of the env made from the spec randomise alike."""
    return _maybe_randomized(CartPoleVariableEnv(**kwargs), randomize)


def pendulum_variable(randomize: Mapping[str, Any] | None = None, **kwargs: Any) -> gym.Env:
    """Entry point of ``rlcourse/PendulumVariable-v0`` (see :func:`cartpole_variable`)."""
    return _maybe_randomized(PendulumVariableEnv(**kwargs), randomize)


def _maybe_randomized(env: gym.Env, randomize: Mapping[str, Any] | None) -> gym.Env:
    from rlcourse.envs.randomization import DomainRandomization

    return DomainRandomization(env, randomize) if randomize else env


__all__ = ["CartPoleVariableEnv", "PendulumVariableEnv", "PhysicalParameters", "cartpole_variable",
           "pendulum_variable", "positive_parameter"]
