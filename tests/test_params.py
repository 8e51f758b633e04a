"""Tunable parameters: validation and refusal, the tick-boundary write and its event, the
JSON-lines server and ``robot-hil param`` against a running bench, the ``set_param`` scenario step."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from hil.recorder import load_recording

from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.steps import Enable, MoveJoint, Wait
from hil.cli import main
from hil.param_server import ParamClient, ParamClientError, ParamServer
from hil.params import PARAM_NAMES, ParamError

KP1 = "position_loop.kp_1_s.j1"
FE1 = "position_loop.following_error_limit_rad.j1"
Q_GOAL = np.radians([30, -10, 10, 0, 0, 20])


def _goal(bench):
    return bench.robot.home + Q_GOAL


class MoveAndPoke(MoveJoint):
    """A joint move that tries some writes half-way (while the robot moves)."""

    def __init__(self, writes, **kw):
        super().__init__(**kw)
        self.writes, self.errors, self._polls = writes, [], 0

    def poll(self, bench):
        self._polls += 1
        if self._polls == 150:
            for name, value in self.writes:
                try:
                    bench.params.request(name, value)
                except ParamError as exc:
                    self.errors.append(str(exc))
        return super().poll(bench)


def _run(writes):
    with Bench(BenchConfig()) as bench:
        bench.power_on()
        step = MoveAndPoke(writes, q_goal=_goal(bench))
        res = bench.run([Enable(), step, Wait(0.1)])
        return bench, res, step


def test_registry_names_units_ranges(bench):
    reg = bench.params
    assert reg.names() == sorted(PARAM_NAMES)
    d = {p["name"]: p for p in reg.describe()}
    assert d[KP1]["unit"] == "1/s" and d[KP1]["value"] == bench.controller.loop.config.kp_1_s[0]
    assert d[FE1]["during_motion"] is False and d[KP1]["during_motion"] is True


def test_refused_writes_move_nothing_and_the_run_goes_on():
    ref, ref_res, _ = _run([])
    bad = [(KP1, 5000.0), (KP1, -1.0), (KP1, "fast"), (KP1, True), (KP1, [1.0]), (FE1, 0.01),
           ("position_loop.kp_1_s.j9", 10.0)]
    bench, res, step = _run(bad)
    assert ref_res.ok and res.ok, (ref_res.message, res.message)
    assert len(step.errors) == len(bad)
    e = step.errors
    assert "outside [0.1, 1000] 1/s" in e[0] and "outside" in e[1]
    assert "must be a number" in e[2] and "must be a number" in e[3] and "must be a number" in e[4]
    assert "may not change during motion" in e[5]
    assert "unknown parameter" in e[6] and "did you mean" in e[6]
    assert bench.params.changes == [] and bench.params.pending == 0
    assert not [ev for ev in bench.recorder.events if ev.label.startswith("param")]
    # nothing moved differently: the run is bit-identical to the one without the writes
    assert bench.recorder.ticks == ref.recorder.ticks
    for name in ("joint1.q_rad", "joint1.da_code", "joint3.q_set_rad", "tool.accel_z_m_s2"):
        np.testing.assert_array_equal(bench.recorder.column(name), ref.recorder.column(name))


def test_write_applied_at_the_tick_boundary_with_an_event():
    bench, res, step = _run([(KP1, 80.0)])
    assert res.ok, res.message
    [(tick, name, old, new)] = bench.params.changes
    assert (name, old, new) == (KP1, 40.0, 80.0)
    # requested during the poll of the tick before: applied at the start of the next tick
    [first] = [f for label, f, _ in bench.step_ticks if label == "move_joint"]
    assert tick == first + 150
    [ev] = [ev for ev in bench.recorder.events if ev.label.startswith("param")]
    assert ev.label == f"param {KP1} 40 → 80" and ev.tick == tick and ev.row == tick
    assert bench.controller.loop.config.kp_1_s == (80.0,) + (40.0,) * 5
    # standstill-only parameter at standstill: accepted
    bench.params.request(FE1, 0.02)
    bench.params.apply_pending(bench.tick, bench.events.put)
    assert bench.controller.loop.config.following_error_limit_rad[0] == 0.02


def test_param_server_and_cli_against_a_running_bench(capsys):
    with Bench(BenchConfig()) as bench:
        bench.power_on()
        server = ParamServer(bench.params).start()
        try:
            port = str(server.port)
            out: dict = {}

            def remote():  # another "process": the CLI and the client over TCP, during the run
                out["list"] = main(["param", "--port", port, "list"])
                out["set"] = main(["param", "--port", port, "set", KP1, "55"])
                out["bad"] = main(["param", "--port", port, "set", KP1, "1e6"])
                with ParamClient(server.port) as c:
                    out["get"] = c.get(KP1)
                    with pytest.raises(ParamError, match="unknown parameter"):
                        c.get("nope")

            done = threading.Event()

            th = threading.Thread(target=lambda: (remote(), done.set()))

            class RunUntil(Wait):  # the remote side starts once the run is under way (tick > 0)
                def poll(self, b):
                    if th.ident is None:
                        th.start()
                    return done.is_set() and not b.params.pending

            res = bench.run([Enable(), RunUntil(seconds=30)])
            th.join()
        finally:
            server.stop()
    assert res.ok, res.message
    text = capsys.readouterr()
    assert (out["list"], out["set"], out["bad"]) == (0, 0, 2)
    assert out["get"] in (40.0, 55.0)  # queued or already applied
    assert KP1 in text.out and "standstill only" in text.out
    assert "1e+06 1/s is outside" in text.err
    [(tick, name, old, new)] = bench.params.changes
    assert (name, old, new) == (KP1, 40.0, 55.0) and 0 < tick < bench.tick


def test_cli_without_a_bench_says_so(tmp_path, capsys):
    assert main(["param", "--live-file", str(tmp_path / "none.json"), "list"]) == 2
    assert "no running bench" in capsys.readouterr().err
    with pytest.raises(ParamClientError):
        ParamClient(1)


def test_set_param_scenario_step_is_a_gain_sweep(tmp_path):
    from hil.scenario import ScenarioError, ScenarioRunner, scenario_from_dict

    steps = [{"do": "enable"}]
    for kp in (20.0, 60.0):
        steps += [{"do": "set_param", "name": KP1, "value": kp},
                  {"do": "move_joint", "by_deg": [10, 0, 0, 0, 0, 0], "label": f"kp{kp:g}"}]
    sc = scenario_from_dict({"steps": steps}, "sweep.scenario.toml")
    runner = ScenarioRunner(sc, out_dir=tmp_path, log=None)
    res = runner.run()
    assert res.ok, [s.failure_text() for s in res.steps if not s.ok]
    ch = runner.bench.params.changes
    assert [(n, o, v) for _, n, o, v in ch] == [(KP1, 40.0, 20.0), (KP1, 20.0, 60.0)]
    labels = [e.label for e in load_recording(tmp_path / "recording.mf4").events]
    assert f"param {KP1} 40 → 20" in labels and f"param {KP1} 20 → 60" in labels
    moves = {s.label: s for s in res.steps if s.action == "move_joint"}
    assert ch[1][0] <= moves["kp60"].first_tick + 1
    with pytest.raises(ScenarioError, match="unknown parameter"):
        scenario_from_dict({"steps": [{"do": "set_param", "name": "kp", "value": 1.0}]}, "x")
    with pytest.raises(ScenarioError, match="value"):
        scenario_from_dict({"steps": [{"do": "set_param", "name": KP1}]}, "x")
