"""The bench's one event stream: every event of a run (controller and backend events, step
ends, parameter changes, faults, marks) is put into it once, and each consumer receives every
event exactly once.

Two kinds of consumer: a *listener* (:meth:`EventStream.listen`) is called in the putting
thread at once, one event at a time (the recorder: captures may trigger on an event at its
tick); a *subscription* (:meth:`EventStream.subscribe`) reads from another thread what was put
since its last :meth:`Subscription.take` (the live view's service thread, which sends them to its process). Thread-safe: any
thread may put. The stream keeps an event only until every subscription has taken it (nothing
without one): memory stays flat over a long run.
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
        self._next = start  # the number of the next event to take (counted from the first put)

    def take(self) -> list[Event]:
        """The events put since the last take (oldest first)."""
        return self._stream._take(self)


class EventStream:
    """Ordered events; listeners called on :meth:`put`, subscriptions read at their pace."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._deliver = threading.RLock()  # a listener may put again (re-entrant)
        self._log: list[Event] = []  # the events not yet taken by every subscription
        self._first = 0  # the number of _log[0]
        self._subs: list[Subscription] = []
        self._listeners: list[Callable[[int, str], None]] = []

    def listen(self, fn: Callable[[int, str], None]) -> None:
        """Call ``fn(tick, text)`` for every later event, in the putting thread."""
        self._listeners.append(fn)

    def subscribe(self) -> Subscription:
        """A reader of the events put from now on."""
        with self._lock:
            sub = Subscription(self, self._first + len(self._log))
            self._subs.append(sub)
            return sub

    def _take(self, sub: Subscription) -> list[Event]:
        with self._lock:
            out = self._log[sub._next - self._first:]
            sub._next = self._first + len(self._log)
            done = min(s._next for s in self._subs)  # taken by every reader: kept no longer
            del self._log[:done - self._first]
            self._first = done
        return out

    def put(self, tick: int, text: str) -> None:
        """One event before row ``tick``: to every listener, and kept for the subscriptions."""
        ev = Event(int(tick), str(text))
        with self._deliver:  # one event at a time to the listeners, in the order of the log
            with self._lock:
                if self._subs:
                    self._log.append(ev)
                else:
                    self._first += 1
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
        """Events put so far."""
        return self._first + len(self._log)
