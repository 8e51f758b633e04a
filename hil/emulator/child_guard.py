"""A child process that never outlives the bench that started it.

``python -m hil.emulator.child_guard --parent PID --watch-fd FD [--remove DIR] -- MODULE ARGS...``
runs ``python -m MODULE ARGS...`` in this process, guarded three ways:

* Linux ``PR_SET_PDEATHSIG`` (prctl through ctypes): SIGTERM when the parent thread ends;
* a pipe watchdog: the parent holds the write end of a pipe; end of file on ``FD`` (the parent
  is gone, however it died: SIGKILL included) sends this process SIGTERM, and ends it
  for good after ``--grace-s`` if it is still there;
* ``--remove DIR``: the parent's temp dir, removed when the child ends (the parent removes it
  too at close and at exit; a parent killed by SIGKILL cannot).

The guarded children (the emulator, the hub) never read or write MF4 through python-can, so the
guard imports ``can`` without python-can's MF4 reader and writer (see :func:`import_can_without_mf4`):
that import pulls asammdf and pandas, 0.4 s of every child's start on these machines.

The guarded module handles SIGTERM as its normal stop (the cabinet does). When it returns, the
guard ends the process at once (``os._exit`` with its exit code, after flushing the standard
streams and the log): the module has closed what it opened, and the interpreter's own teardown
(0.3-0.5 s with numpy, fmpy and an FMU loaded) would only delay every bench's close.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import runpy
import shutil
import signal
import subprocess
import sys
import threading
from typing import Sequence

PR_SET_PDEATHSIG = 1


def set_parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """Ask Linux to send ``sig`` to this process when its parent thread ends; False elsewhere."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def guarded_command(module_args: Sequence[str], *, watch_fd: int, remove: str | None = None,
                    grace_s: float = 3.0) -> list[str]:
    """The command line that runs ``python -m`` ``module_args`` under this guard."""
    cmd = [sys.executable, "-m", "hil.emulator.child_guard", "--parent", str(os.getpid()),
           "--watch-fd", str(watch_fd), "--grace-s", repr(grace_s)]
    if remove:
        cmd += ["--remove", remove]
    return cmd + ["--", *module_args]


def guarded_popen(module_args: Sequence[str], *, remove: str | None = None, **popen_kw) -> tuple[subprocess.Popen, int]:
    """Start ``python -m module_args`` guarded; returns (process, write end of the watch pipe:
    keep it open while the child may live, close it to end the child)."""
    r, w = os.pipe()
    try:
        proc = subprocess.Popen(guarded_command(module_args, watch_fd=r, remove=remove), pass_fds=(r,), **popen_kw)
    except BaseException:
        os.close(w)
        raise
    finally:
        os.close(r)
    return proc, w


def _watch(fd: int, grace_s: float, remove: str | None) -> None:
    try:
        while os.read(fd, 64):
            pass
    except OSError:
        pass
    os.kill(os.getpid(), signal.SIGTERM)  # the parent is gone: the normal stop
    threading.Event().wait(grace_s)
    if remove:  # still here: for good
        shutil.rmtree(remove, ignore_errors=True)
    os._exit(143)


def import_can_without_mf4() -> bool:
    """Import python-can with its MF4 support off in this process (``can.io.mf4`` then finds no
    asammdf, as when it is not installed; ``can.Logger`` refuses ``.mf4`` files, other formats
    work); asammdf itself stays importable. False (and nothing changed) if ``can`` or asammdf was
    already imported."""
    if "can" in sys.modules or "asammdf" in sys.modules:
        return False
    sys.modules["asammdf"] = None  # type: ignore[assignment]  # `import asammdf` raises ImportError
    try:
        import can  # noqa: F401
    finally:
        del sys.modules["asammdf"]
    return True


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.emulator.child_guard")
    ap.add_argument("--parent", type=int, required=True)
    ap.add_argument("--watch-fd", type=int, required=True)
    ap.add_argument("--remove")
    ap.add_argument("--grace-s", type=float, default=3.0)
    ap.add_argument("module", nargs=argparse.REMAINDER)
    args = ap.parse_args(argv)
    module = args.module[1:] if args.module[:1] == ["--"] else args.module
    if not module:
        ap.error("a module to run is required after --")
    set_parent_death_signal(signal.SIGTERM)
    remove = args.remove
    try:
        if os.getppid() != args.parent:  # the parent died before the guard was set
            return 143
        # until the module installs its own SIGTERM handler: SIGTERM ends it through finally
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
        threading.Thread(target=_watch, args=(args.watch_fd, args.grace_s, remove), daemon=True,
                         name="parent-watchdog").start()
        sys.argv = list(module)
        import_can_without_mf4()
        try:
            runpy.run_module(module[0], run_name="__main__", alter_sys=True)
        except SystemExit as exc:
            return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        return 0
    finally:
        if remove:
            shutil.rmtree(remove, ignore_errors=True)


def _exit_now(code: int) -> None:
    """Flush the log and the standard streams, then end the process with ``code`` (no teardown)."""
    import logging

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken stream: nothing left to flush
            pass
    os._exit(code)


if __name__ == "__main__":
    _exit_now(main())
