"""The ``drives`` backend on a bus file, run on the bench against the independent reference
CiA 402 slaves (tests/cia402_reference: another vendor's EDS, its own default PDO set remapped
by the bus file), on python-can's in-process ``virtual`` bus; and a drives recording through ``identify``."""

from __future__ import annotations

import cmath
import math
import struct
import uuid
from dataclasses import replace

import can
import numpy as np
import pytest

from cia402_reference import EDS_PATH, ReferenceDriveSet
from controller.robot import default_robot
from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.steps import Enable, MoveJoint, Wait
from hil.bench import BenchError
from hil.recorder import load_recording

IPR = 1 << 20  # the reference drive's increments per motor revolution (bus file)
POLARITY = [1, 1, -1, 1, -1, 1]


def bus_text(mode: str, extra: str = "", sync_ticks: int = 1) -> str:
    robot = default_robot()
    nodes = "".join(f"""
[[nodes]]
id = {i + 1}
gear_ratio = {float(r)!r}
polarity = {POLARITY[i]}
""" for i, r in enumerate(robot.reducer_ratio))
    return f"""
[master]
heartbeat_ms = 50
sync_period_ticks = {sync_ticks}
[can]
interface = "virtual"
[defaults]
eds = "{EDS_PATH.as_posix()}"
mode = "{mode}"
absolute_source = "0x6064"
increments_per_rev = {IPR}
heartbeat_producer_ms = 50
heartbeat_consumer_ms = 1000
identity = {{ device_type = 0x00020192 }}
{extra}
[[defaults.rpdo]]
number = 1
cob_id = "$NODEID+0x200"
transmission_type = 1
map = ["0x6040:00", "0x60FF:00"]
[[defaults.rpdo]]
number = 2
cob_id = "$NODEID+0x300"
transmission_type = 1
map = ["0x6040:00", "0x607A:00"]
[[defaults.tpdo]]
number = 1
cob_id = "$NODEID+0x180"
transmission_type = 1
map = ["0x6041:00", "0x6064:00", "0x603F:00"]
{nodes}"""


def start_increments(robot, q_rad) -> dict[int, int]:
    return {i + 1: round(POLARITY[i] * q * IPR * float(robot.reducer_ratio[i]) / (2 * math.pi))
            for i, q in enumerate(q_rad)}


@pytest.fixture
def rig(tmp_path):
    """(config factory(mode, **options), drive set factory); everything closed afterwards."""
    channel = f"p13c-{uuid.uuid4().hex[:8]}"
    made = []

    def config(mode="csv", sync_ticks=1, **opts):
        path = tmp_path / f"bus_{mode}_{sync_ticks}.toml"
        path.write_text(bus_text(mode, sync_ticks=sync_ticks))
        # the reference slaves step once per SYNC: lockstep is allowed for them
        o = {"bus": str(path), "can": {"interface": "virtual", "channel": channel},
             "lockstep_timeout_s": 2.0, "lockstep_on_real_drives": True, **opts}
        return replace(BenchConfig(), backend="drives", backend_options=o)

    def drives(q_rad):
        robot = default_robot()
        s = ReferenceDriveSet({"interface": "virtual", "channel": channel}, range(1, 7),
                              start_increments(robot, q_rad)).power_on()
        made.append(s)
        return s

    yield config, drives
    for s in made:
        s.close()


@pytest.mark.parametrize("mode", ["csv", "csp"])
def test_drives_backend_boots_the_reference_slaves_and_moves_the_joints(rig, mode):
    config, drives = rig
    robot = default_robot()
    q0 = np.asarray(robot.home) + np.radians([5, -3, 2, 10, -4, 7])
    ds = drives(q0)
    goal = q0 + np.radians([10, 5, -5, 20, 10, -15])
    with Bench(config(mode)) as b:
        b.power_on()
        # the absolute position came from 0x6064 through the bus file's scaling (one single-turn step)
        assert np.abs(b.controller.q - q0).max() < 2 * math.pi / (1 << robot.abs_single_turn_bits) / 50
        for nid in range(1, 7):  # remapped: the reference drive's own default set replaced
            assert [ds[nid].get(0x1A00, k) for k in range(4)] == [3, 0x60410010, 0x60640020, 0x603F0010]
            assert ds[nid].get(0x6060) == {"csv": 9, "csp": 8}[mode]
        res = b.run([Enable(), MoveJoint(q_goal=goal), Wait(0.3)])
        assert res.ok, res.message
        # the drive's own position counter (independent truth) is at the goal
        q_drive = np.array([ds[i + 1].get(0x6064) / (POLARITY[i] * IPR * float(robot.reducer_ratio[i]))
                            * 2 * math.pi for i in range(6)])
        tol = 1e-4 if mode == "csv" else 1e-6
        assert np.abs(q_drive - goal).max() < tol, np.degrees(q_drive - goal)
        # the controller's view: through the robot's own 10 000-count motor encoder (one count)
        count_rad = 2 * math.pi / (robot.incremental_counts_per_rev * np.asarray(robot.reducer_ratio))
        assert (np.abs(b.controller.q - q_drive) <= count_rad).all()
        # the DA code is still computed and recorded
        assert np.abs(b.recorder.column("joint1.da_code")).max() > 0


def test_drive_fault_emcy_text_reaches_the_fault_and_the_recording(rig, tmp_path):
    config, drives = rig
    robot = default_robot()
    ds = drives(robot.home)
    with Bench(config("csv")) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        ds[4].fault(0x2310)
        res = b.run([Wait(0.5)])
        assert not res.ok and "axis 4" in res.message, res.message
        assert "EMCY 0x2310 continuous over-current" in res.message, res.message
        files = b.write_recording(tmp_path, "rec")
        labels = [e.label for e in load_recording(files[0]).events]
        assert any("node 4: EMCY 0x2310" in lab for lab in labels), labels


def test_a_second_sync_producer_loses_the_link(rig):
    config, drives = rig
    robot = default_robot()
    drives(robot.home)
    cfg = config("csv")
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        with can.Bus(**cfg.backend_options["can"]) as other:
            other.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
            res = b.run([Wait(0.5)])
        assert not res.ok and "second SYNC producer" in res.message, res.message


def test_extended_frames_with_the_tpdo_ids_are_not_feedback(rig):
    config, drives = rig
    robot = default_robot()
    drives(robot.home)
    cfg = config("csv")
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        q = b.controller.q.copy()
        with can.Bus(**cfg.backend_options["can"]) as other:
            # a 29-bit frame numbered like node 2's TPDO1, claiming a fault and far-away position
            for _ in range(20):
                other.send(can.Message(arbitration_id=0x182, data=bytes([0x18, 0x02, 0, 0, 0, 0x40, 0x10, 0x23]),
                                       is_extended_id=True))
            res = b.run([Wait(0.1)])
        assert res.ok, res.message
        assert np.abs(b.controller.q - q).max() < 1e-6


def test_silent_drives_are_stale_feedback_in_real_time(rig):
    config, drives = rig
    robot = default_robot()
    ds = drives(robot.home)
    # a 5 ms period: six Python slaves in this process keep up on a loaded machine
    cfg = replace(config("csv", tpdo_timeout_cycles=20, allow_overload=True), realtime=True, period_s=0.005)
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        ds.network.unsubscribe(0x080)  # the drives stop answering SYNC
        res = b.run([Wait(1.0)])
        assert not res.ok and "stale" in res.message, res.message


def test_bus_file_gear_must_match_the_robot(rig, tmp_path):
    config, drives = rig
    cfg = config("csv")
    path = tmp_path / "bad.toml"
    path.write_text(bus_text("csv").replace("gear_ratio = 81.0", "gear_ratio = 80.0", 1))
    with pytest.raises(BenchError, match="gear_ratio = 80"):
        with Bench(replace(cfg, backend_options={**cfg.backend_options, "bus": str(path)})):
            pass


class Accelerometer:
    """A sensor node outside the bus file: answers every SYNC with x, y, z in TPDO1..3 (REAL64)."""

    def __init__(self, channel: str, node_id: int = 7) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.node_id = node_id
        self.syncs = 0
        self.answering = True
        self.notifier = can.Notifier(self.bus, [self._on], timeout=0.05)

    def _on(self, msg: can.Message) -> None:
        if msg.arbitration_id != 0x080 or msg.is_extended_id or not self.answering:
            return
        self.syncs += 1
        for j, base in enumerate((0x180, 0x280, 0x380)):
            value = (self.syncs, -9.81, 0.5)[j]
            self.bus.send(can.Message(arbitration_id=base + self.node_id, data=struct.pack("<d", value),
                                      is_extended_id=False))

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


def test_accelerometer_node_is_part_of_each_cycle(rig):
    config, drives = rig
    robot = default_robot()
    drives(robot.home)
    cfg = config("csv", accel_node=7, tpdo_timeout_cycles=3, lockstep_timeout_s=0.5)
    acc = Accelerometer(cfg.backend_options["can"]["channel"])
    try:
        with Bench(cfg) as b:
            b.power_on()
            assert b.run([Enable(), Wait(0.05)]).ok
            # lockstep: each tick reads the answer to the previous tick's SYNC, none skipped or repeated
            x = b.recorder.column("tool.accel_x_m_s2")
            assert x[-1] == acc.syncs - 1 and np.all(np.diff(x[-20:]) == 1.0)
            assert b.recorder.column("tool.accel_y_m_s2")[-1] == -9.81
            acc.answering = False
            res = b.run([Wait(0.5)])
            assert not res.ok and "node(s) [7]" in res.message, res.message
    finally:
        acc.close()


def test_the_drives_backend_refuses_to_run_without_a_bus_file():
    from hil.bench_config import BenchFileError

    cfg = replace(BenchConfig(), backend="drives", backend_options={"can": {"interface": "virtual", "channel": "x"}})
    with pytest.raises(BenchFileError, match="needs a bus file"):
        Bench(cfg)


def test_real_drives_are_refused_in_virtual_time_unless_the_bench_says_they_follow_sync(rig):
    """Real drives run on their own clock: virtual time (SYNCs as fast as they answer) is
    refused with the reason, before anything moves; lockstep_on_real_drives = true allows it."""
    config, drives = rig
    cfg = config("csv", lockstep_on_real_drives=False)
    assert not cfg.realtime
    with pytest.raises(BenchError, match="drives backend runs in real time.*lockstep_on_real_drives = true"):
        Bench(cfg).open()


# SYNC (55 bits) + 12 RPDOs of 6 bytes (115 bits: RPDO1 0x60FF and RPDO2 0x607A per node) + 6 TPDOs
# of 8 bytes (135 bits), worst-case stuffing (hil/transport/busload.py)
DRIVES_CYCLE_BITS = 55 + 12 * 115 + 6 * 135


def test_the_drives_bus_load_uses_the_bus_files_sync_period_and_runs_in_real_time(rig):
    config, drives = rig
    ds = drives(default_robot().home)
    # every 2 ms at 1 ms: 2245 bits in 2 ms = 112 %, refused in real time, named so
    cfg = replace(config("csv", sync_ticks=2, lockstep_on_real_drives=False), realtime=True)
    with pytest.raises(BenchError, match="19 frames every 2 ms .*sync_period_ticks = 2.* 112 %"):
        Bench(cfg).open()
    # a 2.5 ms period (six Python slaves in this process, a loaded machine): SYNC every 5 ms, 45 %
    cfg = replace(config("csv", sync_ticks=2, lockstep_on_real_drives=False, tpdo_timeout_cycles=20),
                  realtime=True, period_s=0.0025)
    with Bench(cfg) as b:
        bl = b.backend.bus_load
        assert bl.cycle_s == pytest.approx(5e-3) and bl.bits_per_cycle == DRIVES_CYCLE_BITS and bl.fits
        b.power_on()
        res = b.run([Enable(), Wait(0.1)])
        assert res.ok, res.message
        m = b.backend.client.master
        assert m.syncs == (m.tick + 1) // 2 and m.syncs > 0
        assert ds[1].syncs > 0


def test_real_drives_offer_only_faults_a_real_bus_can_have(rig):
    """The emulator's own faults (its process killed, its plant failing) are refused on real
    drives before anything is armed; the bus and drive faults are offered."""
    from hil.faults import FaultError

    config, drives = rig
    drives(default_robot().home)
    with Bench(config("csv")) as b:
        b.power_on()
        offered = set(b.backend.supported_faults)
        assert offered == {"can_drop", "can_delay", "serial_checksum", "drive_fault"}
        for name in ("cabinet_kill", "plant_error"):
            with pytest.raises(FaultError, match=f"fault '{name}' needs a backend that can produce it"):
                b.inject(name)
        assert not b.faults


class ResonatorAccelerometer(Accelerometer):
    """A sensor node whose x axis is a known mode: on each SYNC it steps the discrete resonator
    with poles ``exp(s·dt)``, ``s = ω(−ζ ± j√(1−ζ²))``, driven by the target velocity node 2's
    last RPDO1 carried (y: −0.3·x, z: gravity)."""

    def __init__(self, channel: str, f_hz: float, zeta: float, dt: float) -> None:
        w = 2 * math.pi * f_hz
        z = cmath.exp(complex(-zeta * w, w * math.sqrt(1 - zeta * zeta)) * dt)
        self.a1, self.a2 = 2 * z.real, -abs(z) ** 2
        self.v, self.y1, self.y2 = 0.0, 0.0, 0.0
        super().__init__(channel)

    def _on(self, msg: can.Message) -> None:
        if msg.arbitration_id == 0x202 and not msg.is_extended_id:
            self.v = struct.unpack_from("<Hi", msg.data)[1] * 1e-6
            return
        if msg.arbitration_id != 0x080 or msg.is_extended_id:
            return
        self.syncs += 1
        y = self.a1 * self.y1 + self.a2 * self.y2 + self.v
        self.y2, self.y1 = self.y1, y
        for base, value in zip((0x180, 0x280, 0x380), (y, -0.3 * y, -9.81)):
            self.bus.send(can.Message(arbitration_id=base + self.node_id, data=struct.pack("<d", value),
                                      is_extended_id=False))


@pytest.mark.slow
def test_a_drives_recording_is_identified_like_a_bench_recording(rig, tmp_path):
    """A chirp on joint 2 through the drives backend, recorded and given to identify as it is:
    the mode of the sensor node (12 Hz, zeta 0.03, its own noise-free resonator) comes back within
    0.1 % in frequency and 1 % in damping, and with no plant torque recorded no saturation is claimed."""
    from controller.excitation import ExcitationSpec
    from hil.excite_step import Excite
    from hil.identify import identify

    config, drives = rig
    robot = default_robot()
    drives(robot.home)
    cfg = config("csv", accel_node=7, tpdo_timeout_cycles=3)
    acc = ResonatorAccelerometer(cfg.backend_options["can"]["channel"], 12.0, 0.03, cfg.period_s)
    try:
        with Bench(cfg, excite=True) as b:
            b.power_on()
            spec = ExcitationSpec(joint=2, amplitude_deg=0.1, f0_hz=4.0, f1_hz=30.0, duration_s=3.0)
            res = b.run([Enable(), Wait(0.2), Excite(spec), Wait(2.5)])
            assert res.ok, res.message
            mf4 = next(p for p in b.write_recording(tmp_path, "drives") if p.suffix == ".mf4")
    finally:
        acc.close()
    rec = load_recording(mf4)
    assert rec.metadata["backend"] == "drives" and "plant.drive2.torque_ratio" not in rec.signals
    out = identify(rec)
    (win,) = out["windows"]
    assert win["joint"] == 2 and win["saturated_s"] == {}
    near = min(out["modes"], key=lambda m: abs(m["f_hz"] - 12.0))
    assert near["f_hz"] == pytest.approx(12.0, rel=1e-3) and near["zeta"] == pytest.approx(0.03, rel=0.01), out["modes"]
