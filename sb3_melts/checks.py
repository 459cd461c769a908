"""The argument checks of sb3_melts: one message per kind of mistake, each naming the argument.

A leaf module (numpy only), so that every part of the package can use it without importing another.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any


def check_int(name: str, value: Any, minimum: int | None = 1, maximum: int | None = None) -> int:
    """
    :param name: the argument's name, for the message
    :param value: an integer (bools are refused: ``True`` is not a size)
    :param minimum: smallest allowed value (``None``: no bound)
    :param maximum: largest allowed value (``None``: no bound)
    :return: ``value`` as an int
    :raises ValueError: naming the argument and the bounds
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer{_bounds(minimum, maximum)}, got {value!r}")
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        raise ValueError(f"{name} must be an integer{_bounds(minimum, maximum)}, got {value!r}")
    return int(value)


def check_optional_int(name: str, value: Any, minimum: int | None = 1, maximum: int | None = None) -> int | None:
    """:func:`check_int`, or ``None``."""
    return None if value is None else check_int(name, value, minimum, maximum)


def check_float(
    name: str,
    value: Any,
    minimum: float | None = None,
    maximum: float | None = None,
    exclusive_minimum: bool = False,
    exclusive_maximum: bool = False,
) -> float:
    """
    :param name: the argument's name, for the message
    :param value: a finite real number (NaN and infinity are refused)
    :param minimum: lower bound (``None``: none)
    :param maximum: upper bound (``None``: none)
    :param exclusive_minimum: the lower bound itself is refused
    :param exclusive_maximum: the upper bound itself is refused
    :return: ``value`` as a float
    :raises ValueError: naming the argument and the bounds
    """
    low = "" if minimum is None else f"{'>' if exclusive_minimum else '>='} {minimum:g}"
    high = "" if maximum is None else f"{'<' if exclusive_maximum else '<='} {maximum:g}"
    bounds = f" {low}{' and ' if low and high else ''}{high}" if low or high else ""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number{bounds}, got {value!r}")
    too_low = minimum is not None and (value <= minimum if exclusive_minimum else value < minimum)
    too_high = maximum is not None and (value >= maximum if exclusive_maximum else value > maximum)
    if too_low or too_high:
        raise ValueError(f"{name} must be a finite number{bounds}, got {value!r}")
    return float(value)


def check_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    """
    :param name: the argument's name
    :param value: one of ``choices``
    :param choices: the allowed strings (derive them from a ``Literal`` alias with ``typing.get_args``)
    :return: ``value``
    :raises ValueError: naming the argument and listing the choices
    """
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return value


def check_sizes(name: str, value: Any) -> list[int] | None:
    """
    :param name: the argument's name
    :param value: ``None`` or a non-empty sequence of layer sizes (integers >= 1)
    :return: the sizes as a list
    :raises ValueError: naming the argument
    """
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) == 0:
        raise ValueError(f"{name} must be None or a non-empty list of layer sizes, got {value!r}")
    return [check_int(f"{name}[{i}]", size) for i, size in enumerate(value)]


def _bounds(minimum: int | None, maximum: int | None) -> str:
    if minimum is not None and maximum is not None:
        return f" in [{minimum}, {maximum}]"
    if minimum is not None:
        return f" >= {minimum}"
    if maximum is not None:
        return f" <= {maximum}"
    return ""
