"""``robot-hil identify REC.mf4 [--input NAME] [--output NAME] [--out DIR]``: FRFs and modes.

For each excitation in the recording (the ``excite start``/``excite end`` events of
:mod:`hil.excite_step`; a recording without them, e.g. an imported logger file, is one window
over all rows) the FRF of the input (default: the excited joint's setpoint
``jointN.q_set_rad``) to the outputs (default: the three tool accelerometer axes, the
reported FRF along their principal axis; ``--output NAME``: that one signal, e.g.
``joint2.follow_err_rad``, ``joint2.q_rad``, ``joint2.da_code``) is computed over the
excitation and the settling after it (:mod:`hil.analysis.frf`):

* the Welch H1/H2 and coherence (Hann, 50 % overlap, at least 4 averages) — the reported FRF,
  the coherence band;
* for the modal fit of a transient excitation (chirp, step, table: it starts and ends at rest
  and the window holds the ring-down) the same H1 estimator with one rectangular segment over
  the whole window, which has no leakage (a lightly damped mode's damping otherwise reads high).

Modes (natural frequency, damping, the residue per output) are fitted per window by
:func:`hil.analysis.modal.fit_modes` over the excitation's band; a mode seen in several
windows is reported once, from the window (joint) that sees it most strongly (largest
residue).

The fit assumes a linear plant. Where the recording has the plant's torque use
(``plant.driveN.torque_ratio``, the FMU backend's monitor signals), each window reports the time
every drive spent at its torque limit (``saturated_s``) and a warning names it: a resonance
amplifies the spring torque the motor must hold, so an amplitude the excitation's pre-check
accepts can still saturate there, and the FRF and damping around that mode are then wrong.

Writes ``DIR/identify.json`` (``{"modes": [{"f_hz", "zeta", "joint", "axis", ...}],
"frf": {...}}``), ``DIR/frf_jointN.png`` (Bode magnitude/phase with coherence) and
``DIR/identify.md``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controller.errors import UserError
from hil.analysis.frf import Frf, frf, principal_axis
from hil.analysis.modal import Mode, fit_modes
from hil.excite_step import START, excite_windows

AXES = ("x", "y", "z")
ACCEL = tuple(f"tool.accel_{a}_m_s2" for a in AXES)
#: settling (s) taken after an excitation's end into its window (at most up to the next one)
SETTLE_S = 5.0
#: |motor torque / torque limit| at or above which a drive counts as saturated
AT_LIMIT = 0.999


class IdentifyError(UserError):
    """A recording identify cannot use (no such signal, no excitation, band); names it."""


@dataclass
class Window:
    """One excitation window: joint (0: unknown), rows ``[first, last)``, band (Hz), signal."""

    joint: int
    first: int
    last: int
    f_lo: float
    f_hi: float
    signal: str = "chirp"
    frf: Frf | None = None
    fit_frf: Frf | None = None
    direction: list[float] = field(default_factory=list)
    modes: list[Mode] = field(default_factory=list)
    input_name: str = ""
    saturated_s: dict[str, float] = field(default_factory=dict)


def column(rec: Any, name: str, what: str = "signal", error: type[UserError] = IdentifyError) -> np.ndarray:
    """The recording's signal ``name`` as float64; a missing one raises ``error``, prefixed
    ``what`` (the command-line option that named it)."""
    try:
        return np.asarray(rec.column(name), dtype=float)
    except ValueError as exc:  # hil.signals.SignalError: names the file and the signal
        raise error(f"{what}: {exc}") from None


def windows_of(rec: Any, fs: float) -> list[Window]:
    """The excitation windows of a recording (see the module doc)."""
    labels = {e.row: e.label for e in rec.events if e.label.startswith(START + ":")}
    wins = excite_windows(rec.events)
    out = []
    starts = sorted(a for _, a, _ in wins)
    for j, a, b in wins:
        nxt = min([s for s in starts if s > a] + [rec.ticks])
        last = min(nxt, b + int(SETTLE_S * fs), rec.ticks)
        m = re.search(r"(\w+) ([\d.]+)-([\d.]+) Hz", labels.get(a, ""))
        sig = (labels.get(a, "").split()[4] if len(labels.get(a, "").split()) > 4 else "table")
        f_lo, f_hi = (float(m.group(2)), float(m.group(3))) if m else (1.0, 0.4 * fs)
        out.append(Window(j, a, last, max(f_lo, 2.0), min(0.95 * f_hi, 0.45 * fs), sig))
    if not out:
        out.append(Window(0, 0, rec.ticks, 2.0, 0.4 * fs, "external"))
    return out


def identify(rec: Any, *, input_name: str | None = None, output_name: str | None = None,
             f_lo: float | None = None, f_hi: float | None = None, n_modes: int | None = None) -> dict[str, Any]:
    """Identify a loaded recording (:class:`hil.recorder.Recording` or an imported one);
    returns the ``identify.json`` content and keeps the windows in ``["_windows"]``."""
    fs = 1.0 / (rec.period_s or float(np.median(np.diff(rec.time_s))))
    wins = windows_of(rec, fs)
    for w in wins:
        name = input_name or (f"joint{w.joint}.q_set_rad" if w.joint else None)
        if name is None:
            raise IdentifyError(f"{rec.path}: --input: the recording has no excite events; name the input signal")
        w.input_name = name
        x = column(rec, name, "--input")[w.first:w.last]
        if output_name:
            y = column(rec, output_name, "--output")[w.first:w.last][None, :]
            outs: tuple[str, ...] = (output_name,)
        else:
            y = np.array([column(rec, n)[w.first:w.last] for n in ACCEL])
            outs = ACCEL
        if f_lo is not None:
            w.f_lo = f_lo
        if f_hi is not None:
            w.f_hi = f_hi
        if not 0 < w.f_lo < w.f_hi < 0.5 * fs:
            raise IdentifyError(f"--band: [{w.f_lo:g}, {w.f_hi:g}] Hz must lie in (0, {0.5 * fs:g}) Hz (Nyquist)")
        w.frf = frf(x, y, fs, input_name=name, output_names=outs)
        if not output_name:
            w.direction = principal_axis(y).tolist()
        transient = w.signal in ("chirp", "step", "table")
        w.fit_frf = frf(x, y, fs, nperseg=x.size, window="boxcar", input_name=name, output_names=outs) \
            if transient else w.frf
        w.modes = fit_modes(w.fit_frf.f_hz, w.fit_frf.h1, w.f_lo, w.f_hi, n_modes=n_modes,
                            coherence=None if transient else w.fit_frf.coherence)
        w.saturated_s = torque_saturation(rec, w, fs)
    modes = merge_modes(wins)
    out = {"recording": str(rec.path), "fs_hz": fs,
           "modes": modes,
           "windows": [{"joint": w.joint, "first_row": w.first, "last_row": w.last, "band_hz": [w.f_lo, w.f_hi],
                        "input": w.input_name, "outputs": list(w.frf.output_names), "direction": w.direction,
                        "saturated_s": w.saturated_s,
                        "modes": [{"f_hz": m.f_hz, "zeta": m.zeta, "residue_abs": list(m.residue_abs)}
                                  for m in w.modes]} for w in wins],
           "frf": {f"joint{w.joint}": _principal_frf(w) for w in wins}}
    out["_windows"] = wins
    return out


def torque_saturation(rec: Any, w: Window, fs: float) -> dict[str, float]:
    """Seconds each drive spent at its torque limit in the window (``{"drive2": 0.024}``; only
    drives that reached it; empty where the recording has no ``plant.driveN.torque_ratio``)."""
    names = [f"plant.drive{i}.torque_ratio" for i in range(1, 7)]
    if not set(names) <= set(rec.signals):  # not recorded (another backend, an imported logger file)
        return {}
    out = {}
    for i, name in enumerate(names, 1):
        n = int(np.count_nonzero(np.abs(column(rec, name)[w.first:w.last]) >= AT_LIMIT))
        if n:
            out[f"drive{i}"] = n / fs
    return out


def saturation_warnings(result: dict[str, Any]) -> list[str]:
    """One line per window whose drives reached their torque limit."""
    lines = []
    for w in result["windows"]:
        if w["saturated_s"]:
            at = ", ".join(f"{d} {1e3 * t:.0f} ms" for d, t in w["saturated_s"].items())
            lines.append(f"joint {w['joint']} window: at the torque limit: {at}; the response is not "
                         "linear there and the modes near it are biased (lower amplitude_deg)")
    return lines


def _principal_frf(w: Window) -> dict[str, Any]:
    """The window's Welch FRF along the principal axis (or its single output), band only."""
    f = w.frf
    if w.direction:
        d = np.asarray(w.direction)
        h1 = (d[:, None] * f.h1).sum(axis=0)
        coh = np.max(f.coherence, axis=0)
    else:
        h1, coh = f.h1[0], f.coherence[0]
    m = f.band(w.f_lo, w.f_hi)
    return {"input": f.input_name, "output": "principal axis of " + ", ".join(f.output_names) if w.direction
            else f.output_names[0], "direction": w.direction, "nperseg": f.nperseg, "n_averages": f.n_averages,
            "f_hz": f.f_hz[m].tolist(), "h1_abs": np.abs(h1[m]).tolist(),
            "h1_phase_deg": np.degrees(np.angle(h1[m])).tolist(), "coherence": coh[m].tolist()}


def merge_modes(wins: Sequence[Window], tol: float = 0.03) -> list[dict[str, Any]]:
    """One entry per physical mode: estimates within ``tol`` (relative) in frequency are one
    mode, reported from the window with the largest residue (the joint that sees it best)."""
    cands = [(m, w) for w in wins for m in w.modes]
    cands.sort(key=lambda c: -max(c[0].residue_abs))
    chosen: list[tuple[Mode, Window]] = []
    for m, w in cands:
        if all(abs(m.f_hz - c.f_hz) > tol * m.f_hz for c, _ in chosen):
            chosen.append((m, w))
    chosen.sort(key=lambda c: c[0].f_hz)
    out = []
    for m, w in chosen:
        names = list(w.fit_frf.output_names)
        k = int(np.argmax(m.residue_abs))
        out.append({"f_hz": m.f_hz, "zeta": m.zeta, "joint": w.joint, "axis": names[k],
                    "residue_abs": dict(zip(names, m.residue_abs))})
    return out


def plot_frf(w: Window, path: Path, modes: Sequence[dict[str, Any]] = ()) -> Path:
    """Bode magnitude and phase of the window's principal-axis FRF, with its coherence."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = _principal_frf(w)
    f = np.asarray(d["f_hz"])
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    ax[0].semilogy(f, d["h1_abs"], label="H1 (Welch)")
    ax[0].set_ylabel("|H|")
    ax[1].plot(f, d["h1_phase_deg"])
    ax[1].set_ylabel("phase [deg]")
    ax[2].plot(f, d["coherence"])
    ax[2].set_ylim(0, 1.05)
    ax[2].set_ylabel("coherence")
    ax[2].set_xlabel("frequency [Hz]")
    for m in modes:
        for a in ax:
            a.axvline(m["f_hz"], color="r", lw=0.6, ls="--")
    ax[0].set_title(f"{d['input']} -> {d['output']}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_outputs(result: dict[str, Any], out_dir: Path) -> list[Path]:
    """identify.json, one Bode PNG per window and identify.md into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    wins = result["_windows"]
    data = {k: v for k, v in result.items() if not k.startswith("_")}
    files = [out_dir / "identify.json"]
    files[0].write_text(json.dumps(data, indent=1), encoding="utf-8")
    lines = [f"# Identification of {Path(result['recording']).name}", "",
             "| mode | f [Hz] | zeta | seen best by | strongest axis |", "|---|---|---|---|---|"]
    for i, m in enumerate(result["modes"], 1):
        lines.append(f"| {i} | {m['f_hz']:.3f} | {m['zeta']:.4f} | joint {m['joint']} | {m['axis']} |")
    warn = saturation_warnings(result)
    if warn:
        lines += ["", "**Warning.** " + " ".join(w[0].upper() + w[1:] + "." for w in warn)]
    lines += ["", "Modes: least-squares modal fit (LSCF poles, LSFD residues, nonlinear refinement) of the "
              "FRFs of each excitation window; see docs/EXPERIMENT.md.", ""]
    for w in wins:
        png = plot_frf(w, out_dir / f"frf_joint{w.joint}.png", [m for m in result["modes"] if m["joint"] == w.joint])
        files.append(png)
        lines += [f"## joint {w.joint}: {w.input_name}, {w.f_lo:g}-{w.f_hi:g} Hz", "", f"![FRF]({png.name})", ""]
    md = out_dir / "identify.md"
    md.write_text("\n".join(lines) + "\n", encoding="utf-8")
    files.append(md)
    return files


def load_any(path: str | Path, mapping: str | None = None):
    """A bench recording (MF4) or, with a ``mapping`` file, an external logger's CSV/MF4."""
    from hil.recorder import load_recording

    p = Path(path)
    if not p.is_file():
        raise IdentifyError(f"{p}: no such recording")
    if mapping is not None:
        from hil.measurement_import import import_measurement

        return import_measurement(p, mapping)
    try:
        return load_recording(p)
    except UserError:
        raise
    except Exception as exc:  # asammdf's own errors for a file that is not MDF
        raise IdentifyError(f"{p}: not an MF4 recording ({type(exc).__name__}: {exc})".splitlines()[0]) from None


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="robot-hil identify", description="FRFs and modes of a recording's excitations")
    ap.add_argument("recording")
    ap.add_argument("--input", help="input signal (default: the excited joint's jointN.q_set_rad)")
    ap.add_argument("--output", help="output signal (default: the tool accelerometer axes)")
    ap.add_argument("--band", nargs=2, type=float, metavar=("F_LO", "F_HI"), help="fit band in Hz")
    ap.add_argument("--modes", type=int, help="number of modes to fit per window (default: the stable ones)")
    ap.add_argument("--mapping", help="column mapping TOML of an external logger file (hil.measurement_import)")
    ap.add_argument("--out", default="hil-out/identify", help="output folder (default hil-out/identify)")
    a = ap.parse_args(argv)
    rec = load_any(a.recording, a.mapping)
    lo, hi = (a.band if a.band else (None, None))
    res = identify(rec, input_name=a.input, output_name=a.output, f_lo=lo, f_hi=hi, n_modes=a.modes)
    files = write_outputs(res, Path(a.out))
    for i, m in enumerate(res["modes"], 1):
        print(f"mode {i}: {m['f_hz']:8.3f} Hz  zeta {m['zeta']:.4f}  (joint {m['joint']}, {m['axis']})")
    for line in saturation_warnings(res):
        print(f"warning: {line}", file=sys.stderr)
    print(f"wrote {', '.join(str(f) for f in files)}", file=sys.stderr)
    return 0


__all__ = ["identify", "write_outputs", "merge_modes", "windows_of", "torque_saturation", "saturation_warnings",
           "IdentifyError", "main"]
