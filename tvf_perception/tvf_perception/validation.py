"""Checks of configuration values, each a one-line ValueError naming the field: what every
config dataclass of the packages validates in its __post_init__.

    require_number('TemporalFilterConfig.motion_m', value, low=0.0, high=1.0, low_open=True)
    # -> float(value), or ValueError: '... must be a finite number in (0, 1], got ...'
"""

import math
import numbers
from typing import Any, Optional


def require_positive_int(name: str, value: Any, minimum: int = 1,
                         maximum: Optional[int] = None) -> None:
    """`value` is an int (not a bool) of at least `minimum` and, with `maximum`, at most
    that."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum \
            or (maximum is not None and value > maximum):
        bound = f'in {minimum}..{maximum}' if maximum is not None else f'>= {minimum}'
        raise ValueError(f'{name} must be an integer {bound}, got {value!r}')


def require_odd_int(name: str, value: Any, minimum: int = 1) -> None:
    """An odd int of at least `minimum` (a window with a centre pixel)."""
    require_positive_int(name, value, minimum)
    if value % 2 != 1:
        raise ValueError(f'{name} must be odd so that it has a centre pixel, got {value!r}')


def _bounds_text(low: Optional[float], high: Optional[float], low_open: bool,
                 high_open: bool) -> str:
    if low is not None and high is not None:
        return f' in {"(" if low_open else "["}{low:g}, {high:g}{")" if high_open else "]"}'
    if low is not None:
        return f' {">" if low_open else ">="} {low:g}'
    if high is not None:
        return f' {"<" if high_open else "<="} {high:g}'
    return ''


def require_number(name: str, value: Any, low: Optional[float] = None,
                   high: Optional[float] = None, low_open: bool = False,
                   high_open: bool = False) -> float:
    """`value` as a float: a finite real number (not a bool) within the bounds given, each
    bound included unless its `*_open` says otherwise."""
    fits = not isinstance(value, bool) and isinstance(value, numbers.Real) \
        and math.isfinite(value)
    if fits and low is not None:
        fits = value > low if low_open else value >= low
    if fits and high is not None:
        fits = value < high if high_open else value <= high
    if not fits:
        raise ValueError(f'{name} must be a finite number'
                         f'{_bounds_text(low, high, low_open, high_open)}, got {value!r}')
    return float(value)


def require_positive_float(name: str, value: Any) -> float:
    """A finite number (not a bool) above 0."""
    return require_number(name, value, low=0.0, low_open=True)


def require_nonnegative_float(name: str, value: Any, below: Optional[float] = None) -> float:
    """A finite number (not a bool) of at least 0 and, with `below`, less than it."""
    return require_number(name, value, low=0.0, high=below, high_open=True)


def require_bool(name: str, value: Any) -> None:
    """True or False (not 1 or 'yes')."""
    if not isinstance(value, bool):
        raise ValueError(f'{name} must be a bool, got {value!r}')
