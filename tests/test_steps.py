"""The step vocabulary (hil.steps), the one table checker (controller.checks.checked_dataclass),
the event stream (hil.events), parameters without the bench, and the row bound by name."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import pytest

from controller.checks import checked_dataclass, number, one_of
from controller.errors import UserError
from controller.position_loop import PositionLoop, PositionLoopConfig
from hil.events import EventStream
from hil.scenario import ScenarioError, ScenarioRunner, scenario_from_dict
from hil.steps import ACTIONS, Enable, MoveJoint, Step, StepError, Wait


class _FileError(UserError):
    pass


@dataclass(frozen=True)
class _Table:
    gain: float = 1.0
    names: tuple[str, ...] = ()
    mode: str | None = None

    def __post_init__(self):
        number(self.gain, "gain", 0.0, 10.0, "1/s")
        if self.mode == "both" and not self.names:
            raise ValueError("needs names for mode 'both'")


@dataclass(frozen=True)
class _Needs:
    kind: str
    size: int = 1

    def __post_init__(self):
        one_of(self.kind, "kind", ("small", "large"), error=ValueError)


# ------------------------------------------------------------------ checked_dataclass
def test_checked_dataclass_builds_and_names_the_key_in_one_line():
    assert checked_dataclass(_Table, {"gain": 2, "names": ["a", "b"]}, "t", "f.toml", _FileError) == \
        _Table(gain=2, names=("a", "b"))
    cases = [({"gian": 1.0}, "f.toml: key 't.gian': unknown key (did you mean 'gain'?) (known: gain, mode, names)"),
             ({"gain": "fast"}, "f.toml: key 't.gain': must be a number, got 'fast'"),
             ({"names": [1, 2]}, "f.toml: key 't.names': must be a list of strings, got [1, 2]"),
             ({"gain": 11.0}, "f.toml: key 't.gain': must be a finite number in [0, 10] 1/s, got 11.0"),
             ({"mode": "both"}, "f.toml: table 't': needs names for mode 'both'")]
    for table, msg in cases:
        with pytest.raises(_FileError) as ei:
            checked_dataclass(_Table, table, "t", "f.toml", _FileError)
        assert str(ei.value) == msg
    with pytest.raises(_FileError, match=r"^f.toml: key 'gain': must be a finite"):  # top level: no prefix
        checked_dataclass(_Table, {"gain": float("nan")}, "", "f.toml", _FileError)
    with pytest.raises(_FileError, match="key 't': must be a table"):
        checked_dataclass(_Table, [1], "t", "f.toml", _FileError)
    with pytest.raises(_FileError, match=r"key 't.names': unknown key .*\(known: gain\)"):  # only these keys
        checked_dataclass(_Table, {"names": []}, "t", "f.toml", _FileError, keys=("gain",))
    # a field without a default must be given; one_of names the options and the closest one
    with pytest.raises(_FileError) as ei:
        checked_dataclass(_Needs, {"size": 2}, "t", "f.toml", _FileError)
    assert str(ei.value) == "f.toml: key 't.kind': required"
    with pytest.raises(_FileError) as ei:
        checked_dataclass(_Needs, {"kind": "smal"}, "t", "f.toml", _FileError)
    assert str(ei.value) == "f.toml: key 't.kind': must be one of 'small', 'large', got 'smal' (did you mean 'small'?)"
    assert checked_dataclass(_Needs, {"kind": "large"}, "", "f.toml", _FileError) == _Needs("large")


# ------------------------------------------------------------------ the step classes are the schema
def test_actions_are_the_step_classes_and_each_is_its_own_schema():
    assert {"enable", "disable", "home", "move_joint", "move_linear", "jog", "wait", "stop", "mark", "inject",
            "reset_fault", "set_param", "compare", "capture"} <= set(ACTIONS)
    for name, cls in ACTIONS.items():
        assert issubclass(cls, Step) and cls.action == name
        assert set(cls.required) <= set(cls.table_keys) and "label" in cls.keys()
    step = ACTIONS["move_joint"].from_table({"by_deg": [1, 0, 0, 0, 0, 0], "settle_s": 0.5, "label": "m"},
                                            "steps[2]", "s.toml", ScenarioError)
    assert isinstance(step, MoveJoint) and step.by_deg == (1, 0, 0, 0, 0, 0) and step.label == "m"
    with pytest.raises(ScenarioError, match=r"^s.toml: key 'steps\[2\].q_goal': unknown key"):
        ACTIONS["move_joint"].from_table({"q_goal": [0] * 6}, "steps[2]", "s.toml", ScenarioError)  # Python only
    with pytest.raises(ScenarioError, match=r"^s.toml: key 'steps\[2\].seconds': required for wait$"):
        ACTIONS["wait"].from_table({}, "steps[2]", "s.toml", ScenarioError)
    with pytest.raises(StepError, match="seconds must be a finite number"):  # Python: the same checks
        Wait(seconds=float("inf"))
    with pytest.raises(StepError, match="give exactly one of"):
        MoveJoint(q_goal=[0.0] * 6, by_deg=(1.0,) * 6)
    assert Enable().label == "enable" and Enable(label="on").label == "on"


def test_a_label_used_twice_is_refused_naming_the_key():
    with pytest.raises(ScenarioError) as ei:
        scenario_from_dict({"steps": [{"do": "enable", "label": "go"}, {"do": "wait", "seconds": 0.1},
                                      {"do": "wait", "seconds": 0.1, "label": "go"}]}, "d.scenario.toml")
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith("d.scenario.toml: key 'steps[2].label': 'go' is the label of steps[0]")
    with pytest.raises(ScenarioError, match=r"steps\[1\].label': 'wait#0'"):  # a default label counts too
        scenario_from_dict({"steps": [{"do": "wait", "seconds": 0.1},
                                      {"do": "wait", "seconds": 0.1, "label": "wait#0"}]}, "d.toml")


def test_a_new_action_is_one_class_and_scenarios_run_it(bench):
    """A Step subclass with ``action`` is at once a scenario action with its own schema."""

    @dataclass
    class Blink(Step):
        """Mark ``times`` events, one per tick."""

        times: int = 1

        action = "test_blink"
        table_keys = ("times",)
        required = ("times",)

        def __post_init__(self):
            super().__post_init__()
            if not 1 <= self.times <= 5:
                raise StepError(f"times: 1 to 5, got {self.times}")

        def start(self, bench):
            self.n = 0

        def poll(self, bench):
            self.n += 1
            bench.mark(f"blink {self.n}")
            return self.n >= self.times

    try:
        with pytest.raises(ScenarioError, match=r"key 'steps\[0\].times': 1 to 5, got 9"):
            scenario_from_dict({"steps": [{"do": "test_blink", "times": 9}]}, "b.toml")
        sc = scenario_from_dict({"steps": [{"do": "test_blink", "times": 3, "label": "b"}]}, "b.toml")
        runner = ScenarioRunner(sc, log=None)
        [res] = runner.execute(bench, sc.steps)
        assert res.ok and res.label == "b" and res.last_tick - res.first_tick == 2
        labels = [e.label for e in bench.recorder.events]
        assert [x for x in labels if x.startswith("blink")] == ["blink 1", "blink 2", "blink 3"]
    finally:
        ACTIONS.pop("test_blink")


# ------------------------------------------------------------------ the event stream
def test_event_stream_gives_every_event_once_to_each_consumer_across_threads():
    s = EventStream()
    heard: list[tuple[int, str]] = []
    s.listen(lambda tick, text: heard.append((tick, text)))
    sub = s.subscribe()
    taken: list = []
    done = threading.Event()

    def reader():
        while not done.is_set():
            taken.extend(sub.take())
        taken.extend(sub.take())

    def writer(w):
        for i in range(2000):
            s.put(i, f"w{w} {i}")

    r = threading.Thread(target=reader)
    r.start()
    ws = [threading.Thread(target=writer, args=(w,)) for w in range(4)]
    for w in ws:
        w.start()
    own = [(k, f"ctl {k}") for k in range(500)]
    s.drain(own)  # a producer's list: moved into the stream
    for w in ws:
        w.join()
    done.set()
    r.join()
    want = {f"w{w} {i}" for w in range(4) for i in range(2000)} | {f"ctl {k}" for k in range(500)}
    assert own == [] and len(s) == len(want)
    for got in (heard, taken):
        texts = [t for _, t in got]
        assert len(texts) == len(want) and set(texts) == want
    assert [t for _, t in heard] == [t for _, t in taken]  # the same order to both
    assert s.subscribe().take() == []  # a new reader starts at the end
    assert s._log == []  # every reader took everything: nothing is kept
    quiet = EventStream()  # no subscription: the listeners hear it, nothing is kept
    quiet.listen(lambda tick, text: None)
    for i in range(100):
        quiet.put(i, "x")
    assert len(quiet) == 100 and quiet._log == []


# ------------------------------------------------------------------ parameters own their state
def test_position_loop_reconfigure_is_what_the_next_step_uses(robot):
    a, b = PositionLoop(robot), PositionLoop(robot, PositionLoopConfig(kp_1_s=(80.0,) * 6))
    a.reconfigure(PositionLoopConfig(kp_1_s=(80.0,) * 6))
    q_set, qd, q = robot.home + 0.01, np.full(6, 0.1), robot.home.copy()
    assert np.array_equal(a.step(q_set, qd, q), b.step(q_set, qd, q))
    with pytest.raises(TypeError):
        a.reconfigure({"kp_1_s": (1.0,) * 6})


def test_params_tune_the_objects_given_without_a_bench(robot):
    from controller.task import Controller
    from hil.params import bench_params
    from hil.signals import bench_registry

    class Rec:  # what record.signals needs of a recorder
        registry = bench_registry(extras=True)
        started = False
        selection = None

    ctl, rec = Controller(robot, 1e-3), Rec()
    reg = bench_params(ctl, robot, rec)
    reg.request("position_loop.kp_1_s.j2", 55.0)
    reg.request("motion.joint.speed_scale", 0.2)
    reg.request("record.signals", "joint*.q_rad")
    assert ctl.loop.config.kp_1_s[1] == 40.0 and reg.defaults.joint_speed_scale == 0.5  # queued only
    events: list = []
    reg.apply_pending(7, lambda tick, text: events.append((tick, text)))
    assert ctl.loop.config.kp_1_s[1] == 55.0 and reg.defaults.joint_speed_scale == 0.2
    assert rec.selection.names == tuple(f"joint{i}.q_rad" for i in range(1, 7))
    assert [t for t, _ in events] == [7, 7, 7] and events[0][1] == "param position_loop.kp_1_s.j2 40 → 55"


# ------------------------------------------------------------------ the row by name
def test_the_row_is_bound_by_name(bench):
    from hil.bench import _row_columns
    from hil.signals import Registry, SignalError, bench_registry

    reg = bench.registry
    cols = _row_columns(reg, bench.backend.monitor_signals)
    assert reg.names[cols[0]] == "loop.t_s" and reg.names[cols[-1]] == "loop.work_s"
    assert "joint1.excitation_rad" not in reg.names  # only a bench made with excite=True records it
    assert reg.names[cols[2]] == tuple(f"joint{i}.q_set_rad" for i in range(1, 7))
    assert reg.names[cols[10]] == tuple(n for n in reg.names if n.startswith("plant."))
    shuffled = Registry(tuple(reversed(bench_registry(extras=True).signals)))
    with pytest.raises(SignalError, match="not adjacent"):  # a registry in another order is not bound by offset
        _row_columns(shuffled, ())
    assert bench.run([Enable(), MoveJoint(by_deg=(5.0, -3.0, 2.0, 0, 0, 1.0)), Wait(0.01)]).ok
    rec = bench.recorder.recording()
    for i in range(1, 7):  # the last tick's values, found under their names in the recording
        assert rec.column(f"joint{i}.q_rad")[-1] == bench.controller.q[i - 1]
        assert rec.column(f"joint{i}.q_set_rad")[-1] == bench.controller.q_set[i - 1]
        assert rec.column(f"joint{i}.follow_err_rad")[-1] == bench.controller.q_set[i - 1] - bench.controller.q[i - 1]
