"""Golden vectors for what both ends of the cabinet link share, written from the specifications
(CiA 301 / CiA 402, the RS232 frame, the encoder data sheet values of the robot file) rather
than from the code: literal bytes, words and codes. Plus the dependency direction the wire
package exists for."""

import ast
import math
from dataclasses import fields
from pathlib import Path

import pytest

from controller.feedback import Feedback
from controller.frames import AbsolutePosition
from controller.robot import default_robot
from hil.emulator.encoders import AbsoluteEncoder, IncrementalEncoder
from hil.wire import canopen_frames as F
from hil.wire import cia402, rs232

TURN = 2 * math.pi
ROOT = Path(__file__).resolve().parent.parent


def st_angle(turns: int, count: int, bits: int = 17) -> float:
    """A motor angle (rad) half a count past ``count`` in turn ``turns`` (clear of the count edges)."""
    return TURN * (turns + (count + 0.5) / 2**bits)


# ---------------------------------------------------------------------------- absolute encoder
ABSOLUTE = [  # (motor angle rad, (multi-turn, single-turn)) of a 17-bit single-turn, 16-bit multi-turn encoder
    (0.0, (0, 0)),
    (st_angle(0, 0), (0, 0)),
    (st_angle(0, 1), (0, 1)),
    (st_angle(1, 32768), (1, 32768)),
    (-1e-9, (-1, 131071)),  # just below zero: the last count of turn -1
    (-0.25 * TURN, (-1, 98304)),
    (st_angle(-3, 100), (-3, 100)),
    (st_angle(2, 0x012345), (2, 74565)),
    (st_angle(32767, 131071), (32767, 131071)),  # the last count before the multi-turn register wraps
    (st_angle(32768, 0), (-32768, 0)),  # ... and the first after it
    (st_angle(-32768, 0), (-32768, 0)),
    (st_angle(-32769, 0), (32767, 0)),
]


@pytest.mark.parametrize("angle,words", ABSOLUTE)
def test_absolute_encoder_words(angle, words):
    assert AbsoluteEncoder(single_turn_bits=17, multi_turn_bits=16).words(angle) == words


def test_controller_decodes_the_absolute_words_to_within_one_count_below():
    robot = default_robot()
    enc = AbsoluteEncoder(robot.abs_single_turn_bits, robot.abs_multi_turn_bits)
    count_rad = TURN / 2**17
    for angle in (-1234.56789, -TURN * 0.25, -1e-9, 0.0, 3e-7, 1.0, 987.654321, TURN * 30000.3):
        fb = Feedback(robot)
        fb.power_on([AbsolutePosition(*enc.words(angle))] * 6, [0] * 6)
        assert 0.0 <= angle - fb.motor_angle(0) < count_rad * (1 + 1e-6), angle


# ---------------------------------------------------------------------------- RS232
RS232_RESPONSES = [  # (axis, angle, literal response frame)
    (3, -1e-9, "02 50 03 ff ff 01 ff ff 00 52 03"),
    (1, st_angle(2, 0x012345), "02 50 01 00 02 01 23 45 00 34 03"),
    (6, st_angle(-32768, 0), "02 50 06 80 00 00 00 00 00 d6 03"),
]


@pytest.mark.parametrize("axis,angle,frame", RS232_RESPONSES)
def test_rs232_response_bytes_for_an_angle(axis, angle, frame):
    words = AbsoluteEncoder(17, 16).words(angle)
    assert rs232.encode_response(axis, *words) == bytes.fromhex(frame)
    assert rs232.decode_response(bytes.fromhex(frame)) == (axis, *words, 0)


def test_rs232_request_and_error_frames():
    assert rs232.encode_request(1) == bytes.fromhex("02 41 01 40 03")
    assert rs232.encode_request(4) == bytes.fromhex("02 41 04 45 03")
    assert rs232.decode_request(bytes.fromhex("02 41 06 47 03")) == 6
    assert rs232.encode_response(9, 0, 0, status=1) == bytes.fromhex("02 50 09 00 00 00 00 00 01 58 03")
    with pytest.raises(rs232.FrameError, match="checksum"):
        rs232.decode_request(bytes.fromhex("02 41 04 44 03"))
    with pytest.raises(rs232.FrameError, match="bad response"):
        rs232.decode_response(bytes.fromhex("02 50 03 ff ff 01 ff ff 00 52"))


def test_cabinet_rs232_responder_sends_the_literal_bytes_over_a_pty():
    import serial

    from hil.emulator.rs232_responder import PtyResponder

    enc = AbsoluteEncoder(17, 16)
    angles = {axis: angle for axis, angle, _ in RS232_RESPONSES}
    resp = PtyResponder(lambda axis: enc.words(angles[axis]) if axis in angles else None, pace=False).start()
    try:
        with serial.Serial(resp.port, baudrate=115200, timeout=2.0) as ser:
            for axis, _, frame in RS232_RESPONSES + [(9, None, "02 50 09 00 00 00 00 00 01 58 03")]:
                ser.write(bytes((0x02, 0x41, axis, 0x41 ^ axis, 0x03)))
                assert ser.read(11) == bytes.fromhex(frame)
    finally:
        resp.close()


# ---------------------------------------------------------------------------- incremental counter
INCREMENTAL = [  # (offset, motor angle rad, counter) of a 10 000 counts/rev, 32-bit counter
    (0, 0.0, 0),
    (0, TURN * 0.5 / 10000, 0),
    (0, TURN * 1.5 / 10000, 1),
    (0, -TURN * 0.5 / 10000, 4294967295),  # one count below zero wraps to 2**32 - 1
    (0, TURN * (1 + 0.5 / 10000), 10000),
    (0, -TURN * (1 + 0.5 / 10000), 4294957295),
    (2**32 - 3, 0.0, 4294967293),
    (2**32 - 3, TURN * 5.5 / 10000, 2),  # five counts up crosses the wrap
    (2**32 - 40_000, TURN * (1000 + 0.5 / 10000), 9960000),
]


@pytest.mark.parametrize("offset,angle,count", INCREMENTAL)
def test_incremental_counter(offset, angle, count):
    assert IncrementalEncoder(counts_per_rev=10_000, counter_bits=32, offset=offset).count(angle) == count


def test_controller_counts_across_the_32_bit_wrap():
    robot = default_robot()
    fb = Feedback(robot)
    fb.power_on([AbsolutePosition(0, 0)] * 6, [4294967293] * 6)
    count_rad = TURN / 10000
    for counts, expected in (([2] * 6, 5), ([4294967290] * 6, -3), ([4294967295] * 6, 2), ([9] * 6, 12)):
        fb.step(counts)
        assert fb.motor_angle(0) == pytest.approx(expected * count_rad, abs=1e-12), counts


def test_fmu_backend_encoders_are_the_robot_files():
    from hil.backends.fmu import FmuBackend
    from hil.emulator.plant_host import PlantOptions

    b = FmuBackend(default_robot(), 1e-3, PlantOptions(counter_offset=7)).plant
    assert b.absolute_encoder == AbsoluteEncoder(single_turn_bits=17, multi_turn_bits=16)
    assert b.incremental_encoder == IncrementalEncoder(counts_per_rev=10_000, counter_bits=32, offset=7)


# ---------------------------------------------------------------------------- CiA 402
STATUSWORDS = [  # literal statusword → state (CiA 402 state table)
    (0x0000, "NOT_READY_TO_SWITCH_ON"),
    (0x0250, "SWITCH_ON_DISABLED"),
    (0x0270, "SWITCH_ON_DISABLED"),  # bit 5 is not part of this state's pattern
    (0x0231, "READY_TO_SWITCH_ON"),
    (0x0233, "SWITCHED_ON"),
    (0x0237, "OPERATION_ENABLED"),
    (0x0637, "OPERATION_ENABLED"),  # target reached (bit 10) set
    (0x0217, "QUICK_STOP_ACTIVE"),
    (0x021F, "FAULT_REACTION_ACTIVE"),
    (0x0208, "FAULT"),
    (0x0218, "FAULT"),
    (0x0238, "FAULT"),
]


@pytest.mark.parametrize("sw,state", STATUSWORDS)
def test_statusword_state_table(sw, state):
    assert cia402.state_from_statusword(sw) is cia402.State[state]


CONTROLWORDS = [  # literal controlword → command (CiA 402 command table)
    (0x0006, "SHUTDOWN"), (0x000E, "SHUTDOWN"), (0x0007, "SWITCH_ON"), (0x000F, "ENABLE_OPERATION"),
    (0x0000, "DISABLE_VOLTAGE"), (0x000D, "DISABLE_VOLTAGE"), (0x0002, "QUICK_STOP"), (0x000B, "QUICK_STOP"),
    (0x0080, "FAULT_RESET"), (0x0086, "FAULT_RESET"),
]


@pytest.mark.parametrize("cw,command", CONTROLWORDS)
def test_controlword_command_table(cw, command):
    assert cia402.command_of(cw) is cia402.Command[command]


def test_command_values_a_master_sends():
    C = cia402.Command
    assert (C.SHUTDOWN, C.SWITCH_ON, C.ENABLE_OPERATION, C.DISABLE_VOLTAGE, C.QUICK_STOP, C.FAULT_RESET) == (
        0x06, 0x07, 0x0F, 0x00, 0x02, 0x80)


def _analog_drive(quick_stop_cycles=200):
    from hil.emulator.cia402_drive import DriveEmulator

    d = DriveEmulator(1, quick_stop_cycles=quick_stop_cycles)
    d.set_mode(-1)  # the manufacturer-specific analog velocity mode (cabinet_analog.bus.toml)
    return d


def test_emulated_drive_statuswords_through_the_state_machine():
    d = _analog_drive(quick_stop_cycles=2)
    seen = [d.statusword]
    d.update(1, 0, 1e-3)  # the plant's drive is ready
    seen.append(d.statusword)
    for cw in (0x06, 0x07, 0x0F, 0x02):
        d.set_controlword(cw)
        seen.append(d.statusword)
    assert seen == [0x0000, 0x0250, 0x0231, 0x0233, 0x0237, 0x0217]
    assert d.enable and d.zero_command
    d.update(2, 0, 1e-3)
    d.update(2, 0, 1e-3)  # the quick stop held zero speed for its two cycles
    assert d.statusword == 0x0250
    for cw, sw in ((0x06, 0x0231), (0x0F, 0x0237), (0x07, 0x0233), (0x0F, 0x0237), (0x00, 0x0250)):
        d.set_controlword(cw)
        assert d.statusword == sw, hex(cw)
    d.set_controlword(0x06)
    d.set_controlword(0x0F)
    d.forced_fault = 0x8400
    d.update(2, 0, 1e-3)  # the same state machine as every mode: FAULT REACTION ACTIVE, then FAULT
    assert (d.statusword, d.error_code, d.new_fault) == (0x021F, 0x8400, True)
    d.step(1e-3)
    assert d.statusword == 0x0218
    d.set_controlword(0x80)  # the fault is still there: stays in FAULT
    d.forced_fault = 0
    d.update(2, 0, 1e-3)
    d.set_controlword(0x80)  # bit 7 held, no rising edge
    assert d.statusword == 0x0218
    d.set_controlword(0x00)
    d.set_controlword(0x80)  # rising edge
    assert (d.statusword, d.error_code) == (0x0250, 0)
    # quick stop before operation: straight to SWITCH ON DISABLED (CiA 402 transitions 7 and 10)
    for path in ([0x06], [0x06, 0x07]):
        for cw in path:
            d.set_controlword(cw)
        d.set_controlword(0x02)
        assert d.statusword == 0x0250 and not d.enable


def test_emulated_drive_error_codes_of_the_plant_fault_codes():
    for plant_status, code in ((11, 0x8400), (12, 0x2310), (13, 0x8611), (10, 0x1000), (17, 0x1000)):
        d = _analog_drive()
        faults = []
        d.on_fault = faults.append
        d.update(plant_status, 0, 1e-3)
        assert (d.statusword & 0x4F, d.error_code, faults) == (0x0F, code, [code])  # fault reaction
        d.step(1e-3)
        assert d.statusword & 0x4F == 0x08


def _enabled_drive(mode):
    from hil.emulator.cia402_drive import DriveEmulator

    d = DriveEmulator(1)
    d.update(1, 0, 1e-3)
    d.set_mode(mode)
    for cw in (0x06, 0x07, 0x0F):
        d.set_controlword(cw)
    assert d.statusword & 0x6F == 0x27
    return d


def test_csv_quick_stop_ramps_down_then_disables():
    d = _enabled_drive(9)
    d.target_velocity = 10_000
    d.step(1e-3)
    assert d.command_inc_s == 10_000.0
    d.quick_stop_decel = 2_000_000  # increments/s²: 2 000 increments/s less per 1 ms cycle
    d.set_controlword(0x0B)
    seen = []
    for _ in range(6):
        d.step(1e-3)
        seen.append(d.command_inc_s)
        d.update(2, 0, 1e-3)
    assert seen == [8000.0, 6000.0, 4000.0, 2000.0, 0.0, 0.0]
    assert d.statusword & 0x4F == 0x40 and not d.enable


def test_csp_position_loop_and_following_error():
    d = _enabled_drive(8)
    d.position_gain = 40.0
    d.target_position = 0
    d.step(1e-3)
    assert d.command_inc_s == 0.0
    d.target_position = 5  # 5 increments ahead in one 1 ms cycle: feed-forward + P
    d.step(1e-3)
    assert d.command_inc_s == pytest.approx(5 / 1e-3 + 40.0 * 5)
    faults = []
    d.on_fault = faults.append
    d.following_window = 100
    d.target_position = 500
    d.step(1e-3)
    assert faults == [0x8611] and d.statusword & 0x4F == 0x0F  # FAULT REACTION ACTIVE for a cycle
    d.step(1e-3)
    assert d.statusword & 0x4F == 0x08 and not d.enable
    with pytest.raises(ValueError):
        d.set_mode(1)  # profile position: not supported


# ---------------------------------------------------------------------------- CANopen frames
def test_canopen_identifiers_and_pdo_bytes():
    assert (F.NMT, F.SYNC, F.EMCY_BASE + 2, F.TPDO1_BASE + 3, F.RPDO1_BASE + 3) == (0x000, 0x080, 0x082, 0x183, 0x203)
    assert (F.SDO_TX_BASE + 1, F.SDO_RX_BASE + 1, F.HEARTBEAT_BASE + 6) == (0x581, 0x601, 0x706)
    assert F.ACCEL_COB_IDS == (0x187, 0x287, 0x387)
    assert F.ACCEL.pack(-9.81) == bytes.fromhex("1f 85 eb 51 b8 9e 23 c0")
    assert F.EMCY_PLANT_FAILED == 0x6100


def test_the_analog_bus_file_maps_the_objects_of_mode_minus_1_as_the_frames_are_packed():
    import canopen

    from hil.canopen_master import load_bus_file

    bf = load_bus_file(ROOT / "hil" / "benches" / "cabinet_analog.bus.toml")
    od = canopen.import_od(str(F.EDS_PATH), node_id=3)
    sizes = {2: 8, 3: 16, 4: 32, 5: 8, 6: 16, 7: 32}
    assert bf.node_ids == (1, 2, 3, 4, 5, 6)
    for nd in bf.nodes:
        assert (nd.mode, nd.mode_code, nd.eds) == ("analog", -1, F.EDS_PATH.resolve())
        (rp,), (tp,) = nd.rpdo, nd.tpdo
        assert (rp.cob_id, tp.cob_id, rp.transmission_type, tp.transmission_type) == (
            0x200 + nd.node_id, 0x180 + nd.node_id, 1, 1)
        # RPDO1: controlword u16 + DA code i16; TPDO1: statusword u16, counter u32, error code u16
        assert tuple(o.mapping_entry for o in rp.objects) == (0x60400010, 0x20010010)
        assert tuple(o.mapping_entry for o in tp.objects) == (0x60410010, 0x60630020, 0x603F0010)
        assert tp.layout.pack(0x0237, 4294967293, 0) == bytes.fromhex("37 02 fd ff ff ff 00 00")
        assert tp.layout.pack(0x0218, 9960000, 0x8611) == bytes.fromhex("18 02 40 fa 97 00 11 86")
        assert rp.layout.pack(0x000F, -1) == bytes.fromhex("0f 00 ff ff")
        for o in rp.objects + tp.objects:
            var = od.get_variable(o.index, o.subindex)
            assert var.pdo_mappable and sizes[var.data_type] == o.bits, hex(o.mapping_entry)
    assert (od[0x1800][1].default, od[0x1800][2].default) == (0x183, 1)  # COB-ID 0x180 + node, on every SYNC
    assert (od[0x1400][1].default, od[0x1400][2].default) == (0x203, 1)
    assert od[F.OD_DEVICE_TYPE].default & 0xFFFF == F.CIA402_PROFILE == 402


# ---------------------------------------------------------------------------- dependency direction
def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def _under(names: set[str], *prefixes: str) -> set[str]:
    return {n for n in names if any(n == p or n.startswith(p + ".") for p in prefixes)}


def test_the_wire_and_the_emulations_import_neither_end_nor_the_controller():
    for path in sorted((ROOT / "hil" / "wire").glob("*.py")) + [ROOT / "hil" / "emulator" / "encoders.py"]:
        names = _imports(path) - {"controller.errors", "controller.errors.RunError", "controller.errors.UserError"}
        assert not _under(names, "hil.emulator", "hil.backends", "hil.bench", "controller"), path  # errors: a leaf


def test_the_emulator_and_the_client_do_not_import_each_other():
    for path in sorted((ROOT / "hil" / "emulator").glob("*.py")):
        names = _imports(path)
        assert not _under(names, "hil.backends.cabinet", "hil.backends.rs232_client", "hil.bench",
                          "controller.feedback", "controller.frames.DriveStatus"), path
    # the backends take from the emulator its launcher, its plant host (the fmu backend's plant),
    # the shipped default bus file and the error a launch raises: nothing of its drives or nodes
    allowed = ("hil.emulator.launch", "hil.emulator.plant_host", "hil.emulator.virtual_cabinet.CabinetError",
               "hil.emulator.cabinet_config.DEFAULT_BUS_FILE")
    for path in sorted((ROOT / "hil" / "backends").glob("*.py")):
        names = _imports(path)
        assert _under(names, "hil.emulator") - {"hil.emulator", "hil.emulator.virtual_cabinet", "hil.emulator.cabinet_config"} \
            <= _under(names, *allowed), path
        assert not _under(names, "controller.feedback"), path


def test_the_cabinet_knows_every_key_of_a_cabinet_bench_table():
    from hil.backends.cabinet_options import CabinetBackendOptions
    from hil.emulator.cabinet_config import BENCH_KEYS, CLIENT_KEYS, DERIVED_KEYS

    backend_keys = {f.name for f in fields(CabinetBackendOptions)} | {"name"}
    assert BENCH_KEYS | DERIVED_KEYS | CLIENT_KEYS == backend_keys
    assert not BENCH_KEYS & CLIENT_KEYS and not DERIVED_KEYS & (BENCH_KEYS | CLIENT_KEYS)


def test_the_cabinet_knows_the_top_level_keys_of_a_bench_file():
    from hil.bench_config import BENCH_KEYS
    from hil.emulator.cabinet_config import BENCH_FILE_KEYS

    assert BENCH_FILE_KEYS is BENCH_KEYS  # the one list, not a copy


def test_the_analog_mode_needs_its_command_and_its_counter_mapped(tmp_path):
    from hil.canopen_master import BusFileError, load_bus_file

    shipped = ROOT / "hil" / "benches" / "cabinet_analog.bus.toml"
    text = shipped.read_text().replace('eds = "../wire/drive.eds"', f'eds = "{F.EDS_PATH}"')
    for old, new, missing in (('"0x6040:00", "0x2001:00"', '"0x6040:00", "0x60FF:00"', "0x2001:00 in an RPDO"),
                              ('"0x6041:00", "0x6063:00", "0x603F:00"', '"0x6041:00", "0x6064:00", "0x603F:00"',
                               "0x6063:00 in a TPDO")):
        assert old in text
        (tmp_path / "b.bus.toml").write_text(text.replace(old, new))
        with pytest.raises(BusFileError, match=f"key 'defaults.(rpdo|tpdo)': mode 'analog' needs {missing}"):
            load_bus_file(tmp_path / "b.bus.toml")
