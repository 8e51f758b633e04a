"""The bench: robot file + backend + controller task + fixed-step loop + recorder, from one config.

A bench runs a *sequence of steps* inside one continuous loop run (as a real-time target runs
its sequence): each step starts at a tick and is polled once per tick until it is done, times
out or a fault stops the run. Each tick: ``backend.advance_to(t) → backend.read →
Controller.step(t) → backend.write → record``. Recording: the tick's row (the columns of
:attr:`Bench.registry`, names like ``joint1.q_rad``, see ``robot-hil signals``) is copied into
the ring of a streaming MF4 recorder (:class:`hil.recorder.BenchRecorder`), written to disk by a
writer thread while the run goes; :meth:`Bench.write_recording` (and :meth:`Bench.close`)
finalises the file, at the end *and* on any fault, exception, Ctrl-C, SIGTERM or SIGHUP.
What is recorded: the config's ``[recording]`` table (:mod:`hil.recording.table`). On a CAN
backend (:meth:`hil.io.BackendABC.can_bus_config`) a passive bus monitor, opened before the
backend (after it for a socketcand hub the backend starts) and stopped before it closes, logs
the bus traffic into the file's CAN bus-logging group (:mod:`hil.recording.canbus`).

Time: the bench's time is the loop's, ``t = slot * period_s`` where ``slot`` is the loop's slot
index plus the slots of the bench's earlier runs. In virtual time every slot is executed, so
``slot`` equals the executed-tick count :attr:`Bench.tick`; in real time a skipped slot advances
the time (the controller samples its motion there, the recorded ``t`` jumps) but not ``tick``,
which indexes the recording's rows. Step timeouts and :class:`Wait` count time (slots);
:class:`Mark` and the step ticks index rows.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
import typing
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from controller.checks import number, positive
from controller.config_file import did_you_mean, read_toml, type_problem
from controller.frames import Sensors
from controller.modes import Source
from controller.motion import CartesianLimits, MotionError
from controller.position_loop import PositionLoopConfig
from controller.robot import Robot, RobotFileError, default_robot
from controller.servo_enable import ServoEnableConfig
from controller.task import Controller, ControllerConfig, ControllerError
from hil.backends import UnknownBackend, backend_class
from hil.io import BackendABC, BackendError
from hil.loop import PERIOD_MAX_S, PERIOD_MIN_S, FixedStepLoop, LoopConfig, LoopReport, clock_ns
from hil.progress import Progress
from hil.live.config import LiveConfig
from hil.params import MotionDefaults, bench_params
from hil.recorder import BenchRecorder
from hil.recording.table import RecordingSpec, recording_from_table
from hil.signals import SignalError, bench_registry
from controller.errors import RunError, UserError


class BenchError(RunError):
    """The bench could not run (bad configuration, backend failure); message says why.
    Exit code 2: nothing ran."""

    exit_code = 2


class BenchFileError(UserError):
    """A malformed bench file; the message names the file and the key."""


# ---------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class BenchConfig:
    """Everything a bench run needs. ``robot``: robot TOML (None: the default ER3A-C60).
    ``record_capacity_s``: accepted for old bench files and ignored (deprecated): the recording
    streams to disk, its length is not bounded by memory (see :mod:`hil.recorder`)."""

    robot: str | None = None
    period_s: float = 1e-3
    realtime: bool = False
    backend: str = "fmu"
    backend_options: Mapping[str, Any] = field(default_factory=dict)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    loop: Mapping[str, Any] = field(default_factory=dict)  # LoopConfig fields but the period / mode
    record_capacity_s: float = 120.0
    source: str = "<defaults>"
    live: LiveConfig | None = None  # live view + parameter server (hil.live); None: off
    recording: RecordingSpec = field(default_factory=RecordingSpec)  # the [recording] table

    def load_robot(self) -> Robot:
        return default_robot() if self.robot is None else Robot.load(self.robot)


#: the longest recording a bench file may ask for (s); the recording streams to disk, so this
#: bounds nothing in memory any more (``record_capacity_s`` is deprecated)
RECORD_CAPACITY_MAX_S = 3600.0

_BENCH_KEYS = {"robot", "period_s", "realtime", "backend", "controller", "loop", "record_capacity_s", "live",
               "recording"}


def override(cfg: BenchConfig, *, robot: str | None = None, backend: str | None = None,
             backend_options: Mapping[str, Any] | None = None, realtime: bool | None = None,
             record_capacity_s: float | None = None, trace: str | None = None,
             live: LiveConfig | None = None, recording: RecordingSpec | None = None) -> BenchConfig:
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
    if record_capacity_s is not None:
        cfg = replace(cfg, record_capacity_s=record_capacity_s)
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



def _dataclass_from(cls: type, table: Mapping[str, Any], where: str, source: str) -> Any:
    known = {f.name for f in fields(cls)}
    for key in table:
        if key not in known:
            raise BenchFileError(f"{source}: key '{where}.{key}': unknown key{did_you_mean(key, known)} "
                                 f"(known: {', '.join(sorted(known))})")
    kwargs = {}
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        if f.name in table:
            v = table[f.name]
            must = type_problem(v, hints.get(f.name, Any))
            if must is not None:
                raise BenchFileError(f"{source}: key '{where}.{f.name}': must be {must}, got {v!r}")
            kwargs[f.name] = tuple(v) if isinstance(v, list) else v
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        head, _, rest = msg.partition(" ")
        if head.split("[")[0] in known:  # a checks.py message: "<field>[i] must be ..."
            raise BenchFileError(f"{source}: key '{where}.{head}': {rest}") from None
        raise BenchFileError(f"{source}: table '{where}': {msg}") from None


def load_bench(path: str | Path) -> BenchConfig:
    """Read a bench TOML file (see ``hil/benches/*.toml``); errors name the file and key."""
    path = Path(path)
    data = read_toml(path, BenchFileError, "bench file")
    return bench_from_dict(data, str(path), base_dir=path.parent)


def bench_from_dict(data: Mapping[str, Any], source: str = "<dict>", base_dir: Path | None = None) -> BenchConfig:
    for key in data:
        if key not in _BENCH_KEYS:
            raise BenchFileError(f"{source}: key '{key}': unknown key{did_you_mean(key, _BENCH_KEYS)} "
                                 f"(known: {', '.join(sorted(_BENCH_KEYS))})")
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
        _dataclass_from(opts_cls, backend, "backend", source)
    ctl = data.get("controller", {})
    if not isinstance(ctl, dict):
        raise BenchFileError(f"{source}: key 'controller': must be a table")
    unknown = set(ctl) - {"position_loop", "servo_enable"}
    if unknown:
        raise BenchFileError(f"{source}: key 'controller.{sorted(unknown)[0]}': unknown key "
                             "(known: position_loop, servo_enable)")
    config = ControllerConfig(
        position_loop=_dataclass_from(PositionLoopConfig, ctl.get("position_loop", {}),
                                      "controller.position_loop", source),
        servo_enable=_dataclass_from(ServoEnableConfig, ctl.get("servo_enable", {}),
                                     "controller.servo_enable", source))
    loop = data.get("loop", {})
    if not isinstance(loop, dict) or {"period_s", "realtime"} & set(loop):
        raise BenchFileError(f"{source}: key 'loop': a table of loop settings (spin_s, sched_fifo_priority, "
                             "lock_memory, freeze_gc, cpu); period_s and realtime are top-level keys")
    _dataclass_from(LoopConfig, loop, "loop", source)  # validates names and values
    cap = data.get("record_capacity_s", 120.0)
    positive(cap, f"{source}: key 'record_capacity_s'", RECORD_CAPACITY_MAX_S, "s", error=BenchFileError)
    live = data.get("live")
    if live is not None:
        if not isinstance(live, dict):
            raise BenchFileError(f"{source}: key 'live': must be a table (host, port, rate_hz, signals, pace)")
        live = _dataclass_from(LiveConfig, live, "live", source)
    recording = recording_table(data.get("recording", {}), source, BenchFileError, name)
    return BenchConfig(robot=robot, period_s=float(period), realtime=rt, backend=name,
                       backend_options=backend, controller=config, loop=loop, record_capacity_s=float(cap),
                       source=source, live=live, recording=recording)


def recording_table(table: Any, source: str, error: type[UserError], backend: str) -> RecordingSpec:
    """A ``[recording]`` table checked against the signals of a bench on ``backend`` (an
    unknown backend: the types only; the backend key reports it)."""
    try:
        registry = bench_registry(backend_class(backend).monitor_signals, extras=True, stream=True)  # issue 22 hook
    except UnknownBackend:
        registry = None
    return recording_from_table(table, source, error, registry)


def _git_revision() -> str:
    """The source tree's git revision (``"unknown"`` outside a git checkout)."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


_GIT_REV: list[str] = []


def _run_metadata(config: BenchConfig, robot: Robot) -> dict[str, Any]:
    """The recording header's run metadata: robot, bench file, backend, git revision, seed."""
    if not _GIT_REV:
        _GIT_REV.append(_git_revision())
    seed = dict(config.backend_options).get("seed", "")
    return {"robot": robot.name, "robot_file": config.robot or "<default>",
            "bench_file": config.source, "backend": config.backend,
            "realtime": str(config.realtime), "git_revision": _GIT_REV[0], "seed": str(seed)}


def make_backend(config: BenchConfig, robot: Robot) -> BackendABC:
    """Instantiate the configured backend with its options dataclass (named errors)."""
    try:
        cls = backend_class(config.backend)
    except UnknownBackend as exc:
        raise BenchFileError(f"{config.source}: key 'backend.name': {exc}") from None
    opts_cls = cls.options_class  # a frozen dataclass, or None: a plain dict
    options = (_dataclass_from(opts_cls, config.backend_options, "backend", config.source)
               if opts_cls is not None else dict(config.backend_options))
    try:
        return cls(robot, config.period_s, options)
    except UserError as exc:
        raise BenchFileError(f"{config.source}: key 'backend': {exc}") from None
    except BackendError as exc:  # the backend refused its options (named by the backend)
        raise BenchError(f"{config.source}: {exc}") from None


# ---------------------------------------------------------------------------- steps
#: the longest step timeout (s): one day; a longer one is no timeout
STEP_TIMEOUT_MAX_S = 86400.0


def step_deadline_slots(timeout_s: float, period_s: float) -> int:
    """Slots a step may take before it times out (``timeout_s`` checked: finite, in (0, 1 day])."""
    t = positive(timeout_s, "step timeout_s", STEP_TIMEOUT_MAX_S, "s", error=BenchFileError)
    return int(math.ceil(t / period_s))


class Step:
    """One step of a bench sequence: started once, then polled once per tick until done."""

    label = "step"
    timeout_s: float = 30.0
    #: True for steps that leave the joint setpoint where it is (enable, wait, mark)
    keeps_setpoint = False

    def start(self, bench: "Bench") -> None:  # pragma: no cover - interface
        pass

    # Motion steps may define ``prepare(bench, q_from) -> q_end``: plan ahead of the loop from
    # the setpoint they will start at (so that a real-time run does not plan inside a tick).

    def poll(self, bench: "Bench") -> bool:
        """True when the step has finished (called every tick after start)."""
        return True


@dataclass
class Enable(Step):
    timeout_s: float = 3.0
    label: str = "enable"
    keeps_setpoint = True

    def start(self, bench: "Bench") -> None:
        bench.controller.enable()

    def poll(self, bench: "Bench") -> bool:
        return bench.controller.enabled


def _prepared(step: Step, key: Any) -> Any:
    """The plan ``step`` made ahead with the same values ``key`` (None: plan again at start,
    e.g. a bench default changed since)."""
    return getattr(step, "_plan", None) if getattr(step, "_key", None) == key else None


@dataclass
class Home(Step):
    """Synchronised joint move to the robot's home pose; ``speed_scale`` (fraction of the joint
    speed limits; None: the bench's ``motion.home.speed_scale``)."""

    profile: str = "S"
    timeout_s: float = 30.0
    label: str = "home"
    speed_scale: float | None = None

    def _scale(self, bench: "Bench") -> float:
        return bench.defaults.home_speed_scale if self.speed_scale is None else self.speed_scale

    def prepare(self, bench: "Bench", q_from: np.ndarray) -> np.ndarray:
        from controller.motion import homing

        self._key = self._scale(bench)
        self._plan = homing(bench.robot, q_from, bench.period_s, self.profile, self._key)
        return self._plan.goal

    def start(self, bench: "Bench") -> None:
        from controller.motion import homing

        ctl, scale, robot, dt, profile = bench.controller, self._scale(bench), bench.robot, bench.period_s, self.profile
        if scale == 0.25:  # the controller's own homing speed
            ctl.home(profile, prepared=_prepared(self, scale))
            return
        ctl._require_enabled("home")
        ctl.modes.command(Source.HOMING, lambda q: homing(robot, q, dt, profile, scale), "home",
                          "queue", _prepared(self, scale))

    def poll(self, bench: "Bench") -> bool:
        return bench.controller.idle


@dataclass
class MoveJoint(Step):
    """Synchronised joint move to ``q_goal`` (rad); optional input shaper as :class:`MoveLinear`."""

    q_goal: Sequence[float] = ()
    profile: str = "S"
    speed_scale: float | None = None  # None: the bench's motion.joint.speed_scale
    timeout_s: float = 30.0
    label: str = "move_joint"
    shaper: str | None = None
    shaper_hz: float | None = None  # None: the bench's shaper.hz
    shaper_zeta: float | None = None  # None: the bench's shaper.zeta

    def _values(self, bench: "Bench") -> tuple[float, float | None, float]:
        d = bench.defaults
        hz, zeta = d.shaper_tuning(self.shaper, self.shaper_hz, self.shaper_zeta)
        return (d.joint_speed_scale if self.speed_scale is None else self.speed_scale), hz, zeta

    def prepare(self, bench: "Bench", q_from: np.ndarray) -> np.ndarray:
        from controller.motion import joint_move
        from controller.task import make_shaper_or_none

        self._key = scale, hz, zeta = self._values(bench)
        shaper = make_shaper_or_none(self.shaper, hz, zeta)
        self._plan = joint_move(bench.robot, q_from, self.q_goal, bench.period_s, self.profile,
                                scale, shaper=shaper)
        return self._plan.goal

    def start(self, bench: "Bench") -> None:
        key = scale, hz, zeta = self._values(bench)
        bench.controller.move_joint(self.q_goal, self.profile, scale, shaper=self.shaper,
                                    shaper_hz=hz, shaper_zeta=zeta, prepared=_prepared(self, key))

    def poll(self, bench: "Bench") -> bool:
        return bench.controller.idle


@dataclass
class MoveLinear(Step):
    """Cartesian line to ``goal_pose`` (4x4, m); optional input shaper (``shaper`` "ZV"/"ZVD"/
    ..., tuned to ``shaper_hz`` Hz and ``shaper_zeta``). ``limits`` None: the bench's
    ``motion.cartesian.*`` (translation; rotation limits :class:`CartesianLimits`'); shaper
    tuning None: the bench's ``shaper.hz`` / ``shaper.zeta``."""

    goal_pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    profile: str = "S"
    limits: CartesianLimits | None = None
    timeout_s: float = 30.0
    label: str = "move_linear"
    shaper: str | None = None
    shaper_hz: float | None = None
    shaper_zeta: float | None = None

    def _values(self, bench: "Bench") -> tuple[CartesianLimits, float | None, float]:
        d = bench.defaults
        hz, zeta = d.shaper_tuning(self.shaper, self.shaper_hz, self.shaper_zeta)
        return (d.cartesian_limits() if self.limits is None else self.limits), hz, zeta

    def prepare(self, bench: "Bench", q_from: np.ndarray) -> np.ndarray:
        from controller.motion import linear_move
        from controller.task import make_shaper_or_none

        self._key = lim, hz, zeta = self._values(bench)
        shaper = make_shaper_or_none(self.shaper, hz, zeta)
        self._plan = linear_move(bench.robot, q_from, self.goal_pose, bench.period_s, self.profile,
                                 lim, shaper)
        return self._plan.goal

    def start(self, bench: "Bench") -> None:
        key = lim, hz, zeta = self._values(bench)
        self.move = bench.controller.move_linear(self.goal_pose, self.profile, lim,
                                                 shaper=self.shaper, shaper_hz=hz, shaper_zeta=zeta,
                                                 prepared=_prepared(self, key))

    def poll(self, bench: "Bench") -> bool:
        return bench.controller.idle


@dataclass
class Wait(Step):
    seconds: float = 1.0
    label: str = "wait"
    keeps_setpoint = True

    def start(self, bench: "Bench") -> None:
        secs = number(self.seconds, "wait seconds", 0.0, STEP_TIMEOUT_MAX_S - 1.0, "s", error=BenchFileError)
        self._end = bench.slot + int(round(secs / bench.period_s))
        self.timeout_s = secs + 1.0

    def poll(self, bench: "Bench") -> bool:
        return bench.slot >= self._end


@dataclass
class Mark(Step):
    """Put a labelled event into the recording (e.g. the start of an analysis window)."""

    label: str = "mark"
    keeps_setpoint = True

    def start(self, bench: "Bench") -> None:
        bench.recorder.mark(bench.tick, self.label)


# ---------------------------------------------------------------------------- the bench
@dataclass
class RunResult:
    ok: bool
    message: str
    loop: LoopReport | None
    step_ticks: list[tuple[str, int, int]]  # (label, first tick, last tick)
    fault: str | None = None
    dropped_rows: int = 0  # recording rows lost to a full ring so far (0: every tick recorded)


class Bench:
    """A configured bench (see the module docstring). Use as a context manager."""

    def __init__(self, config: BenchConfig = BenchConfig(), *, robot: Robot | None = None,
                 progress: bool = False, ring_s: float = 2.0, stream: bool = False) -> None:
        """``stream``: record the streamed motion's signals (:func:`hil.signals.stream_signals`)."""
        self.config = config
        try:
            self.robot = robot or config.load_robot()
        except RobotFileError as exc:
            raise BenchFileError(str(exc)) from None
        self.period_s = number(config.period_s, f"{config.source}: period_s", PERIOD_MIN_S, PERIOD_MAX_S, "s",
                               error=BenchFileError)
        self.backend: BackendABC = make_backend(config, self.robot)
        self.backend.lockstep = not config.realtime  # virtual time waits for the plant each tick
        self.controller = Controller(self.robot, self.period_s, config.controller)
        self.loop = FixedStepLoop(LoopConfig(period_s=self.period_s, realtime=config.realtime,
                                             **dict(config.loop)))
        self.sensors = Sensors()
        self.tick = 0  # executed ticks (= recorded rows)
        self.slot = 0  # loop slots of this and the earlier runs: the time is slot * period_s
        self.progress = progress
        self.reports: list[LoopReport] = []
        self._run_ticks: list[tuple[int, int]] = []  # (first bench tick, bench ticks) of each run
        self.step_ticks: list[tuple[str, int, int]] = []
        self._opened = False
        # the row's columns: the registry (names in hil.signals' scheme), 8 bench columns last
        self.registry = bench_registry(self.backend.monitor_signals, extras=True, stream=stream)  # issue 22 hook
        self.signals = [(s.name, s.unit) for s in self.registry]
        self.recorder = BenchRecorder(self.registry, period_s=self.period_s, ring_s=ring_s,
                                      lossless=not config.realtime)
        self.recorder.metadata.update(_run_metadata(config, self.robot))
        self.recorder.slot_clock = lambda: self.slot
        rec = config.recording
        if rec.signals is not None or rec.decimation:
            try:
                self.recorder.selection = self.registry.select(rec.signals or ("*",),
                                                               decimation=rec.decimation_map)
            except SignalError as exc:
                raise BenchFileError(f"{config.source}: key 'recording': {exc}") from None
        self._row = np.zeros(len(self.registry))
        self._mon = np.zeros(len(self.backend.monitor_signals))
        self._mon_end = 47 + self._mon.size
        self._late_col = self.registry.index("loop.lateness_s")
        self._k = -1  # the loop's slot of the running tick (-1: outside a loop run)
        self._source_code = {s: float(i) for i, s in enumerate(Source)}
        self.faults: list = []  # armed sensor-level faults (hil.faults)
        self.defaults = MotionDefaults()  # what steps use when they name no value (hil.params)
        self.fault_defaults: dict[str, dict[str, Any]] = {}  # fault -> {key: value} (hil.params)
        from hil.stream_step import StreamState  # issue 22 hook: the streamed motion's queue

        self.stream = StreamState(self, record=stream)
        self._stream_fill = self.stream.fill if stream else None
        self.params = bench_params(self)  # tunable by name, applied at the tick boundary
        self.live = None  # hil.live.session.LiveSession while the live view runs

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> "Bench":
        bus = self.backend.can_bus_config()
        if bus is not None and bus.get("interface") != "socketcand":
            self._start_can_monitor()   # before the backend: its boot traffic is logged too
        try:
            self.backend.open()
        except BackendError as exc:  # named after the bench whose backend did not start
            if self.recorder.can is not None:
                self.recorder.can.stop()
            raise BenchError(f"{self.config.source}: {exc}") from None
        self._opened = True
        self._start_can_monitor()   # a socketcand hub is up now (the backend may start it)
        if self.config.live is not None:
            from hil.live.session import LiveSession

            try:
                self.live = LiveSession(self, self.config.live).start()
            except BaseException:  # no live view: nothing may stay up behind the error
                self.close()
                raise
        return self

    def _start_can_monitor(self) -> None:
        """On a CAN backend (and ``recording.can``), a passive monitor of its bus whose frames go
        into the recording's CAN group (:mod:`hil.recording.canbus`)."""
        bus = self.backend.can_bus_config()
        if bus is None or not self.config.recording.can or self.recorder.can is not None \
                or self.recorder.started:
            return
        from hil.recording.canbus import CanMonitor

        try:
            monitor = CanMonitor(bus, self._can_time).start()
        except Exception as exc:  # python-can raises several types for a bad config
            if self._opened:
                self.backend.close()
                self._opened = False
            raise BenchError(f"cannot open the CAN bus monitor on {bus}: {exc}") from None
        self.recorder.attach_can(monitor)

    def _can_time(self, receive_s: float) -> float:
        """A CAN frame's time on the run's time base (s). Virtual time: the time of the slot
        current at receipt. Real time: the receive time (``receive_s``, wall clock) on the
        loop's time axis (the running slot's time plus the time since its deadline, less the
        frame's age)."""
        t = self.slot * self.period_s
        k = self._k
        if k < 0 or not self.config.realtime:
            return t
        now = clock_ns()
        age = max(0.0, time.time() - receive_s)
        return t + (now - self.loop.deadline_ns(k)) * 1e-9 - age

    def power_on(self) -> np.ndarray:
        absolute, counts = self.backend.power_on()
        return self.controller.power_on(absolute, counts)

    def reset_fault(self) -> None:
        """Reset the controller's and the drives' faults; after a feedback (encoder) fault the
        joints are re-latched from the absolute encoder (the backend's power-on read), since the
        incremental reading is no longer trusted."""
        self.controller.reset_fault()
        if self.controller.needs_absolute:
            absolute, counts = self.backend.power_on()
            if self.tick:  # latch the counters as the controller reads them (the last tick's read:
                counts = self.sensors.counts.copy()  # the same plant instant, sensor faults included)
            self.controller.relatch(absolute, counts)

    def close(self) -> None:
        """Stop the live view, close the backend and finalise the recording (kept readable
        through :attr:`recorder`)."""
        try:
            if self.live is not None:
                live, self.live = self.live, None
                try:
                    live.stop()
                except Exception as exc:  # the drives are disabled whatever the live view does
                    print(f"robot-hil: warning: the live view did not stop cleanly: {exc}", file=sys.stderr)
            if self.recorder.can is not None:
                self.recorder.can.stop()  # before the bus goes (its frames are in the ring)
            if self._opened:
                self.backend.close()
                self._opened = False
        finally:
            self._flush_events()
            self.recorder.finish()

    def __enter__(self) -> "Bench":
        return self.open()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def time_s(self) -> float:
        """The bench's time (s): the loop's time of the current slot (see the module doc)."""
        return self.slot * self.period_s

    # ------------------------------------------------------------------ the tick
    def _tick(self) -> None:
        """One tick at slot :attr:`slot` (then the next slot)."""
        t0_ns = clock_ns()
        be, ctl, s = self.backend, self.controller, self.sensors
        self.params.apply_pending(self)
        t = self.slot * self.period_s
        be.advance_to(t)
        be.read(s)
        if self.faults:
            for f in self.faults:
                f.on_read(self, s)
            self.faults = [f for f in self.faults if not f.done]
        act = ctl.step(t, self.period_s, s)
        row = self._row
        row[0] = t
        row[1] = self._source_code[ctl.modes.source]
        row[2:8] = ctl.q_set
        row[8:14] = ctl.qd_set
        row[14:20] = ctl.q
        row[20:26] = act.da_code
        row[26:32] = act.enable
        row[32:38] = s.status
        row[38:44] = s.counts
        row[44:47] = s.accel_mps2
        if self._stream_fill is not None:  # issue 22 hook: the stream columns (a bench that streams)
            self._stream_fill(row)
        end = self._mon_end
        if self._mon.size:
            be.monitor(self._mon)
            row[47:end] = self._mon
        np.subtract(row[2:8], row[14:20], out=row[end:end + 6])  # following error
        be.write(act)
        k = self._k
        row[end + 6] = ((t0_ns - self.loop.deadline_ns(k)) * 1e-9
                        if k >= 0 and self.config.realtime else math.nan)
        row[end + 7] = (clock_ns() - t0_ns) * 1e-9
        self.recorder.record(self.slot, row)  # the file's time is the slot's
        if self.live is not None:
            self.live.push(row)
        self.tick += 1
        self.slot += 1

    def run(self, steps: Sequence[Step], *, on_step: Callable[[Step, str], None] | None = None,
            expected_s: float | None = None) -> RunResult:
        """Run the steps in order inside one loop run; stops at the first fault or timeout.

        Motion steps whose start setpoint is known are planned before the loop starts (their
        plan is used when the setpoint at their start is exactly the planned one)."""
        pending = list(steps)
        self.params.apply_pending(self)  # writes queued between runs: before planning and recording
        self._prepare(pending)
        state: dict[str, Any] = {"step": None, "deadline": 0, "first": 0, "error": None,
                                 "backend_dead": False}
        bar = Progress(expected_s) if self.progress and expected_s else None
        tick_at_start = self.tick
        slot_at_start = self.slot  # the loop's slot k is the bench's slot_at_start + k
        fault_tick_at_start = self.controller.fault_tick  # a run stops at a *new* fault
        errors_at_start = len(self.controller.modes.errors)  # ... or a *new* refused command

        def tick(k: int, t: float) -> bool:
            self.slot = slot_at_start + k
            self._k = k
            step = state["step"]
            if step is None:
                if not pending:
                    return False
                step = pending.pop(0)
                state["step"], state["first"] = step, self.tick
                if on_step:
                    on_step(step, "start")
                try:
                    step.start(self)
                except (MotionError, ControllerError, ValueError) as exc:
                    state["error"] = f"step '{step.label}' refused: {exc}"
                    return False
                # after start: a step may set its own timeout there (a wait: its length + 1 s)
                state["deadline"] = self.slot + step_deadline_slots(step.timeout_s, self.period_s)
            try:
                self._tick()
            except BackendError as exc:
                state["error"] = f"backend failed during '{step.label}': {exc}"
                state["backend_dead"] = True
                self.recorder.mark(self.tick, f"FAULT: {exc}")
                return False
            ctl = self.controller
            if ctl.events:  # into the recording now: captures may trigger on them
                self._flush_events()
            if ctl.fault is not None and ctl.fault_tick != fault_tick_at_start:
                state["error"] = f"fault during '{step.label}': {ctl.fault}"
                return False
            if len(ctl.modes.errors) > errors_at_start:
                state["error"] = f"step '{step.label}': {ctl.modes.errors[-1]}"
                return False
            if step.poll(self):
                self.step_ticks.append((step.label, state["first"], self.tick - 1))
                self.recorder.mark(self.tick, f"done: {step.label}")
                if on_step:
                    on_step(step, "done")
                state["step"] = None
            elif self.slot >= state["deadline"]:
                state["error"] = f"step '{step.label}' timed out after {step.timeout_s:g} s"
                return False
            return True

        progress = (lambda n: bar.update(self.time_s)) if bar else None
        self.recorder.start()  # the file and its writer thread, before the first tick
        try:
            report = self.loop.run(tick, progress=progress, progress_every=200)
        except KeyboardInterrupt:  # Ctrl-C, SIGTERM, SIGHUP (hil.cli): stop the motion, disable
            self._k = -1
            if not state["backend_dead"]:
                try:
                    self._safe_stop()
                except BackendError as exc:  # said, and in the recording: the drives may still be on
                    self.recorder.mark(self.tick, f"FAULT: safe stop failed: {exc}")
                    print(f"robot-hil: warning: safe stop failed: {exc}", file=sys.stderr)
            self.recorder.mark(self.tick, "stopped: interrupted")
            raise
        finally:
            self._k = -1
            if bar:
                bar.close(done=state["error"] is None and not pending and state["step"] is None,
                          value=self.time_s)
        if self.reports:  # the per-tick samples are in the recording: keep the last run's only
            self.reports[-1] = replace(self.reports[-1], work_ns=None, lateness_ns=None)
        self.reports.append(report)
        self._run_ticks.append((tick_at_start, self.tick - tick_at_start))
        if state["error"] is None:
            return RunResult(True, "ok", report, list(self.step_ticks),
                             dropped_rows=self.recorder.dropped)
        # fault or refusal: make the plant safe (where it still answers), keep the recording
        if not state["backend_dead"]:
            self._safe_stop()
        return RunResult(False, state["error"], report, list(self.step_ticks), self.controller.fault,
                         dropped_rows=self.recorder.dropped)

    def _prepare(self, steps: Sequence[Step]) -> None:
        q = self.controller.q_set.copy()
        for step in steps:
            if getattr(step, "keeps_setpoint", False):
                continue
            prepare = getattr(step, "prepare", None)
            if prepare is None:
                return  # beyond a step of unknown effect the start setpoints are unknown
            try:
                q = np.array(prepare(self, q))
            except (MotionError, ValueError):
                return  # refused again, with its message, when the step starts

    def _safe_stop(self) -> None:
        """Quick-stop and disable after a failed run: a few hundred ticks of zero speed."""
        ctl = self.controller
        ctl.servo.quick_stop()
        ctl.modes.stop()
        n = ctl.config.servo_enable.quick_stop_ticks + 5
        for _ in range(n):
            self._tick()

    def retarget(self, to_deg: Sequence[float] | None = None, *, to_xyz_m: Sequence[float] | None = None,
                 rpy_deg: Sequence[float] | None = None, after_s: float = 0.0, stop: bool = False) -> None:
        """New target of the streamed motion (issue 22 hook, :mod:`hil.stream_step`): 6 joint
        angles (deg), or a tool position (m) with the orientation held (or ``rpy_deg``), or
        ``stop=True`` (a jerk-limited quick stop), due ``after_s`` (s) from now; any thread.
        Refused at once (:class:`~hil.stream_step.StreamError`, and an event) when not finite,
        outside the joint limits or without an IK solution; else queued, taken by the running
        ``stream`` step (refusals then are events)."""
        from hil.stream_step import retarget

        retarget(self, to_deg, to_xyz_m=to_xyz_m, rpy_deg=rpy_deg, after_s=after_s, stop=stop)

    def inject(self, name: str, **params: Any) -> None:
        """Arm a named fault now (see :mod:`hil.faults`); marked in the recording."""
        from hil.faults import BackendFault, make_fault

        fault = make_fault(name, params, self.backend, self.fault_defaults.get(name))
        fault.tick_armed = self.tick
        self.recorder.mark(self.tick, f"FAULT INJECTED: {name} {params}")
        if isinstance(fault, BackendFault):
            fault.arm()
        else:
            self.faults.append(fault)

    def capture(self, spec: Any) -> None:
        """Add a triggered capture (:class:`hil.recording.captures.CaptureSpec`) to the
        recording; before the first run."""
        self.recorder.capture(spec)

    def record_to(self, out_dir: Path | str, stem: str = "recording", *,
                  metadata: Mapping[str, Any] | None = None, **kwargs: Any) -> Path:
        """Stream the recording into ``out_dir/stem.mf4`` (before the first run; otherwise it
        goes to a private temporary file until :meth:`write_recording`). ``kwargs``: ``select``,
        ``decimation``, ``captures`` of :meth:`hil.recorder.BenchRecorder.record_to`."""
        return self.recorder.record_to(Path(out_dir) / f"{stem}.mf4", metadata=metadata, **kwargs)

    def _flush_events(self) -> None:
        for tick, msg in self.controller.events:
            self.recorder.mark(tick, msg)
        self.controller.events.clear()
        for tick, msg in getattr(self.backend, "events", ()):  # e.g. EMCY texts of CiA 402 drives
            self.recorder.mark(tick, msg)
        getattr(self.backend, "events", []).clear()

    def write_recording(self, out_dir: Path, stem: str, metadata: Mapping[str, Any] | None = None) -> list[Path]:
        """Finalise the recording as ``out_dir/stem.mf4`` (its captures beside it), with more
        header ``metadata`` and the loop reports; returns the files. The recording ends here:
        the bench records no further tick."""
        self._flush_events()
        meta = dict(metadata or {})
        if self.reports:
            meta["loop_report"] = self.reports[-1].to_dict()
        rep = self.recorder.finish(Path(out_dir) / f"{stem}.mf4", metadata=meta)
        return [rep.path, *rep.captures]

    def loop_summary(self) -> dict[str, Any]:
        """The loop report of the (last) run as a dict."""
        return self.reports[-1].to_dict() if self.reports else {}
