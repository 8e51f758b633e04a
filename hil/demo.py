"""``robot-hil demo``: the paper's T- vs S-curve experiment on the bench.

Power on, enable, home, then the same Cartesian line move once with a T-curve and once with an
S-curve with equal ``v_max`` and ``a_max``; the end acceleration is analysed over the same
window (move start + the longer move's duration + settling) for both. The default move (along
world y, tool pointing down, 0.30 m at 0.8 m/s, 5 m/s²) is the one docs/EXPERIMENT.md's baseline
uses; ``j_max`` is set so that the jerk time ``Tj = a_max/j_max`` is 34 ms: the paper-like
``f·Tj ≈ 0.5`` for the default plant's first mode (≈ 14.7 Hz along this move, measured from the
T-curve's residual ring in the demo's spectrum).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from controller.kinematics import fk, ik, pose_from_xyz_rpy
from controller.motion import CartesianLimits
from controller.profiles import SCurve, TCurve
from hil.bench import Bench
from hil.bench_config import BenchConfig, override
from hil.steps import Enable, Home, Mark, MoveJoint, MoveLinear, Wait
from hil.loop import format_settings
from hil.plain_data import plain
from hil.analysis.report import REPORT_KEYS, format_table, reduction_pct, write_report
from hil.analysis.vibration import gravity_in_tool, vibration_metrics
from controller.errors import RunError


class DemoError(RunError):
    """The experiment could not run to the end (fault, refused move); recording was written."""


@dataclass(frozen=True)
class DemoConfig:
    """The experiment's move (m, rad via ``rpy_deg``) and limits (m/s, m/s², m/s³)."""

    start_xyz_m: tuple[float, float, float] = (0.35, -0.15, 0.45)
    goal_xyz_m: tuple[float, float, float] = (0.35, 0.15, 0.45)
    rpy_deg: tuple[float, float, float] = (180.0, 0.0, 0.0)
    v_max: float = 0.8
    a_max: float = 5.0
    j_max: float = 5.0 / 0.034
    settle_s: float = 1.5
    pre_settle_s: float = 2.5  # at rest before each measured move: the previous ring has died out

    def limits(self) -> CartesianLimits:
        return CartesianLimits(v_max=self.v_max, a_max=self.a_max, j_max=self.j_max)

    def pose(self, xyz: tuple[float, float, float]) -> np.ndarray:
        return pose_from_xyz_rpy(xyz, np.radians(self.rpy_deg))

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(np.subtract(self.goal_xyz_m, self.start_xyz_m)))

    def line_move(self, profile: str, **changes: Any) -> "LineMove":
        """This experiment's move as a :class:`LineMove` (``changes``: any of its fields)."""
        base = dict(start_xyz_m=self.start_xyz_m, goal_xyz_m=self.goal_xyz_m, rpy_deg=self.rpy_deg,
                    profile=profile, v_max=self.v_max, a_max=self.a_max, j_max=self.j_max,
                    settle_s=self.settle_s, pre_settle_s=self.pre_settle_s)
        return LineMove(**{**base, **changes})

    def durations(self) -> tuple[float, float]:
        d = self.distance_m
        return (TCurve(d, self.v_max, self.a_max).duration,
                SCurve(d, self.v_max, self.a_max, self.j_max).duration)


def _vibration_signal(bench: Bench, first: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(accelerometer xyz, gravity reading at the measured pose) over ticks first..first+n."""
    rec = bench.recorder.window(first, first + n - 1)  # read from the file, that window only
    acc = np.column_stack([rec.column(c) for c in ("tool.accel_x_m_s2", "tool.accel_y_m_s2", "tool.accel_z_m_s2")])
    q = np.column_stack([rec.column(f"joint{i}.q_rad") for i in range(1, 7)])
    rot = np.array([fk(bench.robot, qq)[:3, :3] for qq in q])
    return acc, gravity_in_tool(rot)


def measure_window(bench: Bench, first: int, n: int, direction: Sequence[float] | None = None, *,
                   vibration_only: bool = False) -> tuple[dict[str, Any], np.ndarray]:
    """Vibration metrics and the analysed signal of ticks ``first .. first+n`` of a bench run.

    The signal (m/s²) is the accelerometer minus gravity at the measured pose (from the
    encoder angles), mean removed, projected on ``direction`` (tool frame; None: the window's
    own principal axis). Returns ``(vibration_metrics(...) dict, projected signal)``; the
    dict's ``direction`` is the one used (pass it on to compare runs on one axis).

    ``vibration_only``: also the secondary metric of docs/EXPERIMENT.md, under the dict's key
    ``"vibration_only"``: the same signal with the commanded acceleration
    (:func:`commanded_acceleration`) removed too, on the same direction — the arm's own
    vibration, not the paper's signal.
    """
    acc, grav = _vibration_signal(bench, first, n)
    fs = 1.0 / bench.period_s
    m = vibration_metrics(acc, fs, gravity_tool=grav, direction=direction)
    if vibration_only:
        m["vibration_only"] = vibration_metrics(acc - commanded_acceleration(bench, first, n), fs,
                                                gravity_tool=grav, direction=m["direction"])
    d = acc - grav
    return m, (d - d.mean(axis=0)) @ np.asarray(m["direction"])


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f} %"


def commanded_acceleration(bench: Bench, first: int, n: int) -> np.ndarray:
    """The rigid-body acceleration (m/s², tool frame, ``(n, 3)``) the setpoints command at the
    tool point over ticks first..first+n: second difference of the setpoint pose's position,
    rotated into the setpoint's tool frame (what an accelerometer on a rigid arm would read,
    gravity apart)."""
    lo = max(first - 1, 0)
    rec = bench.recorder.window(lo, first + n)  # the file's rows lo .. first+n (fewer at its end)
    q = np.column_stack([rec.column(f"joint{i}.q_set_rad") for i in range(1, 7)])
    poses = [fk(bench.robot, qq) for qq in q]
    p = np.array([t[:3, 3] for t in poses])
    a = np.zeros_like(p)
    a[1:-1] = (p[2:] - 2.0 * p[1:-1] + p[:-2]) / bench.period_s ** 2
    rot = np.array([t[:3, :3] for t in poses])
    a_tool = np.einsum("kji,kj->ki", rot, a)
    return a_tool[first - lo:first - lo + n]


@dataclass(frozen=True)
class LineMove:
    """One Cartesian line move measured on a fresh bench (see :func:`run_line_move`).

    Move: ``start_xyz_m`` → ``goal_xyz_m`` (m) with the tool at ``rpy_deg`` (deg), profile
    ``"T"`` or ``"S"`` with ``v_max`` (m/s), ``a_max`` (m/s²), ``j_max`` (m/s³, S only), an
    optional input shaper (``shaper`` "ZV"/"ZVD"/..., tuned to ``shaper_hz`` Hz, ``shaper_zeta``).
    Analysis: ``window_s`` (s) from the move's start (None: the move's duration + ``settle_s``),
    after ``pre_settle_s`` (s) at rest at the start; signal projected on ``direction`` (tool
    frame; None: the principal axis of the window). ``record_dir``: write the full bench
    recording there as ``record_stem`` (None: no files). ``keep_signal``: return the signal.
    """

    start_xyz_m: tuple[float, float, float] = (0.35, -0.15, 0.45)
    goal_xyz_m: tuple[float, float, float] = (0.35, 0.15, 0.45)
    rpy_deg: tuple[float, float, float] = (180.0, 0.0, 0.0)
    profile: str = "T"
    v_max: float = 0.8
    a_max: float = 5.0
    j_max: float = 5.0 / 0.034
    shaper: str | None = None
    shaper_hz: float | None = None
    shaper_zeta: float = 0.0
    window_s: float | None = None
    settle_s: float = 1.5
    pre_settle_s: float = 2.5  # at rest before each measured move: the previous ring has died out
    direction: tuple[float, float, float] | None = None
    record_dir: str | None = None
    record_stem: str = "recording"
    keep_signal: bool = True

    def limits(self) -> CartesianLimits:
        return CartesianLimits(v_max=self.v_max, a_max=self.a_max, j_max=self.j_max)

    def pose(self, xyz: Sequence[float]) -> np.ndarray:
        return pose_from_xyz_rpy(xyz, np.radians(self.rpy_deg))

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(np.subtract(self.goal_xyz_m, self.start_xyz_m)))

    @property
    def jerk_time_s(self) -> float:
        """``Tj = a_max/j_max`` (s) of an S-curve (0 for a T-curve)."""
        return self.a_max / self.j_max if self.profile == "S" else 0.0

    def profile_duration_s(self) -> float:
        """Duration (s) of the unshaped profile (``TCurve``/``SCurve`` over ``distance_m``)."""
        d = self.distance_m
        if self.profile == "T":
            return TCurve(d, self.v_max, self.a_max).duration
        return SCurve(d, self.v_max, self.a_max, self.j_max).duration

    def duration_s(self, period_s: float = 1e-3) -> float:
        """Planned duration of the move (s), the shaper's delay (whole ticks) included."""
        dur = self.profile_duration_s()
        if self.shaper is None:
            return dur
        from controller.shaping import fir_taps, make_shaper

        delays, _ = fir_taps(make_shaper(self.shaper, self.shaper_hz, self.shaper_zeta), period_s)
        return math.ceil(dur / period_s - 1e-9) * period_s + int(delays[-1]) * period_s


_RUNS = itertools.count()


def private_bus(cfg: BenchConfig, tag: str | None = None) -> BenchConfig | None:
    """The bench with a bus of this run's own, for runs side by side (sweep workers, Dask
    threads), where its backend can make one (``isolated_options``, e.g. the cabinet's); the
    same bench (its options as they are) for a backend without a bus; None when its bus is a
    real one the runs share."""
    from hil.backends import backend_class

    isolate = backend_class(cfg.backend).isolated_options
    options = isolate(cfg.backend_options, tag or f"run{os.getpid()}-{next(_RUNS)}")
    return None if options is None else override(cfg, backend_options=options)


def run_line_move(bench_config: BenchConfig, move: LineMove) -> dict[str, Any]:
    """Run one line move on a fresh bench (virtual or real time) and measure it.

    Sequence: power on, enable, home, joint move to the start, ``pre_settle_s`` at rest, the
    line move, rest until the analysis window (``move.window_s`` from the move's start) is
    recorded. Module-level and free of shared state (its own bench, plant and extracted FMU),
    so it can run in any worker process.

    Returns a plain dict: ``metrics`` (the :data:`REPORT_KEYS` and ``band_10_30_freq_hz``,
    m/s²), ``per_axis``, ``direction`` (tool frame), ``duration_s`` (planned, s),
    ``move_ticks`` (ticks the move step took), ``window_s``, ``n`` (samples), ``fs_hz``,
    ``signal`` (list of floats, m/s², if ``keep_signal``), ``simulated_s``, ``wall_s``,
    ``files``. Raises :class:`DemoError` when the run cannot be completed.
    """
    dt = bench_config.period_s
    duration = move.duration_s(dt)
    window_s = move.window_s if move.window_s is not None else duration + move.settle_s
    if window_s < duration:
        raise DemoError(f"analysis window {window_s:.3f} s is shorter than the move ({duration:.3f} s)")
    n_win = int(round(window_s / dt))
    cfg = private_bus(bench_config) or bench_config  # a real bus stays shared: the caller runs those serially
    start_pose, goal_pose = move.pose(move.start_xyz_m), move.pose(move.goal_xyz_m)
    wall0 = time.perf_counter()
    with Bench(cfg) as bench:
        if move.record_dir is not None:  # streamed there from the first tick (crash safe)
            bench.record_to(Path(move.record_dir), move.record_stem,
                            metadata={"line_move": asdict(move)})
        bench.power_on()
        q_start = ik(bench.robot, start_pose, bench.robot.home)
        if not q_start.ok:
            raise DemoError(f"start pose {move.start_xyz_m} is not usable: {q_start.status.value}")
        marks: dict[str, int] = {}
        line = MoveLinear(goal_pose, move.profile, move.limits(), label="line move",
                                shaper=move.shaper, shaper_hz=move.shaper_hz,
                                shaper_zeta=move.shaper_zeta)
        steps = [Enable(), Home(), MoveJoint(q_goal=q_start.q, label="to start"),
                 Wait(move.pre_settle_s), Mark("window"), line,
                 Wait(window_s - duration + 2 * dt, label="settle")]

        def on_step(step, what: str) -> None:
            if what == "start" and isinstance(step, Mark):
                marks[step.label] = bench.tick

        try:
            result = bench.run(steps, on_step=on_step)
        finally:  # the analysis reads the finalised file, written on any way out
            written = bench.write_recording(Path(move.record_dir or "."), move.record_stem) \
                if move.record_dir is not None else [bench.recorder.finish().path]
        files = [str(p) for p in written] if move.record_dir is not None else []
        if not result.ok:
            raise DemoError(result.message)
        first = marks["window"]
        metrics, sig = measure_window(bench, first, n_win, move.direction)
        move_ticks = next(last - f + 1 for label, f, last in result.step_ticks if label == "line move")
        simulated = bench.tick * dt
    keys = REPORT_KEYS + ("band_10_30_freq_hz",)
    return {
        "metrics": {k: float(metrics[k]) for k in keys},
        "per_axis": {ax: {k: float(v[k]) for k in keys} for ax, v in metrics["per_axis"].items()},
        "direction": [float(c) for c in metrics["direction"]],
        "duration_s": duration,
        "move_ticks": int(move_ticks),
        "window_s": n_win * dt,
        "n": n_win,
        "fs_hz": 1.0 / dt,
        "signal": [float(x) for x in sig] if move.keep_signal else None,
        "simulated_s": simulated,
        "wall_s": time.perf_counter() - wall0,
        "files": files,
    }


def run_demo(out_dir: Path, bench_config: BenchConfig = BenchConfig(), demo: DemoConfig = DemoConfig(),
             *, progress: bool = False, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the experiment, write report and recordings into ``out_dir``; returns the report."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    dt = bench_config.period_s
    dur_t, dur_s = demo.durations()
    window_s = max(dur_t, dur_s) + demo.settle_s
    n_win = int(round(window_s / dt))
    start_pose, goal_pose = demo.pose(demo.start_xyz_m), demo.pose(demo.goal_xyz_m)
    lim = demo.limits()
    wall0 = time.perf_counter()
    with Bench(bench_config, progress=progress) as bench:
        bench.record_to(out_dir, "recording", metadata={"demo": asdict(demo)})
        log(f"robot-hil demo: {bench.robot.name}, backend '{bench_config.backend}', "
            f"{'real' if bench_config.realtime else 'virtual'} time, period {dt * 1e3:g} ms")
        bench.power_on()
        q_start = ik(bench.robot, start_pose, bench.robot.home)
        if not q_start.ok:
            raise DemoError(f"demo start pose {demo.start_xyz_m} is not usable: {q_start.status.value}")
        steps = [
            Enable(), Home(),
            MoveJoint(q_goal=q_start.q, label="to start"), Wait(demo.pre_settle_s),
            Mark("T-curve move"), MoveLinear(goal_pose, "T", lim, label="T-curve move"),
            Wait(window_s - dur_t, label="T settle"),
            MoveLinear(start_pose, "S", lim, label="back to start"), Wait(demo.pre_settle_s),
            Mark("S-curve move"), MoveLinear(goal_pose, "S", lim, label="S-curve move"),
            Wait(window_s - dur_s, label="S settle"),
        ]
        expected = 2 * window_s + 2 * demo.pre_settle_s + dur_s + 3.0
        marks: dict[str, int] = {}

        def on_step(step, what: str) -> None:
            if what == "start":
                if isinstance(step, Mark):
                    marks[step.label] = bench.tick
                elif not progress:  # a mark shares its move's label: one line per move
                    log(f"  {bench.tick * dt:7.3f} s  {step.label}")

        try:
            result = bench.run(steps, on_step=on_step, expected_s=expected)
        finally:
            wall = time.perf_counter() - wall0
            files = bench.write_recording(out_dir, "recording")
        if not result.ok:
            raise DemoError(f"{result.message} (recording written to {files[0]})")
        sig = {}
        metrics: dict[str, Any] = {}
        secondary: dict[str, Any] = {}
        direction = None
        for key, label in (("t_curve", "T-curve move"), ("s_curve", "S-curve move")):
            m, sig[label] = measure_window(bench, marks[label], n_win, direction, vibration_only=True)
            direction = m["direction"]
            metrics[key] = {k: m[k] for k in REPORT_KEYS}
            secondary[key] = {k: m["vibration_only"][k] for k in REPORT_KEYS}
        secondary["reduction_pct"] = reduction_pct(secondary["t_curve"], secondary["s_curve"])
        ticks = bench.tick
        loop = bench.loop_summary()
    report = {
        "t_curve": metrics["t_curve"],
        "s_curve": metrics["s_curve"],
        "reduction_pct": reduction_pct(metrics["t_curve"], metrics["s_curve"]),
        "loop": loop,
        "run": {"simulated_s": ticks * dt, "wall_s": wall, "realtime_factor": ticks * dt / wall},
        "config": {
            "robot": bench.robot.name,
            "move": {"description": f"line {demo.start_xyz_m} → {demo.goal_xyz_m} m, "
                                    f"tool rpy {demo.rpy_deg} deg ({demo.distance_m:.3f} m)",
                     "start_xyz_m": list(demo.start_xyz_m), "goal_xyz_m": list(demo.goal_xyz_m),
                     "rpy_deg": list(demo.rpy_deg), "distance_m": demo.distance_m,
                     "duration_t_s": dur_t, "duration_s_s": dur_s, "window_s": window_s,
                     "settle_s": demo.settle_s},
            "limits": {"v_max": demo.v_max, "a_max": demo.a_max, "j_max": demo.j_max,
                       "jerk_time_s": demo.a_max / demo.j_max},
            "backend": bench_config.backend,
            "period_s": dt,
            "signal": (f"accelerometer minus gravity at the measured pose, mean removed, projected "
                       f"on the T run's principal axis {np.round(direction, 3).tolist()} (tool frame), "
                       f"window {window_s:.3f} s from each move's start"),
        },
    }
    (out_dir / "vibration_only.json").write_text(json.dumps(plain(secondary), indent=2) + "\n")
    red2 = secondary["reduction_pct"]
    note2 = (f"Secondary (vibration only: the commanded rigid-body acceleration at the tool removed as well, "
             f"docs/EXPERIMENT.md; not the paper's signal), reduction 100·(T − S)/T: peak-to-peak "
             f"{_pct(red2['peak_to_peak'])}, "
             f"RMS {_pct(red2['rms'])}, 10–30 Hz band {_pct(red2['band_10_30_max'])} "
             f"(T p-p {secondary['t_curve']['peak_to_peak']:.4g} m/s², S {secondary['s_curve']['peak_to_peak']:.4g}); "
             f"all values in `vibration_only.json`.")
    write_report(report, out_dir, sig, 1.0 / dt, notes=note2)
    log("")
    log(format_table(report))
    log("")
    log(note2.replace("`", ""))
    log("")
    log(f"simulated {ticks * dt:.2f} s in {wall:.2f} s wall (x{ticks * dt / wall:.1f}); "
        f"loop: {loop.get('ticks')} ticks, {loop.get('overruns')} overruns, {loop.get('skipped')} skipped")
    for line in format_settings(loop.get("settings") or {}):  # real time: what was applied / refused
        log(f"  real time {line}")
    log(f"report: {out_dir / 'report.md'}")
    return report
