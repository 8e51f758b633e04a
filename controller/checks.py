"""The one set of bound checks for numbers that come from users (files, flags, commands).

``number(x, name, lo, hi, unit)`` and ``integer(x, name, lo, hi, unit)`` return the value when
it has the right type, is finite and lies in its range, and raise ``error`` (default
:class:`~controller.errors.UserError`) with one line naming the key, the range, the unit and
the value otherwise. The config dataclasses call them in ``__post_init__``; the file readers
prefix the file and table. Every bound is listed in docs/INPUTS.md.
"""

from __future__ import annotations

import math
from typing import Any

from controller.errors import UserError

__all__ = ["number", "integer", "positive", "numbers"]


def _range(lo: float, hi: float, unit: str, lo_open: bool) -> str:
    u = f" {unit}" if unit else ""
    left = "(" if lo_open else "["
    return f"{left}{lo:g}, {hi:g}]{u}"


def number(x: Any, name: str, lo: float = -math.inf, hi: float = math.inf, unit: str = "", *,
           lo_open: bool = False, error: type[Exception] = UserError) -> float:
    """``x`` as a float when it is a real number (not a bool), finite and within ``[lo, hi]``
    (``(lo, hi]`` with ``lo_open``); otherwise ``error`` naming ``name``, the range and unit."""
    ok = isinstance(x, (int, float)) and not isinstance(x, bool)
    if ok:
        try:
            v = float(x)
        except OverflowError:  # an int too large for a float
            ok = False
    if ok:
        ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        raise error(f"{name} must be a finite number in {_range(lo, hi, unit, lo_open)}, got {x!r}")
    return v


def positive(x: Any, name: str, hi: float, unit: str = "", *, error: type[Exception] = UserError) -> float:
    """``number(x, name, 0, hi, unit, lo_open=True)``: a finite number in (0, hi]."""
    return number(x, name, 0.0, hi, unit, lo_open=True, error=error)


def integer(x: Any, name: str, lo: int, hi: int, unit: str = "", *, error: type[Exception] = UserError) -> int:
    """``x`` when it is an integer (not a bool) within ``[lo, hi]``; otherwise ``error``."""
    if not (isinstance(x, int) and not isinstance(x, bool) and lo <= x <= hi):
        u = f" {unit}" if unit else ""
        raise error(f"{name} must be an integer in [{lo}, {hi}]{u}, got {x!r}")
    return x


def numbers(xs: Any, name: str, n: int, lo: float = -math.inf, hi: float = math.inf, unit: str = "", *,
            lo_open: bool = False, error: type[Exception] = UserError) -> tuple[float, ...]:
    """``n`` numbers each checked as :func:`number` (``name[i]`` in the message)."""
    if isinstance(xs, (str, bytes)) or not hasattr(xs, "__len__") or len(xs) != n:
        raise error(f"{name} must be {n} numbers in {_range(lo, hi, unit, lo_open)}, got {xs!r}")
    return tuple(number(x, f"{name}[{i}]", lo, hi, unit, lo_open=lo_open, error=error) for i, x in enumerate(xs))
