"""The bus-load check of a CAN backend: the cyclic frames of its bus file (SYNC, every
synchronous PDO, an accelerometer's three TPDOs) on the real bus it names (bit rate, CAN FD),
each SYNC period; printed at open, a real-time run refused when they would not fit."""

from __future__ import annotations

from hil.canopen_master.busfile import BusFile
from hil.transport.busload import ACCEL_TPDO_DLCS, BusLoad, CanFrameSpec, bus_load


def cyclic_frames(bus_file: BusFile, accelerometer: bool) -> list[CanFrameSpec]:
    """SYNC + the bus file's synchronous PDOs (+ the accelerometer's TPDO1..3), classic CAN."""
    ps = [p for nd in bus_file.nodes for p in nd.rpdo + nd.tpdo if p.synchronous]
    frames = [CanFrameSpec(0)] + [CanFrameSpec(p.layout.size) for p in ps]
    if accelerometer:
        frames += [CanFrameSpec(n) for n in ACCEL_TPDO_DLCS]
    return frames


def check_bus_load(bus_file: BusFile, period_s: float, bitrate: int, data_bitrate: int | None,
                   accelerometer: bool) -> tuple[BusLoad, str]:
    """(the load, one line saying it and what would fit) of one SYNC period of ``bus_file`` at
    the control period ``period_s`` (s); ``data_bitrate`` set: CAN FD with bit-rate switch."""
    fd = data_bitrate is not None
    frames = cyclic_frames(bus_file, accelerometer)
    if fd:
        frames = [CanFrameSpec(f.dlc, fd=True) for f in frames]
    cycle = period_s * bus_file.master.sync_period_ticks
    bl = bus_load(frames, cycle, bitrate, data_bitrate)
    msg = (f"bus load: {len(frames)} frames every {cycle * 1e3:g} ms at {bitrate / 1e6:g} Mbit/s"
           f"{' (CAN FD, data ' + format(data_bitrate / 1e6, 'g') + ' Mbit/s)' if fd else ''}: "
           f"{bl.load * 100:.0f} % of a real bus")
    if not bl.fits:
        msg += " — does not fit: " + bl.advice(control_period_s=period_s)
    elif bl.warn:
        msg += " — fits, above 70 %: " + bl.advice(control_period_s=period_s)
    return bl, msg
