"""Soak tests (slow): a long seeded random sequence of valid steps and injected faults on the FMU
backend (one bench), and on the cabinet backend with the cabinet in its own process over the
hub (a few benches in a row, each ended by a CAN TPDO drop). Every fault must be detected
within its bound and leave the drives stopped; memory (the live blocks of Python's allocator in
this process, after a collection) and open file descriptors must stay flat. On a failure the
seed and the step list so far are printed, so that the sequence can be replayed
(``SOAK_SEED=<seed> python -m pytest tests/test_soak.py``)."""

from __future__ import annotations

import gc
import math
import os
import random

import numpy as np
import pytest

from hil.backends.rs232_client import read_absolute
from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.scenario import Scenario, ScenarioRunner
from memory_probe import live_blocks, rss_bytes

pytestmark = pytest.mark.slow

SEED = int(os.environ.get("SOAK_SEED", "20261215"))
ROUNDS = int(os.environ.get("SOAK_ROUNDS", "30"))
HUB_BENCHES = int(os.environ.get("SOAK_HUB_BENCHES", "3"))
HUB_ROUNDS = int(os.environ.get("SOAK_HUB_ROUNDS", "5"))  # per bench, before its closing can_drop

#: fault -> (parameters, detection bound in ticks, what the fault message names)
FAULTS = {
    "encoder_glitch": (lambda r: {"axis": r.randint(1, 6), "counts": r.choice([-1, 1]) * r.randint(4000, 10**6)},
                       2, "encoder of axis"),
    "drive_fault": (lambda r: {"axis": r.randint(1, 6), "code": r.choice(["FAULT_OVERSPEED", "FAULT_TORQUE"]),
                               "ticks": r.randint(1, 40)}, 3, "axis"),
}


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


#: live allocator blocks a soak step may add (the bench's per-run log: a loop report per run,
#: the step ticks, events and marks; measured 18 on the FMU backend, 9 over the hub); a leak per
#: tick adds hundreds per step, the runner keeping its step results 8
BLOCKS_PER_STEP = 30


#: resident memory (bytes) the whole soak may add after its warm-up: the live-block count sees
#: objects, not their size (a numpy buffer grown in place adds no block), so the bytes are
#: bounded too (measured +12 MB on the FMU backend over 177 steps, +2 MB over the hub); a leak
#: of 1 kB a tick (~0.5 MB a step) exceeds it within 100 steps
RSS_GROWTH_BYTES = 48 << 20


def _random_steps(r: random.Random, robot, faults: dict = FAULTS) -> list[dict]:
    """One round: small moves and waits, maybe a fault (expected within its bound) and a reset."""
    steps: list[dict] = [{"do": "enable"}]
    for _ in range(r.randint(1, 3)):
        kind = r.choice(["move_joint", "wait", "jog", "move_linear"])
        if kind == "move_joint":
            steps.append({"do": "move_joint", "by_deg": [r.uniform(-2, 2) for _ in range(6)],
                          "profile": r.choice(["T", "S"]), "speed_scale": r.uniform(0.2, 1.0)})
        elif kind == "wait":
            steps.append({"do": "wait", "seconds": r.uniform(0.0, 0.05)})
        elif kind == "jog":
            steps.append({"do": "jog", "axis": r.choice(["x", "y", "z"]), "speed": r.uniform(-0.03, 0.03) or 0.01,
                          "seconds": r.uniform(0.01, 0.05)})
        else:
            steps.append({"do": "move_linear", "by_xyz_m": [r.uniform(-0.01, 0.01) for _ in range(3)],
                          "profile": r.choice(["T", "S"])})
    if r.random() < 0.6:
        name = r.choice(sorted(faults))
        params, bound, text = faults[name]
        steps.append({"do": "inject", "fault": name, "params": params(r),
                      "expect": {"fault_within_ticks": bound, "fault_contains": text}})
    steps += [{"do": "wait", "seconds": 0.02}, {"do": "reset_fault"}, {"do": "wait", "seconds": 0.06}]
    return steps


def test_soak_random_steps_and_faults_on_the_fmu_backend():
    r = random.Random(SEED)
    cfg = BenchConfig()  # the recording streams to disk: memory must not grow
    done: list[dict] = []
    fds0 = mem0 = None
    with Bench(cfg) as bench:
        bench.power_on()
        runner = ScenarioRunner(Scenario("soak", "<soak>", cfg, [], {}), log=None)
        for k in range(ROUNDS):
            steps = _random_steps(r, bench.robot)
            try:
                results = runner.execute(bench, steps)
                bad = [x.failure_text() for x in results if not x.ok]
                assert not bad, bad
                assert bench.controller.fault is None and bench.controller.state.value != "fault"
                assert np.isfinite(bench.controller.q).all()
                # the re-latch: the joints are the plant's (within the absolute encoder's step)
                q_plant = np.array(bench.backend.plant.outputs()[:6]) / np.asarray(bench.robot.reducer_ratio)
                assert np.abs(bench.controller.q - q_plant).max() < 1e-3
            except Exception:
                print(f"\nsoak reproducer: SOAK_SEED={SEED} SOAK_ROUNDS={k + 1}; failing round {k}: {steps}\n"
                      f"earlier rounds: {len(done)} steps")
                raise
            done += steps
            runner.results.clear()  # the runner's result list is the test's, not the bench's
            runner._by_label.clear()
            if k == 4:  # after warm-up (caches, first plans)
                fds0, mem0, rss0, steps0 = _open_fds(), live_blocks(), rss_bytes(), len(done)
        fds1, mem1, rss1 = _open_fds(), live_blocks(), rss_bytes()
    assert fds0 is not None, f"SOAK_ROUNDS={ROUNDS}: the soak needs more than 5 rounds (5 are its warm-up)"
    injected = sum(1 for s in done if s["do"] == "inject")
    print(f"soak: seed {SEED}, {ROUNDS} rounds, {len(done)} steps, {injected} faults, "
          f"live blocks {mem0} -> {mem1} ({(mem1 - mem0) / max(len(done) - steps0, 1):.1f} per step), "
          f"RSS {rss0 / 1e6:.1f} -> {rss1 / 1e6:.1f} MB, fds {fds0} -> {fds1}")
    assert injected >= ROUNDS // 3
    assert fds1 <= fds0, (fds0, fds1)
    # flat: the only growth is the bench's per-run log, not the plant's, the plans' or the
    # recording's memory (a ring of 5 s): in objects and in bytes
    assert mem1 - mem0 < BLOCKS_PER_STEP * (len(done) - steps0), (mem0, mem1)
    assert rss1 - rss0 < RSS_GROWTH_BYTES, (rss0, rss1)


def _absolute_q(bench: Bench) -> np.ndarray:
    """The joints (rad) from the cabinet's absolute encoders, read over its RS232 pty."""
    robot = bench.robot
    got, _ = read_absolute(bench.backend.serial_port, list(range(1, 7)), timeout_s=0.5)
    turns = np.array([a.multi_turn + a.single_turn / (1 << robot.abs_single_turn_bits) for a in got])
    return turns * 2 * math.pi / np.asarray(robot.reducer_ratio)


def test_soak_random_steps_and_faults_on_the_cabinet_over_the_hub(hub_config):
    """The same random rounds on the cabinet backend, the cabinet in its own process over the
    hub; sensor and drive faults in the rounds, and each bench ended by a ``can_drop`` (the link
    is lost for good: detected within ``tpdo_timeout_cycles``, then a new bench and cabinet).
    After each round the controller's joints equal the cabinet's absolute encoders (its plant)."""
    r = random.Random(SEED + 1)
    cfg = hub_config()
    done: list[dict] = []
    fds0 = mem0 = None
    for b in range(HUB_BENCHES):
        with Bench(cfg) as bench:
            bench.power_on()
            runner = ScenarioRunner(Scenario("soak-hub", "<soak>", cfg, [], {}), log=None)
            bound = bench.backend.options.tpdo_timeout_cycles
            for k in range(HUB_ROUNDS + 1):
                if k < HUB_ROUNDS:
                    steps = _random_steps(r, bench.robot)
                else:  # the bench's last round: a TPDO drop loses the link
                    steps = [{"do": "enable"}, {"do": "move_joint", "by_deg": [r.uniform(-2, 2) for _ in range(6)]},
                             {"do": "inject", "fault": "can_drop",
                              "params": {"axis": r.randint(1, 6), "frames": r.randint(bound + 5, 200)},
                              "expect": {"fault_within_ticks": bound, "fault_contains": "link"}}]
                try:
                    results = runner.execute(bench, steps)
                    bad = [x.failure_text() for x in results if not x.ok]
                    assert not bad, bad
                    assert np.isfinite(bench.controller.q).all()
                    if k < HUB_ROUNDS:
                        assert bench.controller.fault is None and bench.controller.state.value != "fault"
                        # the plant is the cabinet's: its absolute encoders (a step of 2^-bits turn)
                        assert np.abs(bench.controller.q - _absolute_q(bench)).max() < 1e-3
                    else:
                        assert bench.controller.fault is not None and "link" in bench.controller.fault
                except Exception:
                    print(f"\nsoak reproducer: SOAK_SEED={SEED} SOAK_HUB_BENCHES={b + 1}; failing bench {b} "
                          f"round {k}: {steps}\nearlier: {len(done)} steps")
                    raise
                done += steps
                runner.results.clear()
                runner._by_label.clear()
            del runner
        del bench
        gc.collect()
        if b == 0:  # after warm-up (imports, caches, the first cabinet process)
            fds0, mem0, rss0, steps0 = _open_fds(), live_blocks(), rss_bytes(), len(done)
    fds1, mem1, rss1 = _open_fds(), live_blocks(), rss_bytes()
    injected = sum(1 for s in done if s["do"] == "inject")
    print(f"soak over the hub: seed {SEED + 1}, {HUB_BENCHES} benches x {HUB_ROUNDS + 1} rounds, {len(done)} steps, "
          f"{injected} faults, live blocks {mem0} -> {mem1}, RSS {rss0 / 1e6:.1f} -> {rss1 / 1e6:.1f} MB, "
          f"fds {fds0} -> {fds1}")
    assert injected >= HUB_BENCHES
    assert fds1 <= fds0, (fds0, fds1)
    # each bench closed and gone: what stays is caches, not a bench's log or recording
    assert mem1 - mem0 < BLOCKS_PER_STEP * (len(done) - steps0), (mem0, mem1)
    assert rss1 - rss0 < RSS_GROWTH_BYTES, (rss0, rss1)
