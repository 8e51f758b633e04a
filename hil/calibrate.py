"""``robot-hil calibrate --measured REC.mf4 --robot ROBOT.toml --fit NAME [--fit NAME ...]``:
fit robot-file parameters so that the plant FMU answers the recording's commands as measured.

Names: ``dynamics.KEY.jN`` for a per-joint key of the robot file's ``[dynamics]`` table
(``dynamics.joint_stiffness_Nm_rad.j2``, ``dynamics.joint_damping_Nms_rad.j3``), ``dynamics.KEY``
for a scalar (``dynamics.payload_kg``); an unknown name is refused with one line.

Method. Each excitation window of the recording (:mod:`hil.excite_step` events; imported
recordings: the whole file) is replayed in virtual time: a bench on the plant FMU with the
candidate robot starts at the window's measured setpoint, is enabled, and the excited joint's
recorded setpoint is played back as a ``table`` excitation (sample for sample; the others hold).
The comparison is in the **frequency domain**: the FRFs (one rectangular segment over the window,
:mod:`hil.identify`) from that setpoint to the three accelerometer axes, model against
measurement, over the excitation's band, each axis normalised by its measured RMS. Why: the
stiffness and damping of a joint set where and how sharp the resonances are, which the FRF shows
directly; it does not depend on the plant's initial state or on the slow drift of a
closed-loop replay, and the measurement noise averages out of the cross-spectrum. (A time-domain
residual weights the same information by the input's timing and punishes a small phase error
everywhere.) The report also overlays the time responses.

``scipy.optimize.least_squares`` (trust-region reflective) fits the parameters scaled by their
initial values (bounds 0.2x .. 5x). The Jacobian is forward differences whose candidate runs go
through the sweep engine (:func:`hil.sweep.run_many`: worker processes by default, ``--serial``,
or a Dask cluster with ``--dask ADDRESS``). Before the fit the Jacobian at the start is checked:
a parameter whose column is flat (norm below 1 % of the strongest column's: at the same
relative change it moves the residual less than a hundredth as much) or a set whose scaled Jacobian is
ill-conditioned (condition number above 1e6) is refused by name — the measurement cannot
determine it. After the fit ``std`` is the linearised standard deviation
``sqrt(diag(s²·(JᵀJ)⁻¹))``.

Writes ``DIR/calibration.json`` (``{"fitted", "initial", "std", "residual", ...}``),
``DIR/robot.toml`` (the input file's text with only the fitted numbers changed),
``DIR/bench.toml`` (the plant FMU on that robot file: ``robot-hil run SCENARIO --bench
DIR/bench.toml`` checks the result) and ``DIR/calibration.md`` with before/after FRF overlays
and time responses.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import tomllib
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.optimize import least_squares

from controller.config_file import did_you_mean
from controller.errors import UserError
from controller.robot import _DYNAMICS_SHAPES, Robot, default_robot

COND_MAX = 1e6
FLAT_REL = 1e-2
#: a fitted value whose std exceeds this share of it is flagged in the output
STD_FLAG_REL = 0.05
ACCEL = tuple(f"tool.accel_{a}_m_s2" for a in "xyz")


class CalibrationError(UserError):
    """A calibration that cannot be made (unknown key, missing signal, unidentifiable parameter)."""


def parse_fit_name(name: str) -> tuple[str, int | None]:
    """``dynamics.KEY.jN`` → (KEY, N-1); ``dynamics.KEY`` (a scalar) → (KEY, None)."""
    parts = name.split(".")
    known = [f"dynamics.{k}.j{i}" for k, s in _DYNAMICS_SHAPES.items() if s == (6,) for i in range(1, 7)] + \
        [f"dynamics.{k}" for k, s in _DYNAMICS_SHAPES.items() if s == ()]
    if name not in known:
        raise CalibrationError(f"--fit: unknown key {name!r}{did_you_mean(name, known)} (a per-joint key "
                               "of [dynamics] as dynamics.KEY.jN, or a scalar one as dynamics.KEY)")
    return parts[1], (int(parts[2][1:]) - 1 if len(parts) == 3 else None)


def value_of(robot: Robot, name: str) -> float:
    key, j = parse_fit_name(name)
    v = getattr(robot.dynamics, key)
    return float(v if j is None else v[j])


def with_values(robot: Robot, values: Mapping[str, float]) -> Robot:
    """``robot`` with the named dynamics values replaced (the robot file's checks apply)."""
    changes: dict[str, Any] = {}
    for name, v in values.items():
        key, j = parse_fit_name(name)
        if j is None:
            changes[key] = float(v)
        else:
            arr = np.array(changes.get(key, getattr(robot.dynamics, key)), dtype=float)
            arr[j] = float(v)
            changes[key] = arr.tolist()
    return robot.replace_dynamics(**changes)


# ---------------------------------------------------------------------------- one replay
def replay_window(robot_file: str | None, values: Mapping[str, float], joint: int, table_rad: Sequence[float],
                  q0_rad: Sequence[float], period_s: float) -> dict[str, Any]:
    """Replay one excitation window on the plant FMU (virtual time): the robot of ``robot_file``
    with ``values``, starting at ``q0_rad``, joint ``joint``'s setpoint offsets ``table_rad``
    (rad, one per tick). Returns the accelerometer ``{"accel": (3, n) list}`` of the replayed
    rows. Module level and plain data: a run of the sweep engine."""
    from dataclasses import replace

    from controller.excitation import ExcitationSpec
    from hil.bench import Bench
    from hil.bench_config import BenchConfig, override
    from hil.excite_step import Excite
    from hil.steps import Enable, Wait

    base = Robot.load(robot_file) if robot_file else default_robot()
    robot = with_values(base, values)
    cfg = override(replace(BenchConfig(), period_s=period_s), backend="fmu",
                   backend_options={"q0_deg": [math.degrees(x) for x in q0_rad],
                                    "parameters": {"noise_std_mps2": 0.0}})
    n = len(table_rad)
    step = Excite(ExcitationSpec(joint=joint, signal="table", ramp_s=0.0, table_rad=tuple(table_rad)))
    with Bench(cfg, robot=robot) as bench:
        bench.power_on()
        res = bench.run([Enable(), Wait(seconds=0.3), step])
        if not res.ok:
            raise CalibrationError(f"replay failed: {res.message}")
        rec = bench.recorder.recording()
        start = step.start_tick
        acc = np.array([rec.column(c)[start:start + n] for c in ACCEL])
    return {"accel": acc.tolist()}


# ---------------------------------------------------------------------------- the fit
class Problem:
    """The measured windows and the residual of a candidate parameter vector."""

    def __init__(self, rec: Any, robot_file: str | None, names: Sequence[str], mode: str = "processes",
                 workers: int | None = None, dask: Any = None) -> None:
        from hil.identify import column, windows_of

        self.robot_file = robot_file
        self.robot = Robot.load(robot_file) if robot_file else default_robot()
        self.names = list(names)
        for n in self.names:
            parse_fit_name(n)
        if len(set(self.names)) != len(self.names):
            raise CalibrationError("--fit: a key is named twice")
        self.x_init = np.array([value_of(self.robot, n) for n in self.names])
        if np.any(self.x_init <= 0):
            bad = self.names[int(np.argmax(self.x_init <= 0))]
            raise CalibrationError(f"--fit: {bad} is {value_of(self.robot, bad):g} in the robot file; a fitted "
                                   "value must start > 0 (it is fitted relative to its start)")
        self.mode, self.workers, self.dask = mode, workers, dask
        self.period_s = float(rec.period_s or np.median(np.diff(rec.time_s)))
        fs = 1.0 / self.period_s
        self.windows = []
        for w in windows_of(rec, fs):
            if not w.joint:
                raise CalibrationError(f"{rec.path}: the recording has no excite events: calibration replays "
                                       "excitation windows")
            qset = np.array([column(rec, f"joint{i}.q_set_rad", "--measured", CalibrationError)
                             for i in range(1, 7)])[:, w.first:w.last]
            acc = np.array([column(rec, c, "--measured", CalibrationError) for c in ACCEL])[:, w.first:w.last]
            self.windows.append({"joint": w.joint, "q0": qset[:, 0], "table": qset[w.joint - 1] - qset[w.joint - 1, 0],
                                 "accel": acc, "band": (w.f_lo, w.f_hi)})
        self.fs = fs
        self.meas = [self._frf(win["table"], win["accel"], win["band"]) for win in self.windows]
        self.evals = 0

    def _frf(self, x: np.ndarray, acc: np.ndarray, band: tuple[float, float]) -> np.ndarray:
        from hil.analysis.frf import frf

        f = frf(x, acc, self.fs, nperseg=x.size, window="boxcar")
        m = f.band(*band)
        self.f_hz = f.f_hz
        return f.h1[:, m]

    def tasks(self, xs: Sequence[np.ndarray]) -> list[dict[str, Any]]:
        return [{"robot_file": self.robot_file, "values": dict(zip(self.names, (x * self.x_init).tolist())),
                 "joint": w["joint"], "table_rad": w["table"].tolist(), "q0_rad": w["q0"].tolist(),
                 "period_s": self.period_s} for x in xs for w in self.windows]

    def simulate(self, xs: Sequence[np.ndarray], mode: str | None = None) -> list[list[np.ndarray]]:
        """Accelerations per candidate and window (the candidates through the sweep engine)."""
        from hil.sweep import run_many

        tasks = self.tasks(xs)
        mode = mode or self.mode
        outs = run_many(replay_window, tasks, mode=mode if len(tasks) > 1 else "serial",
                        workers=self.workers, dask=self.dask if mode == "dask" else None)
        bad = [o for o in outs if not o["ok"]]
        if bad:
            raise CalibrationError(f"a candidate run failed: {bad[0]['error']}")
        self.evals += len(tasks)
        nw = len(self.windows)
        acc = [np.asarray(o["result"]["accel"]) for o in outs]
        return [acc[i * nw:(i + 1) * nw] for i in range(len(xs))]

    def residual_of(self, accs: Sequence[np.ndarray]) -> np.ndarray:
        r = []
        for win, meas, acc in zip(self.windows, self.meas, accs):
            model = self._frf(win["table"], acc, win["band"])
            scale = np.sqrt(np.mean(np.abs(meas) ** 2, axis=1, keepdims=True))
            d = (model - meas) / scale
            r += [d.real.ravel(), d.imag.ravel()]
        return np.concatenate(r)

    def fun(self, x: np.ndarray) -> np.ndarray:
        return self.residual_of(self.simulate([x], "serial")[0])

    def jac(self, x: np.ndarray, f0: np.ndarray | None = None, h: float = 0.01) -> np.ndarray:
        f0 = self.fun(x) if f0 is None else f0
        xs = []
        for i in range(x.size):
            e = x.copy()
            e[i] += h * max(1.0, abs(x[i]))
            xs.append(e)
        res = self.simulate(xs)
        return np.column_stack([(self.residual_of(a) - f0) / (xs[i][i] - x[i]) for i, a in enumerate(res)])


def check_identifiable(names: Sequence[str], J: np.ndarray) -> dict[str, Any]:
    """Refuse (by name) parameters the Jacobian ``J`` (scaled columns) cannot determine."""
    norms = np.linalg.norm(J, axis=0)
    top = float(norms.max()) if norms.size else 0.0
    flat = [n for n, v in zip(names, norms) if not v > FLAT_REL * top]
    if flat or top == 0:
        raise CalibrationError(f"--fit: the measurement cannot determine {', '.join(flat or names)}: the response "
                               "does not change with it (flat Jacobian); excite the joint it acts on, or drop it")
    sv = np.linalg.svd(J / norms, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if cond > COND_MAX:
        _, _, vt = np.linalg.svd(J / norms)
        v = np.abs(vt[-1])
        both = [names[i] for i in np.argsort(-v)[:2]]
        raise CalibrationError(f"--fit: {' and '.join(both)} cannot be told apart by this measurement (scaled "
                               f"Jacobian condition number {cond:.3g} > {COND_MAX:g}); fit one of them")
    return {"column_norms": dict(zip(names, norms.tolist())), "condition_number": cond}


def calibrate(rec: Any, robot_file: str | None, names: Sequence[str], *, mode: str = "processes",
              workers: int | None = None, dask: Any = None, max_nfev: int = 20) -> dict[str, Any]:
    """Fit ``names`` (see the module doc); returns the ``calibration.json`` content (and, under
    ``"_problem"``, the problem with its before/after responses for the report)."""
    p = Problem(rec, robot_file, names, mode, workers, dask)
    x0 = np.ones(len(p.names))
    f0 = p.fun(x0)
    J0 = p.jac(x0, f0)
    ident = check_identifiable(p.names, J0)
    cache: dict[bytes, np.ndarray] = {x0.tobytes(): f0}

    def fun(x: np.ndarray) -> np.ndarray:
        k = x.tobytes()
        if k not in cache:
            cache[k] = p.fun(x)
        return cache[k]

    def jac(x: np.ndarray) -> np.ndarray:
        return J0 if np.array_equal(x, x0) else p.jac(x, fun(x))

    sol = least_squares(fun, x0, jac=jac, bounds=(0.2, 5.0), method="trf", x_scale="jac", max_nfev=max_nfev,
                        xtol=1e-6, ftol=1e-8)
    J = sol.jac
    dof = max(1, sol.fun.size - sol.x.size)
    s2 = 2.0 * sol.cost / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
        std = np.sqrt(np.clip(np.diag(cov), 0, None)) * p.x_init
    except np.linalg.LinAlgError:
        std = np.full(sol.x.size, np.inf)
    fitted = sol.x * p.x_init
    flags = [f"{n}: at its bound ({v:g})" for n, v, a in zip(p.names, fitted, sol.active_mask) if a]
    flags += [f"{n}: poorly determined (std {sd:.3g} = {100 * sd / v:.0f} % of the value)"
              for n, v, sd in zip(p.names, fitted, std) if not sd <= STD_FLAG_REL * abs(v)]
    out = {"fitted": dict(zip(p.names, fitted.tolist())), "initial": dict(zip(p.names, p.x_init.tolist())),
           "std": dict(zip(p.names, std.tolist())), "residual": float(np.sqrt(np.mean(sol.fun ** 2))),
           "residual_initial": float(np.sqrt(np.mean(f0 ** 2))), "method": "frequency domain, H1 setpoint -> "
           "tool acceleration (x, y, z) per excitation window, scipy.optimize.least_squares (trf)",
           "evaluations": p.evals, "identifiability": ident, "flags": flags, "status": sol.message,
           "windows": [{"joint": w["joint"], "band_hz": list(w["band"]), "rows": int(w["table"].size)}
                       for w in p.windows]}
    out["_problem"] = (p, sol.x)
    return out


# ---------------------------------------------------------------------------- outputs
_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def calibrated_text(text: str, values: Mapping[str, float], source: str = "robot file") -> str:
    """The robot file's ``text`` with only the named values changed (comments, layout kept)."""
    lines = text.splitlines(keepends=True)
    section = None
    for name, v in values.items():
        key, j = parse_fit_name(name)
        done = False
        for i, line in enumerate(lines):
            m = re.match(r"\s*\[([A-Za-z_][\w.]*)\]\s*(#.*)?$", line)
            if m:
                section = m.group(1).strip()
                continue
            if section != "dynamics" or not re.match(rf"\s*{key}\s*=", line):
                continue
            head, _, rest = line.partition("=")
            body, hash_, comment = rest.partition("#")
            nums = list(re.finditer(_NUM, body))
            want = 1 if j is None else 6
            if len(nums) != want:
                raise CalibrationError(f"{source}: key 'dynamics.{key}': its value is not on one line; "
                                       "write it on one line to calibrate it")
            mt = nums[0 if j is None else j]
            body = body[:mt.start()] + repr(float(f"{v:.6g}")) + body[mt.end():]
            lines[i] = head + "=" + body + hash_ + comment
            done = True
            break
        if not done:
            raise CalibrationError(f"{source}: key 'dynamics.{key}' not found")
        section = None
    return "".join(lines)


def write_outputs(result: dict[str, Any], robot_file: str | None, out_dir: Path) -> list[Path]:
    """calibration.json, the calibrated robot.toml, calibration.md and its plots."""
    from controller.robot import default_robot_path

    out_dir.mkdir(parents=True, exist_ok=True)
    src = Path(robot_file) if robot_file else default_robot_path()
    text = calibrated_text(src.read_text(encoding="utf-8"), result["fitted"], str(src))
    Robot.from_dict(tomllib.loads(text), source=str(out_dir / "robot.toml"))  # it must load
    files = [out_dir / "calibration.json", out_dir / "robot.toml"]
    files[0].write_text(json.dumps({k: v for k, v in result.items() if not k.startswith("_")}, indent=1),
                        encoding="utf-8")
    files[1].write_text(text, encoding="utf-8")
    bench = out_dir / "bench.toml"  # the check: robot-hil run SCENARIO --bench DIR/bench.toml
    bench.write_text('# the plant FMU with the calibrated robot file (robot-hil calibrate)\nrobot = "robot.toml"\n'
                     '[backend]\nname = "fmu"\n', encoding="utf-8")
    files.append(bench)
    p, x = result["_problem"]
    files += _plots(p, x, out_dir)
    lines = ["# Calibration", "", f"Residual (RMS, normalised FRF difference): {result['residual_initial']:.4g} -> "
             f"{result['residual']:.4g}", "", "| parameter | initial | fitted | std |", "|---|---|---|---|"]
    for n in result["fitted"]:
        lines.append(f"| {n} | {result['initial'][n]:.6g} | {result['fitted'][n]:.6g} | {result['std'][n]:.3g} |")
    if result["flags"]:
        lines += ["", "Flags: " + "; ".join(result["flags"])]
    lines += ["", f"Method: {result['method']}.", ""] + [f"![{f.stem}]({f.name})" for f in files[3:]]
    md = out_dir / "calibration.md"
    md.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return files + [md]


def _plots(p: Problem, x: np.ndarray, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    before, after = p.simulate([np.ones_like(x), x], "serial")
    files = []
    for k, win in enumerate(p.windows):
        m = None
        fig, ax = plt.subplots(2, 1, figsize=(8, 7))
        for label, acc, st in (("model before", before[k], "b--"), ("model after", after[k], "r-"),
                               ("measured", win["accel"], "k:")):
            h = p._frf(win["table"], acc, win["band"])
            m = p.f_hz[(p.f_hz >= win["band"][0]) & (p.f_hz <= win["band"][1])]
            ax[0].semilogy(m, np.sqrt((np.abs(h) ** 2).sum(axis=0)), st, lw=0.8, label=label)
            t = np.arange(acc.shape[1]) * p.period_s
            ax[1].plot(t, acc[2] - acc[2].mean(), st, lw=0.6, label=label)
        ax[0].set_xlabel("frequency [Hz]")
        ax[0].set_ylabel("|H| (x, y, z) [(m/s²)/rad]")
        ax[0].legend()
        ax[1].set_xlabel("time in window [s]")
        ax[1].set_ylabel("tool accel z [m/s²]")
        ax[0].set_title(f"joint {win['joint']} excitation: measured vs model")
        fig.tight_layout()
        f = out_dir / f"calibration_joint{win['joint']}.png"
        fig.savefig(f, dpi=90)
        plt.close(fig)
        files.append(f)
    return files


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="robot-hil calibrate", description="fit robot-file parameters to a recording")
    ap.add_argument("--measured", required=True, help="the measured recording (MF4; CSV/MF4 with --mapping)")
    ap.add_argument("--robot", help="robot file to start from (default: the shipped ER3A-C60)")
    ap.add_argument("--fit", action="append", required=True, metavar="NAME",
                    help="parameter to fit, e.g. dynamics.joint_stiffness_Nm_rad.j2 (repeat for more)")
    ap.add_argument("--out", default="hil-out/calibrate", help="output folder (default hil-out/calibrate)")
    ap.add_argument("--mapping", help="column mapping TOML of an external logger file (hil.measurement_import)")
    ap.add_argument("--serial", action="store_true", help="candidate runs in this process")
    ap.add_argument("--workers", type=int, help="worker processes (default: the CPU count)")
    ap.add_argument("--dask", metavar="ADDRESS", help="candidate runs on a Dask scheduler (tcp://host:8786)")
    ap.add_argument("--max-evals", type=int, default=20, help="most residual evaluations of the fit (default 20)")
    a = ap.parse_args(argv)
    for n in a.fit:
        parse_fit_name(n)  # unknown keys: refused before anything is read or run
    from hil.identify import load_any

    rec = load_any(a.measured, a.mapping)
    mode = "dask" if a.dask else ("serial" if a.serial else "processes")
    res = calibrate(rec, a.robot, a.fit, mode=mode, workers=a.workers, dask=a.dask, max_nfev=a.max_evals)
    files = write_outputs(res, a.robot, Path(a.out))
    for n, v in res["fitted"].items():
        print(f"{n}: {res['initial'][n]:.6g} -> {v:.6g} (std {res['std'][n]:.3g})")
    for fl in res["flags"]:
        print(f"flag: {fl}")
    print(f"wrote {', '.join(str(f) for f in files)}", file=sys.stderr)
    return 0


__all__ = ["calibrate", "calibrated_text", "parse_fit_name", "replay_window", "CalibrationError", "main"]
