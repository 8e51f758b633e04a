"""Measurements from an external data logger (CSV or MF4) with a named column mapping, read so
that ``robot-hil identify`` and ``calibrate`` take them like a bench recording (``--mapping``).

The mapping is a TOML file::

    joint = 2                         # the joint the commanded signal drives (1..6)
    pose_deg = [0, 0, 0, 0, 90, 0]    # the pose held (the other joints' setpoints; default home;
                                      # given: the command is an offset about it, else absolute)
    band_hz = [3.0, 45.0]             # the excitation's band (default: 2 Hz .. 0.4 fs)
    [columns]                         # the logger's column (CSV header / MF4 channel) names
    time = "Time"                     # s
    command = "J2_cmd"                # the commanded joint angle or the excitation
    accel_x = "AccX"
    accel_y = "AccY"
    accel_z = "AccZ"
    [units]
    command = "deg"                   # "deg" or "rad"
    accel = "m/s^2"                   # "m/s^2" or "g"

The samples are put on a uniform time grid (the median step; linear interpolation where the
logger's steps vary). The result has the bench's signal names (``jointN.q_set_rad`` for every
joint, ``tool.accel_x_m_s2`` …) and one excitation window over the whole file, as
``excite start``/``excite end`` events. Every key is checked; a bad one is one line naming
the mapping file and the key.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from controller.checks import checked_dataclass, integer, numbers
from controller.config_file import did_you_mean, read_toml
from controller.errors import UserError
from hil.excite_step import END, START
from hil.recorder import Event

_COLUMNS = ("time", "command", "accel_x", "accel_y", "accel_z")
G0 = 9.80665


class MeasurementImportError(UserError):
    """A mapping or logger file that cannot be imported; names the file and the key."""


@dataclass(frozen=True)
class Columns:
    """The ``[columns]`` table: the logger's column (CSV header / MF4 channel) names."""

    time: str = ""
    command: str = ""
    accel_x: str = ""
    accel_y: str = ""
    accel_z: str = ""

    def __post_init__(self) -> None:
        for c in _COLUMNS:
            if not getattr(self, c):
                raise MeasurementImportError(f"{c}: must name the logger's column (a string)")


@dataclass(frozen=True)
class Units:
    """The ``[units]`` table."""

    command: str = "rad"
    accel: str = "m/s^2"

    def __post_init__(self) -> None:
        if self.command not in ("deg", "rad"):
            raise MeasurementImportError(f"command: 'deg' or 'rad', got {self.command!r}")
        if self.accel not in ("m/s^2", "g"):
            raise MeasurementImportError(f"accel: 'm/s^2' or 'g', got {self.accel!r}")


@dataclass(frozen=True)
class LoggerMapping:
    """The mapping file (see the module doc); ``band_hz`` is checked against the file's
    sampling rate once it is read."""

    joint: int = 0
    columns: Mapping[str, Any] | None = None
    units: Mapping[str, Any] = field(default_factory=dict)
    pose_deg: tuple[float, ...] | None = None
    band_hz: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        integer(self.joint, "joint", 1, 6, error=MeasurementImportError)
        if self.pose_deg is not None:
            numbers(self.pose_deg, "pose_deg", 6, -720.0, 720.0, "deg", error=MeasurementImportError)
        if self.band_hz is not None:
            numbers(self.band_hz, "band_hz", 2, 0.0, 1e6, "Hz", error=MeasurementImportError)


@dataclass(frozen=True)
class ImportedRecording:
    """A logger file as a recording (the parts :mod:`hil.identify` and :mod:`hil.calibrate` read)."""

    path: Path
    signals: tuple[str, ...]
    period_s: float
    data: np.ndarray
    time_s: np.ndarray
    events: tuple[Event, ...] = ()
    metadata: Mapping[str, str] = field(default_factory=dict)

    @property
    def ticks(self) -> int:
        return int(self.data.shape[0])

    def column(self, name: str) -> np.ndarray:
        if name not in self.signals:
            raise MeasurementImportError(f"{self.path.name}: no signal {name!r}{did_you_mean(name, self.signals)}")
        return self.data[:, self.signals.index(name)]


def _read_columns(path: Path, names: list[str]) -> dict[str, np.ndarray]:
    if path.suffix.lower() == ".mf4":
        from asammdf import MDF

        out = {}
        with MDF(str(path)) as mdf:
            for n in names:
                try:
                    out[n] = np.asarray(mdf.get(n).samples, dtype=float)
                except Exception:  # asammdf raises MdfException for an unknown channel
                    raise MeasurementImportError(f"{path}: no channel {n!r}") from None
        return out
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise MeasurementImportError(f"{path}: cannot read: {exc.strerror}") from None
    out = {}
    for n in names:
        try:
            out[n] = np.array([float(r[n]) for r in rows])
        except KeyError:
            raise MeasurementImportError(f"{path}: no column {n!r}") from None
        except (TypeError, ValueError):
            raise MeasurementImportError(f"{path}: column {n!r} is not numeric") from None
    return out


def import_measurement(path: str | Path, mapping: str | Path | Mapping[str, Any]) -> ImportedRecording:
    """Read ``path`` (CSV/MF4) through ``mapping`` (a TOML file or its table)."""
    from controller.robot import default_robot

    src = str(mapping) if not isinstance(mapping, Mapping) else "<mapping>"
    m = dict(mapping) if isinstance(mapping, Mapping) else read_toml(Path(mapping), MeasurementImportError,
                                                                     "mapping file")

    def bad(key: str, why: str) -> MeasurementImportError:
        return MeasurementImportError(f"{src}: key '{key}': {why}")

    err = MeasurementImportError
    mp = checked_dataclass(LoggerMapping, m, "", src, err)
    if mp.columns is None:
        raise bad("columns", "must be a table naming " + ", ".join(_COLUMNS))
    cols = checked_dataclass(Columns, mp.columns, "columns", src, err)
    units = checked_dataclass(Units, mp.units, "units", src, err)
    joint, cu, au = mp.joint, units.command, units.accel
    robot = default_robot()
    pose = mp.pose_deg
    q = robot.home.copy() if pose is None else np.radians(pose)
    raw = _read_columns(Path(path), [getattr(cols, c) for c in _COLUMNS])
    t = raw[cols.time]
    if t.size < 16 or not np.all(np.diff(t) > 0) or not all(np.isfinite(v).all() for v in raw.values()):
        raise bad("columns.time", f"{path}: times must increase over at least 16 finite rows")
    dt = float(np.median(np.diff(t)))
    grid = t[0] + dt * np.arange(int(math.floor((t[-1] - t[0]) / dt + 1e-9)) + 1)
    fs = 1.0 / dt
    band = mp.band_hz or (2.0, 0.4 * fs)
    if not 0 < band[0] < band[1] < 0.5 * fs:
        raise bad("band_hz", f"must be [f_lo, f_hi] with 0 < f_lo < f_hi < {0.5 * fs:g} Hz (Nyquist), got {band!r}")
    cmd = np.interp(grid, t, raw[cols.command]) * (math.pi / 180.0 if cu == "deg" else 1.0)
    names, data = [], []
    for i in range(6):
        names.append(f"joint{i + 1}.q_set_rad")
        own = cmd if pose is None else cmd + (q[i] - cmd[0])  # with a pose: the command about it
        data.append(own if i == joint - 1 else np.full(grid.size, q[i]))
    for a in "xyz":
        names.append(f"tool.accel_{a}_m_s2")
        data.append(np.interp(grid, t, raw[getattr(cols, f"accel_{a}")]) * (G0 if au == "g" else 1.0))
    events = (Event(0, f"{START}: joint {joint} logger {band[0]:g}-{band[1]:g} Hz amplitude 0 deg", 0),
              Event(grid.size - 1, f"{END}: joint {joint}", grid.size - 1))
    return ImportedRecording(Path(path), tuple(names), dt, np.column_stack(data), grid - grid[0], events,
                             {"source": "external logger", "mapping": src})


__all__ = ["import_measurement", "ImportedRecording", "MeasurementImportError"]
