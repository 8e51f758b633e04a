"""FixedStepLoop: virtual-time exactness, real-time logic (skips, restore), partial reports.

The real-time tests check logic only (counts, indices, ordering guarantees), never durations:
the VMs stall 100-300 ms at times.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from controller.errors import UserError
from hil.loop import FixedStepLoop, LoopConfig, LoopReport, clock_ns
from hil.realtime import APPLIED, ITEMS, REFUSED, SKIPPED, helper_cpus

PERIOD = 1e-3
STAT_KEYS = {"p50", "p99", "p99_9", "max"}


def _timer_slack() -> int | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None)
        return int(libc.prctl(30, 0, 0, 0, 0))      # PR_GET_TIMERSLACK
    except (OSError, AttributeError):
        return None


def _vm_locked_kb() -> int | None:
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmLck:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def _thread_state() -> tuple:
    return (gc.isenabled(), gc.get_freeze_count(), os.sched_getscheduler(0),
            os.sched_getparam(0).sched_priority, frozenset(os.sched_getaffinity(0)),
            _timer_slack(), _vm_locked_kb())


# --------------------------------------------------------------------------- virtual time
def test_virtual_exact_times_and_n_ticks() -> None:
    seen: list[tuple[int, float]] = []
    loop = FixedStepLoop(LoopConfig(period_s=PERIOD))
    rep = loop.run(lambda k, t: seen.append((k, t)) or True, 2500)
    assert [k for k, _ in seen] == list(range(2500))
    assert all(t == k * PERIOD for k, t in seen)          # exact product, no running sum
    assert seen[-1][1] != sum([PERIOD] * 2499)            # (a running sum would drift)
    assert rep.mode == "virtual" and rep.stopped_by == "n_ticks"
    assert (rep.ticks, rep.overruns, rep.skipped, rep.last_k) == (2500, 0, 0, 2499)
    assert rep.sim_time_s == pytest.approx(2.5)
    assert set(rep.lateness_us) == STAT_KEYS and all(v is None for v in rep.lateness_us.values())
    assert set(rep.work_us) == STAT_KEYS and all(v is not None and v > 0 for v in rep.work_us.values())
    assert rep.work_us["p50"] <= rep.work_us["p99"] <= rep.work_us["p99_9"] <= rep.work_us["max"]
    assert loop.last_report is rep


def test_virtual_stops_when_tick_returns_false() -> None:
    calls: list[int] = []

    def tick(k: int, t: float) -> bool:
        calls.append(k)
        return k < 57

    rep = FixedStepLoop().run(tick, 1000)
    assert calls == list(range(58))
    assert rep.ticks == 58 and rep.stopped_by == "tick"


def test_virtual_unbounded_stops_on_false_and_zero_ticks() -> None:
    rep = FixedStepLoop().run(lambda k, t: k < 9)
    assert rep.ticks == 10 and rep.stopped_by == "tick"
    rep0 = FixedStepLoop().run(lambda k, t: True, 0)
    assert rep0.ticks == 0 and rep0.stopped_by == "n_ticks" and rep0.work_us["p50"] is None


def test_virtual_deterministic() -> None:
    def collect() -> list[tuple[int, float]]:
        out: list[tuple[int, float]] = []
        FixedStepLoop(LoopConfig(period_s=1 / 3000)).run(lambda k, t: out.append((k, t)) or True, 777)
        return out

    assert collect() == collect()


def test_progress_callback() -> None:
    got: list[int] = []
    FixedStepLoop().run(lambda k, t: True, 2500, progress=got.append, progress_every=1000)
    assert got == [1000, 2000]


def test_report_to_dict_json_and_format() -> None:
    rep = FixedStepLoop().run(lambda k, t: True, 100)
    d = rep.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["mode"] == "virtual" and d["ticks"] == 100 and isinstance(d["notes"], list)
    text = rep.format()
    assert "virtual" in text and "ticks 100" in text and len(text.splitlines()) >= 3
    with pytest.raises(AttributeError):
        rep.ticks = 3  # type: ignore[misc]   # frozen


def test_virtual_exception_attaches_partial_report() -> None:
    loop = FixedStepLoop()

    def tick(k: int, t: float) -> bool:
        if k == 42:
            raise ValueError("bad sensor frame")
        return True

    with pytest.raises(ValueError) as ei:
        loop.run(tick, 100)
    rep: LoopReport = ei.value.loop_report  # type: ignore[attr-defined]
    assert rep is loop.last_report
    assert rep.stopped_by == "exception" and rep.ticks == 42 and rep.last_k == 42


def test_bad_arguments() -> None:
    with pytest.raises(ValueError):
        LoopConfig(period_s=0.0)
    with pytest.raises(ValueError):
        FixedStepLoop().run(lambda k, t: True, -1)
    with pytest.raises(ValueError):
        FixedStepLoop().run(lambda k, t: True, 5, progress_every=0)


# --------------------------------------------------------------------------- real time
def _rt_loop(**kw: object) -> FixedStepLoop:
    return FixedStepLoop(LoopConfig(period_s=PERIOD, realtime=True, **kw))  # type: ignore[arg-type]


def test_realtime_counts_and_alignment() -> None:
    loop = _rt_loop()
    ks: list[int] = []
    ts: list[float] = []
    starts = np.zeros(400, dtype=np.int64)

    def tick(k: int, t: float) -> bool:
        starts[len(ks)] = clock_ns()
        ks.append(k)
        ts.append(t)
        return True

    rep = loop.run(tick, 300)
    assert rep.mode == "realtime" and rep.stopped_by == "n_ticks"
    assert rep.ticks == len(ks) and rep.ticks + rep.skipped == 300
    assert ks == sorted(set(ks)) and ks[-1] <= 299
    assert all(t == k * PERIOD for k, t in zip(ks, ts))
    # a tick never starts before its own deadline
    assert all(starts[i] >= loop.deadline_ns(k) for i, k in enumerate(ks))
    assert all(v is not None for v in rep.lateness_us.values())
    assert rep.lateness_us["p50"] >= 0


def test_realtime_skips_missed_slots_without_burst() -> None:
    """One tick sleeps 3.5 periods: slots 51..53 have passed when it ends, so they are
    skipped and the next tick is slot >= 54, started on its own deadline, which was still in
    the future when the slow tick ended (so no catch-up burst)."""
    loop = _rt_loop()
    ks: list[int] = []
    starts: list[int] = []
    ends: list[int] = []

    def tick(k: int, t: float) -> bool:
        starts.append(clock_ns())
        ks.append(k)
        if k == 50:
            time.sleep(3.5 * PERIOD)
        ends.append(clock_ns())
        return True

    rep = loop.run(tick, 300)
    i50 = ks.index(50)
    assert ks[i50 + 1] >= 54                   # k jumped: 51, 52, 53 never called
    assert not {51, 52, 53} & set(ks)
    assert rep.skipped >= 3 and rep.overruns >= 1
    assert rep.ticks + rep.skipped == 300
    for i in range(len(ks) - 1):
        # each next tick's deadline was still ahead when the previous tick returned ...
        assert loop.deadline_ns(ks[i + 1]) > ends[i]
        # ... and it did not start before that deadline: ticks are paced, never back to back
        assert starts[i + 1] >= loop.deadline_ns(ks[i + 1])


def test_realtime_stops_on_false() -> None:
    rep = _rt_loop().run(lambda k, t: k < 20, 1000)
    assert rep.stopped_by == "tick" and rep.ticks + rep.skipped == 21
    assert rep.last_k == 20


def test_realtime_settings_active_then_restored() -> None:
    before = _thread_state()
    during: dict[str, object] = {}
    loop = _rt_loop(cpu=sorted(os.sched_getaffinity(0))[0])

    def tick(k: int, t: float) -> bool:
        if k == 5:
            during.update(gc=gc.isenabled(), frozen=gc.get_freeze_count(),
                          policy=os.sched_getscheduler(0), aff=os.sched_getaffinity(0),
                          slack=_timer_slack(), vmlck=_vm_locked_kb())
        return True

    rep = loop.run(tick, 50)
    assert during["gc"] is False and during["frozen"] > 0           # type: ignore[operator]
    assert len(during["aff"]) == 1                                  # type: ignore[arg-type]
    if not any("SCHED_FIFO" in n for n in rep.notes):
        assert during["policy"] == os.SCHED_FIFO
    if not any("timer slack" in n for n in rep.notes) and during["slack"] is not None:
        assert during["slack"] in (0, 1)      # Linux >= 6.x reports 0 for RT-policy threads
    if not any("memory" in n for n in rep.notes) and during["vmlck"] is not None:
        assert during["vmlck"] > 0                                  # type: ignore[operator]
    assert _thread_state() == before


def test_realtime_exception_restores_and_attaches_report() -> None:
    before = _thread_state()
    loop = _rt_loop()

    def tick(k: int, t: float) -> bool:
        if k == 20:
            raise RuntimeError("drive fault")
        return True

    with pytest.raises(RuntimeError, match="drive fault") as ei:
        loop.run(tick, 1000)
    assert _thread_state() == before
    rep: LoopReport = ei.value.loop_report  # type: ignore[attr-defined]
    assert rep is loop.last_report
    assert rep.stopped_by == "exception" and rep.last_k == 20
    assert 1 <= rep.ticks <= 20 and rep.ticks + rep.skipped == 20


def test_realtime_keyboard_interrupt_restores_and_attaches_report() -> None:
    before = _thread_state()
    loop = _rt_loop()

    def tick(k: int, t: float) -> bool:
        if k >= 10:
            raise KeyboardInterrupt
        return True

    with pytest.raises(KeyboardInterrupt) as ei:
        loop.run(tick, 1000)
    assert _thread_state() == before
    assert ei.value.loop_report.stopped_by == "keyboard_interrupt"  # type: ignore[attr-defined]
    assert loop.last_report is not None and loop.last_report.stopped_by == "keyboard_interrupt"


def test_gc_state_restored_when_disabled_before() -> None:
    gc.disable()
    try:
        _rt_loop().run(lambda k, t: True, 10)
        assert not gc.isenabled() and gc.get_freeze_count() == 0
    finally:
        gc.enable()
    _rt_loop().run(lambda k, t: True, 10)
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_realtime_without_privileged_settings() -> None:
    before = _thread_state()
    rep = _rt_loop(sched_fifo_priority=None, lock_memory=False, freeze_gc=False).run(lambda k, t: True, 30)
    assert rep.ticks + rep.skipped == 30 and rep.stopped_by == "n_ticks"
    assert _thread_state() == before


def test_missing_privilege_is_noted_not_fatal(monkeypatch: pytest.MonkeyPatch) -> None:
    def deny(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", deny)
    before = _thread_state()
    rep = _rt_loop().run(lambda k, t: True, 20)
    assert "SCHED_FIFO not permitted (EPERM): running SCHED_OTHER" in rep.notes
    assert rep.ticks + rep.skipped == 20
    assert _thread_state() == before


# --------------------------------------------------------------------------- real-time hygiene
def test_realtime_report_lists_every_setting_applied_refused_or_skipped() -> None:
    rep = _rt_loop().run(lambda k, t: True, 20)
    assert set(rep.settings) == set(ITEMS)
    assert {st for st, _ in rep.settings.values()} <= {APPLIED, REFUSED, SKIPPED}
    for st, detail in rep.settings.values():
        assert detail
        if st == REFUSED:
            assert detail in rep.notes                  # a refusal is said with its reason
    d = json.loads(json.dumps(rep.to_dict()))
    assert d["settings"]["sched_fifo"]["status"] == rep.settings["sched_fifo"][0]
    text = rep.format()
    for name in ITEMS:
        assert name in text
    # virtual time changes nothing, so it lists nothing
    assert FixedStepLoop(LoopConfig(period_s=PERIOD)).run(lambda k, t: True, 3).settings == {}


def test_sched_fifo_refused_is_listed_and_the_loop_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    def deny(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", deny)
    ticks: list[int] = []
    rep = _rt_loop().run(lambda k, t: ticks.append(k) or True, 30)
    assert rep.settings["sched_fifo"][0] == REFUSED and "EPERM" in rep.settings["sched_fifo"][1]
    assert rep.stopped_by == "n_ticks" and rep.ticks == len(ticks) and rep.ticks + rep.skipped == 30
    assert rep.settings["gc"][0] == APPLIED            # the other items went on regardless


def test_switch_interval_set_for_the_run_and_restored() -> None:
    before = sys.getswitchinterval()
    seen: list[float] = []
    rep = _rt_loop(switch_interval_s=2e-4).run(lambda k, t: seen.append(sys.getswitchinterval()) or True, 5)
    assert rep.settings["switch_interval"][0] == APPLIED
    assert seen and all(abs(s - 2e-4) < 1e-9 for s in seen)
    assert sys.getswitchinterval() == before
    rep = _rt_loop(switch_interval_s=None).run(lambda k, t: True, 5)
    assert rep.settings["switch_interval"][0] == SKIPPED


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_loop_on_one_cpu_helpers_and_children_on_the_others() -> None:
    allowed = set(os.sched_getaffinity(0))
    stop = threading.Event()
    helper_aff: list[set[int]] = []

    def helper() -> None:  # a helper thread alive during the run reads its own affinity
        while not stop.wait(0.002):
            helper_aff.append(set(os.sched_getaffinity(0)))

    th = threading.Thread(target=helper, daemon=True)
    th.start()
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    during: dict[str, object] = {}
    loop = _rt_loop()
    try:
        def tick(k: int, t: float) -> bool:
            if k == 100:
                during.update(loop=set(os.sched_getaffinity(0)), child=set(os.sched_getaffinity(child.pid)),
                              cpu=loop.cpu)
            return True

        before = _thread_state()
        rep = loop.run(tick, 200)
        after_child = set(os.sched_getaffinity(child.pid))
    finally:
        stop.set()
        th.join()
        child.kill()
        child.wait()
    cpu = max(allowed)
    assert rep.settings["cpu"][0] == APPLIED and rep.cpu == cpu and during["cpu"] == cpu
    assert during["loop"] == {cpu}
    assert rep.settings["helpers"][0] == APPLIED
    assert during["child"] == allowed - {cpu} == helper_cpus(cpu, allowed)
    assert allowed - {cpu} in helper_aff                # the thread ran on the other CPUs meanwhile
    assert after_child == allowed and _thread_state() == before   # all restored after the run


def test_helper_threads_share_the_loops_fifo_below_it_and_get_their_scheduler_back() -> None:
    """A thread of the loop's process alive during a real-time run runs SCHED_FIFO at
    helper_fifo_priority meanwhile (the loop above it), and as before after the run; with the
    loop's own SCHED_FIFO refused or not asked, helpers are left alone."""
    stop = threading.Event()
    seen: list[tuple[int, int]] = []

    def helper() -> None:  # reads its own policy and priority
        while not stop.wait(0.002):
            seen.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))

    th = threading.Thread(target=helper, daemon=True)
    th.start()
    try:
        before = (os.sched_getscheduler(th.native_id), os.sched_getparam(th.native_id).sched_priority)
        rep = _rt_loop(helper_fifo_priority=60).run(lambda k, t: True, 200)
        after = (os.sched_getscheduler(th.native_id), os.sched_getparam(th.native_id).sched_priority)
        if rep.settings["sched_fifo"][0] == APPLIED:
            assert rep.settings["helper_fifo"][0] == APPLIED, rep.settings["helper_fifo"]
            assert (os.SCHED_FIFO, 60) in seen
        else:  # no privilege here: nothing raised
            assert rep.settings["helper_fifo"][0] == SKIPPED and (os.SCHED_FIFO, 60) not in seen
        assert after == before
        rep = _rt_loop().run(lambda k, t: True, 200)  # "auto": 10 below the loop's 80
        assert ((os.SCHED_FIFO, 70) in seen) == (rep.settings["sched_fifo"][0] == APPLIED)
        for kw in ({"sched_fifo_priority": None}, {"helper_fifo_priority": "off"}):
            rep = _rt_loop(**kw).run(lambda k, t: True, 5)
            assert rep.settings["helper_fifo"][0] == SKIPPED
    finally:
        stop.set()
        th.join()


def test_cpu_off_leaves_affinity_alone() -> None:
    seen: list[frozenset[int]] = []
    before = frozenset(os.sched_getaffinity(0))
    rep = _rt_loop(cpu="off").run(lambda k, t: seen.append(frozenset(os.sched_getaffinity(0))) or True, 5)
    assert rep.settings["cpu"][0] == SKIPPED and rep.settings["helpers"][0] == SKIPPED and rep.cpu is None
    assert set(seen) == {before}


def test_helper_cpus_are_the_others() -> None:
    assert helper_cpus(3, {0, 1, 2, 3}) == {0, 1, 2}
    assert helper_cpus(0, {0}) == {0}                   # one CPU: the helpers share it
    assert helper_cpus(None, {0, 1}) == {0, 1}          # loop not pinned: anywhere


@pytest.mark.parametrize("kw", [{"cpu": "first"}, {"cpu": -1}, {"switch_interval_s": 0.0},
                                {"switch_interval_s": 1.0}, {"pin_helpers": 1},
                                {"helper_fifo_priority": 80}, {"helper_fifo_priority": 0},
                                {"helper_fifo_priority": "on"}, {"sched_fifo_priority": 1, "helper_fifo_priority": 1}])
def test_bad_realtime_settings_refused(kw: dict) -> None:
    with pytest.raises(UserError):
        LoopConfig(**kw)
