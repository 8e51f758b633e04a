"""Issue 14 (motion, config, files): every user number bounded, named errors, no silent
switch-off of a safety check, no unbounded plan or allocation, the feedback re-latch, the
plant error as an expected fault. Each test names the class of defect it would have caught."""

from __future__ import annotations

import math
import tracemalloc
from dataclasses import fields, replace

import numpy as np
import pytest

from controller.checks import integer, number, numbers
from controller.errors import UserError
from controller.kinematics import fk
from controller.motion import CartesianJog, CartesianLimits, MotionError, linear_move
from controller.position_loop import PositionLoopConfig
from controller.servo_enable import ServoEnableConfig
from controller.shaping import ShaperError, make_shaper
from hil.recorder import load_recording
from hil.bench import Bench
from hil.bench_config import BenchConfig, BenchFileError, bench_from_dict, load_bench
from hil.steps import Enable, MoveLinear, Wait
from hil.cli import main
from hil.loop import LoopConfig, LoopConfigError
from hil.scenario import ScenarioError, load_scenario, run_file, safe_name, scenario_from_dict


def _one_line(exc: BaseException) -> str:
    msg = str(exc)
    assert "\n" not in msg and msg, msg
    return msg


# ------------------------------------------------------------------ the check helpers
def test_checks_accept_the_range_and_refuse_type_nan_inf_and_out_of_range():
    assert number(0.5, "x", 0, 1, "s") == 0.5 and number(1, "x", 0, 1) == 1.0
    assert integer(3, "n", 1, 5) == 3
    assert numbers([1, 2.5], "v", 2, 0, 3) == (1.0, 2.5)
    for bad in (math.nan, math.inf, -math.inf, True, "1", None, 2, -0.1, 10**400):
        with pytest.raises(UserError, match=r"x must be a finite number in \[0, 1\] s"):
            number(bad, "x", 0, 1, "s")
    with pytest.raises(UserError, match=r"\(0, 1\]"):
        number(0.0, "x", 0, 1, lo_open=True)
    for bad in (0, 6, 2.0, True, 2**63 - 1):
        with pytest.raises(UserError, match=r"n must be an integer in \[1, 5\]"):
            integer(bad, "n", 1, 5)
    with pytest.raises(UserError, match=r"v\[1\]"):
        numbers([1, math.nan], "v", 2, 0, 3)


# ------------------------------------------------------------------ jog (negative duration, 1e9 m/s)
def _scenario(steps, **bench):
    return {"bench": bench, "steps": [{"do": "enable"}, *steps]}


@pytest.mark.parametrize("step, key", [
    ({"do": "jog", "axis": "z", "speed": 0.01, "seconds": -1.0}, "steps[1].seconds"),
    ({"do": "jog", "axis": "z", "speed": 0.01, "seconds": 0.0}, "steps[1].seconds"),
    ({"do": "jog", "axis": "z", "speed": 1e9, "seconds": 0.1}, "steps[1].speed"),
    ({"do": "jog", "axis": "rz", "speed": -10.0, "seconds": 0.1}, "steps[1].speed"),
    ({"do": "jog", "axis": "z", "speed": 0.0, "seconds": 0.1}, "steps[1].speed"),
    ({"do": "wait", "seconds": -2.0}, "steps[1].seconds"),
    ({"do": "move_joint", "by_deg": [1, 0, 0, 0, 0, 0], "timeout_s": 0.0}, "steps[1].timeout_s"),
    ({"do": "move_joint", "by_deg": [1, 0, 0, 0, 0, 0], "settle_s": -1.0}, "steps[1].settle_s"),
    ({"do": "move_joint", "by_deg": [1e300, 0, 0, 0, 0, 0]}, "steps[1].by_deg"),
    ({"do": "move_joint", "by_deg": [1, 0, 0, 0, 0, 0], "speed_scale": 1e9}, "steps[1].speed_scale"),
    ({"do": "move_linear", "by_xyz_m": [0, 0, 0.01], "a_max": 1e9}, "steps[1].a_max"),
    ({"do": "move_linear", "by_xyz_m": [0, 0, 0.01], "shaper": "ZV", "shaper_hz": 1e-9}, "steps[1].shaper_hz"),
    ({"do": "inject", "fault": "encoder_glitch", "params": {"axis": 1, "counts": 2**40}}, "steps[1].params"),
    ({"do": "inject", "fault": "overrun_burst", "params": {"ticks": 10**6}}, "steps[1].params"),
    ({"do": "inject", "fault": "encoder_glitch", "params": {"axis": 1},
      "expect": {"fault_within_ticks": -1}}, "steps[1].expect.fault_within_ticks"),
])
def test_scenario_step_numbers_are_bounded(step, key):
    """Class: a jog with a negative duration jogged until the timeout and passed; a jog speed of
    1e9 m/s was clamped without a word; other step numbers had no range."""
    with pytest.raises(ScenarioError) as ei:
        scenario_from_dict(_scenario([step]), "sc.toml")
    msg = _one_line(ei.value)
    assert msg.startswith("sc.toml: key '") and key in msg, msg


def test_jog_above_its_limit_is_refused_by_the_controller(robot):
    """Class: 1e9 m/s clamped silently (the controller refuses it, not only the file check)."""
    with pytest.raises(MotionError, match="above the jog limit 2 m/s"):
        CartesianJog(robot, robot.home, 1e-3, "x", 1e9)
    with pytest.raises(MotionError, match="rad/s"):
        CartesianJog(robot, robot.home, 1e-3, "rx", -4.0)
    CartesianJog(robot, robot.home, 1e-3, "x", 2.0)  # the limit itself is allowed


def test_jog_travels_speed_times_seconds(bench):
    """Class: motion beyond the command: the jog's end is its own (the travel is speed x time,
    up to the jerk-limited ramps), not the scenario timeout."""
    from hil.scenario import ScenarioRunner, Scenario

    runner = ScenarioRunner(Scenario("jog", "<t>", bench.config, [], {}), log=None)
    z0 = fk(bench.robot, bench.controller.q_set)[2, 3]
    res = runner.execute(bench, [{"do": "enable"}, {"do": "jog", "axis": "z", "speed": 0.02, "seconds": 0.2}])
    assert all(r.ok for r in res), [r.failure_text() for r in res]
    dz = fk(bench.robot, bench.controller.q_set)[2, 3] - z0
    assert 0.0 < dz <= 0.02 * 0.2 + 1e-3, dz  # at most speed x time (+ the stop's ramp)


# ------------------------------------------------------------------ safety checks switched off by a value
@pytest.mark.parametrize("table, key", [
    ({"position_loop": {"following_error_limit_rad": [math.inf] * 6}}, "following_error_limit_rad[0]"),
    ({"position_loop": {"following_error_limit_rad": [0.05] * 5 + [math.nan]}}, "following_error_limit_rad"),
    ({"position_loop": {"kp_1_s": [1e12] * 6}}, "kp_1_s[0]"),
    ({"servo_enable": {"enable_timeout_ticks": 2**63 - 1}}, "enable_timeout_ticks"),
    ({"servo_enable": {"quick_stop_ticks": 0}}, "quick_stop_ticks"),
])
def test_a_value_cannot_switch_a_safety_check_off(table, key):
    """Class: an infinite following-error limit, an enable timeout of 2^63 - 1 ticks (and the
    like) were accepted silently and switched the check off."""
    with pytest.raises(BenchFileError) as ei:
        bench_from_dict({"controller": table}, "b.toml")
    msg = _one_line(ei.value)
    assert msg.startswith("b.toml: key 'controller.") and key in msg, msg
    with pytest.raises(UserError):
        PositionLoopConfig(following_error_limit_rad=(math.inf,) * 6)
    with pytest.raises(UserError):
        ServoEnableConfig(enable_timeout_ticks=2**63 - 1)


# ------------------------------------------------------------------ the feedback re-latch
def test_encoder_fault_reset_relatches_from_the_absolute_encoder(bench):
    """Class: after an encoder glitch was detected and reset, the next enable ran on the
    corrupted incremental reading (the setpoint took it over)."""
    assert bench.run([Enable(), Wait(0.02)]).ok
    bench.inject("encoder_glitch", axis=2, counts=20000)
    res = bench.run([Wait(0.1)])
    assert not res.ok and "encoder of axis 2" in res.message
    q_plant = np.array([bench.backend.plant.outputs()[i] for i in range(6)]) / np.asarray(bench.robot.reducer_ratio)
    assert abs(bench.controller.q[1] - q_plant[1]) > 1e-3  # the incremental reading is off
    # the controller alone refuses to enable until the joints are re-latched
    bench.controller.reset_fault()
    assert bench.controller.needs_absolute
    with pytest.raises(Exception, match="re-latched"):
        bench.controller.enable()
    # the bench's reset re-latches from the absolute read: the joints are the plant's again
    bench.reset_fault()
    assert not bench.controller.needs_absolute
    single = 2 * math.pi / (1 << bench.robot.abs_single_turn_bits) / np.asarray(bench.robot.reducer_ratio)
    np.testing.assert_allclose(bench.controller.q, q_plant, atol=float(single.max()) + 1e-9)
    np.testing.assert_array_equal(bench.controller.q_set, bench.controller.q)
    assert bench.run([Wait(0.05), Enable(), Wait(0.05)]).ok  # and stays plausible: no new jump


# ------------------------------------------------------------------ unbounded plans and allocations
def test_period_bounds():
    """Class: period_s = 1e-9 allocated and computed without bound."""
    for bad in (1e-9, 0.0, math.nan, 1.0):
        with pytest.raises(BenchFileError, match=r"b.toml: key 'period_s' must be a finite number in \[2e-05, 0.1\] s"):
            bench_from_dict({"period_s": bad}, "b.toml")
        with pytest.raises(LoopConfigError, match="period_s"):
            LoopConfig(period_s=bad)
    with pytest.raises(BenchFileError, match="period_s"):
        Bench(replace(BenchConfig(), period_s=1e-9))


def test_shaper_frequency_bounds():
    """Class: a shaper frequency of 1e-9 Hz (a delay line of years)."""
    with pytest.raises(ShaperError, match=r"\[0.1, 1000\] Hz"):
        make_shaper("ZVD", 1e-9)
    with pytest.raises(ShaperError, match="more than the 60 s limit"):
        make_shaper("ZVDD", 0.1, 0.999)


def test_record_capacity_is_refused_with_a_hint():
    """``record_capacity_s`` bounded nothing (the recording streams to disk): a bench file that
    still names it is refused in one line that says why and what to do."""
    for value in (120.0, math.inf):
        with pytest.raises(BenchFileError) as ei:
            bench_from_dict({"record_capacity_s": value}, "b.toml")
        msg = _one_line(ei.value)
        assert msg.startswith("b.toml: key 'record_capacity_s': unknown key") and "delete the key" in msg, msg
    assert "record_capacity_s" not in {f.name for f in fields(BenchConfig)}
    # the recording streams to disk: an hour at a fine period allocates nothing for it
    tracemalloc.start()
    try:
        with Bench(replace(BenchConfig(), period_s=1e-4)):
            pass
        assert tracemalloc.get_traced_memory()[1] < 50e6  # a buffer for the hour would be 1.8 GB
    finally:
        tracemalloc.stop()


def test_a_move_planned_for_hours_is_refused_before_planning(robot):
    """Class: a line with a_max = 1e-9 was planned tick by tick for hours (1.3 GB) before the
    loop started; now the plan's length is checked first, the limit named."""
    start = fk(robot, robot.home)
    goal = start.copy()
    goal[:3, 3] += (0.0, 0.05, 0.0)
    tracemalloc.start()
    try:
        with pytest.raises(MotionError, match=r"more than the 300 s / 1000000 ticks"):
            linear_move(robot, robot.home, goal, 1e-3, "S", CartesianLimits(a_max=1e-9, j_max=1e-9))
        assert tracemalloc.get_traced_memory()[1] < 20e6
    finally:
        tracemalloc.stop()


def test_a_move_planned_for_hours_fails_its_step_with_the_reason(bench):
    goal = fk(bench.robot, bench.robot.home)
    goal[:3, 3] += (0.0, 0.05, 0.0)
    res = bench.run([Enable(), MoveLinear(goal, "T", CartesianLimits(a_max=1e-9))])
    assert not res.ok and "refused" in res.message and "300 s" in res.message, res.message


# ------------------------------------------------------------------ a wait longer than 59 s
def test_a_wait_longer_than_the_default_timeout_passes(tmp_path):
    """Class: a wait longer than about 59 s always failed (its deadline was taken before the
    wait set its own timeout). 61 s at 10 ms per tick."""
    cfg = bench_from_dict({"period_s": 0.01}, "b.toml")
    with Bench(cfg) as b:
        b.power_on()
        res = b.run([Wait(61.0)])
        assert res.ok, res.message
        assert b.slot == 6100
    sc = tmp_path / "w.scenario.toml"
    sc.write_text("[bench]\nperiod_s = 0.01\n[[steps]]\ndo = 'wait'\nseconds = 61.0\n")
    res = run_file(sc, log=None)
    assert res.ok, [s.failure_text() for s in res.steps]


# ------------------------------------------------------------------ malformed files: one line, never a traceback
@pytest.mark.parametrize("text, fragment", [
    ("a = " + "[" * 3000 + "]" * 3000 + "\n", "nested too deeply"),
    ("a = " + "[" * 20 + "]" * 20 + "\n", "nested more than 16 levels deep"),
    ("a = " + "{b = " * 30 + "1" + "}" * 30 + "\n", "nested"),
    ("[" + ".".join(["t"] * 40) + "]\n", "nested"),
    ("record_capacity_s = inf\n", "record_capacity_s"),
    ("record_capacity_s = nan\n", "record_capacity_s"),
    ("period_s = 1e-9\n", "period_s"),
    ("[controller.servo_enable]\nenable_timeout_ticks = 9223372036854775807\n", "enable_timeout_ticks"),
    ("[controller.position_loop]\nfollowing_error_limit_rad = [inf, inf, inf, inf, inf, inf]\n",
     "following_error_limit_rad"),
    ("[backend]\nname = 'fmu'\nq0_deg = [nan, 0, 0, 0, 0, 0]\n", "backend.q0_deg"),
    ("[backend]\nname = 'fmu'\ncounter_offset = -1\n", "backend.counter_offset"),
    ("[loop]\nspin_s = 1e300\n", "loop.spin_s"),
])
def test_malformed_bench_files_end_in_one_named_line(tmp_path, capsys, text, fragment):
    """Class: malformed files ended in a Python traceback (deep nesting, non-finite capacities,
    ...) or named no file."""
    path = tmp_path / "bench.toml"
    path.write_text(text)
    with pytest.raises(UserError) as ei:
        load_bench(path)
    msg = _one_line(ei.value)
    assert str(path) in msg and fragment in msg, msg
    rc = main(["demo", "--bench", str(path), "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and str(path) in err and len(err.strip().splitlines()) == 1, err


def test_a_binary_port_map_is_named(tmp_path):
    from plant_fmu.plant import PortMapError, load_port_map

    bad = tmp_path / "ports.toml"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    with pytest.raises(PortMapError) as ei:
        load_port_map(bad)
    assert str(bad) in _one_line(ei.value)


def test_a_plant_that_cannot_be_read_is_not_reported_as_cannot_write(tmp_path, capsys):
    """Class: an I/O error of the plant was reported as "cannot write"."""
    fmu = tmp_path / "plant.fmu"
    fmu.write_bytes(b"not a zip file")
    bench = tmp_path / "bench.toml"
    bench.write_text(f"[backend]\nname = 'fmu'\nfmu = '{fmu}'\n")
    rc = main(["demo", "--bench", str(bench), "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc != 0 and "cannot write" not in err and str(fmu) in err and "Traceback" not in err, err


# ------------------------------------------------------------------ scenario names
@pytest.mark.parametrize("raw, safe", [("../../evil", "_.._evil"), ("..", "scenario"), ("a/b\\c", "a_b_c"),
                                       (".hidden", "hidden"), ("ok-name_1.2", "ok-name_1.2")])
def test_scenario_names_are_one_path_component(raw, safe):
    assert safe_name(raw) == safe
    assert "/" not in safe_name(raw) and not safe_name(raw).startswith(".")


def test_a_scenario_name_cannot_write_outside_out(tmp_path):
    """Class: a scenario name with ../ wrote outside --out."""
    sc = tmp_path / "s" / "x.scenario.toml"
    sc.parent.mkdir()
    sc.write_text("[scenario]\nname = '../../escaped'\n[[steps]]\ndo = 'wait'\nseconds = 0.01\n")
    out = tmp_path / "deep" / "out"
    assert load_scenario(sc).name == "_.._escaped"
    assert main(["run", str(sc), "--out", str(out)]) == 0
    written = [p for p in tmp_path.rglob("*") if p.is_file() and p != sc]
    assert written and all(out in p.parents for p in written), written


# ------------------------------------------------------------------ the FMU backend's plant error
def test_plant_error_is_an_expected_fault_with_a_safe_stop(tmp_path):
    """Class: the FMU backend's plant_error could not be written as an expected fault (the step
    failed with "backend failed") and no safe-stop rows were recorded."""
    sc = tmp_path / "p.scenario.toml"
    sc.write_text("[[steps]]\ndo = 'enable'\n[[steps]]\ndo = 'inject'\nfault = 'plant_error'\n"
                  "expect = { fault_within_ticks = 3, fault_contains = 'plant FMU error' }\n")
    res = run_file(sc, out_dir=tmp_path / "out", log=None)
    assert res.ok, [s.failure_text() for s in res.steps]
    inject = res.steps[1]
    enable1 = load_recording(tmp_path / "out" / "recording.mf4").column("joint1.enable")
    assert len(enable1) > inject.first_tick + 300  # the safe stop's rows
    assert enable1[inject.first_tick] == 1 and enable1[-1] == 0


# ------------------------------------------------------------------ an autonomous FMU
def test_an_empty_inputs_table_means_no_inputs(tmp_path, massspring_fmu):
    """Class: FmuPlant refused an FMU with no inputs unless inputs=[] was passed: an empty
    [inputs] table means none. Truth: the free mass-spring, x0 cos(w t)."""
    from plant_fmu.plant import FmuPlant, PlantError

    fmu = massspring_fmu
    ports = tmp_path / "ports.toml"
    ports.write_text("[inputs]\n[outputs]\nposition = 'x'\n")
    k, m, x0 = 400.0, 2.0, 0.05
    with FmuPlant(fmu, ports, step_s=1e-3, start_values={"k": k, "m": m, "x0": x0}) as p:
        assert p.input_names == ()
        y = []
        for _ in range(200):
            p.set_inputs(np.zeros(0))
            p.step()
            y.append(p.outputs()[0])
    t = np.arange(1, 201) * 1e-3
    np.testing.assert_allclose(y, x0 * np.cos(math.sqrt(k / m) * t), atol=1e-9)
    ports.write_text("[outputs]\nposition = 'x'\n")  # no [inputs] table: still asked for
    with pytest.raises(PlantError, match=r"no inputs given"):
        FmuPlant(fmu, ports, step_s=1e-3)
