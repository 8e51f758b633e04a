"""Benchmark of the bench loop: what one tick costs, part by part, against the plant's own step.

    python tools/bench_loop.py [--repeats 3] [--rt-seconds 5] [--no-realtime]

Prints, side by side from one process (medians; the machine's load moves every figure, the
ratios much less):

* the demo in virtual time (``robot-hil demo``'s steps, recording on): one tick (the loop's own
  work measurement), and a bare ``fmi2DoStep`` of the same FMU through fmpy (``FMU2Slave.doStep``,
  the same start values) timed in between — their ratio is the issue's "≤ 2.5×" figure;
* the tick part by part (a second run with a timer around each part): backend read, controller
  step, backend write with the plant step inside it, monitor signals, recorder, and the rest of
  the bench's tick (row assembly, parameters, faults, step logic) as the difference;
* ``Controller.step`` median, in the demo and during line moves (the goal: ≤ 20 µs);
* a real-time run of the FMU bench: overruns, skipped slots, lateness and work percentiles, and
  the real-time settings applied / refused / skipped.

A part or case that ran no cycle prints ``n/a``, never a traceback. Parts the bench does not
have (a renamed method) are listed as absent.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from hil.stats import format_summary, summary

#: (label, module, class, method) of the timed parts; a nested part is inside the one above it
PARTS = (
    ("read", "hil.backends.fmu", "FmuBackend", "read"),
    ("controller", "controller.task", "Controller", "step"),
    ("write", "hil.backends.fmu", "FmuBackend", "write"),
    ("  plant step", "plant_fmu.plant", "FmuPlant", "step"),
    ("  plant set_inputs", "plant_fmu.plant", "FmuPlant", "set_inputs"),
    ("  plant outputs", "plant_fmu.plant", "FmuPlant", "outputs"),
    ("monitor signals", "hil.backends.fmu", "FmuBackend", "monitor"),
    ("recorder (writer process, lossless)", "hil.recording.process", "WriterProcess", "lossless_record"),
    ("recorder (writer thread, lossless)", "hil.recording.stream", "StreamRecorder", "lossless_record"),
)
TICK = ("hil.bench", "Bench", "_tick")


def _med(xs: Any) -> float | None:
    return summary(xs)["p50"]


def _fmt(x: float | None, unit: str = " µs", spec: str = "7.2f") -> str:
    return "    n/a" if x is None else f"{x:{spec}}{unit}"


def _ratio(a: float | None, b: float | None) -> str:
    return "n/a" if a is None or b is None or b == 0 else f"{a / b:.2f}x"


@contextlib.contextmanager
def timed(parts: tuple[tuple[str, str, str, str], ...]) -> Iterator[dict[str, list[int]]]:
    """Wrap each part's method (on its class, so that bound copies see it) with a timer (ns)."""
    samples: dict[str, list[int]] = {}
    undo: list[tuple[type, str, Any]] = []
    clock = time.perf_counter_ns
    for label, mod, cls_name, meth in parts:
        try:
            cls = getattr(importlib.import_module(mod), cls_name)
            orig = cls.__dict__[meth]
        except (ImportError, AttributeError, KeyError):
            continue
        out = samples.setdefault(label, [])

        def wrapper(*a: Any, _f: Callable[..., Any] = orig, _out: list[int] = out, **kw: Any) -> Any:
            t = clock()
            try:
                return _f(*a, **kw)
            finally:
                _out.append(clock() - t)

        setattr(cls, meth, wrapper)
        undo.append((cls, meth, orig))
    try:
        yield samples
    finally:
        for cls, meth, orig in reversed(undo):
            setattr(cls, meth, orig)


def demo_run() -> Any:
    """The demo in virtual time (recording on, output in a temporary directory); the loop report."""
    from hil.bench import Bench
    from hil.bench_config import BenchConfig
    from hil.demo import run_demo

    reports: list[Any] = []
    orig = Bench.run

    def run(self: Any, *a: Any, **kw: Any) -> Any:
        res = orig(self, *a, **kw)
        reports.append(res.loop)
        return res

    Bench.run = run  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as d:
            run_demo(Path(d), BenchConfig(), log=lambda *_: None)
    finally:
        Bench.run = orig  # type: ignore[method-assign]
    return reports[-1]


class BareStep:
    """The plant FMU of the demo stepped bare through fmpy (``FMU2Slave.doStep``)."""

    def __init__(self, period_s: float) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        from controller.robot import default_robot
        from plant_fmu.build import build_fmu
        from plant_fmu.parameters import fmu_start_values

        fmu = str(build_fmu())
        md = read_model_description(fmu)
        byname = {v.name: v for v in md.modelVariables}
        self._dir = extract(fmu)
        cwd = os.getcwd()
        try:
            self.slave = FMU2Slave(guid=md.guid, unzipDirectory=self._dir,
                                   modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bare")
        finally:
            os.chdir(cwd)
        s = self.slave
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        robot = default_robot()
        for name, value in fmu_start_values(robot, q0=robot.home).items():
            v = byname[name]
            if v.type == "Real":
                s.setReal([v.valueReference], [float(value)])
            elif v.type == "Boolean":
                s.setBoolean([v.valueReference], [bool(value)])
            else:
                s.setInteger([v.valueReference], [int(value)])
        s.enterInitializationMode()
        s.exitInitializationMode()
        s.setBoolean([byname[f"drive{i}.enable"].valueReference for i in range(1, 7)], [True] * 6)
        self.h = period_s
        self.k = 0

    def time_steps(self, n: int) -> list[int]:
        """``n`` steps, each timed alone (ns)."""
        clock, step, h = time.perf_counter_ns, self.slave.doStep, self.h
        out = []
        for _ in range(n):
            t = clock()
            step(currentCommunicationPoint=self.k * h, communicationStepSize=h)
            out.append(clock() - t)
            self.k += 1
        return out

    def close(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


def controller_on_lines(n_moves: int = 10) -> list[float]:
    """Controller.step alone (µs) during line moves on the FMU plant."""
    from controller.kinematics import fk
    from controller.motion import CartesianLimits
    from hil.bench import Bench
    from hil.bench_config import BenchConfig
    from hil.steps import Enable

    samples: list[float] = []
    with Bench(BenchConfig()) as b:
        b.power_on()
        if not b.run([Enable()]).ok:
            return samples
        ctl, be, s, dt = b.controller, b.backend, b.sensors, b.period_s
        home = fk(b.robot, b.robot.home)
        k = 0
        for m in range(n_moves):
            goal = home.copy()
            goal[:3, 3] += (0.0, 0.12 if m % 2 == 0 else 0.0, -0.04)
            ctl.move_linear(goal, "S", CartesianLimits(v_max=0.5, a_max=4.0, j_max=150.0))
            while not ctl.idle and ctl.fault is None:
                be.read(s)
                t0 = time.perf_counter_ns()
                act = ctl.step(k * dt, dt, s)
                samples.append((time.perf_counter_ns() - t0) / 1e3)
                be.write(act)
                k += 1
    return samples


def realtime_run(seconds: float) -> dict[str, Any]:
    from controller.kinematics import fk
    from hil.bench import Bench
    from hil.bench_config import BenchConfig
    from hil.steps import Enable, MoveLinear, Wait

    with Bench(BenchConfig(realtime=True)) as b:
        b.power_on()
        goal = fk(b.robot, b.robot.home)
        goal[:3, 3] += (0.0, 0.1, 0.0)
        res = b.run([Enable(), MoveLinear(goal, "S"), Wait(max(seconds - 1.5, 0.1))])
        return b.loop_summary() | {"ok": res.ok, "message": res.message}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="demo runs (each between bare-step blocks)")
    ap.add_argument("--bare-steps", type=int, default=3000, help="bare fmi2DoStep calls per block")
    ap.add_argument("--rt-seconds", type=float, default=5.0)
    ap.add_argument("--no-realtime", action="store_true", help="skip the real-time run")
    args = ap.parse_args()
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPU(s), load average "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}")

    # --- one virtual-time demo tick vs a bare fmi2DoStep, interleaved in this process
    bare = BareStep(1e-3)
    bare_ns: list[int] = bare.time_steps(500)  # warm-up, discarded below
    bare_ns = []
    tick_ns: list[int] = []
    for _ in range(max(1, args.repeats)):
        bare_ns += bare.time_steps(args.bare_steps)
        rep = demo_run()
        if rep is not None and rep.work_ns is not None:
            tick_ns += rep.work_ns.tolist()
    bare_ns += bare.time_steps(args.bare_steps)
    bare.close()
    tick, step = _med(np.asarray(tick_ns) / 1e3), _med(np.asarray(bare_ns) / 1e3)
    print(f"\nvirtual-time demo tick (loop work, {len(tick_ns)} ticks): median {_fmt(tick)}")
    print(f"bare fmi2DoStep through fmpy ({len(bare_ns)} steps):   median {_fmt(step)}")
    print(f"  tick / bare step: {_ratio(tick, step)}  (goal <= 2.5x)")

    # --- the same tick part by part (timers around each part cost about 0.3 µs each)
    with timed(PARTS + (("tick",) + TICK,)) as parts:
        demo_run()
    total = _med(np.asarray(parts.get("tick", [])) / 1e3)
    print(f"\nthe demo tick part by part (a second run, timers on; tick {_fmt(total).strip()} median):")
    top = 0.0
    for label, *_ in PARTS:
        if label not in parts:
            print(f"  {label:20s} absent")
            continue
        m = _med(np.asarray(parts[label]) / 1e3)
        if m is not None and not label.startswith(" "):
            top += m
        share = "" if m is None or not total else f"  {100 * m / total:5.1f} % of the tick"
        print(f"  {label:20s} {_fmt(m)}  ({len(parts[label])} calls){share}")
    rest = None if total is None else total - top
    print(f"  {'rest of the tick':20s} {_fmt(rest)}  (row assembly, parameters, faults, step logic: "
          "the tick minus the parts above)")
    ctl_demo = _med(np.asarray(parts.get("controller", [])) / 1e3)

    lines = controller_on_lines()
    c = summary(lines)
    print(f"\nController.step median: {_fmt(ctl_demo).strip()} in the demo, {_fmt(c['p50']).strip()} during line "
          f"moves (p99 {_fmt(c['p99']).strip()}, {c['n']} ticks); goal <= 20 µs")

    if args.no_realtime:
        return
    r = realtime_run(args.rt_seconds)
    print(f"\n1 kHz real time, FMU plant, {r.get('ticks', 0)} ticks ({'ok' if r['ok'] else r['message']}): "
          f"overruns {r.get('overruns', 'n/a')}, skipped {r.get('skipped', 'n/a')}")
    print(f"  lateness µs  {format_summary(r.get('lateness_us') or {})}")
    print(f"  tick work µs {format_summary(r.get('work_us') or {})}")
    for name, item in (r.get("settings") or {}).items():
        print(f"  {item['status']:8s} {name}: {item['detail']}")
    for n in r.get("notes", []):
        print(f"  note: {n}")


if __name__ == "__main__":
    main()
