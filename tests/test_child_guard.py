"""The child guard runs a module in its own process and ends that process as the module ends:
its exit code and everything it printed come through, though the guard skips the interpreter's
teardown (``os._exit``)."""

from __future__ import annotations

import os
import subprocess
import sys

from hil.emulator.child_guard import guarded_popen


def _guarded(module_args: list[str], remove: str | None = None) -> subprocess.CompletedProcess:
    proc, w = guarded_popen(module_args, remove=remove, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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
