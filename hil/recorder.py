"""Per-tick signal recording into preallocated buffers, written to disk outside the hot path.

Hot path: :meth:`Recorder.record` copies one row into a preallocated 2-D ``float64`` buffer
(no allocation). Everything else (events, writing, loading) is off the hot path.

Capacity policy: **drop, counted**. When the buffer is full, further rows are dropped and
counted (:attr:`Recorder.dropped`); the first rows are kept. Growing would copy the whole
buffer inside the loop (a 1e6 x 20 buffer is 160 MB: a stall of tens of ms at 1 kHz), so the
recorder never allocates on its own; size ``capacity`` for the run (``n_ticks`` for a scenario)
or call :meth:`Recorder.reserve` between runs. The drop count is warned about (Python
``warnings``) when the recording is written, never from the hot path, and it is written into the
sidecar.

Rows are not timestamped by the recorder: with the loop's skip-on-overrun policy, rows are not
necessarily ``period_s`` apart. Record the tick index or ``t_s`` as a signal
(e.g. ``("k", "")`` or ``("t", "s")`` first) when slots can be skipped.

On-disk format (:meth:`Recorder.write`), three files with the same stem:

* ``<stem>.csv`` — the data. CSV because every tool (spreadsheets, pandas, MATLAB, gnuplot)
  reads it with no extra library. Header: one line ``name [unit],name [unit],...``; values
  written with ``%.17g``, which round-trips every finite float64 bit-exactly (also ``-0``,
  ``inf``, ``nan``; NaN payloads are not kept).
* ``<stem>.json`` — sidecar: signals, units, period, tick (row) count, capacity, dropped rows,
  events, optional metadata (e.g. the loop report).
* ``<stem>.npz`` — the same array in NumPy's binary format, for fast exact reload of long
  recordings (CSV writing/parsing costs seconds per million rows).

Files are written to a temporary name then renamed, sidecar last, so a complete sidecar means
complete data. :meth:`Recorder.write_on_exit` guarantees the write on normal exit, on any
exception and on KeyboardInterrupt (a second Ctrl-C during the write is deferred until the
write ends, in the main thread). A killed process (SIGKILL, power loss) loses the recording.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from hil.plain_data import plain

__all__ = ["Event", "Recording", "Recorder"]

_FORMAT = "robot-hil recording"
_VERSION = 1
_HEADER_RE = re.compile(r"^(.*) \[(.*)\]$")
_BAD_NAME = re.compile(r"[,\n\r\"\[\]]")


@dataclass(frozen=True)
class Event:
    """An event or fault mark.

    Attributes:
        tick: the tick index the caller gave (``None`` for events the recorder adds itself).
        label: free text.
        row: number of rows recorded when the mark was made (the row it precedes).
    """

    tick: int | None
    label: str
    row: int


@dataclass(frozen=True)
class Recording:
    """A recording read back by :meth:`Recorder.load`.

    Attributes:
        signals: signal names, in column order.
        units: units, same order.
        period_s: tick period (s), ``None`` if the sidecar is missing.
        data: ``(ticks, n_signals)`` float64 array.
        events: the marks, in order.
        dropped: rows dropped for lack of capacity (0 if unknown).
        metadata: the sidecar's ``metadata`` (empty if none).
    """

    signals: tuple[str, ...]
    units: tuple[str, ...]
    period_s: float | None
    data: np.ndarray
    events: tuple[Event, ...] = ()
    dropped: int = 0
    metadata: Mapping[str, Any] | None = None

    @property
    def ticks(self) -> int:
        """Number of rows."""
        return int(self.data.shape[0])

    def column(self, name: str) -> np.ndarray:
        """One signal's column (view)."""
        return self.data[:, self.signals.index(name)]


class Recorder:
    """Preallocated per-tick recorder (see the module doc for the policies and the format).

    Args:
        signals: ``(name, unit)`` per column. Names must be unique and contain none of
            ``, " [ ]`` or newlines (they go into a CSV header as ``name [unit]``).
        capacity: rows preallocated (>= 0).
        period_s: nominal tick period (s), written to the sidecar.
    """

    def __init__(self, signals: Sequence[tuple[str, str]], capacity: int, *, period_s: float) -> None:
        names = [str(n) for n, _ in signals]
        units = [str(u) for _, u in signals]
        if not names:
            raise ValueError("at least one signal is needed")
        if len(set(names)) != len(names):
            raise ValueError(f"signal names must be unique: {names}")
        for text in names + units:
            if _BAD_NAME.search(text):
                raise ValueError(f"signal name/unit {text!r} contains one of , \" [ ] or a newline")
        if any(not n.strip() for n in names):
            raise ValueError("signal names must not be empty")
        if capacity < 0:
            raise ValueError(f"capacity must be >= 0, got {capacity}")
        if not (period_s > 0 and math.isfinite(period_s)):
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self.signals: tuple[str, ...] = tuple(names)
        self.units: tuple[str, ...] = tuple(units)
        self.period_s = float(period_s)
        self._index = {n: i for i, n in enumerate(names)}
        self._buf = np.zeros((int(capacity), len(names)), dtype=np.float64)
        self._buf.fill(0.0)              # touch the pages now, not on the first ticks
        self._n = 0
        self._dropped = 0
        self._events: list[Event] = []

    # ------------------------------------------------------------------ hot path
    def record(self, row: np.ndarray) -> None:
        """Copy one row (length ``n_signals``, cast to float64) into the buffer; no allocation.

        Beyond capacity the row is dropped and counted.
        """
        n = self._n
        if n < self._buf.shape[0]:
            self._buf[n] = row
            self._n = n + 1
        else:
            self._dropped += 1

    def mark(self, tick: int | None, label: str) -> None:
        """Store an event/fault mark (separately from the data). Appends to a list: cheap,
        but it allocates; meant for events, not for every tick."""
        self._events.append(Event(None if tick is None else int(tick), str(label), self._n))

    # ------------------------------------------------------------------ access
    @property
    def capacity(self) -> int:
        """Rows preallocated."""
        return int(self._buf.shape[0])

    @property
    def ticks(self) -> int:
        """Rows recorded."""
        return self._n

    @property
    def dropped(self) -> int:
        """Rows dropped because the buffer was full."""
        return self._dropped

    @property
    def events(self) -> tuple[Event, ...]:
        """The marks, in order."""
        return tuple(self._events)

    @property
    def data(self) -> np.ndarray:
        """View of the filled rows, ``(ticks, n_signals)``."""
        return self._buf[: self._n]

    def column(self, name: str) -> np.ndarray:
        """View of one signal's filled rows."""
        return self._buf[: self._n, self._index[name]]

    def reserve(self, capacity: int) -> None:
        """Grow the buffer to at least ``capacity`` rows (allocates and copies: call it
        outside the loop)."""
        if capacity > self._buf.shape[0]:
            new = np.zeros((int(capacity), self._buf.shape[1]), dtype=np.float64)
            new[: self._n] = self._buf[: self._n]
            self._buf = new

    def clear(self) -> None:
        """Forget rows, drops and events (keeps the buffer)."""
        self._n = 0
        self._dropped = 0
        self._events.clear()

    # ------------------------------------------------------------------ disk
    def write(self, dir_path: Path | str, stem: str, *, metadata: Mapping[str, Any] | None = None) -> list[Path]:
        """Write ``<stem>.csv``, ``<stem>.npz`` and the ``<stem>.json`` sidecar into ``dir_path``.

        Args:
            dir_path: output directory (created if missing).
            stem: file name without extension.
            metadata: JSON-serialisable extra information for the sidecar.

        Returns:
            ``[csv, json, npz]`` paths.
        """
        d = Path(dir_path)
        d.mkdir(parents=True, exist_ok=True)
        csv_p, json_p, npz_p = d / f"{stem}.csv", d / f"{stem}.json", d / f"{stem}.npz"
        data = self.data
        if self._dropped:
            warnings.warn(f"recorder {stem!r}: {self._dropped} rows dropped (capacity {self.capacity})",
                          RuntimeWarning, stacklevel=2)

        tmp = npz_p.with_name(npz_p.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, data=data, signals=np.array(self.signals), units=np.array(self.units))
        os.replace(tmp, npz_p)

        tmp = csv_p.with_name(csv_p.name + ".tmp")
        header = ",".join(f"{n} [{u}]" for n, u in zip(self.signals, self.units))
        with open(tmp, "w", newline="\n") as f:
            f.write(header + "\n")
            if data.shape[0]:
                np.savetxt(f, data, fmt="%.17g", delimiter=",")
        os.replace(tmp, csv_p)

        side = {
            "format": _FORMAT,
            "version": _VERSION,
            "signals": list(self.signals),
            "units": list(self.units),
            "period_s": self.period_s,
            "ticks": int(data.shape[0]),
            "capacity": self.capacity,
            "dropped_rows": int(self._dropped),
            "events": [{"tick": e.tick, "label": e.label, "row": e.row,
                        "t_s": None if e.tick is None else e.tick * self.period_s}
                       for e in self._events],
            "files": {"csv": csv_p.name, "npz": npz_p.name},
            "written_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "metadata": dict(metadata) if metadata else {},
        }
        tmp = json_p.with_name(json_p.name + ".tmp")
        with open(tmp, "w") as f:
            json.dump(plain(side), f, indent=2, allow_nan=False, default=repr)  # repr: anything else
            f.write("\n")
        os.replace(tmp, json_p)
        return [csv_p, json_p, npz_p]

    @contextlib.contextmanager
    def write_on_exit(self, dir_path: Path | str, stem: str, *,
                      metadata: Mapping[str, Any] | None = None) -> Iterator["Recorder"]:
        """Context manager that writes the recording when the block ends, however it ends.

        On an exception (KeyboardInterrupt included) an event ``"<Type>: <message>"`` with
        ``tick=None`` is marked, and if the exception carries a ``loop_report`` (as
        :class:`hil.loop.FixedStepLoop` attaches) its ``to_dict()`` goes into the sidecar
        metadata under ``"loop_report"``; then the files are written and the exception
        propagates. A failing write during an exception is chained, it does not hide it.
        """
        try:
            yield self
        except BaseException as exc:
            self.mark(None, f"{type(exc).__name__}: {exc}")
            meta = dict(metadata) if metadata else {}
            rep = getattr(exc, "loop_report", None)
            if rep is not None and hasattr(rep, "to_dict"):
                meta["loop_report"] = rep.to_dict()
            meta["stopped_by_exception"] = type(exc).__name__
            with _sigint_deferred():
                self.write(dir_path, stem, metadata=meta)
            raise
        else:
            with _sigint_deferred():
                self.write(dir_path, stem, metadata=metadata)

    @staticmethod
    def load(csv_path: Path | str) -> Recording:
        """Read a recording back from its CSV (and the sidecar beside it, if present).

        Values are parsed from the CSV text, which is bit-exact for what :meth:`write`
        produced. Without a sidecar, names and units come from the header and ``period_s`` is
        ``None``.
        """
        p = Path(csv_path)
        with open(p) as f:
            header = f.readline().rstrip("\r\n")
            names: list[str] = []
            units: list[str] = []
            for col in header.split(","):
                m = _HEADER_RE.match(col)
                names.append(m.group(1) if m else col)
                units.append(m.group(2) if m else "")
            rows = [line for line in f if line.strip()]
        if rows:
            data = np.loadtxt(rows, delimiter=",", dtype=np.float64, ndmin=2)
        else:
            data = np.zeros((0, len(names)), dtype=np.float64)
        if data.shape[1] != len(names):
            raise ValueError(f"{p}: {data.shape[1]} columns but {len(names)} header names")

        side_p = p.with_suffix(".json")
        period: float | None = None
        events: tuple[Event, ...] = ()
        dropped = 0
        meta: dict[str, Any] = {}
        if side_p.exists():
            side = json.loads(side_p.read_text())
            names = list(side.get("signals", names))
            units = list(side.get("units", units))
            period = side.get("period_s")
            dropped = int(side.get("dropped_rows", 0))
            meta = side.get("metadata", {}) or {}
            events = tuple(Event(e.get("tick"), e["label"], int(e.get("row", 0)))
                           for e in side.get("events", []))
            if int(side.get("ticks", data.shape[0])) != data.shape[0]:
                raise ValueError(f"{p}: sidecar says {side['ticks']} rows, CSV has {data.shape[0]}")
        return Recording(tuple(names), tuple(units), period, data, events, dropped, meta)


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold SIGINT while writing (main thread only); re-raise it afterwards."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[Any] = []

    def handler(signum: int, frame: Any) -> None:
        pending.append(signum)

    try:
        old = signal.signal(signal.SIGINT, handler)
    except (ValueError, OSError):
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if pending:
            raise KeyboardInterrupt
