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
    ok = isinstance(value, int) and not isinstance(value, bool)
    if ok and (low is not None and value < low or high is not None and value > high):  # type: ignore[operator]
        ok = False
    if not ok:
        raise ConfigError(f"{name} must be an int {_bounds(low, high, False)}".rstrip() + f", got {value!r}")
    return int(value)  # type: ignore[arg-type]


def check_number(name: str, value: object, *, low: float | None = None, high: float | None = None,
                 strict_low: bool = False) -> float:
    """`value` as a finite float within its bounds (`low` excluded when `strict_low`)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and low is not None and (value < low or (strict_low and value == low)):  # type: ignore[operator]
        ok = False
    if ok and high is not None and value > high:  # type: ignore[operator]
        ok = False
    if not ok:
        raise ConfigError(f"{name} must be a finite number {_bounds(low, high, strict_low)}".rstrip()
                          + f", got {value!r}")
    return float(value)  # type: ignore[arg-type]


def check_choice(name: str, value: T, choices: Sequence[T]) -> T:
    """`value` if it is one of `choices`."""
    if value not in choices:
        raise ConfigError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return value
