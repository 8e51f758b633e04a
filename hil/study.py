"""``robot-hil study``: the T- vs S-curve result checked against the physics (docs/EXPERIMENT.md).

What it does, on the default robot and plant or on any bench file (always in virtual time):

1. **Measures the mode.** A T-curve run of the nominal move (the demo's); the dominant flexible
   mode ``f`` (Hz, damped) is the peak of the amplitude spectrum (Hann, zero-padded) of the
   residual ring after the move ends (+ ``ring_skip_s``); its damping ``ζ`` comes from the
   decay rate ``σ`` (1/s) of the ring's envelope (band-pass ±max(2 Hz, 0.15·f) around ``f``,
   analytic signal, least-squares line through ``ln|z|`` over 10–80 % of the ring):
   ``ζ = σ/sqrt(σ² + (2πf)²)``, undamped ``f_n = sqrt((2πf)² + σ²)/2π``. If the fit is not
   credible (ζ outside (0, 0.3) or R² < 0.8) the documented default ``zeta_default`` is used
   and the report says so.
2. **Sweeps the jerk time** ``Tj = a_max/j_max`` over ``f·Tj`` from ``ftj_min`` to ``ftj_max``
   (``points`` values, plus ``extra_ftj``: the paper-like 0.5 and the best case 1.0) at fixed
   distance, ``v_max`` and ``a_max``; every Table 2 statistic and the 10–30 Hz band amplitude
   of each S-curve against the T-curve, beside the law ``100·(1 − |sinc(f·Tj)|)``.
3. **Time-matched control.** For each S-curve, a T-curve with the same ``v_max`` and an
   ``a_max`` lowered (bisection on ``TCurve.duration``) so that both take the same time.
4. **Phase luck.** All of the above at each move length (default 0.25 / 0.30 / 0.35 m, on the
   demo's line, centred on its midpoint); spread (min / median / max) of every reduction.
5. **Input shaping.** ``S + ZV`` and ``S + ZVD`` on the paper-like S-curve, tuned to the
   measured ``f_n`` and ``ζ``; and a robustness sweep of the shaper frequency error
   (shaper tuned to ``f_n·(1 + e)``, ``e`` in ``shaper_errors_pct``) at the nominal length.

Signal (the demo's definitions, :func:`hil.demo.measure_window`): accelerometer minus gravity
at the measured pose, mean removed, projected on **one fixed direction for every run**: the
principal axis (tool frame) of the reference T-curve run's window. Every run of the study is
analysed over **the same window length** from its move's start (the longest move + settle).
Every run is a fresh bench (:func:`hil.demo.run_line_move`), run through :mod:`hil.sweep`
(local worker processes by default, or serial, or a Dask cluster).

Outputs in ``out_dir``: ``study.json``, ``study.md`` with the PNG plots, ``runs/*.csv`` (each
run's analysed signal) and, unless disabled, full bench recordings of the representative runs
(T, paper-like S, S + ZVD at the nominal length) in ``recordings/``.

The physics it is checked against lives in :mod:`hil.analysis.study_model`, the summary, report and
plots in :mod:`hil.analysis.study_report`; this module plans, runs and analyses.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from controller.errors import UserError
from hil.bench_config import BenchConfig, override
from hil.demo import DemoConfig, LineMove, private_bus, run_line_move
from hil.plain_data import plain
from hil.sweep import GridFileError, grid_points, load_grid, print_progress, run_many
from hil.analysis.report import REPORT_KEYS, reduction_pct
from hil.analysis.study_model import (StudyError, linear_mode_signal, measure_mode, model_metrics, shaper_gain,
                               sinc_law_pct, time_matched_a_max)
from hil.analysis.study_report import format_summary, write_signal, write_study_report

__all__ = ["StudyConfig", "StudyError", "StudyInputError", "run_study", "run_grid", "measure_mode", "sinc_law_pct",
           "time_matched_a_max", "shaper_gain", "linear_mode_signal", "main"]

Log = Callable[[str], None]


class StudyInputError(UserError, StudyError):
    """A bad study input (a flag, a configuration value, a grid key): a user mistake (exit 2)."""


# ---------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class StudyConfig:
    """Parameters of the study (lengths m, times s, frequencies Hz, percentages %).

    ``move``: the line (its midpoint and direction), tool orientation, ``v_max`` and ``a_max``
    (the demo's by default); ``lengths_m`` the move lengths, ``nominal_length_m`` the one for
    the mode measurement and the shaper robustness (None: the demo's). ``jerk_times_s``
    overrides the ``f·Tj`` grid with explicit jerk times.
    """

    move: DemoConfig = field(default_factory=DemoConfig)
    lengths_m: tuple[float, ...] = (0.25, 0.30, 0.35)
    nominal_length_m: float | None = None
    ftj_min: float = 0.1
    ftj_max: float = 1.5
    points: int = 8
    extra_ftj: tuple[float, ...] = (0.5, 1.0)
    jerk_times_s: tuple[float, ...] | None = None
    paper_ftj: float = 0.5
    shapers: tuple[str, ...] = ("ZV", "ZVD")
    shaper_errors_pct: tuple[float, ...] = (-20.0, -15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0, 20.0)
    zeta_default: float = 0.025
    settle_s: float = 1.5
    pre_settle_s: float = 2.5
    ring_skip_s: float = 0.05
    recordings: bool = True

    def __post_init__(self) -> None:
        if not self.lengths_m or any(not (L > 0) for L in self.lengths_m):
            raise StudyInputError(f"lengths_m must be positive lengths (m), got {self.lengths_m!r}")
        if not (0 < self.ftj_min <= self.ftj_max) or self.points < 1:
            raise StudyInputError("need 0 < ftj_min <= ftj_max and points >= 1")
        if not (self.settle_s > 0 and self.pre_settle_s >= 0 and 0 <= self.ring_skip_s < self.settle_s):
            raise StudyInputError("need settle_s > 0, pre_settle_s >= 0, 0 <= ring_skip_s < settle_s")
        if self.jerk_times_s is not None and any(not (t > 0) for t in self.jerk_times_s):
            raise StudyInputError(f"jerk_times_s must be > 0 s, got {self.jerk_times_s!r}")

    @property
    def nominal_m(self) -> float:
        return self.nominal_length_m if self.nominal_length_m is not None else self.move.distance_m

    def all_lengths(self) -> tuple[float, ...]:
        """The move lengths with the nominal one included, sorted (m)."""
        return tuple(sorted({round(L, 9) for L in (*self.lengths_m, self.nominal_m)}))

    def line(self, length_m: float, profile: str, **changes: Any) -> LineMove:
        """The study's line of ``length_m`` (m), centred on the demo move's midpoint."""
        a, b = np.asarray(self.move.start_xyz_m, float), np.asarray(self.move.goal_xyz_m, float)
        mid, u = (a + b) / 2.0, (b - a) / np.linalg.norm(b - a)
        start = tuple(float(x) for x in mid - u * length_m / 2.0)
        goal = tuple(float(x) for x in mid + u * length_m / 2.0)
        base = {"settle_s": self.settle_s, "pre_settle_s": self.pre_settle_s}
        return self.move.line_move(profile, start_xyz_m=start, goal_xyz_m=goal, **{**base, **changes})

    def ftj_grid(self, f_hz: float) -> list[float]:
        """``f·Tj`` values of the sweep (sorted, rounded to 1e-9)."""
        if self.jerk_times_s is not None:
            return sorted({round(f_hz * t, 9) for t in self.jerk_times_s})
        lin = np.linspace(self.ftj_min, self.ftj_max, self.points) if self.points > 1 else [self.ftj_min]
        return sorted({round(float(x), 9) for x in (*lin, *self.extra_ftj)})


# ---------------------------------------------------------------------------- the run plan
@dataclass(frozen=True)
class PlannedRun:
    """One row of the plan: what the run is for (``kind`` T/S/Tm/S+ZV/S+ZVD, ``length_m``,
    ``ftj``, ``err_pct`` shaper frequency error) and its move."""

    label: str
    kind: str
    length_m: float
    ftj: float | None
    err_pct: float | None
    move: LineMove


def _plan(cfg: StudyConfig, mode: Mapping[str, Any]) -> tuple[list[PlannedRun], list[float], float]:
    """All runs of the study (before the common window is set), the f·Tj grid, paper f·Tj."""
    f, fn, zeta = mode["f_hz"], mode["f_n_hz"], mode["zeta"]
    grid = cfg.ftj_grid(f)
    paper = min(grid, key=lambda x: abs(x - cfg.paper_ftj))
    runs: list[PlannedRun] = []
    v, a = cfg.move.v_max, cfg.move.a_max
    for L in cfg.all_lengths():
        tag = f"L{L:.3f}"
        runs.append(PlannedRun(f"{tag}/T", "T", L, None, None, cfg.line(L, "T")))
        for x in grid:
            s = cfg.line(L, "S", j_max=a * f / x)
            am = time_matched_a_max(L, v, a, s.profile_duration_s())
            runs.append(PlannedRun(f"{tag}/S/ftj{x:.3f}", "S", L, x, None, s))
            runs.append(PlannedRun(f"{tag}/Tm/ftj{x:.3f}", "Tm", L, x, None, cfg.line(L, "T", a_max=am)))
        errs = cfg.shaper_errors_pct if L == round(cfg.nominal_m, 9) else (0.0,)
        for kind in cfg.shapers:
            for e in errs:
                mv = cfg.line(L, "S", j_max=a * f / paper, shaper=kind,
                              shaper_hz=fn * (1.0 + e / 100.0), shaper_zeta=zeta)
                suffix = "" if e == 0 else f"/err{e:+g}%"
                runs.append(PlannedRun(f"{tag}/S+{kind}/ftj{paper:.3f}{suffix}", f"S+{kind}", L, paper,
                                       float(e), mv))
    return runs, grid, paper


def _with_window(runs: list[PlannedRun], window_s: float, direction: Sequence[float],
                 record: Mapping[str, str]) -> list[PlannedRun]:
    out = []
    for r in runs:
        mv = replace(r.move, window_s=window_s, direction=tuple(direction),
                     record_dir=record.get(r.label), record_stem=r.label.replace("/", "_"))
        out.append(replace(r, move=mv))
    return out


def _execute(moves: Sequence[LineMove], bench: BenchConfig, labels: Sequence[str], *,
             mode: str, workers: int | None, dask: Any, progress: bool) -> list[dict[str, Any]]:
    """Run each distinct move once (the engine of :mod:`hil.sweep`); outcome per move."""
    tasks = [{"bench_config": bench, "move": m} for m in moves]
    cb = print_progress(lambda i: labels[i]) if progress else None
    return run_many(run_line_move, tasks, mode=mode, workers=workers, dask=dask, progress=cb,
                    describe=lambda t: plain(t["move"]))


# ---------------------------------------------------------------------------- analysis
def _spread(values: Iterable[float | None]) -> dict[str, float | None]:
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return {"min": None, "median": None, "max": None, "n": 0}
    return {"min": float(min(v)), "median": float(np.median(v)), "max": float(max(v)), "n": len(v)}


def _spread_of(reds: Sequence[Mapping[str, float | None] | None]) -> dict[str, dict[str, float | None]]:
    """Per metric key: min / median / max of the reductions over the given (lengths)."""
    ok = [r for r in reds if r is not None]
    return {k: _spread(r[k] for r in ok) for k in REPORT_KEYS}


def _red(res: Mapping[str, Any], ref: str, lab: str) -> dict[str, float | None] | None:
    a, b = res.get(ref), res.get(lab)
    if a is None or b is None:
        return None
    return reduction_pct(a["metrics"], b["metrics"])


@dataclass(frozen=True)
class _Results:
    """The executed plan: run results by label (None: failed), its lookup, the linear model."""

    cfg: StudyConfig
    mode: Mapping[str, Any]
    runs: Sequence[PlannedRun]
    res: Mapping[str, Any]
    model: Mapping[str, Any]
    paper: float

    @property
    def nominal(self) -> float:
        return round(self.cfg.nominal_m, 9)

    def lab(self, kind: str, L: float, x: float | None = None, e: float | None = None) -> str:
        return next(r.label for r in self.runs if (r.kind, r.length_m, r.ftj, r.err_pct) == (kind, L, x, e))

    def length_entry(self, x: float, L: float) -> dict[str, Any]:
        """Equal-limits and time-matched comparisons at ``f·Tj = x`` for one length."""
        t, s, tm = self.lab("T", L), self.lab("S", L, x), self.lab("Tm", L, x)
        res = self.res

        def per_run(key: str) -> dict[str, Any]:
            return {k: res[v][key] if res.get(v) else None for k, v in (("T", t), ("S", s), ("Tm", tm))}

        return {"equal_limits_pct": _red(res, t, s),      # S vs T (the paper's comparison)
                "time_matched_pct": _red(res, tm, s),     # S vs the T slowed to S's duration
                "slowing_t_pct": _red(res, t, tm),        # T slowed vs T
                "duration_s": per_run("duration_s"), "move_ticks": per_run("move_ticks"),
                "tm_a_max": next(r.move.a_max for r in self.runs if r.label == tm),
                "labels": {"T": t, "S": s, "Tm": tm}}

    def sweep_point(self, x: float) -> dict[str, Any]:
        f, L0 = self.mode["f_hz"], self.nominal
        per = {f"{L:.3f}": self.length_entry(x, L) for L in self.cfg.all_lengths()}
        nom = per[f"{L0:.3f}"]["equal_limits_pct"]
        mod = _red(self.model, self.lab("T", L0), self.lab("S", L0, x))
        law = float(sinc_law_pct(x))
        return {
            "ftj": x, "tj_s": x / f, "j_max": self.cfg.move.a_max * f / x,
            "law_band_pct": law, "law_pp_pct": law / 2.0,
            "band_pct": nom["band_10_30_max"] if nom else None,
            "pp_pct": nom["peak_to_peak"] if nom else None,
            "deviation_pts": (nom["band_10_30_max"] - law) if nom else None,
            "model_band_pct": mod["band_10_30_max"], "model_pp_pct": mod["peak_to_peak"],
            "model_band_freq_hz": self.model[self.lab("S", L0, x)]["metrics"]["band_10_30_freq_hz"],
            "by_length": per,
            "spread": {k: _spread_of([p[k] for p in per.values()]) for k in ("equal_limits_pct", "time_matched_pct")},
        }

    def shaper_row(self, kind: str, L: float, e: float) -> dict[str, Any]:
        """``kind`` ("S+ZV", ...) on the paper-like S-curve, shaper frequency error ``e`` (%)."""
        f, fn, zeta, paper = self.mode["f_hz"], self.mode["f_n_hz"], self.mode["zeta"], self.paper
        lb, t = self.lab(kind, L, paper, e), self.lab("T", L)
        g = shaper_gain(kind[2:], fn * (1 + e / 100.0), zeta, f)
        mod = _red(self.model, t, lb) if L == self.nominal else None
        return {"label": lb, "err_pct": e,
                "vs_t_pct": _red(self.res, t, lb), "vs_s_pct": _red(self.res, self.lab("S", L, paper), lb),
                "model_band_vs_t_pct": mod["band_10_30_max"] if mod else None,
                "duration_s": self.res[lb]["duration_s"] if self.res.get(lb) else None,
                "predicted_band_vs_t_pct": 100.0 * (1.0 - abs(float(np.sinc(paper))) * g),
                "predicted_band_vs_s_pct": 100.0 * (1.0 - g)}

    def shaper_summary(self, kind: str) -> dict[str, Any]:
        rows = {f"{L:.3f}": self.shaper_row(kind, L, 0.0) for L in self.cfg.all_lengths()}
        return {"kind": kind, "ftj": self.paper, "nominal": rows[f"{self.nominal:.3f}"], "by_length": rows,
                "spread": {k: _spread_of([r[k] for r in rows.values()]) for k in ("vs_t_pct", "vs_s_pct")}}


def _analyse(cfg: StudyConfig, mode: Mapping[str, Any], runs: list[PlannedRun],
             res: Mapping[str, Any], grid: list[float], paper: float, dt: float) -> dict[str, Any]:
    """Sweep, time-matched control, spread over lengths, shapers, robustness and checks."""
    n = int(round(runs[0].move.window_s / dt))
    nominal = round(cfg.nominal_m, 9)
    model = {r.label: {"metrics": model_metrics(r.move, mode, n, dt)} for r in runs if r.length_m == nominal}
    r = _Results(cfg, mode, runs, res, model, paper)
    sweep = [r.sweep_point(x) for x in grid]
    shapers = [r.shaper_summary(f"S+{k}") for k in cfg.shapers]
    robustness = [{"kind": f"S+{k}", "rows": [r.shaper_row(f"S+{k}", nominal, float(e))
                                              for e in cfg.shaper_errors_pct]} for k in cfg.shapers]
    return {"sweep": sweep, "shapers": shapers, "robustness": robustness,
            "checks": _checks(sweep, shapers, paper)}


def _checks(sweep: list[dict[str, Any]], shapers: list[dict[str, Any]], paper: float) -> dict[str, Any]:
    dev = [abs(p["deviation_pts"]) for p in sweep if p["deviation_pts"] is not None]
    worst = max(sweep, key=lambda p: abs(p["deviation_pts"] or 0.0))
    pp = next(p for p in sweep if p["ftj"] == paper)
    zvd = next((s for s in shapers if s["kind"] == "S+ZVD"), None)
    zvd_red = zvd["nominal"]["vs_t_pct"]["band_10_30_max"] if zvd and zvd["nominal"]["vs_t_pct"] else None
    return {
        "sinc_law_max_deviation_pts": max(dev) if dev else None,
        "sinc_law_worst_ftj": worst["ftj"],
        "sinc_law_within_5_pts": bool(dev) and max(dev) <= 5.0,
        "sinc_law_points_outside_5": [p["ftj"] for p in sweep
                                      if p["deviation_pts"] is not None and abs(p["deviation_pts"]) > 5.0],
        "paper_like_ftj": paper,
        "paper_like_band_pct": pp["band_pct"], "paper_like_pp_pct": pp["pp_pct"],
        "paper_like_in_paper_range": (pp["band_pct"] is not None and 25.0 <= pp["band_pct"] <= 50.0
                                      and 15.0 <= pp["pp_pct"] <= 35.0),
        "zvd_band_vs_t_pct": zvd_red,
        "zvd_at_least_90": zvd_red is not None and zvd_red >= 90.0,
    }


# ---------------------------------------------------------------------------- the study
def _reference(cfg: StudyConfig, bench: BenchConfig, **run_kw: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """The nominal T-curve run (own principal axis) and the mode measured from its ring."""
    ref = cfg.line(cfg.nominal_m, "T")
    out = _execute([ref], bench, ["reference T-curve (mode measurement)"], **run_kw)[0]
    if not out["ok"]:
        raise StudyError(f"the reference T-curve run failed: {out['error']} (move {out['params']})")
    r = out["result"]
    mode = measure_mode(r["signal"], r["fs_hz"], r["duration_s"] + cfg.ring_skip_s,
                        zeta_default=cfg.zeta_default)
    return r, mode


def run_study(out_dir: str | Path = "hil-out/study", bench_config: BenchConfig = BenchConfig(),
              config: StudyConfig = StudyConfig(), *, mode: str = "processes", workers: int | None = None,
              dask: Any = None, progress: bool = True, log: Log = print) -> dict[str, Any]:
    """Run the whole study (module docstring), write its outputs; returns the study dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bench = _virtual(bench_config, log)
    mode, dask = _runs_on(bench, mode, dask, log)
    wall0 = time.perf_counter()
    run_kw = dict(mode=mode, workers=workers, dask=dask, progress=progress)
    log(f"robot-hil study: backend '{bench.backend}', period {bench.period_s * 1e3:g} ms, "
        f"runs: {mode if dask is None else 'dask ' + str(dask)}")
    cfg = config
    ref, md = _reference(cfg, bench, **run_kw)
    log(f"mode from the T-curve's residual ring: f = {md['f_hz']:.3f} Hz (undamped {md['f_n_hz']:.3f} Hz), "
        f"ζ = {md['zeta']:.4f} [{md['zeta_source']}]")
    runs, grid, paper = _plan(cfg, md)
    window = max(r.move.duration_s(bench.period_s) for r in runs) + cfg.settle_s
    record = _record_dirs(cfg, runs, paper, out) if cfg.recordings else {}
    runs = _with_window(runs, window, ref["direction"], record)
    log("sweep f·Tj: " + ", ".join(f"{x:.2f} (Tj {x / md['f_hz'] * 1e3:.1f} ms)" for x in grid))
    log(f"analysis window {window:.3f} s from each move's start; direction {np.round(ref['direction'], 3).tolist()}")
    by_move = _run_plan(runs, bench, run_kw, log)
    unique, outcomes = list(by_move), list(by_move.values())
    res = {r.label: by_move[r.move]["result"] for r in runs}
    study = {
        "config": _config_dict(cfg, bench, window),
        "signal": _signal_text(ref["direction"], window),
        "mode": md,
        "window_s": window,
        "direction": ref["direction"],
        **_analyse(cfg, md, runs, res, grid, paper, bench.period_s),
        "reference": {k: ref[k] for k in ("metrics", "duration_s", "direction", "window_s")},
        "runs": {r.label: _run_row(r, by_move[r.move]) for r in runs},
        "failures": [{"label": next(r.label for r in runs if r.move == m), "error": o["error"],
                      "params": o["params"]} for m, o in by_move.items() if not o["ok"]],
    }
    wall = time.perf_counter() - wall0
    sim = ref["simulated_s"] + sum(o["result"]["simulated_s"] for o in outcomes if o["ok"])
    study["timing"] = {"runs": len(unique) + 1, "wall_s": wall, "simulated_s": sim, "runs_per_s": (len(unique) + 1) / wall}
    _write_outputs(study, runs, res, ref, out)
    log("")
    log(format_summary(study))
    for fl in study["failures"]:
        log(f"FAILED {fl['label']}: {fl['error']}")
    log(f"{len(unique) + 1} runs ({sim:.0f} s simulated) in {wall:.1f} s wall; report: {out / 'study.md'}")
    return study


def _run_plan(runs: Sequence[PlannedRun], bench: BenchConfig, run_kw: Mapping[str, Any],
              log: Log) -> dict[LineMove, dict[str, Any]]:
    """Execute each distinct move of the plan once; outcome by move."""
    labels: dict[LineMove, str] = {}
    for r in runs:
        labels.setdefault(r.move, f"{r.label}  f·Tj {r.ftj:.2f}" if r.ftj is not None else r.label)
    unique = list(labels)
    log(f"{len(unique)} runs")
    return dict(zip(unique, _execute(unique, bench, [labels[m] for m in unique], **run_kw)))


def _virtual(bench: BenchConfig, log: Log) -> BenchConfig:
    if bench.realtime:
        log("note: the study runs in virtual time (the bench file's realtime = true is ignored)")
        bench = override(bench, realtime=False)
    if bench.robot is not None:  # workers may run elsewhere: pass an absolute path
        bench = override(bench, robot=str(Path(bench.robot).resolve()))
    return bench


def _runs_on(bench: BenchConfig, mode: str, dask: Any, log: Log) -> tuple[str, Any]:
    """Runs side by side each get a bus of their own (:func:`hil.demo.private_bus`) — except on
    a real bus (SocketCAN, an adapter), which they would share: those run one after another."""
    if private_bus(bench, "check") is None and (mode != "serial" or dask is not None):
        can = dict(bench.backend_options.get("can") or {})
        log(f"note: the runs share the real bus {can.get('interface')}:{can.get('channel')}, so they run "
            "serially (not in parallel)")
        return "serial", None
    return mode, dask


def _record_dirs(cfg: StudyConfig, runs: list[PlannedRun], paper: float, out: Path) -> dict[str, str]:
    """Full recordings only for the representative runs (nominal T, paper-like S, S+ZVD)."""
    L = round(cfg.nominal_m, 9)
    want = {("T", None), ("S", paper), ("S+ZVD", paper)}
    return {r.label: str(out / "recordings") for r in runs
            if r.length_m == L and (r.kind, r.ftj) in want and r.err_pct in (None, 0.0)}


def _run_row(r: PlannedRun, o: Mapping[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"kind": r.kind, "length_m": r.length_m, "ftj": r.ftj, "err_pct": r.err_pct,
                           "ok": o["ok"], "error": o["error"],
                           "move": {k: v for k, v in asdict(r.move).items()
                                    if k not in ("record_dir", "record_stem", "keep_signal")}}
    if o["ok"]:
        row.update({k: o["result"][k] for k in ("metrics", "duration_s", "move_ticks", "files")})
    return row


def _config_dict(cfg: StudyConfig, bench: BenchConfig, window: float) -> dict[str, Any]:
    return {"study": plain(cfg), "bench": {"source": bench.source, "robot": bench.robot or "<default ER3A-C60>",
                                           "backend": bench.backend, "period_s": bench.period_s,
                                           "backend_options": plain(dict(bench.backend_options))},
            "window_s": window}


def _signal_text(direction: Sequence[float], window: float) -> str:
    return (f"accelerometer minus gravity at the measured pose, mean removed, projected on the fixed "
            f"direction {np.round(direction, 3).tolist()} (tool frame: the principal axis of the "
            f"reference T-curve run) for every run; window {window:.3f} s from each move's start "
            f"(same length for all runs); band = largest Hann amplitude-spectrum value in 10–30 Hz")


# ---------------------------------------------------------------------------- grids
GRID_MOVE_KEYS = {"distance_m", "v_max", "a_max", "j_max", "jerk_time_s", "profile", "shaper",
                  "shaper_hz", "shaper_zeta", "settle_s", "pre_settle_s"}
GRID_BENCH_KEYS = {"payload_kg", "stiffness_scale", "kp_1_s"}


def _grid_task(point: Mapping[str, Any], bench: BenchConfig, cfg: StudyConfig, robot: Any) -> dict[str, Any]:
    """A grid point → the run's ``bench_config`` and ``move`` (plain dataclasses)."""
    unknown = set(point) - GRID_MOVE_KEYS - GRID_BENCH_KEYS - {"direction"}
    unknown = {k for k in unknown if not k.startswith("plant.")}
    if unknown:
        raise GridFileError(f"grid key '{sorted(unknown)[0]}' unknown (known: "
                         f"{', '.join(sorted(GRID_MOVE_KEYS | GRID_BENCH_KEYS))}, plant.<FMU parameter>)")
    mv = {k: point[k] for k in GRID_MOVE_KEYS - {"distance_m", "jerk_time_s"} if k in point}
    a_max = float(point.get("a_max", cfg.move.a_max))
    if "jerk_time_s" in point:
        mv["j_max"] = a_max / float(point["jerk_time_s"])
    move = cfg.line(float(point.get("distance_m", cfg.nominal_m)), mv.pop("profile", "S"), **mv)
    params = dict(bench.backend_options.get("parameters", {}))
    if "payload_kg" in point:
        params["payload_kg"] = float(point["payload_kg"])
    if "stiffness_scale" in point:
        params["joint_stiffness_Nm_rad"] = [float(k) * float(point["stiffness_scale"])
                                            for k in robot.dynamics.joint_stiffness_Nm_rad]
    params.update({k[len("plant."):]: v for k, v in point.items() if k.startswith("plant.")})
    b = replace(bench, backend_options={**bench.backend_options, "parameters": params})
    if "kp_1_s" in point:
        kp = point["kp_1_s"]
        kp = tuple(float(v) for v in kp) if isinstance(kp, (list, tuple)) else (float(kp),) * 6
        ctl = b.controller
        b = replace(b, controller=replace(ctl, position_loop=replace(ctl.position_loop, kp_1_s=kp)))
    return {"bench_config": b, "move": move}


def run_grid(axes: Mapping[str, Sequence[Any]], fixed: Mapping[str, Any] | None = None,
             bench_config: BenchConfig = BenchConfig(), config: StudyConfig = StudyConfig(),
             out_dir: str | Path | None = None, *, mode: str = "processes", workers: int | None = None,
             dask: Any = None, progress: bool = True, log: Log = print) -> dict[str, Any]:
    """Run a parameter grid of line moves (the Cartesian product of ``axes`` over ``fixed``).

    Keys: the move's ``distance_m`` (m), ``v_max``, ``a_max``, ``j_max`` or ``jerk_time_s``
    (s), ``profile`` ("T"/"S"), ``shaper``, ``shaper_hz``, ``shaper_zeta``, ``settle_s``,
    ``pre_settle_s``; the plant's ``payload_kg``, ``stiffness_scale`` (× every joint's
    stiffness), any ``plant.<FMU parameter>``; the position loop's ``kp_1_s`` (1/s, one value
    for all axes or six). All points share one analysis window (longest move + settle) and one
    direction: ``direction`` (tool frame) if given, else the direction of motion in the tool
    frame. Returns ``{"axes", "fixed", "window_s", "direction", "rows": [...]}``; each row has
    the point, ``ok``, ``metrics`` or ``error``. Written to ``out_dir`` (if given) as
    ``grid.json`` and ``grid.csv``.
    """
    bench = _virtual(bench_config, log)
    mode, dask = _runs_on(bench, mode, dask, log)
    points = grid_points(axes, fixed)
    robot = bench.load_robot()
    tasks = [_grid_task(p, bench, config, robot) for p in points]
    window = max(t["move"].duration_s(bench.period_s) + t["move"].settle_s for t in tasks)
    first = tasks[0]["move"]
    direction = tuple(float(x) for x in (fixed or {}).get("direction", _motion_direction(first)))
    for t in tasks:
        t["move"] = replace(t["move"], window_s=window, direction=direction)
    varying = list(axes)
    cb = print_progress(lambda i: " ".join(f"{k}={points[i][k]}" for k in varying)) if progress else None
    log(f"robot-hil study --grid: {len(tasks)} runs over {', '.join(varying)}; window {window:.3f} s")
    outcomes = run_many(run_line_move, tasks, mode=mode, workers=workers, dask=dask, progress=cb,
                        describe=lambda t: {"move": plain(t["move"]),
                                            "parameters": plain(dict(t["bench_config"].backend_options))})
    rows = []
    for p, o in zip(points, outcomes):
        row = {"point": plain(p), "ok": o["ok"], "error": o["error"]}
        if o["ok"]:
            row.update(metrics=o["result"]["metrics"], duration_s=o["result"]["duration_s"])
        else:
            row["params"] = o["params"]
        rows.append(row)
    result = {"axes": plain(axes), "fixed": plain(fixed or {}), "window_s": window,
              "direction": list(direction), "rows": rows}
    if out_dir is not None:
        _write_grid(result, outcomes, Path(out_dir))
    log(_grid_table(result))
    return result


def _motion_direction(move: LineMove) -> np.ndarray:
    """Unit direction of motion in the tool frame at the start pose."""
    r = move.pose(move.start_xyz_m)[:3, :3]
    u = np.subtract(move.goal_xyz_m, move.start_xyz_m)
    return r.T @ (u / np.linalg.norm(u))


def _write_grid(result: Mapping[str, Any], outcomes: Sequence[Mapping[str, Any]], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "grid.json").write_text(json.dumps(plain(result), indent=2) + "\n")
    keys = list(result["axes"])
    with open(out / "grid.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys + ["ok"] + list(REPORT_KEYS) + ["error"])
        for row in result["rows"]:
            m = row.get("metrics") or {}
            w.writerow([row["point"][k] for k in keys] + [row["ok"]]
                       + [m.get(k, "") for k in REPORT_KEYS] + [row["error"] or ""])
    for i, o in enumerate(outcomes):
        if o["ok"]:
            write_signal(out / "runs" / f"point{i:03d}.csv", o["result"]["signal"], o["result"]["fs_hz"])


def _grid_table(result: Mapping[str, Any]) -> str:
    keys = list(result["axes"])
    head = keys + ["band (m/s²)", "p-p (m/s²)", "RMS (m/s²)"]
    lines = ["  ".join(f"{h:>12}" for h in head)]
    for row in result["rows"]:
        cells = [f"{row['point'][k]!s:>12}" for k in keys]
        if row["ok"]:
            m = row["metrics"]
            cells += [f"{m['band_10_30_max']:12.4g}", f"{m['peak_to_peak']:12.4g}", f"{m['rms']:12.4g}"]
        else:
            cells += [f"FAILED: {row['error']}"]
        lines.append("  ".join(cells))
    return "\n".join(lines)


# ---------------------------------------------------------------------------- outputs
def _write_outputs(study: dict[str, Any], runs: list[PlannedRun], res: Mapping[str, Any],
                   ref: Mapping[str, Any], out: Path) -> None:
    seen: set[str] = set()
    for r in runs:
        lb = r.label
        if res.get(lb) is not None and lb not in seen:
            seen.add(lb)
            write_signal(out / "runs" / (lb.replace("/", "_") + ".csv"), res[lb]["signal"], res[lb]["fs_hz"])
    (out / "study.json").write_text(json.dumps(plain(study), indent=2) + "\n")
    write_study_report(study, res, ref, out)


# ---------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="robot-hil study", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="hil-out/study", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--bench", metavar="FILE", help="bench TOML file (robot, backend, period, gains)")
    p.add_argument("--robot", metavar="FILE", help="robot TOML file (default: ER3A-C60)")
    p.add_argument("--grid", metavar="GRID.toml", help="run this parameter grid instead of the study")
    p.add_argument("--points", type=int, default=8, help="f·Tj points from --ftj-min to --ftj-max (default 8)")
    p.add_argument("--ftj-min", type=float, default=0.1, help="smallest f·Tj (default 0.1)")
    p.add_argument("--ftj-max", type=float, default=1.5, help="largest f·Tj (default 1.5)")
    p.add_argument("--no-extra", action="store_true", help="do not add f·Tj = 0.5 and 1.0 to the sweep")
    p.add_argument("--lengths", type=float, nargs="+", metavar="M", default=[0.25, 0.30, 0.35],
                   help="move lengths (m, default 0.25 0.30 0.35)")
    p.add_argument("--errors", type=float, nargs="+", metavar="PCT",
                   default=[-20, -15, -10, -5, 0, 5, 10, 15, 20], help="shaper frequency errors (%%)")
    p.add_argument("--settle", type=float, default=1.5, metavar="S", help="settling recorded after the longest move (s)")
    p.add_argument("--pre-settle", type=float, default=2.5, metavar="S",
                   help="rest at the start before each move, for the approach's ring to die out (s)")
    p.add_argument("--zeta", type=float, default=0.025, help="damping used if the ring's decay fit fails")
    run = p.add_mutually_exclusive_group()
    run.add_argument("--serial", action="store_true", help="run in this process, one after the other")
    run.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: CPU count)")
    run.add_argument("--dask", metavar="ADDR", help="Dask scheduler address, e.g. tcp://host:8786")
    p.add_argument("--no-recordings", action="store_true", help="no full bench recordings of the representative runs")
    p.add_argument("--no-progress", action="store_true", help="no per-run progress lines")
    return p


def _bench_from_args(args: argparse.Namespace) -> BenchConfig:
    from hil.bench_config import load_bench

    cfg = load_bench(args.bench) if args.bench else BenchConfig()
    return override(cfg, robot=args.robot or None)


def main(argv: Sequence[str] | None = None) -> int:
    """``robot-hil study [options]``: 0 on success, 1 if runs failed, 2 on a usage error."""
    from controller.errors import RobotHilError

    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    mode = "serial" if args.serial else "processes"
    kw = dict(mode=mode, workers=args.workers, dask=args.dask, progress=not args.no_progress)
    try:
        if args.workers is not None and args.workers < 1:
            raise StudyInputError("--workers must be >= 1")
        bench = _bench_from_args(args)
        cfg = StudyConfig(lengths_m=tuple(args.lengths), ftj_min=args.ftj_min, ftj_max=args.ftj_max,
                          points=args.points, extra_ftj=() if args.no_extra else (0.5, 1.0),
                          shaper_errors_pct=tuple(sorted(set(args.errors) | {0.0})),
                          zeta_default=args.zeta, settle_s=args.settle, pre_settle_s=args.pre_settle,
                          recordings=not args.no_recordings)
        if args.grid:
            axes, fixed = load_grid(args.grid)
            result = run_grid(axes, fixed, bench, cfg, args.out, **kw)
            return 0 if all(r["ok"] for r in result["rows"]) else 1
        study = run_study(args.out, bench, cfg, **kw)
    except RobotHilError as exc:
        print(f"robot-hil study: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("robot-hil study: interrupted", file=sys.stderr)
        return 130
    return 1 if study["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
