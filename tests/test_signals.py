"""The signal registry: one naming scheme, selection by name and glob, per-group decimation."""

import numpy as np
import pytest

from hil.backends.fmu import FmuBackend
from hil.signals import Registry, Signal, SignalError, bench_registry

MONITOR_SIGNALS = FmuBackend.monitor_signals


def test_bench_registry_matches_the_bench_row_layout():
    reg = bench_registry(MONITOR_SIGNALS)
    # today's row: t, source, 7 blocks of 6 joint values, 3 accelerations, the monitor signals
    assert len(reg) == 2 + 7 * 6 + 3 + len(MONITOR_SIGNALS)
    assert reg.index("loop.t_s") == 0 and reg.index("ctl.source") == 1
    assert reg.names[2:8] == tuple(f"joint{i}.q_set_rad" for i in range(1, 7))
    assert reg.names[14:20] == tuple(f"joint{i}.q_rad" for i in range(1, 7))
    assert reg.names[32:38] == tuple(f"drive{i}.status" for i in range(1, 7))
    assert reg.names[44:47] == ("tool.accel_x_m_s2", "tool.accel_y_m_s2", "tool.accel_z_m_s2")
    assert reg.names[47:] == tuple(n for n, _ in MONITOR_SIGNALS)
    assert reg["plant.joint3.link_rad"].unit == "rad"
    assert set(reg.groups) == {"loop", "ctl", "joint", "drive", "tool", "plant"}
    assert all(s.description for s in reg)
    extra = bench_registry(MONITOR_SIGNALS, extras=True)
    assert extra.names[: len(reg)] == reg.names
    assert {"loop.lateness_s", "loop.work_s", "joint6.follow_err_rad"} <= set(extra.names)


def test_the_fmu_backends_monitor_signals_are_named_in_the_scheme():
    names = [n for n, _ in MONITOR_SIGNALS]
    assert names == ([f"plant.joint{i}.link_rad" for i in range(1, 7)] + [f"plant.tcp.{a}_m" for a in "xyz"]
                     + [f"plant.drive{i}.torque_ratio" for i in range(1, 7)])
    with pytest.raises(SignalError, match="owner.quantity"):  # a name outside the scheme is refused
        bench_registry((("Q1", "rad"),))


def test_glob_and_exact_selection_in_registry_order():
    reg = bench_registry(MONITOR_SIGNALS)
    sel = reg.select(["tool.accel_z_m_s2", "joint*.q_rad", "joint1.q_rad"])
    assert sel.names == tuple(f"joint{i}.q_rad" for i in range(1, 7)) + ("tool.accel_z_m_s2",)
    assert list(sel.columns) == [reg.index(n) for n in sel.names]
    assert reg.select("plant.*").names == tuple(n for n, _ in MONITOR_SIGNALS)
    assert len(reg.select().signals) == len(reg)


def test_unknown_names_are_clear_errors():
    reg = bench_registry()
    with pytest.raises(SignalError, match=r"unknown signal 'joint1.q_ra'.*did you mean 'joint1.q_rad'"):
        reg.select(["joint1.q_ra"])
    with pytest.raises(SignalError, match="matches no signal"):
        reg.select(["nothing.*"])
    with pytest.raises(SignalError, match="unknown group 'joints'.*did you mean 'joint'"):
        reg.select("*", decimation={"joints": 2})
    with pytest.raises(SignalError, match="integer >= 1"):
        reg.select("*", decimation={"joint": 0})
    with pytest.raises(SignalError, match="registered twice"):
        Registry((Signal("a.b", "", "x"), Signal("a.b", "", "y")))
    with pytest.raises(SignalError, match="owner.quantity"):
        Signal("q1", "rad", "old name")
    with pytest.raises(SignalError, match="dtype"):
        Signal("a.b", "", "x", dtype="float")


def test_decimation_is_per_group():
    reg = bench_registry(MONITOR_SIGNALS)
    sel = reg.select(["joint1.*", "plant.*", "loop.t_s"], decimation={"plant": 10, "loop": 1})
    dec = dict(zip(sel.names, sel.decimation))
    assert dec["joint1.q_rad"] == 1 and dec["loop.t_s"] == 1
    assert all(dec[n] == 10 for n in sel.names if n.startswith("plant."))
    rates = sel.by_rate()
    assert list(rates) == [1, 10]
    assert [sel.names[i] for i in rates[10]] == list(reg.select("plant.*").names)


def test_group_defaults_to_the_owner_without_index():
    assert Signal("joint12.q_rad", "rad", "x").group == "joint"
    assert Signal("plant.joint1.link_rad", "rad", "x").group == "plant"
    assert Signal("a.b", "", "x", group="custom").group == "custom"
    assert "joint1.q_rad" in bench_registry().describe()
    assert np.dtype(bench_registry()["drive1.status"].dtype) == np.uint16
