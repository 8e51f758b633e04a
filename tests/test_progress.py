"""The one progress display (hil.progress): 20 % lines off a terminal, a bar on one, 100 % at
the end of a finished job; the sweep's per-run lines go through it."""

import io

from hil.progress import Progress
from hil.sweep import print_progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def _pct_lines(text: str) -> list[str]:
    return [ln.split("%")[0].strip() for ln in text.splitlines() if "%" in ln]


def test_lines_without_terminal_name_every_20_pct_step_once(capsys):
    """Sparse updates (as a slow loop gives) still print each 20 % step, in order, once."""
    bar = Progress(10.0)
    for sim_s in (0.5, 2.1, 5.9, 6.3, 6.4, 8.05, 9.99, 10.0, 10.0):
        bar.update(sim_s)
    bar.close(done=True, value=10.0)
    assert _pct_lines(capsys.readouterr().err) == ["20", "40", "60", "80", "100"]
    # the total was an overestimate: a finished run still ends at 100 %, an aborted one does not
    for done, last in ((True, "100"), (False, "60")):
        bar = Progress(10.0)
        bar.update(6.5)
        bar.close(done=done, value=6.5)
        assert _pct_lines(capsys.readouterr().err)[-1] == last


def test_terminal_bar_is_redrawn_in_place_and_ends_with_a_newline():
    out = _Tty()
    bar = Progress(4.0, stream=out)
    for v in (1.0, 1.0, 2.0, 4.0):
        bar.update(v)
    bar.close(done=True, value=4.0)
    text = out.getvalue()
    frames = text.rstrip("\n").split("\r")[1:]
    assert [f.split("]")[1].split("%")[0].strip() for f in frames] == ["25", "50", "100"]  # no repeat
    assert text.endswith("\n") and text.count("\n") == 1
    assert "[" + "#" * 30 + "]" in frames[-1] and "4.00 s simulated" in frames[-1]


def test_sweep_progress_prints_one_line_per_run_and_the_bar_on_a_terminal():
    outcomes = [{"index": i, "ok": i != 1, "error": "boom", "wall_s": 0.5} for i in range(3)]
    plain_out = io.StringIO()
    cb = print_progress(lambda i: f"run{i}", plain_out)
    for done, o in enumerate(outcomes, 1):
        cb(done, 3, o)
    assert plain_out.getvalue().splitlines() == ["  [1/3] run0  ok  (0.50 s)", "  [2/3] run1  FAILED: boom  (0.50 s)",
                                                 "  [3/3] run2  ok  (0.50 s)"]
    tty = _Tty()
    cb = print_progress(lambda i: f"run{i}", tty)
    for done, o in enumerate(outcomes, 1):
        cb(done, 3, o)
    text = tty.getvalue()
    assert all(f"[{d}/3] run{d - 1}" in text for d in (1, 2, 3))
    assert "100%  3/3 runs" in text and text.endswith("\n")
