"""A live session, the bench's side: the live view runs in a helper process
(:mod:`hil.live.publisher`: the Foxglove server, the publisher, the parameter server), off the
loop's interpreter lock and pinned off its CPU; the bench feeds it and answers its parameter
requests.

* rows: the loop copies each tick's row into a ``multiprocessing.shared_memory``
  :class:`~hil.recording.ring.RowRing` (no lock, no system call, never blocks: a full ring drops
  and counts — the helper shows the count on ``/ctl/state``);
* a service thread of the bench process, asleep on the connection between its rounds (every
  ``_ROUND_S``), sends the helper the bench's events (its own :meth:`hil.events.EventStream.
  subscribe`: each event once), the controller's state on change and the parameters now in
  force after a change, and answers the helper's parameter requests from the bench's registry
  (:mod:`hil.params`): a write is validated there (refused with its one line) and queued, and
  the bench applies it at the start of its next tick, as any other write.

The helper's death while the bench runs (killed, or an error) is said loudly — one line on
stderr and an event ``live view lost: ...`` in the recording — and the run goes on without the
live view (:attr:`LiveSession.error`): the live view only observes the run (the recording is its
record, scenario steps may still write parameters), and stopping a motion half-way because a
display died would cost the experiment for nothing. The helper never outlives its bench: it
ends on the connection's end or its parent's change; :meth:`LiveSession.stop` waits for it
(and kills it if it hangs).
"""

from __future__ import annotations

import json
import queue
import sys
import threading
import time
import weakref
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controller.errors import RobotHilError, RunError
from hil.helper_process import closed_push, death_reason, end_process, free_block, off_loop_cpus, spawn
from hil.live.config import LiveConfig
from hil.live.publisher import LiveSpec
from hil.params import ParamError
from hil.recording.ring import RowRing, ring_bytes, row_dtype

__all__ = ["LiveError", "LiveSession", "param_values"]

#: the session's bench (:class:`hil.bench.Bench`: registry, params, events, controller, robot,
#: config, period_s, time_s, tick); not imported, so that the bench may import this module
Bench = Any

_ROUND_S = 0.02     # the service thread's round: events, state and changes to the helper
_START_S = 30.0     # how long the helper may take to start its servers


class LiveError(RunError):
    """The live view could not start (a port taken, the server failed); the message says why."""


def _nest(names: Sequence[str]) -> tuple[tuple[str, str], ...]:
    """(owner, quantity) of each signal name ``owner.quantity``."""
    return tuple((n.partition(".")[0], n.partition(".")[2]) for n in names)


def param_values(reg: Any, names: Sequence[str] | None, pending: bool = False) -> list[tuple[str, Any]]:
    """(name, value) of the registry's ``names`` (None: all; unknown ones left out);
    ``pending``: the value of a queued write where there is one."""
    out = []
    for n in (names if names is not None else reg.names()):
        if n in reg:
            v = reg.pending_value(n) if pending else None
            out.append((n, reg.get(n) if v is None else v))
    return out


def _write(reg: Any, name: str, value: Any) -> tuple[str, Any, str | None]:
    """One write of a client: (name, the value that will be in force, the refusal or None)."""
    try:
        return name, reg.request(name, value), None
    except ParamError as exc:   # the value in force stays (a queued write's, if any)
        return name, dict(param_values(reg, [name], pending=True)).get(name), str(exc)


def _answer(reg: Any, op: str, args: tuple) -> tuple[bool, Any]:
    """The registry's answer to one of the helper's requests: (ok, value or the refusal)."""
    try:
        if op == "list":
            return True, reg.describe()
        if op == "get":
            return True, reg.get(*args)
        if op == "set":
            return True, reg.request(*args)
        if op == "values":
            return True, param_values(reg, *args)
        if op == "set_many":
            return True, [_write(reg, name, value) for name, value in args[0]]
        return False, f"unknown op {op!r}"
    except ParamError as exc:
        return False, str(exc)
    except (ValueError, KeyError, TypeError) as exc:
        return False, f"bad request: {exc}"


class LiveSession:
    """Start with :meth:`start` (done by the bench when its config has ``live``); the loop
    calls :meth:`push` once per tick; :meth:`stop` at the bench's close."""

    def __init__(self, bench: "Bench", cfg: LiveConfig) -> None:
        self.bench, self.cfg = bench, cfg
        reg = bench.registry  # the columns of the bench's row, in its order
        sel = reg.select(cfg.signals)
        groups: dict[str, list[int]] = {}
        for col, sig in zip(sel.columns, sel.signals):
            groups.setdefault(sig.group, []).append(int(col))
        names = {int(c): s.name for c, s in zip(sel.columns, sel.signals)}
        width, cap = len(reg), max(64, int(cfg.ring_s / bench.period_s))
        self._shm = SharedMemory(create=True, size=ring_bytes(row_dtype(width), cap))
        self.ring = RowRing(width, cap, buffer=self._shm.buf)
        self._free = weakref.finalize(self, free_block, self._shm, (self.ring,))
        self._spec = LiveSpec(
            cfg, self._shm.name, width, cap, float(bench.period_s),
            {g: (tuple(cols), _nest([names[c] for c in cols])) for g, cols in groups.items()},
            reg.index("loop.t_s"),
            tuple(reg.index(f"joint{i}.q_rad") for i in range(1, 7)),
            tuple(reg.index(f"joint{i}.q_set_rad") for i in range(1, 7)),
            tuple(reg.index(f"tool.accel_{a}_m_s2") for a in "xyz"), bench.robot)
        #: the signal groups published, each on ``/signals/<group>``
        self.groups = tuple(groups)
        self._pace = (not bench.config.realtime) and cfg.pace == "realtime"
        self._t0: float | None = None
        #: the loop's call once per tick, ``push(tick, row)``: the row into the ring
        self.push = self._paced_push if self._pace else self.ring.push
        self._events = bench.events.subscribe()  # every bench event from now on, once
        self._changes_seen = 0
        self._state: tuple | None = None
        self._proc: Any = None
        self._conn: Any = None
        self._send_lock = threading.Lock()
        self._sinks: queue.Queue = queue.Queue()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self.port: int | None = None
        self.param_port: int | None = None
        self.pinning = "not pinned"
        #: the one-line reason when the helper died during the run (None: it did not)
        self.error: str | None = None
        #: the helper's figures at its close: messages published on /signals, rows dropped
        self.published = 0
        self.dropped = 0

    # ---------------------------------------------------------------- the loop's side
    def _paced_push(self, tick: int, row: np.ndarray) -> bool:
        """Virtual time paced to real time: the row in, then sleep while ahead of the clock."""
        kept = self.ring.push(tick, row)
        now = time.perf_counter()
        if self._t0 is None:
            self._t0 = now - row[0]
        ahead = self._t0 + row[0] - now
        if ahead > 0.002:
            time.sleep(ahead)
        return kept

    # ---------------------------------------------------------------- lifecycle
    @property
    def pid(self) -> int | None:
        """The helper's process id (once started)."""
        return None if self._proc is None else self._proc.pid

    @property
    def url(self) -> str:
        return f"ws://{self.cfg.host}:{self.port}"

    def start(self) -> "LiveSession":
        """Start the helper and wait until its servers listen; on a failure, nothing is left
        running and the error (one line) goes on."""
        try:
            return self._start()
        except RobotHilError:
            self.stop()
            raise
        except Exception as exc:
            self.stop()
            raise LiveError(f"cannot start the live view on {self.cfg.host}:{self.cfg.port}: {exc}") from None
        except BaseException:
            self.stop()
            raise

    def _start(self) -> "LiveSession":
        self._proc, self._conn, self.pinning = spawn("hil.live.publisher", off_loop_cpus())
        self._conn.send(self._spec)
        if not self._conn.poll(_START_S):
            raise LiveError(f"cannot start the live view on {self.cfg.host}:{self.cfg.port}: "
                            f"its process did not answer in {_START_S:g} s")
        try:
            msg = self._conn.recv()
        except (EOFError, OSError):
            msg = ("error", death_reason(self._proc))
        if msg[0] != "ready":
            raise LiveError(f"cannot start the live view on {self.cfg.host}:{self.cfg.port}: {msg[1]}")
        _, _pid, self.port, self.param_port = msg
        self._shm.unlink()   # attached by the helper: no name is left behind whoever dies
        self._thread = threading.Thread(target=self._serve, args=(weakref.ref(self), self._conn),
                                        name="robot-hil-live", daemon=True)
        self._thread.start()
        if self.cfg.port_file:
            p = Path(self.cfg.port_file)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps({"foxglove": self.url, "param_port": self.param_port}) + "\n")
        print(f"live: Foxglove WebSocket on {self.url}"
              + (f", parameters on 127.0.0.1:{self.param_port}" if self.param_port is not None else ""),
              file=sys.stderr, flush=True)
        return self

    def subscribed(self, group: str, timeout_s: float = 5.0) -> bool:
        """A Foxglove client is subscribed to ``/signals/<group>`` (asked of the helper)."""
        if self.error is not None or self._thread is None:
            return False
        self._send(("sinks", group))
        try:
            return bool(self._sinks.get(timeout=timeout_s))
        except queue.Empty:
            return False

    def stop(self) -> None:
        """The last events to the helper, which publishes the rest and ends (waited for; killed
        if it hangs); the ring released, the ports file removed."""
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout=15)
            self._thread = None
        if self._conn is not None:
            self._conn.close()
        if self._proc is not None:
            end_process(self._proc)
        self.dropped = self.ring.dropped if self.ring._hdr is not None else self.dropped
        self.push = closed_push
        self._free()
        if self.cfg.port_file:
            Path(self.cfg.port_file).unlink(missing_ok=True)

    # ---------------------------------------------------------------- the service thread
    def _send(self, msg: tuple) -> None:
        try:
            with self._send_lock:
                self._conn.send(msg)
        except OSError:   # the helper is gone: the service thread says why
            pass

    @staticmethod
    def _serve(ref: "weakref.ref[LiveSession]", conn: Any) -> None:
        """Rounds of: the helper's requests answered, the bench's news sent; at close, the last
        news and ``close``, then its answer awaited. Holds its session weakly."""
        closing_sent = False
        while True:
            try:
                ready = conn.poll(_ROUND_S)
                msg = conn.recv() if ready else None
            except (EOFError, OSError):
                self = ref()
                if self is not None and not self._closing.is_set():
                    self._lost(death_reason(self._proc))
                return
            self = ref()
            if self is None:
                conn.close()
                return
            if msg is not None:
                if msg[0] == "param":
                    ok, value = (_answer(self.bench.params, msg[2], msg[3]) if not closing_sent
                                 else (False, "the bench is closing"))
                    self._send(("reply", msg[1], ok, value))
                elif msg[0] == "sinks":
                    self._sinks.put(msg[2])
                elif msg[0] == "closed":
                    self.published = int(msg[1]["published"])
                    return
                elif msg[0] == "error":
                    self._lost(msg[1])
                    return
            if not closing_sent:
                self._news()
                if self._closing.is_set():
                    self._send(("close",))
                    closing_sent = True
            del self

    def _news(self) -> None:
        """The bench's events, state and parameter changes since the last round, to the helper."""
        events = self._events.take()
        if events:
            self._send(("events", [(e.tick, e.text) for e in events]))
        b = self.bench
        ctl = b.controller
        state = (ctl.state.value, ctl.modes.source.value, ctl.fault)
        if state != self._state:
            self._state = state
            self._send(("state", state, b.time_s))
        changes = b.params.changes
        if len(changes) > self._changes_seen:  # parameter panel updates
            names = list(dict.fromkeys(c[1] for c in changes[self._changes_seen:]))
            self._changes_seen = len(changes)
            self._send(("changed", param_values(b.params, names)))

    def _lost(self, why: str) -> None:
        """The helper died during the run: said on stderr and in the recording; the run goes on."""
        if self.error is not None:
            return
        self.error = (f"the live view process failed ({why}): the run goes on without the live "
                      f"view and its parameter server")
        print(f"robot-hil: warning: {self.error}", file=sys.stderr, flush=True)
        self.bench.events.put(self.bench.tick, f"live view lost: {why}")
