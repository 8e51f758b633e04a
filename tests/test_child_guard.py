"""The child guard runs a module in its own process and ends that process as the module ends:
its exit code and everything it printed come through, though the guard skips the interpreter's
teardown (``os._exit``); python-can comes without its MF4 support there (asammdf and pandas
not loaded at its import)."""

from __future__ import annotations

import os
import subprocess
import sys

from hil.emulator.child_guard import guarded_popen


def _guarded(module_args: list[str], remove: str | None = None,
             env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    proc, w = guarded_popen(module_args, remove=remove, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    try:
        out, err = proc.communicate(timeout=60)
    finally:
        os.close(w)
    return subprocess.CompletedProcess(module_args, proc.returncode, out, err)


def test_the_guarded_modules_exit_code_and_output_come_through(tmp_path):
    tmp = tmp_path / "guarded"
    tmp.mkdir()
    # the cabinet refusing a bench file that does not exist: exit code 2, its one line on stderr
    got = _guarded(["hil.emulator.virtual_cabinet", "--bench", str(tmp_path / "missing.toml")], remove=str(tmp))
    assert got.returncode == 2, got
    assert got.stderr.strip().splitlines()[-1].startswith("robot-hil cabinet: error:") and "missing.toml" in got.stderr
    assert not tmp.exists()  # --remove: the guard removed the parent's temp dir as the child ended
    # a module that prints and returns: the same exit code and output as run plainly
    plain = subprocess.run([sys.executable, "-m", "json.tool", "--help"], capture_output=True, text=True, timeout=60)
    got = _guarded(["json.tool", "--help"])
    assert (got.returncode, got.stdout) == (plain.returncode, plain.stdout) and "usage:" in got.stdout


PROBE = """
import sys
import can
assert "asammdf" not in sys.modules and "pandas" not in sys.modules, "python-can's MF4 support was loaded"
with can.Bus(interface="virtual", channel="probe", receive_own_messages=True) as bus:
    bus.send(can.Message(arbitration_id=0x181, data=b"ok", is_extended_id=False))
    assert bytes(bus.recv(1.0).data) == b"ok"
try:
    can.Logger(sys.argv[1])
except Exception as exc:
    print("mf4 refused:", type(exc).__name__)
import asammdf  # still importable on its own
print("asammdf", asammdf.__version__)
"""


def test_a_guarded_child_has_python_can_without_its_mf4_support_and_asammdf_still_there(tmp_path):
    probe = tmp_path / "probe_mod.py"
    probe.write_text(PROBE, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    got = _guarded(["probe_mod", str(tmp_path / "t.mf4")], env=env)
    assert got.returncode == 0, got.stderr
    lines = got.stdout.splitlines()
    assert lines[0] == "mf4 refused: NotImplementedError" and lines[1].startswith("asammdf "), got.stdout
    assert not (tmp_path / "t.mf4").exists()

