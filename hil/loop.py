"""Fixed-step loop of the bench: virtual time (deterministic, as fast as possible) or real time.

The loop knows nothing about I/O, the controller or recording: it calls ``tick(k, t_s)`` once per
period and measures. ``t_s`` is always the nominal time ``k * period_s`` (a product, never a
running sum), so the controller sees the same times in both modes.

Real-time mode
--------------
* Absolute deadlines ``t0 + k*T`` on :func:`time.perf_counter_ns` (CLOCK_MONOTONIC on Linux, the
  clock :func:`time.sleep` sleeps on). Deadline 0 is one period after the set-up finished.
  The loop sleeps until ``spin_s`` before the deadline, then busy-waits; the tick starts at the
  first clock read at or after its deadline, never before.
* Real-time hygiene, where permitted (:mod:`hil.realtime`): ``gc.freeze()`` with the collector
  off, ``mlockall``, the loop thread pinned to one CPU and every helper thread (and child
  process) to the others, timer slack 1 ns, a 0.1 ms switch interval, SCHED_FIFO. The report
  lists each item as applied, refused (why; also in :attr:`LoopReport.notes`) or skipped
  (:attr:`LoopReport.settings`); a refusal stops nothing. Every setting is restored after the
  run, also on exceptions and Ctrl-C.
* The loop allocates nothing per tick that the garbage collector tracks: lateness and work
  samples go into preallocated ``int64`` arrays (ns). For ``n_ticks=None`` the arrays are a ring
  of the last ``2**20`` ticks (≈ 17 min at 1 kHz); counters and maxima stay exact over the
  whole run.
* Overrun policy (skip, never catch up in a burst): after tick ``k`` returns, if the deadline
  of slot ``k+1`` has already passed, every passed slot is skipped and the next tick runs at the
  next *future* deadline, with ``k`` advanced by the number of skipped slots. So ``t_s = k*T``
  stays aligned to the wall clock and every tick that starts on time starts on its own
  deadline. What a skipped slot does on the bench (:mod:`hil.bench`, which passes this ``t_s``
  on): nothing is read, computed or written in it; the next tick's time is ``t_s`` of its own
  slot, so the controller's setpoint there is the one its motion plans for that time (the
  skipped setpoints are never sent; :mod:`controller.task`), the recording's ``t`` jumps by the
  skipped slots (its rows are executed ticks), and a plant stepped only by the bench (the FMU
  backend) is first stepped over them with the last actuators held. Counted:

  - ``overruns``: ticks whose work ended after their own next deadline ``t0 + (k+1)*T``;
  - ``skipped``: slots never executed.

  A tick woken late by the OS (e.g. a VM stall during the sleep) still runs, late: its
  lateness shows the stall, and the slots that pass meanwhile are skipped after it.
* ``n_ticks`` bounds the *slot index*: the run covers slots ``0 .. n_ticks-1``, so
  ``ticks + skipped == n_ticks`` when it ends by ``n_ticks`` (the simulated time is always
  ``n_ticks * period_s`` and the wall time about the same). In virtual time there are no skips
  and ``ticks == n_ticks``.

Virtual-time mode
-----------------
Ticks run back to back; the loop adds nothing nondeterministic to what the tick sees (``k`` and
``t_s`` only). Work is measured with ``perf_counter_ns`` (that does not touch the data);
lateness is not defined (``None``). No scheduler/memory/GC changes are made in virtual time
(GC pauses do not matter there, and disabling GC in a long simulation could grow memory).

Caveat (docs/ARCHITECTURE.md): a CPU-bound second Python thread ruins real-time timing unless
the switch interval is short; the real-time loop sets it (``switch_interval_s``, 0.1 ms) for its
run, and says so in the notes when it is left long with other threads alive.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from controller.checks import integer, number
from controller.errors import UserError
from hil.plain_data import plain
from hil.realtime import ITEMS, RealtimeSettings
from hil.stats import format_summary, summary

__all__ = ["LoopConfig", "LoopReport", "FixedStepLoop", "clock_ns", "format_settings"]

#: The clock of the real-time deadlines (ns). Tests and ticks may read it to compare with
#: :attr:`FixedStepLoop.t0_ns`.
clock_ns: Callable[[], int] = time.perf_counter_ns

_RING_CAPACITY = 1 << 20          # samples kept when n_ticks is None
_STAT_KEYS = ("p50", "p99", "p99_9", "max")  # the report's keys of hil.stats.summary


class LoopConfigError(UserError):
    """A loop setting outside its range (period, spin time, priority, CPU)."""


#: the loop's period range (s): 20 µs is the shortest a Python loop can tick at; above 0.1 s no
#: motion controller runs (the bench file's period_s is checked against the same range)
PERIOD_MIN_S = 20e-6
PERIOD_MAX_S = 0.1
#: the busy-wait before a deadline is at most one second
SPIN_MAX_S = 1.0
#: the interpreter's switch interval range (s) the loop may set for its run
SWITCH_INTERVAL_MIN_S = 1e-6
SWITCH_INTERVAL_MAX_S = 0.1


@dataclass(frozen=True)
class LoopConfig:
    """Configuration of :class:`FixedStepLoop`.

    Attributes:
        period_s: tick period (s), > 0.
        realtime: True: pace ticks on the wall clock; False: virtual time, as fast as possible.
        spin_s: real time: sleep until this long (s) before the deadline, then busy-wait.
        sched_fifo_priority: real time: SCHED_FIFO priority (1..99) of the loop thread;
            ``None``: do not try.
        helper_fifo_priority: real time, the loop in SCHED_FIFO: SCHED_FIFO for every other
            thread of the loop's process (they share its interpreter lock) at this priority,
            below the loop's; ``"auto"``: 10 below the loop's (at least 1; 70 for the default
            80); ``"off"``: leave them.
        lock_memory: real time: ``mlockall(MCL_CURRENT | MCL_FUTURE)`` for the run.
        freeze_gc: real time: ``gc.collect(); gc.freeze()`` and GC disabled during the run.
        cpu: real time: pin the loop thread to this CPU (affinity); ``"auto"``: the highest
            allowed CPU when there are several; ``"off"`` (or ``None``): leave it.
        pin_helpers: real time, the loop pinned: every other thread of the process and of its
            child processes on the other CPUs for the run (:mod:`hil.realtime`).
        switch_interval_s: real time: the interpreter's switch interval for the run (s);
            ``None``: leave it.
    """

    period_s: float = 1e-3
    realtime: bool = False
    spin_s: float = 200e-6
    sched_fifo_priority: int | None = 80
    helper_fifo_priority: int | str = "auto"
    lock_memory: bool = True
    freeze_gc: bool = True
    cpu: int | str | None = "auto"
    pin_helpers: bool = True
    switch_interval_s: float | None = 1e-4

    def __post_init__(self) -> None:
        number(self.period_s, "period_s", PERIOD_MIN_S, PERIOD_MAX_S, "s", error=LoopConfigError)
        number(self.spin_s, "spin_s", 0.0, SPIN_MAX_S, "s", error=LoopConfigError)
        if self.sched_fifo_priority is not None:
            integer(self.sched_fifo_priority, "sched_fifo_priority", 1, 99, error=LoopConfigError)
        if isinstance(self.helper_fifo_priority, str):
            if self.helper_fifo_priority not in ("auto", "off"):
                raise LoopConfigError("helper_fifo_priority must be a priority below sched_fifo_priority, "
                                      f"\"auto\" or \"off\", got {self.helper_fifo_priority!r}")
        else:
            top = 98 if self.sched_fifo_priority is None else self.sched_fifo_priority - 1
            if top < 1:
                raise LoopConfigError("helper_fifo_priority must be below sched_fifo_priority (1): "
                                      "\"auto\" or \"off\"")
            integer(self.helper_fifo_priority, "helper_fifo_priority", 1, top, error=LoopConfigError)
        if isinstance(self.cpu, str):
            if self.cpu not in ("auto", "off"):
                raise LoopConfigError(f"cpu must be a CPU number, \"auto\" or \"off\", got {self.cpu!r}")
        elif self.cpu is not None:
            integer(self.cpu, "cpu", 0, 4095, error=LoopConfigError)
        if self.switch_interval_s is not None:
            number(self.switch_interval_s, "switch_interval_s", SWITCH_INTERVAL_MIN_S, SWITCH_INTERVAL_MAX_S,
                   "s", error=LoopConfigError)
        for name in ("realtime", "lock_memory", "freeze_gc", "pin_helpers"):
            if not isinstance(getattr(self, name), bool):
                raise LoopConfigError(f"{name} must be true or false, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class LoopReport:
    """What a run did and how well it kept time.

    Attributes:
        mode: ``"virtual"`` or ``"realtime"``.
        period_s: tick period (s).
        ticks: tick calls that returned (a tick that raised is not counted).
        overruns: ticks whose work ended after their own next deadline (real time only).
        skipped: slots not executed because their deadline had passed (real time only).
        lateness_us: ``{p50, p99, p99_9, max}`` of tick start − deadline (µs); values ``None``
            in virtual time or when no tick ran.
        work_us: ``{p50, p99, p99_9, max}`` of the tick's own duration (µs).
        wall_s: wall-clock duration (s) from deadline 0 (real time) / the first tick (virtual)
            to the end of the last tick.
        realtime_factor: simulated time / wall time (``None`` if the wall time is 0).
        notes: missing privileges, settings not applied, statistics caveats.
        stopped_by: ``"n_ticks"``, ``"tick"`` (it returned False), ``"exception"`` or
            ``"keyboard_interrupt"``.
        sim_time_s: simulated time covered (s): ``slots * period_s``, skipped slots included.
        last_k: index of the last tick called (``-1`` if none).
        settings: real time: each item of :data:`hil.realtime.ITEMS` -> ``(status, detail)``,
            status ``"applied"``, ``"refused"`` (why: in the detail and the notes) or
            ``"skipped"``; empty in virtual time (nothing is changed there).
        cpu: the CPU the loop thread ran on when it was pinned, else ``None``.
    """

    mode: str
    period_s: float
    ticks: int
    overruns: int
    skipped: int
    lateness_us: dict[str, float | None]
    work_us: dict[str, float | None]
    wall_s: float
    realtime_factor: float | None
    notes: tuple[str, ...]
    stopped_by: str
    sim_time_s: float = 0.0
    last_k: int = -1
    settings: dict[str, tuple[str, str]] = field(default_factory=dict)
    cpu: int | None = None
    # per tick, in tick order (the last ring-capacity ticks): work and lateness (ns; lateness
    # None in virtual time); kept out of to_dict()
    work_ns: np.ndarray | None = field(default=None, repr=False, compare=False)
    lateness_ns: np.ndarray | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly copy (plain floats/ints/str/None, lists instead of tuples)."""
        return {
            "mode": self.mode,
            "period_s": float(self.period_s),
            "ticks": int(self.ticks),
            "overruns": int(self.overruns),
            "skipped": int(self.skipped),
            "lateness_us": plain(self.lateness_us),
            "work_us": plain(self.work_us),
            "wall_s": float(self.wall_s),
            "realtime_factor": plain(self.realtime_factor),
            "notes": list(self.notes),
            "stopped_by": self.stopped_by,
            "sim_time_s": float(self.sim_time_s),
            "last_k": int(self.last_k),
            "settings": {k: {"status": st, "detail": d} for k, (st, d) in self.settings.items()},
            "cpu": self.cpu,
        }

    def format(self) -> str:
        """Short human-readable multi-line summary."""
        def stats(d: dict[str, float | None]) -> str:
            return format_summary(d, _STAT_KEYS, "9.1f")

        rtf = "n/a" if self.realtime_factor is None else f"{self.realtime_factor:.3f}"
        lines = [
            f"FixedStepLoop [{self.mode}]  period {self.period_s * 1e3:g} ms  "
            f"stopped by {self.stopped_by}",
            f"  ticks {self.ticks}  overruns {self.overruns}  skipped {self.skipped}  "
            f"sim {self.sim_time_s:.3f} s  wall {self.wall_s:.3f} s  realtime factor {rtf}",
            f"  lateness us: {stats(self.lateness_us)}",
            f"  work us:     {stats(self.work_us)}",
        ]
        lines += ["  " + line for line in format_settings(self.to_dict()["settings"])]
        lines += [f"  note: {n}" for n in self.notes if not self._said(n)]
        return "\n".join(lines)

    def _said(self, note: str) -> bool:
        """The note is the detail of a refused setting (printed with it)."""
        return any(st == "refused" and d == note for st, d in self.settings.values())


def format_settings(settings: dict[str, dict[str, str]]) -> list[str]:
    """One line per status (``applied: gc (...); cpu (...)``) of a report's ``settings`` in its
    :meth:`LoopReport.to_dict` form; no lines in virtual time."""
    lines = []
    for status in ("applied", "refused", "skipped"):
        names = [k for k in ITEMS if settings.get(k, {}).get("status") == status]
        if names:
            lines.append(f"{status}: " + "; ".join(f"{k} ({settings[k]['detail']})" for k in names))
    return lines


def _stats_us(samples_ns: np.ndarray, max_ns: int | None) -> dict[str, float | None]:
    """The report's part of :func:`hil.stats.summary` in µs; ``max_ns``: the exact maximum
    (the ring may have dropped it)."""
    s = summary(samples_ns / 1e3)
    out = {k: s[k] for k in _STAT_KEYS}
    if s["n"] and max_ns is not None:
        out["max"] = float(max_ns) / 1e3
    return out


class FixedStepLoop:
    """Calls ``tick(k, t_s)`` once per period, in virtual or real time (see the module doc).

    Attributes:
        config: the :class:`LoopConfig`.
        last_report: the report of the last (or the interrupted) run, ``None`` before any.
        t0_ns: :data:`clock_ns` time of deadline 0 of the current/last real-time run, so the
            deadline of slot ``k`` is ``t0_ns + int(k * period_s * 1e9)``; ``None`` before.
        cpu: the CPU the loop thread is pinned to in the current/last real-time run (set before
            its first tick; ``None``: not pinned): helper processes started meanwhile belong on
            :func:`hil.realtime.helper_cpus` ``(loop.cpu)``.
    """

    def __init__(self, config: LoopConfig = LoopConfig()) -> None:
        self.config = config
        self.last_report: LoopReport | None = None
        self.t0_ns: int | None = None
        self.cpu: int | None = None

    def deadline_ns(self, k: int) -> int:
        """:data:`clock_ns` deadline of slot ``k`` of the current/last real-time run (ns)."""
        if self.t0_ns is None:
            raise RuntimeError("no real-time run yet")
        return self.t0_ns + int(k * (self.config.period_s * 1e9))

    def run(
        self,
        tick: Callable[[int, float], bool],
        n_ticks: int | None = None,
        *,
        progress: Callable[[int], None] | None = None,
        progress_every: int = 1000,
    ) -> LoopReport:
        """Run until ``tick`` returns a false value or slot ``n_ticks`` is reached.

        Args:
            tick: ``tick(k, t_s) -> bool``; ``k`` tick index, ``t_s = k * period_s`` (s).
                Return True to continue, False to stop.
            n_ticks: number of slots (``k`` runs over ``0 .. n_ticks-1``); ``None``: no limit.
            progress: called with the number of slots done (``k + 1``) every
                ``progress_every`` executed ticks, after the tick's timed work; keep it cheap,
                in real time its duration eats into the wait for the next deadline.
            progress_every: ticks between progress calls (>= 1).

        Returns:
            The :class:`LoopReport` (also kept as :attr:`last_report`).

        Raises:
            Whatever ``tick`` or ``progress`` raised, and KeyboardInterrupt; settings are
            restored first and the partial report is set as ``exc.loop_report`` and
            :attr:`last_report`.
        """
        if n_ticks is not None and n_ticks < 0:
            raise ValueError(f"n_ticks must be >= 0 or None, got {n_ticks}")
        if progress_every < 1:
            raise ValueError(f"progress_every must be >= 1, got {progress_every}")
        self.last_report = None
        cap = max(1, min(n_ticks, _RING_CAPACITY) if n_ticks is not None else _RING_CAPACITY)
        if self.config.realtime:
            return self._run_realtime(tick, n_ticks, progress, progress_every, cap)
        return self._run_virtual(tick, n_ticks, progress, progress_every, cap)

    # ------------------------------------------------------------------ virtual time
    def _run_virtual(self, tick: Callable[[int, float], bool], n_ticks: int | None,
                     progress: Callable[[int], None] | None, progress_every: int,
                     cap: int) -> LoopReport:
        period_s = self.config.period_s
        work = np.zeros(cap, dtype=np.int64)
        clock = clock_ns
        st = _State()
        limit = n_ticks if n_ticks is not None else -1
        t_begin = clock()
        try:
            k = 0
            j = 0          # ring index
            max_work = 0
            while k != limit:
                st.last_k = k
                s = clock()
                cont = tick(k, k * period_s)
                e = clock()
                w = e - s
                work[j] = w
                if w > max_work:
                    max_work = w
                    st.max_work = w
                j += 1
                if j == cap:
                    j = 0
                k += 1
                st.ticks = k
                st.end_ns = e
                if progress is not None and k % progress_every == 0:
                    progress(k)
                if not cont:
                    st.stopped_by = "tick"
                    break
            else:
                st.stopped_by = "n_ticks"
        except BaseException as exc:
            st.stopped_by = "keyboard_interrupt" if isinstance(exc, KeyboardInterrupt) else "exception"
            st.end_ns = clock()
            report = self._report("virtual", st, None, work, t_begin, [], slots=st.ticks)
            _attach(exc, report)
            raise
        return self._report("virtual", st, None, work, t_begin, [], slots=st.ticks)

    # ------------------------------------------------------------------ real time
    def _run_realtime(self, tick: Callable[[int, float], bool], n_ticks: int | None,
                      progress: Callable[[int], None] | None, progress_every: int,
                      cap: int) -> LoopReport:
        cfg = self.config
        period_s = cfg.period_s
        period_ns = period_s * 1e9            # float: deadlines t0 + int(k*period_ns), no drift
        spin_ns = int(cfg.spin_s * 1e9)
        lat = np.empty(cap, dtype=np.int64)
        work = np.empty(cap, dtype=np.int64)
        lat.fill(0)                           # touch the pages before locking / the loop
        work.fill(0)
        notes: list[str] = []
        st = _State()
        settings = RealtimeSettings(cfg, notes)
        clock = clock_ns
        sleep = time.sleep
        limit = n_ticks if n_ticks is not None else -1
        t0 = 0
        k = 0
        try:
            settings.apply()
            self.cpu = settings.cpu
            t0 = clock() + int(period_ns)
            self.t0_ns = t0
            st.end_ns = t0
            j = 0
            max_lat = -(1 << 62)
            max_work = 0
            ticks = 0
            while k != limit:
                deadline = t0 + int(k * period_ns)
                rem = deadline - clock()
                if rem > spin_ns:
                    sleep((rem - spin_ns) * 1e-9)
                while clock() < deadline:
                    pass
                s = clock()
                st.last_k = k
                cont = tick(k, k * period_s)
                e = clock()
                late = s - deadline
                w = e - s
                lat[j] = late
                work[j] = w
                if late > max_lat:
                    max_lat = late
                    st.max_lat = late
                if w > max_work:
                    max_work = w
                    st.max_work = w
                j += 1
                if j == cap:
                    j = 0
                ticks += 1
                st.ticks = ticks
                st.end_ns = e
                nxt = k + 1
                next_deadline = t0 + int(nxt * period_ns)
                if e > next_deadline:
                    st.overruns += 1
                if progress is not None and ticks % progress_every == 0:
                    progress(nxt)
                if not cont:
                    k = nxt
                    st.stopped_by = "tick"
                    break
                now = clock()
                if now >= next_deadline:
                    # Skip every slot whose deadline has passed; resume at the next future one.
                    nk = int((now - t0) // period_ns) + 1
                    while t0 + int(nk * period_ns) <= now:
                        nk += 1
                    while nk - 1 > nxt and t0 + int((nk - 1) * period_ns) > now:
                        nk -= 1
                    if limit >= 0 and nk > limit:
                        nk = limit
                    st.skipped += nk - nxt
                    nxt = nk
                k = nxt
            else:
                st.stopped_by = "n_ticks"
        except BaseException as exc:
            st.stopped_by = "keyboard_interrupt" if isinstance(exc, KeyboardInterrupt) else "exception"
            settings.restore()
            if t0 == 0:                       # interrupted during the set-up
                t0 = clock()
            if st.end_ns < t0 or st.ticks == 0:
                st.end_ns = max(clock(), t0)
            report = self._report("realtime", st, lat, work, t0, notes,
                                  slots=st.last_k + 1 if st.last_k >= 0 else 0, settings=settings)
            _attach(exc, report)
            raise
        settings.restore()
        return self._report("realtime", st, lat, work, t0, notes, slots=k, settings=settings)

    # ------------------------------------------------------------------ report
    def _report(self, mode: str, st: "_State", lat: np.ndarray | None, work: np.ndarray,
                t_begin_ns: int, notes: list[str], *, slots: int,
                settings: RealtimeSettings | None = None) -> LoopReport:
        n = min(st.ticks, work.size)
        if st.ticks > work.size:
            notes.append(f"percentiles over the last {work.size} ticks only (ring buffer); "
                         "max, counts exact")
        if mode == "virtual":
            lateness = {k: None for k in _STAT_KEYS}
        else:
            assert lat is not None
            lateness = _stats_us(lat[:n], st.max_lat if st.ticks else None)
        work_us = _stats_us(work[:n], st.max_work if st.ticks else None)

        def in_order(ring: np.ndarray) -> np.ndarray:
            if st.ticks <= ring.size:
                return ring[:st.ticks].copy()
            j = st.ticks % ring.size  # the next slot to be written: the oldest sample
            return np.concatenate([ring[j:], ring[:j]])
        wall_s = max(0, st.end_ns - t_begin_ns) / 1e9
        sim_s = slots * self.config.period_s
        report = LoopReport(
            mode=mode,
            period_s=self.config.period_s,
            ticks=st.ticks,
            overruns=st.overruns,
            skipped=st.skipped,
            lateness_us=lateness,
            work_us=work_us,
            wall_s=wall_s,
            realtime_factor=(sim_s / wall_s) if wall_s > 0 else None,
            notes=tuple(notes),
            stopped_by=st.stopped_by,
            sim_time_s=sim_s,
            last_k=st.last_k,
            work_ns=in_order(work),
            lateness_ns=None if lat is None else in_order(lat),
            settings=dict(settings.items) if settings is not None else {},
            cpu=settings.cpu if settings is not None else None,
        )
        self.last_report = report
        return report


@dataclass
class _State:
    """Mutable counters of one run (kept outside the hot locals so a partial report works)."""

    ticks: int = 0
    overruns: int = 0
    skipped: int = 0
    last_k: int = -1
    end_ns: int = 0
    max_lat: int = 0
    max_work: int = 0
    stopped_by: str = "exception"


def _attach(exc: BaseException, report: LoopReport) -> None:
    try:
        exc.loop_report = report  # type: ignore[attr-defined]
    except (AttributeError, TypeError):
        pass
