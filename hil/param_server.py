"""Read and write a running bench's parameters from another process: a JSON-lines TCP server
on 127.0.0.1 (off the loop thread), its client, and ``robot-hil param list|get|set``.

Protocol: one JSON object per line each way. Requests ``{"op": "list"}``,
``{"op": "get", "name": N}``, ``{"op": "set", "name": N, "value": V}``; replies
``{"ok": true, ...}`` or ``{"ok": false, "error": "why"}``. A ``set`` is validated at once and
applied at the bench's next tick boundary (:mod:`hil.params`).
"""

from __future__ import annotations

import argparse
import json
import socket
import socketserver
import threading
from pathlib import Path
from typing import Any, Sequence

from controller.errors import RunError, UserError
from hil.params import ParamError, ParamRegistry, value_text


class ParamClientError(RunError):
    """No bench answers at the given port, or the connection broke."""


class _Handler(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        reg = self.server.registry  # type: ignore[attr-defined]
        for line in self.rfile:
            try:
                req = json.loads(line)
                op = req.get("op")
                if op == "list":
                    reply: dict[str, Any] = {"ok": True, "params": reg.describe()}
                elif op == "get":
                    reply = {"ok": True, "name": req["name"], "value": reg.get(req["name"])}
                elif op == "set":
                    v = reg.request(req["name"], req["value"])
                    reply = {"ok": True, "name": req["name"], "value": v, "applied": "next tick"}
                else:
                    reply = {"ok": False, "error": f"unknown op {op!r} (list, get, set)"}
            except ParamError as exc:
                reply = {"ok": False, "error": str(exc)}
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                reply = {"ok": False, "error": f"bad request: {exc}"}
            self.wfile.write((json.dumps(reply) + "\n").encode())


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True


class ParamServer:
    """Serve ``registry`` on ``host:port`` (port 0: a free one, see :attr:`port`): a
    :class:`~hil.params.ParamRegistry`, or the live view's :class:`~hil.live.publisher.BenchParams`
    (the bench's registry seen from the live view's process; ``describe``, ``get``, ``request``)."""

    def __init__(self, registry: ParamRegistry | Any, host: str = "127.0.0.1", port: int = 0) -> None:
        self._srv = _Server((host, port), _Handler)
        self._srv.registry = registry  # type: ignore[attr-defined]
        self.port = int(self._srv.server_address[1])
        self._thread = threading.Thread(target=self._srv.serve_forever, name="robot-hil-params", daemon=True)

    def start(self) -> "ParamServer":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._srv.shutdown()
        self._srv.server_close()
        self._thread.join(timeout=5)


class ParamClient:
    """A small client: ``ParamClient(port).set("position_loop.kp_1_s.j1", 30.0)``."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout_s: float = 5.0) -> None:
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as exc:
            raise ParamClientError(f"no bench answers on {host}:{port} ({exc.strerror or exc})") from None
        self._file = self._sock.makefile("rwb")

    def _call(self, **req: Any) -> dict[str, Any]:
        try:
            self._file.write((json.dumps(req) + "\n").encode())
            self._file.flush()
            line = self._file.readline()
        except OSError as exc:
            raise ParamClientError(f"the bench connection broke: {exc}") from None
        if not line:
            raise ParamClientError("the bench closed the connection")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise ParamError(reply.get("error", "refused"))
        return reply

    def list(self) -> list[dict[str, Any]]:
        return self._call(op="list")["params"]

    def get(self, name: str) -> float:
        return self._call(op="get", name=name)["value"]

    def set(self, name: str, value: Any) -> float:
        return self._call(op="set", name=name, value=value)["value"]

    def close(self) -> None:
        self._file.close()
        self._sock.close()

    def __enter__(self) -> "ParamClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _port(args: argparse.Namespace) -> int:
    if args.port is not None:
        return args.port
    if args.live_file is None:  # the newest a running bench wrote under hil-out/
        found = sorted(Path("hil-out").glob("**/live.json"), key=lambda p: p.stat().st_mtime)
        args.live_file = str(found[-1]) if found else "hil-out/*/live.json"
    f = Path(args.live_file)
    if not f.is_file():
        raise UserError(f"no running bench: {f} not found (start it with --live, or give --port)")
    try:
        return int(json.loads(f.read_text())["param_port"])
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        raise UserError(f"{f}: not a live.json a running bench wrote (no 'param_port')") from None


def main(argv: Sequence[str]) -> int:
    """``robot-hil param list|get NAME|set NAME VALUE [--port P | --live-file F]``."""
    p = argparse.ArgumentParser(prog="robot-hil param", description="parameters of a running bench")
    p.add_argument("--port", type=int, help="the bench's parameter port (printed at start)")
    p.add_argument("--live-file", metavar="FILE",
                   help="ports file the running bench wrote (OUT/live.json; default: the newest under hil-out/)")
    sub = p.add_subparsers(dest="op", required=True)
    sub.add_parser("list", help="all parameters: name, value, unit, range, during motion")
    g = sub.add_parser("get", help="one parameter's value")
    g.add_argument("name")
    s = sub.add_parser("set", help="set a parameter (applied at the next tick)")
    s.add_argument("name")
    s.add_argument("value")
    args = p.parse_args(list(argv))
    with ParamClient(_port(args)) as c:
        if args.op == "list":
            for d in c.list():
                motion = "any time" if d["during_motion"] else "standstill only"
                rng = "" if d["min"] is None else f"[{d['min']:g}, {d['max']:g}]"
                print(f"{d['name']:<42} {value_text(d['value']):<12} {d['unit']:<5} {rng}  {motion}")
        elif args.op == "get":
            print(f"{args.name} = {value_text(c.get(args.name))}")
        else:
            v = c.set(args.name, args.value)
            print(f"{args.name} := {value_text(v)} (applied at the next tick)")
    return 0
