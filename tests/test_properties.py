"""Property-based tests (hypothesis): generated bench, scenario, robot and port-map files give
either a clear one-line error naming the file and the key, or a valid configuration that opens
and runs a few ticks; never a traceback, a hang, unbounded memory or motion beyond the command.

The runs are kept short (validate + open + a few ticks) and the example counts modest."""

from __future__ import annotations

import math
import os
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from controller.errors import RunError, UserError
from controller.kinematics import fk
from controller.robot import Robot, RobotFileError, default_robot_path
from hil.bench import Bench
from hil.bench_config import load_bench, override
from hil.steps import Wait
from hil.scenario import ACTIONS, ScenarioError, ScenarioRunner, Scenario, load_scenario

#: examples per property (PROPERTY_EXAMPLES=500 for a deeper search; the suite keeps it short)
EXAMPLES = int(os.environ.get("PROPERTY_EXAMPLES", "30"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


# ------------------------------------------------------------------ a small TOML writer (the files under test)
def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, str):
        return '"' + "".join(c if c.isprintable() and c not in '"\\' else f"\\u{ord(c):04x}" if ord(c) < 0x10000
                             else f"\\U{ord(c):08x}" for c in v) + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f'"{k}" = {_value(x)}' for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(data: dict[str, Any]) -> str:
    """Top-level scalars, then tables (nested as dotted headers), then arrays of tables."""
    lines: list[str] = []

    def table(prefix: str, d: dict[str, Any]) -> None:
        subs = {k: v for k, v in d.items() if isinstance(v, dict)}
        arrays = {k: v for k, v in d.items() if isinstance(v, list) and v and all(isinstance(x, dict) for x in v)}
        for k, v in d.items():
            if k not in subs and k not in arrays:
                lines.append(f'"{k}" = {_value(v)}')
        for k, v in subs.items():
            name = f'{prefix}"{k}"'
            lines.append(f"[{name}]")
            table(name + ".", v)
        for k, v in arrays.items():
            for item in v:
                lines.append(f'[[{prefix}"{k}"]]')
                table(f'{prefix}"{k}".', item)

    table("", data)
    return "\n".join(lines) + "\n"


def test_the_toml_writer_round_trips():
    d = {"a": 1, "q": "x\x1f\"\\y", "b": [1.5, -2.0], "t": {"x": "s", "u": {"n": True}}, "steps": [{"do": "x"}, {"do": "y", "e": {"k": 1}}]}
    assert tomllib.loads(to_toml(d)) == d


def _check_error(exc: BaseException, path: Path) -> str:
    """A project error of one line naming the file (and a key, where the message has one)."""
    assert isinstance(exc, UserError), f"{type(exc).__name__}: {exc}"
    msg = str(exc)
    assert msg and "\n" not in msg, msg
    assert str(path) in msg, msg
    return msg


# ------------------------------------------------------------------ strategies
WILD_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -1.0, 1e-9, 1e9, 1e300]))
ANY_SCALAR = st.one_of(WILD_FLOAT, st.integers(min_value=-(2**70), max_value=2**70), st.booleans(),
                       st.text(max_size=5))


def near(value: float, scale: float = 10.0) -> st.SearchStrategy:
    """Mostly plausible numbers around ``value``, sometimes anything."""
    return st.one_of(st.floats(min_value=value / scale, max_value=value * scale), ANY_SCALAR)


def six(elem: st.SearchStrategy) -> st.SearchStrategy:
    return st.one_of(st.lists(elem, min_size=6, max_size=6), st.lists(elem, min_size=0, max_size=8), ANY_SCALAR)


BENCH = st.fixed_dictionaries({}, optional={
    "period_s": near(1e-3),
    "realtime": st.just(False),
    "controller": st.fixed_dictionaries({}, optional={
        "position_loop": st.fixed_dictionaries({}, optional={
            "kp_1_s": six(near(40.0)), "velocity_feedforward": near(0.5, 3.0),
            "following_error_limit_rad": six(near(0.05))}),
        "servo_enable": st.fixed_dictionaries({}, optional={
            "enable_timeout_ticks": st.one_of(st.integers(-5, 10**5), ANY_SCALAR),
            "quick_stop_ticks": st.one_of(st.integers(-5, 10**5), ANY_SCALAR),
            "reset_ticks": st.one_of(st.integers(-5, 1000), ANY_SCALAR)}),
    }),
    "loop": st.fixed_dictionaries({}, optional={"spin_s": near(1e-4), "sched_fifo_priority": st.integers(-5, 200),
                                                "lock_memory": st.booleans()}),
    "backend": st.fixed_dictionaries({"name": st.just("fmu")}, optional={
        "q0_deg": six(st.floats(-30, 30)), "counter_offset": st.one_of(st.integers(-10, 2**33), ANY_SCALAR),
        "parameters": st.fixed_dictionaries({}, optional={"payload_kg": near(1.0), "noise_std_mps2": near(0.01)})}),
    "perid_s": st.just(1e-3),  # a misspelt key, sometimes
})


# ------------------------------------------------------------------ bench files
@SETTINGS
@given(data=BENCH)
@example(data={})
@example(data={"period_s": 2e-3, "controller": {"position_loop": {"following_error_limit_rad": [0.5] * 6}}})
def test_generated_bench_files(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("bench") / "bench.toml"
    path.write_text(to_toml(data))
    try:
        cfg = load_bench(path)
    except Exception as exc:  # noqa: BLE001 - the property: only a named one-line UserError
        _check_error(exc, path)
        assert "key '" in str(exc) or "TOML" in str(exc), str(exc)
        return
    # valid: it opens and runs a few ticks, and the robot does not move (nothing was commanded)
    cfg = override(cfg, realtime=False)
    try:
        bench = Bench(cfg)
    except UserError as exc:  # a combination only the whole bench can judge (e.g. capacity x period)
        _check_error(exc, path)
        return
    try:
        bench.open()
    except RunError as exc:  # the plant refused the combination (e.g. a period not a multiple of its step)
        msg = str(exc)
        assert "\n" not in msg and msg.startswith(f"{path}: "), msg
        return
    try:
        q0 = bench.power_on()
        res = bench.run([Wait(3 * cfg.period_s)])
        assert res.ok, res.message
        assert bench.tick <= 5
        assert np.abs(bench.controller.q - q0).max() < 1e-3
    finally:
        bench.close()


# ------------------------------------------------------------------ scenario files
STEP_VALUES: dict[str, st.SearchStrategy] = {
    "axis": st.sampled_from(["x", "y", "z", "rx", "rz", "q7"]), "frame": st.sampled_from(["base", "tool", "moon"]),
    "speed": near(0.05), "seconds": near(0.05), "profile": st.sampled_from(["T", "S", "X"]),
    "speed_scale": near(0.5, 3.0), "to_deg": six(st.floats(-200, 200)), "by_deg": six(st.floats(-5, 5)),
    "to_xyz_m": st.lists(st.floats(-2, 2), min_size=3, max_size=3), "by_xyz_m": st.lists(st.floats(-0.1, 0.1), min_size=2, max_size=4),
    "rpy_deg": st.lists(WILD_FLOAT, min_size=3, max_size=3), "v_max": near(0.3), "a_max": near(2.0, 1e10),
    "j_max": near(40.0), "shaper": st.sampled_from(["ZV", "ZVD", "nope"]), "shaper_hz": near(15.0, 1e10),
    "shaper_zeta": near(0.05), "settle_s": near(0.1), "timeout_s": near(1.0),
    "fault": st.sampled_from(["encoder_glitch", "drive_fault", "plant_error", "nope"]),
    "params": st.fixed_dictionaries({}, optional={"axis": st.integers(-1, 8), "counts": st.integers(-(2**40), 2**40),
                                                  "ticks": st.one_of(st.integers(-2, 10**8), ANY_SCALAR)}),
    "metric": st.sampled_from(["peak_to_peak", "rms", "nope"]), "baseline": st.sampled_from(["a", "b"]),
    "candidate": st.sampled_from(["a", "b"]), "min_reduction_pct": near(20.0),
}
EXPECT = st.fixed_dictionaries({}, optional={
    "tracking_error_max_rad": near(0.01), "fault_within_ticks": st.one_of(st.integers(-3, 10**8), ANY_SCALAR),
    "fault_contains": st.text(max_size=4), "drive_states": st.sampled_from(["enabled", "off"]),
})


@st.composite
def scenario_steps(draw):
    steps = []
    for _ in range(draw(st.integers(1, 4))):
        act = draw(st.sampled_from(sorted(ACTIONS)))
        keys = draw(st.lists(st.sampled_from(sorted(ACTIONS[act].keys())), unique=True, max_size=5))
        step: dict[str, Any] = {"do": act}
        for k in keys:
            step[k] = draw(STEP_VALUES.get(k, st.text(min_size=1, max_size=4)))
        if draw(st.booleans()):
            step["expect"] = draw(EXPECT)
        steps.append(step)
    return steps


@SETTINGS
@given(steps=scenario_steps(), name=st.text(max_size=12))
def test_generated_scenario_files(tmp_path_factory, steps, name):
    path = tmp_path_factory.mktemp("sc") / "gen.scenario.toml"
    path.write_text(to_toml({"scenario": {"name": name}, "steps": steps}))
    try:
        sc = load_scenario(path)
    except Exception as exc:  # noqa: BLE001
        msg = _check_error(exc, path)
        assert "key 'steps" in msg or "key 'scenario" in msg or "TOML" in msg, msg
        return
    assert "/" not in sc.name and not sc.name.startswith(".")
    try:
        ScenarioRunner(sc, log=None)._preflight()  # the checks before any bench starts
    except ScenarioError as exc:
        _check_error(exc, path)


# ------------------------------------------------------------------ commands on a bench: never beyond the command
@pytest.fixture(scope="module")
def jog_bench():
    with Bench() as b:
        b.power_on()
        yield b


@settings(max_examples=max(12, EXAMPLES // 3), deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(axis=st.sampled_from(["x", "y", "z"]), speed=st.one_of(st.floats(-0.05, 0.05), WILD_FLOAT),
       seconds=st.one_of(st.floats(0.0, 0.1), WILD_FLOAT))
@example(axis="z", speed=0.03, seconds=0.1)
@example(axis="x", speed=-0.05, seconds=0.05)
def test_generated_jogs_stay_within_the_command(jog_bench, axis, speed, seconds):
    b = jog_bench
    spec = [{"do": "reset_fault"}, {"do": "enable"}, {"do": "jog", "axis": axis, "speed": speed, "seconds": seconds}]
    runner = ScenarioRunner(Scenario("jog", "<gen>", b.config, [], {}), log=None)
    p0 = fk(b.robot, b.controller.q_set)[:3, 3].copy()
    try:
        results = runner.execute(b, spec)
    except ScenarioError as exc:
        msg = str(exc)
        assert "\n" not in msg and "key 'steps[2]." in msg, msg
        assert not (math.isfinite(speed) and 0 < abs(speed) <= 2.0 and 0 < seconds <= 3600), msg
        return
    assert all(r.ok for r in results), [r.failure_text() for r in results]
    moved = float(np.linalg.norm(fk(b.robot, b.controller.q_set)[:3, 3] - p0))
    # at most speed x time, plus a jerk-limited stop from that speed (the jog's a_max 1 m/s²,
    # j_max 20 m/s³: speed <= v + a²/2j for at most v/a + 3a/j), plus a tick of latency
    v, a, j = abs(speed), 1.0, 20.0
    bound = v * seconds + (v + a * a / (2 * j)) * (v / a + 3 * a / j) + 2 * v * b.period_s
    assert moved <= bound, (moved, bound, speed, seconds)


# ------------------------------------------------------------------ robot files
def _robot_data() -> dict[str, Any]:
    return tomllib.loads(default_robot_path().read_text())


ROBOT_KEYS = [(s, k) for s, t in _robot_data().items() if isinstance(t, dict) for k in t]


@SETTINGS
@given(changes=st.lists(st.tuples(st.sampled_from(ROBOT_KEYS), st.one_of(ANY_SCALAR, six(WILD_FLOAT),
                                                                         st.lists(six(st.floats(-2, 2)), max_size=4))),
                        min_size=1, max_size=3))
def test_generated_robot_files(tmp_path_factory, changes):
    data = _robot_data()
    for (sec, key), value in changes:
        data[sec][key] = value
    path = tmp_path_factory.mktemp("robot") / "robot.toml"
    path.write_text(to_toml(data))
    try:
        robot = Robot.load(path)
    except Exception as exc:  # noqa: BLE001
        msg = _check_error(exc, path)
        assert isinstance(exc, RobotFileError) and "key '" in msg, msg
        return
    from controller.task import Controller

    ctl = Controller(robot, 1e-3)
    assert np.isfinite(fk(robot, robot.home)).all() and ctl.state.value == "off"


# ------------------------------------------------------------------ port maps
PORT_VALUE = st.one_of(st.text(min_size=1, max_size=8), ANY_SCALAR, st.lists(st.text(max_size=3), max_size=2))


@SETTINGS
@given(data=st.one_of(
    st.dictionaries(st.text(min_size=1, max_size=6), PORT_VALUE, max_size=4),
    st.fixed_dictionaries({}, optional={"inputs": st.dictionaries(st.text(min_size=1, max_size=6), PORT_VALUE, max_size=3),
                                        "outputs": st.one_of(st.dictionaries(st.text(min_size=1, max_size=6), PORT_VALUE,
                                                                             max_size=3), ANY_SCALAR)})),
       raw=st.one_of(st.none(), st.binary(max_size=40)))
def test_generated_port_maps(tmp_path_factory, data, raw):
    from plant_fmu.plant import PortMap, load_port_map

    path = tmp_path_factory.mktemp("ports") / "ports.toml"
    if raw is None:
        path.write_text(to_toml(data))
    else:
        path.write_bytes(raw)
    try:
        pm = load_port_map(path)
    except Exception as exc:  # noqa: BLE001
        _check_error(exc, path)
        return
    assert isinstance(pm, PortMap)
    assert all(isinstance(v, str) for v in pm.names.values())
    assert set(pm.input_ports) <= set(pm.names) and set(pm.output_ports) <= set(pm.names)
