"""Bus load arithmetic, against hand-computed frame lengths (see hil/transport/busload.py)."""

import pytest

from hil.transport.busload import (
    BusLoad,
    CanFrameSpec,
    FrameBits,
    bus_load,
    cabinet_schedule,
    cia402_default_schedule,
    frame_bits,
    frame_time_s,
)


def test_classic_standard_dlc8_worst_case():
    # SOF 1 + ID 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 + data 64 + CRC 15 = 98 stuffed bits,
    # worst-case stuff bits floor((98 - 1) / 4) = 24,
    # unstuffed tail: CRC del 1 + ACK 1 + ACK del 1 + EOF 7 + intermission 3 = 13.
    # 98 + 24 + 13 = 135 = 47 + 8*8 + 24 (the 47 already holds the 3 intermission bits).
    bits = frame_bits(CanFrameSpec(8))
    assert bits == FrameBits(nominal=135, data=0, stuff=24)
    assert bits.total == 135
    assert frame_bits(CanFrameSpec(8), worst_case=False).total == 111  # 47 + 64
    assert frame_time_s(CanFrameSpec(8), 1e6) == pytest.approx(135e-6)
    assert frame_time_s(CanFrameSpec(8), 500e3) == pytest.approx(270e-6)


def test_classic_dlc0_sync():
    # 34 stuffed bits -> floor(33/4) = 8 stuff bits; 34 + 8 + 13 = 55 bits.
    assert frame_bits(CanFrameSpec(0)).total == 55
    assert frame_bits(CanFrameSpec(0)).stuff == 8
    assert frame_bits(CanFrameSpec(0), worst_case=False).total == 47
    assert frame_time_s(CanFrameSpec(0), 1e6) == pytest.approx(55e-6)


@pytest.mark.parametrize("dlc", range(9))
def test_classic_standard_formula_every_dlc(dlc):
    assert frame_bits(CanFrameSpec(dlc)).total == 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def test_classic_extended():
    # SOF 1 + ID-A 11 + SRR 1 + IDE 1 + ID-B 18 + RTR 1 + r1 1 + r0 1 + DLC 4 + CRC 15
    # = 54 stuffed bits + 8n; tail 13.
    # DLC 8: 54 + 64 = 118 -> floor(117/4) = 29; 118 + 29 + 13 = 160.
    assert frame_bits(CanFrameSpec(8, extended=True)) == FrameBits(160, 0, 29)
    # DLC 0: 54 -> floor(53/4) = 13; 54 + 13 + 13 = 80.
    assert frame_bits(CanFrameSpec(0, extended=True)).total == 80
    assert frame_bits(CanFrameSpec(8, extended=True), worst_case=False).total == 131


def test_can_fd_standard_8_bytes_brs():
    # Arbitration (nominal): SOF 1 + ID 11 + RRS 1 + IDE 1 + FDF 1 + res 1 + BRS 1 = 17,
    # of the dynamic stuff bits floor(16/4) = 4 fall here; tail ACK 1 + ACK del 1 + EOF 7 +
    # intermission 3 = 12  -> nominal 17 + 4 + 12 = 33.
    # Dynamic stuffing over SOF..data: 22 + 64 = 86 -> floor(85/4) = 21 stuff bits, 21 - 4 = 17
    # in the data phase. Data phase: ESI 1 + DLC 4 + 64 data + 17 stuff + (stuff count 4 +
    # CRC-17 17 + fixed stuff 6 + CRC delimiter 1 = 28) = 114.
    bits = frame_bits(CanFrameSpec(8, fd=True))
    assert bits == FrameBits(nominal=33, data=114, stuff=21 + 6)
    # 1 / 5 Mbit/s: 33 µs + 114 * 0.2 µs = 55.8 µs
    assert frame_time_s(CanFrameSpec(8, fd=True), 1e6, 5e6) == pytest.approx(55.8e-6)
    # without BRS every bit runs at the nominal rate: 147 µs
    no_brs = CanFrameSpec(8, fd=True, brs=False)
    assert frame_bits(no_brs) == FrameBits(nominal=147, data=0, stuff=27)
    assert frame_time_s(no_brs, 1e6) == pytest.approx(147e-6)


def test_can_fd_64_bytes_matches_kernel_table():
    # Standard, 64 bytes: dynamic 22 + 512 = 534 -> floor(533/4) = 133 stuff bits;
    # CRC-21 field 4 + 21 + 7 fixed stuff + 1 delimiter = 33; tail 12.
    # 534 + 133 + 33 + 12 = 712 worst case; 534 + 33 + 12 = 579 without dynamic stuffing.
    # (Same totals as Linux can_frame_bits(): 712 / 579, extended 736 / 598.)
    std = CanFrameSpec(64, fd=True)
    assert frame_bits(std).total == 712
    assert frame_bits(std, worst_case=False).total == 579
    assert frame_bits(CanFrameSpec(64, extended=True, fd=True)).total == 736
    assert frame_bits(CanFrameSpec(64, extended=True, fd=True), worst_case=False).total == 598
    # nominal 17 + 4 + 12 = 33 bits, data 712 - 33 = 679 bits: 33 µs + 135.8 µs at 1/5 Mbit/s
    assert frame_bits(std).nominal == 33
    assert frame_time_s(std, 1e6, 5e6) == pytest.approx(168.8e-6)


def test_can_fd_crc17_to_crc21_boundary():
    # 16 bytes: CRC-17 (28-bit field); 20 bytes: CRC-21 (33-bit field): +32 data bits +5.
    b16 = frame_bits(CanFrameSpec(16, fd=True), worst_case=False).total
    b20 = frame_bits(CanFrameSpec(20, fd=True), worst_case=False).total
    assert b16 == 22 + 128 + 28 + 12
    assert b20 == 22 + 160 + 33 + 12


def test_frame_spec_validation():
    with pytest.raises(ValueError):
        CanFrameSpec(9)
    with pytest.raises(ValueError):
        CanFrameSpec(9, fd=True)
    with pytest.raises(ValueError):
        CanFrameSpec(-1)
    with pytest.raises(TypeError):
        CanFrameSpec(8.0)  # type: ignore[arg-type]
    for n in (12, 16, 20, 24, 32, 48, 64):
        CanFrameSpec(n, fd=True)
    with pytest.raises(ValueError, match="data_bitrate"):
        frame_time_s(CanFrameSpec(8, fd=True), 1e6)
    with pytest.raises(ValueError):
        frame_time_s(CanFrameSpec(8), 0)
    with pytest.raises(ValueError):
        bus_load([CanFrameSpec(8)], 0.0, 1e6)


def test_cabinet_schedule():
    s = cabinet_schedule()
    assert len(s) == 13
    assert s[0] == CanFrameSpec(0)
    assert s[1:] == [CanFrameSpec(8)] * 12
    assert len(cabinet_schedule(n_drives=2, sync=False)) == 4
    assert cabinet_schedule(1, rpdo_dlc=4, tpdo_dlc=6) == [CanFrameSpec(0), CanFrameSpec(4),
                                                           CanFrameSpec(6)]


def test_bench_case_1ms_does_not_fit():
    # SYNC 55 + 12 * 135 = 1675 bits = 1.675 ms at 1 Mbit/s: 167.5 % of 1 ms.
    bl = bus_load(cabinet_schedule(), 1e-3, 1e6)
    assert isinstance(bl, BusLoad)
    assert bl.bits_per_cycle == 1675
    assert bl.busy_s == pytest.approx(1.675e-3)
    assert bl.load == pytest.approx(1.675)
    assert not bl.fits
    assert bl.warn
    text = bl.advice(control_period_s=1e-3)
    assert "does NOT fit" in text
    assert "2 x = 2 ms" in text          # shortest multiple of the control period that fits
    assert "1.675 ms" in text            # the shortest bus cycle at all
    assert "3 x = 3 ms" in text          # the multiple that gets below 70 %
    # CAN FD 1/5 Mbit/s: SYNC 33 + 34*0.2 = 39.8 µs, PDO 55.8 µs: 39.8 + 12*55.8 = 709.4 µs
    assert "CAN FD at 1/5 Mbit/s" in text and "709.4 µs" in text and "70.9 %" in text
    # fewer frames: drop 6 PDOs (1675 - 6*135 = 865 bits -> 86.5 %)
    assert "6 fewer" in text and "7 frames per cycle" in text and "86.5 %" in text


def test_bench_case_2ms_fits_with_warning():
    bl = bus_load(cabinet_schedule(), 2e-3, 1e6)
    assert bl.fits
    assert bl.load == pytest.approx(0.8375)
    assert bl.warn
    text = bl.advice(control_period_s=1e-3)
    assert "fits, above 70 %" in text
    assert "3 x = 3 ms" in text


def test_light_load_no_advice_needed():
    bl = bus_load(cabinet_schedule(n_drives=2), 2e-3, 1e6)  # 55 + 4*135 = 595 bits
    assert bl.bits_per_cycle == 595
    assert bl.fits and not bl.warn
    assert "no change needed" in bl.advice()


def test_fd_schedule_load_and_advice():
    # 5 * 168.8 µs = 844 µs of 1 ms: fits, above 70 %; a sixth frame (1.0128 ms) does not.
    frames = [CanFrameSpec(64, fd=True)] * 5
    bl = bus_load(frames, 1e-3, 1e6, 5e6)
    assert bl.busy_s == pytest.approx(5 * 168.8e-6)
    assert bl.bits_per_cycle == 5 * 712
    assert bl.fits and bl.warn
    assert not bus_load(frames * 2, 1e-3, 1e6, 5e6).fits
    assert "already uses CAN FD" in bl.advice()


def test_extended_schedule():
    # 4 extended 8-byte frames at 500 kbit/s: 4 * 160 bits * 2 µs = 1.28 ms
    bl = bus_load([CanFrameSpec(8, extended=True)] * 4, 1e-3, 500e3)
    assert bl.bits_per_cycle == 640
    assert bl.busy_s == pytest.approx(1.28e-3)
    assert not bl.fits
    assert "fewer frames" in bl.advice()


def test_cia402_default_schedule():
    s = cia402_default_schedule()
    # SYNC + per drive RPDO1..4 (2, 3, 6, 6 bytes) and TPDO1..4 (the same) + 3 accelerometer frames
    assert len(s) == 1 + 6 * 8 + 3
    assert sorted(f.dlc for f in s).count(6) == 6 * 4 and s[0] == CanFrameSpec(0)
    # hand values: 47 + 8n + floor((33 + 8n) / 4) bits: DLC 2 = 75, 3 = 85, 6 = 115, 8 = 135, SYNC 55
    bl = bus_load(s, 4e-3, 1e6)
    assert bl.bits_per_cycle == 55 + 6 * 2 * (75 + 85 + 115 + 115) + 3 * 135 == 5140
    assert not bl.fits  # the whole default set does not fit even at 4 ms: a master remaps it
    assert len(cia402_default_schedule(2, accelerometer=False, sync=False)) == 16
