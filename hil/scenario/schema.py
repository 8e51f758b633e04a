"""The scenario file's schema: reading and checking a ``*.scenario.toml`` (see
:mod:`hil.scenario`) before any bench starts.

Every table goes through :func:`controller.checks.checked_dataclass`: a step through its class
in :mod:`hil.steps` (:meth:`hil.steps.Step.from_table`), the other tables (``[scenario]``,
``expect``, ``[[capture]]`` and their triggers) through the dataclasses below. A mistake is one
:class:`ScenarioError` line naming the file and the key (``steps[3].v_max``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from controller.checks import checked_dataclass, integer, number
from controller.config_file import read_toml
from controller.errors import UserError
from hil.analysis.report import REPORT_KEYS
from hil.bench_config import BenchConfig, BenchFileError, bench_from_dict, load_bench, override, recording_table
from hil.recording.captures import KINDS as TRIGGER_KINDS
from hil.recording.captures import CaptureSpec, Trigger
from hil.signals import SignalError, bench_registry
from hil.steps import ACTIONS, Capture, Inject, Step, capture_event

# Step classes defined outside hil.steps register their action when their module is imported:
# import each such module here (one line each), so that scenario files know its action.
import hil.stream_step  # noqa: E402,F401  (stream)
import hil.excite_step  # noqa: E402,F401  - excite (issue 21)

__all__ = ["METRICS", "Scenario", "ScenarioError", "ScenarioStep", "build_step", "capture_spec", "load_scenario",
           "safe_name", "scenario_from_dict", "validate_step"]

#: the vibration metrics a step's ``expect.vibration`` and a ``compare`` name
METRICS = tuple(REPORT_KEYS)


class ScenarioError(UserError):
    """A malformed or impossible scenario; the message names the file and the key."""


@dataclass
class Scenario:
    """A checked scenario: its bench, its step tables (``do``, ``label``, ``expect`` and the
    action's keys), the scenario-wide ``expect`` and the triggered captures."""

    name: str
    path: str
    bench: BenchConfig
    steps: list[dict[str, Any]]
    expect: dict[str, Any]
    description: str = ""
    captures: list[CaptureSpec] = field(default_factory=list)


@dataclass
class ScenarioStep:
    """One step of a scenario as the runner runs it: its position, label, the step object and
    its expectations (the ``expect`` table)."""

    index: int
    label: str
    step: Step
    expect: dict[str, Any]

    @property
    def action(self) -> str:
        return self.step.action


# ---------------------------------------------------------------------------- the tables' schemas
@dataclass(frozen=True)
class _Meta:
    name: str = ""
    description: str = ""


@dataclass(frozen=True)
class _RunExpect:
    """Scenario-wide ``[expect]``: loop health and data loss."""

    max_overruns: int | None = None
    max_skipped: int | None = None
    allow_data_loss: bool = False

    def __post_init__(self) -> None:
        for k in ("max_overruns", "max_skipped"):
            if getattr(self, k) is not None:
                integer(getattr(self, k), k, 0, 10**9, error=ScenarioError)


@dataclass(frozen=True)
class _StepExpect:
    """A step's ``expect`` table (see :mod:`hil.scenario.expect` for what each key checks)."""

    tracking_error_max_rad: float | None = None
    final_position_tol_m: float | None = None
    final_rotation_tol_rad: float | None = None
    vibration: Mapping[str, float] | None = None
    fault_within_ticks: int | None = None
    fault_contains: str | None = None
    no_fault: bool = True
    drive_states: str | None = None
    signal_max_abs: Mapping[str, float] | None = None

    def __post_init__(self) -> None:
        for k, unit in (("tracking_error_max_rad", "rad"), ("final_position_tol_m", "m"),
                        ("final_rotation_tol_rad", "rad")):
            if getattr(self, k) is not None:
                number(getattr(self, k), k, 0.0, 10.0, unit, error=ScenarioError)
        if self.fault_within_ticks is not None:
            integer(self.fault_within_ticks, "fault_within_ticks", 0, 10**7, "ticks", error=ScenarioError)
        if self.drive_states is not None and self.drive_states not in ("enabled", "disabled", "fault"):
            raise ScenarioError("drive_states: 'enabled', 'disabled' or 'fault'")
        known = [f"{m}_max" for m in METRICS]
        for k, v in (self.vibration or {}).items():
            if k not in known:
                raise ScenarioError(f"vibration.{k} is not a metric bound (known: {', '.join(known)})")
            number(v, f"vibration.{k}", error=ScenarioError)
        for k, v in (self.signal_max_abs or {}).items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0 or v == float("inf"):
                raise ScenarioError(f"signal_max_abs.{k}: a bound >= 0")
            if not k.startswith("plant."):
                try:
                    bench_registry(extras=True, stream=True, excite=True).match(k)
                except SignalError as exc:
                    raise ScenarioError(f"signal_max_abs: {exc}") from None


# ---------------------------------------------------------------------------- loading
_NAME_OK = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")
_TOP_KEYS = ("scenario", "bench", "steps", "expect", "capture", "recording")


def safe_name(name: str) -> str:
    """``name`` as one file-name component (the scenario's output directory under ``--out``):
    characters other than letters, digits, ``.``, ``_`` and ``-`` become ``_``, leading dots are
    dropped (no ``..``, no hidden directory), at most 100 characters; never empty."""
    out = "".join(c if c in _NAME_OK else "_" for c in name).lstrip(".")[:100]
    return out or "scenario"


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (before any bench starts)."""
    path = Path(path)
    return scenario_from_dict(read_toml(path, ScenarioError, "scenario"), str(path), base_dir=path.parent)


def scenario_from_dict(data: Mapping[str, Any], src: str = "<dict>", base_dir: Path | None = None) -> Scenario:
    for key in data:
        if key not in _TOP_KEYS:
            raise ScenarioError(f"{src}: key '{key}': unknown key (known: {', '.join(_TOP_KEYS)})")
    meta = checked_dataclass(_Meta, data.get("scenario", {}), "scenario", src, ScenarioError)
    bench_tab = data.get("bench", {})
    if not isinstance(bench_tab, dict):
        raise ScenarioError(f"{src}: key 'bench': must be a table")
    bench_tab = dict(bench_tab)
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
        cfg = override(cfg, recording=recording_table(data["recording"], src, ScenarioError, cfg.backend))
    steps = data.get("steps")
    if not isinstance(steps, list) or not steps:
        raise ScenarioError(f"{src}: key 'steps': at least one [[steps]] table is required")
    expect = data.get("expect", {})
    checked_dataclass(_RunExpect, expect, "expect", src, ScenarioError)
    labels: dict[str, int] = {}
    for i, st in enumerate(steps):
        validate_step(st, i, src, labels)
    caps = data.get("capture", [])
    if not isinstance(caps, list):
        raise ScenarioError(f"{src}: key 'capture': [[capture]] tables")
    captures = [capture_spec(c, f"capture[{i}]", src) for i, c in enumerate(caps)]
    for i, st in enumerate(steps):
        if issubclass(ACTIONS[st["do"]], Capture):
            keys = {k: v for k, v in st.items() if k not in ("do", "label", "expect")}
            captures.append(capture_spec({**keys, "start": {"kind": "event", "event": capture_event(st["name"])}},
                                         f"steps[{i}]", src))
    names = [c.name for c in captures]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ScenarioError(f"{src}: key 'capture': capture name {sorted(dup)[0]!r} used twice")
    name = safe_name(meta.name or (Path(src).name.removesuffix(".toml").removesuffix(".scenario")
                                   if src != "<dict>" else "scenario"))
    return Scenario(name, src, cfg, [dict(s) for s in steps], dict(expect), meta.description, captures)


def _trigger(table: Any, where: str, src: str) -> Trigger:
    if isinstance(table, Mapping) and "kind" not in table:
        raise ScenarioError(f"{src}: key '{where}.kind': required (one of {', '.join(TRIGGER_KINDS)})")
    return checked_dataclass(Trigger, table, where, src, ScenarioError)


def capture_spec(table: Any, where: str, src: str) -> CaptureSpec:
    """A ``[[capture]]`` table (or a capture step's keys) as a :class:`CaptureSpec`: its
    triggers first (tables of their own), then the spec's own keys and checks."""
    if not isinstance(table, Mapping):
        raise ScenarioError(f"{src}: key '{where}': must be a table, got {table!r}")
    for k in ("name", "start"):
        if k not in table:
            raise ScenarioError(f"{src}: key '{where}.{k}': required for a capture")
    spec = dict(table)
    for k in ("start", "stop"):
        if k in spec:
            spec[k] = _trigger(spec[k], f"{where}.{k}", src)
    sigs = spec.get("signals", ["*"])
    try:
        if isinstance(sigs, list) and all(isinstance(x, str) for x in sigs):
            bench_registry(extras=True, stream=True, excite=True).select([x for x in sigs if not x.startswith("plant.")] or "*")
    except SignalError as exc:
        raise ScenarioError(f"{src}: key '{where}.signals': {exc}") from None
    return checked_dataclass(CaptureSpec, spec, where, src, ScenarioError)


def _step_table(st: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in st.items() if k not in ("do", "expect")}


def default_label(action: str, index: int) -> str:
    return f"{action}#{index}"


def validate_step(st: Any, i: int, src: str, labels: dict[str, int]) -> Step:
    """Check one step table (action, keys, types, values, expectations, labels it refers to);
    its label goes into ``labels`` (label -> step index; a label used twice is refused).
    Returns the step it describes."""
    where = f"steps[{i}]"
    if not isinstance(st, dict):
        raise ScenarioError(f"{src}: key '{where}': must be a table")
    act = st.get("do")
    if act not in ACTIONS:
        raise ScenarioError(f"{src}: key '{where}.do': must be one of {', '.join(ACTIONS)}, got {act!r}")
    cls = ACTIONS[act]
    if "label" in st and not isinstance(st["label"], str):
        raise ScenarioError(f"{src}: key '{where}.label': must be a string, got {st['label']!r}")
    label = st.get("label", default_label(act, i))
    step = cls.from_table({**_step_table(st), "label": label}, where, src, ScenarioError)
    if "expect" in st:
        checked_dataclass(_StepExpect, st["expect"], f"{where}.expect", src, ScenarioError)
    for key in cls.refers_to:
        if getattr(step, key) not in labels:
            raise ScenarioError(f"{src}: key '{where}.{key}': no earlier step is labelled {getattr(step, key)!r}")
    if label in labels:
        raise ScenarioError(f"{src}: key '{where}.label': {label!r} is the label of steps[{labels[label]}] "
                            "already (labels name one step each)")
    labels[label] = i
    return step


def build_step(st: Mapping[str, Any], index: int, src: str = "<scenario>") -> ScenarioStep:
    """The runnable step of a checked step table (a new step object)."""
    act = st["do"]
    label = st.get("label", default_label(act, index))
    step = ACTIONS[act].from_table({**_step_table(st), "label": label}, f"steps[{index}]", src, ScenarioError)
    expect = dict(st.get("expect", {}))
    if isinstance(step, Inject) and "fault_within_ticks" in expect:
        step.hold_ticks = int(expect["fault_within_ticks"])  # stay until the fault may have come
    return ScenarioStep(index, label, step, expect)
