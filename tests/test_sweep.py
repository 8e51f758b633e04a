"""hil.sweep: the same numbers serially, in local processes and on a Dask LocalCluster; failed
runs are reported with their parameters without losing the others."""

from __future__ import annotations

import os

import pytest

from hil.bench_config import BenchConfig
from hil.demo import DemoConfig, LineMove, run_line_move
from hil.sweep import SweepError, failed, grid_points, load_grid, run_many, succeeded

# short runs: the numbers only have to agree, not to be physically settled
_SHORT = dict(settle_s=0.3, pre_settle_s=0.3)


def _moves() -> list[LineMove]:
    d = DemoConfig()
    return [d.line_move("T", **_SHORT), d.line_move("S", **_SHORT),
            d.line_move("S", shaper="ZVD", shaper_hz=14.6, shaper_zeta=0.024, **_SHORT)]


def _tasks(moves) -> list[dict]:
    return [{"bench_config": BenchConfig(), "move": m} for m in moves]


def _numbers(outcomes) -> list[tuple]:
    """What must be bit-identical: every metric, the analysed signal, the move's length in ticks."""
    out = []
    for o in outcomes:
        assert o["ok"], o["error"]
        r = o["result"]
        out.append((r["metrics"], r["per_axis"], r["direction"], r["signal"], r["move_ticks"]))
    return out


@pytest.fixture(scope="module")
def serial_outcomes():
    return run_many(run_line_move, _tasks(_moves()), mode="serial")


# ---------------------------------------------------------------------------- pure engine
def _square(x: int) -> dict:
    if x < 0:
        raise ValueError(f"negative x={x}")
    return {"y": x * x}


def _whoami(x: int) -> dict:
    return {"pid": os.getpid(), "ppid": os.getppid()}


def _die(x: int) -> dict:
    if x == 2:
        os._exit(3)  # a worker crash (as a segfaulting plant would)
    return {"y": x}


def test_outcomes_in_task_order_with_progress():
    seen = []
    outs = run_many(_square, [{"x": i} for i in range(5)], mode="serial",
                    progress=lambda done, total, o: seen.append((done, total, o["index"])))
    assert [o["result"]["y"] for o in outs] == [0, 1, 4, 9, 16]
    assert [s[0] for s in seen] == [1, 2, 3, 4, 5] and all(s[1] == 5 for s in seen)
    assert outs[3]["params"] == {"x": 3}


@pytest.mark.slow
def test_runs_execute_in_child_processes_of_the_caller():
    """``processes``: each run in a worker the caller itself started (its parent is this
    process), at most ``workers`` of them; ``serial``: here."""
    outs = run_many(_whoami, [{"x": i} for i in range(6)], mode="processes", workers=2)
    pids = {o["result"]["pid"] for o in outs}
    assert all(o["ok"] and o["pid"] == o["result"]["pid"] for o in outs)
    assert all(o["result"]["ppid"] == os.getpid() for o in outs)
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    outs = run_many(_whoami, [{"x": 0}], mode="serial")
    assert outs[0]["pid"] == outs[0]["result"]["pid"] == os.getpid()


@pytest.mark.slow
def test_exception_in_a_run_is_reported_with_params_in_processes():
    outs = run_many(_square, [{"x": 2}, {"x": -1}, {"x": 3}], mode="processes", workers=2)
    assert [o["ok"] for o in outs] == [True, False, True]
    assert outs[1]["params"] == {"x": -1}
    assert "ValueError: negative x=-1" in outs[1]["error"]
    assert outs[2]["result"] == {"y": 9}


@pytest.mark.slow
def test_a_dying_worker_loses_only_its_own_run():
    outs = run_many(_die, [{"x": i} for i in range(4)], mode="processes", workers=2)
    assert [o["ok"] for o in outs] == [True, True, False, True]
    assert "worker process died" in outs[2]["error"] and outs[2]["params"] == {"x": 2}
    assert [o["result"]["y"] for o in succeeded(outs)] == [0, 1, 3]


def test_bad_mode_and_grids():
    with pytest.raises(SweepError):
        run_many(_square, [{"x": 1}], mode="threads")
    pts = grid_points({"a": [1, 2], "b": ["x", "y", "z"]}, {"c": 0})
    assert len(pts) == 6 and pts[0] == {"c": 0, "a": 1, "b": "x"} and pts[-1] == {"c": 0, "a": 2, "b": "z"}
    with pytest.raises(SweepError):
        grid_points({"a": []})


def test_load_grid(tmp_path):
    p = tmp_path / "g.toml"
    p.write_text('[fixed]\nprofile = "S"\n[grid]\njerk_time_s = [0.02, 0.034]\npayload_kg = [0.0, 2.0]\n')
    axes, fixed = load_grid(p)
    assert axes == {"jerk_time_s": [0.02, 0.034], "payload_kg": [0.0, 2.0]} and fixed == {"profile": "S"}
    p.write_text("[grid]\nplant.noise_std_mps2 = [0.0, 0.01]\n")
    assert load_grid(p) == ({"plant.noise_std_mps2": [0.0, 0.01]}, {})
    p.write_text("[grid]\njerk_time_s = 0.02\n")
    with pytest.raises(SweepError, match="grid.jerk_time_s"):
        load_grid(p)


# ---------------------------------------------------------------------------- real runs
@pytest.mark.slow
def test_serial_equals_local_processes(serial_outcomes):
    procs = run_many(run_line_move, _tasks(_moves()), mode="processes", workers=2)
    assert all(o["pid"] == os.getpid() for o in serial_outcomes)
    pids = {o["pid"] for o in procs}  # run in the pool's (at most two) workers, not here
    assert None not in pids and os.getpid() not in pids and len(pids) <= 2
    assert _numbers(procs) == _numbers(serial_outcomes)


@pytest.mark.slow
def test_serial_equals_dask_local_cluster(serial_outcomes):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, processes=True) as cluster:
        # by scheduler address, as `robot-hil study --dask tcp://...` does
        outs = run_many(run_line_move, _tasks(_moves()), dask=cluster.scheduler_address)
        with distributed.Client(cluster) as client:
            worker_pids = set(client.run(os.getpid).values())
        assert len(worker_pids) == 2 and os.getpid() not in worker_pids
        assert {o["pid"] for o in outs} <= worker_pids  # every run on one of the cluster's workers
        assert _numbers(outs) == _numbers(serial_outcomes)
        # a failing run on the cluster is reported, the others kept
        bad = DemoConfig().line_move("T", goal_xyz_m=(2.0, 0.0, 0.45), **_SHORT)
        outs = run_many(run_line_move, _tasks([_moves()[0], bad]), dask=cluster.scheduler_address)
        assert [o["ok"] for o in outs] == [True, False]
        assert outs[1]["params"]["move"]["goal_xyz_m"] == [2.0, 0.0, 0.45]


@pytest.mark.slow
def test_unreachable_move_fails_with_its_parameters_others_succeed(serial_outcomes):
    d = DemoConfig()
    unreachable = d.line_move("T", goal_xyz_m=(2.0, 0.0, 0.45), **_SHORT)
    bad_limit = d.line_move("S", v_max=-1.0, **_SHORT)
    tasks = _tasks([_moves()[0], unreachable, bad_limit])
    outs = run_many(run_line_move, tasks, mode="processes", workers=2,
                    describe=lambda t: {"goal_xyz_m": list(t["move"].goal_xyz_m), "v_max": t["move"].v_max})
    assert [o["ok"] for o in outs] == [True, False, False]
    assert outs[1]["params"] == {"goal_xyz_m": [2.0, 0.0, 0.45], "v_max": 0.8}
    assert "outside the workspace" in outs[1]["error"]
    assert outs[2]["params"]["v_max"] == -1.0 and "v_max" in outs[2]["error"]
    assert len(failed(outs)) == 2
    assert outs[0]["result"]["metrics"] == serial_outcomes[0]["result"]["metrics"]
