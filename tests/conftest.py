"""Shared fixtures: the default robot, an FMU bench, a loopback CAN hub and bench
configurations for the cabinet backend (in a thread on a virtual bus, or in its own process
over the hub)."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any, Callable, Iterator

import pytest

from controller.robot import default_robot
from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.transport.canhub import CanHub


@pytest.fixture(scope="session")
def robot():
    return default_robot()


@pytest.fixture
def bench() -> Iterator[Bench]:
    """The default bench (in-process plant FMU), opened and powered on; closed afterwards."""
    b = Bench(BenchConfig())
    b.open()
    b.power_on()
    yield b
    b.close()


@pytest.fixture
def hub() -> Iterator[CanHub]:
    """A loopback socketcand hub on an ephemeral port of 127.0.0.1."""
    with CanHub("127.0.0.1", 0) as h:
        yield h


@pytest.fixture
def cabinet_config() -> Callable[..., BenchConfig]:
    """Factory: the cabinet backend, the cabinet in a thread on a virtual python-can channel of
    its own; keyword arguments are further backend options."""

    def make(**opts: Any) -> BenchConfig:
        base = {"can": {"interface": "virtual", "channel": f"test-{time.monotonic_ns()}"}, "cabinet": "thread"}
        base.update(opts)
        return replace(BenchConfig(), backend="cabinet", backend_options=base)

    return make


@pytest.fixture
def hub_config(hub: CanHub) -> Callable[..., BenchConfig]:
    """Factory: the cabinet backend, the cabinet in its own process, both joined through the
    test's ``hub`` on ``channel``; keyword arguments are further backend options."""

    def make(channel: str = "vcan0", **opts: Any) -> BenchConfig:
        can_cfg = {"interface": "socketcand", "host": "127.0.0.1", "port": hub.port, "channel": channel,
                   "tcp_tune": True}
        return replace(BenchConfig(), backend="cabinet",
                       backend_options={"can": can_cfg, "cabinet": "process", **opts})

    return make


def _process_gone(pid: int, limit_s: float = 20.0) -> bool:
    """Wait (up to ``limit_s``) until process ``pid`` has ended (reaped, or a zombie nobody
    reaped yet); True if it did."""
    end = time.monotonic() + limit_s
    while True:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(0.02)


@pytest.fixture
def process_gone() -> Callable[..., bool]:
    """``process_gone(pid, limit_s=20)``: wait until a process has ended; True if it did
    (``limit_s=0``: has it ended now)."""
    return _process_gone
