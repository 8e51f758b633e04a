"""Scripted acceptance tests: TOML scenarios of steps with expectations, run on any backend.

A scenario names its bench (an inline ``[bench]`` table with the keys of a bench file, or
``bench.file``) and a list of ``[[steps]]``. Each step has ``do`` (the action), an optional
``label`` and optional ``expect`` table checked over that step's ticks. The whole file is
validated before the bench starts: unknown keys, wrong types and impossible steps (unreachable
goals, joints outside limits, unknown faults, comparisons of unknown labels) are refused with
the file and the key (``steps[3].v_max``) named.

Actions (``do``) and their keys:

============ ===================================================================================
enable       —
disable      —
home         ``profile``
move_joint   ``to_deg`` or ``by_deg`` (6 joint angles), ``profile``, ``speed_scale``, shaper keys
move_linear  ``to_xyz_m`` or ``by_xyz_m``, ``rpy_deg`` (tool orientation; default: unchanged),
             ``profile`` ("T"/"S"), ``v_max``, ``a_max``, ``j_max`` and shaper keys
             (``shaper`` "ZV"/"ZVD"/"ZVDD"/"EI", ``shaper_hz``, ``shaper_zeta``)
jog          ``axis`` (x y z rx ry rz), ``speed`` (m/s or rad/s), ``seconds``, ``frame``
wait         ``seconds``
stop         —
inject       ``fault`` (see :mod:`hil.faults`), ``params`` (table)
reset_fault  —
set_param    ``name`` (see :mod:`hil.params`), ``value``: applied at the next tick, an event there
compare      ``metric``, ``baseline`` and ``candidate`` (labels of earlier moves),
             ``min_reduction_pct``
stream       ``space`` ("joint"/"cartesian"), ``targets`` (tables ``at_s`` + ``to_deg``, or
             ``to_xyz_m`` [+ ``rpy_deg``], or ``stop = true``: a quick stop), ``speed_scale``,
             ``hold_s``: online (Ruckig) motion,
             targets changed while it moves (:mod:`hil.stream_step`)
============ ===================================================================================

Motion steps take ``settle_s`` (ticks recorded after the motion ends, part of the step).
A key a step does not name (``speed_scale``, ``v_max``/``a_max``/``j_max``, ``shaper_hz``/
``shaper_zeta`` with a ``shaper``, a jog's ``speed``) takes the bench's default, a tunable
parameter (``motion.*``, ``shaper.*``, ``jog.*`` in :mod:`hil.params`; ``set_param`` changes it
for the moves after); an ``inject`` without a fault parameter takes ``fault.NAME.KEY``.

Expectations (``expect`` keys):

* ``tracking_error_max_rad`` — max over the step of ``|q_set − q|`` (any joint);
* ``final_position_tol_m`` / ``final_rotation_tol_rad`` — the measured pose at the end of the
  step against the step's goal;
* ``vibration`` — table ``{METRIC_max = bound}`` for any Table 2 metric or ``band_10_30_max``
  over the step (same signal definition as the demo);
* ``fault_within_ticks`` (+ ``fault_contains``) — a fault must be raised within that many ticks
  of the step's start; ``no_fault`` (default true unless a fault is expected);
* ``drive_states`` — ``"enabled"``, ``"disabled"`` or ``"fault"`` at the end of the step;
* ``signal_max_abs`` — table ``{"signal name or glob" = bound}``: max ``|value|`` over the step
  of every recorded signal the name/glob selects (``robot-hil signals`` lists the names), e.g.
  ``{ "joint*.follow_err_rad" = 1e-3 }``;
* scenario-wide ``[expect]``: ``max_overruns``, ``max_skipped`` (loop health),
  ``allow_data_loss`` (default false: recording rows lost to a full ring fail the run).

Recording: the run is streamed to ``<out>/recording.mf4`` (signal names of ``robot-hil
signals``). Triggered captures, each its own MF4 beside it (``recording.<name>.<k>.mf4``):
``[[capture]]`` tables with ``name``, ``start`` (trigger table: ``kind`` = ``above``/``below``/
``rising``/``falling`` with ``signal`` and ``level``, or ``event`` with an ``event`` label glob,
e.g. ``"FAULT: following error*"``; the bench marks ``"done: <step label>"`` at each step's
end), optional ``stop`` (a trigger), ``pre_s``, ``post_s``, ``signals`` (names/globs),
``decimation``, ``max_count``; and the step ``do = "capture"`` (``name``, ``pre_s``,
``post_s``, ``signals``, ``decimation``): a capture triggered where that step runs.
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from controller.checks import number, numbers, positive
from controller.config_file import did_you_mean, read_toml
from controller.kinematics import fk, ik, pose_from_xyz_rpy
from controller.motion import CartesianLimits
from controller.task import State
from hil.bench import (Bench, BenchConfig, BenchFileError, Home, MoveJoint, MoveLinear, Step, bench_from_dict,
                       load_bench, override, recording_table)
from hil.analysis.report import REPORT_KEYS
from hil.recording.captures import KINDS as TRIGGER_KINDS
from hil.recording.captures import CaptureSpec, Trigger
from hil.signals import SignalError
from hil.stream_step import STREAM_KEYS
from controller.errors import UserError


class ScenarioError(UserError):
    """A malformed or impossible scenario; the message names the file and the key."""


# ---------------------------------------------------------------------------- schema
_SHAPER = {"shaper": str, "shaper_hz": float, "shaper_zeta": float}
_MOTION = {"settle_s": float, "timeout_s": float}
#: the one list of step actions (``do``) and their keys; the pytest fixture's step methods too
ACTIONS: dict[str, dict[str, type | tuple]] = {
    "enable": {},
    "disable": {},
    "home": {"profile": str, **_MOTION},
    "move_joint": {"to_deg": list, "by_deg": list, "profile": str, "speed_scale": float, **_SHAPER, **_MOTION},
    "move_linear": {"to_xyz_m": list, "by_xyz_m": list, "rpy_deg": list, "profile": str, "v_max": float,
                    "a_max": float, "j_max": float, **_SHAPER, **_MOTION},
    "jog": {"axis": str, "speed": float, "seconds": float, "frame": str},
    "wait": {"seconds": float},
    "stop": {"settle_s": float},
    "inject": {"fault": str, "params": dict},
    "reset_fault": {},
    "set_param": {"name": str, "value": float},
    "compare": {"metric": str, "baseline": str, "candidate": str, "min_reduction_pct": float},
    "capture": {"name": str, "pre_s": float, "post_s": float, "signals": list, "decimation": int},
    "stream": STREAM_KEYS,  # issue 22 hook (hil.stream_step)
}
CAPTURE_KEYS: dict[str, type | tuple] = {
    "name": str, "start": dict, "stop": dict, "pre_s": float, "post_s": float, "signals": list,
    "decimation": int, "max_count": int,
}
TRIGGER_KEYS: dict[str, type | tuple] = {"kind": str, "signal": str, "level": float, "event": str}
EXPECT_KEYS: dict[str, type | tuple] = {
    "tracking_error_max_rad": float, "final_position_tol_m": float, "final_rotation_tol_rad": float,
    "vibration": dict, "fault_within_ticks": int, "fault_contains": str, "no_fault": bool,
    "drive_states": str, "signal_max_abs": dict,
}
RUN_EXPECT_KEYS = {"max_overruns": int, "max_skipped": int, "allow_data_loss": bool}
METRICS = tuple(REPORT_KEYS)


@dataclass
class Check:
    """One evaluated expectation: what, the bound, the value and where."""

    name: str
    ok: bool
    message: str


@dataclass
class StepResult:
    index: int
    action: str
    label: str
    first_tick: int = -1
    last_tick: int = -1
    checks: list[Check] = field(default_factory=list)
    error: str | None = None
    skipped: bool = False
    seconds: float = 0.0
    metrics: dict[str, float] | None = None
    direction: list[float] | None = None  # projection of the vibration signal (tool frame)

    @property
    def ok(self) -> bool:
        return not self.skipped and self.error is None and all(c.ok for c in self.checks)

    def failure_text(self) -> str:
        lines = [self.error] if self.error else []
        lines += [c.message for c in self.checks if not c.ok]
        return "\n".join(lines)


@dataclass
class ScenarioResult:
    name: str
    path: str
    steps: list[StepResult]
    run_checks: list[Check]
    loop: dict[str, Any]
    wall_s: float
    files: list[Path] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(s.ok for s in self.steps) and all(c.ok for c in self.run_checks)


@dataclass
class Scenario:
    name: str
    path: str
    bench: BenchConfig
    steps: list[dict[str, Any]]
    expect: dict[str, Any]
    description: str = ""
    captures: list[CaptureSpec] = field(default_factory=list)


# ---------------------------------------------------------------------------- loading
def _type_ok(value: Any, want: type | tuple) -> bool:
    if want is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if want is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, want)


def _check_table(table: Any, schema: Mapping[str, Any], where: str, src: str) -> None:
    if not isinstance(table, dict):
        raise ScenarioError(f"{src}: key '{where}': must be a table")
    for key, value in table.items():
        if key not in schema:
            raise ScenarioError(f"{src}: key '{where}.{key}': unknown key{did_you_mean(key, schema)}; "
                                f"known: {', '.join(schema)}")
        if not _type_ok(value, schema[key]):
            tname = getattr(schema[key], "__name__", str(schema[key]))
            raise ScenarioError(f"{src}: key '{where}.{key}': expected {tname}, got {value!r}")


_NAME_OK = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")


def safe_name(name: str) -> str:
    """``name`` as one file-name component (the scenario's output directory under ``--out``):
    characters other than letters, digits, ``.``, ``_`` and ``-`` become ``_``, leading dots are
    dropped (no ``..``, no hidden directory), at most 100 characters; never empty."""
    out = "".join(c if c in _NAME_OK else "_" for c in name).lstrip(".")[:100]
    return out or "scenario"


#: bounds of the step keys that are numbers: key -> (low, high, unit, low excluded)
STEP_BOUNDS: dict[str, tuple[float, float, str, bool]] = {
    "settle_s": (0.0, 3600.0, "s", False),
    "timeout_s": (0.0, 86400.0, "s", True),
    "speed_scale": (0.0, 1.0, "", True),
    "seconds": (0.0, 86400.0, "s", False),
    "hold_s": (0.0, 86400.0, "s", False),
    "min_reduction_pct": (-1000.0, 100.0, "%", False),
}
EXPECT_BOUNDS: dict[str, tuple[float, float, str, bool]] = {
    "tracking_error_max_rad": (0.0, 10.0, "rad", False),
    "final_position_tol_m": (0.0, 10.0, "m", False),
    "final_rotation_tol_rad": (0.0, 10.0, "rad", False),
    "fault_within_ticks": (0, 10**7, "ticks", False),
    "max_overruns": (0, 10**9, "", False),
    "max_skipped": (0, 10**9, "", False),
}


def _bounded(table: Mapping[str, Any], bounds: Mapping[str, tuple[float, float, str, bool]], where: str,
             src: str) -> None:
    for key, (lo, hi, unit, lo_open) in bounds.items():
        if key in table:
            number(table[key], f"{src}: key '{where}.{key}'", lo, hi, unit, lo_open=lo_open, error=ScenarioError)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (before any bench starts)."""
    path = Path(path)
    return scenario_from_dict(read_toml(path, ScenarioError, "scenario"), str(path), base_dir=path.parent)


def scenario_from_dict(data: Mapping[str, Any], src: str = "<dict>", base_dir: Path | None = None) -> Scenario:
    for key in data:
        if key not in ("scenario", "bench", "steps", "expect", "capture", "recording"):
            raise ScenarioError(f"{src}: key '{key}': unknown key; known: scenario, bench, steps, "
                                "expect, capture, recording")
    meta = data.get("scenario", {})
    _check_table(meta, {"name": str, "description": str}, "scenario", src)
    bench_tab = dict(data.get("bench", {}))
    try:
        if "file" in bench_tab:
            f = Path(bench_tab.pop("file"))
            if base_dir is not None and not f.is_absolute():
                f = base_dir / f
            cfg = load_bench(f)
            if bench_tab:
                raise ScenarioError(f"{src}: key 'bench': with 'file', no other bench keys are allowed")
        else:
            cfg = bench_from_dict(bench_tab, f"{src} [bench]", base_dir)
    except BenchFileError as exc:
        raise ScenarioError(str(exc)) from None
    if "recording" in data:  # what the run records, in place of the bench's [recording]
        cfg = override(cfg, recording=recording_table(data["recording"], src, ScenarioError,
                                                      cfg.backend))
    steps = data.get("steps")
    if not isinstance(steps, list) or not steps:
        raise ScenarioError(f"{src}: key 'steps': at least one [[steps]] table is required")
    expect = data.get("expect", {})
    _check_table(expect, RUN_EXPECT_KEYS, "expect", src)
    _bounded(expect, EXPECT_BOUNDS, "expect", src)
    labels: set[str] = set()
    for i, st in enumerate(steps):
        validate_step(st, i, src, labels)
    caps = data.get("capture", [])
    if not isinstance(caps, list):
        raise ScenarioError(f"{src}: key 'capture': [[capture]] tables")
    captures = [_capture_spec(c, f"capture[{i}]", src) for i, c in enumerate(caps)]
    for i, st in enumerate(steps):
        if st.get("do") == "capture":
            captures.append(_capture_spec({**{k: v for k, v in st.items() if k not in ("do", "label", "expect")},
                                           "start": {"kind": "event", "event": _capture_event(st["name"])}},
                                          f"steps[{i}]", src))
    names = [c.name for c in captures]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ScenarioError(f"{src}: key 'capture': capture name {sorted(dup)[0]!r} used twice")
    name = safe_name(meta.get("name", Path(src).name.removesuffix(".toml").removesuffix(".scenario")
                              if src != "<dict>" else "scenario"))
    return Scenario(name, src, cfg, [dict(s) for s in steps], dict(expect), meta.get("description", ""),
                    captures)


def _capture_event(name: str) -> str:
    return f"capture: {name}"


def _trigger(table: Any, where: str, src: str) -> Trigger:
    _check_table(table, TRIGGER_KEYS, where, src)
    if "kind" not in table:
        raise ScenarioError(f"{src}: key '{where}.kind': required (one of {', '.join(TRIGGER_KINDS)})")
    try:
        return Trigger(table["kind"], table.get("signal", ""), float(table.get("level", 0.0)),
                       table.get("event", "*"))
    except SignalError as exc:
        raise ScenarioError(f"{src}: key '{where}': {exc}") from None


def _capture_spec(table: Any, where: str, src: str) -> CaptureSpec:
    """A ``[[capture]]`` table (or a capture step's keys) as a :class:`CaptureSpec`."""
    _check_table(table, CAPTURE_KEYS, where, src)
    for k in ("name", "start"):
        if k not in table:
            raise ScenarioError(f"{src}: key '{where}.{k}': required for a capture")
    sigs = table.get("signals", ["*"])
    if not all(isinstance(x, str) for x in sigs):
        raise ScenarioError(f"{src}: key '{where}.signals': signal names or globs")
    try:
        from hil.signals import bench_registry

        bench_registry(extras=True, stream=True).select([x for x in sigs if not x.startswith("plant.")] or "*")  # issue 22 hook
        return CaptureSpec(table["name"], _trigger(table["start"], f"{where}.start", src),
                           _trigger(table["stop"], f"{where}.stop", src) if "stop" in table else None,
                           float(table.get("pre_s", 0.0)), float(table.get("post_s", 0.0)),
                           tuple(sigs), int(table.get("decimation", 1)), int(table.get("max_count", 1)))
    except SignalError as exc:
        raise ScenarioError(f"{src}: key '{where}': {exc}") from None


def validate_step(st: Any, i: int, src: str, labels: set[str]) -> None:
    """Check one step table (keys, types, possible values); adds its label to ``labels``."""
    where = f"steps[{i}]"
    if not isinstance(st, dict):
        raise ScenarioError(f"{src}: key '{where}': must be a table")
    act = st.get("do")
    if act not in ACTIONS:
        raise ScenarioError(f"{src}: key '{where}.do': must be one of {', '.join(ACTIONS)}, got {act!r}")
    schema = {"do": str, "label": str, "expect": dict, **ACTIONS[act]}
    _check_table(st, schema, where, src)
    _bounded(st, STEP_BOUNDS, where, src)
    if "expect" in st:
        _check_table(st["expect"], EXPECT_KEYS, f"{where}.expect", src)
        _bounded(st["expect"], EXPECT_BOUNDS, f"{where}.expect", src)
        vib = st["expect"].get("vibration", {})
        _check_table(vib, {f"{m}_max": float for m in METRICS}, f"{where}.expect.vibration", src)
        sma = st["expect"].get("signal_max_abs", {})
        for k, v in sma.items():
            if not _type_ok(v, float) or v < 0:
                raise ScenarioError(f"{src}: key '{where}.expect.signal_max_abs.{k}': a bound >= 0")
            if not k.startswith("plant."):
                from hil.signals import bench_registry

                try:
                    bench_registry(extras=True, stream=True).match(k)  # issue 22 hook: stream.* too
                except SignalError as exc:
                    raise ScenarioError(f"{src}: key '{where}.expect.signal_max_abs': {exc}") from None
        ds = st["expect"].get("drive_states")
        if ds is not None and ds not in ("enabled", "disabled", "fault"):
            raise ScenarioError(f"{src}: key '{where}.expect.drive_states': 'enabled', 'disabled' or 'fault'")
    _check_action(st, where, src, labels)
    labels.add(st.get("label", f"{act}#{i}"))


def _vec(st: Mapping[str, Any], key: str, n: int, where: str, src: str) -> list[float] | None:
    v = st.get(key)
    if v is None:
        return None
    if len(v) != n or not all(_type_ok(x, float) for x in v):
        raise ScenarioError(f"{src}: key '{where}.{key}': expected {n} numbers, got {v!r}")
    return [float(x) for x in v]


def _check_action(st: Mapping[str, Any], where: str, src: str, labels: set[str]) -> None:
    act = st["do"]
    if act in ("move_joint", "move_linear"):
        a, b = ("to_deg", "by_deg") if act == "move_joint" else ("to_xyz_m", "by_xyz_m")
        n = 6 if act == "move_joint" else 3
        if (a in st) == (b in st):
            raise ScenarioError(f"{src}: key '{where}': give exactly one of '{a}' or '{b}'")
        for key, m in ((a, n), (b, n), ("rpy_deg", 3)):
            v = _vec(st, key, m, where, src)
            span = 720.0 if key.endswith("deg") else 10.0  # deg / m: beyond any joint range or reach
            if v is not None:
                numbers(v, f"{src}: key '{where}.{key}'", m, -span, span, "deg" if key.endswith("deg") else "m",
                        error=ScenarioError)
        if "profile" in st and st["profile"] not in ("T", "S"):
            raise ScenarioError(f"{src}: key '{where}.profile': 'T' or 'S', got {st['profile']!r}")
        from controller.motion import CARTESIAN_LIMIT_MAX
        from controller.shaping import SHAPER_HZ_MAX, SHAPER_HZ_MIN

        for k, unit in (("v_max", "m/s"), ("a_max", "m/s^2"), ("j_max", "m/s^3")):
            if k in st:
                positive(st[k], f"{src}: key '{where}.{k}'", CARTESIAN_LIMIT_MAX[k], unit, error=ScenarioError)
        if "shaper_hz" in st:
            number(st["shaper_hz"], f"{src}: key '{where}.shaper_hz'", SHAPER_HZ_MIN, SHAPER_HZ_MAX, "Hz",
                   error=ScenarioError)
        if "shaper" in st:
            from controller.shaping import KINDS

            if st["shaper"].upper() not in KINDS:
                raise ScenarioError(f"{src}: key '{where}.shaper': one of {', '.join(KINDS)}")
        if "shaper_zeta" in st and not 0 <= st["shaper_zeta"] < 1:
            raise ScenarioError(f"{src}: key '{where}.shaper_zeta': a damping ratio in [0, 1), "
                                f"got {st['shaper_zeta']!r}")
    if act == "jog":
        from controller.motion import JOG_AXES

        for k in ("axis", "seconds"):  # no speed: the bench's jog.speed_mps / jog.speed_rad_s
            if k not in st:
                raise ScenarioError(f"{src}: key '{where}.{k}': required for jog")
        if st["axis"] not in JOG_AXES:
            raise ScenarioError(f"{src}: key '{where}.axis': one of {', '.join(JOG_AXES)}, got {st['axis']!r}")
        if st.get("frame", "base") not in ("base", "tool"):
            raise ScenarioError(f"{src}: key '{where}.frame': 'base' or 'tool', got {st['frame']!r}")
        from controller.motion import JOG_MAX_SPEED_M_S, JOG_MAX_SPEED_RAD_S

        top, unit = ((JOG_MAX_SPEED_RAD_S, "rad/s") if st["axis"].startswith("r") else (JOG_MAX_SPEED_M_S, "m/s"))
        if "speed" in st:  # else the bench's default jog speed (itself within these bounds)
            v = number(st["speed"], f"{src}: key '{where}.speed'", -top, top, unit, error=ScenarioError)
            if v == 0:
                raise ScenarioError(f"{src}: key '{where}.speed': a jog needs a non-zero speed")
        positive(st["seconds"], f"{src}: key '{where}.seconds'", 3600.0, "s", error=ScenarioError)
    if act == "set_param":
        from hil.params import PARAM_NAMES

        for k in ("name", "value"):
            if k not in st:
                raise ScenarioError(f"{src}: key '{where}.{k}': required for set_param")
        if st["name"] not in PARAM_NAMES:
            raise ScenarioError(f"{src}: key '{where}.name': unknown parameter "
                                f"{st['name']!r}{did_you_mean(st['name'], PARAM_NAMES)}")
    if act == "stream":  # issue 22 hook
        from hil.stream_step import targets_from_spec

        targets_from_spec(st, f"{src}: key '{where}", ScenarioError)
    if act == "capture" and "name" not in st:
        raise ScenarioError(f"{src}: key '{where}.name': required for capture")
    if act == "wait" and "seconds" not in st:
        raise ScenarioError(f"{src}: key '{where}.seconds': required for wait")
    if act == "inject":
        from hil.faults import ALL_FAULTS

        if st.get("fault") not in ALL_FAULTS:
            raise ScenarioError(f"{src}: key '{where}.fault': one of {', '.join(ALL_FAULTS)}, got {st.get('fault')!r}")
        from hil.faults import FaultError, check_params

        try:
            check_params(st["fault"], dict(st.get("params", {})))
        except FaultError as exc:
            raise ScenarioError(f"{src}: key '{where}.params': {exc}") from None
    if act == "compare":
        for k in ("metric", "baseline", "candidate", "min_reduction_pct"):
            if k not in st:
                raise ScenarioError(f"{src}: key '{where}.{k}': required for compare")
        if st["metric"] not in METRICS:
            raise ScenarioError(f"{src}: key '{where}.metric': one of {', '.join(METRICS)}")
        for k in ("baseline", "candidate"):
            if st[k] not in labels:
                raise ScenarioError(f"{src}: key '{where}.{k}': no earlier step is labelled {st[k]!r}")


# ---------------------------------------------------------------------------- steps on the bench
_MOTIONS = ("home", "move_joint", "move_linear")


class _ScenarioStep(Step):
    """A scenario step as a bench step: starts the action, done when the motion ends + settle."""

    def __init__(self, spec: Mapping[str, Any], index: int, runner: "ScenarioRunner") -> None:
        self.spec = spec
        self.index = index
        self.runner = runner
        self.label = spec.get("label", f"{spec['do']}#{index}")
        self.timeout_s = float(spec.get("timeout_s", 60.0))
        self.keeps_setpoint = spec["do"] in ("enable", "wait", "capture")
        self.goal: np.ndarray | None = None
        self._settle_ticks = 0
        self._end_tick: int | None = None
        self._motion: Step | None = None  # the bench step a motion action runs
        self._q_from: np.ndarray | None = None

    def _build_motion(self, bench: Bench, q_from: np.ndarray) -> None:
        """The bench step of a motion action starting at ``q_from`` (rad), and its goal pose."""
        sp = self.spec
        common = {"profile": sp.get("profile", "S"), "timeout_s": self.timeout_s, "label": self.label}
        shaper = {k: sp[k] for k in ("shaper", "shaper_hz", "shaper_zeta") if k in sp}
        if sp["do"] == "home":
            self._motion = Home(**common)
            self.goal = fk(bench.robot, bench.robot.home)
        elif sp["do"] == "move_joint":
            q = np.radians(sp["to_deg"]) if "to_deg" in sp else q_from + np.radians(sp["by_deg"])
            self._motion = MoveJoint(q_goal=q, speed_scale=sp.get("speed_scale"), **common, **shaper)
            self.goal = fk(bench.robot, q)
        else:
            self.goal = self.runner.linear_goal(sp, fk(bench.robot, q_from))
            own = {k: float(sp[k]) for k in ("v_max", "a_max", "j_max") if k in sp}
            d = bench.defaults  # what the step does not name: the bench's motion.cartesian.*
            lim = CartesianLimits(**{"v_max": d.v_max_mps, "a_max": d.a_max_mps2, "j_max": d.j_max_mps3, **own})
            self._motion = MoveLinear(self.goal, limits=lim, **common, **shaper)
        self._q_from = np.array(q_from)
        self._defaults = bench.defaults  # replaced (a new object) by every write of a default

    def prepare(self, bench: Bench, q_from: np.ndarray) -> np.ndarray:
        """Plan a motion action ahead of the loop (see :meth:`Bench.run`)."""
        if self.spec["do"] not in _MOTIONS:
            raise ValueError("only motion actions are planned ahead")
        self._build_motion(bench, q_from)
        return self._motion.prepare(bench, q_from)

    def start(self, bench: Bench) -> None:
        sp, ctl = self.spec, bench.controller
        act = sp["do"]
        self._settle_ticks = int(round(float(sp.get("settle_s", 0.0)) / bench.period_s))
        if act in _MOTIONS:
            if (self._motion is None or not np.array_equal(self._q_from, ctl.q_set)
                    or self._defaults is not bench.defaults):  # or a bench default changed since
                self._build_motion(bench, ctl.q_set.copy())  # not planned ahead from here
            self._motion.start(bench)
        elif act == "enable":
            ctl.enable()
        elif act == "disable":
            ctl.disable()
        elif act == "jog":
            speed = sp.get("speed")  # none named: the bench's jog.speed_mps / jog.speed_rad_s
            if speed is None:
                d = bench.defaults
                speed = d.jog_speed_rad_s if sp["axis"].startswith("r") else d.jog_speed_mps
            ctl.jog(sp["axis"], float(speed), sp.get("frame", "base"))
            self._jog_end = bench.tick + int(round(float(sp["seconds"]) / bench.period_s))
            self._jog_stopped = False
        elif act == "wait":
            self._end_tick = bench.tick + int(round(float(sp["seconds"]) / bench.period_s))
            self.timeout_s = float(sp["seconds"]) + 1.0
        elif act == "stop":
            ctl.stop()
        elif act == "inject":
            bench.inject(sp["fault"], **dict(sp.get("params", {})))
        elif act == "reset_fault":
            bench.reset_fault()  # after an encoder fault: re-latched from the absolute encoder
        elif act == "set_param":  # validated now, applied at the next tick (an event there)
            bench.params.request(sp["name"], sp["value"])
        elif act == "capture":
            bench.recorder.mark(bench.tick, _capture_event(sp["name"]))
        elif act == "stream":  # issue 22 hook: the step of hil.stream_step does it all
            from hil.stream_step import Stream

            self._motion = Stream(sp["targets"], sp.get("space", "joint"), sp.get("speed_scale"),
                                  sp.get("hold_s", 0.0), sp.get("settle_s", 0.0), sp.get("timeout_s"), self.label)
            self.timeout_s = self._motion.timeout_s  # its own: the last target + hold + settle + 30 s
            joints = [t["to_deg"] for t in sp["targets"] if "to_deg" in t]
            if joints and not sp["targets"][-1].get("stop"):  # the goal of final_position_tol_m
                self.goal = fk(bench.robot, np.radians(joints[-1]))
            self._motion.start(bench)

    def poll(self, bench: Bench) -> bool:
        act = self.spec["do"]
        ctl = bench.controller
        if act == "enable":
            return ctl.enabled
        if act == "disable":
            return ctl.state in (State.DISABLED, State.FAULT)
        if act == "wait":
            return bench.tick >= self._end_tick
        if act == "stream":  # issue 22 hook
            return self._motion.poll(bench)
        if act == "jog":
            if bench.tick >= self._jog_end and not self._jog_stopped:  # once, also for a jog shorter than a tick
                ctl.stop()
                self._jog_stopped = True
            if bench.tick < self._jog_end or not ctl.idle:
                return False
        if act == "inject":
            exp = self.spec.get("expect", {})
            n = exp.get("fault_within_ticks")
            if n is not None:  # stay in the step until the fault comes or its bound has passed
                return bench.tick - self.runner.current_first >= int(n) + 1
            return True
        if act in ("home", "move_joint", "move_linear", "jog", "stop") and not ctl.idle:
            return False
        if self._end_tick is None:
            self._end_tick = bench.tick + self._settle_ticks
        return bench.tick >= self._end_tick


class ScenarioRunner:
    """Runs a :class:`Scenario` on its bench, evaluates expectations, writes the results."""

    def __init__(self, scenario: Scenario, *, out_dir: Path | None = None,
                 log: Callable[[str], None] | None = print, backend: str | None = None,
                 bench_config: BenchConfig | None = None, ring_s: float = 2.0) -> None:
        self.sc = scenario
        self.ring_s = ring_s
        self.cfg = override(bench_config or scenario.bench, backend=backend)
        self.out_dir = out_dir
        self.log = log or (lambda s: None)
        self.results: list[StepResult] = []
        self.current_first = 0
        self._by_label: dict[str, StepResult] = {}
        self.bench: Bench | None = None

    @staticmethod
    def linear_goal(sp: Mapping[str, Any], current: np.ndarray) -> np.ndarray:
        rpy = sp.get("rpy_deg")
        goal = current.copy()
        if rpy is not None:
            goal = pose_from_xyz_rpy(current[:3, 3], np.radians(rpy))
        goal[:3, 3] = sp["to_xyz_m"] if "to_xyz_m" in sp else current[:3, 3] + np.asarray(sp["by_xyz_m"])
        return goal

    def _preflight(self) -> None:
        """Impossible steps refused before the bench starts (no hub, no cabinet, no drives
        touched): absolute goals must be reachable, faults producible by this backend."""
        from hil.backends import UnknownBackend, backend_class

        try:
            robot = self.cfg.load_robot()
            backend = backend_class(self.cfg.backend)
        except UnknownBackend as exc:
            raise ScenarioError(f"{self.sc.path}: {exc}") from None
        for i, sp in enumerate(self.sc.steps):
            where = f"{self.sc.path}: key 'steps[{i}]"
            if sp["do"] == "move_joint" and "to_deg" in sp:
                q = np.radians(sp["to_deg"])
                if not robot.within_limits(q):
                    raise ScenarioError(f"{where}.to_deg': outside the joint limits of {robot.name}")
            if sp["do"] == "move_linear" and "to_xyz_m" in sp and "rpy_deg" in sp:
                pose = pose_from_xyz_rpy(sp["to_xyz_m"], np.radians(sp["rpy_deg"]))
                res = ik(robot, pose, robot.home)
                if res.status.value in ("unreachable", "out of limits"):
                    raise ScenarioError(f"{where}.to_xyz_m': goal is {res.status.value} for {robot.name}")
            if sp["do"] == "stream" and sp.get("space", "joint") == "joint":  # issue 22 hook
                for k, t in enumerate(sp["targets"]):
                    if "to_deg" in t and not robot.within_limits(np.radians(t["to_deg"])):
                        raise ScenarioError(f"{where}.targets[{k}].to_deg': outside the joint limits of {robot.name}")
            if sp["do"] == "inject":
                from hil.faults import FaultError, make_fault

                try:
                    make_fault(sp["fault"], dict(sp.get("params", {})), backend)
                except FaultError as exc:
                    raise ScenarioError(f"{where}': {exc}") from None

    def run(self) -> ScenarioResult:
        t0 = time.perf_counter()
        self.log(f"scenario '{self.sc.name}' on backend '{self.cfg.backend}' ({self.sc.path})")
        self._preflight()
        streams = any(sp["do"] == "stream" for sp in self.sc.steps)  # issue 22 hook: record its signals
        with Bench(self.cfg, ring_s=self.ring_s, stream=streams) as bench:
            self.bench = bench
            if self.out_dir is not None:  # streamed there from the first tick (crash safe)
                bench.record_to(self.out_dir, "recording", metadata={"scenario": self.sc.name},
                                captures=self.sc.captures)
            else:
                for c in self.sc.captures:
                    bench.capture(c)
            pending = [_ScenarioStep(sp, i, self) for i, sp in enumerate(self.sc.steps)]
            # faults at power-on (corrupted RS232 bytes) are armed before the absolute read
            while pending and pending[0].spec["do"] == "inject" and pending[0].spec["fault"] == "serial_checksum":
                st = pending.pop(0)
                bench.inject(st.spec["fault"], **dict(st.spec.get("params", {})))
                self.results.append(StepResult(st.index, "inject", st.label))
                self.log(f"  [{st.index}] {st.label}: armed before power-on")
            try:
                bench.power_on()
            except Exception as exc:  # the backend's power-on failure fails the scenario, clearly
                first = pending.pop(0) if pending else None
                if first is not None:
                    self.results.append(StepResult(first.index, first.spec["do"], first.label,
                                                   error=f"power on failed: {exc}"))
                for st in pending:
                    self._record_skip(st, "power on failed")
                self.log(f"  power on failed: {exc}")
                pending = []
            while pending:
                if pending[0].spec["do"] == "compare":
                    self._compare(pending.pop(0))
                    continue
                pending = self._run_segment(bench, pending)
            self.loop = bench.loop_summary()
            files: list[Path] = []
            if self.out_dir is not None:
                files = bench.write_recording(self.out_dir, "recording")
            self.dropped = (bench.recorder.dropped, bench.recorder.first_drop_tick)
        run_checks = self._run_checks()
        res = ScenarioResult(self.sc.name, self.sc.path, sorted(self.results, key=lambda r: r.index),
                             run_checks, self.loop, time.perf_counter() - t0, files)
        verdict = "PASSED" if res.ok else "FAILED"
        self.log(f"scenario '{self.sc.name}': {verdict} ({sum(s.ok for s in res.steps)}/{len(res.steps)} steps, "
                 f"{res.wall_s:.1f} s)")
        return res

    def execute(self, bench: Bench, specs: Sequence[Mapping[str, Any]]) -> list[StepResult]:
        """Validate and run steps on an open, powered-on bench (the pytest fixture's path);
        returns their results (a compare step included)."""
        self.bench = bench
        first = len(self.results)
        labels = set(self._by_label)
        steps = []
        for spec in specs:
            idx = len(self.results) + len(steps)
            validate_step(dict(spec), idx, "<hil_bench>", labels)
            steps.append(_ScenarioStep(dict(spec), idx, self))
        while steps:
            if steps[0].spec["do"] == "compare":
                self._compare(steps.pop(0))
                continue
            steps = self._run_segment(bench, steps)
        return self.results[first:]

    def _record_skip(self, st: _ScenarioStep, why: str) -> None:
        self.results.append(StepResult(st.index, st.spec["do"], st.label, skipped=True, error=f"skipped: {why}"))

    def _run_segment(self, bench: Bench, pending: list[_ScenarioStep]) -> list[_ScenarioStep]:
        """Run steps in one loop run until a compare step, the end or a stop; returns the rest.

        Each step is evaluated (and printed) the tick it finishes — in real time after the run,
        so that the analysis does not stall the paced loop. A run that stops inside a
        step (a fault, a refusal, a timeout) fails that step unless it expected the fault; the
        scenario goes on after an expected fault and skips the rest otherwise.
        """
        seg: list[_ScenarioStep] = []
        for st in pending:
            if st.spec["do"] == "compare":
                break
            seg.append(st)
        rest = pending[len(seg):]
        started: list[_ScenarioStep] = []
        t_start: dict[int, float] = {}

        def finish(st: _ScenarioStep, first: int, last: int, error: str | None) -> StepResult:
            r = StepResult(st.index, st.spec["do"], st.label, first, last, error=error,
                           seconds=time.perf_counter() - t_start[st.index])
            self._evaluate(st, r, bench)
            self.results.append(r)
            self._by_label[st.label] = r
            self.log(f"  [{st.index}] {st.label}: {'PASS' if r.ok else 'FAIL'}"
                     + ("" if r.ok else "\n      " + r.failure_text().replace("\n", "\n      ")))
            return r

        def on_step(step: Step, what: str) -> None:
            if what == "start":
                self.current_first = bench.tick
                t_start[step.index] = time.perf_counter()
                started.append(step)
                self.log(f"  [{step.index}] {step.label} ({step.spec['do']}) ...")
            else:
                _, first, last = bench.step_ticks[-1]
                if realtime:  # keep the analysis out of the paced loop: evaluate after the run
                    deferred.append((step, first, last))
                    self.log(f"  [{step.index}] {step.label}: done, ticks {first}..{last}")
                else:
                    finish(step, first, last, None)

        realtime = bench.config.realtime
        deferred: list[tuple[_ScenarioStep, int, int]] = []
        result = bench.run(seg, on_step=on_step)
        for step, first, last in deferred:
            finish(step, first, last, None)
        if result.ok:
            return rest
        st = started[-1] if started else seg[0]
        if st.index not in t_start:
            t_start[st.index] = time.perf_counter()
        r = StepResult(st.index, st.spec["do"], st.label, self.current_first, bench.tick - 1)
        expected = self._fault_expected(st) and self._fault_in_bounds(st, r)
        r = finish(st, self.current_first, bench.tick - 1, None if expected else result.message)
        later = seg[seg.index(st) + 1:] + rest
        if r.ok and expected:
            return later  # an expected fault: the scenario goes on
        for other in later:
            self._record_skip(other, f"the run stopped in step {st.index}")
        return []

    # ------------------------------------------------------------------ expectations
    @staticmethod
    def _fault_expected(st: _ScenarioStep) -> bool:
        return "fault_within_ticks" in st.spec.get("expect", {})

    def _fault_in_bounds(self, st: _ScenarioStep, r: StepResult) -> bool:
        ctl = self.bench.controller
        n = st.spec["expect"]["fault_within_ticks"]
        return ctl.fault_tick is not None and r.first_tick <= ctl.fault_tick <= r.first_tick + n

    def _cols(self, quantity: str, a: int, b: int) -> np.ndarray:
        """``joint1..6.<quantity>`` over ticks a..b, read back from the recording."""
        rec = self.bench.recorder.window(a, b)
        return np.column_stack([rec.column(f"joint{i}.{quantity}") for i in range(1, 7)])

    def _evaluate(self, st: _ScenarioStep, r: StepResult, bench: Bench) -> None:
        exp = st.spec.get("expect", {})
        a, b = r.first_tick, r.last_tick
        ctl = bench.controller
        if b < a:
            return
        if "tracking_error_max_rad" in exp:
            err = np.abs(self._cols("follow_err_rad", a, b))
            k, j = np.unravel_index(int(np.argmax(err)), err.shape)
            bound = exp["tracking_error_max_rad"]
            v = float(err[k, j])
            r.checks.append(Check("tracking_error", v <= bound,
                                  f"tracking error joint{j + 1}.follow_err_rad (q_set − q) = {v:.3g} rad "
                                  f"> bound {bound:g} rad "
                                  f"at tick {a + k}"))
        if st.goal is not None and ("final_position_tol_m" in exp or "final_rotation_tol_rad" in exp):
            from controller.kinematics import pose_error

            q_end = self._cols("q_rad", b, b)[0]
            dp, dr = pose_error(fk(bench.robot, q_end), st.goal)
            if "final_position_tol_m" in exp:
                tol = exp["final_position_tol_m"]
                r.checks.append(Check("final_position", dp <= tol,
                                      f"final position off the goal by {dp:.3g} m > tolerance {tol:g} m at tick {b}"))
            if "final_rotation_tol_rad" in exp:
                tol = exp["final_rotation_tol_rad"]
                r.checks.append(Check("final_rotation", dr <= tol,
                                      f"final orientation off the goal by {dr:.3g} rad > tolerance {tol:g} rad at tick {b}"))
        short = None
        if (st.spec["do"] in ("move_linear", "move_joint", "home", "jog") or "vibration" in exp) and b > a:
            try:
                r.metrics, r.direction = self._vibration(a, b)
            except ValueError as exc:  # a window too short for the metrics' frequency band
                short = str(exc)
        if r.metrics is not None:
            for key, bound in exp.get("vibration", {}).items():
                metric = key[:-4]
                v = r.metrics[metric]
                r.checks.append(Check(f"vibration.{metric}", v <= bound,
                                      f"vibration {metric} = {v:.4g} > bound {bound:g} over ticks {a}..{b}"))
        elif exp.get("vibration"):
            r.checks.append(Check("vibration", False, f"vibration bounds over ticks {a}..{b}: "
                                                      f"{short or 'a single tick has no vibration to measure'}"))
        if "fault_within_ticks" in exp:
            n = exp["fault_within_ticks"]
            ok = ctl.fault_tick is not None and a <= ctl.fault_tick <= a + n
            contains = exp.get("fault_contains")
            if ok and contains:
                ok = contains.lower() in (ctl.fault or "").lower()
            got = (f"fault at tick {ctl.fault_tick} ({ctl.fault})" if ctl.fault_tick is not None else "no fault")
            r.checks.append(Check("fault", ok, f"expected a fault{f' containing {contains!r}' if contains else ''} "
                                                f"within {n} ticks of tick {a}; got {got}"))
        elif exp.get("no_fault", True) and ctl.fault is not None and ctl.fault_tick is not None \
                and a <= ctl.fault_tick <= b and r.error is None:
            r.checks.append(Check("no_fault", False, f"unexpected fault at tick {ctl.fault_tick}: {ctl.fault}"))
        if "signal_max_abs" in exp:
            rec = self.bench.recorder.window(a, b)
            for pattern, bound in exp["signal_max_abs"].items():
                from hil.signals import Registry

                reg = Registry(tuple(self.bench.registry[n] for n in rec.signals))
                for n in reg.select(pattern).names:
                    seg = np.abs(rec.column(n))
                    k = int(np.argmax(seg))
                    v = float(seg[k])
                    r.checks.append(Check(f"signal_max_abs.{n}", v <= bound,
                                          f"|{n}| = {v:.4g} > bound {bound:g} at tick {a + k}"))
        if "drive_states" in exp:
            want = exp["drive_states"]
            state = ctl.state
            got = {State.ENABLED: "enabled", State.FAULT: "fault"}.get(state, "disabled")
            r.checks.append(Check("drive_states", got == want,
                                  f"drive states '{got}' ({state.value}) at tick {b}, expected '{want}'"))

    def _vibration(self, a: int, b: int, direction: Sequence[float] | None = None
                   ) -> tuple[dict[str, float], list[float]]:
        """Metrics of ticks a..b (the demo's signal: projected on ``direction``, default the
        window's principal axis) and the direction used."""
        from hil.demo import measure_window

        m, _ = measure_window(self.bench, a, b - a + 1, direction)
        return {k: float(m[k]) for k in METRICS}, m["direction"]

    def _compare(self, st: _ScenarioStep) -> None:
        sp = st.spec
        r = StepResult(st.index, "compare", st.label)
        base, cand = self._by_label.get(sp["baseline"]), self._by_label.get(sp["candidate"])
        if base is None or cand is None or base.metrics is None or cand.metrics is None:
            r.error = f"compare: '{sp['baseline']}' or '{sp['candidate']}' did not run to the end"
        else:
            m = sp["metric"]
            # the candidate is measured along the baseline's direction (same signal for both)
            cand_metrics, _ = self._vibration(cand.first_tick, cand.last_tick, base.direction)
            tv, cv = abs(base.metrics[m]), abs(cand_metrics[m])
            red = 100.0 * (tv - cv) / tv if tv else float("nan")
            bound = sp["min_reduction_pct"]
            r.checks.append(Check(f"reduction.{m}", red >= bound,
                                  f"{m}: {sp['candidate']} {cv:.4g} vs {sp['baseline']} {tv:.4g} is a "
                                  f"{red:.1f} % reduction < required {bound:g} %"))
            r.metrics = {"reduction_pct": red}
        self.results.append(r)
        self.log(f"  [{st.index}] {st.label}: {'PASS' if r.ok else 'FAIL'}"
                 + ("" if r.ok else "\n      " + r.failure_text()))

    def _run_checks(self) -> list[Check]:
        out = []
        dropped, first = getattr(self, "dropped", (0, None))
        allowed = bool(self.sc.expect.get("allow_data_loss", False))
        out.append(Check("data_loss", dropped == 0 or allowed,
                         f"recording: {dropped} rows lost to a full ring (first at tick {first})"
                         + (" — allowed by allow_data_loss" if allowed and dropped else "")
                         if dropped else "recording: every tick recorded"))
        for key, bound in self.sc.expect.items():
            if key == "allow_data_loss":
                continue
            field_ = {"max_overruns": "overruns", "max_skipped": "skipped"}[key]
            v = int(self.loop.get(field_, 0) or 0)
            out.append(Check(key, v <= bound, f"loop {field_} = {v} > bound {bound}"))
        return out


# ---------------------------------------------------------------------------- JUnit
def write_junit(results: Sequence[ScenarioResult], path: Path) -> Path:
    """One ``testsuite`` per scenario, one ``testcase`` per step (failures with the messages)."""
    root = ET.Element("testsuites")
    for res in results:
        suite = ET.SubElement(root, "testsuite", name=res.name, tests=str(len(res.steps) + len(res.run_checks)),
                              failures=str(sum(1 for s in res.steps if not s.ok and not s.skipped)
                                           + sum(1 for c in res.run_checks if not c.ok)),
                              skipped=str(sum(1 for s in res.steps if s.skipped)), time=f"{res.wall_s:.3f}")
        for s in res.steps:
            case = ET.SubElement(suite, "testcase", classname=res.name, name=f"{s.index:02d} {s.label}",
                                 time=f"{s.seconds:.3f}")
            if s.skipped:
                ET.SubElement(case, "skipped", message=s.error or "skipped")
            elif not s.ok:
                text = s.failure_text()
                ET.SubElement(case, "failure", message=text.splitlines()[0] if text else "failed").text = text
        for c in res.run_checks:
            case = ET.SubElement(suite, "testcase", classname=res.name, name=f"loop {c.name}")
            if not c.ok:
                ET.SubElement(case, "failure", message=c.message).text = c.message
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


def write_summary(res: ScenarioResult, path: Path) -> Path:
    lines = [f"# Scenario {res.name}: {'PASSED' if res.ok else 'FAILED'}", "",
             f"File: `{res.path}`; wall time {res.wall_s:.1f} s; loop: {res.loop.get('ticks')} ticks, "
             f"{res.loop.get('overruns')} overruns, {res.loop.get('skipped')} skipped.", "",
             "| # | step | result | ticks | details |", "|---|---|---|---|---|"]
    for s in res.steps:
        verdict = "skipped" if s.skipped else ("PASS" if s.ok else "FAIL")
        detail = "; ".join(c.message for c in s.checks if not c.ok) or (s.error or "")
        if s.metrics and s.ok:
            detail = ", ".join(f"{k} {v:.4g}" for k, v in s.metrics.items() if k in ("peak_to_peak", "band_10_30_max", "reduction_pct"))
        lines.append(f"| {s.index} | {s.label} | {verdict} | {s.first_tick}..{s.last_tick} | {detail} |")
    for c in res.run_checks:
        lines.append(f"| - | loop {c.name} | {'PASS' if c.ok else 'FAIL'} | | {'' if c.ok else c.message} |")
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def run_file(path: str | Path, *, out_dir: Path | None = None, backend: str | None = None,
             log: Callable[[str], None] | None = print) -> ScenarioResult:
    sc = load_scenario(path)
    res = ScenarioRunner(sc, out_dir=out_dir, backend=backend, log=log).run()
    if out_dir is not None:
        res.files.append(write_summary(res, Path(out_dir) / "summary.md"))
    return res
