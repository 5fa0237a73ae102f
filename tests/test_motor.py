"""The emulated leg drives against the analytic DC-motor solutions.

Analytic values are computed here from the raw parameters (R, Kt, G, inertias, friction),
not from the model's own derived properties, so that a wrong derivation would show.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from firmware.board.board import Board, BoardConfig
from firmware.board.motor import MotorBank, MotorParams
from firmware.board.pwm import PWM_Q15_MAX

FULL = PWM_Q15_MAX
RIGHT_FRONT = 1
DUTY_FULL_V_FRACTION = PWM_Q15_MAX / 32768  # Q15: the largest register value is 1 - 2^-15


def analytic(cfg: MotorParams) -> dict[str, float]:
    k = cfg.torque_constant_nm_per_a * cfg.gear_ratio  # torque / back-EMF constant at the leg
    b = k * k / cfg.resistance_ohm + cfg.viscous_friction_nm_s
    j = cfg.rotor_inertia_kgm2 * cfg.gear_ratio**2 + cfg.leg_inertia_kgm2
    return {"k": k, "b": b, "j": j, "tau": j / b}


def steady_speed(cfg: BoardConfig, volts: float, load_nm: float) -> float:
    """Speed where (K/R) V + load = b_v w + K^2/R w + F_c w / (|w| + eps), by bisection."""
    a = analytic(cfg)

    def residual(w: float) -> float:
        friction = cfg.coulomb_friction_nm * w / (abs(w) + cfg.coulomb_smoothing_rad_s)
        return a["k"] / cfg.resistance_ohm * volts + load_nm - a["b"] * w - friction

    lo, hi = -1e3, 1e3
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if residual(mid) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def run(board: Board, pwm: np.ndarray, n_ticks: int) -> None:
    for _ in range(n_ticks):
        board.step(pwm)


def test_no_load_speed_at_full_duty_matches_v_over_kt_g() -> None:
    cfg = BoardConfig()
    board = Board(1, cfg)
    run(board, np.full((1, 6), FULL, dtype=np.int64), 200)  # ~35 time constants
    ideal = cfg.supply_v / (cfg.torque_constant_nm_per_a * cfg.gear_ratio)
    speed = np.abs(board.leg_velocity_rad_s[0])
    assert np.all(np.abs(speed - ideal) <= 0.01 * ideal)
    # and exactly the friction-inclusive torque balance
    expected = steady_speed(cfg, cfg.supply_v * DUTY_FULL_V_FRACTION, 0.0)
    np.testing.assert_allclose(speed, expected, rtol=1e-9)


def test_frictionless_step_response_is_the_exponential() -> None:
    cfg = BoardConfig(coulomb_friction_nm=0.0, viscous_friction_nm_s=2e-3)
    board = Board(1, cfg, tick_us=100)
    a = analytic(cfg)
    volts = cfg.supply_v * DUTY_FULL_V_FRACTION
    w_inf = a["k"] / cfg.resistance_ohm * volts / a["b"]
    pwm = np.full((1, 6), FULL, dtype=np.int64)
    speeds, angles = [], []
    for _ in range(600):
        board.step(pwm)
        speeds.append(board.leg_velocity_rad_s[0, RIGHT_FRONT])
        angles.append(board.leg_angle_rad[0, RIGHT_FRONT])
    t = np.arange(1, 601) * 100e-6
    np.testing.assert_allclose(speeds, w_inf * -np.expm1(-t / a["tau"]), rtol=1e-9)
    theta = w_inf * (t - a["tau"] * -np.expm1(-t / a["tau"]))
    np.testing.assert_allclose(angles, theta, rtol=1e-9, atol=1e-12)
    # the time constant read off the response: the 1 - 1/e crossing, interpolated
    s = np.asarray(speeds) / w_inf
    i = int(np.argmax(s >= 1 - math.exp(-1)))
    t_cross = t[i - 1] + (1 - math.exp(-1) - s[i - 1]) / (s[i] - s[i - 1]) * (t[i] - t[i - 1])
    assert abs(t_cross - a["tau"]) < 0.01 * a["tau"]


def test_default_step_response_time_constant_close_to_linear_one() -> None:
    # small Coulomb friction hardly changes the rise; the crossing stays within 2% of J/b
    cfg = BoardConfig()
    board = Board(1, cfg, tick_us=100)
    a = analytic(cfg)
    w_final = steady_speed(cfg, cfg.supply_v * DUTY_FULL_V_FRACTION, 0.0)
    pwm = np.full((1, 6), FULL, dtype=np.int64)
    t_cross = None
    for n in range(1, 2000):
        board.step(pwm)
        if board.leg_velocity_rad_s[0, RIGHT_FRONT] >= (1 - math.exp(-1)) * w_final:
            t_cross = n * 100e-6
            break
    assert t_cross is not None
    assert abs(t_cross - a["tau"]) < 0.02 * a["tau"]


@pytest.mark.parametrize("load_nm", [-6.0, -2.0, -0.005, 0.5, 3.0])
def test_load_torque_slows_leg_as_the_torque_balance_predicts(load_nm: float) -> None:
    cfg = BoardConfig()
    board = Board(1, cfg)
    sign = np.array(cfg.direction_sign)
    duty = 20000
    board.load_torque_nm = load_nm  # leg coordinates, on every leg
    run(board, (sign * duty).reshape(1, 6), 300)  # duty forward in leg coordinates
    volts = duty * cfg.supply_v / 32768
    expected = steady_speed(cfg, volts, load_nm)
    np.testing.assert_allclose(board.leg_velocity_rad_s[0], expected, rtol=1e-8, atol=1e-9)
    # the winding current carries the torque: K i = b_v w + friction - load (motor coords)
    a = analytic(cfg)
    w = expected
    friction = cfg.coulomb_friction_nm * w / (abs(w) + cfg.coulomb_smoothing_rad_s)
    i_expected = (cfg.viscous_friction_nm_s * w + friction - load_nm) / a["k"]
    np.testing.assert_allclose(board.motor_current_a[0] * sign, i_expected, rtol=1e-6, atol=1e-9)


def test_load_beyond_stall_torque_drives_leg_backwards() -> None:
    cfg = BoardConfig()
    board = Board(1, cfg)
    a = analytic(cfg)
    stall_nm = a["k"] / cfg.resistance_ohm * cfg.supply_v
    board.load_torque_nm = -1.5 * stall_nm
    sign = np.array(cfg.direction_sign)
    run(board, (sign * FULL).reshape(1, 6), 200)
    assert np.all(board.leg_velocity_rad_s[0] < 0)


def test_at_rest_with_no_duty_and_no_load_nothing_moves() -> None:
    board = Board(2, BoardConfig(initial_leg_angle_rad=(0.3, -0.2, 1.0, 0.0, 2.0, -3.0)))
    before = board.leg_angle_rad.copy()
    counts = board.encoder_counts.copy()
    run(board, np.zeros((2, 6), dtype=np.int64), 50)
    assert np.array_equal(board.leg_angle_rad, before)
    assert np.array_equal(board.encoder_counts, counts)
    assert np.all(board.motor_current_a == 0)


@pytest.mark.parametrize("substeps", [1, 4])
def test_stable_at_250_hz_under_full_voltage_steps(substeps: int) -> None:
    cfg = BoardConfig(substeps=substeps)
    board = Board(3, cfg, tick_us=4000)
    rng = np.random.default_rng(1)
    w_bound = cfg.supply_v / (cfg.torque_constant_nm_per_a * cfg.gear_ratio)
    for n in range(1500):
        if n < 500:  # bang-bang every tick, the harshest input
            pwm = np.full((3, 6), FULL if n % 2 == 0 else -FULL, dtype=np.int64)
        else:
            pwm = rng.choice([-FULL, 0, FULL], size=(3, 6))
        board.step(pwm)
        assert np.all(np.isfinite(board.leg_velocity_rad_s))
        assert np.all(np.abs(board.leg_velocity_rad_s) <= w_bound)


def test_stiff_drive_stays_stable_where_explicit_euler_would_diverge() -> None:
    # tau = J/b ~ 0.06 ms against a 4 ms sub-step: h/tau ~ 70 (explicit Euler diverges > 2)
    cfg = BoardConfig(rotor_inertia_kgm2=1e-8, leg_inertia_kgm2=0.0, substeps=1)
    a = analytic(cfg)
    assert 4e-3 / a["tau"] > 50
    board = Board(1, cfg, tick_us=4000)
    for n in range(200):
        board.step(np.full((1, 6), FULL if (n // 4) % 2 == 0 else -FULL, dtype=np.int64))
        assert np.all(np.abs(board.leg_velocity_rad_s) <= 46.0)
    w_final = steady_speed(cfg, -cfg.supply_v * DUTY_FULL_V_FRACTION, 0.0)
    # the last four ticks were -FULL: the 0.06 ms time constant and the frozen friction
    # (one sub-step behind after a reversal) have settled
    np.testing.assert_allclose(
        board.leg_velocity_rad_s[0] * np.array(cfg.direction_sign), w_final, rtol=1e-9
    )


@pytest.mark.parametrize(
    ("coulomb_nm", "substeps", "atol"),
    [
        (0.0, 1, 1e-9),  # linear: the exponential update is exact, one sub-step suffices
        (0.01, 4, 1e-2),  # only the frozen Coulomb term differs: ~1e-4 of no-load speed
    ],
)
def test_250_hz_agrees_with_a_fine_integration_of_the_same_inputs(
    coulomb_nm: float, substeps: int, atol: float
) -> None:
    cfg = BoardConfig(substeps=substeps, coulomb_friction_nm=coulomb_nm)
    coarse = Board(1, cfg, tick_us=4000)
    fine = Board(1, BoardConfig(substeps=10, coulomb_friction_nm=coulomb_nm), tick_us=100)
    rng = np.random.default_rng(7)
    for _ in range(250):  # one second, a new random duty every 4 ms
        pwm = rng.integers(-FULL, FULL + 1, size=(1, 6))
        coarse.step(pwm)
        for _ in range(40):
            fine.step(pwm)
    np.testing.assert_allclose(coarse.leg_velocity_rad_s, fine.leg_velocity_rad_s, atol=atol)
    np.testing.assert_allclose(coarse.leg_angle_rad, fine.leg_angle_rad, atol=atol)


def test_motor_bank_alone_follows_the_same_law() -> None:
    params = MotorParams(coulomb_friction_nm=0.0)
    bank = MotorBank((2, 3), params, tick_us=1000)
    volts = np.full((2, 3), 12.0)
    load = np.zeros((2, 3))
    for _ in range(300):
        bank.advance(volts, load)
    a = analytic(params)
    np.testing.assert_allclose(bank.velocity_rad_s, 12.0 * a["k"] / params.resistance_ohm / a["b"])


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("resistance_ohm", 0.0, "> 0"),
        ("resistance_ohm", float("nan"), "> 0"),
        ("torque_constant_nm_per_a", -1.0, "> 0"),
        ("gear_ratio", float("inf"), "> 0"),
        ("rotor_inertia_kgm2", 0.0, "> 0"),
        ("leg_inertia_kgm2", -1e-6, ">= 0"),
        ("viscous_friction_nm_s", -1.0, ">= 0"),
        ("coulomb_friction_nm", -0.1, ">= 0"),
        ("coulomb_smoothing_rad_s", 0.0, "> 0"),
        ("substeps", 0, "[1, 1000]"),
        ("substeps", 1001, "[1, 1000]"),
        ("substeps", 2.0, "[1, 1000]"),
    ],
)
def test_invalid_motor_parameters_are_rejected_with_the_range(
    field: str, value: float, needle: str
) -> None:
    with pytest.raises(ValueError, match=field) as info:
        replace(MotorParams(), **{field: value})  # type: ignore[arg-type]
    assert needle in str(info.value)


def test_coulomb_smoothing_too_sharp_for_stability_is_rejected() -> None:
    with pytest.raises(ValueError, match="coulomb_smoothing_rad_s >="):
        MotorParams(coulomb_friction_nm=0.5, coulomb_smoothing_rad_s=0.1)
