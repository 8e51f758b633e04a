"""Outputs of ``robot-hil study``: the console summary, ``study.md`` with its PNG plots, the
per-run signal CSVs. Reads only the ``study.json`` dictionary (and the runs' signals)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from hil.analysis.report import REPORT_KEYS
from hil.analysis.study_model import shaper_gain, sinc_law_pct
from hil.analysis.vibration import amplitude_spectrum

__all__ = ["format_summary", "write_signal", "write_study_report"]

def write_signal(path: Path, signal: Sequence[float], fs_hz: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    x = np.asarray(signal, dtype=float)
    np.savetxt(path, np.column_stack([np.arange(x.size) / fs_hz, x]), fmt="%.7g", delimiter=",",
               header="t_from_move_start [s],vibration [m/s^2]", comments="")


def format_summary(study: Mapping[str, Any]) -> str:
    """The console summary: sweep, time-matched control, spread over lengths, shapers."""
    md = study["mode"]
    lines = [f"mode f = {md['f_hz']:.3f} Hz (f_n {md['f_n_hz']:.3f} Hz), ζ = {md['zeta']:.4f}", "",
             "jerk-time sweep (nominal length; reductions in %, S vs T at equal limits; time-matched: S vs "
             "T slowed to S's duration; spread = min..max over lengths)",
             f"{'f·Tj':>5} {'Tj ms':>6} {'band':>6} {'law':>6} {'dev':>6} {'model':>6} {'p-p':>6} {'p-p law/2':>9} "
             f"{'TM band':>7} {'TM p-p':>6}  {'band spread':>13}  {'p-p spread':>13}  {'TM p-p spread':>13}"]

    def f1(v: float | None) -> str:
        return "   n/a" if v is None else f"{v:6.1f}"

    def sp(s: Mapping[str, Any]) -> str:
        return "      n/a    " if s["min"] is None else f"{s['min']:5.1f}..{s['max']:5.1f} "

    for p in study["sweep"]:
        tm = _nominal_entry(study, p)["time_matched_pct"] or {}
        lines.append(f"{p['ftj']:5.2f} {p['tj_s'] * 1e3:6.1f} {f1(p['band_pct'])} {p['law_band_pct']:6.1f} "
                     f"{f1(p['deviation_pts'])} {p['model_band_pct']:6.1f} {f1(p['pp_pct'])} {p['law_pp_pct']:9.1f} "
                     f"{f1(tm.get('band_10_30_max')):>7} {f1(tm.get('peak_to_peak'))}  "
                     f"{sp(p['spread']['equal_limits_pct']['band_10_30_max'])}  "
                     f"{sp(p['spread']['equal_limits_pct']['peak_to_peak'])}  "
                     f"{sp(p['spread']['time_matched_pct']['peak_to_peak'])}")
    lines += ["", "input shaping on the paper-like S-curve (band / p-p reduction, %)",
              f"{'row':8} {'f·Tj':>5} {'dur ms':>7} {'band vs T':>9} {'pred.':>6} {'band vs S':>9} "
              f"{'p-p vs T':>8}  {'band vs T spread':>16}"]
    for s in study["shapers"]:
        n = s["nominal"]
        vt = n["vs_t_pct"] or {}
        vs = n["vs_s_pct"] or {}
        dur = f"{n['duration_s'] * 1e3:7.1f}" if n["duration_s"] else "    n/a"
        lines.append(f"{s['kind']:8} {s['ftj']:5.2f} {dur} {f1(vt.get('band_10_30_max')):>9} "
                     f"{n['predicted_band_vs_t_pct']:6.1f} {f1(vs.get('band_10_30_max')):>9} "
                     f"{f1(vt.get('peak_to_peak')):>8}  {sp(s['spread']['vs_t_pct']['band_10_30_max']):>16}")
    lines += ["", "shaper frequency error (shaper tuned to f_n·(1+e)): band reduction vs T, % (predicted)"]
    for rb in study["robustness"]:
        cells = [f"{r['err_pct']:+.0f}%: {f1((r['vs_t_pct'] or {}).get('band_10_30_max')).strip()}"
                 f" ({r['predicted_band_vs_t_pct']:.1f})" for r in rb["rows"]]
        lines.append(f"{rb['kind']:8} " + "  ".join(cells))
    c = study["checks"]
    lines += ["", f"checks: sinc law max deviation {_fmt(c['sinc_law_max_deviation_pts'])} pts at f·Tj "
              f"{c['sinc_law_worst_ftj']:.2f} (within 5: {c['sinc_law_within_5_pts']}); paper-like f·Tj "
              f"{c['paper_like_ftj']:.2f}: band {_fmt(c['paper_like_band_pct'])} %, p-p "
              f"{_fmt(c['paper_like_pp_pct'])} % (in the paper's range: {c['paper_like_in_paper_range']}); "
              f"S+ZVD band vs T {_fmt(c['zvd_band_vs_t_pct'])} % (>= 90: {c['zvd_at_least_90']})"]
    return "\n".join(lines)


def _nominal_entry(study: Mapping[str, Any], point: Mapping[str, Any]) -> Mapping[str, Any]:
    """The sweep point's entry for the nominal move length."""
    key = min(point["by_length"], key=lambda k: abs(float(k) - _nominal_length(study)))
    return point["by_length"][key]


def _nominal_length(study: Mapping[str, Any]) -> float:
    s = study["config"]["study"]
    if s["nominal_length_m"] is not None:
        return float(s["nominal_length_m"])
    return float(np.linalg.norm(np.subtract(s["move"]["goal_xyz_m"], s["move"]["start_xyz_m"])))


# ---------------------------------------------------------------------------- report
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def _per_length(study: Mapping[str, Any], which: str, key: str) -> dict[str, list[tuple[float, float]]]:
    """length key → [(f·Tj, reduction %)] of ``which`` (equal_limits_pct / time_matched_pct)."""
    out: dict[str, list[tuple[float, float]]] = {}
    for p in study["sweep"]:
        for L, e in p["by_length"].items():
            if e[which] is not None and e[which][key] is not None:
                out.setdefault(L, []).append((p["ftj"], e[which][key]))
    return out


def _plot_sinc(study: Mapping[str, Any], out: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.6))
    x = np.linspace(0.0, max(1.6, max(p["ftj"] for p in study["sweep"]) + 0.1), 400)
    ax.plot(x, sinc_law_pct(x), "k-", lw=1.4, label="law 100·(1 − |sinc(f·Tj)|)")
    ax.plot(x, sinc_law_pct(x) / 2, "k:", lw=1.0, label="half the law (expected p-p)")
    nominal = f"{_nominal_length(study):.3f}"
    for L, pts in sorted(_per_length(study, "equal_limits_pct", "band_10_30_max").items()):
        a = np.array(pts)
        ax.plot(a[:, 0], a[:, 1], "o-" if L == nominal else "o", ms=6 if L == nominal else 4,
                alpha=1 if L == nominal else 0.6, label=f"band, {float(L):.2f} m")
    for L, pts in sorted(_per_length(study, "equal_limits_pct", "peak_to_peak").items()):
        a = np.array(pts)
        ax.plot(a[:, 0], a[:, 1], "s--" if L == nominal else "s", mfc="none", ms=5, alpha=0.8,
                label=f"p-p, {float(L):.2f} m")
    xs = [p["ftj"] for p in study["sweep"]]
    ax.plot(xs, [p["model_band_pct"] for p in study["sweep"]], "x:", color="0.5",
            label="ideal linear mode, same analysis")
    ax.axvspan(0.45, 0.55, color="0.9", zorder=0, label="paper-like f·Tj")
    ax.set_xlabel(f"f·Tj  (f = {study['mode']['f_hz']:.2f} Hz measured)")
    ax.set_ylabel("reduction S vs T (%)")
    ax.set_title("10–30 Hz band reduction vs jerk time, equal limits")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, out / "band_vs_tj.png")


def _plot_time_matched(study: Mapping[str, Any], out: Path) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharex=True)
    for ax, key, name in zip(axes, ("band_10_30_max", "peak_to_peak"), ("10–30 Hz band", "peak-to-peak")):
        for which, lab, mk in (("equal_limits_pct", "S vs T, equal limits (paper)", "o-"),
                               ("time_matched_pct", "S vs T slowed to S's duration", "s-")):
            x = [p["ftj"] for p in study["sweep"]]
            sp = [p["spread"][which][key] for p in study["sweep"]]
            med = np.array([s["median"] if s["median"] is not None else np.nan for s in sp])
            lo = np.array([s["min"] if s["min"] is not None else np.nan for s in sp])
            hi = np.array([s["max"] if s["max"] is not None else np.nan for s in sp])
            ax.errorbar(x, med, yerr=[med - lo, hi - med], fmt=mk, capsize=3, label=lab)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_title(f"{name}: median, min–max over lengths")
        ax.set_xlabel("f·Tj")
        ax.set_ylabel("reduction (%)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return _save(fig, out / "time_matched.png")


def _plot_robustness(study: Mapping[str, Any], out: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.4))
    md = study["mode"]
    e = np.linspace(-25, 25, 201)
    for rb in study["robustness"]:
        kind = rb["kind"][2:]
        pts = [(r["err_pct"], r["vs_t_pct"]["band_10_30_max"]) for r in rb["rows"] if r["vs_t_pct"]]
        if pts:
            a = np.array(pts)
            ax.plot(a[:, 0], a[:, 1], "o", label=f"S + {kind} measured")
        paper = study["checks"]["paper_like_ftj"]
        pred = [100 * (1 - abs(np.sinc(paper)) * shaper_gain(kind, md["f_n_hz"] * (1 + x / 100), md["zeta"],
                                                                  md["f_hz"])) for x in e]
        ax.plot(e, pred, "-", lw=1, label=f"S + {kind} predicted (sinc × |shaper(f)|)")
    s_only = next(p for p in study["sweep"] if p["ftj"] == study["checks"]["paper_like_ftj"])["band_pct"]
    if s_only is not None:
        ax.axhline(s_only, color="0.4", ls="--", label="S alone")
    ax.set_xlabel("shaper frequency error (shaper tuned to f_n·(1 + e)), %")
    ax.set_ylabel("band reduction vs T (%)")
    ax.set_title("input-shaper robustness (paper-like S-curve, nominal length)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out / "shaper_robustness.png")


def _plot_ring(ref: Mapping[str, Any], md: Mapping[str, Any], out: Path) -> Path:
    plt = _plt()
    fs = ref["fs_hz"]
    x = np.asarray(ref["signal"])
    i0 = int(round(md["ring_start_s"] * fs))
    ring = x[i0:] - x[i0:].mean()
    t = md["ring_start_s"] + np.arange(ring.size) / fs
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
    a1.plot(t, ring, lw=0.6)
    env = np.abs(ring[: max(1, int(0.1 * fs))]).max() * np.exp(-md["sigma_1_s"] * (t - t[0]))
    a1.plot(t, env, "r--", lw=1, label=f"exp(−σt), ζ = {md['zeta']:.4f}")
    a1.plot(t, -env, "r--", lw=1)
    a1.set_xlabel("time from the T-curve's start (s)")
    a1.set_ylabel("m/s²")
    a1.set_title("residual ring after the T-curve move")
    a1.legend(fontsize=8)
    f, a = amplitude_spectrum(ring, fs)
    m = f <= 60
    a2.semilogy(f[m], a[m], lw=0.8)
    a2.axvline(md["f_hz"], color="r", ls=":", label=f"f = {md['f_hz']:.2f} Hz")
    a2.set_xlabel("Hz")
    a2.set_title("spectrum of the ring")
    a2.legend(fontsize=8)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    return _save(fig, out / "ring.png")


def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "n/a" if v is None else format(v, spec)


def _md_table(head: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]


def _sweep_md(study: Mapping[str, Any]) -> list[str]:
    short = {"abs_mean": "abs mean", "peak_to_peak": "p-p", "rms": "RMS", "sqrt_amplitude": "sqrt amp",
             "kurtosis": "kurtosis", "skewness": "|skewness|", "band_10_30_max": "band"}
    head = (["f·Tj", "Tj (ms)", "law (band)", "dev (pts)", "linear model band / p-p"]
            + [short[k] for k in REPORT_KEYS] + ["S band peak (Hz)"])
    rows = []
    for p in study["sweep"]:
        e = _nominal_entry(study, p)
        red = e["equal_limits_pct"] or {}
        s_run = study["runs"][e["labels"]["S"]]
        peak = s_run.get("metrics", {}).get("band_10_30_freq_hz")
        rows.append([f"{p['ftj']:.2f}", f"{p['tj_s'] * 1e3:.1f}", f"{p['law_band_pct']:.1f}",
                     _fmt(p["deviation_pts"], "+.1f"), f"{p['model_band_pct']:.1f} / {p['model_pp_pct']:.1f}"]
                    + [_fmt(red.get(k)) for k in REPORT_KEYS]
                    + [_fmt(peak, ".2f")])
    return _md_table(head, rows)


def _time_matched_md(study: Mapping[str, Any]) -> list[str]:
    head = ["f·Tj", "S duration (ms)", "slowed-T a_max (m/s²)", "slowed-T duration (ms)", "ticks S / T'",
            "band: S vs T", "band: S vs T'", "p-p: S vs T", "p-p: S vs T'", "p-p: T' vs T"]
    rows = []
    for p in study["sweep"]:
        e = _nominal_entry(study, p)
        eq, tm, sl = (e[k] or {} for k in ("equal_limits_pct", "time_matched_pct", "slowing_t_pct"))
        d, t = e["duration_s"], e["move_ticks"]
        rows.append([f"{p['ftj']:.2f}", _fmt(d["S"] and d["S"] * 1e3), f"{e['tm_a_max']:.3f}",
                     _fmt(d["Tm"] and d["Tm"] * 1e3), f"{t['S']} / {t['Tm']}",
                     _fmt(eq.get("band_10_30_max")), _fmt(tm.get("band_10_30_max")),
                     _fmt(eq.get("peak_to_peak")), _fmt(tm.get("peak_to_peak")), _fmt(sl.get("peak_to_peak"))])
    return _md_table(head, rows)


def _spread_md(study: Mapping[str, Any], which: str) -> list[str]:
    head = ["f·Tj"] + [k for k in REPORT_KEYS]

    def cell(s: Mapping[str, Any]) -> str:
        return "n/a" if s["median"] is None else f"{s['median']:.1f} [{s['min']:.1f}, {s['max']:.1f}]"

    rows = [[f"{p['ftj']:.2f}"] + [cell(p["spread"][which][k]) for k in REPORT_KEYS] for p in study["sweep"]]
    return _md_table(head, rows)


def _shaper_md(study: Mapping[str, Any]) -> list[str]:
    head = ["row", "f·Tj", "duration (ms)", "band vs T", "predicted", "linear model", "band vs S", "p-p vs T",
            "RMS vs T", "band vs T over lengths: median [min, max]"]
    rows = []
    for s in study["shapers"]:
        n = s["nominal"]
        vt, vs = n["vs_t_pct"] or {}, n["vs_s_pct"] or {}
        sp = s["spread"]["vs_t_pct"]["band_10_30_max"]
        rows.append([s["kind"], f"{s['ftj']:.2f}", _fmt(n["duration_s"] and n["duration_s"] * 1e3),
                     _fmt(vt.get("band_10_30_max")), f"{n['predicted_band_vs_t_pct']:.1f}",
                     _fmt(n["model_band_vs_t_pct"]), _fmt(vs.get("band_10_30_max")), _fmt(vt.get("peak_to_peak")), _fmt(vt.get("rms")),
                     "n/a" if sp["median"] is None else f"{sp['median']:.1f} [{sp['min']:.1f}, {sp['max']:.1f}]"])
    out = _md_table(head, rows) + ["", "Shaper frequency error (shaper tuned to f_n·(1 + e); band reduction vs T, "
                                       "measured / predicted, %):", ""]
    errs = [r["err_pct"] for r in study["robustness"][0]["rows"]] if study["robustness"] else []
    rows = [[rb["kind"]] + [f"{_fmt((r['vs_t_pct'] or {}).get('band_10_30_max'))} / {r['predicted_band_vs_t_pct']:.1f}"
                            for r in rb["rows"]] for rb in study["robustness"]]
    return out + _md_table(["row"] + [f"{e:+g} %" for e in errs], rows)


def _notes(study: Mapping[str, Any]) -> list[str]:
    """Data-driven remarks: where and why the plant departs from the law."""
    c, md = study["checks"], study["mode"]
    pts = [p for p in study["sweep"] if p["deviation_pts"] is not None]
    notes = []
    if pts:
        dev = [p["deviation_pts"] for p in pts]
        mdev = [p["model_band_pct"] - p["law_band_pct"] for p in pts]
        pdev = [p["band_pct"] - p["model_band_pct"] for p in pts]
        notes.append(
            f"- Band reduction − law: {min(dev):+.1f} … {max(dev):+.1f} points over the sweep (largest "
            f"|deviation| {c['sinc_law_max_deviation_pts']:.1f} at f·Tj {c['sinc_law_worst_ftj']:.2f}). The analysis "
            f"chain alone (an ideal linear mode at the measured f_n, ζ, driven by the commanded acceleration, "
            f"same window, Hann spectrum, band maximum) gives {min(mdev):+.1f} … {max(mdev):+.1f} points: the "
            f"S response is ≈ Tj/2 later inside the same Hann window, and where the mode is cancelled the band "
            f"maximum moves off the mode. The plant differs from that ideal mode by {min(pdev):+.1f} … "
            f"{max(pdev):+.1f} points (its other dynamics: 6 coupled flexible joints, drive speed loops, "
            f"friction, DA/encoder quantisation).")
    for p in pts:
        if abs(p["deviation_pts"]) > 5.0:
            notes.append(f"- Outside ±5 points at f·Tj {p['ftj']:.2f}: band −{p['band_pct']:.1f} % vs law "
                         f"−{p['law_band_pct']:.1f} % ({p['deviation_pts']:+.1f}); linear model "
                         f"−{p['model_band_pct']:.1f} %.")
    off = []
    for p in pts:
        peak = study["runs"][_nominal_entry(study, p)["labels"]["S"]]["metrics"]["band_10_30_freq_hz"]
        if abs(peak - md["f_hz"]) > 1.0:
            off.append(f"f·Tj {p['ftj']:.2f} ({peak:.1f} Hz)")
    for sh in study["shapers"]:
        lb = sh["nominal"]["label"]
        peak = (study["runs"][lb].get("metrics") or {}).get("band_10_30_freq_hz")
        if peak is not None and abs(peak - md["f_hz"]) > 1.0:
            off.append(f"{sh['kind']} ({peak:.1f} Hz)")
    if off:
        notes.append(f"- The S run's largest 10–30 Hz line is no longer at the mode for {', '.join(off)}: the mode "
                     f"is (nearly) cancelled and the band maximum is the commanded motion's own spectrum at the "
                     f"band's lower edge. That floor, not the law's 100 %, bounds the band reduction there; the "
                     f"linear model shows the same floor.")
    return notes


def write_study_report(study: Mapping[str, Any], res: Mapping[str, Any], ref: Mapping[str, Any],
                       out: Path) -> list[Path]:
    """``study.md`` and its PNG plots (band vs Tj with the sinc law; time-matched vs equal
    limits; shaper robustness; the mode's ring; time and spectrum of representative runs)."""
    from hil.analysis.report import plot as plot_signals

    md, c, cfg = study["mode"], study["checks"], study["config"]
    pngs = [_plot_ring(ref, md, out), _plot_sinc(study, out), _plot_time_matched(study, out),
            _plot_robustness(study, out)]
    paper = c["paper_like_ftj"]
    nominal = _nominal_length(study)
    rep = {}
    for p in study["sweep"]:
        if p["ftj"] == paper:
            e = _nominal_entry(study, p)
            rep = {"T-curve": e["labels"]["T"], f"S-curve f·Tj {paper:.2f}": e["labels"]["S"]}
    zvd = next((s for s in study["shapers"] if s["kind"] == "S+ZVD"), None)
    if zvd:
        rep["S + ZVD"] = zvd["nominal"]["label"]
    sigs = {k: np.asarray(res[v]["signal"]) for k, v in rep.items() if res.get(v) is not None}
    if sigs:
        pngs += plot_signals(sigs, ref["fs_hz"], out)
    mv = cfg["study"]["move"]
    t = study["timing"]
    lines = [
        "# T- vs S-curve end vibration: the jerk-time study (robot-hil study)", "",
        f"Bench: robot {cfg['bench']['robot']}, backend `{cfg['bench']['backend']}`, period "
        f"{cfg['bench']['period_s'] * 1e3:g} ms, virtual time ({cfg['bench']['source']}).",
        f"Move: line along {np.round(np.subtract(mv['goal_xyz_m'], mv['start_xyz_m']), 3).tolist()} m centred on "
        f"{np.round(np.add(mv['goal_xyz_m'], mv['start_xyz_m']) / 2, 3).tolist()} m, tool rpy {mv['rpy_deg']} deg; "
        f"lengths {', '.join(f'{float(L):.2f}' for L in study['sweep'][0]['by_length'])} m (nominal {nominal:.2f} m); "
        f"v_max {mv['v_max']} m/s, a_max {mv['a_max']} m/s², j_max = a_max/Tj.",
        f"Signal: {study['signal']}. Each run is a fresh bench: enable, home, joint move to the start, "
        f"{cfg['study']['pre_settle_s']} s at rest (so the approach's ring has died out), the line move.",
        "Reductions are 100·(ref − run)/ref (skewness on magnitudes); positive = the run vibrates less.", "",
        "## Acceptance checks", "",
        f"- sinc law: largest deviation of the band reduction from 100·(1 − |sinc(f·Tj)|) at the nominal "
        f"length: **{_fmt(c['sinc_law_max_deviation_pts'])} points** (at f·Tj {c['sinc_law_worst_ftj']:.2f}); "
        f"within 5 points everywhere: **{c['sinc_law_within_5_pts']}**.",
        f"- paper-like f·Tj {paper:.2f}: band −{_fmt(c['paper_like_band_pct'])} %, peak-to-peak "
        f"−{_fmt(c['paper_like_pp_pct'])} % (paper: −30 % / −20.5 %; accepted range −25…−50 % / −15…−35 %): "
        f"**{c['paper_like_in_paper_range']}**.",
        f"- S + ZVD band vs T: −{_fmt(c['zvd_band_vs_t_pct'])} % (≥ 90 %: **{c['zvd_at_least_90']}**).", "",
        "Where the plant departs from the law:", "", *_notes(study), "",
        "## The mode, measured first", "",
        f"From the residual ring of the nominal T-curve run ({md['ring_s']:.2f} s from "
        f"{md['ring_start_s']:.3f} s after its start): **f = {md['f_hz']:.3f} Hz** (spectral peak, damped; "
        f"undamped f_n = {md['f_n_hz']:.3f} Hz), **ζ = {md['zeta']:.4f}** ({md['zeta_source']}, R² "
        f"{md['fit_r2']:.3f}, σ = {md['sigma_1_s']:.3f} 1/s). The sinc law uses f; the shapers are tuned to "
        f"f_n and ζ.", "", "![ring](ring.png)", "",
        "## Jerk-time sweep (equal distance, v_max, a_max: the paper's comparison)", "",
        f"Nominal length {nominal:.2f} m; every Table 2 statistic's reduction S vs T (%), the law's band "
        f"value and the deviation from it; p-p expected ≈ half the law.", "",
        *_sweep_md(study), "", "![band vs Tj](band_vs_tj.png)", "",
        "## Time-matched control", "",
        "T' = a T-curve with the same v_max and an a_max lowered (bisection on TCurve.duration) so that it takes "
        "exactly as long as the S-curve. 'S vs T'' is what the S-curve gains over simply moving slower.", "",
        *_time_matched_md(study), "", "![time matched](time_matched.png)", "",
        "## Spread over move lengths (phase luck)", "",
        "Equal limits, S vs T: median [min, max] over the lengths, %:", "", *_spread_md(study, "equal_limits_pct"), "",
        "Time-matched, S vs T': median [min, max] over the lengths, %:", "",
        *_spread_md(study, "time_matched_pct"), "",
        "## Input shaping on top of the paper-like S-curve", "",
        f"Shapers tuned to the measured f_n = {md['f_n_hz']:.3f} Hz and ζ = {md['zeta']:.4f}; 'predicted' = "
        f"100·(1 − |sinc(f·Tj)|·|Σ A_i e^(−j2πf t_i)|).", "", *_shaper_md(study), "",
        "![shaper robustness](shaper_robustness.png)", "",
        "## Representative runs (nominal length)", "",
        *[f"![{p.stem}]({p.name})" for p in pngs[4:]], "",
        "## Runs", "",
        f"{t['runs']} runs ({t['simulated_s']:.0f} s simulated) in {t['wall_s']:.1f} s wall "
        f"({t['runs_per_s']:.2f} runs/s). Each run's analysed signal: `runs/*.csv`; full bench recordings of the "
        f"representative runs: `recordings/`.",
    ]
    if study["failures"]:
        lines += ["", "Failed runs:", ""] + [f"- {f['label']}: {f['error']}" for f in study["failures"]]
    path = out / "study.md"
    path.write_text("\n".join(lines) + "\n")
    return [path, *pngs]
