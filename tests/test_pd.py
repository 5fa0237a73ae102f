"""Encoder extension (wrap-safe), velocity estimate and the PD law, against exact references."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware import pd
from firmware.config import FirmwareConfig
from firmware.core import Firmware
from firmware.fixedpoint import ANGLE_ONE, DUTY_MAX, INT32_MAX, INT32_MIN, SPEED

CFG = FirmwareConfig(watchdog_timeout_ms=0)
CPL = CFG.consts.counts_per_leg_turn  # 66125
JUMP = CFG.consts.jump_counts


def round_half_up(x: Fraction) -> int:
    return math.floor(x + Fraction(1, 2))


@settings(max_examples=60, deadline=None)
@given(
    start=st.integers(-32768, 32767),
    steps=st.lists(st.integers(-JUMP, JUMP), min_size=1, max_size=300),
    offsets=st.lists(st.floats(-math.pi, math.pi), min_size=6, max_size=6),
)
def test_encoder_extension_is_wrap_safe_over_many_turns(start, steps, offsets):
    """Counters wrap many times; the measured angle stays the exact multi-turn conversion."""
    cfg = CFG.replace(zero_offset_rad=tuple(offsets))
    fw = Firmware(cfg)
    # each leg moves by the steps scaled differently (some legs run backwards, some fast)
    scale = np.array([1, -1, 3, -7, 20, -30])
    truth = np.full(6, start, dtype=np.int64)
    sign = np.array(cfg.direction_sign)
    offset_q24 = np.array(cfg.consts.zero_offset_q24)
    for k, s in enumerate([0, *steps]):
        truth = truth + np.clip(s * scale, -JUMP, JUMP)
        fw.tick((truth % 65536).astype(np.uint16)[None, :])
        assert fw.faults[0] == 0
        for leg in range(6):
            exact = sign[leg] * Fraction(int(truth[leg]) * ANGLE_ONE, CPL) + int(offset_q24[leg])
            assert abs(int(fw.theta_q24[0, leg]) - exact) <= Fraction(1, 2), (k, leg)


@settings(max_examples=200, deadline=None)
@given(
    multi=st.integers(-(2**40), 2**40),
    cpl=st.integers(64, 1 << 24),
    sign=st.sampled_from([-1, 1]),
    offset=st.integers(-(2**40), 2**40),
)
def test_counts_to_angle_is_exact_to_half_an_lsb_at_any_turn(multi, cpl, sign, offset):
    got = pd.counts_to_angle_q24(multi, cpl, sign, offset)
    motor = Fraction(multi * ANGLE_ONE, cpl)
    assert got == sign * round_half_up(motor) + offset


@settings(max_examples=100, deadline=None)
@given(a=st.integers(0, 65535), d=st.integers(-32767, 32767))
def test_count_delta_recovers_the_step_across_the_wrap(a, d):
    assert pd.count_delta((a + d) % 65536, a) == d


def velocity_reference(deltas: list[int], sign: int, vel_scale: int, k: int) -> list[int]:
    v, out = 0, []
    for d in deltas:
        v_count = (sign * d * vel_scale + (1 << 15)) >> 16
        v += (v_count - v + ((1 << k) >> 1)) >> k
        out.append(v)
    return out


@settings(max_examples=100, deadline=None)
@given(
    deltas=st.lists(st.integers(-JUMP, JUMP), min_size=1, max_size=50),
    k=st.integers(0, 8),
    sign=st.sampled_from([-1, 1]),
    vs=st.one_of(st.just(CFG.consts.vel_scale), st.integers(1, 2**40)),
)
def test_velocity_iir_matches_integer_reference(deltas, k, sign, vs):
    """vel_scale: the configured one or any up to 2**40 (the bound that keeps the product < 2**55)."""
    v, got = 0, []
    for d in deltas:
        v = pd.velocity_update(v, d, sign, vs, k)
        got.append(v)
    assert got == velocity_reference(deltas, sign, vs, k)


@settings(max_examples=50, deadline=None)
@given(rate=st.integers(-JUMP, JUMP), k=st.integers(0, 4))
def test_velocity_estimate_converges_to_the_count_rate(rate, k):
    """A constant count rate reads as rate * tick_hz / counts_per_leg_turn [turn/s].

    Tolerance: the IIR's rounding dead band (2**(k-1) LSB) plus the scale's rounding.
    """
    fw = Firmware(CFG.replace(velocity_filter_shift=k))
    counts = 0
    for _ in range(30 * (1 << k)):
        fw.tick(np.full((1, 6), counts % 65536, np.uint16))
        counts += rate
    exact = Fraction(rate * 1000 * SPEED.scale, CPL)
    for leg, s in enumerate(CFG.direction_sign):
        assert abs(int(fw.omega_est_q16[0, leg]) - s * exact) <= max(1, (1 << k) // 2) + 1


def pd_reference(e: int, dw: int, kp: int, kd: int, maxd: int) -> int:
    e = min(max(e, INT32_MIN), INT32_MAX)
    dw = min(max(dw, INT32_MIN), INT32_MAX)
    u = round_half_up(Fraction(e * kp, 1 << 24)) + round_half_up(Fraction(dw * kd, 1 << 16))
    return min(max(u, -maxd), maxd)


@settings(max_examples=300, deadline=None)
@given(
    ref=st.integers(-(2**40), 2**40),
    theta=st.integers(-(2**40), 2**40),
    wref=st.integers(-(2**33), 2**33),
    west=st.integers(-(2**33), 2**33),
    kp=st.floats(0, 10_000),
    kd=st.floats(0, 10_000),
    max_duty=st.floats(0.01, 1.0),
)
def test_pd_law_matches_exact_reference(ref, theta, wref, west, kp, kd, max_duty):
    c = FirmwareConfig(kp=kp, kd=kd, max_duty=max_duty).consts
    err = pd.tracking_error(ref, theta)
    assert err == min(max(ref - theta, INT32_MIN), INT32_MAX)
    u = pd.pd_law(err, wref, west, c.kp_q, c.kd_q, c.max_duty_q15)
    assert u == pd_reference(ref - theta, wref - west, c.kp_q, c.kd_q, c.max_duty_q15)


@settings(max_examples=100, deadline=None)
@given(
    e_rad=st.floats(-0.03, 0.03),
    dw_rad_s=st.floats(-2, 2),
    kp=st.floats(0, 20),
    kd=st.floats(0, 0.3),
)
def test_gains_are_in_duty_per_rad_and_per_rad_per_s(e_rad, dw_rad_s, kp, kd):
    c = FirmwareConfig(kp=kp, kd=kd).consts
    e_q24 = round(e_rad / (2 * math.pi) * ANGLE_ONE)
    dw_q16 = round(dw_rad_s / (2 * math.pi) * SPEED.scale)
    u = pd_reference(e_q24, dw_q16, c.kp_q, c.kd_q, DUTY_MAX)
    expected = kp * e_q24 * 2 * math.pi / ANGLE_ONE + kd * dw_q16 * 2 * math.pi / SPEED.scale
    assert abs(u / 32768 - max(-1, min(1, expected))) < 3 / 32768


def test_output_saturates_exactly_at_max_duty():
    big = 1 << 30
    for max_duty, q15 in ((1.0, 32767), (0.5, 16384), (0.25, 8192)):
        c = FirmwareConfig(max_duty=max_duty).consts
        assert c.max_duty_q15 == q15
        for e, w_ref, w_est, expected in (
            (pd.tracking_error(big, 0), 0, 0, q15),
            (pd.tracking_error(0, big), 0, 0, -q15),
            (0, big, 0, q15),
            (0, 0, big, -q15),
        ):
            assert pd.pd_law(e, w_ref, w_est, c.kp_q, c.kd_q, q15) == expected


def test_stall_counter_counts_consecutive_ticks_over_the_limit():
    count, seen = 0, []
    for e in (150, -150, 150, 50, 150, 101, 100, -101):
        count = pd.stall_update(count, e, 100, True)
        seen.append(count)
    assert seen == [1, 2, 3, 0, 1, 2, 0, 1]  # strictly over the limit, either sign
    assert pd.stall_update(count, 500, 100, False) == 0  # an idle motor does not stall
    assert pd.stall_update(0, 500, 100, False) == 0


# (kernel, Python-int arguments, the numpy types the firmware's state holds them in, result
# by the exact references above): elements of int64 state arrays and 16-bit register values
_V0, _VS = -1234, CFG.consts.vel_scale
PD_KERNEL_CASES = {
    "count_delta": (pd.count_delta, (3, 65533), (np.uint16, np.uint16), 6),
    "counts_to_angle_q24": (
        pd.counts_to_angle_q24,
        (-(2**33) - 7, CPL, -1, -(2**30)),
        (np.int64,) * 4,
        -round_half_up(Fraction((-(2**33) - 7) * ANGLE_ONE, CPL)) - 2**30,
    ),
    "velocity_update": (
        pd.velocity_update,
        (_V0, -JUMP, -1, _VS, 3),
        (np.int64,) * 5,
        _V0 + round_half_up(Fraction(round_half_up(Fraction(JUMP * _VS, 1 << 16)) - _V0, 8)),
    ),
    "tracking_error": (pd.tracking_error, (-(2**40), 2**40), (np.int64,) * 2, INT32_MIN),
    "pd_law": (
        pd.pd_law,
        (-(2**16), 5000, -5000, CFG.consts.kp_q, CFG.consts.kd_q, DUTY_MAX),
        (np.int64,) * 6,
        pd_reference(-(2**16), 10000, CFG.consts.kp_q, CFG.consts.kd_q, DUTY_MAX),
    ),
    "stall_update": (pd.stall_update, (3, -150, 100, True), (np.int64,) * 3 + (bool,), 4),
}


@pytest.mark.parametrize("name", sorted(PD_KERNEL_CASES))
@pytest.mark.parametrize("narrow", [False, True], ids=["state_types", "int32"])
def test_pd_kernels_accept_numpy_scalars_like_python_ints(name, narrow):
    """Python ints and numpy scalars (the state's types, or int32 where the value fits) give
    the same Python int, the reference result."""
    kernel, args, types, expected = PD_KERNEL_CASES[name]
    if narrow:
        types = tuple(
            np.int32 if t is not bool and INT32_MIN <= a <= INT32_MAX else t
            for a, t in zip(args, types, strict=True)
        )
    as_numpy = [np.bool_(a) if t is bool else t(a) for a, t in zip(args, types, strict=True)]
    from_ints, from_numpy = kernel(*args), kernel(*as_numpy)
    assert type(from_ints) is int and type(from_numpy) is int
    assert from_ints == from_numpy == expected
