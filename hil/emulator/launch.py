"""Launching the emulated cabinet (and the CAN hub) for a bench: what a backend asks for before
it moves frames.

* :func:`start_in_thread`: the cabinet in a thread of this process (a ``virtual`` python-can bus);
* :class:`CabinetProcess`: ``python -m hil.emulator.virtual_cabinet`` in its own process under
  :mod:`hil.emulator.child_guard` (it never outlives this one), configured by a JSON file in a
  temp dir of its own, up when its ready file (the RS232 pty path, written whole then renamed)
  appears; its log goes to a file in that temp dir (a pipe nobody reads would block it); for a
  real-time run at the CAN helpers' SCHED_FIFO priority where permitted
  (:mod:`hil.transport.rt_priority`: its answers must not wait for a core);
* :func:`ensure_hub`: a ``robot-hil canhub`` on the ``socketcand`` address of a bench, started
  here unless one already listens (``port = 0``: a private hub on a free port); for a real-time
  run in a guarded process of its own (:class:`hil.emulator.hub_process.HubProcess`: its
  forwarding off the loop's interpreter lock), else in a thread of this process.

Errors are :class:`hil.emulator.virtual_cabinet.CabinetError` (one line, the cause named).
"""

from __future__ import annotations

import atexit
import errno
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping

from controller.robot import Robot
from hil.emulator.virtual_cabinet import Cabinet, CabinetError


def start_in_thread(robot: Robot, table: Mapping[str, Any]) -> Cabinet:
    """A cabinet from its own configuration table, started in this process."""
    return Cabinet.from_table(robot, table).start()


class CabinetProcess:
    """A cabinet in its own guarded process (see the module docstring); :meth:`start` /
    :meth:`close`, :meth:`kill` for an abrupt end (SIGKILL)."""

    def __init__(self, robot_file: str | None, table: Mapping[str, Any], bringup_timeout_s: float,
                 realtime: bool = False) -> None:
        self.robot_file = robot_file
        self.table = dict(table)
        self.bringup_timeout_s = bringup_timeout_s
        self.realtime = realtime
        self.priority_note = ""  # real time: the priority applied or refused (one line)
        self.proc: subprocess.Popen | None = None
        self.tmp: str | None = None
        self._guard_w: int | None = None
        self.serial_port: str | None = None

    def start(self) -> str:
        """Spawn the cabinet and wait until it is up; returns its RS232 port."""
        from hil.emulator.child_guard import guarded_popen

        self.tmp = tempfile.mkdtemp(prefix="robot-hil-cabinet-")
        cfg = Path(self.tmp) / "cabinet.json"
        cfg.write_text(json.dumps({"robot": self.robot_file, "cabinet": self.table}))
        ready = Path(self.tmp) / "ready"
        log_path = Path(self.tmp) / "cabinet.log"
        with open(log_path, "w") as log_file:
            self.proc, self._guard_w = guarded_popen(
                ["hil.emulator.virtual_cabinet", "--config-json", str(cfg), "--ready-file", str(ready)],
                remove=self.tmp, stdout=log_file, stderr=subprocess.STDOUT)
        atexit.register(self._at_exit)
        deadline = time.monotonic() + self.bringup_timeout_s
        while not ready.exists():
            if self.proc.poll() is not None:
                out = log_path.read_text(errors="replace") if log_path.exists() else ""
                raise CabinetError(f"the cabinet process exited ({self.proc.returncode}) during start-up:\n{out[-2000:]}")
            if time.monotonic() > deadline:
                self._terminate()
                raise CabinetError(f"the cabinet process did not come up within {self.bringup_timeout_s} s")
            time.sleep(0.02)
        if self.realtime:  # once it is up: its start-up (imports, the FMU) never runs at a real-time priority
            from hil.transport.rt_priority import raise_to_fifo

            try:  # every thread it has by now (a thread made later inherits the main thread's policy)
                tids = [int(t) for t in os.listdir(f"/proc/{self.proc.pid}/task")]
            except OSError:
                tids = [self.proc.pid]
            self.priority_note = raise_to_fifo(tids, "cabinet process")
        self.serial_port = ready.read_text()
        return self.serial_port

    def kill(self) -> None:
        """End the process abruptly (SIGKILL), as a crashed cabinet."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()

    def _terminate(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(3.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def _release_guard(self) -> None:
        if self._guard_w is not None:
            os.close(self._guard_w)
            self._guard_w = None

    def _at_exit(self) -> None:
        """Interpreter exit without close(): end the process, remove its temp dir."""
        self._terminate()
        self._release_guard()
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)

    def close(self) -> None:
        """SIGTERM (the cabinet's normal stop), then its temp dir removed."""
        self._terminate()
        self._release_guard()
        if self.proc is not None:
            atexit.unregister(self._at_exit)
        self.proc = None
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)  # the guarded child may have removed it
            self.tmp = None


def ensure_hub(can: Mapping[str, Any], own_process: bool = False) -> tuple[Any, dict[str, Any]]:
    """For a ``socketcand`` bus: (the hub started here or None, the ``can`` kwargs to use — a
    private hub's real port for ``port = 0``). Nothing for other interfaces. ``own_process``
    (real time): the hub in a guarded process of its own, else a thread of this one."""
    from hil.transport.canhub import CanHub, CanHubError
    from hil.emulator.hub_process import HubProcess

    can = dict(can)
    if can.get("interface") != "socketcand":
        return None, can
    Hub = HubProcess if own_process else CanHub
    host, port = can.get("host", "127.0.0.1"), int(can.get("port", 29536))
    if port == 0:  # a private hub on a free port, for this bench alone
        try:
            hub = Hub(host, 0).start()
        except CanHubError as exc:
            raise CabinetError(str(exc)) from None
        return hub, {**can, "port": hub.port}
    with socket.socket() as s:
        s.settimeout(0.2)
        if s.connect_ex((host, port)) == 0:
            return None, can  # a hub is already listening
    hub = Hub(host, port)
    try:
        hub.start()
    except CanHubError as exc:
        if exc.errno != errno.EADDRINUSE:
            raise CabinetError(str(exc)) from None
        return None, can  # another bench started one in the meantime: join it
    return hub, can
