"""A passive CAN bus monitor (like ``candump``) feeding the recording's CAN bus-logging group.

:class:`CanMonitor` opens its own connection to the bench's bus (the backend's ``can`` options,
:meth:`hil.io.BackendABC.can_bus_config`): on ``virtual`` a second bus on the same channel sees
every other bus's frames, on ``socketcan`` a second socket; real drives the same. A python-can
listener (the notifier's thread) keeps each frame and its run time in a preallocated ring (a
reference and a float store, about 0.4 us: the loop shares the GIL with it), never blocking.
On a ``socketcand`` server (the bench's hub) it is a second client that keeps each read's raw
bytes instead (:class:`hil.transport.socketcand_tap.SocketcandTap`: one ring entry per TCP read,
no frame parsed on the listener's side); on a hub of this process (a lockstep bench's) it is
the hub's in-process client (:meth:`hil.transport.canhub.CanHub.attach`), handed the same bytes
without TCP or a thread. A full ring drops the entry and counts its frames
(:attr:`CanMonitor.dropped`: the frames of a dropped read). The recording's writer drains the
ring (:meth:`CanMonitor.drain`), parsing and packing the frames into
:func:`hil.recording.mf4.can_frame_dtype` records (about 1 us a frame) for the file's CAN group;
the writer process takes the raw reads (:meth:`CanMonitor.drain_reads`, :func:`read_records`)
and parses them in its own process.

Time stamps: ``clock(receive_time_s)`` maps a frame's receive time stamp (s, wall clock) onto the
run's time base (s), called on the listener's thread at receipt; the bench gives, in real time,
the receive time on the loop's time axis and, in virtual time, the time of the bench slot
current at receipt (see :mod:`hil.bench`). On socketcand, ``clock`` is called once per read (with
the read's wall time); with ``wire_stamps`` (real time) each frame of the read is then placed by
the server's time stamp, ``clock(read) - (read - stamp)``, else every frame of the read has the
read's time. Error and remote frames are not logged (data frames only).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np

from hil.recording.mf4 import can_frame_dtype

__all__ = ["CanMonitor", "bus_label", "pack_frames", "read_records", "frames_of_reads", "READ_DTYPE"]

#: one socketcand read (whole elements) as a record another process can parse: its run time
#: and wall time (s) at receipt, the bytes (a longer read is split at element ends)
READ_BYTES = 1024
READ_DTYPE = np.dtype([("t", "<f8"), ("wall", "<f8"), ("raw", f"S{READ_BYTES}")])


def pack_frames(frames: list[tuple[int, bool, int, Any, bool]], t: np.ndarray, data_bytes: int) -> np.ndarray:
    """``(id, extended, dlc, data, sent)`` frames and their times (s) as
    :func:`~hil.recording.mf4.can_frame_dtype` records."""
    n = len(frames)
    out = np.zeros(n, dtype=can_frame_dtype(data_bytes))
    if n == 0:
        return out
    w = data_bytes
    out["t"] = t
    out["bus"] = 1
    out["id"] = np.fromiter((f[0] for f in frames), np.uint32, n)
    out["ide"] = np.fromiter((f[1] for f in frames), np.uint8, n)
    out["dlc"] = np.fromiter((f[2] for f in frames), np.uint8, n)
    out["len"] = np.fromiter((min(len(f[3]), w) for f in frames), np.uint8, n)
    out["dir"] = np.fromiter((f[4] for f in frames), np.uint8, n)
    raw = b"".join(bytes(f[3][:w]).ljust(w, b"\0") for f in frames)
    out["data"] = np.frombuffer(raw, dtype=np.uint8).reshape(n, w)
    return out


def read_records(reads: list[tuple[float, float, bytes]]) -> np.ndarray:
    """Raw socketcand reads ``(run time, wall time, bytes)`` as :data:`READ_DTYPE` records."""
    rows: list[tuple[float, float, bytes]] = []
    for t, wall, raw in reads:
        while len(raw) > READ_BYTES:
            cut = raw.rfind(b">", 0, READ_BYTES) + 1
            if cut == 0:  # no element ends in reach: not socketcand, nothing to keep
                raw = b""
                break
            rows.append((t, wall, raw[:cut]))
            raw = raw[cut:]
        if raw:
            rows.append((t, wall, raw))
    out = np.zeros(len(rows), dtype=READ_DTYPE)
    if rows:
        out["t"], out["wall"], out["raw"] = zip(*rows)
    return out


def frames_of_reads(reads: np.ndarray, data_bytes: int, wire_stamps: bool) -> np.ndarray:
    """The data frames of :data:`READ_DTYPE` records as :func:`~hil.recording.mf4.can_frame_dtype`
    records: each at its read's run time, or with ``wire_stamps`` at the read's run time less
    the frame's age by the server's time stamp (see the module doc)."""
    from hil.transport.socketcand_tap import parse_frames

    frames: list[tuple[int, bool, int, bytes, bool]] = []
    times: list[float] = []
    for t_read, wall_s, raw in zip(reads["t"].tolist(), reads["wall"].tolist(), reads["raw"].tolist()):
        for cid, ext, stamp, data in parse_frames(raw):
            frames.append((cid, ext, len(data), data, False))
            times.append(t_read - max(0.0, wall_s - stamp) if wire_stamps else t_read)
    return pack_frames(frames, np.asarray(times, dtype=np.float64), data_bytes)


def bus_label(config: Mapping[str, Any]) -> str:
    """A short name of the bus (the CAN group's acquisition source), e.g. ``virtual robot-hil``."""
    where = config.get("channel", "")
    if config.get("interface") == "socketcand":
        where = f"{config.get('host', '')}:{config.get('port', '')} {where}".strip()
    return f"{config.get('interface', 'can')} {where}".strip()


class CanMonitor:
    """Log every data frame on a CAN bus into a ring (see the module doc).

    Args:
        config: kwargs for ``can.Bus`` (the backend's ``can`` options).
        clock: maps a frame's receive time stamp (s) to the run's time (s).
        capacity: frames the ring holds (how far the writer may fall behind).
    """

    def __init__(self, config: Mapping[str, Any], clock: Callable[[float], float], *,
                 capacity: int = 1 << 16, wire_stamps: bool = False) -> None:
        self.config = dict(config)
        self.wire_stamps = bool(wire_stamps)
        #: on socketcand: the ring holds raw reads (:meth:`drain_reads`), not frames
        self.raw = self.config.get("interface") == "socketcand"
        self.data_bytes = 64 if self.config.get("fd") else 8
        self.clock = clock
        self.capacity = int(capacity)
        # the listener stores the frame object and its run time only (cheap: the loop shares
        # the GIL with it); the writer thread packs them into records
        self._msgs: list[Any] = [None] * self.capacity  # a can.Message, or (read wall s, raw bytes)
        self._t = np.zeros(self.capacity, dtype=np.float64)
        self._head = 0       # frames pushed (listener thread only)
        self._tail = 0       # frames drained (writer thread only)
        self.dropped = 0     # listener thread only
        self._bus: Any = None
        self._notifier: Any = None

    @property
    def label(self) -> str:
        """The bus's short name (the CAN group's acquisition source, :func:`bus_label`)."""
        return bus_label(self.config)

    @property
    def received(self) -> int:
        """Entries kept so far (dropped ones not counted): frames, or on socketcand raw reads."""
        return self._head

    def start(self) -> "CanMonitor":
        """Open the monitor's own connection to the bus and start listening."""
        if self.raw:
            from hil.transport.canhub import in_process_hub
            from hil.transport.socketcand_tap import SocketcandTap

            c = self.config
            host, port = c.get("host", "127.0.0.1"), int(c.get("port", 29536))
            hub = in_process_hub(host, port)
            if hub is not None:  # the hub of this process: its reads handed over directly
                self._bus = hub.attach(c["channel"], self.on_raw_read)
            else:
                self._bus = SocketcandTap(host, port, c["channel"], self.on_raw_read).start()
            return self
        import can

        self._bus = can.Bus(**self.config)
        self._notifier = can.Notifier(self._bus, [self.on_message_received], timeout=0.05)
        return self

    # ------------------------------------------------------------------ listener thread
    def on_message_received(self, msg: Any) -> None:
        """Keep one frame in the ring (a python-can listener callback)."""
        head = self._head
        if head - self._tail >= self.capacity:
            self.dropped += 1
            return
        i = head % self.capacity
        self._t[i] = self.clock(msg.timestamp)
        self._msgs[i] = msg
        self._head = head + 1

    def on_raw_read(self, wall_s: float, raw: bytes) -> None:
        """Keep one socketcand read (whole elements) and its run time (the tap's callback)."""
        head = self._head
        if head - self._tail >= self.capacity:
            self.dropped += raw.count(b"< frame ")
            return
        i = head % self.capacity
        self._t[i] = self.clock(wall_s)
        self._msgs[i] = (wall_s, raw)
        self._head = head + 1

    # ------------------------------------------------------------------ writer thread
    def drain(self) -> np.ndarray:
        """The data frames received since the last drain as :func:`~hil.recording.mf4.can_frame_dtype`
        records, oldest first (error and remote frames left out)."""
        if self.raw:
            return frames_of_reads(read_records(self.drain_reads()), self.data_bytes, self.wire_stamps)
        items, t = self._take()
        keep = [k for k, m in enumerate(items) if not (m.is_error_frame or m.is_remote_frame)]
        if len(keep) != len(items):
            items, t = [items[k] for k in keep], t[keep]
        return pack_frames([(m.arbitration_id, m.is_extended_id, m.dlc, m.data, not m.is_rx) for m in items],
                           t, self.data_bytes)

    def drain_reads(self) -> list[tuple[float, float, bytes]]:
        """On socketcand: the raw reads since the last drain, ``(run time s, wall time s, bytes)``
        each, oldest first (:func:`read_records` packs them for another process)."""
        items, t = self._take()
        return [(ti, wall, raw) for ti, (wall, raw) in zip(t.tolist(), items)]

    def _take(self) -> tuple[list[Any], np.ndarray]:
        tail, head = self._tail, self._head
        idx = np.arange(tail, head) % self.capacity
        items = [self._msgs[i] for i in idx]
        t = self._t[idx]
        for i in idx:
            self._msgs[i] = None
        self._tail = head
        return items, t

    def stop(self) -> None:
        """Stop listening and close the monitor's connection (idempotent)."""
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None
