"""The bench file: :class:`BenchConfig` read from TOML (:func:`load_bench`) or a table
(:func:`bench_from_dict`), checked before anything starts, and :func:`override`, the one way to
change a configuration (command line, pytest plugin, scenarios, demo).

Every value is checked where its config is defined (the dataclasses' ``__post_init__``) through
:func:`controller.checks.checked_dataclass`; a mistake is one :class:`BenchFileError` line naming
the file and the key. The runtime that runs a configuration is :mod:`hil.bench`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping

from controller.checks import checked_dataclass, number
from controller.config_file import did_you_mean, read_toml
from controller.errors import UserError
from controller.position_loop import PositionLoopConfig
from controller.robot import Robot, default_robot
from controller.servo_enable import ServoEnableConfig
from controller.task import ControllerConfig
from hil.backends import UnknownBackend, backend_class
from hil.bench_file_keys import BENCH_KEYS
from hil.live.config import LiveConfig
from hil.loop import PERIOD_MAX_S, PERIOD_MIN_S, LoopConfig
from hil.recording.table import RecordingSpec, recording_from_table
from hil.signals import bench_registry

__all__ = ["BENCH_KEYS", "BenchConfig", "BenchFileError", "bench_from_dict", "load_bench", "override",
           "recording_table"]


class BenchFileError(UserError):
    """A malformed bench file; the message names the file and the key."""


@dataclass(frozen=True)
class BenchConfig:
    """Everything a bench run needs. ``robot``: robot TOML (None: the default ER3A-C60);
    ``period_s``: the loop period (s); ``loop``: :class:`hil.loop.LoopConfig` fields but the
    period and mode; ``live``: the live view + parameter server (:mod:`hil.live`; None: off);
    ``recording``: the ``[recording]`` table (:mod:`hil.recording.table`)."""

    robot: str | None = None
    period_s: float = 1e-3
    realtime: bool = False
    backend: str = "fmu"
    backend_options: Mapping[str, Any] = field(default_factory=dict)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    loop: Mapping[str, Any] = field(default_factory=dict)
    source: str = "<defaults>"
    live: LiveConfig | None = None
    recording: RecordingSpec = field(default_factory=RecordingSpec)

    def load_robot(self) -> Robot:
        return default_robot() if self.robot is None else Robot.load(self.robot)


#: the top-level keys of a bench file (the one list; the cabinet's reader uses it too)
#: keys a bench file no longer takes, with why (refused as unknown keys, with this hint)
_REMOVED_KEYS = {"record_capacity_s": "removed: the recording streams to disk, its length is bounded by "
                                      "nothing in memory; delete the key"}


def override(cfg: BenchConfig, *, robot: str | None = None, backend: str | None = None,
             backend_options: Mapping[str, Any] | None = None, realtime: bool | None = None,
             trace: str | None = None, live: LiveConfig | None = None,
             recording: RecordingSpec | None = None) -> BenchConfig:
    """``cfg`` with the given values in place of its own (None: keep it); the one way to
    override a bench configuration (command line, pytest plugin, scenarios, demo).

    A ``backend`` other than ``cfg``'s drops ``cfg``'s backend options (they belong to the old
    backend); ``backend_options`` then replaces the options as a whole. ``trace``: CAN trace
    file (.blf / .asc) added to the options; only a backend whose options take a ``trace``
    (a CAN backend) records one, others are refused with :class:`BenchFileError`.
    ``live``: start the live view and parameter server (:mod:`hil.live`) with the bench.
    ``recording``: what the run records (a ``[recording]`` table, :mod:`hil.recording.table`).
    """
    if recording is not None:
        cfg = replace(cfg, recording=recording)
    if live is not None:
        cfg = replace(cfg, live=live)
    if robot is not None:
        cfg = replace(cfg, robot=robot)
    if backend is not None and backend != cfg.backend:
        cfg = replace(cfg, backend=backend, backend_options={})
    if backend_options is not None:
        cfg = replace(cfg, backend_options=dict(backend_options))
    if realtime is not None:
        cfg = replace(cfg, realtime=realtime)
    if trace is not None:
        if not _takes_trace(cfg.backend):
            raise BenchFileError(f"a CAN trace records CAN traffic: it needs a CAN backend (cabinet, drives), "
                                 f"not '{cfg.backend}'")
        cfg = replace(cfg, backend_options={**cfg.backend_options, "trace": trace})
    return cfg


def _takes_trace(backend: str) -> bool:
    try:
        opts = getattr(backend_class(backend), "options_class", None)
    except UnknownBackend:
        return False
    return opts is not None and "trace" in {f.name for f in fields(opts)}


def load_bench(path: str | Path) -> BenchConfig:
    """Read a bench TOML file (see ``hil/benches/*.toml``); errors name the file and key."""
    path = Path(path)
    data = read_toml(path, BenchFileError, "bench file")
    return bench_from_dict(data, str(path), base_dir=path.parent)


def bench_from_dict(data: Mapping[str, Any], source: str = "<dict>", base_dir: Path | None = None) -> BenchConfig:
    """A bench file's table as a :class:`BenchConfig` (relative paths against ``base_dir``)."""
    for key in data:
        if key in _REMOVED_KEYS:
            raise BenchFileError(f"{source}: key '{key}': unknown key ({_REMOVED_KEYS[key]})")
        if key not in BENCH_KEYS:
            raise BenchFileError(f"{source}: key '{key}': unknown key{did_you_mean(key, BENCH_KEYS)} "
                                 f"(known: {', '.join(sorted(BENCH_KEYS))})")
    robot = data.get("robot")
    if robot is not None:
        if not isinstance(robot, str):
            raise BenchFileError(f"{source}: key 'robot': must be a path string")
        if base_dir is not None and not Path(robot).is_absolute():
            robot = str(base_dir / robot)
    period = data.get("period_s", 1e-3)
    number(period, f"{source}: key 'period_s'", PERIOD_MIN_S, PERIOD_MAX_S, "s", error=BenchFileError)
    rt = data.get("realtime", False)
    if not isinstance(rt, bool):
        raise BenchFileError(f"{source}: key 'realtime': must be true or false")
    backend = data.get("backend", {"name": "fmu"})
    if isinstance(backend, str):
        backend = {"name": backend}
    if not isinstance(backend, dict) or not isinstance(backend.get("name", "fmu"), str):
        raise BenchFileError(f"{source}: key 'backend': must be a table with a 'name'")
    backend = dict(backend)
    name = backend.pop("name", "fmu")
    if base_dir is not None and isinstance(backend.get("bus"), str) and not Path(backend["bus"]).is_absolute():
        backend["bus"] = str(base_dir / backend["bus"])  # a bus file, relative to the bench file
    try:  # the options are checked with the file (a misspelt backend is named when it is made)
        opts_cls = backend_class(name).options_class
    except UnknownBackend:
        opts_cls = None
    if opts_cls is not None:
        checked_dataclass(opts_cls, backend, "backend", source, BenchFileError)
    ctl = data.get("controller", {})
    if not isinstance(ctl, dict):
        raise BenchFileError(f"{source}: key 'controller': must be a table")
    unknown = set(ctl) - {"position_loop", "servo_enable"}
    if unknown:
        raise BenchFileError(f"{source}: key 'controller.{sorted(unknown)[0]}': unknown key "
                             "(known: position_loop, servo_enable)")
    config = ControllerConfig(
        position_loop=checked_dataclass(PositionLoopConfig, ctl.get("position_loop", {}),
                                        "controller.position_loop", source, BenchFileError),
        servo_enable=checked_dataclass(ServoEnableConfig, ctl.get("servo_enable", {}),
                                       "controller.servo_enable", source, BenchFileError))
    loop = data.get("loop", {})
    if not isinstance(loop, dict) or {"period_s", "realtime"} & set(loop):
        raise BenchFileError(f"{source}: key 'loop': a table of loop settings (spin_s, sched_fifo_priority, "
                             "lock_memory, freeze_gc, cpu); period_s and realtime are top-level keys")
    checked_dataclass(LoopConfig, loop, "loop", source, BenchFileError)  # validates names and values
    live = data.get("live")
    if live is not None:
        if not isinstance(live, dict):
            raise BenchFileError(f"{source}: key 'live': must be a table (host, port, rate_hz, signals, pace)")
        live = checked_dataclass(LiveConfig, live, "live", source, BenchFileError)
    recording = recording_table(data.get("recording", {}), source, BenchFileError, name)
    return BenchConfig(robot=robot, period_s=float(period), realtime=rt, backend=name,
                       backend_options=backend, controller=config, loop=loop, source=source, live=live,
                       recording=recording)


def recording_table(table: Any, source: str, error: type[UserError], backend: str) -> RecordingSpec:
    """A ``[recording]`` table checked against the signals of a bench on ``backend`` (an
    unknown backend: the types only; the backend key reports it)."""
    try:
        registry = bench_registry(backend_class(backend).monitor_signals, extras=True, stream=True, excite=True)
    except UnknownBackend:
        registry = None
    return recording_from_table(table, source, error, registry)
