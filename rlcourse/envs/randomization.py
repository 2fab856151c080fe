"""Domain randomisation: new physics at every episode, drawn from given ranges.

A policy trained on one simulator overfits its parameters; one trained on a family of simulators
must do well on all of them, and so, one hopes, on the real system (Tobin et al. 2017, "Domain
randomization for transferring deep neural networks from simulation to the real world"; Peng et al.
2018, "Sim-to-real transfer of robotic control with dynamics randomization").

A range is written ``LOW:HIGH`` (uniform) or ``LOW:HIGH:log`` (log-uniform: uniform in log value,
as suits a scale such as a mass, where 0.05 → 0.1 is as big a change as 0.5 → 1.0); in Python
``(low, high)``, ``(low, high, "log")``, a mapping ``{"low":, "high":, "scale":}`` or a
:class:`ParameterRange`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

SCALES = ("uniform", "log")
RANGE_SYNTAX = "write NAME=LOW:HIGH (uniform) or NAME=LOW:HIGH:log (log-uniform), e.g. masspole=0.05:1.0"

# The sampler's stream is drawn from (seed, this): the parameters and the env's own randomness
# (initial states, noise) come from different streams, so randomising does not shift the other.
_SAMPLER_STREAM = 0x5A4D


@dataclass(frozen=True)
class ParameterRange:
    """Where a parameter is drawn from: [low, high], uniformly or log-uniformly (``scale="log"``)."""

    low: float
    high: float
    scale: str = "uniform"

    @classmethod
    def parse(cls, name: str, spec: Any) -> ParameterRange:
        """``spec`` in any of the module's spellings, checked (a ValueError naming ``name`` and the fix)."""
        if isinstance(spec, ParameterRange):
            low, high, scale = spec.low, spec.high, spec.scale
        elif isinstance(spec, str):
            parts = spec.split(":")
            if len(parts) not in (2, 3):
                raise ValueError(f"malformed range {name}={spec}: {RANGE_SYNTAX}")
            low, high, scale = parts[0], parts[1], parts[2] if len(parts) == 3 else "uniform"
        elif isinstance(spec, Mapping):
            extra = sorted(set(spec) - {"low", "high", "scale"})
            if extra or not {"low", "high"} <= set(spec):
                raise ValueError(f"malformed range for {name}: {dict(spec)!r}; give low, high and optionally "
                                 "scale ('uniform' or 'log')")
            low, high, scale = spec["low"], spec["high"], spec.get("scale", "uniform")
        elif isinstance(spec, (list, tuple)) and len(spec) in (2, 3):
            low, high, scale = spec[0], spec[1], spec[2] if len(spec) == 3 else "uniform"
        else:
            raise ValueError(f"malformed range for {name}: {spec!r}; give (low, high) or (low, high, 'log')")
        try:
            low, high = float(low), float(high)
        except (TypeError, ValueError):
            raise ValueError(f"malformed range for {name}: {spec!r}: LOW and HIGH must be numbers; "
                             f"{RANGE_SYNTAX}") from None
        if scale not in SCALES:
            raise ValueError(f"unknown scale {scale!r} in the range of {name}; use 'uniform' or 'log'")
        if not (math.isfinite(low) and math.isfinite(high)) or low <= 0:
            raise ValueError(f"the range of {name} must lie above 0 (a physical parameter is positive), "
                             f"got {low:g} to {high:g}")
        if low > high:
            raise ValueError(f"the range of {name} is empty: low {low:g} > high {high:g}; swap them")
        return cls(low, high, scale)

    def sample(self, rng: np.random.Generator) -> float:
        if self.scale == "log":
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(rng.uniform(self.low, self.high))

    def as_list(self) -> list:
        """``[low, high, scale]``: the spelling config.json keeps (JSON has no tuples)."""
        return [self.low, self.high, self.scale]


def parse_ranges(specs: str | Iterable[str] | Mapping[str, Any]) -> dict[str, ParameterRange]:
    """Ranges by parameter name from ``"masspole=0.05:1.0,length=0.25:1.0:log"``, a list of such
    strings (one ``--randomize`` each), or a mapping of name → range."""
    if isinstance(specs, Mapping):
        return {str(name): ParameterRange.parse(str(name), spec) for name, spec in specs.items()}
    texts = [specs] if isinstance(specs, str) else list(specs)
    ranges: dict[str, ParameterRange] = {}
    for text in texts:
        for item in filter(None, (part.strip() for part in str(text).split(","))):
            name, sep, spec = item.partition("=")
            name = name.strip()
            if not sep or not name:
                raise ValueError(f"malformed range {item!r}: {RANGE_SYNTAX}")
            if name in ranges:
                raise ValueError(f"{name} is randomised twice; give one range per parameter")
            ranges[name] = ParameterRange.parse(name, spec.strip())
    if not ranges:
        raise ValueError(f"no parameter ranges given: {RANGE_SYNTAX}")
    return ranges


class DomainRandomization(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Draws the env's physical parameters from ``ranges`` at every reset and applies them.

    ``env`` must have physical parameters (``env.unwrapped.set_parameters``: the envs of
    :mod:`rlcourse.envs.physical`); parameters without a range keep their values. ``reset`` returns the
    episode's parameters, drawn and fixed, in ``info["parameters"]``. The draws come from the wrapper's
    own generator, re-seeded by ``reset(seed=s)``: the same ``s`` gives the same sequence of draws
    over that reset and the unseeded ones after it. Parameters passed in ``reset(options={"parameters":
    ...})`` override the draw for that episode.
    """

    def __init__(self, env: gym.Env, ranges: Mapping[str, Any]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, ranges=ranges)  # so gym.make(env.spec) can rebuild it
        gym.Wrapper.__init__(self, env)
        known = getattr(env.unwrapped, "PARAMETERS", None)
        if not callable(getattr(env.unwrapped, "set_parameters", None)) or not known:
            raise ValueError(f"DomainRandomization needs an env with physical parameters, such as "
                             f"rlcourse/CartPoleVariable-v0 or rlcourse/PendulumVariable-v0; "
                             f"{type(env.unwrapped).__name__} has none")
        if isinstance(ranges, str) or not isinstance(ranges, Mapping):
            ranges = parse_ranges(ranges)
        unknown = sorted(set(map(str, ranges)) - set(known))
        if unknown:
            raise ValueError(f"unknown physical parameter {', '.join(map(repr, unknown))} of "
                             f"{type(env.unwrapped).__name__}; randomise some of {', '.join(known)}")
        self.ranges: dict[str, ParameterRange] = parse_ranges(ranges) if ranges else {}
        if not self.ranges:
            raise ValueError(f"no parameter ranges given: {RANGE_SYNTAX}")
        self._sampler: np.random.Generator | None = None

    def sample_parameters(self) -> dict[str, float]:
        """One draw of every randomised parameter (advances the wrapper's generator)."""
        if self._sampler is None:  # never seeded: fresh entropy, as gymnasium does for np_random
            self._sampler = np.random.default_rng()
        return {name: spec.sample(self._sampler) for name, spec in self.ranges.items()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._sampler = np.random.default_rng(np.random.SeedSequence([int(seed), _SAMPLER_STREAM]))
        self.env.unwrapped.set_parameters(**self.sample_parameters())
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, {**info, "parameters": self.env.unwrapped.parameters}


__all__ = ["RANGE_SYNTAX", "SCALES", "DomainRandomization", "ParameterRange", "parse_ranges"]
