"""Buehler clock properties: continuity across gait switches, periodicity, forward-only
motion, tripod offset, no drift, agreement with a float reference, and gait validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from firmware.clock import (
    LEG_PHASE_OFFSET_Q32,
    TRIPOD_A,
    TRIPOD_B,
    BuehlerClock,
    GaitQ,
)
from firmware.config import (
    PRESETS,
    FirmwareConfig,
    Gait,
    quantize_gaits,
    validate_gait,
    validate_gait_protocol,
)
from firmware.fixedpoint import ANGLE_ONE, PHASE_EXT_BITS, PHASE_MASK, PHASE_ONE
from firmware.states import ResultCode

TAU = 2.0 * math.pi
DEFAULT = FirmwareConfig()


def omega_limit(theta_s: float, d_c: float, max_leg_speed: float) -> float:
    """Largest omega [rad/s] whose slow and fast leg speeds stay within max_leg_speed."""
    lim = min(20.0, max_leg_speed * TAU * (1.0 - d_c) / (TAU - theta_s))
    if theta_s > 0:
        lim = min(lim, max_leg_speed * TAU * d_c / theta_s)
    return lim * 0.999


@st.composite
def valid_gaits(draw, omega_min: float = 0.05, cfg: FirmwareConfig = DEFAULT) -> Gait:
    """Gaits that ``cfg`` accepts, spread over the whole valid space."""
    ts = draw(st.floats(0.0, 2.0))
    t0 = draw(st.floats(-2.0, 2.0))
    dc = draw(st.floats(0.05, 0.95))
    hi = omega_limit(ts, dc, cfg.max_leg_speed)
    om = draw(st.floats(min(omega_min, hi), hi))
    g = Gait(ts, t0, dc, om)
    assert validate_gait(g, cfg) == ResultCode.ACCEPTED, g
    return g


def gait_q(g: Gait, tick_hz: int) -> GaitQ:
    return quantize_gaits([g.theta_s], [g.theta_0], [g.d_c], [g.omega], tick_hz)


def running_clock(g: Gait, tick_hz: int) -> BuehlerClock:
    """A one-robot clock loaded with ``g`` at its starting posture (near angle 0)."""
    clock = BuehlerClock(1)
    lane = np.array([0])
    clock.load(lane, gait_q(g, tick_hz))
    clock.reset_to_posture(lane, np.zeros((1, 6), dtype=np.int64))
    return clock


def run(clock: BuehlerClock, ticks: int, stopping: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Step a one-robot clock; returns angles (ticks + 1, 6) incl. the start and omegas (ticks, 6)."""
    run_m = np.ones(1, dtype=bool)
    stop_m = np.full(1, stopping)
    angles = np.empty((ticks + 1, 6), dtype=np.int64)
    omegas = np.empty((ticks, 6), dtype=np.int64)
    angles[0] = clock.angle_q24[0]
    for k in range(ticks):
        clock.step(run_m, stop_m)
        angles[k + 1] = clock.angle_q24[0]
        omegas[k] = clock.omega_q16[0]
    return angles, omegas


def to_rad(q24: np.ndarray) -> np.ndarray:
    return q24.astype(np.float64) * (TAU / ANGLE_ONE)


def check_motion(angles: np.ndarray, omegas: np.ndarray, cfg: FirmwareConfig) -> None:
    """Every step forward and within the speed limit (+1 LSB); velocities within the limit."""
    steps = np.diff(angles, axis=0)
    assert steps.min() >= 0, "a leg turned backwards"
    assert steps.max() <= cfg.consts.max_step_q24 + 1, "a step exceeds max_leg_speed * dt"
    assert omegas.min() >= 0
    assert omegas.max() <= cfg.consts.max_speed_q16 + 1


def in_sync(clock: BuehlerClock) -> bool:
    desired = (clock.phase_q32[0] + LEG_PHASE_OFFSET_Q32) & PHASE_MASK
    return bool(np.array_equal(clock.leg_phase_q32[0], desired))


# ----- continuity across switches -----------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(
    first=valid_gaits(omega_min=1.0),
    switches=st.lists(
        st.tuples(st.integers(1, 600), valid_gaits(omega_min=1.0)), min_size=1, max_size=4
    ),
    tick_hz=st.sampled_from([250, 1000]),
)
def test_switching_gaits_is_continuous_forward_and_resyncs_within_two_cycles(
    first, switches, tick_hz
):
    cfg = FirmwareConfig(tick_hz=tick_hz)
    clock = running_clock(first, tick_hz)
    lane = np.array([0])
    for ticks, g in switches:
        angles, omegas = run(clock, ticks)
        check_motion(angles, omegas, cfg)
        before = clock.angle_q24.copy()
        clock.switch(lane, gait_q(g, tick_hz))
        assert np.array_equal(clock.angle_q24, before), "the switch itself moved a leg"
        assert clock.leg_phase_q32.min() >= 0 and clock.leg_phase_q32.max() <= PHASE_MASK
    inc = int(clock.inc_q32[0])
    two_cycles = -(-2 * PHASE_ONE // inc)
    angles, omegas = run(clock, two_cycles)
    check_motion(angles, omegas, cfg)
    assert in_sync(clock), "tripod half-period offset not restored within two cycles"
    phases = clock.leg_phase_q32[0]
    assert len({int(phases[i]) for i in TRIPOD_A}) == 1
    assert (int(phases[TRIPOD_B[0]]) - int(phases[TRIPOD_A[0]])) % PHASE_ONE == PHASE_ONE // 2


@settings(max_examples=25, deadline=None)
@given(first=valid_gaits(), second=valid_gaits(), ticks=st.integers(1, 3000))
def test_switching_to_any_omega_keeps_angle_continuous(first, second, ticks):
    """Including very slow gaits (omega down to 0.05 rad/s), at 1 kHz."""
    clock = running_clock(first, 1000)
    a1, w1 = run(clock, ticks)
    clock.switch(np.array([0]), gait_q(second, 1000))
    a2, w2 = run(clock, 500)
    check_motion(np.concatenate([a1, a2[1:]]), np.concatenate([w1, w2]), DEFAULT)


def test_resync_only_slows_legs_down():
    """Switch SGK -> HGK mid-cycle: the tripods drift apart; the leading one is slowed."""
    clock = running_clock(PRESETS["sgk"], 1000)
    run(clock, 200)
    clock.switch(np.array([0]), gait_q(PRESETS["hgk"], 1000))
    assert not in_sync(clock)
    inc = int(clock.inc_q32[0])  # whole PHASE LSBs per tick; + 1 on ticks with a carry
    assert int(clock.inc_ext[0]) > 0
    phases = [clock.leg_phase_q32[0].copy()]
    for _ in range(900):
        clock.step(np.ones(1, bool), np.zeros(1, bool))
        phases.append(clock.leg_phase_q32[0].copy())
    adv = (np.diff(np.array(phases), axis=0)) & PHASE_MASK
    assert adv.min() >= inc - inc // 2 and adv.max() <= inc + 1
    assert (adv < inc).any()
    assert in_sync(clock)


def test_pause_gait_theta_s_zero_holds_still_in_the_slow_phase():
    g = Gait(0.0, 0.3, 0.3, 5.0)
    assert validate_gait(g, DEFAULT) == ResultCode.ACCEPTED
    clock = running_clock(g, 1000)
    angles, omegas = run(clock, round(4 * TAU / g.omega * 1000))  # four whole cycles
    check_motion(angles, omegas, DEFAULT)
    legs_a = list(TRIPOD_A)
    paused = np.all(np.diff(angles[:, legs_a], axis=0) == 0, axis=1)
    assert 0.295 < paused.mean() < 0.305  # d_c = 0.3 of the time at a standstill
    assert np.all(omegas[paused][:, legs_a] == 0)
    # the pause is at theta_0, for either tripod
    held = to_rad(angles[1:][paused][:, legs_a]) % TAU
    assert np.allclose(held, 0.3, atol=1e-6)


# ----- periodicity, tripod offset, no drift --------------------------------------------------
@settings(max_examples=12, deadline=None)
@given(triplet=valid_gaits(), k=st.sampled_from([20, 21, 22]))
def test_periodic_in_ticks_and_tripods_half_a_period_apart(triplet, k):
    inc = 1 << k  # 2**(32 - k) ticks per cycle at 1 kHz
    omega = inc / PHASE_ONE * TAU * 1000
    g = Gait(triplet.theta_s, triplet.theta_0, triplet.d_c, omega)
    assume(validate_gait(g, DEFAULT) == ResultCode.ACCEPTED)
    clock = running_clock(g, 1000)
    assert int(clock.inc_q32[0]) == inc and int(clock.inc_ext[0]) == 0
    period = PHASE_ONE // inc
    angles, omegas = run(clock, 2 * period)
    assert np.array_equal(angles[period:], angles[: period + 1] + ANGLE_ONE)
    assert np.array_equal(omegas[period:], omegas[:period])
    half = period // 2
    a, b = TRIPOD_A[0], TRIPOD_B[0]
    shift = angles[half:, b] - angles[:-half, a]  # B repeats A half a period later
    assert np.all(shift == shift[0]) and shift[0] % ANGLE_ONE == 0
    for legs in (TRIPOD_A, TRIPOD_B):
        assert np.all(angles[:, list(legs)] == angles[:, [legs[0]]])


@settings(max_examples=30, deadline=None)
@given(g=valid_gaits(), phase0=st.integers(0, PHASE_MASK))
def test_one_cycle_of_phase_is_exactly_one_turn(g, phase0):
    clock = running_clock(g, 1000)
    clock.advance_phase(0, phase0)
    before = clock.angle_q24.copy()
    clock.advance_phase(0, PHASE_ONE)
    assert np.array_equal(clock.angle_q24, before + ANGLE_ONE)


@settings(max_examples=20, deadline=None)
@given(
    g=valid_gaits(),
    n_cycles=st.integers(100_000, 5_000_000),
    chunks=st.lists(st.integers(1, 1 << 40), min_size=1, max_size=50),
)
def test_no_drift_after_many_whole_cycles(g, n_cycles, chunks):
    clock = running_clock(g, 1000)
    run(clock, 123)  # start anywhere in the cycle
    before = clock.angle_q24.copy()
    phases = clock.leg_phase_q32.copy()
    cycles0 = int(clock.cycle_count[0])
    total = n_cycles * PHASE_ONE
    done = 0
    for c in chunks:  # uneven steps, as the phase would advance by varying increments
        c = min(c, total - done)
        clock.advance_phase(0, c)
        done += c
    clock.advance_phase(0, total - done)
    assert np.array_equal(clock.angle_q24, before + n_cycles * ANGLE_ONE)
    assert np.array_equal(clock.leg_phase_q32, phases)
    assert int(clock.cycle_count[0]) == cycles0 + n_cycles


# ----- float reference ------------------------------------------------------------------------
def float_clock_angle(g: Gait, t: np.ndarray, lag_cycles: float) -> np.ndarray:
    """Reference Buehler clock in floats: leg angle [rad] at times t [s], unwrapped."""
    phi = g.omega * t / TAU - lag_cycles
    turns = np.floor(phi)
    f = phi - turns
    start = g.theta_0 - g.theta_s / 2
    slow = start + g.theta_s * f / g.d_c
    fast = start + g.theta_s + (TAU - g.theta_s) * (f - g.d_c) / (1 - g.d_c)
    return turns * TAU + np.where(f < g.d_c, slow, fast)


@settings(max_examples=25, deadline=None)
@given(g=valid_gaits(omega_min=0.01), tick_hz=st.sampled_from([250, 1000, 10000]))
def test_fixed_point_clock_agrees_with_float_reference(g, tick_hz):
    clock = running_clock(g, tick_hz)
    ticks = min(int(3 * TAU / g.omega * tick_hz), 8_000)
    angles, omegas = run(clock, ticks)
    t = np.arange(ticks + 1) / tick_hz
    for leg in range(6):
        lag = 0.0 if leg in TRIPOD_A else 0.5
        ref = float_clock_angle(g, t, lag)
        got = to_rad(angles[:, leg])
        err = (got - got[0]) - (ref - ref[0])
        assert np.abs(err).max() < 1e-3, (leg, np.abs(err).max())
        assert abs(math.remainder(got[0] - ref[0], TAU)) < 1e-6  # same posture angle
    # feed-forward speed is omega_s or omega_f away from the segment boundaries
    phi = (g.omega * t[1:] / TAU) % 1.0
    w = omegas[:, 0] * TAU / 65536
    margin = 2 * g.omega / TAU / tick_hz + 1e-9
    slow = phi < g.d_c - margin
    slow &= phi > margin
    fast = (phi > g.d_c + margin) & (phi < 1 - margin)
    assert np.all(np.abs(w[slow] - g.omega_s) < 1e-3)
    assert np.all(np.abs(w[fast] - g.omega_f) < 1e-3)


@settings(max_examples=20, deadline=None)
@given(
    g=valid_gaits(omega_min=0.01), ticks=st.integers(1, 1500), tick_hz=st.sampled_from([250, 10000])
)
def test_phase_accumulator_is_exact_in_q56(g, ticks, tick_hz):
    """The master phase after k ticks is exactly k increments of round(omega dt / 2 pi * 2**56)."""
    clock = running_clock(g, tick_hz)
    inc56 = (int(clock.inc_q32[0]) << PHASE_EXT_BITS) + int(clock.inc_ext[0])
    assert inc56 == math.floor(g.omega / TAU * 2.0**56 / tick_hz + 0.5)
    run(clock, ticks)
    total = ticks * inc56
    phase56 = (int(clock.phase_q32[0]) << PHASE_EXT_BITS) + int(clock.phase_ext[0])
    assert phase56 == total % (1 << 56)
    assert int(clock.cycle_count[0]) == total >> 56


#: Gaits for the long run: the steepest accepted profile at 10 kHz (theta_s 0, d_c 0.95:
#: the fast phase turns 2 pi in 5 % of the cycle, 125 rad per cycle, at 29.8 rad/s), a
#: steep slow phase, the presets, and an omega with no short binary expansion.
LONG_RUN_GAITS = [
    Gait(0.0, 0.0, 0.95, 1.49),
    Gait(2.0, -1.0, 0.05, 4.7),
    PRESETS["hgk"],
    PRESETS["sgk"],
    PRESETS["opt"],
    Gait(1.234, 0.567, 0.333, 7.777),
]


@pytest.mark.slow
def test_float_reference_bound_holds_over_a_long_run_at_10_khz():
    """200,000 ticks (20 s) at 10 kHz, every tick, several gaits as lanes of one clock.

    The per-tick phase increment is held to 2**-57 cycle (Q56 accumulator), so the error
    against the float clock stays at the profile's own quantisation (~1e-6 rad) instead of
    growing with the tick count (whole-Q32 rounding crossed 1e-3 rad at tick ~82,000).
    """
    hz, ticks = 10_000, 200_000
    cfg = FirmwareConfig(tick_hz=hz)
    gs = LONG_RUN_GAITS
    for g in gs:
        assert validate_gait(g, cfg) == ResultCode.ACCEPTED, g
    n = len(gs)
    clock = BuehlerClock(n)
    lanes = np.arange(n)
    clock.load(
        lanes, quantize_gaits(*([getattr(g, f) for g in gs] for f in Gait.__annotations__), hz)
    )
    clock.reset_to_posture(lanes, np.zeros((n, 6), dtype=np.int64))
    legs = [TRIPOD_A[0], TRIPOD_B[0]]
    angles = np.empty((ticks + 1, n, 2), dtype=np.int64)
    angles[0] = clock.angle_q24[:, legs]
    run_m, stop_m = np.ones(n, bool), np.zeros(n, bool)
    for k in range(1, ticks + 1):
        clock.step(run_m, stop_m)
        angles[k] = clock.angle_q24[:, legs]
    t = np.arange(ticks + 1) / hz
    worst = []
    for lane, g in enumerate(gs):
        for j, lag in enumerate((0.0, 0.5)):
            ref = float_clock_angle(g, t, lag)
            got = to_rad(angles[:, lane, j])
            err = np.abs((got - got[0]) - (ref - ref[0]))
            worst.append(err.max())
            assert err.max() < 1e-5, (g, lag, err.max(), int(err.argmax()))
    print(f"\nlong run at 10 kHz: worst |fixed - float| {max(worst):.2e} rad over {ticks} ticks")


# ----- gait validation --------------------------------------------------------------------------
FIELD_CODES = [
    ("theta_s", ResultCode.THETA_S_OUT_OF_RANGE, (0.0, 2.0)),
    ("theta_0", ResultCode.THETA_0_OUT_OF_RANGE, (-2.0, 2.0)),
    ("d_c", ResultCode.DUTY_OUT_OF_RANGE, (0.05, 0.95)),
    ("omega", ResultCode.OMEGA_OUT_OF_RANGE, (0.0, 20.0)),
]
OUTSIDE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).filter(lambda v: not -3 < v < 30),
    st.floats(-1e-3, -1e-12),
    st.floats(20.000001, 25),
    st.floats(2.0000001, 3),
    st.floats(0.9500001, 1.5),
    st.floats(0.0, 0.0499999),
    st.just(math.nan),
)


@settings(max_examples=300, deadline=None)
@given(base=valid_gaits(), which=st.integers(0, 3), value=OUTSIDE)
def test_out_of_range_field_gets_its_reason_code(base, which, value):
    name, code, (lo, hi) = FIELD_CODES[which]
    inside = lo < value <= hi if name == "omega" else lo <= value <= hi
    assume(not inside)
    fields = {
        "theta_s": base.theta_s,
        "theta_0": base.theta_0,
        "d_c": base.d_c,
        "omega": base.omega,
    }
    fields[name] = value
    assert validate_gait(Gait(**fields), DEFAULT) == code


def test_first_failing_field_is_reported():
    assert validate_gait(Gait(5.0, 5.0, 5.0, 50.0), DEFAULT) == ResultCode.THETA_S_OUT_OF_RANGE
    assert validate_gait(Gait(1.0, 5.0, 5.0, 50.0), DEFAULT) == ResultCode.THETA_0_OUT_OF_RANGE
    assert validate_gait(Gait(1.0, 0.0, 5.0, 50.0), DEFAULT) == ResultCode.DUTY_OUT_OF_RANGE
    assert validate_gait(Gait(1.0, 0.0, 0.5, 0.0), DEFAULT) == ResultCode.OMEGA_OUT_OF_RANGE


@settings(max_examples=200, deadline=None)
@given(ts=st.floats(0, 2), dc=st.floats(0.05, 0.95), om=st.floats(0.01, 20))
def test_leg_speed_check_matches_the_speed_limit(ts, dc, om):
    g = Gait(ts, 0.0, dc, om)
    fastest = max(g.omega_f, g.omega_s)
    code = validate_gait(g, DEFAULT)
    if fastest > 30.0 * (1 + 1e-6):
        assert code == ResultCode.LEG_SPEED_TOO_HIGH
    elif fastest < 30.0 * (1 - 1e-6):
        assert code == ResultCode.ACCEPTED


def test_leg_speed_limit_follows_the_config():
    g = PRESETS["hgk"]  # omega_f ~ 15.7 rad/s
    assert (
        validate_gait(g, FirmwareConfig(max_leg_speed=16.0, stand_speed=2.0)) == ResultCode.ACCEPTED
    )
    assert validate_gait(g, FirmwareConfig(max_leg_speed=15.0)) == ResultCode.LEG_SPEED_TOO_HIGH
    # slow phase too fast (theta_s 2 in 5 % of the period): also rejected
    assert validate_gait(Gait(2.0, 0.0, 0.05, 5.0), DEFAULT) == ResultCode.LEG_SPEED_TOO_HIGH


@pytest.mark.parametrize(
    ("raw", "code"),
    [
        ((2000, 0, 500, 800), ResultCode.ACCEPTED),
        ((2001, 0, 500, 800), ResultCode.THETA_S_OUT_OF_RANGE),
        ((0, 0, 500, 800), ResultCode.ACCEPTED),
        ((-1, 0, 500, 800), ResultCode.THETA_S_OUT_OF_RANGE),
        ((1000, 2000, 500, 800), ResultCode.ACCEPTED),
        ((1000, -2000, 500, 800), ResultCode.ACCEPTED),
        ((1000, 2001, 500, 800), ResultCode.THETA_0_OUT_OF_RANGE),
        ((1000, -2001, 500, 800), ResultCode.THETA_0_OUT_OF_RANGE),
        ((1000, 0, 50, 100), ResultCode.ACCEPTED),
        ((1000, 0, 49, 100), ResultCode.DUTY_OUT_OF_RANGE),
        ((1000, 0, 950, 100), ResultCode.ACCEPTED),
        ((1000, 0, 951, 100), ResultCode.DUTY_OUT_OF_RANGE),
        ((1000, 0, 500, 1), ResultCode.ACCEPTED),
        ((1000, 0, 500, 0), ResultCode.OMEGA_OUT_OF_RANGE),
        ((2000, 0, 500, 2000), ResultCode.ACCEPTED),
        ((2000, 0, 500, 2001), ResultCode.OMEGA_OUT_OF_RANGE),
        ((1000, 0, 950, 2000), ResultCode.LEG_SPEED_TOO_HIGH),
    ],
)
def test_protocol_units_are_validated_on_integers(raw, code):
    assert validate_gait_protocol(*raw, DEFAULT) == code
    # the float path agrees with the integer path at these edges
    assert validate_gait(Gait.from_protocol(*raw), DEFAULT) == code


def test_presets_are_valid_and_quantise_exactly_at_the_ends():
    for g in PRESETS.values():
        assert validate_gait(g, DEFAULT) == ResultCode.ACCEPTED
        q = gait_q(g, 1000)
        assert isinstance(q, GaitQ)
    q = quantize_gaits([2.0], [0.0], [0.5], [8.0], 1000)
    assert int(q.s_q24[0]) == round(2.0 / TAU * ANGLE_ONE)
    assert int(q.pd_q32[0]) == PHASE_ONE // 2
