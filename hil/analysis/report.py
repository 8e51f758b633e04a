"""The T- vs S-curve comparison report: JSON, a Markdown page with the paper's Table 2 beside
ours, and time- and frequency-domain plots (PNG, like the paper's Figs. 9–10)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hil.plain_data import plain
from hil.analysis.vibration import TABLE2_KEYS, amplitude_spectrum

REPORT_KEYS = TABLE2_KEYS + ("band_10_30_max",)

#: The paper's Table 2 and 10–30 Hz band values (docs/EXPERIMENT.md)
PAPER = {
    "t_curve": {"abs_mean": 0.4702, "peak_to_peak": 13.2619, "rms": 0.7463, "sqrt_amplitude": 0.5682,
                "kurtosis": 4.3191, "skewness": 0.011, "band_10_30_max": 0.0095},
    "s_curve": {"abs_mean": 0.4192, "peak_to_peak": 10.5379, "rms": 0.6502, "sqrt_amplitude": 0.5028,
                "kurtosis": 4.0313, "skewness": 0.0038, "band_10_30_max": 0.0068},
}
LABELS = {"abs_mean": "absolute mean (m/s²)", "peak_to_peak": "peak-to-peak (m/s²)",
          "rms": "RMS (m/s²)", "sqrt_amplitude": "square-root amplitude (m/s²)",
          "kurtosis": "kurtosis", "skewness": "skewness",
          "band_10_30_max": "10–30 Hz band max (m/s²)"}


def reduction_pct(t: Mapping[str, float], s: Mapping[str, float]) -> dict[str, float | None]:
    """``100·(T − S)/T`` per key (skewness on magnitudes, as the paper does; None where T = 0)."""
    out: dict[str, float | None] = {}
    for k in REPORT_KEYS:
        tv, sv = float(t[k]), float(s[k])
        if k == "skewness":
            tv, sv = abs(tv), abs(sv)
        out[k] = None if tv == 0 else 100.0 * (tv - sv) / tv
    return out


def table_rows(report: Mapping[str, Any]) -> list[tuple[str, str, str, str, str, str, str]]:
    pr = reduction_pct(PAPER["t_curve"], PAPER["s_curve"])
    rows = []
    for k in REPORT_KEYS:
        red = report["reduction_pct"][k]
        rows.append((LABELS[k], f"{report['t_curve'][k]:.4g}", f"{report['s_curve'][k]:.4g}",
                     "n/a" if red is None else f"{red:+.1f} %",
                     f"{PAPER['t_curve'][k]:.4g}", f"{PAPER['s_curve'][k]:.4g}", f"{pr[k]:+.1f} %"))
    return rows


def format_table(report: Mapping[str, Any]) -> str:
    head = ("metric", "T-curve", "S-curve", "reduction", "paper T", "paper S", "paper red.")
    rows = [head] + table_rows(report)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
             for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _markdown_table(report: Mapping[str, Any]) -> str:
    head = "| metric | T-curve | S-curve | reduction | paper T | paper S | paper reduction |"
    sep = "|---|---:|---:|---:|---:|---:|---:|"
    return "\n".join([head, sep] + ["| " + " | ".join(r) + " |" for r in table_rows(report)])


def plot(signals: Mapping[str, np.ndarray], fs_hz: float, out_dir: Path, band=(10.0, 30.0)) -> list[Path]:
    """Time (Fig. 9-like) and spectrum (Fig. 10-like) plots of each run's vibration signal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, axes = plt.subplots(len(signals), 1, figsize=(9, 2.6 * len(signals)), sharex=True, sharey=True)
    axes = np.atleast_1d(axes)
    for ax, (name, x) in zip(axes, signals.items()):
        t = np.arange(len(x)) / fs_hz
        ax.plot(t, x, lw=0.7)
        ax.set_ylabel("m/s²")
        ax.set_title(f"{name}: end acceleration (detrended, projected)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time from move start (s)")
    fig.tight_layout()
    p = out_dir / "time_domain.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(9, 3.6))
    for name, x in signals.items():
        f, a = amplitude_spectrum(x, fs_hz)
        m = f <= 60.0
        ax.plot(f[m], a[m], lw=0.9, label=name)
    ax.axvspan(band[0], band[1], color="0.85", zorder=0, label=f"{band[0]:g}–{band[1]:g} Hz band")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("amplitude (m/s²)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    ax.set_title("single-sided amplitude spectrum of the end acceleration")
    fig.tight_layout()
    p = out_dir / "spectrum.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def write_report(report: Mapping[str, Any], out_dir: Path, signals: Mapping[str, np.ndarray] | None = None,
                 fs_hz: float | None = None, notes: str = "") -> list[Path]:
    """Write ``report.json``, ``report.md`` and (with ``signals``) the plots into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / "report.json"]
    paths[0].write_text(json.dumps(plain(report), indent=2) + "\n")
    pngs = plot(signals, fs_hz, out_dir) if signals else []
    paths += pngs
    cfg = report["config"]
    loop = report["loop"]
    run = report["run"]
    md = [
        "# T- vs S-curve end vibration (robot-hil demo)",
        "",
        f"Robot: {cfg['robot']}; backend: `{cfg['backend']}`; loop: {loop.get('mode')} time, "
        f"period {loop.get('period_s', 0) * 1e3:g} ms.",
        f"Move: {cfg['move']['description']}; limits: v_max {cfg['limits']['v_max']} m/s, "
        f"a_max {cfg['limits']['a_max']} m/s², j_max {cfg['limits']['j_max']} m/s³ "
        f"(jerk time Tj = a_max/j_max = {cfg['limits']['a_max'] / cfg['limits']['j_max'] * 1e3:.1f} ms).",
        "",
        "## End acceleration statistics beside the paper's Table 2",
        "",
        _markdown_table(report),
        "",
        "Reduction = 100·(T − S)/T (skewness on magnitudes). Signal: " + cfg["signal"],
        "",
    ]
    if notes:
        md += [notes, ""]
    for p in pngs:
        md += [f"![{p.stem}]({p.name})", ""]
    md += ["## Loop", "", "```", _loop_text(loop), "```", "",
           f"Simulated {run['simulated_s']:.3f} s in {run['wall_s']:.2f} s wall "
           f"(real-time factor {run['realtime_factor']:.1f}×).", ""]
    p = out_dir / "report.md"
    p.write_text("\n".join(md))
    paths.append(p)
    return paths


def _loop_text(loop: Mapping[str, Any]) -> str:
    keys = ("mode", "period_s", "ticks", "overruns", "skipped", "lateness_us", "work_us", "notes")
    return "\n".join(f"{k}: {loop.get(k)}" for k in keys if k in loop)
