"""A helper process of the bench (the MF4 writer, the live view): started over a socket pair,
pinned off the loop's CPU, its death told in one line, its shared-memory block attached.

The bench calls :func:`spawn` (``python -m MODULE --fd N``, its end of a ``multiprocessing``
duplex connection on ``N``, this package first on its path); the helper's ``main`` is
:func:`helper_main` around its ``serve(conn)``: SIGINT, SIGTERM and SIGHUP ignored (a Ctrl-C in
the terminal, a hang-up or ``timeout``'s SIGTERM reach the whole process group; the bench stops
the motion and closes its helpers itself), an exception answered as ``("error", line)``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from multiprocessing import Pipe
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any, Callable, Sequence

__all__ = ["attach_block", "block_layout", "closed_push", "death_reason", "end_process", "free_block",
           "helper_main", "off_loop_cpus", "spawn"]


def off_loop_cpus() -> set[int] | None:
    """The CPUs for a helper: every CPU but the loop's — the one the loop process is pinned to,
    else the highest it may use (where a real-time loop pins itself, ``cpu = "auto"`` of
    :class:`hil.loop.LoopConfig`: CPU 0 takes most interrupts); None with a single CPU."""
    n = os.cpu_count() or 1
    if n < 2 or not hasattr(os, "sched_setaffinity"):
        return None
    own = os.sched_getaffinity(0)
    if len(own) == 1:
        loop, allowed = next(iter(own)), set(range(n))
    else:
        loop, allowed = max(own), set(own)
    return (allowed - {loop}) or None


def block_layout(sizes: Sequence[int]) -> list[tuple[int, int]]:
    """(offset, bytes) of consecutive parts of ``sizes`` bytes in one block, 64-byte aligned."""
    out, off = [], 0
    for n in sizes:
        out.append((off, n))
        off += (n + 63) // 64 * 64
    return out


def spawn(module: str, cpus: set[int] | None) -> tuple[subprocess.Popen, Connection, str]:
    """Start ``python -m module --fd N`` with its end of a duplex connection; pin it to ``cpus``
    (None or empty: not pinned). Returns (process, the bench's end, what the pinning did)."""
    mine, theirs = Pipe(duplex=True)
    # the helper imports this very package (first on its path), whatever its directory
    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    try:
        proc = subprocess.Popen([sys.executable, "-m", module, "--fd", str(theirs.fileno())],
                                pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, env=env)
    except BaseException:
        mine.close()
        raise
    finally:
        theirs.close()
    pinning = "not pinned"
    if cpus:
        try:
            os.sched_setaffinity(proc.pid, cpus)
            pinning = f"CPUs {sorted(cpus)}"
        except OSError as exc:
            pinning = f"not pinned ({exc.strerror})"
    return proc, mine, pinning


def death_reason(proc: subprocess.Popen, timeout_s: float = 2.0) -> str:
    """Why a helper whose connection ended is gone (it is waited for up to ``timeout_s``)."""
    try:
        rc = proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return "its connection closed"
    return f"killed by signal {-rc}" if rc < 0 else f"exit status {rc}"


def end_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Wait for a helper told to end; kill it if it hangs (never left behind)."""
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def free_block(shm: SharedMemory, rings: Sequence[Any]) -> None:
    """Release the rings' views (:mod:`hil.recording.ring`; None entries skipped), unlink the
    block's name (if still there) and unmap it (at close, or when its owner is dropped)."""
    for r in rings:
        if r is not None:
            r.release()
    try:
        shm.unlink()
    except FileNotFoundError:
        pass
    try:
        shm.close()
    except BufferError:   # a view still held somewhere: the mapping goes with the process
        pass


def closed_push(tick: int, row: Any) -> bool:
    """What a ring's push becomes once its helper is closed: nothing kept."""
    return False


def attach_block(name: str) -> SharedMemory:
    """The bench's block, not registered with this process's resource tracker (the bench owns
    and unlinks it; CPython gh-82300: an attaching process would unlink it at its exit)."""
    if sys.version_info >= (3, 13):
        return SharedMemory(name, track=False)
    from multiprocessing import resource_tracker

    register = resource_tracker.register
    resource_tracker.register = lambda *a, **k: None
    try:
        return SharedMemory(name)
    finally:
        resource_tracker.register = register


def helper_main(prog: str, serve: Callable[[Connection], int],
                argv: Sequence[str] | None = None) -> int:
    """A helper's ``main``: ``--fd N`` its connection; ``serve(conn)``'s exit status, or 1 after
    an exception, said to the bench as ``("error", line)``."""
    import argparse

    ap = argparse.ArgumentParser(prog=prog)
    ap.add_argument("--fd", type=int, required=True)
    args = ap.parse_args(argv)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):   # the bench's to handle
        signal.signal(sig, signal.SIG_IGN)
    conn = Connection(args.fd)
    try:
        return serve(conn)
    except BaseException as exc:   # said to the bench in one line
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}".splitlines()[0]))
        except OSError:
            pass
        return 1
