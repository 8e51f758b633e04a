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
