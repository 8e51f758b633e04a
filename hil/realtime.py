"""Real-time hygiene of the loop's process: applied for a real-time run, undone after it, reported.

:class:`RealtimeSettings` applies, in this order, what a :class:`hil.loop.LoopConfig` asks and
records each item as ``applied``, ``refused`` (with the reason: a missing privilege, an
unavailable call) or ``skipped`` (not asked, or nothing to do) in :attr:`RealtimeSettings.items`
— the loop's report lists them all:

* ``gc``: ``gc.collect(); gc.freeze(); gc.disable()`` (no collector pause during the run);
* ``memory_lock``: ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes (no page faults);
* ``cpu``: the loop thread pinned to one CPU (``os.sched_setaffinity``; ``"auto"``: the highest
  of the process's allowed CPUs when there are several — CPU 0 takes most interrupts);
* ``helpers``: every other thread of the process and of its child processes (found in
  ``/proc``: the MF4 writer, a CAN monitor, the live view, a cabinet emulator) pinned to the other
  allowed CPUs, :func:`helper_cpus`; a helper process started later pins itself there with
  ``os.sched_setaffinity(0, helper_cpus(loop_cpu))`` (it would otherwise inherit the loop's
  CPU from the thread that starts it);
* ``timer_slack``: 1 ns (``prctl(PR_SET_TIMERSLACK)``: ``time.sleep`` wakes when asked);
* ``switch_interval``: ``sys.setswitchinterval`` (a thread holding the interpreter lock gives
  it up to the loop after at most this long; the default 5 ms would cost five 1 ms slots);
* ``sched_fifo``: SCHED_FIFO at the configured priority for the loop thread;
* ``helper_fifo``: the loop's SCHED_FIFO applied, every other thread of the loop's process at
  SCHED_FIFO ``helper_fifo_priority`` (``"auto"``: 10 below the loop's, 70 for its 80). They
  share the loop's interpreter lock: one left in SCHED_OTHER that holds it is preempted on the helper CPUs by the real-time
  CAN helpers (the cabinet and hub processes at 70), and the loop waits for the lock until that
  thread runs again (the real-time hub bench, 25 Dec, three interleaved runs each: 18–42 slots
  skipped of ≈ 10 250 without, 0–7 with).

:meth:`RealtimeSettings.restore` undoes every applied item, last first, also after an exception.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno as _errno
import gc
import os
import sys
import threading
from typing import Any, Callable

__all__ = ["APPLIED", "REFUSED", "SKIPPED", "ITEMS", "RealtimeSettings", "allowed_cpus", "helper_cpus"]

APPLIED, REFUSED, SKIPPED = "applied", "refused", "skipped"
#: the items of :attr:`RealtimeSettings.items`, in the order they are applied
ITEMS = ("gc", "memory_lock", "cpu", "helpers", "timer_slack", "switch_interval", "sched_fifo", "helper_fifo")

_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30
_MCL_CURRENT = 1
_MCL_FUTURE = 2


class _Libc:
    """ctypes access to prctl/mlockall/munlockall (loaded lazily, None where unavailable)."""

    _lib: Any = None
    _loaded = False

    @classmethod
    def get(cls) -> Any:
        if not cls._loaded:
            cls._loaded = True
            try:
                cls._lib = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
            except OSError:
                cls._lib = None
        return cls._lib


def _errname(e: int) -> str:
    return _errno.errorcode.get(e, str(e))


def _vm_locked_kb() -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmLck:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def allowed_cpus() -> set[int]:
    """The CPUs this thread may run on (empty where the platform cannot tell)."""
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return set()


def helper_cpus(loop_cpu: int | None, allowed: set[int] | None = None) -> set[int]:
    """CPUs for helper threads and processes: the ``allowed`` CPUs (default: this thread's) but
    the loop's; all of them when the loop is not pinned or is the only one there is."""
    cpus = set(allowed if allowed is not None else allowed_cpus())
    others = cpus - {loop_cpu}
    return others if loop_cpu is not None and others else cpus


def _threads_of(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except (OSError, ValueError):
        return []


def _children_of(pid: int) -> list[int]:
    out: list[int] = []
    for tid in _threads_of(pid):
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
        except (OSError, ValueError):
            pass
    return out


def helper_threads(loop_tid: int) -> list[int]:
    """Thread ids of every thread of this process but ``loop_tid`` and of every thread of its
    descendant processes (Linux ``/proc``; empty elsewhere)."""
    me = os.getpid()
    tids = [t for t in _threads_of(me) if t != loop_tid]
    seen = {me}
    todo = _children_of(me)
    while todo:
        pid = todo.pop()
        if pid in seen:
            continue
        seen.add(pid)
        tids += _threads_of(pid)
        todo += _children_of(pid)
    return tids


class RealtimeSettings:
    """Applies the real-time settings of a :class:`hil.loop.LoopConfig` and restores them.

    Attributes:
        items: item name (:data:`ITEMS`) -> ``(status, detail)``, status one of
            :data:`APPLIED`, :data:`REFUSED`, :data:`SKIPPED`.
        cpu: the CPU the loop thread was pinned to, ``None`` if not pinned.
        helper_cpus: the CPUs left to helpers (see :func:`helper_cpus`).
    """

    def __init__(self, cfg: Any, notes: list[str]) -> None:
        self.cfg = cfg
        self.notes = notes
        self.items: dict[str, tuple[str, str]] = {}
        self.cpu: int | None = None
        self.helper_cpus: set[int] = set()
        self._undo: list[tuple[str, Callable[[], None]]] = []

    def _set(self, name: str, status: str, detail: str) -> None:
        self.items[name] = (status, detail)
        if status == REFUSED:
            self.notes.append(detail)

    def apply(self) -> None:
        """Apply every item (each one independently: a refusal stops nothing)."""
        self._gc()
        self._memory_lock()
        self._cpu()
        self._helpers()
        self._timer_slack()
        self._switch_interval()
        self._sched_fifo()
        self._helper_fifo()
        if threading.active_count() > 1 and sys.getswitchinterval() > 1e-3:
            self.notes.append(f"{threading.active_count() - 1} other Python thread(s) alive and "
                              f"switch interval {sys.getswitchinterval() * 1e3:g} ms: a CPU-bound one "
                              "will ruin timing (sys.setswitchinterval(1e-4))")

    def _gc(self) -> None:
        if not self.cfg.freeze_gc:
            self._set("gc", SKIPPED, "gc freeze not asked (freeze_gc = false)")
            return
        was_enabled = gc.isenabled()
        frozen_before = gc.get_freeze_count()
        gc.collect()
        gc.freeze()
        gc.disable()

        def undo_gc() -> None:
            if frozen_before == 0:
                gc.unfreeze()
            if was_enabled:
                gc.enable()

        self._undo.append(("gc", undo_gc))
        detail = f"gc collected, {gc.get_freeze_count()} objects frozen, collector off"
        if frozen_before:
            detail += "; objects were already frozen before the run: left frozen"
            self.notes.append("gc: objects were already frozen before the run; left frozen")
        self._set("gc", APPLIED, detail)

    def _memory_lock(self) -> None:
        if not self.cfg.lock_memory:
            self._set("memory_lock", SKIPPED, "memory lock not asked (lock_memory = false)")
            return
        lib = _Libc.get()
        if lib is None:
            self._set("memory_lock", REFUSED, "memory not locked: libc not found")
            return
        locked_before = _vm_locked_kb()
        if lib.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            e = ctypes.get_errno()
            self._set("memory_lock", REFUSED,
                      f"memory not locked: mlockall failed ({_errname(e)}: {os.strerror(e)})")
        elif not locked_before:
            self._undo.append(("munlockall", lambda: lib.munlockall()))
            self._set("memory_lock", APPLIED, "mlockall(MCL_CURRENT | MCL_FUTURE)")
        else:
            self.notes.append("memory was already locked before the run; left locked")
            self._set("memory_lock", APPLIED, "memory was already locked before the run; left locked")

    def _cpu(self) -> None:
        want = self.cfg.cpu
        allowed = allowed_cpus()
        if want is None or want == "off":
            self._set("cpu", SKIPPED, "CPU affinity not asked (cpu = \"off\")")
            return
        if want == "auto":
            if len(allowed) < 2:
                self._set("cpu", SKIPPED, f"one CPU only ({sorted(allowed)}): the loop is not pinned")
                return
            want = max(allowed)
        try:
            old_aff = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {want})
        except (OSError, AttributeError, ValueError) as e:
            self._set("cpu", REFUSED, f"CPU affinity {want} not set ({e})")
            return
        self._undo.append(("affinity", lambda: os.sched_setaffinity(0, old_aff)))
        self.cpu = want
        self.helper_cpus = helper_cpus(want, allowed)
        self._set("cpu", APPLIED, f"loop thread on CPU {want}")

    def _helpers(self) -> None:
        if not self.cfg.pin_helpers:
            self._set("helpers", SKIPPED, "helper pinning not asked (pin_helpers = false)")
            return
        if self.cpu is None:
            self._set("helpers", SKIPPED, "the loop is not pinned: helpers left where they are")
            return
        cpus = self.helper_cpus
        if cpus == {self.cpu}:
            self._set("helpers", SKIPPED, f"no CPU but the loop's ({self.cpu}) for helpers")
            return
        where = ",".join(str(c) for c in sorted(cpus))
        self._per_thread("helpers", helper_threads(threading.get_native_id()), os.sched_getaffinity,
                         lambda tid, old: os.sched_setaffinity(tid, old), lambda tid: os.sched_setaffinity(tid, cpus),
                         f"helper threads not pinned to CPU {where}", f"helper thread(s) on CPU {where}")

    def _per_thread(self, name: str, tids: list[int], get: Callable[[int], Any],
                    put: Callable[[int, Any], None], change: Callable[[int], None],
                    refused_text: str, applied_text: str) -> None:
        """Item ``name``: ``change`` each thread (its old state by ``get``, put back by ``put``
        at restore); a thread that has ended is passed over, one that refuses is listed."""
        done: list[tuple[int, Any]] = []
        refused: list[str] = []
        for tid in tids:
            try:
                old = get(tid)
                change(tid)
                done.append((tid, old))
            except ProcessLookupError:  # ended meanwhile
                continue
            except OSError as e:
                refused.append(f"{tid} ({_errname(e.errno or 0)})")

        def undo() -> None:
            for tid, old in done:
                try:
                    put(tid, old)
                except OSError:  # the thread has ended (or was changed by its owner)
                    pass

        self._undo.append((name, undo))
        if refused and not done:
            self._set(name, REFUSED, f"{refused_text}: {', '.join(refused)}")
            return
        detail = f"{len(done)} {applied_text}"
        if refused:
            detail += f" ({len(refused)} refused: {', '.join(refused)})"
        self._set(name, APPLIED, detail)

    def _timer_slack(self) -> None:
        lib = _Libc.get()
        if lib is None or not sys.platform.startswith("linux"):
            self._set("timer_slack", REFUSED, "timer slack not set (no prctl)")
            return
        old_slack = lib.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if old_slack >= 0 and lib.prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
            self._undo.append(("timerslack", lambda: lib.prctl(_PR_SET_TIMERSLACK, old_slack, 0, 0, 0)))
            self._set("timer_slack", APPLIED, f"1 ns (was {old_slack} ns)")
        else:
            self._set("timer_slack", REFUSED, f"timer slack not set ({_errname(ctypes.get_errno())})")

    def _switch_interval(self) -> None:
        want = self.cfg.switch_interval_s
        if want is None:
            self._set("switch_interval", SKIPPED, "switch interval not asked (left at "
                      f"{sys.getswitchinterval() * 1e3:g} ms)")
            return
        old = sys.getswitchinterval()
        sys.setswitchinterval(want)
        self._undo.append(("switch interval", lambda: sys.setswitchinterval(old)))
        self._set("switch_interval", APPLIED, f"{sys.getswitchinterval() * 1e3:g} ms (was {old * 1e3:g} ms)")

    def _sched_fifo(self) -> None:
        prio = self.cfg.sched_fifo_priority
        if prio is None:
            self._set("sched_fifo", SKIPPED, "SCHED_FIFO not asked (sched_fifo_priority unset)")
            return
        try:
            old_pol = os.sched_getscheduler(0)
            old_par = os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except PermissionError:
            self._set("sched_fifo", REFUSED, "SCHED_FIFO not permitted (EPERM): running SCHED_OTHER")
            return
        except (OSError, AttributeError) as e:
            self._set("sched_fifo", REFUSED, f"SCHED_FIFO not set ({e}): running SCHED_OTHER")
            return
        self._undo.append(("scheduler", lambda: os.sched_setscheduler(0, old_pol, old_par)))
        self._set("sched_fifo", APPLIED, f"priority {prio}")

    def _helper_fifo(self) -> None:
        prio = self.cfg.helper_fifo_priority
        if prio == "off":
            self._set("helper_fifo", SKIPPED, "helper threads' SCHED_FIFO not asked (helper_fifo_priority = \"off\")")
            return
        if self.items.get("sched_fifo", (SKIPPED,))[0] != APPLIED:
            self._set("helper_fifo", SKIPPED, "the loop is not in SCHED_FIFO: its helper threads left as they are")
            return
        if prio == "auto":
            prio = max(1, self.cfg.sched_fifo_priority - 10)
        loop_tid = threading.get_native_id()
        param = os.sched_param(prio)
        self._per_thread("helper_fifo", [t for t in _threads_of(os.getpid()) if t != loop_tid],
                         lambda tid: (os.sched_getscheduler(tid), os.sched_getparam(tid)),
                         lambda tid, old: os.sched_setscheduler(tid, *old),
                         lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO, param),
                         f"helper threads not raised to SCHED_FIFO {prio}",
                         f"helper thread(s) of this process at SCHED_FIFO {prio}")

    def restore(self) -> None:
        """Undo every applied setting, last first; a failing step is noted, not raised."""
        while self._undo:
            name, fn = self._undo.pop()
            try:
                fn()
            except Exception as e:  # restore as much as possible
                self.notes.append(f"restoring {name} failed: {e}")
