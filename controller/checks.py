"""The one set of bound checks for numbers that come from users (files, flags, commands).

``number(x, name, lo, hi, unit)`` and ``integer(x, name, lo, hi, unit)`` return the value when
it has the right type, is finite and lies in its range, and raise ``error`` (default
:class:`~controller.errors.UserError`) with one line naming the key, the range, the unit and
the value otherwise; ``one_of(x, name, options)`` likewise for a choice of strings. The config dataclasses call them in ``__post_init__``; the file readers
prefix the file and table. Every bound is listed in docs/INPUTS.md.

:func:`checked_dataclass` is the one table → dataclass checker of the project's files (bench,
scenario steps, the cabinet's table, the bus file's tables): unknown keys, types (from the dataclass's type hints) and the
dataclass's own ``__post_init__`` checks, each refused with one line naming the file and key.
"""

from __future__ import annotations

import math
import typing
from dataclasses import MISSING, fields
from typing import Any, Collection, Mapping

from controller.config_file import did_you_mean, type_problem
from controller.errors import UserError

__all__ = ["number", "integer", "positive", "numbers", "one_of", "key_name", "checked_dataclass"]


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


def one_of(x: Any, name: str, options: Collection[str], *, error: type[Exception] = UserError) -> str:
    """``x`` when it is one of the strings ``options``; otherwise ``error`` naming ``name``, the
    options and the closest one."""
    if not isinstance(x, str) or x not in options:
        close = did_you_mean(x, options) if isinstance(x, str) else ""
        raise error(f"{name} must be one of {', '.join(repr(o) for o in options)}, got {x!r}{close}")
    return x


def key_name(source: str, key: str) -> str:
    """``"{source}: key '{key}':"``: how a message names a file's key (``key`` "": the file), and
    the ``name`` to give the checks above for a key checked on its own."""
    return f"{source}: key '{key}':"


def checked_dataclass(cls: type, table: Any, where: str, source: str, error: type[Exception] = UserError, *,
                      keys: Collection[str] | None = None) -> Any:
    """``cls(**table)`` for a dataclass ``cls`` and a table read from a file, or ``error`` with one
    line ``"{source}: key '{where}.{key}': ..."`` naming the key (``where`` "" : the top level).

    Checks, in order: ``table`` is a table; every key is a field (or in ``keys``, the fields a
    file may set; default all) — an unknown one is named with a did-you-mean and the known keys;
    every value fits its field's type hint (:func:`~controller.config_file.type_problem`; TOML
    arrays become tuples); every field without a default is given ("required"); then the
    dataclass's own ``__post_init__`` checks: a ``TypeError`` / ``ValueError`` whose message
    starts with a field name (``"kp_1_s[2] must be ..."``, the form of :func:`number`, or
    ``"field: ..."``) is reported at that key, any other at the table."""
    def fail(key: str, problem: str) -> Exception:
        return error(f"{key_name(source, f'{where}.{key}' if where and key else where or key)} {problem}")

    if not isinstance(table, Mapping):
        raise fail("", f"must be a table, got {table!r}")
    names = [f.name for f in fields(cls) if f.init]
    known = list(keys) if keys is not None else names
    for key in table:
        if key not in known:
            raise fail(key, f"unknown key{did_you_mean(key, known)} (known: {', '.join(sorted(known))})")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, v in table.items():
        must = type_problem(v, hints.get(key, Any))
        if must is not None:
            raise fail(key, f"must be {must}, got {v!r}")
        kwargs[key] = tuple(v) if isinstance(v, list) else v
    for f in fields(cls):
        if f.init and f.name in known and f.name not in kwargs and f.default is MISSING \
                and f.default_factory is MISSING:
            raise fail(f.name, "required")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        head, _, rest = msg.partition(" ")
        head = head.removesuffix(":")
        if head.split("[")[0] in names:  # "<field>[i] must be ..." (checks.py), "<field>: ..."
            raise fail(head, rest) from None
        raise error(f"{source}: {'table ' + repr(where) if where else 'the file'}: {msg}") from None
