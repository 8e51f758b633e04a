"""``--live`` on the command line and the ``[live]`` table of a bench file."""

from __future__ import annotations


import pytest

from hil.recorder import load_recording

pytest.importorskip("foxglove")

from hil.bench_config import BenchFileError, bench_from_dict  # noqa: E402
from hil.cli import main  # noqa: E402
from hil.live.config import LiveConfig  # noqa: E402


def test_bench_file_live_table():
    cfg = bench_from_dict({"live": {"port": 9100, "rate_hz": 50.0, "signals": ["joint*.q_rad"], "pace": "free"}})
    assert cfg.live == LiveConfig(port=9100, rate_hz=50.0, signals=("joint*.q_rad",), pace="free")
    assert bench_from_dict({}).live is None
    with pytest.raises(BenchFileError, match="live.rate"):
        bench_from_dict({"live": {"rate": 5.0}})
    with pytest.raises(BenchFileError, match="live"):
        bench_from_dict({"live": {"pace": "fast"}})


def test_run_with_live_serves_on_loopback_and_cleans_up(tmp_path, capsys):
    sc = tmp_path / "short.scenario.toml"
    sc.write_text('[[steps]]\ndo = "enable"\n[[steps]]\ndo = "set_param"\n'
                  'name = "position_loop.kp_1_s.j2"\nvalue = 30.0\n[[steps]]\ndo = "wait"\nseconds = 0.2\n')
    out = tmp_path / "o"
    assert main(["run", str(sc), "--live", "--live-pace", "free", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "live: Foxglove WebSocket on ws://127.0.0.1:" in err and "parameters on 127.0.0.1:" in err
    assert not (out / "live.json").exists()  # removed when the bench closed
    events = load_recording(out / "short" / "recording.mf4").events
    assert "param position_loop.kp_1_s.j2 40 → 30" in [e.label for e in events]


def test_a_taken_live_port_is_one_line_and_leaves_nothing_running(tmp_path, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        bench = tmp_path / "b.toml"
        bench.write_text(f"[live]\nport = {port}\n")
        assert main(["demo", "--bench", str(bench), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert f"cannot start the live view on 127.0.0.1:{port}" in err and "Traceback" not in err
