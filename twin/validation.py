"""Checks of config fields, shared by every frozen config of the project.

Each check names the config class, the field and the bad value, so a message reads like
``WorldConfig.time_step_s must be positive and finite, got nan``.
"""

from __future__ import annotations

import math
import numbers
from typing import Any


def _value(config: Any, name: str) -> Any:
    return getattr(config, name)


def _fail(config: Any, name: str, what: str) -> ValueError:
    return ValueError(f"{type(config).__name__}.{name} must be {what}, got {_value(config, name)!r}")


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def require_positive(config: Any, *names: str) -> None:
    """Each named field is a finite real number > 0."""
    for name in names:
        v = _value(config, name)
        if not (_is_real(v) and math.isfinite(v) and v > 0):
            raise _fail(config, name, "positive and finite")


def require_non_negative(config: Any, *names: str) -> None:
    """Each named field is a finite real number >= 0."""
    for name in names:
        v = _value(config, name)
        if not (_is_real(v) and math.isfinite(v) and v >= 0):
            raise _fail(config, name, "non-negative and finite")


def require_finite(config: Any, *names: str) -> None:
    """Each named field is a finite real number."""
    for name in names:
        v = _value(config, name)
        if not (_is_real(v) and math.isfinite(v)):
            raise _fail(config, name, "finite")


def require_int(config: Any, name: str, *, minimum: int = 0) -> None:
    """The named field is an integer (not a bool) >= `minimum`."""
    v = _value(config, name)
    ok = isinstance(v, numbers.Integral) and not isinstance(v, bool) and v >= minimum
    if not ok:
        raise _fail(config, name, f"an integer >= {minimum}")


def require_in_range(config: Any, name: str, low: float, high: float, *, low_open: bool = False,
                     high_open: bool = False) -> None:
    """The named field is a finite real number in [low, high] (open ends where asked)."""
    v = _value(config, name)
    ok = _is_real(v) and math.isfinite(v)
    ok = ok and (v > low if low_open else v >= low) and (v < high if high_open else v <= high)
    if not ok:
        lb, hb = "(" if low_open else "[", ")" if high_open else "]"
        raise _fail(config, name, f"in {lb}{low}, {high}{hb}")


def require_choice(config: Any, name: str, choices: tuple) -> None:
    """The named field is one of `choices`."""
    if _value(config, name) not in choices:
        raise _fail(config, name, "one of " + "/".join(map(str, choices)))


def integer_ratio(period_s: float, base_s: float) -> int | None:
    """`period_s` / `base_s` when it is an integer >= 1 (to 1e-9 relative), else None.

    Rates are checked with it: a LiDAR, controller or policy period must be a whole number of
    physics steps; the caller says which in its error.
    """
    ratio = period_s / base_s
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        return None
    return int(n)


def config_from_overrides(cls: type, items: list[str], what: str | None = None) -> tuple[Any, dict]:
    """(cls(**overrides), overrides) for ``NAME=VALUE`` strings naming fields of the frozen dataclass `cls`.

    Values parse by the field's type (bool: true/false/1/0/yes/no/on/off; int; float, finite); a malformed
    item, an unknown or repeated name, a value of the wrong type or the config's own check is a ValueError
    whose message names the culprit (``twin validate --tracker`` and ``perception_replay.py --set`` use it);
    `what` names the settings in the unknown-name message (default: the class name).
    """
    import dataclasses
    import typing

    types = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    words = {"true": True, "1": True, "yes": True, "on": True, "false": False, "0": False, "no": False, "off": False}
    overrides: dict = {}
    for item in items:
        name, sep, text = (part.strip() for part in item.partition("="))
        if not sep or not name:
            raise ValueError(f"takes NAME=VALUE, got {item!r}")
        if name not in names:
            raise ValueError(f"unknown {what or cls.__name__} setting {name!r}; valid: {', '.join(names)}")
        if name in overrides:
            raise ValueError(f"{name} is given twice")
        kind = types[name]
        if kind not in (bool, int, float):
            raise ValueError(f"{name} ({kind}) cannot be set as NAME=VALUE")
        try:
            if kind is bool:
                value = words[text.lower()]
            else:
                value = kind(text)
                if kind is float and not math.isfinite(value):
                    raise ValueError
        except (KeyError, ValueError) as exc:
            what = {bool: "true or false", int: "an integer", float: "a finite number"}[kind]
            raise ValueError(f"{name} takes {what}, got {text!r}") from exc
        overrides[name] = value
    try:
        return cls(**overrides), overrides
    except TypeError as exc:
        raise ValueError(str(exc)) from exc
