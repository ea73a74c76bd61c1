"""Parameter checks: the one place a stage's settings are checked, each failure a `ConfigError` naming the key.

Examples:
    >>> check_int("capacity", 8, low=1)
    8
    >>> check_number("max_gap_s", 0.2, low=0.0)
    0.2
    >>> check_choice("vote", "soft", ("hard", "soft"))
    'soft'
    >>> check_int("capacity", True, low=1)
    Traceback (most recent call last):
    livelaban.errors.ConfigError: capacity must be an int >= 1, got True
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeVar

from livelaban.errors import ConfigError

T = TypeVar("T")


def _bounds(low: float | None, high: float | None, strict_low: bool) -> str:
    op = ">" if strict_low else ">="
    if low is not None and high is not None:
        return f"in {'(' if strict_low else '['}{low:g}, {high:g}]"
    if low is not None:
        return f"{op} {low:g}"
    if high is not None:
        return f"<= {high:g}"
    return ""


def check_int(name: str, value: object, *, low: int | None = None, high: int | None = None) -> int:
    """`value` as an int (not a bool) within [low, high]."""
    if isinstance(value, int) and not isinstance(value, bool):
        if (low is None or value >= low) and (high is None or value <= high):
            return int(value)
    raise ConfigError(f"{name} must be an int {_bounds(low, high, False)}".rstrip() + f", got {value!r}")


def check_number(name: str, value: object, *, low: float | None = None, high: float | None = None,
                 strict_low: bool = False) -> float:
    """`value` as a finite float within its bounds (`low` excluded when `strict_low`)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
        above = low is None or value > low or (value == low and not strict_low)
        if above and (high is None or value <= high):
            return float(value)
    raise ConfigError(f"{name} must be a finite number {_bounds(low, high, strict_low)}".rstrip() + f", got {value!r}")


def check_choice(name: str, value: T, choices: Sequence[T]) -> T:
    """`value` if it is one of `choices`."""
    if value not in choices:
        raise ConfigError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return value
