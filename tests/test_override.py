"""hil.bench.override: the one way to override a bench configuration."""

import pytest

from hil.bench_config import BenchConfig, BenchFileError, override

CAB = BenchConfig(backend="cabinet", backend_options={"cabinet": "thread", "can": {"interface": "virtual"}})


def test_none_keeps_everything():
    assert override(CAB) == CAB
    assert override(CAB, backend="cabinet") == CAB  # the same backend keeps its options


def test_a_new_backend_drops_the_old_backends_options():
    fmu = override(CAB, backend="fmu")
    assert fmu.backend == "fmu" and dict(fmu.backend_options) == {}
    back = override(fmu, backend="cabinet")
    assert dict(back.backend_options) == {}  # dropped options do not come back
    opts = override(CAB, backend="fmu", backend_options={"q0_deg": [0, 0, 0, 0, 90, 0]})
    assert dict(opts.backend_options) == {"q0_deg": [0, 0, 0, 0, 90, 0]}


def test_other_values_and_the_trace_rule(tmp_path):
    cfg = override(BenchConfig(), robot="r.toml", realtime=True)
    assert (cfg.robot, cfg.realtime) == ("r.toml", True)
    assert override(cfg, realtime=False).realtime is False
    traced = override(CAB, trace=str(tmp_path / "t.asc"))
    assert traced.backend_options["trace"] == str(tmp_path / "t.asc")
    assert traced.backend_options["cabinet"] == "thread"
    with pytest.raises(BenchFileError, match="needs a CAN backend.*not 'fmu'"):
        override(BenchConfig(), trace="t.asc")
    assert override(BenchConfig(), backend="drives", trace="t.blf").backend_options == {"trace": "t.blf"}


def test_one_list_of_step_actions():
    import hil.scenario as sc
    from hil.pytest_plugin import HilBench

    hb = HilBench(bench=None, runner=None)
    for act in sc.ACTIONS:
        assert act in sc.__doc__  # the documented table names every action
        if act != "compare":
            assert callable(getattr(hb, act))
    with pytest.raises(AttributeError):
        hb.not_an_action  # noqa: B018 - the attribute access is what must raise
