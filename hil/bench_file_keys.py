"""The top-level keys of a bench file: the one list that the bench (``hil.bench_config``) and the
emulated cabinet (``hil.emulator.cabinet_config``, which reads the same file) both check against."""

from __future__ import annotations

__all__ = ["BENCH_KEYS"]

BENCH_KEYS = frozenset({"robot", "period_s", "realtime", "backend", "controller", "loop", "live", "recording"})
