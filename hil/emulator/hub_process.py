"""The loopback CAN hub (``robot-hil canhub``) in a process of its own, for real-time runs: its
forwarding (every frame parsed and written to every other client) then runs on another core and
outside the loop's interpreter lock. Guarded by :mod:`hil.emulator.child_guard`: it never
outlives the bench that started it.

:class:`HubProcess` has the :class:`hil.transport.canhub.CanHub` calls a backend uses:
``start()`` (returns once the hub listens; :class:`CanHubError` with the errno when it cannot),
``port`` (the port it listens on, also for port 0), ``stop()``. It runs at the CAN helpers'
real-time priority where permitted (:mod:`hil.transport.rt_priority`).
"""

from __future__ import annotations

import atexit
import errno
import os
import re
import select
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hil.transport.canhub import CanHubError

_LISTENING = re.compile(r"canhub: listening on (\S+):(\d+)")


class HubProcess:
    """A hub process on ``host``:``port`` (0: any free port); see the module docstring."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, start_timeout_s: float = 20.0) -> None:
        self.host = host
        self.port = port
        self.start_timeout_s = start_timeout_s
        self._proc: subprocess.Popen | None = None
        self._guard_w: int | None = None
        self._tmp: str | None = None
        self.priority_note = ""  # the real-time priority applied (hil.transport.rt_priority)

    def start(self) -> "HubProcess":
        from hil.emulator.child_guard import guarded_popen

        self._tmp = tempfile.mkdtemp(prefix="robot-hil-canhub-")
        err_path = Path(self._tmp) / "canhub.err"
        with open(err_path, "w") as err:
            self._proc, self._guard_w = guarded_popen(
                ["hil.transport.canhub", "--host", self.host, "--port", str(self.port)],
                stdout=subprocess.PIPE, stderr=err)  # its temp dir (the error file) is removed by stop()
        atexit.register(self.stop)
        deadline = time.monotonic() + self.start_timeout_s
        out = self._proc.stdout
        buf = b""
        while True:
            left = deadline - time.monotonic()
            ready = select.select([out], [], [], max(left, 0.0))[0] if left > 0 else []
            chunk = os.read(out.fileno(), 4096) if ready else b""
            buf += chunk
            m = _LISTENING.search(buf.decode(errors="replace"))
            if m:
                self.port = int(m.group(2))
                from hil.transport.rt_priority import raise_to_fifo

                self.priority_note = raise_to_fifo([self._proc.pid], "CAN hub process")
                print(f"canhub: {self.priority_note}", file=sys.stderr)
                return self
            if not chunk:  # ended, or no line in time
                try:
                    self._proc.wait(5.0)  # its last words are in the file once it has ended
                except subprocess.TimeoutExpired:
                    pass
                text = err_path.read_text(errors="replace").strip() if err_path.exists() else ""
                self.stop()
                code = errno.EADDRINUSE if "in use" in text else errno.EIO
                raise CanHubError(code, f"the CAN hub process did not start on {self.host}:{self.port}: "
                                        f"{text.splitlines()[-1] if text else 'no answer'}")

    def stop(self) -> None:
        p = self._proc
        if p is not None:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(5.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            if p.stdout is not None:
                p.stdout.close()
            self._proc = None
        if self._guard_w is not None:
            os.close(self._guard_w)
            self._guard_w = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None
        atexit.unregister(self.stop)
