"""Shared fixtures: the default robot, an FMU bench, a loopback CAN hub and bench
configurations for the cabinet backend (in a thread on a virtual bus, or in its own process
over the hub)."""

from __future__ import annotations

import os
import sys

# Bytecode caches on for the test session, whatever PYTHONDONTWRITEBYTECODE says (some CI images
# set it): the suite starts several hundred Python processes (cabinets, hubs, MF4 writers, live
# views, sweep workers) and each would compile the package from source again (0.2 s a cabinet),
# and pytest would rewrite every test module's asserts again in each run (6 s per run on these
# machines). The caches are __pycache__ folders beside the sources (ignored by git); the
# children inherit the setting from here.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Callable, Iterator  # noqa: E402

import pytest  # noqa: E402

from controller.robot import default_robot  # noqa: E402
from hil.bench import Bench  # noqa: E402
from hil.bench_config import BenchConfig  # noqa: E402
from hil.transport.canhub import CanHub  # noqa: E402


#: tests whose outcome depends on having a core to themselves: loops on the wall clock (or
#: pinning the process to a core), and CAN runs with deadlines counted in wall-clock time
#: (heartbeats, SDO and lockstep timeouts). They are marked ``serial``: the README's test
#: command runs everything else on two pytest-xdist workers (``-n 2 -m "not serial"``), then
#: these one at a time (``-m serial``), so no other test competes with them for the two cores.
SERIAL_TESTS = frozenset({
    "test_loop_timing_of_every_tick_in_the_recording",
    "test_full_ring_in_real_time_drops_counted_and_marked_never_stalls",
    "test_lost_rows_fail_a_scenario_unless_allowed",
    "test_hil_bench_capture_in_python",
    "test_sigkill_of_a_real_time_run_keeps_all_but_the_last_second",
    "test_a_crashing_plant_process_keeps_all_but_the_last_second",
    "test_realtime_run_refused_when_bus_would_overload",
    "test_silent_drives_are_stale_feedback_in_real_time",
    "test_overrun_burst_is_skipped_not_caught_up",
    "test_realtime_counts_and_alignment",
    "test_realtime_skips_missed_slots_without_burst",
    "test_realtime_stops_on_false",
    "test_realtime_settings_active_then_restored",
    "test_realtime_exception_restores_and_attaches_report",
    "test_realtime_keyboard_interrupt_restores_and_attaches_report",
    "test_realtime_without_privileged_settings",
    "test_realtime_report_lists_every_setting_applied_refused_or_skipped",
    "test_real_time_frames_are_on_the_run_time_axis",
    "test_fmu_realtime_overrun_skips_setpoints_and_the_plant_keeps_the_loops_time",
    "test_a_scenario_wait_is_the_bench_wait_and_counts_slots_over_skipped_ones",
    "test_every_event_reaches_the_live_log_and_the_recording_exactly_once",
    "test_the_helper_runs_on_every_cpu_but_the_loops",
    "test_cpu_off_leaves_affinity_alone",
    "test_gc_state_restored_when_disabled_before",
    "test_loop_on_one_cpu_helpers_and_children_on_the_others",
    "test_missing_privilege_is_noted_not_fatal",
    "test_sched_fifo_refused_is_listed_and_the_loop_runs",
    "test_switch_interval_set_for_the_run_and_restored",
    "test_in_real_time_the_cabinet_steps_its_plant_on_the_wall_clock",
    "test_the_drives_bus_load_uses_the_bus_files_sync_period_and_runs_in_real_time",
    "test_real_time_bench_on_vcan0_runs_the_demo_to_the_end",
    # CAN runs with wall-clock deadlines, seen failing under load from the other worker (the
    # lockstep runs over the hub with their 0.5-2 s waits — the hub soak, the demo over the hub,
    # the short CAN delay — run beside the other tests since 25 Dec)
    "test_can_frames_in_the_file_equal_a_plain_listener_on_the_same_bus",
    "test_base_node_402_takes_every_drive_through_every_state",
    "test_base_node_402_moves_the_axis_in_csv_and_csp",
    "test_lost_master_heartbeat_faults_the_drive",
    "test_sigkill_keeps_all_but_the_last_second",   # a paced child with a 1 s margin
})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if getattr(item, "originalname", item.name) in SERIAL_TESTS:
            item.add_marker(pytest.mark.serial)


@pytest.fixture(scope="session")
def robot():
    return default_robot()


@pytest.fixture(scope="session")
def massspring_fmu(tmp_path_factory: pytest.TempPathFactory):
    """The mass-spring test FMU (tests/data/massspring), built once per session; tests only read it."""
    from plant_fmu.build import build_fmu

    return build_fmu(tmp_path_factory.mktemp("massspring"), src_dir=Path(__file__).parent / "data" / "massspring")


@pytest.fixture
def bench() -> Iterator[Bench]:
    """The default bench (in-process plant FMU), opened and powered on; closed afterwards."""
    b = Bench(BenchConfig())
    b.open()
    b.power_on()
    yield b
    b.close()


@pytest.fixture
def hub() -> Iterator[CanHub]:
    """A loopback socketcand hub on an ephemeral port of 127.0.0.1."""
    with CanHub("127.0.0.1", 0) as h:
        yield h


@pytest.fixture
def cabinet_config() -> Callable[..., BenchConfig]:
    """Factory: the cabinet backend, the cabinet in a thread on a virtual python-can channel of
    its own; keyword arguments are further backend options."""

    def make(**opts: Any) -> BenchConfig:
        base = {"can": {"interface": "virtual", "channel": f"test-{time.monotonic_ns()}"}, "cabinet": "thread"}
        base.update(opts)
        return replace(BenchConfig(), backend="cabinet", backend_options=base)

    return make


@pytest.fixture
def hub_config(hub: CanHub) -> Callable[..., BenchConfig]:
    """Factory: the cabinet backend, the cabinet in its own process, both joined through the
    test's ``hub`` on ``channel``; keyword arguments are further backend options."""

    def make(channel: str = "vcan0", **opts: Any) -> BenchConfig:
        can_cfg = {"interface": "socketcand", "host": "127.0.0.1", "port": hub.port, "channel": channel,
                   "tcp_tune": True}
        return replace(BenchConfig(), backend="cabinet",
                       backend_options={"can": can_cfg, "cabinet": "process", **opts})

    return make


def _process_gone(pid: int, limit_s: float = 20.0) -> bool:
    """Wait (up to ``limit_s``) until process ``pid`` has ended (reaped, or a zombie nobody
    reaped yet); True if it did."""
    end = time.monotonic() + limit_s
    while True:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(0.02)


@pytest.fixture
def process_gone() -> Callable[..., bool]:
    """``process_gone(pid, limit_s=20)``: wait until a process has ended; True if it did
    (``limit_s=0``: has it ended now)."""
    return _process_gone


def _demo_report(out: Path, name: str, bench_text: str | None) -> dict:
    import json

    from hil.cli import main

    args = ["demo", "--settle", "0.4", "--no-progress", "--out", str(out / name)]
    if bench_text is not None:
        bench = out / f"{name}.toml"
        bench.write_text(bench_text)
        args += ["--bench", str(bench)]
    assert main(args) == 0
    return json.loads((out / name / "report.json").read_text())


@pytest.fixture
def demo_report() -> Callable[[Path, str, str | None], dict]:
    """``demo_report(out, name, bench_text)``: ``robot-hil demo --settle 0.4`` into ``out/name``
    (on the bench file ``bench_text``, written beside it; None: the default bench), its
    ``report.json`` as a dict."""
    return _demo_report


@pytest.fixture(scope="session")
def fmu_demo(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The demo's report on the default bench (in-process FMU), made once per session; tests only
    read it."""
    return _demo_report(tmp_path_factory.mktemp("fmu-demo"), "fmu", None)
