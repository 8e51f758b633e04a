"""The ``robot-hil`` command line.

Every error robot-hil raises on purpose (:class:`controller.errors.RobotHilError`) ends a
command with one line ``robot-hil: error: <message>`` and its ``exit_code``: 2 for a user
mistake (:class:`~controller.errors.UserError`: bad file, flag, number, unreachable target)
and for a bench that could not start, 1 for a failure at run time; never a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from importlib import metadata
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from controller.errors import RobotHilError, UserError

__all__ = ["UserError", "build_parser", "main"]


def _version() -> str:
    try:
        return metadata.version("robot-hil")
    except metadata.PackageNotFoundError:  # running from a source tree
        return "0+unknown"


def _load_robot(path: str | None):
    from controller.robot import Robot, default_robot

    return default_robot() if path is None else Robot.load(Path(path))


def _finite(values: Sequence[float], what: str) -> list[float]:
    vals = [float(v) for v in values]
    if not all(math.isfinite(v) for v in vals):
        raise UserError(f"{what} must be finite numbers, got {' '.join(map(str, vals))}")
    return vals


def _angles(values: Sequence[float], deg: bool) -> list[float]:
    return [math.radians(v) if deg else v for v in _finite(values, "angles")]


def _fmt_angles(q: Sequence[float], deg: bool) -> str:
    unit = "deg" if deg else "rad"
    return " ".join(f"{(math.degrees(x) if deg else x):10.5f}" for x in q) + f"  [{unit}]"


def _fmt_pose(t: np.ndarray, deg: bool) -> str:
    from controller.kinematics import matrix_to_rpy

    rpy = matrix_to_rpy(t[:3, :3])
    unit = "deg" if deg else "rad"
    rows = [f"  [{r[0]: .6f} {r[1]: .6f} {r[2]: .6f} {r[3]: .6f}]" for r in t]
    return ("position  x y z [m]     : " + " ".join(f"{v: .6f}" for v in t[:3, 3]) + "\n"
            + f"rpy  roll pitch yaw [{unit}]: "
            + " ".join(f"{(math.degrees(v) if deg else v): .6f}" for v in rpy) + "\n"
            + "pose (world -> tool):\n" + "\n".join(rows))


def cmd_kin_fk(args: argparse.Namespace) -> int:
    from controller.kinematics import fk

    robot = _load_robot(args.robot)
    q = _angles(args.q, args.deg)
    print(f"robot: {robot.name}")
    print("q: " + _fmt_angles(q, args.deg))
    if not robot.within_limits(np.array(q)):
        print("warning: q is outside the joint limits")
    print(_fmt_pose(fk(robot, q), args.deg))
    return 0


def cmd_kin_ik(args: argparse.Namespace) -> int:
    from controller.kinematics import fk, ik, ik_all, limits_equivalent, pose_error, pose_from_xyz_rpy

    robot = _load_robot(args.robot)
    rpy = _angles(args.rpy, args.deg)
    pose = pose_from_xyz_rpy(_finite(args.xyz, "X Y Z"), rpy)
    sols = ik_all(robot, pose)
    print(f"robot: {robot.name}")
    if not sols:
        print("unreachable: the pose is outside the workspace")
        return 1
    near = robot.home if args.near is None else np.array(_angles(args.near, args.deg))
    best = ik(robot, pose, near)
    print(f"{len(sols)} solution(s); '*' within joint limits (possibly as a 2·pi equivalent), "
          f"'>' the one nearest {'home' if args.near is None else 'NEAR'}  ({best.status.value})")
    for s in sols:
        inside = limits_equivalent(list(s), list(near), robot.joint_limits)
        mark = "*" if inside is not None else " "
        chosen = ">" if np.allclose(np.angle(np.exp(1j * (s - best.q))), 0, atol=1e-9) else " "
        dp, dr = pose_error(fk(robot, s), pose)
        print(f"{chosen}{mark} {_fmt_angles(s, args.deg)}   err {dp:.1e} m {dr:.1e} rad")
    return 0


def _bench_config(args: argparse.Namespace):
    from hil.bench_config import BenchConfig, load_bench, override

    cfg = load_bench(args.bench) if args.bench else BenchConfig()
    return override(cfg, robot=getattr(args, "robot", None) or None,
                    backend=getattr(args, "backend", None) or None,
                    realtime=True if getattr(args, "realtime", False) else None,
                    trace=getattr(args, "trace", None) or None, live=_live(args, cfg))


def _live(args: argparse.Namespace, cfg=None):
    """The live settings of ``--live [HOST:]PORT``, ``--live-rate``, ``--live-pace`` (None: off)."""
    from dataclasses import replace

    from hil.live.config import free_port, parse_live

    text = getattr(args, "live", None)
    base = getattr(cfg, "live", None)
    if text is None and base is None:
        return None
    live = parse_live(text) if text is not None else base
    if getattr(args, "live_rate", None) is not None:
        live = replace(live, rate_hz=args.live_rate)
    if getattr(args, "live_pace", None) is not None:
        live = replace(live, pace=args.live_pace)
    if live.port_file is None:
        live = replace(live, port_file=str(Path(args.out) / "live.json"))
    # one port for the whole command (the demo runs a bench per move): a client stays connected
    if live.port == 0:
        live = replace(live, port=free_port(live.host))
    if live.param_port == 0:
        live = replace(live, param_port=free_port())
    return live


def cmd_demo(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from hil.demo import DemoConfig, DemoError, run_demo

    demo = DemoConfig()
    if args.settle is not None:
        if not args.settle > 0:
            raise UserError("--settle must be > 0 s")
        demo = replace(demo, settle_s=args.settle, pre_settle_s=min(demo.pre_settle_s, args.settle))
    try:
        run_demo(Path(args.out), _bench_config(args), demo, progress=not args.no_progress)
    except DemoError as exc:
        print(f"robot-hil demo: FAILED: {exc}", file=sys.stderr)
        return 1
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from hil.scenario import (ScenarioResult, ScenarioRunner, StepResult, load_scenario, write_junit,
                              write_summary)

    scenarios = [load_scenario(path) for path in args.scenario]  # all checked before the first runs
    results, broken = [], False
    for sc in scenarios:
        out = Path(args.out) / sc.name
        cfg = None
        if args.bench or args.backend or args.trace or args.live is not None:
            from hil.bench_config import load_bench, override

            base = load_bench(args.bench) if args.bench else sc.bench
            cfg = override(base, backend=args.backend or None, trace=args.trace or None,
                           live=_live(args, base))
        try:
            res = ScenarioRunner(sc, out_dir=out, bench_config=cfg).run()
        except RobotHilError as exc:
            # it could not start: an error entry (JUnit too), and the other scenarios still run
            print(f"robot-hil: error: scenario '{sc.name}': {exc}", file=sys.stderr)
            broken = True
            res = ScenarioResult(sc.name, sc.path, [StepResult(0, "start", "scenario start", error=str(exc))],
                                 [], {}, 0.0)
            results.append(res)
            continue
        write_summary(res, out / "summary.md")
        print(f"  results: {out / 'summary.md'}")
        results.append(res)
    if args.junit:
        print(f"  JUnit: {write_junit(results, Path(args.junit))}")
    if broken:
        return 2
    return 0 if all(r.ok for r in results) else 1


def cmd_plant(args: argparse.Namespace) -> int:
    from plant_fmu.build import main as build_main

    return build_main(args.rest)


def cmd_study(args: argparse.Namespace) -> int:
    from hil.study import main as study_main

    return study_main(args.rest)


def cmd_identify(args: argparse.Namespace) -> int:  # hook (issue 21): hil.identify
    from hil.identify import main as identify_main

    return identify_main(args.rest)


def cmd_calibrate(args: argparse.Namespace) -> int:  # hook (issue 21): hil.calibrate
    from hil.calibrate import main as calibrate_main

    return calibrate_main(args.rest)


def cmd_cabinet(args: argparse.Namespace) -> int:
    from hil.emulator.virtual_cabinet import main as cabinet_main

    return cabinet_main(args.rest)


def cmd_param(args: argparse.Namespace) -> int:
    from hil.param_server import main as param_main

    return param_main(args.rest)


def cmd_replay(args: argparse.Namespace) -> int:
    from hil.live.replay import main as replay_main

    return replay_main(args.rest)


def _add_live_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--live", nargs="?", const="", metavar="[HOST:]PORT",
                   help="serve the run live to Foxglove (ws://127.0.0.1, a free port unless given) "
                   "and its parameters to 'robot-hil param'")
    p.add_argument("--live-rate", type=float, metavar="HZ", help="live publish rate per signal group (default 100)")
    p.add_argument("--live-pace", choices=("realtime", "free"),
                   help="virtual time with --live: paced to real time (default) or free-running")


def cmd_canhub(args: argparse.Namespace) -> int:
    from hil.transport.canhub import main as hub_main

    return hub_main(args.rest)


def cmd_signals(args: argparse.Namespace) -> int:
    from hil.bench import Bench
    from hil.bench_config import BenchConfig, load_bench, override

    cfg = load_bench(args.bench) if args.bench else BenchConfig()
    cfg = override(cfg, backend=args.backend)
    bench = Bench(cfg)  # not opened: the backend only names its monitor signals
    print(f"# signals of the bench ({cfg.source}, backend '{cfg.backend}'): "
          f"{len(bench.registry)} columns; recorded by default: all")
    print(bench.registry.describe())
    return 0


def cmd_convert(args: argparse.Namespace) -> int:
    from hil.recording.convert import convert

    src = Path(args.recording)
    if not src.is_file():
        raise UserError(f"convert: no such recording {src}")
    for f in convert(src, args.to, args.out):
        print(f)
    return 0


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, handled like Ctrl-C (the bench stops the motion, disables the drives
    and finalises the recording); exit code 128 + the signal number."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"signal {signum}")
        self.signum = signum


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated(signum)


def _install_signal_handlers() -> None:
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None:
            signal.signal(sig, _raise_terminated)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="robot-hil", description="Open HIL bench for robot motion control")
    p.add_argument("--version", action="version", version=f"robot-hil {_version()}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    kin = sub.add_parser("kin", help="forward / inverse kinematics of the robot file")
    ksub = kin.add_subparsers(dest="kin_command", metavar="{fk,ik}", required=True)
    fkp = ksub.add_parser("fk", help="pose of the tool at joint angles Q1..Q6")
    fkp.add_argument("q", nargs=6, type=float, metavar="Q", help="joint angles (rad, or deg with --deg)")
    fkp.add_argument("--deg", action="store_true", help="angles in degrees")
    fkp.add_argument("--robot", metavar="FILE", help="robot TOML file (default: ER3A-C60)")
    fkp.set_defaults(func=cmd_kin_fk)
    ikp = ksub.add_parser("ik", help="all joint solutions for a pose X Y Z RX RY RZ",
                          description="Pose: position in metres, orientation as fixed-axis "
                          "roll-pitch-yaw R = Rz(RZ)·Ry(RY)·Rx(RX).")
    ikp.add_argument("xyz", nargs=3, type=float, metavar="X", help="position (m)")
    ikp.add_argument("rpy", nargs=3, type=float, metavar="R", help="roll pitch yaw (rad, or deg with --deg)")
    ikp.add_argument("--deg", action="store_true", help="angles in degrees")
    ikp.add_argument("--near", nargs=6, type=float, metavar="Q", help="pick the solution nearest these joints")
    ikp.add_argument("--robot", metavar="FILE", help="robot TOML file (default: ER3A-C60)")
    ikp.set_defaults(func=cmd_kin_ik)

    demo = sub.add_parser("demo", help="the paper's T- vs S-curve experiment (virtual time, no hardware)")
    demo.add_argument("--out", default="hil-out/demo", metavar="DIR", help="output folder (default: %(default)s)")
    demo.add_argument("--realtime", action="store_true", help="pace the loop at its period (default: the bench file's realtime key, virtual time unless it says true)")
    demo.add_argument("--backend", metavar="NAME", help="backend name (default: fmu, or the bench file's)")
    demo.add_argument("--bench", metavar="FILE", help="bench TOML file (robot, backend, period, gains)")
    demo.add_argument("--robot", metavar="FILE", help="robot TOML file (default: ER3A-C60)")
    demo.add_argument("--settle", type=float, metavar="S", help="settling time recorded after each move (s)")
    demo.add_argument("--no-progress", action="store_true", help="print steps instead of a progress bar")
    demo.add_argument("--trace", metavar="FILE", help="CAN trace of the run (.blf or .asc; CAN backends)")
    _add_live_flags(demo)
    demo.set_defaults(func=cmd_demo)

    run = sub.add_parser("run", help="run TOML acceptance scenarios (steps, expectations, faults)")
    run.add_argument("scenario", nargs="+", metavar="SCENARIO.toml")
    run.add_argument("--junit", metavar="FILE", help="write JUnit XML results")
    run.add_argument("--out", default="hil-out/run", metavar="DIR", help="recordings and summaries (default: %(default)s)")
    run.add_argument("--backend", metavar="NAME", help="run on this backend instead of the scenario's")
    run.add_argument("--bench", metavar="FILE", help="run on this bench file instead of the scenario's bench")
    run.add_argument("--trace", metavar="FILE", help="CAN trace of the run (.blf or .asc; CAN backends)")
    _add_live_flags(run)
    run.set_defaults(func=cmd_run)

    par = sub.add_parser("param", help="parameters of a running bench: 'robot-hil param list|get|set'",
                         add_help=False)
    par.add_argument("rest", nargs=argparse.REMAINDER)
    par.set_defaults(func=cmd_param)

    rep = sub.add_parser("replay", help="replay a recorded MF4 into Foxglove (--live) or export it to MCAP",
                         add_help=False)
    rep.add_argument("rest", nargs=argparse.REMAINDER)
    rep.set_defaults(func=cmd_replay)

    sg = sub.add_parser("signals", help="list the bench's signal names (recordings, captures, "
                        "scenario expectations)")
    sg.add_argument("--bench", metavar="FILE", help="bench TOML file (default: the FMU bench)")
    sg.add_argument("--backend", metavar="NAME", help="backend name (default: the bench file's)")
    sg.set_defaults(func=cmd_signals)

    cv = sub.add_parser("convert", help="export an MF4 recording: 'robot-hil convert REC.mf4 --to csv|npz'")
    cv.add_argument("recording", metavar="REC.mf4")
    cv.add_argument("--to", required=True, choices=("csv", "npz"), help="export format")
    cv.add_argument("--out", metavar="PATH", help="output path without extension (default: beside the file)")
    cv.set_defaults(func=cmd_convert)

    plant = sub.add_parser("plant", help="the plant FMU: 'robot-hil plant build [--out DIR]'")
    plant.add_argument("rest", nargs=argparse.REMAINDER)
    plant.set_defaults(func=cmd_plant)

    st = sub.add_parser("study", help="vibration study: jerk-time sweep vs the sinc law, time-matched "
                        "control, spread, input shaping (parallel, or on Dask)", add_help=False)
    st.add_argument("rest", nargs=argparse.REMAINDER)
    st.set_defaults(func=cmd_study)

    cab = sub.add_parser("cabinet", help="run the virtual servo cabinet (CANopen drives + RS232 + plant FMU)",
                         add_help=False)
    cab.add_argument("rest", nargs=argparse.REMAINDER)
    cab.set_defaults(func=cmd_cabinet)

    for name, fn, text in (("identify", cmd_identify, "FRFs and modes of a recording's excitations"),
                           ("calibrate", cmd_calibrate, "fit robot-file parameters to a measured recording")):
        ip = sub.add_parser(name, help=text, add_help=False)  # hook (issue 21)
        ip.add_argument("rest", nargs=argparse.REMAINDER)
        ip.set_defaults(func=fn)

    hub = sub.add_parser("canhub", help="loopback CAN hub speaking the socketcand protocol (127.0.0.1)",
                         add_help=False)
    hub.add_argument("rest", nargs=argparse.REMAINDER)
    hub.set_defaults(func=cmd_canhub)
    return p


#: sub-commands that parse their own arguments (argparse's REMAINDER misses a leading option)
_PASS_THROUGH = {"plant": cmd_plant, "cabinet": cmd_cabinet, "canhub": cmd_canhub, "study": cmd_study,
                 "param": cmd_param, "replay": cmd_replay,
                 "identify": cmd_identify, "calibrate": cmd_calibrate}  # hook (issue 21)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if argv and argv[0] in _PASS_THROUGH:
        args = argparse.Namespace(func=_PASS_THROUGH[argv[0]], rest=argv[1:])
    else:
        args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 0
    _install_signal_handlers()
    try:
        return func(args)
    except Terminated as exc:
        print(f"robot-hil: stopped by signal {exc.signum} (motion stopped, drives disabled, "
              "files closed)", file=sys.stderr)
        return 128 + exc.signum
    except RobotHilError as exc:  # before OSError: a hub error is both
        print(f"robot-hil: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:  # an output path that cannot be written (not a directory, no permission)
        where = f" {exc.filename}" if exc.filename else ""
        print(f"robot-hil: error: cannot write{where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("robot-hil: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
