"""Fault injection: one mechanism for every backend, each fault addressed by name.

A fault is armed by the bench at a tick (``Bench.inject(name, **params)`` or an ``inject`` step
of a scenario). Faults act where they exist: on the sensor frame between backend and controller
(encoder glitch / freeze, a drive reporting a fault — so they work identically on every
backend), in the backend (lost / delayed CAN frames, corrupted RS232 bytes, a killed cabinet
process, a failing plant FMU), or in the loop (an overrun burst). A fault a backend cannot
produce is refused before it is armed, with the reason.

Expected reactions (tested in ``tests/test_faults.py``):

============== ============================================================ ===================
fault          reaction                                                     detected within
============== ============================================================ ===================
encoder_glitch counter plausibility check: jump above the over-speed bound   1 tick
encoder_freeze following error (P loop) once the axis is commanded to move   the FE limit
drive_fault    the drive's fault status: servo FAULT, others quick-stopped    1 tick
can_drop       TPDO timeout → link lost → fault, quick stop                  tpdo_timeout_cycles
can_delay      lockstep waits (virtual) / late TPDOs counted (real time)      no fault when short
cabinet_kill   TPDO timeout / heartbeat timeout → link lost                  tpdo_timeout_cycles
serial_checksum power-on read retried; fails with a clear message past the   at power-on
               retry budget
plant_error    FMU: the backend's step fails → run stopped, recording written 1 tick
               cabinet: its plant fails → EMCY 0x6100 from every node, no   2 ticks
               more TPDOs → link lost, drives stopped
overrun_burst  overruns and skipped slots counted, no catch-up burst          (real time)
============== ============================================================ ===================
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

from controller.checks import integer, positive
from controller.frames import DriveStatus, Sensors
from controller.errors import UserError
from hil.io import BackendABC


class FaultError(UserError):
    """A fault that cannot be injected (unknown name, bad parameter, backend lacks it)."""


@dataclass
class Fault:
    """An armed fault; ``on_read`` runs every tick after the backend's read."""

    name: str
    params: dict[str, Any]
    tick_armed: int = 0
    done: bool = False

    def on_read(self, bench: Any, sensors: Sensors) -> None:  # sensor-level faults override
        pass


def _axis(key: str, v: Any) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= 6:
        raise FaultError(f"parameter '{key}' must be an integer 1..6, got {v!r}")
    return v


def _int_in(lo: int, hi: int, unit: str = "") -> Callable[[str, Any], int]:
    """An integer parameter in [lo, hi] (checked by :func:`controller.checks.integer`)."""
    def check(key: str, v: Any) -> int:
        return integer(v, f"parameter '{key}'", lo, hi, unit, error=FaultError)
    return check


def _code(key: str, code: Any) -> DriveStatus:
    """A :class:`DriveStatus` fault, by name or number."""
    try:
        status = DriveStatus[code] if isinstance(code, str) else DriveStatus(code)
    except (KeyError, ValueError):
        status = None
    if status is None or not DriveStatus.is_fault(status):
        raise FaultError(f"parameter '{key}' must be one of "
                         f"{[s.name for s in DriveStatus if DriveStatus.is_fault(s)]}, got {code!r}")
    return status


def _ms(key: str, v: Any) -> float:
    return positive(v, f"parameter '{key}'", 1000.0, "ms", error=FaultError)


REQUIRED = object()  # a parameter without a default

# every fault's parameters: name -> {key: (default, check)}; the one place of their defaults
# and checks (an unknown key is refused); axes are 1..6 as the user writes them
PARAMETERS: dict[str, dict[str, tuple[Any, Callable[[str, Any], Any]]]] = {
    "encoder_glitch": {"axis": (REQUIRED, _axis), "counts": (5000, _int_in(-(1 << 31), (1 << 31) - 1, "counts"))},
    "encoder_freeze": {"axis": (REQUIRED, _axis), "ticks": (10**9, _int_in(1, 10**9, "ticks"))},
    "drive_fault": {"axis": (REQUIRED, _axis), "code": ("FAULT_OVERSPEED", _code),
                    "ticks": (50, _int_in(1, 10**7, "ticks"))},
    # at most 100 stalled ticks of at most 1 s: a burst cannot hang a run
    "overrun_burst": {"ticks": (5, _int_in(1, 100, "ticks")), "stall_ms": (3.0, _ms)},
    "can_drop": {"axis": (1, _axis), "frames": (10, _int_in(1, 10**6, "frames"))},
    "can_delay": {"us": (500, _int_in(0, 10**6, "us"))},
    "cabinet_kill": {},
    "serial_checksum": {"count": (1, _int_in(1, 100))},
    "plant_error": {},
}


def check_params(name: str, params: dict[str, Any],
                 defaults: dict[str, Any] | None = None) -> dict[str, Any]:
    """Fault ``name``'s parameters checked, defaults filled in (``FaultError`` for an unknown
    key, a missing required one or a bad value). ``defaults``: values in place of
    :data:`PARAMETERS`' defaults (the bench's ``fault.NAME.KEY`` parameters, :mod:`hil.params`)."""
    schema = PARAMETERS[name]
    defaults = defaults or {}
    unknown = sorted(set(params) - set(schema))
    if unknown:
        known = ", ".join(schema) or "none"
        raise FaultError(f"fault '{name}': unknown parameter '{unknown[0]}' (known: {known})")
    values = {}
    for key, (default, check) in schema.items():
        v = params.get(key, defaults.get(key, default))
        if v is REQUIRED:
            raise FaultError(f"fault '{name}' needs parameter '{key}'")
        try:
            values[key] = check(key, v)
        except FaultError as exc:
            raise FaultError(f"fault '{name}': {exc}") from None
    return values


class EncoderGlitch(Fault):
    """Adds ``counts`` to one axis's incremental counter from the armed tick on (a jump)."""

    def __init__(self, params: dict[str, Any]) -> None:
        super().__init__("encoder_glitch", params)
        self.i = params["axis"] - 1
        self.counts = params["counts"]

    def on_read(self, bench: Any, sensors: Sensors) -> None:
        sensors.counts[self.i] = (int(sensors.counts[self.i]) + self.counts) % (1 << 32)


class EncoderFreeze(Fault):
    """Holds one axis's counter at its armed value for ``ticks`` ticks (default: for ever)."""

    def __init__(self, params: dict[str, Any]) -> None:
        super().__init__("encoder_freeze", params)
        self.i = params["axis"] - 1
        self.ticks = params["ticks"]
        self.value: int | None = None
        self.n = 0

    def on_read(self, bench: Any, sensors: Sensors) -> None:
        if self.n >= self.ticks:
            self.done = True
            return
        if self.value is None:
            self.value = int(sensors.counts[self.i])
        sensors.counts[self.i] = self.value
        self.n += 1


class DriveFaultAtSensors(Fault):
    """The drive reports a fault (``code``: a :class:`DriveStatus` fault name or number) for
    ``ticks`` ticks (default 50), as a drive whose fault cause then goes away."""

    def __init__(self, params: dict[str, Any]) -> None:
        super().__init__("drive_fault", params)
        self.i = params["axis"] - 1
        self.ticks = params["ticks"]
        self.n = 0
        self.status = params["code"]

    def on_read(self, bench: Any, sensors: Sensors) -> None:
        if self.n >= self.ticks:
            self.done = True
            return
        sensors.status[self.i] = self.status
        self.n += 1


class OverrunBurst(Fault):
    """Makes ``ticks`` consecutive ticks take ``stall_ms`` longer (wall clock)."""

    def __init__(self, params: dict[str, Any]) -> None:
        super().__init__("overrun_burst", params)
        self.ticks = params["ticks"]
        self.stall_s = params["stall_ms"] / 1e3
        self.n = 0

    def on_read(self, bench: Any, sensors: Sensors) -> None:
        if self.n >= self.ticks:
            self.done = True
            return
        time.sleep(self.stall_s)
        self.n += 1


class BackendFault(Fault):
    """A fault the backend produces itself (one of its ``supported_faults``, made by its
    ``inject_fault(name, **params)``)."""

    def __init__(self, name: str, params: dict[str, Any], backend: BackendABC) -> None:
        super().__init__(name, params)
        supported = backend.supported_faults
        if name not in supported:
            raise FaultError(f"fault '{name}' needs a backend that can produce it; backend "
                             f"'{backend.name}' offers {sorted(supported) or 'none'}")
        self.backend = backend

    def arm(self) -> None:
        self.backend.inject_fault(self.name, **self.params)
        self.done = True


SENSOR_FAULTS: dict[str, Callable[[dict[str, Any]], Fault]] = {
    "encoder_glitch": EncoderGlitch,
    "encoder_freeze": EncoderFreeze,
    "overrun_burst": OverrunBurst,
}
BACKEND_FAULTS = ("can_drop", "can_delay", "cabinet_kill", "serial_checksum", "plant_error")
ALL_FAULTS = tuple(SENSOR_FAULTS) + ("drive_fault",) + BACKEND_FAULTS


def make_fault(name: str, params: dict[str, Any], backend: BackendABC,
               defaults: dict[str, Any] | None = None) -> Fault:
    """Validate and build a fault for this backend (not armed yet); the fault (and a backend's
    ``inject_fault``) gets every parameter, defaults filled in (``defaults``, else
    :data:`PARAMETERS`)."""
    if name not in ALL_FAULTS:
        raise FaultError(f"unknown fault {name!r}; known: {', '.join(ALL_FAULTS)}")
    values = check_params(name, params, defaults)
    if name in SENSOR_FAULTS:
        return SENSOR_FAULTS[name](values)
    if name == "drive_fault" and "drive_fault" not in backend.supported_faults:
        return DriveFaultAtSensors(values)
    return BackendFault(name, values, backend)
