"""Helpers of the settings dataclasses: choices as Enums, nested settings, one-line checks.

A method's settings are small dataclasses (``dmap.diffusion.settings``, ``dmap.isp.settings``,
``dmap.disp.settings``) that the plugin configs nest, so each setting has one home and one default.
They stay importable without torch. Choices are :class:`Choice` Enums: OmegaConf rejects a typo
when a config is composed, and a member compares equal to its value, so ``SamplerKind.ddim ==
"ddim"``. Built from Python instead of a composed config, a settings class coerces what it is given
(a value for an Enum, a mapping for a nested dataclass) in ``__post_init__``, with :func:`as_choice`
and :func:`nested`.
"""

from __future__ import annotations

import dataclasses
import types
from enum import Enum
from typing import Any, Mapping, TypeVar

from dmap.errors import ConfigError

E = TypeVar("E", bound=Enum)
T = TypeVar("T")


class Choice(str, Enum):
    """A named choice of a setting (the member's name is its value)."""

    def __str__(self) -> str:
        return self.value

    def __repr__(self) -> str:  # listings (dmap-plugins) show the value a config takes
        return repr(self.value)

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


def as_choice(enum: type[E], value: Any, key: str) -> E:
    """``value`` (a member or its value) as a member of ``enum``.

    Raises:
        ConfigError: ``value`` names no member (the message names ``key`` and the choices).
    """
    try:
        return enum(value)
    except ValueError:
        choices = ", ".join(str(m.value) for m in enum)
        raise ConfigError(f"{key}={value!r} is not one of {choices}") from None


def nested(cls: type[T], value: Any) -> T:
    """``value`` as an instance of the settings dataclass ``cls`` (from a mapping of its fields)."""
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        return cls(**value)
    raise ConfigError(f"expected {cls.__name__} settings, got {type(value).__name__}")


def check_range(key: str, value: float, low: float | None = None, high: float | None = None,
                low_open: bool = False) -> None:
    """One-line :class:`ConfigError` unless ``low <= value <= high`` (``low < value`` when ``low_open``)."""
    too_low = low is not None and (value <= low if low_open else not value >= low)
    too_high = high is not None and not value <= high
    if too_low or too_high:
        if low is not None and high is not None:
            bound = f"in {'(' if low_open else '['}{low:g}, {high:g}]"
        elif low is not None:
            bound = f"{'>' if low_open else '>='} {low:g}"
        else:
            bound = f"<= {high:g}"
        raise ConfigError(f"{key}={value} must be {bound}")


def settings_dict(settings: Any) -> dict[str, Any]:
    """A settings dataclass as a JSON-ready dict (nested dataclasses as dicts, choices as values)."""

    def plain(v: Any) -> Any:
        if isinstance(v, Enum):
            return v.value
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    return plain(dataclasses.asdict(settings))


def leaf_settings(cls: type, prefix: str = "") -> dict[str, tuple[Any, Any]]:
    """Every setting of the dataclass ``cls`` and its nested settings, ``{dotted path: (type, default)}``.

    The type is the field's annotation (``typing.get_type_hints``); ``name`` fields are left out.
    """
    import typing

    hints = typing.get_type_hints(cls)
    default = cls()
    out: dict[str, tuple[Any, Any]] = {}
    for f in dataclasses.fields(cls):
        if f.name == "name" and not prefix:
            continue
        value = getattr(default, f.name)
        if dataclasses.is_dataclass(value):
            out.update(leaf_settings(type(value), f"{prefix}{f.name}."))
        else:
            out[f"{prefix}{f.name}"] = (hints[f.name], value)
    return out


def parse_value(kind: Any, text: str) -> Any:
    """``text`` as a value of the annotation ``kind`` (bool, int, float, str, a Choice, Optional of one).

    Raises:
        ValueError: ``text`` is not such a value.
    """
    import typing

    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if typing.get_origin(kind) in (typing.Union, types.UnionType) and args:
        return None if text.lower() in ("null", "none") else parse_value(args[0], text)
    if kind is bool:
        if text.lower() not in ("true", "false", "1", "0"):
            raise ValueError(text)
        return text.lower() in ("true", "1")
    if isinstance(kind, type) and issubclass(kind, Enum):
        return kind(text)
    if kind in (int, float, str):
        return kind(text)
    raise ValueError(f"a setting of type {kind} cannot be set here")


def type_name(kind: Any) -> str:
    """A short name of an annotation for messages (``int``, ``Optional[float]``)."""
    return kind.__name__ if isinstance(kind, type) else str(kind).replace("typing.", "")


def replace_nested(settings: T, changes: Mapping[str, Any]) -> T:
    """A copy of the settings dataclass with ``changes`` applied (a mapping value changes a nested one)."""
    updates = {}
    for key, value in changes.items():
        current = getattr(settings, key)
        updates[key] = replace_nested(current, value) if isinstance(value, Mapping) and \
            dataclasses.is_dataclass(current) else value
    return dataclasses.replace(settings, **updates)
