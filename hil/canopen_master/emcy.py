"""EMCY / 0x603F error codes into text: the CiA 301 emergency code classes and the CiA 402
(IEC 61800-7-201) drive codes, by the most specific match.

A code is looked up exactly, then by its group (``code & 0xFFF0``), its sub-class
(``& 0xFF00``) and its class (``& 0xF000``); a match above the exact one names the code too
("current, device output side (0x2399)"). 0xFFxx is left to the device's manufacturer.
"""

from __future__ import annotations

from dataclasses import dataclass

#: code → text; CiA 301 classes and sub-classes, CiA 402 drive codes (16-bit error codes)
CODES: dict[int, str] = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    # current (CiA 301 class 0x2xxx, CiA 402 codes)
    0x2000: "current",
    0x2100: "current, device input side",
    0x2110: "short circuit / earth leakage (input)",
    0x2120: "earth leakage (input)",
    0x2130: "short circuit (input)",
    0x2200: "current inside the device",
    0x2220: "continuous over-current inside the device",
    0x2300: "current, device output side",
    0x2310: "continuous over-current",
    0x2311: "continuous over-current no. 1",
    0x2312: "continuous over-current no. 2",
    0x2320: "short circuit / earth leakage (motor side)",
    0x2330: "earth leakage (motor side)",
    0x2340: "short circuit (motor side)",
    # voltage
    0x3000: "voltage",
    0x3100: "mains voltage",
    0x3110: "mains over-voltage",
    0x3120: "mains under-voltage",
    0x3130: "mains phase failure",
    0x3140: "mains frequency",
    0x3200: "voltage inside the device",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x3230: "load error",
    0x3300: "output voltage",
    0x3310: "output over-voltage",
    0x3320: "armature circuit",
    0x3330: "field circuit",
    # temperature
    0x4000: "temperature",
    0x4100: "ambient temperature",
    0x4110: "excess ambient temperature",
    0x4120: "too low ambient temperature",
    0x4200: "device temperature",
    0x4210: "excess temperature device",
    0x4220: "too low temperature device",
    0x4300: "drive temperature",
    0x4310: "excess temperature drive",
    0x4320: "too low temperature drive",
    0x4400: "supply temperature",
    0x4410: "excess temperature supply",
    0x4420: "too low temperature supply",
    # device hardware
    0x5000: "device hardware",
    0x5100: "supply (hardware)",
    0x5110: "supply low voltage",
    0x5200: "control (hardware)",
    0x5210: "measurement circuit",
    0x5220: "computing circuit",
    0x5300: "operating unit",
    0x5400: "power section",
    0x5410: "output stages",
    0x5420: "chopper",
    0x5430: "input stages",
    0x5440: "contacts",
    0x5450: "fuses",
    0x5500: "data storage (hardware)",
    # device software
    0x6000: "device software",
    0x6010: "reset by watchdog",
    0x6100: "internal software",
    0x6200: "user software",
    0x6300: "data set",
    0x6310: "loss of parameters",
    0x6320: "parameter error",
    # additional modules
    0x7000: "additional modules",
    0x7100: "power (module)",
    0x7110: "brake chopper",
    0x7120: "motor",
    0x7121: "motor blocked",
    0x7122: "motor error or commutation malfunction",
    0x7123: "motor tilted",
    0x7200: "measurement circuit (module)",
    0x7300: "sensor",
    0x7301: "tacho fault",
    0x7302: "tacho wrong polarity",
    0x7303: "resolver 1 fault",
    0x7304: "resolver 2 fault",
    0x7305: "incremental sensor 1 fault",
    0x7306: "incremental sensor 2 fault",
    0x7307: "incremental sensor 3 fault",
    0x7310: "speed sensor",
    0x7320: "position sensor",
    0x7400: "computation circuit",
    0x7500: "communication (module)",
    0x7510: "serial interface no. 1",
    0x7520: "serial interface no. 2",
    0x7600: "data storage (module)",
    # monitoring
    0x8000: "monitoring",
    0x8100: "communication",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard error or heartbeat error",
    0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision",
    0x8200: "protocol error",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8230: "DAM MPDO not processed, destination object not available",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x8300: "torque control",
    0x8311: "excess torque",
    0x8312: "difficult start up",
    0x8313: "standstill torque",
    0x8321: "insufficient torque",
    0x8331: "torque fault",
    0x8400: "velocity speed controller",
    0x8500: "position controller",
    0x8600: "positioning controller",
    0x8611: "following error",
    0x8612: "reference limit",
    0x8700: "sync controller",
    0x8800: "winding controller",
    0x8900: "process data monitoring",
    0x8A00: "control",
    # external, additional functions, device specific
    0x9000: "external error",
    0xF000: "additional functions",
    0xF001: "deceleration",
    0xF002: "sub-synchronous run",
    0xF003: "stroke operation",
    0xF004: "control (additional function)",
    0xFF00: "device specific",
}

_MASKS = (0xFFF0, 0xFF00, 0xF000)


def describe(code: int) -> str:
    """The text of an EMCY / 0x603F error code (0..0xFFFF), most specific match first."""
    if not isinstance(code, int) or isinstance(code, bool) or not 0 <= code <= 0xFFFF:
        raise ValueError(f"an EMCY error code is an integer 0..0xFFFF, got {code!r}")
    if code in CODES:
        return CODES[code]
    if code & 0xFF00 == 0xFF00:
        return f"device specific (0x{code:04X}, see the drive's manual)"
    for mask in _MASKS:
        if code & mask and code & mask in CODES:
            return f"{CODES[code & mask]} (0x{code:04X})"
    return f"unknown error code 0x{code:04X}"


@dataclass(frozen=True)
class EmcyEvent:
    """One EMCY frame received: node ID, error code, error register (0x1001), the five
    manufacturer bytes, the receive time (s, the bus's clock) and the code's text."""

    node_id: int
    code: int
    register: int
    manufacturer: bytes
    time_s: float
    text: str

    @property
    def message(self) -> str:
        """One line for faults, logs and the recording."""
        return f"node {self.node_id}: EMCY 0x{self.code:04X} {self.text} (error register 0x{self.register:02X})"


def decode_frame(node_id: int, data: bytes, time_s: float) -> EmcyEvent | None:
    """An :class:`EmcyEvent` from an EMCY frame's data (8 bytes: code u16 LE, register u8,
    manufacturer 5 bytes), or None for a frame too short to hold a code."""
    if len(data) < 3:
        return None
    code = int.from_bytes(data[:2], "little")
    return EmcyEvent(node_id, code, data[2], bytes(data[3:8]), time_s, describe(code))
