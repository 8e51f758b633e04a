"""The bench's one event stream: every event of a run (controller and backend events, step
ends, parameter changes, faults, marks) is put into it once, and each consumer receives every
event exactly once.

Two kinds of consumer: a *listener* (:meth:`EventStream.listen`) is called in the putting
thread at once, one event at a time (the recorder: captures may trigger on an event at its
tick); a *subscription*
(:meth:`EventStream.subscribe`) reads from another thread what was put since its last
:meth:`Subscription.take` (the live view's service thread, which sends them to its process).
Thread-safe: any thread may put.
"""

from __future__ import annotations

import threading
from typing import Callable, NamedTuple

__all__ = ["Event", "EventStream", "Subscription"]


class Event(NamedTuple):
    """``text`` happened before row ``tick`` (the bench's executed ticks = recorded rows)."""

    tick: int
    text: str


class Subscription:
    """A reader of an :class:`EventStream`: :meth:`take` returns each event once, in order."""

    def __init__(self, stream: "EventStream", start: int) -> None:
        self._stream = stream
        self._next = start

    def take(self) -> list[Event]:
        """The events put since the last take (oldest first)."""
        with self._stream._lock:
            log = self._stream._log
            out = log[self._next:]
            self._next = len(log)
        return out


class EventStream:
    """Ordered events; listeners called on :meth:`put`, subscriptions read at their pace."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._deliver = threading.RLock()  # a listener may put again (re-entrant)
        self._log: list[Event] = []
        self._listeners: list[Callable[[int, str], None]] = []

    def listen(self, fn: Callable[[int, str], None]) -> None:
        """Call ``fn(tick, text)`` for every later event, in the putting thread."""
        self._listeners.append(fn)

    def subscribe(self) -> Subscription:
        """A reader of the events put from now on."""
        with self._lock:
            return Subscription(self, len(self._log))

    def put(self, tick: int, text: str) -> None:
        """One event before row ``tick``: into the log, then to every listener."""
        ev = Event(int(tick), str(text))
        with self._deliver:  # one event at a time to the listeners, in the log's order
            with self._lock:
                self._log.append(ev)
            for fn in self._listeners:
                fn(ev.tick, ev.text)

    def exclusive(self) -> threading.RLock:
        """``with stream.exclusive():`` no listener runs meanwhile (e.g. while the recorder a
        listener marks into opens or closes its file)."""
        return self._deliver

    def drain(self, events: list) -> None:
        """Put every ``(tick, text)`` of a producer's list and take them out of it (the producer
        may append meanwhile, from any thread: what it appends after the copy stays for the
        next drain)."""
        n = len(events)
        batch = events[:n]
        del events[:n]
        for tick, text in batch:
            self.put(tick, text)

    def __len__(self) -> int:
        return len(self._log)
