"""The robot file: the shipped default and every class of bad input."""

import math
import tomllib

import numpy as np
import pytest

from controller.robot import Robot, RobotFileError, default_robot, default_robot_path


def _data():
    return tomllib.loads(default_robot_path().read_text())


def test_default_robot_matches_robot_md(robot):
    assert robot.mdh.shape == (6, 4)
    # docs/ROBOT.md, mm -> m, and the paper's alpha pair
    np.testing.assert_allclose(robot.mdh[:, 0], [0, 0.05, 0.27, 0.07, 0, 0])
    np.testing.assert_allclose(robot.mdh[:, 2], [0.3215, 0, 0, 0.299, 0, 0.0785])
    np.testing.assert_allclose(np.degrees(robot.mdh[:, 1]), [0, 90, 0, 90, 90, -90])
    np.testing.assert_allclose(np.degrees(robot.mdh[:, 3]), [0, 90, 0, 0, 0, 0])
    assert robot.joint_limits.shape == (6, 2)
    np.testing.assert_allclose(np.degrees(robot.joint_limits[5]), [-360, 360])
    np.testing.assert_allclose(np.degrees(robot.max_joint_speed), [400, 300, 520, 500, 530, 840])
    np.testing.assert_allclose(robot.reducer_ratio, [81, 101, 81, 60, 60, 50])
    np.testing.assert_allclose(robot.motor_max_speed_rad_s, 6000 * 2 * math.pi / 60)
    assert robot.abs_single_turn_bits == 17 and robot.abs_multi_turn_bits == 16
    assert robot.incremental_counts_per_rev == 10000 and robot.incremental_counter_bits == 32
    assert robot.da_bits == 16 and robot.da_full_scale_V == 10.0
    assert robot.within_limits(robot.home)
    np.testing.assert_array_equal(robot.base, np.eye(4))


def test_arrays_are_read_only(robot):
    with pytest.raises(ValueError):
        robot.mdh[0, 0] = 1.0


def test_load_round_trip(tmp_path):
    p = tmp_path / "r.toml"
    p.write_text(default_robot_path().read_text())
    r = Robot.load(p)
    np.testing.assert_array_equal(r.mdh, default_robot().mdh)
    assert r.source == str(p)


def _expect_error(tmp_path, mutate, *fragments):
    data = _data()
    mutate(data)
    import json

    # write back as TOML by hand (values are plain lists/numbers/strings)
    def dump(d, prefix=""):
        lines, tables = [], []
        for k, v in d.items():
            if isinstance(v, dict):
                tables.append((k, v))
            else:
                lines.append(f"{k} = {json.dumps(v)}")
        out = "\n".join(lines) + "\n"
        for k, v in tables:
            out += f"\n[{prefix}{k}]\n" + dump(v, prefix=f"{prefix}{k}.")
        return out

    p = tmp_path / "bad.toml"
    p.write_text(dump(data))
    with pytest.raises(RobotFileError) as exc:
        Robot.load(p)
    msg = str(exc.value)
    assert str(p) in msg
    for f in fragments:
        assert f in msg, msg


def test_missing_key(tmp_path):
    _expect_error(tmp_path, lambda d: d["kinematics"].pop("d_m"), "kinematics.d_m", "missing")


def test_missing_table(tmp_path):
    _expect_error(tmp_path, lambda d: d.pop("joints"), "joints", "missing table")


def test_wrong_length(tmp_path):
    _expect_error(tmp_path, lambda d: d["joints"].__setitem__("home_deg", [0, 0, 0]),
                  "joints.home_deg", "wrong length")


def test_not_a_number(tmp_path):
    _expect_error(tmp_path, lambda d: d["drives"]["reducer_ratio"].__setitem__(2, "81"),
                  "drives.reducer_ratio", "not a number")


def test_lower_not_below_upper(tmp_path):
    _expect_error(tmp_path, lambda d: d["joints"]["lower_deg"].__setitem__(1, 90.0),
                  "joints.lower_deg", "joint 2")


def test_unknown_key_suggests(tmp_path):
    _expect_error(tmp_path, lambda d: d["drives"].__setitem__("da_bitz", 16),
                  "drives.da_bitz", "unknown key", "da_bits")


def test_unknown_table(tmp_path):
    _expect_error(tmp_path, lambda d: d.__setitem__("kinematic", {}), "kinematic", "unknown key")


def test_non_orthonormal_tool(tmp_path):
    _expect_error(tmp_path, lambda d: d["tool"].__setitem__("rotation", [[1, 0, 0], [0, 1, 0.1], [0, 0, 1]]),
                  "tool.rotation", "orthonormal")


def test_reflection_tool_rejected(tmp_path):
    _expect_error(tmp_path, lambda d: d["tool"].__setitem__("rotation", [[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
                  "tool.rotation")


def test_home_outside_limits(tmp_path):
    _expect_error(tmp_path, lambda d: d["joints"]["home_deg"].__setitem__(1, 100.0), "joints.home_deg")


def test_integer_key(tmp_path):
    _expect_error(tmp_path, lambda d: d["drives"].__setitem__("da_bits", 15.5), "drives.da_bits", "integer")


def test_bad_toml_syntax(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("name = \n")
    with pytest.raises(RobotFileError, match="not valid TOML"):
        Robot.load(p)


def test_missing_file(tmp_path):
    with pytest.raises(RobotFileError, match="cannot read"):
        Robot.load(tmp_path / "nope.toml")


@pytest.mark.parametrize("key,value", [("da_bits", 1), ("da_bits", 40), ("abs_single_turn_bits", 0),
                                       ("incremental_counter_bits", 8), ("incremental_counts_per_rev", 2)])
def test_integer_drive_keys_out_of_hardware_range(tmp_path, key, value):
    _expect_error(tmp_path, lambda d: d["drives"].__setitem__(key, value), f"drives.{key}", "must be an integer in")


def test_multi_turn_counter_too_short_for_the_joint_range(tmp_path):
    # joint 6: ±360° × 50 = ±50 motor turns, the most of the six; 6 bits count ±32: positions alias
    _expect_error(tmp_path, lambda d: d["drives"].__setitem__("abs_multi_turn_bits", 6),
                  "drives.abs_multi_turn_bits", "joint 6", "±50.0", "alias")
    text = default_robot_path().read_text()
    assert "abs_multi_turn_bits = 16" in text
    p = tmp_path / "ok.toml"
    p.write_text(text.replace("abs_multi_turn_bits = 16", "abs_multi_turn_bits = 7"))  # ±64 turns: enough
    assert Robot.load(p).abs_multi_turn_bits == 7
