"""Reading the user's TOML files (robot, bench, scenario, grid, port map) with errors that name
file and key. A leaf module (standard library only): ``plant_fmu`` and ``hil`` import it too."""

from __future__ import annotations

import difflib
import tomllib
import types
import typing
from collections.abc import Mapping as AbcMapping
from collections.abc import Sequence as AbcSequence
from pathlib import Path
from typing import Any, Iterable


def read_toml(path: str | Path, error: type[Exception], what: str) -> dict[str, Any]:
    """Parse the TOML file ``path`` (a ``what``: "robot file", "grid file", ...); a missing,
    unreadable, non-UTF-8 or malformed file raises ``error(message)`` naming the file (and the
    line of a syntax error). The one TOML reader of the project's files."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a UTF-8 text file (byte {exc.start}); a {what} is TOML text") from None
    except ValueError as exc:  # e.g. a NUL byte in the path
        raise error(f"{str(path)!r}: not a usable path for a {what} ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{path}: arrays or tables nested too deeply (a {what} needs at most {MAX_DEPTH} levels)") from None
    depth = nesting_depth(data)
    if depth > MAX_DEPTH:
        raise error(f"{path}: tables or arrays nested more than {MAX_DEPTH} levels deep (more than a {what} "
                    "can mean)")
    return data


#: the deepest nesting of tables and arrays any of the project's files has a meaning for
MAX_DEPTH = 16


def nesting_depth(value: Any) -> int:
    """Levels of tables/arrays in ``value`` (a scalar: 0), counted without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            items = v.values()
        elif isinstance(v, list):
            items = v
        else:
            continue
        d += 1
        deepest = max(deepest, d)
        if d <= MAX_DEPTH:  # deeper than that is refused anyway: no need to walk on
            stack.extend((x, d) for x in items)
    return deepest


def did_you_mean(key: str, known: Iterable[str], n: int = 1) -> str:
    """`` (did you mean 'x'?)`` for the closest known name (up to ``n`` of them, closest first:
    `` (did you mean 'x', 'y' or 'z'?)``), or an empty string when none is close."""
    close = [f"'{c}'" for c in difflib.get_close_matches(key, sorted(known), n=n)]
    if not close:
        return ""
    names = close[0] if len(close) == 1 else ", ".join(close[:-1]) + " or " + close[-1]
    return f" (did you mean {names}?)"


def type_problem(value: Any, hint: Any) -> str | None:
    """What ``value`` (from TOML) must be to fit the type ``hint`` ("a number", "a list of
    numbers", ...), or None when it fits.

    Understands the hints of the config dataclasses: ``int``, ``float`` (an int fits), ``bool``,
    ``str``, unions (``None`` = the key left out), ``tuple[X, ...]``, ``Sequence[X]``,
    ``Mapping``/``dict``; any other hint is accepted here (its dataclass checks it)."""
    return None if _fits(value, hint) else _describe(hint)


_NOUNS = {bool: ("true or false", "booleans"), int: ("an integer", "integers"),
          float: ("a number", "numbers"), str: ("a string", "strings")}


def _parts(hint: Any) -> tuple[Any, tuple[Any, ...]]:
    origin = typing.get_origin(hint)
    if origin is types.UnionType:
        origin = typing.Union
    return origin, typing.get_args(hint)


def _fits(value: Any, hint: Any) -> bool:
    origin, args = _parts(hint)
    if hint is Any:
        return True
    if origin is typing.Union:
        return any(_fits(value, h) for h in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if origin in (tuple, list, AbcSequence) or hint in (tuple, list):
        items = [a for a in args if a is not Ellipsis]
        if not isinstance(value, (list, tuple)):
            return False
        return len(items) != 1 or all(_fits(v, items[0]) for v in value)
    if origin in (dict, AbcMapping) or hint is dict:
        return isinstance(value, dict)
    return True


def _describe(hint: Any) -> str:
    origin, args = _parts(hint)
    if origin is typing.Union:
        return " or ".join(_describe(h) for h in args if h is not type(None))
    if hint in _NOUNS:
        return _NOUNS[hint][0]
    if origin in (tuple, list, AbcSequence) or hint in (tuple, list):
        items = [a for a in args if a is not Ellipsis]
        return f"a list of {_NOUNS[items[0]][1]}" if len(items) == 1 and items[0] in _NOUNS else "a list"
    if origin in (dict, AbcMapping) or hint is dict:
        return "a table"
    return str(hint)
