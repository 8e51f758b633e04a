"""Benchmark: cost of one 1 ms communication step of the robot plant FMU from Python.

Measures, per step (µs): the full bench cycle ``set_inputs -> step -> outputs`` through
:class:`plant_fmu.FmuPlant`; the raw ``fmi2DoStep`` call alone (the time spent inside the FMU:
10 RK4 sub-steps of the 6-axis model plus outputs); each FmuPlant call on its own; and, as a peer,
the same cycle through fmpy's high-level list API (``setReal``/``doStep``/``getReal``).

Usage::

    python tools/bench_plant.py [--steps 5000] [--step-ms 1] [--repeats 3]

Targets (DESIGN): < 30 µs per step in total, Python-side overhead < 5 µs.  Only the median and
p99 are meaningful on shared VMs (hypervisor stalls); p99.9 / max are printed for information.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no BLAS spin threads competing for the cores

import argparse
import gc
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np

from hil.stats import summary


def _stats(ns: np.ndarray) -> dict[str, float]:
    return summary(ns / 1000.0)


def _time(fn: Callable[[int], None], n: int) -> np.ndarray:
    out = np.empty(n, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(n):
        t0 = clock()
        fn(k)
        out[k] = clock() - t0
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print a table; returns 0."""
    ap = argparse.ArgumentParser(prog="bench_plant", description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000, help="timed steps per measurement")
    ap.add_argument("--step-ms", type=float, default=1.0, help="communication step, ms")
    ap.add_argument("--repeats", type=int, default=3, help="repeat each measurement, keep the best median")
    args = ap.parse_args(list(argv) if argv is not None else None)

    from controller.robot import default_robot
    from plant_fmu.build import build_fmu
    from plant_fmu.parameters import fmu_start_values
    from plant_fmu.plant import FmuPlant, load_port_map

    fmu = build_fmu()
    robot = default_robot()
    ports = load_port_map()
    h = args.step_ms * 1e-3
    n = args.steps
    plant = FmuPlant(fmu, inputs=ports.input_ports, outputs=ports.output_ports, step_s=h,
                     start_values=fmu_start_values(robot))
    n_in, n_out = len(ports.input_ports), len(ports.output_ports)

    # inputs: all drives enabled, small sinusoidal speed commands (the arm moves and rings)
    total = (2 * args.repeats + 1) * n * 4 + 1000
    tt = np.arange(total) * h
    u_all = np.zeros((total, n_in))
    u_all[:, :6] = 0.05 * np.sin(2 * np.pi * 1.5 * tt[:, None] + np.arange(6))
    u_all[:, 6:12] = 1.0

    state = {"k": 0}

    def cycle(_: int) -> None:
        k = state["k"]
        plant.set_inputs(u_all[k])
        plant.step()
        plant.outputs()
        state["k"] = k + 1

    raw, comp, args_tail = plant._raw_step, plant._comp_arg, plant._step_args

    def raw_step(_: int) -> None:
        # the FMU's own work: one fmi2DoStep through the bare ctypes pointer
        status = raw(comp, plant._k * h, h, 1, *args_tail)
        if status > 1:
            raise RuntimeError("fmi2DoStep failed")
        plant._k += 1

    def only(fn: Callable[[], object]) -> Callable[[int], None]:
        return lambda _k: fn()

    u0 = u_all[0]
    for _ in range(1000):
        cycle(0)
    gc.collect()
    gc.freeze()
    best: dict[str, dict[str, float]] = {}
    for _ in range(args.repeats):
        for name, fn in (("full set_inputs+step+outputs", cycle),
                         ("raw fmi2DoStep (inside the FMU)", raw_step),
                         ("FmuPlant.set_inputs", only(lambda: plant.set_inputs(u0))),
                         ("FmuPlant.outputs", only(plant.outputs))):
            s = _stats(_time(fn, n))
            if name not in best or s["p50"] < best[name]["p50"]:
                best[name] = s
    plant.close()

    # peer: fmpy's high-level API with Python lists on the same FMU
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    byname = {v.name: v for v in md.modelVariables}
    unzip = extract(str(fmu))
    cwd = os.getcwd()
    try:
        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName="peer")
    finally:
        os.chdir(cwd)
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    vr_cmd = [byname[p].valueReference for p in ports.input_ports[:6]]
    vr_en = [byname[p].valueReference for p in ports.input_ports[6:12]]
    vr_real = [byname[p].valueReference for p in ports.output_ports if byname[p].type == "Real"]
    vr_int = [byname[p].valueReference for p in ports.output_ports if byname[p].type == "Integer"]
    pk = {"k": 0}

    def peer(_: int) -> None:
        k = pk["k"]
        slave.setReal(vr_cmd, list(u_all[k, :6]))
        slave.setBoolean(vr_en, [True] * 6)
        slave.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        slave.getReal(vr_real)
        slave.getInteger(vr_int)
        pk["k"] = k + 1

    for _ in range(500):
        peer(0)
    for _ in range(args.repeats):
        s = _stats(_time(peer, n))
        name = "peer: fmpy setReal/doStep/getReal (lists)"
        if name not in best or s["p50"] < best[name]["p50"]:
            best[name] = s
    slave.terminate()
    slave.freeInstance()
    gc.unfreeze()

    print(f"robot plant FMU {fmu.name}: {n_in} inputs, {n_out} outputs, step {args.step_ms:g} ms "
          f"(sub-step 0.1 ms, RK4), {n} steps x best of {args.repeats}")
    print(f"{'measurement':44s} {'median':>8s} {'p99':>8s} {'p99.9':>8s} {'max':>8s}   [µs per step]")
    for name, s in best.items():
        print(f"{name:44s} {s['p50']:8.2f} {s['p99']:8.2f} {s['p99_9']:8.2f} {s['max']:8.1f}")
    full = best["full set_inputs+step+outputs"]["p50"]
    inside = best["raw fmi2DoStep (inside the FMU)"]["p50"]
    print(f"share inside the FMU: {100.0 * inside / full:.0f} %   Python-side overhead: {full - inside:.2f} µs "
          f"(target < 5)   total: {full:.2f} µs (target < 30)   real-time factor at {args.step_ms:g} ms: "
          f"{args.step_ms * 1000.0 / full:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
