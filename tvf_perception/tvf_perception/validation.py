"""Checks of configuration values, each a one-line ValueError naming the field: what every
config dataclass of the packages validates in its __post_init__."""

import math
from typing import Any, Optional


def require_positive_int(name: str, value: Any, minimum: int = 1) -> None:
    """`value` is an int (not a bool) of at least `minimum`."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f'{name} must be an integer >= {minimum}, got {value!r}')


def require_odd_int(name: str, value: Any, minimum: int = 1) -> None:
    """An odd int of at least `minimum` (a window with a centre pixel)."""
    require_positive_int(name, value, minimum)
    if value % 2 != 1:
        raise ValueError(f'{name} must be odd so that it has a centre pixel, got {value!r}')


def require_positive_float(name: str, value: Any) -> None:
    """A finite number (not a bool) above 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value <= 0:
        raise ValueError(f'{name} must be a positive finite number, got {value!r}')


def require_nonnegative_float(name: str, value: Any, below: Optional[float] = None) -> None:
    """A finite number (not a bool) of at least 0 and, with `below`, less than it."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value < 0 \
            or (below is not None and value >= below):
        bound = f'in [0, {below!r})' if below is not None else '>= 0'
        raise ValueError(f'{name} must be a finite number {bound}, got {value!r}')


def require_bool(name: str, value: Any) -> None:
    """True or False (not 1 or 'yes')."""
    if not isinstance(value, bool):
        raise ValueError(f'{name} must be a bool, got {value!r}')
