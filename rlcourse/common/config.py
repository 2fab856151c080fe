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


def positive(x) -> str | None:
    return None if x > 0 else "must be > 0"


def non_negative(x) -> str | None:
    return None if x >= 0 else "must be >= 0"


def unit_interval(x) -> str | None:
    return None if 0 <= x <= 1 else "must be in [0, 1]"


def open_unit_interval(x) -> str | None:
    return None if 0 < x <= 1 else "must be in (0, 1]"


def positive_int(x) -> str | None:
    return None if isinstance(x, int) and x >= 1 else "must be an integer >= 1"


def one_of(*choices: str) -> Check:
    def check(x) -> str | None:
        return None if x in choices else f"must be one of {', '.join(map(repr, choices))}"

    return check


@functools.cache
def _type_hints(cls) -> dict:
    """``typing.get_type_hints(cls)``, once per class: it evaluates every annotation string,
    about 1 ms a call, and a config checks each of its fields."""
    return typing.get_type_hints(cls)


def _optional(cls, f: dataclasses.Field) -> bool:
    """True for fields annotated ``X | None`` (None means "the default rule", e.g. −|A|)."""
    t = _type_hints(cls).get(f.name, str)
    union = isinstance(t, types.UnionType) or typing.get_origin(t) is typing.Union
    return union and type(None) in typing.get_args(t)


def _field_type(cls, f: dataclasses.Field) -> type:
    t = _type_hints(cls).get(f.name, str)
    if isinstance(t, types.UnionType) or typing.get_origin(t) is typing.Union:
        t = next(a for a in typing.get_args(t) if a is not type(None))
    return t


def _parse(value: str, target: type, name: str):
    if target is bool:
        lowered = value.strip().lower()
        if lowered in {"1", "true", "yes", "on"}:
            return True
        if lowered in {"0", "false", "no", "off"}:
            return False
        raise ConfigError(f"{name}: expected true or false, got {value!r}")
    if target is int:
        try:
            number = float(value)
        except ValueError:
            raise ConfigError(f"{name}: expected an integer, got {value!r}") from None
        if not number.is_integer():
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
        return int(number)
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
            if value is None and _optional(type(self), f):
                continue
            target = _field_type(type(self), f)
            # Accept ints for float fields; reject bools pretending to be numbers.
            if target is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
                setattr(self, f.name, value)
            if target in (int, float) and (isinstance(value, bool) or not isinstance(value, (int, float))):
                raise ConfigError(f"{f.name} must be a number, got {value!r}")
            if target is float and not math.isfinite(value):
                raise ConfigError(f"{f.name} must be finite, got {value!r}")
            check = f.metadata.get("check")
            if check is not None:
                problem = check(value)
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
        fields = {f.name: f for f in dataclasses.fields(self)}
        changes = {}
        for key, value in items:
            if key not in fields:
                raise ConfigError(
                    f"unknown hyperparameter {key!r} for {type(self).__name__}; known: {', '.join(fields)}"
                )
            if isinstance(value, str):
                value = _parse(value, _field_type(type(self), fields[key]), key)
            changes[key] = value
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        known = set(cls.field_names())
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"unknown hyperparameters for {cls.__name__}: {', '.join(sorted(unknown))}")
        data = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**data)

    @classmethod
    def help_text(cls) -> str:
        lines = []
        for f in dataclasses.fields(cls):
            lines.append(f"  {f.name} = {f.default!r}\n      {f.metadata.get('help', '')}")
        return "\n".join(lines)
