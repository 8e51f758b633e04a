"""Bus load of a cyclic CAN schedule: does the configured cycle fit a real bus?

Everything here is arithmetic on frame lengths; nothing touches a bus. Units: seconds, bits,
bit/s; ``load`` is a fraction (1.0 = the bus is busy the whole cycle).

Frame lengths (derived from the field layout of ISO 11898-1:2015)
===============================================================

Classic CAN, data frame, ``n`` = DLC = payload bytes (0..8)::

    standard (11-bit ID):  SOF 1, ID 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15
                           = 34 + 8n bits subject to bit stuffing (SOF .. end of CRC)
    extended (29-bit ID):  SOF 1, ID-A 11, SRR 1, IDE 1, ID-B 18, RTR 1, r1 1, r0 1, DLC 4,
                           data 8n, CRC 15
                           = 54 + 8n bits subject to bit stuffing
    both, never stuffed:   CRC delimiter 1, ACK slot 1, ACK delimiter 1, EOF 7,
                           intermission (interframe space) 3 = 13 bits

    total                  = g + 8n + 13 + stuff,     g = 34 (standard) or 54 (extended)
                           = 47 + 8n + stuff (standard)  |  67 + 8n + stuff (extended)

**The 47 (67) already contains the 3 intermission bits**: the frame itself is 44 + 8n
(64 + 8n) bits; the 3-bit interframe space is what separates two back-to-back frames, so it
belongs to the bus time of every frame of a busy bus and is included once.

Worst-case bit stuffing: after five equal bits the transmitter inserts a complementary bit,
and that stuff bit starts the next run; the worst case is therefore one stuff bit after the
first five bits and then one after every further four bits, i.e. at most ⌊(m − 1)/4⌋ stuff
bits over ``m`` stuffed bits (Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN)
schedulability analysis: refuted, revisited and revised", Real-Time Systems 35 (2007), eq. 1:
``C = (g + 8n + 13 + ⌊(g + 8n − 1)/4⌋)·τ_bit``). Hand values:

    standard, DLC 8: 34 + 64 = 98 stuffed bits → ⌊97/4⌋ = 24 stuff bits; 47 + 64 + 24 = 135
    standard, DLC 0: 34 stuffed bits → ⌊33/4⌋ = 8; 47 + 8 = 55 (a CANopen SYNC)
    extended, DLC 8: 54 + 64 = 118 → ⌊117/4⌋ = 29; 67 + 64 + 29 = 160
    extended, DLC 0: 54 → ⌊53/4⌋ = 13; 67 + 13 = 80

CAN FD (ISO 11898-1:2015 FD frames; payload sizes 0..8, 12, 16, 20, 24, 32, 48, 64)::

    arbitration phase, nominal bit rate:
        standard: SOF 1, ID 11, RRS 1, IDE 1, FDF 1, res 1, BRS 1                  = 17 bits
        extended: SOF 1, ID-A 11, SRR 1, IDE 1, ID-B 18, RRS 1, FDF 1, res 1, BRS 1 = 36 bits
    data phase, data bit rate when BRS is set:
        ESI 1, DLC 4, data 8n                                   = 5 + 8n bits
        stuff count 4 (3-bit Gray-coded count + parity), CRC 17 (n ≤ 16) or 21 (n > 16),
        fixed stuff bits 6 (CRC-17) or 7 (CRC-21), CRC delimiter 1 = 28 or 33 bits
    back at the nominal bit rate:
        ACK slot 1, ACK delimiter 1, EOF 7, intermission 3      = 12 bits

Dynamic stuffing covers SOF .. end of the data field (m = 22 + 8n standard, 41 + 8n extended),
worst case ⌊(m − 1)/4⌋ as above. The stuff-count and CRC fields carry *fixed* stuff bits
instead: one before the stuff count and one after every fourth bit, 1 + ⌊(4 + L)/4⌋ = 6 for
L = 17 and 7 for L = 21; they do not depend on the data and are counted even when
``worst_case=False``. The fixed-stuff rule is ISO 11898-1:2015 §10.4.2.6 (also Vector's CAN
FD e-learning "Bit stuffing for CAN FD"); the resulting totals agree with the Linux kernel's
``can_frame_bits()`` (include/linux/can/length.h, 2023): standard 64-byte FD frame 579 bits
without / 712 bits with worst-case dynamic stuffing, extended 598 / 736.

Phase split with BRS: the bit rate switches at the sample point of BRS and back at the sample
point of the CRC delimiter; here BRS counts fully at the nominal rate and the CRC delimiter
fully at the data rate (the two half-bits roughly cancel). Of the worst-case dynamic stuff
bits, as many as the arbitration field can hold (⌊(17 − 1)/4⌋ = 4 standard, ⌊(36 − 1)/4⌋ = 8
extended) are counted at the slow nominal rate, the rest at the data rate — an upper bound on
the frame time. Without BRS the whole FD frame runs at the nominal rate.

Hand value, standard FD, 8 bytes, BRS, worst case: nominal 17 + 4 + 12 = 33 bits, data
5 + 64 + (⌊85/4⌋ − 4 = 17) + 28 = 114 bits; at 1 / 5 Mbit/s 33 µs + 22.8 µs = 55.8 µs
(classic: 135 µs).

Not modelled: remote frames, error/overload frames and retransmissions, bus-idle gaps,
controller/driver latency. ``warn`` (load > 70 %) is the usual margin for them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

__all__ = [
    "CLASSIC_DLCS",
    "FD_SIZES",
    "BusLoad",
    "CanFrameSpec",
    "FrameBits",
    "bus_load",
    "cabinet_schedule",
    "frame_bits",
    "frame_time_s",
]

#: Payload sizes (bytes) of classic CAN data frames.
CLASSIC_DLCS: tuple[int, ...] = tuple(range(9))
#: Payload sizes (bytes) a CAN FD frame can carry (DLC codes 0..15).
FD_SIZES: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

#: Load above which a schedule "fits" but leaves little room (warn).
WARN_LOAD = 0.7

# Classic CAN: bits subject to stuffing (SOF .. end of CRC) without data, and the unstuffed
# tail (CRC delimiter, ACK slot, ACK delimiter, EOF 7, intermission 3).
_CC_STUFFED_STD = 34
_CC_STUFFED_EXT = 54
_CC_TAIL = 13
# CAN FD: arbitration phase (SOF .. BRS), control bits in the data phase (ESI + DLC),
# CRC field incl. stuff count, fixed stuff bits and CRC delimiter, nominal-rate tail.
_FD_ARB_STD = 17
_FD_ARB_EXT = 36
_FD_CTRL = 5
_FD_CRC17_FIELD = 4 + 17 + 6 + 1
_FD_CRC21_FIELD = 4 + 21 + 7 + 1
_FD_FIXED_STUFF_17 = 6
_FD_FIXED_STUFF_21 = 7
_FD_TAIL = 12


def _worst_stuff(m: int) -> int:
    """Worst-case number of dynamic stuff bits over ``m`` stuffed bits: ⌊(m − 1)/4⌋."""
    return (m - 1) // 4 if m > 0 else 0


@dataclass(frozen=True)
class CanFrameSpec:
    """One frame of a cyclic schedule.

    ``dlc`` is the payload length in bytes (0..8 classic; one of :data:`FD_SIZES` for FD).
    ``extended``: 29-bit identifier. ``fd``: CAN FD frame; ``brs``: bit-rate switch for the
    data phase (FD only, ignored for classic frames).
    """

    dlc: int
    extended: bool = False
    fd: bool = False
    brs: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.dlc, bool) or not isinstance(self.dlc, int):
            raise TypeError(f"dlc must be an int number of bytes, got {self.dlc!r}")
        if self.fd:
            if self.dlc not in FD_SIZES:
                raise ValueError(f"CAN FD payload must be one of {FD_SIZES} bytes, got {self.dlc}")
        elif not 0 <= self.dlc <= 8:
            raise ValueError(f"classic CAN payload must be 0..8 bytes, got {self.dlc}")

    def as_fd(self, brs: bool = True) -> "CanFrameSpec":
        """The same payload as a CAN FD frame (classic sizes are valid FD sizes)."""
        return CanFrameSpec(self.dlc, self.extended, True, brs)


@dataclass(frozen=True)
class FrameBits:
    """Bits of one frame on the wire, including the 3-bit intermission.

    ``nominal``: bits at the nominal (arbitration) bit rate; ``data``: bits at the data bit rate
    (non-zero only for CAN FD with BRS); ``stuff``: how many of them are stuff bits (dynamic,
    plus CAN FD's fixed stuff bits).
    """

    nominal: int
    data: int
    stuff: int

    @property
    def total(self) -> int:
        """All bits of the frame (both phases)."""
        return self.nominal + self.data


def frame_bits(spec: CanFrameSpec, worst_case: bool = True) -> FrameBits:
    """Length of ``spec`` in bits (see the module docstring for the formula).

    ``worst_case=True``: with the worst-case number of dynamic stuff bits (an upper bound,
    what schedulability needs); ``False``: without dynamic stuff bits (a lower bound; CAN FD's
    fixed stuff bits are always counted).
    """
    n8 = 8 * spec.dlc
    if not spec.fd:
        stuffed = (_CC_STUFFED_EXT if spec.extended else _CC_STUFFED_STD) + n8
        stuff = _worst_stuff(stuffed) if worst_case else 0
        return FrameBits(nominal=stuffed + stuff + _CC_TAIL, data=0, stuff=stuff)

    arb = _FD_ARB_EXT if spec.extended else _FD_ARB_STD
    crc_field, fixed = ((_FD_CRC17_FIELD, _FD_FIXED_STUFF_17) if spec.dlc <= 16
                        else (_FD_CRC21_FIELD, _FD_FIXED_STUFF_21))
    dyn_total = _worst_stuff(arb + _FD_CTRL + n8) if worst_case else 0
    dyn_arb = min(_worst_stuff(arb), dyn_total) if worst_case else 0
    nominal = arb + dyn_arb + _FD_TAIL
    data = _FD_CTRL + n8 + (dyn_total - dyn_arb) + crc_field
    if not spec.brs:
        return FrameBits(nominal=nominal + data, data=0, stuff=dyn_total + fixed)
    return FrameBits(nominal=nominal, data=data, stuff=dyn_total + fixed)


def _check_rate(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number of bit/s, got {value!r}")
    return float(value)


def frame_time_s(spec: CanFrameSpec, bitrate: float, data_bitrate: float | None = None,
                 worst_case: bool = True) -> float:
    """Bus time of one frame in seconds (including intermission).

    ``bitrate``: nominal bit rate [bit/s]; ``data_bitrate``: CAN FD data-phase bit rate
    [bit/s], required for FD frames with BRS, ignored otherwise.
    """
    _check_rate("bitrate", bitrate)
    bits = frame_bits(spec, worst_case)
    if bits.data == 0:
        return bits.nominal / bitrate
    if data_bitrate is None:
        raise ValueError("a CAN FD frame with BRS needs data_bitrate")
    _check_rate("data_bitrate", data_bitrate)
    return bits.nominal / bitrate + bits.data / data_bitrate


def _fmt_s(seconds: float) -> str:
    """A duration for humans: '2 ms', '1.675 ms', '55.8 µs'."""
    if seconds >= 1.0:
        return f"{seconds:.4g} s"
    if seconds >= 1e-3:
        return f"{seconds * 1e3:.4g} ms"
    return f"{seconds * 1e6:.4g} µs"


def _fmt_rate(bitrate: float) -> str:
    if bitrate >= 1e6:
        return f"{bitrate / 1e6:g} Mbit/s"
    return f"{bitrate / 1e3:g} kbit/s"


@dataclass(frozen=True)
class BusLoad:
    """Result of :func:`bus_load` (worst-case stuffing).

    ``bits_per_cycle``: all bits of one cycle (both FD phases); ``busy_s``: bus time of one
    cycle [s]; ``load``: ``busy_s / cycle_s``.
    """

    frames: tuple[CanFrameSpec, ...]
    cycle_s: float
    bitrate: float
    data_bitrate: float | None
    bits_per_cycle: int
    busy_s: float
    load: float

    @property
    def fits(self) -> bool:
        """The schedule fits the cycle (load < 100 %)."""
        return self.load < 1.0

    @property
    def warn(self) -> bool:
        """Load above 70 %: fits on paper, little room for anything else."""
        return self.load > WARN_LOAD

    def summary(self) -> str:
        """One line: frames, bits, busy time, load."""
        rates = _fmt_rate(self.bitrate)
        if self.data_bitrate is not None and any(f.fd and f.brs for f in self.frames):
            rates = f"{self.bitrate / 1e6:g}/{self.data_bitrate / 1e6:g} Mbit/s (CAN FD)"
        verdict = ("does NOT fit" if not self.fits
                   else "fits, above 70 %" if self.warn else "fits")
        return (f"{len(self.frames)} frames every {_fmt_s(self.cycle_s)} at {rates}: "
                f"{self.bits_per_cycle} bits worst case, bus busy {_fmt_s(self.busy_s)} "
                f"-> load {self.load * 100:.1f} % ({verdict})")

    def advice(self, control_period_s: float | None = None,
               fd_data_bitrate: float = 5e6) -> str:
        """What would fit: a longer bus cycle, CAN FD, or fewer frames.

        ``control_period_s``: if given, the bus cycle is proposed as a whole multiple of it.
        ``fd_data_bitrate``: data-phase bit rate tried for the CAN FD alternative (nominal rate
        stays ``bitrate``), default 5 Mbit/s.
        """
        lines = [self.summary()]
        if self.fits and not self.warn:
            lines.append(f"headroom {_fmt_s(self.cycle_s - self.busy_s)} per cycle; "
                         "no change needed")
            return "\n".join(lines)
        if not self.frames:
            return "\n".join(lines)

        # 1. a longer bus cycle
        min_fit = self.busy_s
        min_calm = self.busy_s / WARN_LOAD
        text = (f"- longer bus cycle: fits when longer than {_fmt_s(min_fit)}, "
                f"load <= 70 % from {_fmt_s(min_calm)}")
        if control_period_s is not None:
            _check_rate("control_period_s", control_period_s)
            k_fit = max(1, math.floor(self.busy_s / control_period_s) + 1)
            k_calm = max(1, math.ceil(self.busy_s / (WARN_LOAD * control_period_s) - 1e-12))
            text += (f"; as a multiple of the {_fmt_s(control_period_s)} control period: "
                     f"bus cycle {k_fit} x = {_fmt_s(k_fit * control_period_s)} "
                     f"(load {self.busy_s / (k_fit * control_period_s) * 100:.1f} %)")
            if k_calm != k_fit:
                text += (f", {k_calm} x = {_fmt_s(k_calm * control_period_s)} for <= 70 % "
                         f"(load {self.busy_s / (k_calm * control_period_s) * 100:.1f} %)")
        lines.append(text)

        # 2. CAN FD with the same payloads
        if all(f.fd and f.brs for f in self.frames):
            lines.append("- CAN FD: the schedule already uses CAN FD with BRS; "
                         "a higher data bit rate or merged payloads would help")
        else:
            fd = bus_load([f.as_fd() for f in self.frames], self.cycle_s, self.bitrate,
                          fd_data_bitrate)
            verdict = ("fits" if fd.fits and not fd.warn
                       else "fits, above 70 %" if fd.fits else "does NOT fit either")
            lines.append(f"- CAN FD at {self.bitrate / 1e6:g}/{fd_data_bitrate / 1e6:g} Mbit/s "
                         f"(same payloads, BRS): bus busy {_fmt_s(fd.busy_s)} -> load "
                         f"{fd.load * 100:.1f} % ({verdict})")

        # 3. fewer frames (drop the longest first: the fewest removals)
        times = sorted((frame_time_s(f, self.bitrate, self.data_bitrate) for f in self.frames),
                       reverse=True)

        def fewer(limit_ok) -> tuple[int, float]:
            busy, dropped = self.busy_s, 0
            while dropped < len(times) and not limit_ok(busy / self.cycle_s):
                busy -= times[dropped]
                dropped += 1
            return dropped, busy

        parts = []
        if not self.fits:
            k, busy = fewer(lambda load: load < 1.0)
            if k >= len(times):
                parts.append("not even a single frame fits this cycle")
            else:
                parts.append(f"{k} fewer (longest first), i.e. {len(times) - k} frames per "
                             f"cycle, fit (load {busy / self.cycle_s * 100:.1f} %)")
        k, busy = fewer(lambda load: load <= WARN_LOAD)
        if 0 < k < len(times):
            parts.append(f"for <= 70 %: {k} fewer, i.e. {len(times) - k} frames per cycle "
                         f"(load {busy / self.cycle_s * 100:.1f} %)")
        if parts:
            lines.append("- fewer frames: " + "; ".join(parts))
        return "\n".join(lines)


def bus_load(frames: Sequence[CanFrameSpec], cycle_s: float, bitrate: float,
             data_bitrate: float | None = None) -> BusLoad:
    """Worst-case bus load of ``frames`` sent once every ``cycle_s`` seconds.

    ``bitrate``: nominal bit rate [bit/s]; ``data_bitrate``: CAN FD data bit rate [bit/s]
    (needed when a frame is FD with BRS).
    """
    if not (isinstance(cycle_s, (int, float)) and math.isfinite(cycle_s) and cycle_s > 0):
        raise ValueError(f"cycle_s must be a positive number of seconds, got {cycle_s!r}")
    _check_rate("bitrate", bitrate)
    if data_bitrate is not None:
        _check_rate("data_bitrate", data_bitrate)
    specs = tuple(frames)
    for f in specs:
        if not isinstance(f, CanFrameSpec):
            raise TypeError(f"frames must be CanFrameSpec, got {f!r}")
    bits = sum(frame_bits(f).total for f in specs)
    busy = math.fsum(frame_time_s(f, bitrate, data_bitrate) for f in specs)
    return BusLoad(frames=specs, cycle_s=float(cycle_s), bitrate=float(bitrate),
                   data_bitrate=None if data_bitrate is None else float(data_bitrate),
                   bits_per_cycle=bits, busy_s=busy, load=busy / cycle_s)


def cabinet_schedule(n_drives: int = 6, rpdo_dlc: int = 8, tpdo_dlc: int = 8,
                     sync: bool = True) -> list[CanFrameSpec]:
    """The bench's cyclic frames per bus cycle: SYNC (DLC 0) + one RPDO and one TPDO per drive,
    all classic CAN with 11-bit identifiers (CANopen predefined connection set)."""
    if n_drives < 0:
        raise ValueError(f"n_drives must be >= 0, got {n_drives}")
    frames = [CanFrameSpec(0)] if sync else []
    frames += [CanFrameSpec(rpdo_dlc) for _ in range(n_drives)]
    frames += [CanFrameSpec(tpdo_dlc) for _ in range(n_drives)]
    return frames


#: payload bytes of the CiA 402 default PDO set of the emulated drive (hil/wire/drive.eds):
#: RPDO1 0x6040; RPDO2 0x6040 + 0x6060; RPDO3 0x6040 + 0x607A; RPDO4 0x6040 + 0x60FF — and the
#: TPDOs 0x6041; 0x6041 + 0x6061; 0x6041 + 0x6064; 0x6041 + 0x606C
CIA402_DEFAULT_RPDO_DLCS = (2, 3, 6, 6)
CIA402_DEFAULT_TPDO_DLCS = (2, 3, 6, 6)
ACCEL_TPDO_DLCS = (8, 8, 8)  # the end accelerometer node: one REAL64 per axis


def cia402_default_schedule(n_drives: int = 6, accelerometer: bool = True, sync: bool = True) -> list[CanFrameSpec]:
    """The cyclic frames per bus cycle when every drive runs its CiA 402 default PDO set (all
    four RPDOs and TPDOs synchronous, type 1): SYNC + 4 RPDOs + 4 TPDOs per drive, plus the
    accelerometer node's three TPDOs; classic CAN, 11-bit identifiers."""
    if n_drives < 0:
        raise ValueError(f"n_drives must be >= 0, got {n_drives}")
    frames = [CanFrameSpec(0)] if sync else []
    for _ in range(n_drives):
        frames += [CanFrameSpec(n) for n in CIA402_DEFAULT_RPDO_DLCS + CIA402_DEFAULT_TPDO_DLCS]
    if accelerometer:
        frames += [CanFrameSpec(n) for n in ACCEL_TPDO_DLCS]
    return frames
