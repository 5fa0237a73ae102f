"""The emulated board: time base, encoder counters, PWM registers, coordinates, batching."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware.board.board import Board, BoardConfig
from firmware.board.encoder import QuadratureEncoders, counter_delta, wrap_u16
from firmware.board.pwm import PWM_Q15_MAX, PWM_Q15_MIN, PwmRegisters
from firmware.board.timer import Timer, tick_us_from_hz, validate_tick_us

COUNTS_PER_LEG_REV = 66125  # 2000 counts/motor rev * 33.0625
COUNTS_PER_RAD = COUNTS_PER_LEG_REV / (2 * math.pi)
LEFT = [0, 2, 4]
RIGHT = [1, 3, 5]


# ----- timer -----
@pytest.mark.parametrize(("hz", "us"), [(250, 4000), (1000, 1000), (2000, 500), (10000, 100)])
def test_tick_rates_in_range_give_whole_microsecond_periods(hz: int, us: int) -> None:
    assert tick_us_from_hz(hz) == us
    assert validate_tick_us(us) == us


@pytest.mark.parametrize("hz", [249, 10001, 3000, 0, 1000.0, True])
def test_bad_tick_rates_are_rejected_with_the_range(hz: object) -> None:
    with pytest.raises(ValueError, match="250, 10000|divide"):
        tick_us_from_hz(hz)  # type: ignore[arg-type]


@pytest.mark.parametrize("us", [99, 4001, 3000, 1500, 0, -1000])
def test_bad_tick_periods_are_rejected(us: int) -> None:
    with pytest.raises(ValueError, match="tick_us"):
        Board(1, tick_us=us)


def test_time_is_integer_microseconds_advanced_one_tick_per_step() -> None:
    board = Board(2, tick_us=250)
    assert board.now_us == 0
    for n in range(1, 11):
        board.step(np.zeros((2, 6), dtype=np.int64))
        assert board.now_us == 250 * n
        assert isinstance(board.now_us, int)
    timer = Timer(4000)
    assert timer.tick_hz == 250 and timer.advance() == 4000 and timer.ticks == 1


# ----- encoder counters -----
def test_register_is_the_multi_turn_count_modulo_65536() -> None:
    counts = np.array([-65537, -65536, -1, 0, 1, 65535, 65536, 131073])
    assert wrap_u16(counts).tolist() == [65535, 0, 65535, 0, 1, 65535, 0, 1]
    assert counter_delta(np.array([0, 65535, 10]), np.array([65535, 0, 65530])).tolist() == [
        1,
        -1,
        16,
    ]


def test_counter_wraps_both_directions_when_legs_are_placed() -> None:
    board = Board(1)
    # right front (sign +1): one count past the top of the register, then one below zero
    angle = np.zeros(6)
    angle[1] = (65535 + 0.5) / COUNTS_PER_RAD
    board.set_leg_angle(angle)
    assert board.encoder_counts[0, 1] == 65535
    angle[1] = (65536 + 0.5) / COUNTS_PER_RAD
    board.set_leg_angle(angle)
    assert board.encoder_counts[0, 1] == 0
    angle[1] = -0.5 / COUNTS_PER_RAD
    board.set_leg_angle(angle)
    assert board.encoder_counts[0, 1] == 65535
    assert board.encoders.position_counts[0, 1] == -1
    assert board.encoder_counts.dtype == np.uint16


@pytest.mark.parametrize("duty", [PWM_Q15_MAX, -PWM_Q15_MAX])
def test_counter_wraps_while_driving_and_the_deltas_rebuild_the_turns(duty: int) -> None:
    board = Board(1)
    pwm = np.full((1, 6), duty, dtype=np.int64)
    previous = board.encoder_counts.copy()
    extended = np.zeros((1, 6), dtype=np.int64)
    wraps = 0
    for _ in range(3000):  # 3 s at ~45 rad/s: ~21 leg turns, ~21 register wraps
        board.step(pwm)
        delta = counter_delta(board.encoder_counts, previous)
        assert np.all(np.abs(delta) < 32768)  # one tick never moves half the register
        wraps += int(
            np.count_nonzero(np.abs(board.encoder_counts.astype(np.int64) - previous) > 32768)
        )
        extended += delta
        previous = board.encoder_counts.copy()
    assert wraps >= 6 * 15
    # rebuilt multi-turn count == floor(motor angle * counts/rad), motor angle from the truth
    sign = np.array(board.config.direction_sign)
    motor_angle = sign * board.leg_angle_rad
    assert np.array_equal(extended, np.floor(motor_angle * COUNTS_PER_RAD).astype(np.int64))
    assert np.all(np.sign(extended) == np.sign(duty))  # counts follow the motor, both sides


@given(st.floats(min_value=-300.0, max_value=300.0, allow_nan=False))
@settings(max_examples=200, deadline=None)
def test_counter_matches_floor_of_the_angle_anywhere(angle: float) -> None:
    enc = QuadratureEncoders((1, 1), 2000, 33.0625)
    enc.update(np.array([[angle]]))
    count = math.floor(angle * COUNTS_PER_RAD)
    assert int(enc.position_counts[0, 0]) == count
    assert int(enc.counter[0, 0]) == count % 65536


def test_encoder_zero_is_the_leg_zero_offset_and_left_side_counts_mirrored() -> None:
    offsets = (0.5, -0.25, 1.0, 0.0, -2.0, 3.0)
    board = Board(1, BoardConfig(zero_offset_rad=offsets, initial_leg_angle_rad=offsets))
    assert np.all(board.encoders.position_counts == 0)
    np.testing.assert_allclose(board.leg_angle_rad[0], offsets)
    board.set_leg_angle(np.array(offsets) + 0.1)  # every leg 0.1 rad forward
    counts = board.encoders.position_counts[0]
    expected = math.floor(0.1 * COUNTS_PER_RAD)
    assert np.all(np.abs(counts[RIGHT] - expected) <= 1)
    assert np.all(np.abs(counts[LEFT] + expected) <= 1)  # mirrored: counts go down


# ----- PWM and direction -----
def test_pwm_registers_saturate_and_refuse_non_integers() -> None:
    regs = PwmRegisters((1, 4), 24.0)
    regs.write(np.array([[40000, -40000, 123, -(2**62)]]))
    assert regs.duty_q15.tolist() == [[PWM_Q15_MAX, PWM_Q15_MIN, 123, PWM_Q15_MIN]]
    np.testing.assert_allclose(regs.voltage_v[0, 2], 123 * 24.0 / 32768)
    regs.write(np.array([[2**64 - 1, 5, 0, 1]], dtype=np.uint64))
    assert regs.duty_q15[0, 0] == PWM_Q15_MAX
    regs.write(np.array([[1, 2, 3, 4]], dtype=np.int16))
    assert regs.duty_q15.tolist() == [[1, 2, 3, 4]]
    with pytest.raises(TypeError, match="integer Q15"):
        regs.write(np.array([[0.5, 0, 0, 0]]))


def test_bad_pwm_input_raises_before_anything_moves() -> None:
    board = Board(2)
    with pytest.raises(ValueError, match="does not fit"):
        board.step(np.zeros((3, 6), dtype=np.int64))
    with pytest.raises(TypeError):
        board.step(np.full((2, 6), 0.9))
    assert board.now_us == 0 and np.all(board.leg_angle_rad == 0)


def test_mirrored_direction_sign_left_legs_turn_backwards_for_positive_duty() -> None:
    board = Board(1)
    for _ in range(100):
        board.step(np.full((1, 6), 16000, dtype=np.int64))
    assert np.all(board.leg_angle_rad[0, RIGHT] > 0) and np.all(board.leg_angle_rad[0, LEFT] < 0)
    np.testing.assert_array_equal(board.leg_angle_rad[0, LEFT], -board.leg_angle_rad[0, RIGHT])
    assert np.all(board.motor_current_a[0] > 0)  # current is in motor coordinates


def test_load_torque_is_in_leg_coordinates_on_both_sides() -> None:
    board = Board(1)
    board.load_torque_nm = 1.0  # pushes every leg's theta up, mirrored or not
    for _ in range(100):
        board.step(np.zeros((1, 6), dtype=np.int64))
    assert np.all(board.leg_velocity_rad_s[0] > 0)
    np.testing.assert_array_equal(
        board.leg_velocity_rad_s[0, LEFT], board.leg_velocity_rad_s[0, RIGHT]
    )


def test_load_torque_setter_broadcasts_and_rejects_bad_values() -> None:
    board = Board(3)
    board.load_torque_nm = np.arange(6.0)
    assert board.load_torque_nm.shape == (3, 6) and board.load_torque_nm[2, 5] == 5.0
    board.load_torque_nm[1, 0] = -2.0  # in place is allowed too
    assert board.load_torque_nm[1, 0] == -2.0
    with pytest.raises(ValueError, match="finite"):
        board.load_torque_nm = np.nan
    with pytest.raises(ValueError, match="broadcastable"):
        board.load_torque_nm = np.zeros(5)
    with pytest.raises(ValueError, match="finite"):
        board.set_leg_angle(np.inf)


def test_published_truth_is_read_only() -> None:
    board = Board(1)
    for name in ("encoder_counts", "pwm", "leg_angle_rad", "leg_velocity_rad_s", "motor_current_a"):
        with pytest.raises(ValueError):
            getattr(board, name)[0, 0] = 1


def test_reset_returns_to_boot() -> None:
    cfg = BoardConfig(initial_leg_angle_rad=(0.1, 0.2, 0.3, 0.4, 0.5, 0.6))
    board = Board(2, cfg)
    board.load_torque_nm = 0.3
    for _ in range(20):
        board.step(np.full((2, 6), 9000, dtype=np.int64))
    board.reset()
    fresh = Board(2, cfg)
    assert board.now_us == 0 and np.all(board.pwm == 0) and np.all(board.load_torque_nm == 0)
    assert np.array_equal(board.leg_angle_rad, fresh.leg_angle_rad)
    assert np.array_equal(board.encoder_counts, fresh.encoder_counts)
    assert np.all(board.leg_velocity_rad_s == 0)


# ----- configuration -----
@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"direction_sign": (1, 1, 1, 1, 1)}, "direction_sign"),
        ({"direction_sign": (1, 1, 1, 1, 1, 0)}, r"-1 or \+1"),
        ({"direction_sign": (1.0, 1, 1, 1, 1, 1)}, r"-1 or \+1"),
        ({"zero_offset_rad": (0.0,) * 5}, "zero_offset_rad"),
        ({"initial_leg_angle_rad": (math.nan,) * 6}, "initial_leg_angle_rad"),
        ({"counts_per_motor_rev": 0}, r"\[1, 1048576\]"),
        ({"counts_per_motor_rev": 2000.0}, "counts_per_motor_rev"),
        ({"supply_v": 0.0}, r"\(0, 1000\]"),
        ({"supply_v": 2000.0}, r"\(0, 1000\]"),
        ({"resistance_ohm": -1.0}, "resistance_ohm"),
    ],
)
def test_invalid_board_config_is_rejected(kwargs: dict[str, object], needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        BoardConfig(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("n", [0, -1, 2.0, True])
def test_invalid_robot_count_is_rejected(n: object) -> None:
    with pytest.raises(ValueError, match="n_robots"):
        Board(n)  # type: ignore[arg-type]


def test_config_lists_are_normalised_to_tuples() -> None:
    cfg = BoardConfig(direction_sign=[1, -1, 1, -1, 1, -1], zero_offset_rad=[0, 0, 0, 0, 0, 1])  # type: ignore[arg-type]
    assert cfg.direction_sign == (1, -1, 1, -1, 1, -1)
    assert cfg.zero_offset_rad == (0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    hash(cfg)  # frozen and hashable


# ----- one code path for one robot or many -----
@given(
    n_lanes=st.integers(1, 6),
    n_ticks=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    tick_us=st.sampled_from([100, 1000, 4000]),
)
@settings(max_examples=25, deadline=None)
def test_batch_lanes_are_bit_identical_to_single_robot_boards(
    n_lanes: int, n_ticks: int, seed: int, tick_us: int
) -> None:
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-4, 4, size=(n_lanes, 6))
    pwm = rng.integers(-40000, 40000, size=(n_ticks, n_lanes, 6))
    load = rng.normal(0, 3, size=(n_ticks, n_lanes, 6))
    batch = Board(n_lanes, tick_us=tick_us)
    batch.set_leg_angle(angles)
    singles = [Board(1, tick_us=tick_us) for _ in range(n_lanes)]
    for i, single in enumerate(singles):
        single.set_leg_angle(angles[i : i + 1])
    for k in range(n_ticks):
        batch.load_torque_nm = load[k]
        batch.step(pwm[k])
        for i, single in enumerate(singles):
            single.load_torque_nm = load[k, i : i + 1]
            single.step(pwm[k, i : i + 1])
    for i, single in enumerate(singles):
        for name in (
            "encoder_counts",
            "pwm",
            "leg_angle_rad",
            "leg_velocity_rad_s",
            "motor_current_a",
        ):
            assert np.array_equal(getattr(batch, name)[i], getattr(single, name)[0]), name
        assert single.now_us == batch.now_us


def test_large_batch_lane_matches_single_board() -> None:
    # big arrays take numpy's SIMD loops; lane results must still match a one-robot board
    n = 1003
    rng = np.random.default_rng(3)
    pwm = rng.integers(-PWM_Q15_MAX, PWM_Q15_MAX + 1, size=(30, n, 6))
    batch = Board(n)
    single = Board(1)
    lane = 777
    for k in range(30):
        batch.load_torque_nm = 0.01 * k
        single.load_torque_nm = 0.01 * k
        batch.step(pwm[k])
        single.step(pwm[k, lane : lane + 1])
    assert np.array_equal(batch.leg_angle_rad[lane], single.leg_angle_rad[0])
    assert np.array_equal(batch.motor_current_a[lane], single.motor_current_a[0])
