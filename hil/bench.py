"""The bench's runtime: robot + backend + controller task + fixed-step loop + recorder, from one
:class:`hil.bench_config.BenchConfig` (the bench file, :mod:`hil.bench_config`), running the
steps of :mod:`hil.steps`.

A bench runs a *sequence of steps* inside one continuous loop run (as a real-time target runs
its sequence): each step starts at a tick and is polled once per tick until it is done, times
out or a fault stops the run. Each tick: ``backend.advance_to(t) → backend.read →
Controller.step(t) → backend.write → record``. Recording: the tick's row (the columns of
:attr:`Bench.registry`, names like ``joint1.q_rad``, see ``robot-hil signals``) is copied into
the ring of a streaming MF4 recorder (:class:`hil.recorder.BenchRecorder`), written to disk by a
writer process while the run goes; :meth:`Bench.write_recording` (and :meth:`Bench.close`)
finalises the file, at the end *and* on any fault, exception, Ctrl-C, SIGTERM or SIGHUP.
The row's blocks are bound by name from the registry once, when the bench is made.
Events (controller, backend, step ends, parameter changes, faults, marks) go once into the
bench's :attr:`Bench.events` stream (:mod:`hil.events`): the recorder and the live view each
receive every one once. Parameters (:attr:`Bench.params`, :mod:`hil.params`) own the step
defaults the bench reads; their writes are applied at the start of a tick. The streamed motion
(:attr:`Bench.stream`, :mod:`hil.stream_step`) takes targets from :meth:`Bench.retarget`, the
``stream`` step and the ``motion.stream.*`` parameters; a bench made with ``stream=True`` also
records its ``stream.*`` signals (bound by name as the rest of the row); one made with
``excite=True`` its ``jointN.excitation_rad`` (:mod:`hil.excite_step`).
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
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from controller.checks import checked_dataclass, number
from controller.errors import RunError, UserError
from controller.frames import Sensors
from controller.modes import Source
from controller.motion import MotionError
from controller.robot import Robot, RobotFileError
from controller.task import Controller, ControllerError
from hil.backends import UnknownBackend, backend_class
from hil.bench_config import BenchConfig, BenchFileError
from hil.events import EventStream
from hil.io import BackendABC, BackendError
from hil.loop import PERIOD_MAX_S, PERIOD_MIN_S, FixedStepLoop, LoopConfig, LoopReport, clock_ns
from hil.params import MotionDefaults, bench_params
from hil.progress import Progress
from hil.recorder import BenchRecorder
from hil.signals import SignalError, bench_registry
from hil.steps import Step, step_deadline_slots
from hil.stream_step import StreamState

__all__ = ["Bench", "BenchError", "RunResult", "make_backend"]


class BenchError(RunError):
    """The bench could not run (bad configuration, backend failure); message says why.
    Exit code 2: nothing ran."""

    exit_code = 2


def make_backend(config: BenchConfig, robot: Robot) -> BackendABC:
    """Instantiate the configured backend with its options dataclass (named errors)."""
    try:
        cls = backend_class(config.backend)
    except UnknownBackend as exc:
        raise BenchFileError(f"{config.source}: key 'backend.name': {exc}") from None
    opts_cls = cls.options_class  # a frozen dataclass, or None: a plain dict
    options = (checked_dataclass(opts_cls, config.backend_options, "backend", config.source, BenchFileError)
               if opts_cls is not None else dict(config.backend_options))
    try:
        return cls(robot, config.period_s, options)
    except UserError as exc:
        raise BenchFileError(f"{config.source}: key 'backend': {exc}") from None
    except BackendError as exc:  # the backend refused its options (named by the backend)
        raise BenchError(f"{config.source}: {exc}") from None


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


# ---------------------------------------------------------------------------- the bench
def _row_columns(registry: Any, monitor_signals: Sequence[tuple[str, str]]) -> tuple:
    """The row's columns the tick fills, bound by name once: (t, source) indices, the
    per-joint blocks (q_set, qd_set, q, da_code, enable), drive status, counts, tool
    acceleration, the backend's monitor block, the following error (slices) and (lateness,
    work) indices."""
    J = range(1, 7)

    def joints(q: str) -> slice:
        return registry.span([f"joint{i}.{q}" for i in J])

    base = set(bench_registry().names)
    monitor = [n for n in bench_registry(monitor_signals).names if n not in base]
    return (registry.index("loop.t_s"), registry.index("ctl.source"),
            joints("q_set_rad"), joints("qd_set_rad_s"), joints("q_rad"), joints("da_code"), joints("enable"),
            registry.span([f"drive{i}.status" for i in J]), joints("counts"),
            registry.span([f"tool.accel_{a}_m_s2" for a in "xyz"]), registry.span(monitor),
            joints("follow_err_rad"), registry.index("loop.lateness_s"), registry.index("loop.work_s"))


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
                 progress: bool = False, ring_s: float = 2.0, stream: bool = False, excite: bool = False) -> None:
        """``stream``: record the streamed motion's signals (:func:`hil.signals.stream_signals`);
        ``excite``: record ``jointN.excitation_rad`` (:mod:`hil.excite_step`)."""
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
        self.registry = bench_registry(self.backend.monitor_signals, extras=True, stream=stream, excite=excite)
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
        self._cols = _row_columns(self.registry, self.backend.monitor_signals)
        # the row's blocks as views, bound once (a slice assignment per tick, no view made per tick)
        self._views = tuple(self._row[c] for c in self._cols[2:12])
        #: the excitation block of a bench that excites (bound by name), else None
        self._excite_cols = self.registry.span([f"joint{i}.excitation_rad" for i in range(1, 7)]) if excite else None
        self._late_col = self.registry.index("loop.lateness_s")
        self._k = -1  # the loop's slot of the running tick (-1: outside a loop run)
        self._source_code = {s: float(i) for i, s in enumerate(Source)}
        self.faults: list = []  # armed sensor-level faults (hil.faults)
        #: every event of the bench, once: the recorder marks each (the live view subscribes)
        self.events = EventStream()
        self.events.listen(self.recorder.mark)
        #: the streamed motion (hil.stream_step): its target queue and, ``stream``: its row columns
        self.stream = StreamState(self, record=stream)
        self._stream_fill = self.stream.fill if stream else None
        #: tunable by name (hil.params), applied at the tick boundary; owns the step defaults
        self.params = bench_params(self.controller, self.robot, self.recorder, self.stream)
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
            monitor = CanMonitor(bus, self._can_time, wire_stamps=self.config.realtime).start()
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
            with self.events.exclusive():
                self.recorder.finish()

    def __enter__(self) -> "Bench":
        return self.open()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def defaults(self) -> MotionDefaults:
        """What steps use when they name no value: the parameters' (:mod:`hil.params`)."""
        return self.params.defaults

    @property
    def fault_defaults(self) -> dict[str, dict[str, Any]]:
        """fault -> {key: value} for injections that do not name a value (:mod:`hil.params`)."""
        return self.params.fault_defaults

    @property
    def time_s(self) -> float:
        """The bench's time (s): the loop's time of the current slot (see the module doc)."""
        return self.slot * self.period_s

    # ------------------------------------------------------------------ the tick
    def _tick(self) -> None:
        """One tick at slot :attr:`slot` (then the next slot)."""
        t0_ns = clock_ns()
        be, ctl, s = self.backend, self.controller, self.sensors
        self.params.apply_pending(self.tick, self.events.put)
        t = self.slot * self.period_s
        be.advance_to(t)
        be.read(s)
        if self.faults:
            for f in self.faults:
                f.on_read(self, s)
            self.faults = [f for f in self.faults if not f.done]
        act = ctl.step(t, self.period_s, s)
        row = self._row
        c_t, c_src, c_late, c_work = self._cols[0], self._cols[1], self._cols[12], self._cols[13]
        v_qset, v_qdset, v_q, v_da, v_enable, v_status, v_counts, v_accel, v_mon, v_ferr = self._views
        row[c_t] = t
        row[c_src] = self._source_code[ctl.modes.source]
        v_qset[:] = ctl.q_set
        v_qdset[:] = ctl.qd_set
        v_q[:] = ctl.q
        v_da[:] = act.da_code
        v_enable[:] = act.enable
        v_status[:] = s.status
        v_counts[:] = s.counts
        v_accel[:] = s.accel_mps2
        if self._stream_fill is not None:  # a bench that streams: the stream.* columns
            self._stream_fill(row)
        if self._mon.size:
            be.monitor(v_mon)  # straight into the row
        np.subtract(v_qset, v_q, out=v_ferr)  # following error
        be.write(act)
        if self._excite_cols is not None:  # a bench that excites: jointN.excitation_rad
            ex = ctl.modes.active if ctl.modes.source is Source.EXCITE else None
            row[self._excite_cols] = 0.0 if ex is None else ex.excitation_rad
        k = self._k
        row[c_late] = ((t0_ns - self.loop.deadline_ns(k)) * 1e-9
                       if k >= 0 and self.config.realtime else math.nan)
        row[c_work] = (clock_ns() - t0_ns) * 1e-9
        self.recorder.record(self.slot, row)  # the file's time is the slot's
        if self.live is not None:
            self.live.push(self.tick, row)
        self.tick += 1
        self.slot += 1

    def run(self, steps: Sequence[Step], *, on_step: Callable[[Step, str], None] | None = None,
            expected_s: float | None = None) -> RunResult:
        """Run the steps in order inside one loop run; stops at the first fault or timeout.

        Motion steps whose start setpoint is known are planned before the loop starts (their
        plan is used when the setpoint at their start is exactly the planned one)."""
        pending = list(steps)
        self.params.apply_pending(self.tick, self.events.put)  # queued between runs: before planning, recording
        self._prepare(pending)
        state: dict[str, Any] = {"step": None, "deadline": 0, "first": 0, "error": None,
                                 "backend_dead": False}
        bar = Progress(expected_s) if self.progress and expected_s else None
        tick_at_start = self.tick
        slot_at_start = self.slot  # the loop's slot k is the bench's slot_at_start + k
        fault_tick_at_start = self.controller.fault_tick  # a run stops at a *new* fault
        errors_at_start = len(self.controller.modes.errors)  # ... or a *new* refused command
        be_events = getattr(self.backend, "events", None)
        if be_events is None:
            be_events = ()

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
                self.events.put(self.tick, f"FAULT: {exc}")
                return False
            if self.recorder.error is not None:  # the MF4 writer process died: stop, then raise
                state["error"] = self.recorder.error
                return False
            ctl = self.controller
            if ctl.events or be_events:  # into the recording now: captures may trigger on them
                self._flush_events()
            if ctl.fault is not None and ctl.fault_tick != fault_tick_at_start:
                state["error"] = f"fault during '{step.label}': {ctl.fault}"
                return False
            if len(ctl.modes.errors) > errors_at_start:
                state["error"] = f"step '{step.label}': {ctl.modes.errors[-1]}"
                return False
            if step.poll(self):
                self.step_ticks.append((step.label, state["first"], self.tick - 1))
                self.events.put(self.tick, f"done: {step.label}")
                if on_step:
                    on_step(step, "done")
                state["step"] = None
            elif self.slot >= state["deadline"]:
                state["error"] = f"step '{step.label}' timed out after {step.timeout_s:g} s"
                return False
            return True

        progress = (lambda n: bar.update(self.time_s)) if bar else None
        with self.events.exclusive():  # no event marked (from another thread) while the file opens
            self.recorder.start()  # the file and its writer, before the first tick
        try:
            report = self.loop.run(tick, progress=progress, progress_every=200)
        except KeyboardInterrupt:  # Ctrl-C, SIGTERM, SIGHUP (hil.cli): stop the motion, disable
            self._k = -1
            if not state["backend_dead"]:
                try:
                    self._safe_stop()
                except BackendError as exc:  # said, and in the recording: the drives may still be on
                    self.events.put(self.tick, f"FAULT: safe stop failed: {exc}")
                    print(f"robot-hil: warning: safe stop failed: {exc}", file=sys.stderr)
            self.events.put(self.tick, "stopped: interrupted")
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
        if self.recorder.error is not None:
            raise self.recorder.failure()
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
        """New target of the streamed motion (:mod:`hil.stream_step`): 6 joint angles (deg), or
        a tool position (m) with the orientation held (or ``rpy_deg``), or ``stop=True`` (a
        jerk-limited quick stop), due ``after_s`` (s) from now; any thread. Refused at once
        (:class:`~hil.stream_step.StreamError`, and an event) when not finite, outside the joint
        limits or without an IK solution; else queued, taken by the running ``stream`` step
        (refusals then are events)."""
        self.stream.retarget(to_deg, to_xyz_m=to_xyz_m, rpy_deg=rpy_deg, after_s=after_s, stop=stop)

    def inject(self, name: str, **params: Any) -> None:
        """Arm a named fault now (see :mod:`hil.faults`); marked in the recording."""
        from hil.faults import BackendFault, make_fault

        fault = make_fault(name, params, self.backend, self.fault_defaults.get(name))
        fault.tick_armed = self.tick
        self.events.put(self.tick, f"FAULT INJECTED: {name} {params}")
        if isinstance(fault, BackendFault):
            fault.arm()
        else:
            self.faults.append(fault)

    def mark(self, label: str) -> None:
        """An event ``label`` now (into the recording and the live view)."""
        self.events.put(self.tick, label)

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
        """The controller's and the backend's new events (e.g. EMCY texts of CiA 402 drives)
        into :attr:`events`, once."""
        self.events.drain(self.controller.events)
        be_events = getattr(self.backend, "events", None)
        if be_events:
            self.events.drain(be_events)

    def write_recording(self, out_dir: Path, stem: str, metadata: Mapping[str, Any] | None = None) -> list[Path]:
        """Finalise the recording as ``out_dir/stem.mf4`` (its captures beside it), with more
        header ``metadata`` and the loop reports; returns the files. The recording ends here:
        the bench records no further tick."""
        self._flush_events()
        meta = dict(metadata or {})
        if self.reports:
            meta["loop_report"] = self.reports[-1].to_dict()
        with self.events.exclusive():
            rep = self.recorder.finish(Path(out_dir) / f"{stem}.mf4", metadata=meta)
        return [rep.path, *rep.captures]

    def loop_summary(self) -> dict[str, Any]:
        """The loop report of the (last) run as a dict."""
        return self.reports[-1].to_dict() if self.reports else {}
