"""Servo enable state machine, encoder feedback, P loop and DA output against hand truth."""

import math

import numpy as np
import pytest

from controller.da_output import DaOutput, code_to_volts
from controller.feedback import Feedback, FeedbackError, encode_absolute
from controller.frames import DriveStatus
from controller.position_loop import PositionLoop, PositionLoopConfig
from controller.servo_enable import AxisState, ServoEnable, ServoEnableConfig


# ------------------------------------------------------------------ servo enable
def _run(se, status, ticks=1):
    out = np.zeros(6, dtype=bool)
    for _ in range(ticks):
        se.step(status, out)
    return out


def test_enable_sequence_all_axes():
    se = ServoEnable(ServoEnableConfig(enable_timeout_ticks=5))
    out = _run(se, [DriveStatus.NOT_READY] * 6)
    assert not out.any() and se.states == [AxisState.NOT_READY] * 6
    _run(se, [DriveStatus.READY] * 6)
    assert se.states == [AxisState.READY] * 6
    se.request_enable()
    out = _run(se, [DriveStatus.READY] * 6)
    assert out.all() and se.states == [AxisState.ENABLING] * 6 and not se.all_enabled
    # five axes answer, one lags: not all enabled yet
    _run(se, [DriveStatus.ENABLED] * 5 + [DriveStatus.READY])
    assert not se.all_enabled
    _run(se, [DriveStatus.ENABLED] * 6)
    assert se.all_enabled


def test_enable_timeout_counted_in_ticks():
    se = ServoEnable(ServoEnableConfig(enable_timeout_ticks=7))
    _run(se, [DriveStatus.READY] * 6)
    se.request_enable()
    _run(se, [DriveStatus.READY] * 6)  # -> ENABLING
    _run(se, [DriveStatus.READY] * 6, ticks=7)
    assert se.states[0] is AxisState.ENABLING
    out = _run(se, [DriveStatus.READY] * 6)
    assert se.states == [AxisState.FAULT] * 6 and not out.any()
    assert "timeout" in se.fault_reason[0]


def test_drive_fault_then_reset():
    se = ServoEnable()
    _run(se, [DriveStatus.READY] * 6)
    se.request_enable()
    _run(se, [DriveStatus.ENABLED] * 6, ticks=2)
    assert se.all_enabled
    status = [DriveStatus.ENABLED] * 6
    status[2] = DriveStatus.FAULT_OVERSPEED
    out = _run(se, status)
    assert se.states[2] is AxisState.FAULT and not out[2] and out[0]
    assert "FAULT_OVERSPEED" in se.fault_reason[2]
    se.reset_faults()
    _run(se, [DriveStatus.ENABLED] * 2 + [DriveStatus.FAULT_OVERSPEED] + [DriveStatus.ENABLED] * 3)
    assert se.states[2] is AxisState.FAULT  # still faulted in the drive: no reset
    se.reset_faults()
    _run(se, [DriveStatus.READY] * 6)
    assert se.states[2] is AxisState.NOT_READY


def test_quick_stop_holds_then_drops_enable():
    se = ServoEnable(ServoEnableConfig(quick_stop_ticks=4))
    _run(se, [DriveStatus.READY] * 6)
    se.request_enable()
    _run(se, [DriveStatus.ENABLED] * 6, ticks=2)
    se.quick_stop()
    out = _run(se, [DriveStatus.ENABLED] * 6)
    assert se.states == [AxisState.QUICK_STOP] * 6 and out.all()
    out = _run(se, [DriveStatus.ENABLED] * 6, ticks=4)
    assert out.all()
    out = _run(se, [DriveStatus.ENABLED] * 6)
    assert se.states == [AxisState.READY] * 6 and not out.any()


def test_drive_dropping_enable_is_fault():
    se = ServoEnable()
    _run(se, [DriveStatus.READY] * 6)
    se.request_enable()
    _run(se, [DriveStatus.ENABLED] * 6, ticks=2)
    _run(se, [DriveStatus.READY] + [DriveStatus.ENABLED] * 5)
    assert se.states[0] is AxisState.FAULT


# ------------------------------------------------------------------ feedback
def test_feedback_absolute_then_incremental_across_wrap(robot):
    fb = Feedback(robot)
    with pytest.raises(FeedbackError, match="power on"):
        fb.step([0] * 6)
    q0 = np.radians([10, -20, 30, 40, -50, 60])
    motor0 = q0 * robot.reducer_ratio
    absolute = [encode_absolute(m, robot.abs_single_turn_bits) for m in motor0]
    start = [2**32 - 5000, 17, 2**31, 0, 2**32 - 1, 123456]  # arbitrary offsets, some near the wrap
    q = fb.power_on(absolute, start).copy()
    res = 2 * math.pi / 2**17 / robot.reducer_ratio
    assert np.all(np.abs(q - q0) <= res)
    # move each motor by +/- 3.3 turns through the counter wrap in small steps
    cpr = robot.incremental_counts_per_rev
    total = np.array([33000, -33000, 12345, -54321, 40000, -1])
    steps = 50
    for k in range(1, steps + 1):
        counts = [(s + (t * k) // steps) % 2**32 for s, t in zip(start, total)]
        q = fb.step(counts)
    expect = q0 + total * 2 * math.pi / cpr / robot.reducer_ratio
    assert np.all(np.abs(q - expect) <= res + 1e-12)


def test_feedback_rejects_bad_absolute(robot):
    from controller.frames import AbsolutePosition

    fb = Feedback(robot)
    bad = [AbsolutePosition(0, 0)] * 5 + [AbsolutePosition(0, 2**17)]
    with pytest.raises(FeedbackError, match="axis 6"):
        fb.power_on(bad, [0] * 6)
    assert not fb.ready


def test_encode_absolute_negative_angles():
    a = encode_absolute(-0.25 * 2 * math.pi, 17)
    assert a.multi_turn == -1 and a.single_turn == 3 * 2**15


# ------------------------------------------------------------------ P loop
def test_position_loop_p_and_feedforward(robot):
    pl = PositionLoop(robot, PositionLoopConfig(kp_1_s=(10.0,) * 6, velocity_feedforward=1.0))
    q = np.zeros(6)
    qs = np.full(6, 0.01)
    qd = np.full(6, 0.2)
    w = pl.step(qs, qd, q)
    np.testing.assert_allclose(w, robot.reducer_ratio * (10 * 0.01 + 0.2))
    assert not pl.following_fault


def test_position_loop_clamps_and_following_fault(robot):
    pl = PositionLoop(robot, PositionLoopConfig(following_error_limit_rad=(0.05,) * 6))
    q = np.zeros(6)
    qs = np.array([0, 0, 0.06, 0, 0, 0])
    w = pl.step(qs, np.zeros(6), q)
    assert pl.following_fault and pl.following_axis == 2
    assert abs(w[2]) <= robot.motor_max_speed_rad_s[2]


# ------------------------------------------------------------------ DA
def test_da_quantisation_and_saturation(robot):
    da = DaOutput(robot)
    wmax = robot.motor_max_speed_rad_s
    codes = np.zeros(6, dtype=np.int64)
    w = np.array([0.0, 0.5, -0.5, 1.0, 2.0, -3.0]) * wmax
    da.step(w, codes)
    assert list(codes) == [0, 16384, -16384, 32767, 32767, -32768]
    assert list(da.saturated_ticks) == [0, 0, 0, 0, 1, 1]
    volts = code_to_volts(codes, 16, 10.0)
    np.testing.assert_allclose(volts[:4], [0, 10 * 16384 / 32767, -10 * 16384 / 32767, 10.0])
    # random commands: round trip within half an LSB
    rng = np.random.default_rng(5)
    for _ in range(200):
        w = rng.uniform(-1, 1, 6) * wmax
        da.step(w, codes)
        back = code_to_volts(codes, 16, 10.0) / 10.0 * wmax
        assert np.all(np.abs(back - w) <= 0.5 * wmax / 32767 + 1e-9)
    assert np.all(da.max_quantisation_error <= 0.5 + 1e-12)


def test_da_non_finite_command_gives_zero_and_is_counted(robot):
    da = DaOutput(robot)
    codes = np.full(6, 77, dtype=np.int64)
    da.step(np.array([np.nan, np.inf, -np.inf, 0.0, 1.0, -1.0]), codes)
    assert list(codes[:3]) == [0, 0, 0] and codes[4] > 0 > codes[5]
    assert list(da.saturated_ticks) == [1, 1, 1, 0, 0, 0]


def test_controller_faults_on_nan_setpoint_and_never_drives_it():
    """A NaN reaching the P loop (here: the velocity setpoint) is a fault with zero DA output;
    a NaN joint-velocity command is refused before anything moves."""
    from hil.bench import Bench
    from hil.bench_config import BenchConfig
    from hil.steps import Enable, Wait
    from controller.motion import MotionError

    with Bench(BenchConfig()) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.02)]).ok
        with pytest.raises(MotionError, match="six finite"):
            b.controller.set_joint_velocity([np.nan] * 6)
        assert b.controller.idle
        b.controller.modes.qd_set[:] = np.nan  # bypassing the command check
        res = b.run([Wait(0.05)])
        assert not res.ok and "non-finite" in res.message
        da = np.column_stack([b.recorder.column(f"joint{i}.da_code") for i in range(1, 7)])
        k = b.controller.fault_tick
        assert not da[k:].any()


# ------------------------------------------------------------------ plain floats vs the numpy formula
def _awkward(rng, n, scale):
    """Random values with the awkward ones mixed in: NaN, ±inf, ±0, huge."""
    x = rng.uniform(-1, 1, (n, 6)) * scale
    special = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e300, -1e300])
    mask = rng.random((n, 6)) < 0.05
    x[mask] = rng.choice(special, mask.sum())
    return x


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # NaN/inf on purpose
def test_position_loop_bit_identical_to_the_numpy_formula(robot):
    """The per-joint plain-float loop gives exactly the docstring's formula in numpy (same IEEE
    operations in the same order), NaN and saturation included."""
    cfg = PositionLoopConfig(kp_1_s=(40.0, 35.0, 30.0, 50.0, 45.0, 20.0), velocity_feedforward=0.7,
                             following_error_limit_rad=(0.05,) * 6)
    pl = PositionLoop(robot, cfg)
    rng = np.random.default_rng(11)
    kp, lim = np.array(cfg.kp_1_s), np.array(cfg.following_error_limit_rad)
    wmax = robot.motor_max_speed_rad_s
    for qs, qd, q in zip(_awkward(rng, 400, 0.1), _awkward(rng, 400, 3.0), _awkward(rng, 400, 0.1)):
        pl.following_fault, pl.following_axis = False, -1
        w = pl.step(qs, qd, q).copy()
        e = qs - q
        ref = np.clip((kp * e + qd * cfg.velocity_feedforward) * robot.reducer_ratio, -wmax, wmax)
        assert w.tobytes() == ref.tobytes() and pl.error.tobytes() == e.tobytes()
        assert pl.finite == bool(np.isfinite(ref).all())
        over = np.abs(e) > lim
        assert pl.following_fault == bool(over.any())
        if over.any():
            assert pl.following_axis == int(np.argmax(over))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # NaN/inf on purpose
def test_da_output_bit_identical_to_the_numpy_formula(robot):
    """Codes, saturation counts and the quantisation error exactly as np.rint/clip compute them."""
    da = DaOutput(robot)
    rng = np.random.default_rng(12)
    scale = da.code_max / robot.motor_max_speed_rad_s
    sat = np.zeros(6, dtype=np.int64)
    worst = np.zeros(6)
    codes = np.zeros(6, dtype=np.int64)
    for w in _awkward(rng, 400, 1.2 * robot.motor_max_speed_rad_s):
        da.step(w, codes)
        x = w * scale
        bad = ~np.isfinite(x)
        sat += bad
        x[bad] = 0.0
        r = np.rint(x)
        over = (r > da.code_max) | (r < da.code_min)
        sat += over
        r = np.clip(r, da.code_min, da.code_max)
        err = np.abs(r - x)
        err[over] = 0.0
        worst = np.maximum(worst, err)
        assert codes.tolist() == r.astype(np.int64).tolist()
        assert da.saturated_ticks.tolist() == sat.tolist()
        assert da.max_quantisation_error.tobytes() == worst.tobytes()


def test_feedback_bit_identical_to_the_formula(robot):
    """q = (absolute motor angle + delta counts · 2π/cpr) / ratio, evaluated in numpy."""
    fb = Feedback(robot)
    absolute = [encode_absolute(m, robot.abs_single_turn_bits) for m in (1.0, -2.0, 3.5, 0.1, -0.4, 7.0)]
    start = np.array([2**32 - 3, 5, 2**31, 0, 2**32 - 1, 99], dtype=np.int64)
    fb.power_on(absolute, start)
    abs_rad = np.array([(a.multi_turn + a.single_turn / 2**robot.abs_single_turn_bits) * 2 * math.pi
                        for a in absolute])
    rng = np.random.default_rng(13)
    total = np.zeros(6, dtype=np.int64)
    counts = start.copy()
    for _ in range(300):
        d = rng.integers(-2000, 2000, 6)
        total += d
        counts = (counts + d) % 2**32
        q = fb.step(counts)
        ref = (abs_rad + total * (2 * math.pi / robot.incremental_counts_per_rev)) / robot.reducer_ratio
        assert q.tobytes() == ref.tobytes()
