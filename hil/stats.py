"""One percentile summary of timing samples, with one set of key names (loop report, benches)."""

from __future__ import annotations

from typing import Iterable

import numpy as np

__all__ = ["SUMMARY_KEYS", "summary", "format_summary"]

#: the keys of :func:`summary`, in print order (``p99_9`` is the 99.9th percentile)
SUMMARY_KEYS = ("n", "p50", "p99", "p99_9", "max", "mean")


def summary(samples: Iterable[float] | np.ndarray) -> dict[str, float | int | None]:
    """``{n, p50, p99, p99_9, max, mean}`` of ``samples``, in the samples' own unit.

    Percentiles by linear interpolation (numpy's default); no samples: ``n`` 0, the rest None.
    """
    a = np.asarray(samples if isinstance(samples, np.ndarray) else list(samples), dtype=float).ravel()
    if a.size == 0:
        return {"n": 0, **{k: None for k in SUMMARY_KEYS[1:]}}
    p50, p99, p999 = np.percentile(a, [50.0, 99.0, 99.9])
    return {"n": int(a.size), "p50": float(p50), "p99": float(p99), "p99_9": float(p999),
            "max": float(a.max()), "mean": float(a.mean())}


def format_summary(s: dict[str, float | int | None], keys: Iterable[str] = SUMMARY_KEYS[1:5],
                   fmt: str = ".1f") -> str:
    """``"p50 12.3  p99 45.6  p99.9 78.9  max 99.0"`` (``n/a`` when there were no samples)."""
    if s.get("p50") is None:
        return "n/a"
    return "  ".join(f"{k.replace('_', '.')} {s[k]:{fmt}}" for k in keys)
