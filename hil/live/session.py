"""A live session: the Foxglove server, the publisher thread and the parameter server of one
bench (see :mod:`hil.live`).

Topics (JSON): ``/signals/<group>`` — the selected signals of a group (``joint``, ``tool``,
``plant`` ...), decimated to ``rate_hz``, as ``{"t_s": .., "<owner>": {"<quantity>": ..}}`` so
that a plot path reads ``/signals/joint.joint1.q_rad``; the log time of every message is the
bench time of its tick (ns). ``/ctl/state`` — controller state, source and fault on change;
``/events`` (foxglove.Log) — recording events (parameter changes, faults, marks);
``/tf`` (foxglove.FrameTransforms) — the joint frames. Parameters: the bench's registry
(:mod:`hil.params`), readable and writable from Foxglove's parameter panel.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from controller.errors import RobotHilError, RunError
from hil.live.config import LiveConfig
from hil.live.pose import link_points, link_transforms, quaternion
from hil.live.ring import LiveRing

#: the session's bench (:class:`hil.bench.Bench`: registry, params, events, controller, robot,
#: config, period_s, time_s); not imported, so that the bench may import this module
Bench = Any


def _nest(names: list[str]) -> list[tuple[str, str]]:
    out = []
    for n in names:
        owner, _, qty = n.partition(".")
        out.append((owner, qty))
    return out


def _listener_base() -> type:
    from foxglove.websocket import ServerListener

    return ServerListener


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


class _Listener(_listener_base()):  # type: ignore[misc]
    """Foxglove server listener: parameters from the bench's registry."""

    def __init__(self, session: "LiveSession") -> None:
        self.s = session

    def on_get_parameters(self, client: Any, param_names: list[str], request_id: str | None = None) -> list:
        return self.s.foxglove_params(param_names or None)

    def on_set_parameters(self, client: Any, parameters: list, request_id: str | None = None) -> list:
        import foxglove

        names = []
        for p in parameters:
            names.append(p.name)
            try:
                self.s.bench.params.request(p.name, p.get_value())
            except Exception as exc:  # refused: tell the client, keep the old value
                self.s.refused += 1
                self.s.log_event(f"param {p.name} refused: {exc}", level="WARNING")
                if self.s.server is not None:
                    self.s.server.publish_status(str(exc), foxglove.StatusLevel.Warning)
        # the reply is the value that will be in force (pending if accepted)
        return self.s.foxglove_params(names, pending=True)


class LiveError(RunError):
    """The live view could not start (a port taken, the server failed); the message says why."""


class LiveSession:
    """Start with :meth:`start` (done by the bench when its config has ``live``)."""

    def __init__(self, bench: "Bench", cfg: LiveConfig) -> None:
        self.bench, self.cfg = bench, cfg
        reg = bench.registry  # the columns of the bench's row, in its order
        sel = reg.select(cfg.signals)
        self._cols = sel.columns
        groups: dict[str, list[int]] = {}
        for i, sig in enumerate(sel.signals):
            groups.setdefault(sig.group, []).append(i)
        self._groups = {g: (np.asarray(ix), _nest([sel.signals[i].name for i in ix])) for g, ix in groups.items()}
        self._t_col = reg.index("loop.t_s")
        self._src_col = reg.index("ctl.source")
        self._q_cols = np.asarray([reg.index(f"joint{i}.q_rad") for i in range(1, 7)])
        self._qs_cols = np.asarray([reg.index(f"joint{i}.q_set_rad") for i in range(1, 7)])
        self._acc_cols = np.asarray([reg.index(f"tool.accel_{a}_m_s2") for a in "xyz"])
        self._spec_n = int(2 ** round(math.log2(max(64.0, cfg.spectrum_window_s / bench.period_s))))
        self._acc_hist = np.zeros((self._spec_n, 3))
        self._acc_n = 0
        self._spec_every = max(1, int(round(1.0 / (cfg.spectrum_hz * bench.period_s))))
        self.every = max(1, int(round(1.0 / (cfg.rate_hz * bench.period_s))))
        self.tf_every = max(1, int(round(1.0 / (cfg.transform_hz * bench.period_s))))
        cap = max(64, int(cfg.ring_s / bench.period_s))
        self.ring = LiveRing(len(reg), cap)
        self.published = 0
        self.refused = 0
        self.server: Any = None
        self.param_server: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pace = (not bench.config.realtime) and cfg.pace == "realtime"
        self._t0: float | None = None
        self._events = bench.events.subscribe()  # every bench event from now on, once
        self._changes_seen = 0
        self._state: tuple | None = None
        self._log_lock = threading.Lock()

    # ---------------------------------------------------------------- the loop's side
    def push(self, row: np.ndarray) -> None:
        """Loop thread, once per tick after the row is filled: copy it; pace virtual time."""
        self.ring.push(row)
        if self._pace:
            now = time.perf_counter()
            if self._t0 is None:
                self._t0 = now - row[0]
            ahead = self._t0 + row[0] - now
            if ahead > 0.002:
                time.sleep(ahead)

    # ---------------------------------------------------------------- lifecycle
    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.cfg.host}:{self.port}"

    def start(self) -> "LiveSession":
        """Start the servers and the publisher thread; on a failure part-way, what was started is
        stopped again before the error goes on."""
        try:
            return self._start()
        except RobotHilError:
            self.stop()
            raise
        except Exception as exc:  # e.g. the port is taken: one line, nothing left running
            self.stop()
            raise LiveError(f"cannot start the live view on {self.cfg.host}:{self.cfg.port}: {exc}") from None
        except BaseException:
            self.stop()
            raise

    def _start(self) -> "LiveSession":
        import foxglove
        from foxglove import Capability, Channel, Context
        from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel

        self.ctx = Context()
        self._chan = {g: Channel(f"/signals/{g}", context=self.ctx) for g in self._groups}
        self._state_chan = Channel("/ctl/state", context=self.ctx)
        self._log_chan = LogChannel("/events", context=self.ctx)
        self._spec_chan = Channel("/analysis/accel_spectrum", context=self.ctx)
        self._tf_chan = FrameTransformsChannel("/tf", context=self.ctx)
        self._arm_chan = SceneUpdateChannel("/robot/links", context=self.ctx)
        self.server = foxglove.start_server(name="robot-hil", host=self.cfg.host, port=self.cfg.port,
                                            capabilities=[Capability.Parameters], server_listener=_Listener(self),
                                            context=self.ctx)
        if self.cfg.param_port >= 0:
            from hil.param_server import ParamServer

            self.param_server = ParamServer(self.bench.params, host="127.0.0.1", port=self.cfg.param_port).start()
        # a second Python thread in a real-time run: hand the GIL back to the loop quickly
        # (hil.loop notes the same); restored when the session stops
        self._switch = sys.getswitchinterval()
        if self.bench.config.realtime and self._switch > 1e-4:
            sys.setswitchinterval(1e-4)
        self._thread = threading.Thread(target=self._run, name="robot-hil-live", daemon=True)
        self._thread.start()
        if self.cfg.port_file:
            p = Path(self.cfg.port_file)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps({"foxglove": self.url, "param_port": self.param_port}) + "\n")
        print(f"live: Foxglove WebSocket on {self.url}"
              + (f", parameters on 127.0.0.1:{self.param_port}" if self.param_server else ""),
              file=sys.stderr, flush=True)
        return self

    @property
    def param_port(self) -> int | None:
        return None if self.param_server is None else self.param_server.port

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        try:
            if self.server is not None:
                self._publish()  # the last rows and events
        except Exception as exc:  # the servers below are stopped whatever happens here
            print(f"live: publisher error: {exc}", file=sys.stderr)
        sys.setswitchinterval(getattr(self, "_switch", sys.getswitchinterval()))
        if self.param_server is not None:
            self.param_server.stop()
            self.param_server = None
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self.cfg.port_file:
            Path(self.cfg.port_file).unlink(missing_ok=True)

    # ---------------------------------------------------------------- the publisher thread
    def _run(self) -> None:
        while not self._stop.wait(0.01):
            try:
                self._publish()
            except Exception as exc:  # never kill the bench from the publisher
                print(f"live: publisher error: {exc}", file=sys.stderr)

    def _publish(self) -> None:
        first, rows = self.ring.take()
        for k in range(rows.shape[0]):
            tick = first + k
            row = rows[k]
            if tick % self.every == 0:
                self._publish_row(row)
                time.sleep(0)  # a GIL hand-over point for the loop thread
            if tick % self.tf_every == 0:
                self._publish_tf(row)
                time.sleep(0)
            self._acc_hist[self._acc_n % self._spec_n] = row[self._acc_cols]
            self._acc_n += 1
            if tick % self._spec_every == 0 and self._acc_n >= self._spec_n:
                self._publish_spectrum(row)
                time.sleep(0)
        self._publish_events()
        self._publish_state(rows[-1] if rows.shape[0] else None)
        changes = self.bench.params.changes
        if len(changes) > self._changes_seen and self.server is not None:  # parameter panel updates
            names = list(dict.fromkeys(c[1] for c in changes[self._changes_seen:]))
            self._changes_seen = len(changes)
            self.server.publish_parameter_values(self.foxglove_params(names))

    def _publish_row(self, row: np.ndarray) -> None:
        t = float(row[self._t_col])
        log_time = int(round(t * 1e9))
        vals = row[self._cols]
        for g, (ix, names) in self._groups.items():
            msg: dict[str, Any] = {"t_s": t}
            for i, (owner, qty) in zip(ix, names):
                v = float(vals[i])
                msg.setdefault(owner, {})[qty] = v if math.isfinite(v) else None
            if g == "joint":  # following error, setpoint − measured (rad), for the joint-error plot
                err = row[self._qs_cols] - row[self._q_cols]
                for j in range(6):
                    msg.setdefault(f"joint{j + 1}", {})["follow_err_rad"] = float(err[j])
            self._chan[g].log(msg, log_time=log_time)
            self.published += 1

    def _publish_tf(self, row: np.ndarray) -> None:
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3

        t = float(row[self._t_col])
        sec = int(t)
        ts = Timestamp(sec=sec, nsec=int(round((t - sec) * 1e9)) % 1_000_000_000)
        tfs = []
        for parent, child, m in link_transforms(self.bench.robot, row[self._q_cols]):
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
               for p in link_points(self.bench.robot, row[self._q_cols])]
        line = LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.05, scale_invariant=False,
                             points=pts, color=Color(r=1.0, g=0.55, b=0.1, a=0.9))
        return SceneUpdate(entities=[SceneEntity(timestamp=ts, frame_id="world", id="arm", lines=[line])])

    def _publish_spectrum(self, row: np.ndarray) -> None:
        """The end-acceleration spectrum of the last window (oldest sample first)."""
        a = np.roll(self._acc_hist, -(self._acc_n % self._spec_n), axis=0)
        f, amp = accel_spectrum(a, self.bench.period_s, self.cfg.spectrum_max_hz)
        t = float(row[self._t_col])
        self._spec_chan.log({"t_s": t, "window_s": a.shape[0] * self.bench.period_s, "freq_hz": f.tolist(),
                             "x_m_s2": amp[:, 0].tolist(), "y_m_s2": amp[:, 1].tolist(),
                             "z_m_s2": amp[:, 2].tolist()}, log_time=int(round(t * 1e9)))

    def log_event(self, text: str, level: str = "INFO", t_s: float | None = None) -> None:
        from foxglove.messages import Log, LogLevel, Timestamp

        t = self.bench.time_s if t_s is None else t_s
        sec = int(t)
        with self._log_lock:
            self._log_chan.log(Log(timestamp=Timestamp(sec=sec, nsec=int((t - sec) * 1e9) % 1_000_000_000),
                                   level=getattr(LogLevel, level.capitalize(), LogLevel.Info),
                                   message=text, name="robot-hil"), log_time=int(round(t * 1e9)))

    def _publish_events(self) -> None:
        """The bench's events since the last call (its event stream: each once)."""
        for tick, text in self._events.take():
            self.log_event(text, "ERROR" if "FAULT" in text else "INFO", t_s=tick * self.bench.period_s)

    def _publish_state(self, row: np.ndarray | None) -> None:
        ctl = self.bench.controller
        state = (ctl.state.value, ctl.modes.source.value, ctl.fault)
        if state != self._state:
            self._state = state
            t = self.bench.time_s if row is None else float(row[self._t_col])
            self._state_chan.log({"t_s": t, "state": state[0], "source": state[1], "fault": state[2],
                                  "dropped": self.ring.dropped}, log_time=int(round(t * 1e9)))

    # ---------------------------------------------------------------- parameters
    def foxglove_params(self, names: list[str] | None, pending: bool = False) -> list:
        from foxglove import Parameter, ParameterType

        reg = self.bench.params
        out = []
        for n in (names if names is not None else reg.names()):
            if n in reg:
                v = reg.pending_value(n) if pending else None
                v = reg.get(n) if v is None else v
                out.append(Parameter(n, value=v) if isinstance(v, str)  # a list parameter
                           else Parameter(n, value=float(v), type=ParameterType.Float64))
        return out
