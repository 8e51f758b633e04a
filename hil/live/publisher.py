"""The live view's helper process: the Foxglove server, the publisher and the JSON-lines
parameter server, off the loop's process (``python -m hil.live.publisher --fd N``, started by
:class:`hil.live.session.LiveSession`).

Topics (JSON): ``/signals/<group>`` — the selected signals of a group (``joint``, ``tool``,
``plant`` ...), decimated to ``rate_hz``, as ``{"t_s": .., "<owner>": {"<quantity>": ..}}`` so
that a plot path reads ``/signals/joint.joint1.q_rad``; the log time of every message is the
bench time of its tick (ns). ``/ctl/state`` — controller state, source and fault on change;
``/events`` (foxglove.Log) — the bench's events (parameter changes, faults, marks), each once;
``/tf`` (foxglove.FrameTransforms) and ``/robot/links`` — the joint frames and the arm;
``/analysis/accel_spectrum`` — the end-acceleration spectrum. Parameters: the bench's registry
(:mod:`hil.params`) through :class:`BenchParams`, readable and writable from Foxglove's
parameter panel and ``robot-hil param``.

Fed by the bench (:mod:`hil.live.session`): the rows through a shared-memory
:class:`~hil.recording.ring.RowRing` (drained every 10 ms), everything else as messages on the
connection — ``("events", [(tick, text), ...])``, ``("state", (state, source, fault), t_s)``,
``("changed", [(name, value), ...])`` (parameters now in force), ``("reply", id, ok, value)``
(to this helper's ``("param", id, op, args)``), ``("sinks", group)`` (answered ``("sinks",
group, bool)``: a client subscribed to the group's topic), ``("close",)`` (publish the rest,
stop the servers, answer ``("closed", stats)``, exit 0). The helper answers ``("ready", pid,
port, param_port)`` once its servers listen, and ends by itself when its bench is gone.
"""

from __future__ import annotations

import collections
import itertools
import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Sequence

import numpy as np

from controller.robot import Robot
from hil.helper_process import attach_block, helper_main
from hil.live.config import LiveConfig
from hil.live.pose import link_points, link_transforms, quaternion
from hil.params import ParamError
from hil.recording.ring import RowRing

__all__ = ["BenchParams", "LiveSpec", "accel_spectrum", "serve"]

_ANSWER_S = 5.0   # how long a parameter request waits for the bench
_CHANGED_AFTER_S = 0.02   # a change's news is published this long after it came


@dataclass(frozen=True)
class LiveSpec:
    """What the helper needs (sent pickled as the first message): the settings, the ring
    (block name, row width, rows held), the tick period (s), the row's columns — per group its
    selected columns and (owner, quantity) names, the time, q, q_set and accelerometer columns —
    and the robot (its frames)."""

    cfg: LiveConfig
    shm_name: str
    width: int
    capacity: int
    period_s: float
    groups: dict[str, tuple[tuple[int, ...], tuple[tuple[str, str], ...]]]
    t_col: int
    q_cols: tuple[int, ...]
    qs_cols: tuple[int, ...]
    acc_cols: tuple[int, ...]
    robot: Robot


def accel_spectrum(a: np.ndarray, period_s: float, max_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude spectrum of samples ``a`` (n x k, m/s²) taken every ``period_s`` s: Hann
    window, mean removed, scaled so that a sine of amplitude A on a bin shows A; frequencies
    (Hz) up to ``max_hz``."""
    n = a.shape[0]
    w = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n) / n)  # periodic Hann
    amp = np.abs(np.fft.rfft((a - a.mean(axis=0)) * w[:, None], axis=0)) * (2.0 / w.sum())
    f = np.fft.rfftfreq(n, period_s)
    keep = f <= max_hz
    return f[keep], amp[keep]


class BenchParams:
    """The bench's parameter registry seen from the helper (what :class:`hil.param_server`
    and the Foxglove listener call): each call a request to the bench, which validates it where
    the parameter is defined; a refusal raises :class:`~hil.params.ParamError` (its one line)."""

    def __init__(self, link: "_Link") -> None:
        self._link = link

    def describe(self) -> list[dict[str, Any]]:
        return self._link.call("list")

    def get(self, name: str) -> Any:
        return self._link.call("get", name)

    def request(self, name: str, value: Any) -> Any:
        """Validated and queued by the bench (applied at the start of its next tick)."""
        return self._link.call("set", name, value)

    def values(self, names: Sequence[str] | None, pending: bool = False) -> list[tuple[str, Any]]:
        """(name, value) of ``names`` (None: all); ``pending``: a queued write's value."""
        return self._link.call("values", None if names is None else list(names), pending)

    def request_many(self, writes: Sequence[tuple[str, Any]]) -> list[tuple[str, Any, str | None]]:
        """Several writes in one request: per write (name, the value that will be in force,
        the refusal's line or None); unknown names left out of the values."""
        return self._link.call("set_many", list(writes))


class _Link:
    """The helper's end of the connection: a receiving thread stores what the bench sends;
    requests wait for their reply."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        self._replies: dict[int, tuple[bool, Any]] = {}
        self._ids = itertools.count(1)
        self.events: collections.deque = collections.deque()
        self.state: tuple | None = None
        self.changed: collections.deque = collections.deque()
        self.closing = threading.Event()
        self.gone = threading.Event()
        self.publisher: "_Publisher | None" = None

    def send(self, msg: tuple) -> None:
        with self._send_lock:
            self.conn.send(msg)

    def call(self, op: str, *args: Any) -> Any:
        rid = next(self._ids)
        try:
            self.send(("param", rid, op, args))
        except OSError:
            raise ParamError("the bench is gone") from None
        end = time.monotonic() + _ANSWER_S
        with self._cond:
            while rid not in self._replies:
                left = end - time.monotonic()
                if left <= 0 or self.gone.is_set():
                    raise ParamError(f"the bench did not answer '{op}'")
                self._cond.wait(min(left, 0.1))
            ok, value = self._replies.pop(rid)
        if not ok:
            raise ParamError(value)
        return value

    def receive(self) -> None:
        """The receiving thread (until the bench closes the connection)."""
        while True:
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "events":
                self.events.extend(msg[1])
            elif kind == "state":
                self.state = (msg[1], msg[2])
            elif kind == "changed":
                self.changed.append((time.monotonic(), msg[1]))
            elif kind == "reply":
                with self._cond:
                    self._replies[msg[1]] = (msg[2], msg[3])
                    self._cond.notify_all()
            elif kind == "sinks":
                pub = self.publisher
                self.send(("sinks", msg[1], pub is not None and pub.subscribed(msg[1])))
            elif kind == "close":
                self.closing.set()
        self.gone.set()
        self.closing.set()


def _listener_base() -> type:
    from foxglove.websocket import ServerListener

    return ServerListener


class _Listener(_listener_base()):  # type: ignore[misc]
    """Foxglove server listener: parameters from the bench's registry."""

    def __init__(self, pub: "_Publisher") -> None:
        self.pub = pub

    def on_get_parameters(self, client: Any, param_names: list[str], request_id: str | None = None) -> list:
        return self.pub.foxglove_params(param_names or None)

    def on_set_parameters(self, client: Any, parameters: list, request_id: str | None = None) -> list:
        import foxglove

        try:
            answers = self.pub.params.request_many([(p.name, p.get_value()) for p in parameters])
        except ParamError as exc:   # the bench did not answer
            self.pub.server.publish_status(str(exc), foxglove.StatusLevel.Warning)
            return []
        for name, _value, refused in answers:
            if refused is not None:  # refused: tell the client, keep the old value
                self.pub.log_event(f"param {name} refused: {refused}", level="WARNING")
                self.pub.server.publish_status(refused, foxglove.StatusLevel.Warning)
        # the reply is the value that will be in force (pending if accepted)
        return self.pub._parameters([(n, v) for n, v, _ in answers if v is not None])


class _Publisher:
    """The Foxglove server and what it publishes (see the module doc)."""

    def __init__(self, spec: LiveSpec, rows: RowRing, params: BenchParams) -> None:
        import foxglove
        from foxglove import Capability, Channel, Context
        from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel

        self.spec, self.rows, self.params = spec, rows, params
        cfg = spec.cfg
        self.every = max(1, int(round(1.0 / (cfg.rate_hz * spec.period_s))))
        self.tf_every = max(1, int(round(1.0 / (cfg.transform_hz * spec.period_s))))
        self._spec_n = int(2 ** round(math.log2(max(64.0, cfg.spectrum_window_s / spec.period_s))))
        self._spec_every = max(1, int(round(1.0 / (cfg.spectrum_hz * spec.period_s))))
        self._acc_hist = np.zeros((self._spec_n, 3))
        self._acc_n = 0
        self._q = np.asarray(spec.q_cols)
        self._qs = np.asarray(spec.qs_cols)
        self._acc = np.asarray(spec.acc_cols)
        self._groups = {g: (np.asarray(cols), names) for g, (cols, names) in spec.groups.items()}
        self._ticks = np.zeros(rows.capacity, dtype=np.int64)
        self._buf = np.zeros((rows.capacity, spec.width))
        self.published = 0
        self._t_last = 0.0   # the bench time of the last row taken (s)
        self._log_lock = threading.Lock()
        self.ctx = Context()
        self._chan = {g: Channel(f"/signals/{g}", context=self.ctx) for g in self._groups}
        self._state_chan = Channel("/ctl/state", context=self.ctx)
        self._log_chan = LogChannel("/events", context=self.ctx)
        self._spec_chan = Channel("/analysis/accel_spectrum", context=self.ctx)
        self._tf_chan = FrameTransformsChannel("/tf", context=self.ctx)
        self._arm_chan = SceneUpdateChannel("/robot/links", context=self.ctx)
        self.server = foxglove.start_server(name="robot-hil", host=cfg.host, port=cfg.port,
                                            capabilities=[Capability.Parameters],
                                            server_listener=_Listener(self), context=self.ctx)

    def subscribed(self, group: str) -> bool:
        """A client is subscribed to ``/signals/<group>``."""
        chan = self._chan.get(group)
        return chan is not None and chan.has_sinks()

    # ---------------------------------------------------------------- publishing
    def publish(self, link: _Link) -> None:
        """The rows the ring holds, then the bench's events, state and parameter changes."""
        n = self.rows.drain(self._ticks, self._buf)
        if n:
            self._t_last = float(self._buf[n - 1, self.spec.t_col])
        for k in range(n):
            tick, row = int(self._ticks[k]), self._buf[k]
            if tick % self.every == 0:
                self._publish_row(row)
            if tick % self.tf_every == 0:
                self._publish_tf(row)
            self._acc_hist[self._acc_n % self._spec_n] = row[self._acc]
            self._acc_n += 1
            if tick % self._spec_every == 0 and self._acc_n >= self._spec_n:
                self._publish_spectrum(row)
        while link.events:
            tick, text = link.events.popleft()
            self.log_event(text, "ERROR" if "FAULT" in text else "INFO", t_s=tick * self.spec.period_s)
        if link.state is not None:
            (state, source, fault), t = link.state
            link.state = None
            self._state_chan.log({"t_s": t, "state": state, "source": source, "fault": fault,
                                  "dropped": self.rows.dropped}, log_time=int(round(t * 1e9)))
        # parameters now in force, to the panels: a round after their news came (the answer to
        # the write that made the change goes to its client first)
        while link.changed and time.monotonic() - link.changed[0][0] >= _CHANGED_AFTER_S:
            self.server.publish_parameter_values(self._parameters(link.changed.popleft()[1]))

    def _publish_row(self, row: np.ndarray) -> None:
        t = float(row[self.spec.t_col])
        log_time = int(round(t * 1e9))
        for g, (cols, names) in self._groups.items():
            msg: dict[str, Any] = {"t_s": t}
            for c, (owner, qty) in zip(cols, names):
                v = float(row[c])
                msg.setdefault(owner, {})[qty] = v if math.isfinite(v) else None
            if g == "joint":  # following error, setpoint − measured (rad), for the joint-error plot
                err = row[self._qs] - row[self._q]
                for j in range(6):
                    msg.setdefault(f"joint{j + 1}", {})["follow_err_rad"] = float(err[j])
            self._chan[g].log(msg, log_time=log_time)
            self.published += 1

    def _publish_tf(self, row: np.ndarray) -> None:
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3

        t = float(row[self.spec.t_col])
        sec = int(t)
        ts = Timestamp(sec=sec, nsec=int(round((t - sec) * 1e9)) % 1_000_000_000)
        tfs = []
        for parent, child, m in link_transforms(self.spec.robot, row[self._q]):
            x, y, z, w = quaternion(m[:3, :3])
            tfs.append(FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                                      translation=Vector3(x=float(m[0, 3]), y=float(m[1, 3]), z=float(m[2, 3])),
                                      rotation=Quaternion(x=x, y=y, z=z, w=w)))
        self._tf_chan.log(FrameTransforms(transforms=tfs), log_time=int(round(t * 1e9)))
        self._arm_chan.log(self._arm_scene(row, ts), log_time=int(round(t * 1e9)))

    def _arm_scene(self, row: np.ndarray, ts: Any) -> Any:
        """The arm as a thick line through the frame origins, in the world frame."""
        from foxglove.messages import (Color, LinePrimitive, LinePrimitiveLineType, Point3, SceneEntity,
                                       SceneUpdate)

        pts = [Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))
               for p in link_points(self.spec.robot, row[self._q])]
        line = LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.05, scale_invariant=False,
                             points=pts, color=Color(r=1.0, g=0.55, b=0.1, a=0.9))
        return SceneUpdate(entities=[SceneEntity(timestamp=ts, frame_id="world", id="arm", lines=[line])])

    def _publish_spectrum(self, row: np.ndarray) -> None:
        """The end-acceleration spectrum of the last window (oldest sample first)."""
        a = np.roll(self._acc_hist, -(self._acc_n % self._spec_n), axis=0)
        period = self.spec.period_s
        f, amp = accel_spectrum(a, period, self.spec.cfg.spectrum_max_hz)
        t = float(row[self.spec.t_col])
        self._spec_chan.log({"t_s": t, "window_s": a.shape[0] * period, "freq_hz": f.tolist(),
                             "x_m_s2": amp[:, 0].tolist(), "y_m_s2": amp[:, 1].tolist(),
                             "z_m_s2": amp[:, 2].tolist()}, log_time=int(round(t * 1e9)))

    def log_event(self, text: str, level: str = "INFO", t_s: float | None = None) -> None:
        """One message on ``/events`` (``t_s``: its bench time; default: the last row's)."""
        from foxglove.messages import Log, LogLevel, Timestamp

        t = self._t_last if t_s is None else t_s
        sec = int(t)
        with self._log_lock:
            self._log_chan.log(Log(timestamp=Timestamp(sec=sec, nsec=int((t - sec) * 1e9) % 1_000_000_000),
                                   level=getattr(LogLevel, level.capitalize(), LogLevel.Info),
                                   message=text, name="robot-hil"), log_time=int(round(t * 1e9)))

    # ---------------------------------------------------------------- parameters
    @staticmethod
    def _parameters(values: Sequence[tuple[str, Any]]) -> list:
        from foxglove import Parameter, ParameterType

        return [Parameter(n, value=v) if isinstance(v, str)  # a list parameter
                else Parameter(n, value=float(v), type=ParameterType.Float64) for n, v in values]

    def foxglove_params(self, names: list[str] | None, pending: bool = False) -> list:
        try:
            return self._parameters(self.params.values(names, pending))
        except ParamError:
            return []


def serve(conn: Connection) -> int:
    """The helper's work: attach the ring, start the servers, publish every 10 ms until
    ``close`` or the bench's end (0)."""
    spec: LiveSpec = conn.recv()
    shm = attach_block(spec.shm_name)
    rows = RowRing.attach(shm.buf, spec.width, spec.capacity)
    try:
        return _serve(conn, spec, rows)
    finally:
        rows.release()
        shm.close()


def _serve(conn: Connection, spec: LiveSpec, rows: RowRing) -> int:
    link = _Link(conn)
    params = BenchParams(link)
    threading.Thread(target=link.receive, name="live-link", daemon=True).start()
    pub = _Publisher(spec, rows, params)
    link.publisher = pub
    param_server = None
    try:
        if spec.cfg.param_port >= 0:
            from hil.param_server import ParamServer

            param_server = ParamServer(params, host="127.0.0.1", port=spec.cfg.param_port).start()
        link.send(("ready", os.getpid(), int(pub.server.port),
                   None if param_server is None else param_server.port))
        parent = os.getppid()
        while not link.closing.wait(0.01) and os.getppid() == parent:
            try:
                pub.publish(link)
            except Exception as exc:  # one bad message never ends the live view
                print(f"live: publisher error: {exc}", file=sys.stderr)
        if not link.gone.is_set():
            pub.publish(link)   # the last rows and events
    finally:
        if param_server is not None:
            param_server.stop()
        pub.server.stop()
    if not link.gone.is_set():
        try:
            link.send(("closed", {"published": pub.published, "dropped": rows.dropped}))
        except OSError:   # the bench went meanwhile
            pass
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return helper_main("python -m hil.live.publisher", serve, argv)


if __name__ == "__main__":
    sys.exit(main())
