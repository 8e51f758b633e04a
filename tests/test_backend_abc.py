"""The backend contract (hil.io.BackendABC): a third-party backend registered through a real
entry point and run through the bench; a class that is not a subclass refused; the declared
defaults of the optional capabilities."""

from pathlib import Path

import numpy as np
import pytest

from hil.backends import NotABackend, UnknownBackend, available, backend_class
from hil.bench import Bench
from hil.bench_config import BenchConfig, BenchFileError
from hil.steps import Enable, MoveJoint, Wait
from hil.faults import FaultError
from hil.io import BackendABC, BackendError

THIRD_PARTY = Path(__file__).parent / "data" / "thirdparty"  # a package + its .dist-info


@pytest.fixture
def third_party(monkeypatch):
    """The directory of an installed third-party package on sys.path (its entry points seen)."""
    monkeypatch.syspath_prepend(str(THIRD_PARTY))


class CoreOnly(BackendABC):
    """The required core and nothing else (the defaults are under test)."""

    def __init__(self, robot=None, period_s=1e-3, options=None):
        self.calls = []

    def open(self):
        self.calls.append("open")

    def power_on(self):
        return [], np.zeros(6, dtype=np.int64)

    def read(self, sensors):
        pass

    def write(self, actuators):
        pass

    def close(self):
        self.calls.append("close")


def test_third_party_backend_registered_and_run_through_the_bench(third_party):
    assert "ideal" in available()
    cls = backend_class("ideal")
    assert issubclass(cls, BackendABC) and cls.__module__ == "ideal_backend"
    with Bench(BenchConfig(backend="ideal")) as b:
        assert b.backend.is_open and b.backend.lockstep  # the bench set it: virtual time
        q0 = b.power_on()
        np.testing.assert_allclose(q0, b.robot.home, atol=1e-6)
        goal = b.robot.home + np.array([0.3, -0.2, 0.25, 0.1, -0.1, 0.2])
        res = b.run([Enable(), MoveJoint(q_goal=tuple(goal), speed_scale=0.5), Wait(0.3)])
        assert res.ok, res.message
        # ideal drives: the P loop's one-tick lag decays (40/s) to the encoder resolution
        # (2 pi / 10000 counts / reducer ratio >= 50: 1.3e-5 rad)
        np.testing.assert_allclose(b.controller.q, goal, atol=2e-5)
        assert b.backend.writes == b.tick  # one write per executed tick
        assert not any(n.startswith("plant.") for n, _ in b.signals)  # no monitor signals by default
        with pytest.raises(FaultError, match="backend 'ideal' offers none"):
            b.inject("plant_error")
        b.inject("drive_fault", axis=2, ticks=3)  # not its own: acted at the sensor frame
        assert not b.run([Enable()]).ok and "fault" in b.controller.fault.lower()
    assert not b.backend.is_open


def test_not_a_subclass_is_refused_with_a_one_line_message(third_party):
    with pytest.raises(NotABackend) as info:
        backend_class("not_a_backend")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg == ("backend 'not_a_backend' (ideal_backend:NotABackend) is not a subclass of "
                   "hil.io.BackendABC")
    with pytest.raises(BenchFileError, match=r"key 'backend.name': backend 'not_a_backend' .* not a subclass"):
        Bench(BenchConfig(backend="not_a_backend"))
    assert isinstance(info.value, UnknownBackend)  # callers that catch the unknown name catch it


def test_builtin_backends_subclass_the_base():
    for name in ("fmu", "cabinet", "drives"):
        cls = backend_class(name)
        assert issubclass(cls, BackendABC) and cls.name == name
    import hil.io

    assert not hasattr(hil.io, "Backend")  # one name for the contract


def test_the_core_is_abstract():
    class NoWrite(BackendABC):
        def open(self): ...
        def power_on(self): ...
        def read(self, sensors): ...
        def close(self): ...

    with pytest.raises(TypeError, match="write"):
        NoWrite()


def test_defaults_behave_as_declared():
    be = CoreOnly()
    assert be.name == "CoreOnly" and CoreOnly.options_class is None
    assert tuple(be.monitor_signals) == () and tuple(be.supported_faults) == ()
    out = np.full(3, 7.0)
    be.monitor(out)
    assert (out == 7.0).all()  # nothing to write
    assert be.lockstep is True
    be.lockstep = False  # the bench sets it on every backend
    assert be.lockstep is False and CoreOnly.lockstep is True
    be.advance_to(0.123)  # nothing to catch up on
    with pytest.raises(BackendError, match=r"backend 'CoreOnly' cannot inject fault 'plant_error' \(it offers: none\)"):
        be.inject_fault("plant_error")

    class TwoFaults(CoreOnly):
        name = "two"
        supported_faults = ("can_drop", "can_delay")

    with pytest.raises(BackendError, match=r"cannot inject fault 'x' \(it offers: can_drop, can_delay\)"):
        TwoFaults().inject_fault("x")
    assert TwoFaults.name == "two" and type("Sub", (TwoFaults,), {}).name == "two"  # inherited
    opts = {"a": 1, "can": {"interface": "virtual"}}
    iso = CoreOnly.isolated_options(opts, "run7")
    assert iso == opts and iso is not opts  # no bus of its own needed: the options as they are
    with CoreOnly() as cm:
        assert cm.calls == ["open"]
    assert cm.calls == ["open", "close"]


def test_private_bus_keeps_a_busless_backends_options(third_party):
    from hil.demo import private_bus

    cfg = BenchConfig(backend="ideal", backend_options={"q0_rad": [0.0] * 6})
    assert private_bus(cfg, "t1") == cfg  # nothing to isolate: the same bench
    real = BenchConfig(backend="cabinet", backend_options={"can": {"interface": "socketcan", "channel": "can0"}})
    assert private_bus(real, "t1") is None  # a real bus cannot be private
    virt = private_bus(BenchConfig(backend="cabinet", backend_options={"can": {"interface": "virtual"}}), "t1")
    assert virt.backend_options["can"]["channel"].endswith("-t1")
