"""The command line: kinematics commands and clean errors for user mistakes."""

import subprocess
import sys

import numpy as np
import pytest

from controller.kinematics import fk
from hil.cli import main


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert "robot-hil" in capsys.readouterr().out


def test_kin_fk_prints_pose(robot, capsys):
    assert main(["kin", "fk", "0", "0", "0", "0", "90", "0", "--deg"]) == 0
    out = capsys.readouterr().out
    x, y, z = fk(robot, np.radians([0, 0, 0, 0, 90, 0]))[:3, 3]
    assert f"{x: .6f} {y: .6f} {z: .6f}" in out


def test_kin_ik_lists_solutions_and_marks_home(capsys):
    assert main(["kin", "ik", "0.349", "0", "0.583", "180", "0", "0", "--deg"]) == 0
    out = capsys.readouterr().out
    assert "8 solution(s)" in out
    chosen = [ln for ln in out.splitlines() if ln.startswith(">")]
    assert len(chosen) == 1 and "90.00000" in chosen[0]


def test_kin_ik_unreachable_exit_1(capsys):
    assert main(["kin", "ik", "3", "0", "0", "0", "0", "0"]) == 1
    assert "unreachable" in capsys.readouterr().out


def test_bad_robot_file_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[kinematics]\na_m = [0, 0]\n")
    r = subprocess.run([sys.executable, "-m", "hil.cli", "kin", "fk", "0", "0", "0", "0", "0", "0",
                        "--robot", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert str(bad) in r.stderr and "kinematics.a_m" in r.stderr



@pytest.mark.parametrize("argv, fragment", [
    (["kin", "fk", "0", "0", "nan", "0", "0", "0"], "must be finite"),
    (["kin", "ik", "0.3", "0", "0.5", "inf", "0", "0"], "must be finite"),
    (["kin", "ik", "0.3", "0", "nan", "0", "0", "0"], "X Y Z must be finite"),
])
def test_non_finite_numbers_refused_in_one_line(argv, fragment, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err


def test_unwritable_output_and_non_utf8_robot_file_in_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["demo", "--out", str(blocker / "sub"), "--no-progress"]) == 2
    assert "cannot write" in capsys.readouterr().err
    bad = tmp_path / "robot.toml"
    bad.write_bytes(b"name = '\xff\xfe'\n")
    assert main(["kin", "fk", "0", "0", "0", "0", "0", "0", "--robot", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "not a UTF-8 text file" in err and str(bad) in err


def test_robot_geometry_without_closed_form_ik_is_one_line(tmp_path, capsys):
    from importlib.resources import files

    text = (files("controller.robots") / "er3a_c60.toml").read_text()
    text2 = text.replace("alpha_deg = [0.0, 90.0, 0.0, 90.0", "alpha_deg = [0.0, 90.0, 10.0, 90.0")
    assert text2 != text
    p = tmp_path / "odd.toml"
    p.write_text(text2)
    assert main(["kin", "ik", "0.4", "0", "0.5", "3.14159", "0", "0", "--robot", str(p)]) == 2
    err = capsys.readouterr().err
    assert "robot-hil: error:" in err and "Traceback" not in err


# ---------------------------------------------------------------------------- broken-file matrix
def _robot_text() -> str:
    from importlib.resources import files

    return (files("controller.robots") / "er3a_c60.toml").read_text()


_FILES = {
    "non_utf8": b"name = '\xff\xfe'\n",
    "not_toml": "x = [\n",
    "bench_types": "period_s = 'fast'\n",
    "bench_unknown": "periodd_s = 0.001\n",
    "bench_port_map_types": "[backend]\nname = 'fmu'\nport_map = '{dir}/ports_types.toml'\n",
    "bench_port_map_not_toml": "[backend]\nname = 'fmu'\nport_map = '{dir}/not_toml.toml'\n",
    "bench_plant_parameter": "[backend]\nname = 'fmu'\n[backend.parameters]\npayload_kgg = 3.0\n",
    "ports_types": "[inputs]\n'drive1.command_V' = 3\n",
    "scenario_unknown": "[[steps]]\ndo = 'enable'\nspeed = 3\n",
    "scenario_types": "[[steps]]\ndo = 'wait'\nseconds = 'x'\n",
    "scenario_ok": "[[steps]]\ndo = 'enable'\n",
    "robot_types": "name = 'x'\n[kinematics]\na_m = [0, 0]\n",
    "robot_absolute": None,  # the default robot with a 2-bit multi-turn counter: aliased absolute reading
    "grid_types": "[grid]\nftj = 5\n",
    "grid_unknown": "[grd]\nftj = [1.0]\n",
}
_Q = ["0", "0", "0", "0", "0", "0"]
_POSE = ["0.3", "0", "0.5", "3.1", "0", "0"]
_STUDY = ["--serial", "--no-progress", "--out", "{dir}/study"]

# (command line, the file it names, a fragment of the message)
MATRIX = [
    (["demo", "--bench", "{non_utf8}"], "non_utf8", "not a UTF-8 text file"),
    (["demo", "--bench", "{not_toml}"], "not_toml", "not valid TOML"),
    (["demo", "--bench", "{bench_types}"], "bench_types", "key 'period_s'"),
    (["demo", "--bench", "{bench_unknown}"], "bench_unknown", "did you mean 'period_s'"),
    (["demo", "--bench", "{dir}/missing.toml"], "missing", "cannot read bench file"),
    (["demo", "--bench", "{bench_port_map_types}"], "ports_types", "must map to a variable name"),
    (["demo", "--bench", "{bench_port_map_not_toml}"], "not_toml", "not valid TOML"),
    (["demo", "--bench", "{bench_plant_parameter}"], None, "unknown override 'payload_kgg'"),
    (["demo", "--robot", "{non_utf8}"], "non_utf8", "not a UTF-8 text file"),
    (["demo", "--robot", "{robot_types}"], "robot_types", "kinematics.a_m"),
    (["demo", "--robot", "{robot_absolute}"], "robot_absolute", "would alias"),
    (["run", "{non_utf8}"], "non_utf8", "not a UTF-8 text file"),
    (["run", "{not_toml}"], "not_toml", "not valid TOML"),
    (["run", "{scenario_unknown}"], "scenario_unknown", "steps[0].speed"),
    (["run", "{scenario_types}"], "scenario_types", "steps[0].seconds"),
    (["run", "{scenario_ok}", "--bench", "{bench_types}"], "bench_types", "key 'period_s'"),
    (["run", "{scenario_ok}", "--bench", "{non_utf8}"], "non_utf8", "not a UTF-8 text file"),
    (["kin", "fk", *_Q, "--robot", "{non_utf8}"], "non_utf8", "not a UTF-8 text file"),
    (["kin", "fk", *_Q, "--robot", "{not_toml}"], "not_toml", "not valid TOML"),
    (["kin", "ik", *_POSE, "--robot", "{robot_types}"], "robot_types", "kinematics.a_m"),
    (["kin", "ik", *_POSE, "--robot", "{non_utf8}"], "non_utf8", "not a UTF-8 text file"),
    (["study", "--grid", "{non_utf8}", *_STUDY], "non_utf8", "not a UTF-8 text file"),
    (["study", "--grid", "{not_toml}", *_STUDY], "not_toml", "not valid TOML"),
    (["study", "--grid", "{grid_types}", *_STUDY], "grid_types", "grid.ftj"),
    (["study", "--grid", "{grid_unknown}", *_STUDY], "grid_unknown", "unknown table 'grd'"),
    (["study", "--bench", "{bench_types}", *_STUDY], "bench_types", "key 'period_s'"),
    (["cabinet", "--bench", "{bench_unknown}"], "bench_unknown", "did you mean 'period_s'"),
    (["cabinet", "--bench", "{non_utf8}"], "non_utf8", "not a UTF-8 text file"),
    (["param", "--live-file", "{not_toml}", "list"], "not_toml", "not a live.json"),
    (["replay", "{not_toml}", "--mcap", "{dir}/o.mcap"], "not_toml", "not an MF4 recording"),
    (["plant", "build", "--src", "{dir}/no_such_source", "--out", "{dir}/fmu"], "no_such_source", "does not exist"),
    (["signals", "--bench", "{bench_unknown}"], "bench_unknown", "did you mean 'period_s'"),
    (["signals", "--bench", "{non_utf8}"], "non_utf8", "not a UTF-8 text file"),
    (["convert", "{dir}/missing.mf4", "--to", "csv"], "missing", "no such recording"),
    (["identify", "{dir}/missing.mf4"], "missing", "no such recording"),
    (["identify", "{not_toml}"], "not_toml", "not an MF4 recording"),
    (["calibrate", "--measured", "{dir}/missing.mf4", "--fit", "dynamics.payload_kg"], "missing", "no such recording"),
    (["calibrate", "--measured", "{not_toml}", "--fit", "dynamics.payload_kgg"], None, "unknown key"),
]


#: a build that cannot start is a build error: 1, as ``robot-hil plant build`` documents
_RC = {"plant": 1}


def _matrix_files(d):
    paths = {"dir": str(d)}
    for name, body in _FILES.items():
        p = d / f"{name}.toml"
        if body is None:
            body = _robot_text().replace("abs_multi_turn_bits = 16", "abs_multi_turn_bits = 2")
        if isinstance(body, bytes):
            p.write_bytes(body)
        else:
            p.write_text(body.format(dir=d))
        paths[name] = str(p)
    return paths


def test_help_lists_every_command_of_the_matrix(capsys):
    import re

    assert main([]) == 0
    listed = set(re.findall(r"^    (\w+)(?: |$)", capsys.readouterr().out, flags=re.M))
    assert {"kin", "demo", "run"} <= listed
    assert listed - {"canhub"} == {argv[0] for argv, _, _ in MATRIX}  # canhub takes no file


@pytest.mark.parametrize("argv, names, fragment", MATRIX, ids=[f"{a[0]}-{n}" for a, n, _ in MATRIX])
def test_broken_file_is_one_clear_line(tmp_path, capsys, argv, names, fragment):
    paths = _matrix_files(tmp_path)
    args = [a.format(**paths) for a in argv]
    if args[0] == "demo":
        args += ["--out", str(tmp_path / "out"), "--no-progress"]
    rc = main(args)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == _RC.get(args[0], 2), err
    assert "Traceback" not in err and len(lines) == 1, err
    assert lines[0].startswith("robot-hil") and "error:" in lines[0] and fragment in lines[0], err
    if names is not None:
        assert f"{names}" in lines[0]
