"""SIGKILL during a paced 1 kHz recording: what is on disk reads back in asammdf, exact, and at
most about the last second is missing."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
from asammdf import MDF

CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    from hil.recording.stream import StreamRecorder
    from hil.signals import bench_registry

    reg = bench_registry()
    sel = reg.select(["loop.t_s", "joint*.q_rad", "drive*.status"])
    rec = StreamRecorder(sys.argv[1], sel, period_s=0.001, chunk_s=0.25).start()
    row = np.zeros(len(reg))
    t0 = time.monotonic()
    print("started", flush=True)
    k = 0
    while True:   # paced like the loop: skip the slots we are late for
        k = max(k + 1, int((time.monotonic() - t0) / 0.001))
        row[:] = np.sin(k * 1e-3 + np.arange(len(row)))
        row[32:38] = k % 65536
        rec.record(k, row)
        time.sleep(max(0.0, t0 + (k + 1) * 0.001 - time.monotonic()))
""")


def test_sigkill_keeps_all_but_the_last_second(tmp_path):
    path = tmp_path / "killed.mf4"
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    p = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, env=env,
                         text=True)
    try:
        assert p.stdout.readline().strip() == "started"
        t_start = time.monotonic()
        time.sleep(2.5)
        elapsed = time.monotonic() - t_start
        p.send_signal(signal.SIGKILL)
    finally:
        p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    with open(path, "rb") as f:
        assert f.read(8) == b"UnFinMF "
    with MDF(str(path)) as mdf:
        t = mdf.get("loop.t_s")
        ticks = np.rint(t.timestamps / 0.001).astype(np.int64)
        assert np.all(np.diff(ticks) > 0)
        assert ticks[-1] * 0.001 >= elapsed - 1.0, (ticks[-1], elapsed)
        assert t.samples.tobytes() == np.sin(ticks * 1e-3).tobytes()
        q6 = mdf.get("joint6.q_rad").samples
        assert q6.tobytes() == np.sin(ticks * 1e-3 + 19).tobytes()
        assert np.array_equal(mdf.get("drive3.status").samples, ticks % 65536)
