"""A streaming ASAM MDF 4.10 (``.mf4``) file writer that survives SIGKILL.

Written by hand (the blocks of the MDF 4 standard), because a streaming file must be readable
at every instant, which writing through ``asammdf.MDF.save`` (one write at the end) is not.
Any MDF4 reader (asammdf, its GUI, vendor tools) reads the result; our code is not needed.

Layout, in file order::

    ID   "UnFinMF " while recording, unfinalised flags 0x05 (CG cycle counters and the last
         DT block's length to be updated by the reader)
    HD   start time, comment XML (<HDcomment>: text + <common_properties>: the run's metadata)
    FH   file history (tool robot-hil)
    DG   one data group; record id of 1 byte when it has more than one channel group
    CG + CN ...   per channel group: master channel ``time`` (f8, s) then one CN per signal,
                  name TX, unit TX, comment TX
    DT   ONE data block, the last block of the file while recording: every chunk of records is
         appended to it and flushed to the OS (a SIGKILL keeps what the OS has).

A :class:`CanGroup` is a CAN bus-logging channel group as the ASAM MDF 4 bus-logging standard
lays it out: CG flagged "bus event" with an acquisition source (SI) of type bus, bus type CAN,
path separator ``.``; its master ``time`` then the structure channel ``CAN_DataFrame`` (a byte
array whose composition is the member channels ``CAN_DataFrame.BusChannel``, ``.ID`` (29 bits
used), ``.IDE``, ``.DLC``, ``.DataLength``, ``.Dir`` (0 Rx, 1 Tx) and ``.DataBytes`` (a fixed
byte array, ``DataLength`` of them valid)), every CN flagged "bus event". Bus-logging readers
(asammdf's ``extract_bus_logging``, vendor tools) recognise it as CAN traffic.

On :meth:`Mf4Stream.close` the EV blocks (markers) are appended after the data, the DT length,
the cycle counters and the HD event link are patched, the file is fsync'ed and only then the ID
becomes ``"MDF     "`` with no unfinalised flags. A file left unfinalised (SIGKILL, crash) is
finalised by the reader as the standard says: the DT block ends where the next block or the
file ends, cycle counts are the data length over the record length (a trailing partial record
is ignored). Events marked before a crash are lost with it; data up to the last flush is not.

A file may be begun by one process and continued by another (the bench writes the head, its
writer process appends): :meth:`Mf4Stream.detach` leaves it valid and unfinalised, and
``Mf4Stream(..., resume=True)`` with the same arguments and ``start_ns`` recomputes the layout,
checks the head byte for byte and appends.

Values are stored with each signal's dtype (:class:`hil.signals.Signal`), little endian; float
signals are stored as float64 and read back bit-exactly.
"""

from __future__ import annotations

import io
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Mapping, Sequence

import numpy as np

from hil.signals import Signal

__all__ = ["ChannelGroup", "CanGroup", "Mf4Stream", "MASTER_NAME", "EV_MARKER", "EV_TRIGGER",
           "can_frame_dtype"]

MASTER_NAME = "time"
EV_TRIGGER = 5
EV_MARKER = 6
_UNFIN_FLAGS = 0x1 | 0x4          # update CG cycle counters, update the last DT block's length
_ID_SIZE = 64
_HD_ADDR = 0x40
_COMMON = struct.Struct("<4s4xQQ")  # id, reserved, length, link count
_DT_ORDER = {"f": 4, "u": 0, "i": 2}  # numpy kind → MDF4 data type (little endian)
_DT_BYTES = 10                    # MDF4 data type: byte array
_CG_BUS_EVENT = 1 << 1            # CG flag: the group holds bus events
_CN_BUS_EVENT = 1 << 10           # CN flag: the channel is part of a bus event
_SI_BUS, _SI_BUS_CAN = 2, 2       # SI source type bus, bus type CAN
#: the members of ``CAN_DataFrame``: (name suffix, field, unit, description)
_CAN_MEMBERS = (("BusChannel", "bus", "", "bus channel (1: the bench's bus)"),
                ("ID", "id", "", "identifier (11 or 29 bit)"),
                ("IDE", "ide", "", "identifier extension (1: 29-bit identifier)"),
                ("DLC", "dlc", "", "data length code"),
                ("DataLength", "len", "", "data bytes in the frame"),
                ("Dir", "dir", "", "direction seen by the logger (0 Rx, 1 Tx)"),
                ("DataBytes", "data", "", "data bytes (the first DataLength are valid)"))


def can_frame_dtype(data_bytes: int = 8) -> np.dtype:
    """Packed record of one CAN frame: ``t`` (f8, s) then the ``CAN_DataFrame`` members."""
    return np.dtype([("t", "<f8"), ("bus", "u1"), ("id", "<u4"), ("ide", "u1"), ("dlc", "u1"),
                     ("len", "u1"), ("dir", "u1"), ("data", "u1", (int(data_bytes),))])


@dataclass(frozen=True)
class ChannelGroup:
    """One channel group of the file: a master ``time`` channel and ``signals`` after it.

    ``name`` becomes the group's acquisition name (e.g. ``"1 kHz"``, ``"every 10 ticks"``)."""

    name: str
    signals: tuple[Signal, ...]


@dataclass(frozen=True)
class CanGroup:
    """A CAN bus-logging channel group (see the module doc): frames appended with
    :meth:`Mf4Stream.append_frames` as :func:`can_frame_dtype` records.

    ``name``: the group's acquisition name; ``source``: the acquisition source's name (the bus,
    e.g. ``"virtual robot-hil"``); ``data_bytes``: the DataBytes width (8 classic, 64 CAN FD)."""

    name: str = "CAN"
    source: str = "CAN"
    data_bytes: int = 8


def _block(kind: bytes, links: Sequence[int], data: bytes) -> bytes:
    """One block: header, links, data (data padded to 8 bytes)."""
    pad = (-len(data)) % 8
    body = struct.pack(f"<{len(links)}Q", *links) + data + b"\0" * pad
    return _COMMON.pack(kind, 24 + len(body), len(links)) + body


def _text(kind: bytes, text: str) -> bytes:
    return _block(kind, (), text.encode("utf-8") + b"\0")


class _Out:
    """Append-only block writer keeping the file position."""

    def __init__(self, f: IO[bytes], pos: int) -> None:
        self.f, self.pos = f, pos

    def put(self, block: bytes) -> int:
        addr = self.pos
        self.f.write(block)
        self.pos += len(block)
        return addr

    def text(self, kind: bytes, s: str) -> int:
        return self.put(_text(kind, s)) if s else 0


def _escape(s: str) -> str:
    """XML character data: ``&``, ``<`` and ``>`` escaped (as ``xml.sax.saxutils.escape``, whose
    import pulls in urllib and http.client: 25 ms of every writer process's start)."""
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _xml_comment(tag: str, text: str, props: Mapping[str, str] | None = None) -> str:
    xml = f"<{tag}><TX>{_escape(text)}</TX>"
    if props:
        xml += "<common_properties>" + "".join(
            f'<e name="{_escape(str(k)).replace(chr(34), "&quot;")}">{_escape(str(v))}</e>'
            for k, v in props.items()) + "</common_properties>"
    return xml + f"</{tag}>"


class Mf4Stream:
    """An MF4 file being recorded (see the module doc for the layout and crash behaviour).

    Args:
        path: file to create (replaced if it exists).
        groups: the channel groups; their records go into the one data block.
        comment: the file's comment (HD).
        metadata: run metadata (robot, bench file, backend, git revision, seed ...), written as
            the HD comment's ``common_properties``.
        start_ns: the file's start time (ns since the epoch; default now).
        resume: continue a file another process began with the same arguments and then
            :meth:`detach`-ed (its head is checked byte for byte); records are appended to it.
    """

    def __init__(self, path: Path | str, groups: Sequence[ChannelGroup], *, comment: str = "",
                 metadata: Mapping[str, object] | None = None, start_ns: int | None = None,
                 resume: bool = False) -> None:
        if not groups or any(isinstance(g, ChannelGroup) and not g.signals for g in groups):
            raise ValueError("an MF4 stream needs at least one channel group with signals")
        self.path = Path(path)
        self.groups = tuple(groups)
        self._rid = len(self.groups) > 1
        self._dtypes = [self._record_dtype(g) for g in self.groups]
        self.cycles = [0] * len(self.groups)
        self.inexact = 0          # integer-channel values that were not integers (stored rounded)
        self._events: list[tuple[int, float, str, int]] = []  # (base, factor, label, type)
        self._closed = False
        self._comment, self._metadata = comment, dict(metadata or {})
        self._start_ns = time.time_ns() if start_ns is None else int(start_ns)
        if not resume:
            self._f = open(self.path, "wb")
            self._write_head(comment, self._metadata)
            return
        self._f = io.BytesIO()   # the same layout, computed again: the addresses of the blocks
        self._write_head(comment, self._metadata)
        head = self._f.getvalue()
        self._f = open(self.path, "r+b")
        if self._f.read(len(head)) != head or self._f.read(1):
            self._f.close()
            raise ValueError(f"{self.path}: not the freshly begun recording this stream resumes")
        self._f.seek(0, os.SEEK_END)

    # ------------------------------------------------------------------ layout
    def _record_dtype(self, g: ChannelGroup | CanGroup) -> np.dtype:
        if isinstance(g, CanGroup):
            frame = can_frame_dtype(g.data_bytes)
            fields = ([("rid", "u1")] if self._rid else []) + [
                (n, frame.fields[n][0]) for n in frame.names]
            return np.dtype(fields)
        names, formats = (["rid"], ["u1"]) if self._rid else ([], [])
        names.append("t")
        formats.append("<f8")
        for i, s in enumerate(g.signals):
            names.append(f"c{i}")
            formats.append("<" + s.dtype)
        return np.dtype({"names": names, "formats": formats})  # packed, no alignment

    def _write_head(self, comment: str, metadata: Mapping[str, object]) -> None:
        f = self._f
        f.write(self._id_block(finalised=False))
        hd_len = 24 + 6 * 8 + 32
        out = _Out(f, _HD_ADDR + hd_len)
        f.seek(out.pos)
        md_hd = out.text(b"##MD", _xml_comment("HDcomment", comment, metadata))
        md_fh = out.text(b"##MD", "<FHcomment><TX>recorded</TX><tool_id>robot-hil</tool_id>"
                                   "<tool_vendor>robot-hil</tool_vendor><tool_version>0.1.0"
                                   "</tool_version></FHcomment>")
        now_ns = self._start_ns
        fh = out.put(_block(b"##FH", (0, md_fh), struct.pack("<QhhB3x", now_ns, 0, 0, 0)))
        dg_addr = out.pos
        dg_len = 24 + 4 * 8 + 8
        out.pos += dg_len
        f.seek(out.pos)
        cg_addrs = []
        self._cg_addr: list[int] = []
        for gi, g in enumerate(self.groups):
            if isinstance(g, CanGroup):
                cn_first = self._write_can_channels(out, self._dtypes[gi])
                si = out.put(_block(b"##SI", (out.text(b"##TX", g.source), 0, 0),
                                    struct.pack("<BBB5x", _SI_BUS, _SI_BUS_CAN, 0)))
                flags, sep = _CG_BUS_EVENT, ord(".")
            else:
                cn_first = self._write_channels(out, g, self._dtypes[gi])
                si = flags = sep = 0
            acq = out.text(b"##TX", g.name)
            cg_addrs.append((cn_first, acq, gi, si, flags, sep))
        # channel groups (each links to the next one: write them in reverse to know the link)
        nxt = 0
        cg_blocks = []
        for cn_first, acq, gi, si, flags, sep in reversed(cg_addrs):
            rec = self._dtypes[gi].itemsize - (1 if self._rid else 0)
            cg_blocks.append((gi, cn_first, acq, rec, si, flags, sep))
        cg_first = 0
        for gi, cn_first, acq, rec, si, flags, sep in cg_blocks:
            block = _block(b"##CG", (nxt, cn_first, acq, si, 0, 0),
                           struct.pack("<QQHH4xII", gi + 1 if self._rid else 0, 0, flags, sep,
                                       rec, 0))
            nxt = cg_first = out.put(block)
            self._cg_addr.insert(0, nxt)
        self._dt_addr = out.pos
        self._write_at(dg_addr, _block(b"##DG", (0, cg_first, self._dt_addr, 0),
                                       struct.pack("<B7x", 1 if self._rid else 0)))
        f.seek(self._dt_addr)
        f.write(_COMMON.pack(b"##DT", 24, 0))    # length patched at close / by the reader
        self._data_bytes = 0
        self._hd = (dg_addr, fh, md_hd, now_ns)
        self._write_at(_HD_ADDR, self._hd_block(0))
        f.seek(0, os.SEEK_END)
        f.flush()

    def _write_channels(self, out: _Out, g: ChannelGroup, dt: np.dtype) -> int:
        """Write the CN chain of one group (master first); returns the first CN's address."""
        chans = [(MASTER_NAME, "s", "time of the tick (tick index x period)", "f8", 2, 1)]
        chans += [(s.name, s.unit, s.description, s.dtype, 0, 0) for s in g.signals]
        fields = ["t"] + [f"c{i}" for i in range(len(g.signals))]
        texts = []
        for (name, unit, desc, dtype, cn_type, sync), fld in zip(chans, fields):
            tx = out.text(b"##TX", name)
            un = out.text(b"##TX", unit)
            md = out.text(b"##TX", desc)
            texts.append((tx, un, md, dtype, cn_type, sync, dt.fields[fld][1]))
        base = 1 if self._rid else 0
        nxt = 0
        first = 0
        for tx, un, md, dtype, cn_type, sync, off in reversed(texts):
            d = np.dtype(dtype)
            data = struct.pack("<4BIIIIBBH6d", cn_type, sync, _DT_ORDER[d.kind], 0, off - base,
                               d.itemsize * 8, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            nxt = first = out.put(_block(b"##CN", (nxt, 0, tx, 0, 0, 0, un, md), data))
        return first

    def _write_can_channels(self, out: _Out, dt: np.dtype) -> int:
        """Write the CN chain of a CAN group: ``time``, then ``CAN_DataFrame`` whose
        composition links to its members; returns the first CN's address."""
        base = 1 if self._rid else 0

        def cn(links: tuple[int, ...], cn_type: int, sync: int, dtype: int, off: int,
               bits: int, flags: int) -> bytes:
            data = struct.pack("<4BIIIIBBH6d", cn_type, sync, dtype, 0, off - base, bits, flags,
                               0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            return _block(b"##CN", links, data)

        nxt = 0
        for suffix, fld, unit, desc in reversed(_CAN_MEMBERS):
            ftype, off = dt.fields[fld][:2]
            kind = _DT_BYTES if ftype.subdtype is not None else _DT_ORDER[ftype.kind]
            texts = (out.text(b"##TX", f"CAN_DataFrame.{suffix}"), out.text(b"##TX", unit),
                     out.text(b"##TX", desc))
            nxt = out.put(cn((nxt, 0, texts[0], 0, 0, 0, texts[1], texts[2]), 0, 0, kind, off,
                             ftype.itemsize * 8, _CN_BUS_EVENT))
        first_member = nxt
        off0 = dt.fields["bus"][1]
        size = dt.itemsize - off0
        frame = out.put(cn((0, first_member, out.text(b"##TX", "CAN_DataFrame"), 0, 0, 0, 0,
                            out.text(b"##TX", "one CAN data frame on the bus")),
                           0, 0, _DT_BYTES, off0, size * 8, _CN_BUS_EVENT))
        time_cn = cn((frame, 0, out.text(b"##TX", MASTER_NAME), 0, 0, 0, out.text(b"##TX", "s"),
                      out.text(b"##TX", "time the frame was received, on the run's time base")),
                     2, 1, _DT_ORDER["f"], dt.fields["t"][1], 64, _CN_BUS_EVENT)
        return out.put(time_cn)

    def _hd_block(self, ev_first: int) -> bytes:
        dg_addr, fh, md_hd, now_ns = self._hd
        return _block(b"##HD", (dg_addr, fh, 0, 0, ev_first, md_hd),
                      struct.pack("<QhhBBBBdd", now_ns, 0, 0, 0, 0, 0, 0, 0.0, 0.0))

    @staticmethod
    def _id_block(*, finalised: bool) -> bytes:
        return struct.pack("<8s8s8s4xH30xHH", b"MDF     " if finalised else b"UnFinMF ",
                           b"4.10    ", b"robothil", 410, 0 if finalised else _UNFIN_FLAGS, 0)

    def _write_at(self, addr: int, data: bytes) -> None:
        self._f.seek(addr)
        self._f.write(data)

    # ------------------------------------------------------------------ data
    def append(self, group: int, t_s: np.ndarray, values: np.ndarray, *, flush: bool = True) -> None:
        """Append ``len(t_s)`` records to channel group ``group``: ``values`` is
        ``(n, n_signals)`` float64 in the group's signal order, cast to each signal's dtype."""
        n = int(t_s.shape[0])
        if n == 0:
            return
        dt = self._dtypes[group]
        rec = np.empty(n, dtype=dt)
        if self._rid:
            rec["rid"] = group + 1
        rec["t"] = t_s
        for j, s in enumerate(self.groups[group].signals):
            col = values[:, j]
            if s.dtype[0] == "f":
                rec[f"c{j}"] = col
            else:
                r = np.rint(col)
                self.inexact += int(np.count_nonzero(r != col))
                rec[f"c{j}"] = r
        self._f.write(rec.tobytes())
        self._data_bytes += rec.nbytes
        self.cycles[group] += n
        if flush:
            self._f.flush()

    def append_frames(self, group: int, frames: np.ndarray, *, flush: bool = True) -> None:
        """Append CAN frames (:func:`can_frame_dtype` records) to the :class:`CanGroup` ``group``."""
        n = int(frames.shape[0])
        if n == 0:
            return
        rec = np.empty(n, dtype=self._dtypes[group])
        if self._rid:
            rec["rid"] = group + 1
        for name in frames.dtype.names:
            rec[name] = frames[name]
        self._f.write(rec.tobytes())
        self._data_bytes += rec.nbytes
        self.cycles[group] += n
        if flush:
            self._f.flush()

    def flush(self, *, sync: bool = False) -> None:
        """Hand buffered data to the OS (``sync``: and to the disk)."""
        self._f.flush()
        if sync:
            os.fsync(self._f.fileno())

    def event(self, t_s: float, label: str, *, kind: int = EV_MARKER, base: int | None = None,
              factor: float | None = None) -> None:
        """Mark an event at ``t_s`` (written as an EV block at close). ``base``/``factor``: the
        time as ``base * factor`` exactly (e.g. tick and period); default ``t_s * 1.0``."""
        if base is None or factor is None:
            base, factor = 1, float(t_s)
        self._events.append((int(base), float(factor), str(label), int(kind)))

    # ------------------------------------------------------------------ end
    def detach(self) -> None:
        """Close the file without finalising it (a valid unfinalised file), for another
        process to resume it (``resume=True``)."""
        self._closed = True
        self._f.flush()
        self._f.close()

    def close(self, *, metadata: Mapping[str, object] | None = None) -> None:
        """Finalise the file (see the module doc); idempotent. ``metadata``: more header
        metadata, merged over the one given at the start (a new HD comment block)."""
        if self._closed:
            return
        self._closed = True
        f = self._f
        f.seek(0, os.SEEK_END)
        out = _Out(f, f.tell())
        if out.pos % 8:
            out.put(b"\0" * (8 - out.pos % 8))
        if metadata:
            dg_addr, fh, _md, now_ns = self._hd
            md = out.text(b"##MD", _xml_comment("HDcomment", self._comment,
                                                {**self._metadata, **metadata}))
            self._hd = (dg_addr, fh, md, now_ns)
        nxt = 0
        for base, factor, label, kind in reversed(self._events):
            tx = out.text(b"##TX", label)
            data = struct.pack("<5B3xIHHqd", kind, 1, 0, 2, 0, 0, 0, 0, base, factor)
            nxt = out.put(_block(b"##EV", (nxt, 0, 0, tx, 0), data))
        self._write_at(self._dt_addr, _COMMON.pack(b"##DT", 24 + self._data_bytes, 0))
        for addr, cycles in zip(self._cg_addr, self.cycles):
            self._write_at(addr + 24 + 6 * 8 + 8, struct.pack("<Q", cycles))
        self._write_at(_HD_ADDR, self._hd_block(nxt))
        f.flush()
        os.fsync(f.fileno())
        self._write_at(0, self._id_block(finalised=True))
        f.flush()
        os.fsync(f.fileno())
        f.close()

    def __enter__(self) -> "Mf4Stream":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
