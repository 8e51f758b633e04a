"""JSON-friendly plain data from the bench's results (reports, sidecars, sweeps)."""

from __future__ import annotations

import math
import os
from dataclasses import asdict, is_dataclass
from typing import Any, Mapping


def plain(obj: Any) -> Any:
    """``obj`` as plain data: dataclasses → dicts, tuples → lists, numpy → Python, non-finite
    floats → None (strict JSON), mapping keys → str, paths → str; anything else unchanged."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return plain(asdict(obj))
    if isinstance(obj, Mapping):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if hasattr(obj, "tolist") and callable(obj.tolist):  # numpy scalars and arrays
        return plain(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj
