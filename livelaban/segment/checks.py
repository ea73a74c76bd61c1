"""Parameter checks of the segment stages: every one raises `ConfigError` through `require`."""

from __future__ import annotations

import math
from collections.abc import Iterable

from livelaban.errors import ConfigError


def require(ok: bool, name: str, expected: str, value: object) -> None:
    """Raise ``ConfigError("{name} must be {expected}, got {value!r}")`` unless `ok`: the one helper."""
    if not ok:
        raise ConfigError(f"{name} must be {expected}, got {value!r}")


def check_int(name: str, value: int, *, low: int, unit: str = "") -> int:
    """`value` as an int >= `low` (bools refused)."""
    ok = not isinstance(value, bool) and isinstance(value, int) and value >= low
    require(ok, name, f"an int >= {low}{' ' + unit if unit else ''}", value)
    return value


def check_number(name: str, value: float, *, low: float, strict: bool = False) -> float:
    """`value` as a finite float >= `low` (> `low` when `strict`)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and value >= low and not (strict and value == low)
    require(ok, name, f"a finite number {'>' if strict else '>='} {float(low)}", value)
    return float(value)


def check_choice(name: str, value: str, choices: Iterable[str]) -> str:
    """`value`, one of `choices`."""
    options = tuple(choices)
    require(value in options, name, f"one of {options}", value)
    return value
