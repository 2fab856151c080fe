"""Hyperparameters as validated dataclasses.

Each algorithm declares one dataclass whose fields carry a help text and a validity check::

    @dataclass
    class DQNConfig(Config):
        learning_rate: float = hp(1e-3, "Adam step size.", positive)

Construction validates every field, so ``DQNConfig(learning_rate=-1)`` fails with a message
naming the field. ``with_overrides(["learning_rate=3e-4"])`` applies ``--set key=value``
strings from the command line; an unknown key fails with the list of known ones.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import types
import typing
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

Check = Callable[[Any], str | None]  # returns an error message, or None when valid


class ConfigError(ValueError):
    """An invalid hyperparameter: the message names the field and what is allowed."""


def hp(default: Any, help: str, check: Check | None = None) -> Any:
    """A config field with a help text and an optional validity check."""
    return dataclasses.field(default=default, metadata={"help": help, "check": check})


def _rule(problem: str, valid: Callable[[Any], bool]) -> Check:
    """A check that answers ``problem`` for the values ``valid`` rejects."""
    return lambda x: None if valid(x) else problem


positive = _rule("must be > 0", lambda x: x > 0)
non_negative = _rule("must be >= 0", lambda x: x >= 0)
unit_interval = _rule("must be in [0, 1]", lambda x: 0 <= x <= 1)
open_unit_interval = _rule("must be in (0, 1]", lambda x: 0 < x <= 1)
positive_int = _rule("must be an integer >= 1", lambda x: isinstance(x, int) and x >= 1)
layer_widths = _rule("must be a non-empty list of positive widths", lambda x: len(x) > 0 and min(map(int, x)) >= 1)


def one_of(*choices: str) -> Check:
    return _rule(f"must be one of {', '.join(map(repr, choices))}", lambda x: x in choices)


# Once per class: get_type_hints evaluates every annotation string, about 1 ms a call, and a config checks each field.
_type_hints = functools.cache(typing.get_type_hints)


def _field_type(cls, name: str) -> tuple[type, bool]:
    """A field's type, and whether it is ``X | None`` (None means "the default rule", e.g. −|A|)."""
    t = _type_hints(cls).get(name, str)
    if isinstance(t, types.UnionType) or typing.get_origin(t) is typing.Union:
        args = typing.get_args(t)
        return next(a for a in args if a is not type(None)), type(None) in args
    return t, False


_BOOLEANS = {"1": True, "true": True, "yes": True, "on": True, "0": False, "false": False, "no": False, "off": False}


def _parse(value: str, target: type, name: str):
    if target is bool:
        if value.strip().lower() not in _BOOLEANS:
            raise ConfigError(f"{name}: expected true or false, got {value!r}")
        return _BOOLEANS[value.strip().lower()]
    if target is int:
        with contextlib.suppress(ValueError):
            if float(value).is_integer():
                return int(float(value))
        raise ConfigError(f"{name}: expected an integer, got {value!r}")
    if target is float:
        if value.strip().lower() == "none":
            return None
        try:
            return float(value)
        except ValueError:
            raise ConfigError(f"{name}: expected a number, got {value!r}") from None
    if target is tuple or typing.get_origin(target) is tuple:
        return tuple(int(v) for v in value.strip("()[] ").split(",") if v.strip())
    return value


@dataclass
class Config:
    """Base class: validation, overrides, (de)serialisation, help."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            target, optional = _field_type(type(self), f.name)
            if value is None and optional:
                continue
            # Accept ints for float fields; reject bools pretending to be numbers.
            if target is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
                setattr(self, f.name, value)
            if target in (int, float) and (isinstance(value, bool) or not isinstance(value, (int, float))):
                raise ConfigError(f"{f.name} must be a number, got {value!r}")
            if target is float and not math.isfinite(value):
                raise ConfigError(f"{f.name} must be finite, got {value!r}")
            check = f.metadata.get("check")
            problem = check(value) if check is not None else None
            if problem:
                raise ConfigError(f"{f.name} {problem}, got {value!r}")
        self.validate()

    def validate(self) -> None:
        """Checks that involve several fields; subclasses raise ConfigError."""

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    def with_overrides(self, overrides: Iterable[str] | dict[str, Any] | None):
        """A copy with ``key=value`` strings (or a dict) applied and validated."""
        if not overrides:
            return self
        if isinstance(overrides, dict):
            items = list(overrides.items())
        else:
            items = []
            for item in overrides:
                if "=" not in item:
                    raise ConfigError(f"--set expects key=value, got {item!r}")
                key, value = item.split("=", 1)
                items.append((key.strip(), value.strip()))
        known = self.field_names()
        changes = {}
        for key, value in items:
            if key not in known:
                raise ConfigError(f"unknown hyperparameter {key!r} for {type(self).__name__}; "
                                  f"known: {', '.join(known)}")
            changes[key] = _parse(value, _field_type(type(self), key)[0], key) if isinstance(value, str) else value
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        unknown = set(data) - set(cls.field_names())
        if unknown:
            raise ConfigError(f"unknown hyperparameters for {cls.__name__}: {', '.join(sorted(unknown))}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})

    @classmethod
    def help_text(cls) -> str:
        return "\n".join(f"  {f.name} = {f.default!r}\n      {f.metadata.get('help', '')}"
                         for f in dataclasses.fields(cls))
