"""Export an MF4 recording to CSV or NPZ (read through asammdf, an independent reader).

CSV: one file per channel group (``<stem>.csv``; ``<stem>.g<N>.csv`` when the recording has
several decimation groups), header ``name [unit]`` with the master ``time [s]`` first, values
with ``%.17g`` (every finite float64 round-trips bit-exactly). NPZ: one array per channel
(float64 for float channels, the stored integer type otherwise) and ``<name>@time`` with its
timestamps. The CAN bus-logging group (bus traffic) is not a signal group: it is skipped here
and read with :func:`read_can_frames` (or asammdf's bus-logging functions).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["read_groups", "read_can_frames", "to_csv", "to_npz", "convert"]

_CG_BUS_EVENT = 1 << 1


def read_groups(path: Path | str, rows: tuple[int, int] | None = None
                ) -> list[tuple[list[str], list[str], np.ndarray, list[np.ndarray]]]:
    """Per channel group: names, units, timestamps, sample arrays (master excluded).

    ``rows`` (first, last), both included: only those records of the groups that hold a record
    every tick (the most records), read from the file as a window, so that memory does not grow
    with the run; decimated groups are read whole."""
    from asammdf import MDF

    out = []
    with MDF(str(path)) as mdf:
        most = max((g.channel_group.cycles_nr for g in mdf.groups  # bus traffic has more records
                    if not g.channel_group.flags & _CG_BUS_EVENT), default=0)
        for gi, grp in enumerate(mdf.groups):
            if grp.channel_group.flags & _CG_BUS_EVENT:
                continue   # bus traffic: read_can_frames
            names, units, cols = [], [], []
            t = None
            offset, count = 0, None
            if rows is not None and grp.channel_group.cycles_nr == most:
                offset = max(int(rows[0]), 0)
                count = max(min(int(rows[1]), most - 1) - offset + 1, 0)
            for ci, ch in enumerate(grp.channels):
                if ch.channel_type == 2:   # master
                    continue
                s = mdf.get(ch.name, group=gi, index=ci, raw=True, record_offset=offset, record_count=count)
                t = s.timestamps if t is None else t
                names.append(ch.name)
                units.append(s.unit)
                cols.append(np.asarray(s.samples, dtype=np.dtype(s.samples.dtype.str)))
            if t is not None:
                out.append((names, units, np.asarray(t, dtype=np.float64), cols))
    return out


def read_can_frames(path: Path | str) -> dict[str, np.ndarray] | None:
    """The CAN bus-logging group's frames as arrays ``time`` (s), ``ID``, ``IDE``, ``DLC``,
    ``DataLength``, ``Dir``, ``BusChannel``, ``DataBytes`` (rows of bytes); None without one."""
    from asammdf import MDF

    with MDF(str(path)) as mdf:
        for gi, grp in enumerate(mdf.groups):
            if not grp.channel_group.flags & _CG_BUS_EVENT or \
                    "CAN_DataFrame" not in [ch.name for ch in grp.channels]:
                continue
            out: dict[str, np.ndarray] = {}
            for m in ("BusChannel", "ID", "IDE", "DLC", "DataLength", "Dir", "DataBytes"):
                s = mdf.get(f"CAN_DataFrame.{m}", group=gi)
                out[m] = np.asarray(s.samples)
                out["time"] = np.asarray(s.timestamps, dtype=np.float64)
            return out
    return None


def to_csv(path: Path | str, out: Path | str | None = None) -> list[Path]:
    """Write the CSV file(s); returns their paths."""
    p = Path(path)
    groups = read_groups(p)
    stem = Path(out) if out else p.with_suffix("")
    files = []
    for gi, (names, units, t, cols) in enumerate(groups):
        f = stem.with_name(f"{stem.name}.csv" if len(groups) == 1 else f"{stem.name}.g{gi}.csv")
        header = ",".join(["time [s]"] + [f"{n} [{u}]" for n, u in zip(names, units)])
        data = np.column_stack([t] + [c.astype(np.float64) for c in cols])
        with open(f, "w", newline="\n") as fh:
            fh.write(header + "\n")
            np.savetxt(fh, data, fmt="%.17g", delimiter=",")
        files.append(f)
    return files


def to_npz(path: Path | str, out: Path | str | None = None) -> list[Path]:
    """Write ``<stem>.npz``; returns its path in a list."""
    p = Path(path)
    arrays: dict[str, np.ndarray] = {}
    for names, _units, t, cols in read_groups(p):
        for n, c in zip(names, cols):
            arrays[n] = c
            arrays[f"{n}@time"] = t
    f = Path(out).with_suffix(".npz") if out else p.with_suffix(".npz")
    np.savez(f, **arrays)
    return [f]


def convert(path: Path | str, to: str, out: Path | str | None = None) -> list[Path]:
    """``robot-hil convert REC.mf4 --to csv|npz``."""
    if to == "csv":
        return to_csv(path, out)
    if to == "npz":
        return to_npz(path, out)
    raise ValueError(f"convert: unknown format {to!r} (csv or npz)")
