"""StopRequest: SIGINT/SIGTERM become a flag (no exception raised into the main thread, no lock
taken in the handler), and the previous handlers come back on exit."""

import os
import signal
import threading
import time

import pytest

from hil.transport.stop_request import StopRequest


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_sets_the_flag_and_raises_nothing(sig):
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    done = threading.Event()
    with StopRequest() as stop:
        assert not stop.requested
        os.kill(os.getpid(), sig)  # delivered to the main thread at its next bytecode
        deadline = time.monotonic() + 5.0
        while not stop.requested and time.monotonic() < deadline:
            done.wait(0.01)  # the main thread inside Event.wait, as the hub's loop is
        assert stop.requested and stop.signum == sig
    assert {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} == before


def test_outside_the_main_thread_it_installs_nothing():
    seen = []

    def body():
        with StopRequest() as stop:
            seen.append((stop.requested, signal.getsignal(signal.SIGTERM)))

    before = signal.getsignal(signal.SIGTERM)
    t = threading.Thread(target=body)
    t.start()
    t.join(5.0)
    assert seen == [(False, before)]
