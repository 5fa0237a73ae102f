"""Firmware core: state machine, faults (PWM exactly 0), watchdog stop, batching."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from core_rig import CFG, HGK, OPT, SGK, TAU, Rig, rig_in

from firmware.clock import TRIPOD_A
from firmware.config import FirmwareConfig, Gait
from firmware.core import Firmware
from firmware.fixedpoint import ANGLE_ONE
from firmware.states import Fault, ModeRequest, ResultCode, State


# ----- state machine --------------------------------------------------------------------------
def test_boot_goes_to_idle_on_the_first_tick_with_pwm_zero():
    fw = Firmware(CFG)
    assert fw.state[0] == State.BOOT
    assert fw.stage_mode(0, ModeRequest.STAND) == ResultCode.WRONG_STATE
    pwm = fw.tick(np.full((1, 6), 1234, np.uint16))
    assert fw.state[0] == State.IDLE and np.all(pwm == 0)
    assert fw.active_gait(0) is None and fw.active_gait_seq[0] == -1


ALLOWED = {
    (State.IDLE, ModeRequest.STAND),
    (State.IDLE, ModeRequest.IDLE),  # rest requests at rest: accepted, nothing changes
    (State.IDLE, ModeRequest.STOP),
    (State.STAND, ModeRequest.RUN),
    (State.STAND, ModeRequest.IDLE),
    (State.STAND, ModeRequest.STOP),
    (State.RUN, ModeRequest.STOP),
    (State.RUN, ModeRequest.STAND),
    (State.STOPPING, ModeRequest.STOP),
    (State.FAULT, ModeRequest.IDLE),
    (State.RUN, ModeRequest.RUN),  # changes nothing
    (State.FAULT, ModeRequest.STOP),  # at rest already: the fault stays latched
}
RESULT_STATE = {
    (State.IDLE, ModeRequest.STAND): State.STAND,
    (State.IDLE, ModeRequest.IDLE): State.IDLE,
    (State.IDLE, ModeRequest.STOP): State.IDLE,
    (State.STAND, ModeRequest.IDLE): State.IDLE,
    (State.STAND, ModeRequest.STOP): State.IDLE,
    (State.RUN, ModeRequest.STOP): State.STOPPING,
    (State.RUN, ModeRequest.STAND): State.STOPPING,
    (State.STOPPING, ModeRequest.STOP): State.STOPPING,
    (State.FAULT, ModeRequest.IDLE): State.IDLE,
    (State.RUN, ModeRequest.RUN): State.RUN,
    (State.FAULT, ModeRequest.STOP): State.FAULT,
}


@pytest.mark.parametrize("state", [State.IDLE, State.STAND, State.RUN, State.STOPPING, State.FAULT])
@pytest.mark.parametrize("request_", list(ModeRequest))
def test_mode_requests_follow_the_transition_table(state, request_):
    rig = rig_in(state)
    fw = rig.fw
    code = fw.stage_mode(0, request_)
    if (state, request_) not in ALLOWED:
        assert code == ResultCode.WRONG_STATE
        rig.tick()
        assert fw.state[0] in (state, State.IDLE)  # STOPPING may finish on its own
        return
    assert code == ResultCode.ACCEPTED
    assert fw.state[0] == state  # nothing changes before the tick boundary
    rig.tick()
    if (state, request_) == (State.STAND, ModeRequest.RUN):
        assert fw.run_pending[0] or fw.state[0] == State.RUN
        rig.until(State.RUN)
    else:
        assert fw.state[0] == RESULT_STATE[(state, request_)]
    if request_ == ModeRequest.IDLE and state == State.FAULT:
        assert fw.faults[0] == 0


def test_unknown_mode_value_and_bad_robot_index_are_rejected_cleanly():
    fw = rig_in(State.IDLE).fw
    assert fw.stage_mode(0, 99) == ResultCode.VALUE_OUT_OF_RANGE
    with pytest.raises(IndexError, match=r"\[0, 0\]"):
        fw.stage_mode(1, ModeRequest.STAND)
    with pytest.raises(ValueError, match="shape"):
        fw.tick(np.zeros((2, 6), np.uint16))
    with pytest.raises(ValueError, match="integer"):
        fw.tick(np.zeros((1, 6)))
    assert fw.stage_gait(0, "sgk", 1) == ResultCode.VALUE_OUT_OF_RANGE  # type: ignore[arg-type]


def test_state_arrays_are_read_only():
    fw = Firmware(CFG)
    with pytest.raises(ValueError):
        fw.state[0] = State.RUN
    with pytest.raises(ValueError):
        fw.tick(np.zeros((1, 6), np.uint16))[0, 0] = 5


def test_run_needs_an_accepted_gait():
    rig = Rig()
    fw = rig.fw
    fw.stage_mode(0, ModeRequest.STAND)
    rig.tick()
    assert fw.stage_mode(0, ModeRequest.RUN) == ResultCode.WRONG_STATE
    assert fw.stage_gait(0, Gait(9.0, 0, 0.5, 8), 3) == ResultCode.THETA_S_OUT_OF_RANGE
    assert fw.stage_mode(0, ModeRequest.RUN) == ResultCode.WRONG_STATE
    assert fw.stage_gait(0, HGK, 4) == ResultCode.ACCEPTED
    assert fw.stage_mode(0, ModeRequest.RUN) == ResultCode.ACCEPTED  # staged gait suffices
    rig.until(State.RUN)
    assert fw.active_gait(0) == HGK and fw.active_gait_seq[0] == 4


def posture_q24(g: Gait) -> np.ndarray:
    """Starting posture (rad, mod 2 pi): A at the slow-phase start, B half a period on."""
    start = g.theta_0 - g.theta_s / 2
    f = 0.5
    b = start + (
        g.theta_s * f / g.d_c
        if f < g.d_c
        else g.theta_s + (TAU - g.theta_s) * (f - g.d_c) / (1 - g.d_c)
    )
    return np.array([start if leg in TRIPOD_A else b for leg in range(6)])


@pytest.mark.parametrize("gait", [SGK, HGK, OPT])
def test_stand_approaches_the_posture_at_bounded_speed_then_run_starts_without_a_step(gait):
    rig = Rig()
    fw = rig.fw
    fw.stage_gait(0, gait, 1)
    fw.stage_mode(0, ModeRequest.STAND)
    fw.stage_mode(0, ModeRequest.STAND)
    rig.tick()
    fw.stage_mode(0, ModeRequest.RUN)
    refs = [fw.theta_ref_q24[0].copy()]
    while fw.state[0] != State.RUN:
        assert fw.state[0] == State.STAND
        rig.tick()
        refs.append(fw.theta_ref_q24[0].copy())
    refs = np.array(refs)
    steps = np.abs(np.diff(refs, axis=0))
    assert steps.max() <= CFG.consts.stand_step_q24
    got = refs[-1] * TAU / ANGLE_ONE
    assert np.allclose(np.remainder(got - posture_q24(gait) + math.pi, TAU) - math.pi, 0, atol=1e-6)
    assert np.all(np.abs(got) <= math.pi + 1e-6)  # nearest posture: legs started at 0
    run_refs = rig.ticks(50)[:, 0]
    assert np.array_equal(run_refs[0], refs[-1])
    d = np.diff(np.concatenate([refs[-1:], run_refs]), axis=0)
    assert d.min() >= 0 and d.max() <= CFG.consts.max_step_q24 + 1
    assert fw.phase_q32[0] > 0


@pytest.mark.parametrize(
    ("request_", "end"), [(ModeRequest.STAND, State.STAND), (ModeRequest.STOP, State.IDLE)]
)
def test_a_stop_finishes_the_cycle_to_the_posture_then_stands_or_rests(request_, end):
    """STAND ends standing (the watchdog still guards it); STOP ends at rest in IDLE, PWM
    exactly 0 and no fault, so a host may stop heartbeating once it sees IDLE."""
    rig = rig_in(State.RUN)
    fw = rig.fw
    posture = None
    fw.stage_mode(0, request_)
    refs = [fw.theta_ref_q24[0].copy()]
    k = 0
    while fw.state[0] not in (State.STAND, State.IDLE):
        rig.tick()
        refs.append(fw.theta_ref_q24[0].copy())
        k += 1
        assert k <= math.ceil(TAU / SGK.omega * 1000) + 2, "stopping took more than one cycle"
    refs = np.array(refs)
    assert np.diff(refs, axis=0).min() >= 0
    posture = refs[-1] * TAU / ANGLE_ONE
    assert np.allclose(
        np.remainder(posture - posture_q24(SGK) + math.pi, TAU) - math.pi, 0, atol=1e-6
    )
    assert fw.phase_q32[0] == 0 and fw.state[0] == end and fw.faults[0] == 0
    if end == State.IDLE:
        rig.ticks(20)
        assert np.all(fw.pwm_q15 == 0) and fw.state[0] == State.IDLE
        assert fw.stage_mode(0, ModeRequest.STAND) == ResultCode.ACCEPTED
        rig.tick()
    else:
        still = rig.ticks(20)[:, 0]
        assert np.all(still == refs[-1])
    assert fw.stage_mode(0, ModeRequest.RUN) == ResultCode.ACCEPTED
    rig.until(State.RUN)


def test_stop_while_stopping_to_stand_ends_at_rest():
    rig = rig_in(State.RUN)
    fw = rig.fw
    assert fw.stage_mode(0, ModeRequest.STAND) == ResultCode.ACCEPTED
    rig.tick()
    assert fw.state[0] == State.STOPPING
    assert fw.stage_mode(0, ModeRequest.STOP) == ResultCode.ACCEPTED
    rig.until(State.IDLE)
    assert fw.faults[0] == 0


# ----- faults: PWM exactly 0 on the next tick -----------------------------------------------------
@pytest.mark.parametrize("state", [State.IDLE, State.STAND, State.RUN, State.STOPPING])
def test_estop_gives_pwm_zero_on_the_next_tick(state):
    rig = rig_in(state)
    fw = rig.fw
    # make the output non-zero: pull the encoders away from the reference
    if state != State.IDLE:
        pwm = rig.tick((rig.counts.astype(np.int64) + 300).astype(np.uint16))
        assert np.any(pwm != 0)
    fw.stage_estop()
    pwm = rig.tick((rig.counts.astype(np.int64) + 300).astype(np.uint16))
    assert np.all(pwm == 0) and np.all(fw.pwm_q15 == 0)
    assert fw.state[0] == State.FAULT and fw.faults[0] & Fault.ESTOP
    for _ in range(5):
        assert np.all(rig.tick((rig.counts.astype(np.int64) + 300).astype(np.uint16)) == 0)


def test_fault_is_latched_until_cleared_from_idle_request():
    rig = rig_in(State.RUN)
    fw = rig.fw
    fw.stage_estop(0)
    rig.tick()
    assert fw.stage_mode(0, ModeRequest.STAND) == ResultCode.WRONG_STATE
    assert fw.stage_gait(0, HGK, 9) == ResultCode.WRONG_STATE
    assert fw.active_gait(0) == SGK
    rig.ticks(10)
    assert fw.state[0] == State.FAULT and fw.faults[0] == Fault.ESTOP
    assert fw.stage_mode(0, ModeRequest.IDLE) == ResultCode.ACCEPTED
    rig.tick()
    assert fw.state[0] == State.IDLE and fw.faults[0] == 0
    assert fw.stage_mode(0, ModeRequest.STAND) == ResultCode.ACCEPTED


def test_stall_fault_after_the_time_limit_with_pwm_zero():
    cfg = CFG.replace(stall_time_s=0.05, stall_error_rad=0.2)
    rig = rig_in(State.RUN, cfg)
    fw = rig.fw
    stuck = rig.counts.copy()  # the motors seize here
    ticks_over = 0
    for _ in range(2000):
        pwm = fw.tick(stuck)
        if fw.state[0] == State.FAULT:
            break
        if np.abs(fw.error_q24[0]).max() > cfg.consts.stall_error_q24:
            ticks_over += 1
        assert np.any(pwm != 0)
    assert fw.state[0] == State.FAULT and fw.faults[0] == Fault.STALL
    assert np.all(pwm == 0)
    assert ticks_over == cfg.consts.stall_ticks - 1  # the 50th tick over the limit faults


@pytest.mark.parametrize("state", [State.IDLE, State.RUN])
@pytest.mark.parametrize("jump_sign", [1, -1])
def test_encoder_jump_fault_on_the_tick_it_is_seen(state, jump_sign):
    rig = rig_in(state)
    fw = rig.fw
    limit = CFG.consts.jump_counts
    base = fw.tick(rig.counts) is not None and rig.counts.astype(np.int64)
    ok = base.copy()
    ok[0, 2] += jump_sign * limit  # the largest allowed change
    fw.tick((ok % 65536).astype(np.uint16))
    assert fw.faults[0] == 0
    bad = ok.copy()
    bad[0, 4] += jump_sign * (limit + 1)
    pwm = fw.tick((bad % 65536).astype(np.uint16))
    assert fw.state[0] == State.FAULT and fw.faults[0] == Fault.ENCODER_JUMP
    assert np.all(pwm == 0)


def test_watchdog_in_stand_faults_after_the_timeout():
    cfg = FirmwareConfig(watchdog_timeout_ms=20)
    rig = rig_in(State.IDLE, cfg)
    fw = rig.fw
    fw.stage_gait(0, SGK, 1)
    fw.stage_mode(0, ModeRequest.STAND)
    rig.tick()  # enters STAND: the watchdog starts
    for k in range(100):  # fed: stays up
        fw.feed_watchdog(0)
        assert np.any(rig.tick() != 0) or k == 0
        assert fw.state[0] == State.STAND
    ticks = 0
    while fw.state[0] != State.FAULT and ticks < 100:
        pwm = rig.tick()
        ticks += 1
    assert ticks == 20 and fw.faults[0] == Fault.WATCHDOG and np.all(pwm == 0)


def test_watchdog_in_run_stops_to_the_posture_then_faults():
    cfg = FirmwareConfig(watchdog_timeout_ms=10)
    rig = Rig(cfg)
    fw = rig.fw
    rig.run_fed(SGK)
    for _ in range(10):
        rig.tick()
    assert fw.state[0] == State.STOPPING and fw.faults[0] == Fault.WATCHDOG
    assert fw.stage_mode(0, ModeRequest.RUN) == ResultCode.WRONG_STATE
    refs = [fw.theta_ref_q24[0].copy()]
    while fw.state[0] == State.STOPPING:
        pwm = rig.tick()
        refs.append(fw.theta_ref_q24[0].copy())
    assert fw.state[0] == State.FAULT and np.all(pwm == 0)
    assert np.diff(np.array(refs), axis=0).min() >= 0
    posture = refs[-1] * TAU / ANGLE_ONE
    assert np.allclose(
        np.remainder(posture - posture_q24(SGK) + math.pi, TAU) - math.pi, 0, atol=1e-6
    )


# ----- one code path for one robot or many -------------------------------------------------------
def test_n_robots_together_are_bit_identical_to_n_single_runs():
    gaits = [SGK, HGK, OPT, Gait(0.0, 0.4, 0.3, 5.0), Gait(1.7, -1.2, 0.7, 11.0)]
    configs = [
        CFG,
        CFG.replace(kp=12.0),
        CFG.replace(zero_offset_rad=(0.3, -0.2, 0, 0, 1.0, -1.0)),
        CFG.replace(velocity_filter_shift=3, stand_speed=4.0),
        CFG.replace(stall_time_s=0.02, stall_error_rad=0.1),
    ]
    n = len(gaits)
    rng = np.random.default_rng(7)
    script = [rng.integers(-40, 41, size=(n, 6)) for _ in range(2500)]  # per-tick noise
    fields = (
        "state",
        "faults",
        "theta_q24",
        "theta_ref_q24",
        "omega_ref_q16",
        "omega_est_q16",
        "error_q24",
        "phase_q32",
        "cycle_count",
        "active_gait_seq",
        "tick_count",
    )

    def drive(fw: Firmware, lanes: list[int]) -> list[tuple]:
        counts = np.zeros((len(lanes), 6), np.int64)
        trace = []
        for k, noise in enumerate(script):
            for i, lane in enumerate(lanes):
                if k == 1:
                    fw.stage_config(i, configs[lane])
                if k == 3:
                    fw.stage_gait(i, gaits[lane], lane)
                    fw.stage_mode(i, ModeRequest.STAND)
                if k == 200 + 50 * lane:
                    fw.stage_mode(i, ModeRequest.RUN)
                if k == 1500 + 100 * lane:
                    fw.stage_gait(i, gaits[(lane + 1) % n], 10 + lane)
                if k == 2200 and lane == 2:
                    fw.stage_estop(i)
                if k == 2300 + lane:
                    fw.stage_mode(i, ModeRequest.STOP)
            pwm = fw.tick((counts % 65536).astype(np.uint16))
            # a crude plant: counts follow the reference with a lag, plus per-lane noise
            target = np.zeros_like(counts)
            for i in range(len(lanes)):
                c = fw.config(i).consts
                leg = fw.theta_ref_q24[i] - np.array(c.zero_offset_q24)
                target[i] = np.array(c.direction_sign) * leg * c.counts_per_leg_turn // ANGLE_ONE
            counts += np.clip((target - counts) // 2 + noise[lanes], -500, 500) + pwm // 8192
            trace.append(tuple(np.array(getattr(fw, f)).copy() for f in fields) + (pwm.copy(),))
        return trace

    together = drive(Firmware(CFG, n), list(range(n)))
    for lane in range(n):
        alone = drive(Firmware(CFG, 1), [lane])
        for k, (a, b) in enumerate(zip(together, alone, strict=True)):
            for f, x, y in zip((*fields, "pwm"), a, b, strict=True):
                assert np.array_equal(x[lane], y[0]), (lane, k, f)
    states = np.array([t[0] for t in together])  # (ticks, lanes)
    print("final states", states[-1].tolist(), "faults", together[-1][1].tolist())
    assert all(State.RUN in states[:, lane] for lane in range(n))  # every lane really ran
    assert states[-1, 2] == State.FAULT  # the e-stopped lane
    assert len({int(x) for x in states[-1]}) > 1  # the lanes ended in different states


# ----- watchdog stop bound ---------------------------------------------------------------------------
SLOW = Gait(1.1, -0.5, 0.45, 0.5)  # one cycle takes 12.6 s


def run_then_starve(cfg: FirmwareConfig, gait: Gait) -> Rig:
    """A lane in RUN with ``gait`` that stops being fed: returns on the watchdog timeout tick."""
    rig = Rig(cfg)
    fw = rig.fw
    rig.run_fed(gait)
    for _ in range(200):
        fw.feed_watchdog(0)
        rig.tick()
    for _ in range(10_000):
        rig.tick()
        if fw.faults[0] & Fault.WATCHDOG:
            return rig
    raise AssertionError("the watchdog never timed out")


@pytest.mark.parametrize("stop_s", [2.0, 0.25])
def test_watchdog_stop_is_bounded_in_time_on_a_slow_gait(stop_s):
    cfg = FirmwareConfig(watchdog_timeout_ms=20, watchdog_stop_s=stop_s, stand_speed=8.0)
    rig = run_then_starve(cfg, SLOW)
    fw = rig.fw
    assert fw.state[0] == State.STOPPING
    refs = [fw.theta_ref_q24[0].copy()]
    ticks = 0
    while fw.state[0] == State.STOPPING:
        pwm = rig.tick()
        refs.append(fw.theta_ref_q24[0].copy())
        ticks += 1
        assert ticks <= 100_000
    # the cycle is far from finished, but the stop ends on the bound: FAULT, PWM exactly 0
    assert ticks == cfg.consts.watchdog_stop_ticks == round(stop_s * 1000)
    assert fw.state[0] == State.FAULT and fw.faults[0] == Fault.WATCHDOG
    assert np.all(pwm == 0) and np.all(fw.pwm_q15 == 0)
    # while stopping the legs only went forward (on the FAULT tick the reference follows the
    # measured angle, as in every undriven state)
    assert np.diff(np.array(refs[:-1]), axis=0).min() >= 0
    assert fw.phase_q32[0] != 0  # it did not get to the posture
    assert np.all(rig.tick() == 0)


def test_watchdog_stop_of_zero_faults_on_the_timeout_tick():
    rig = run_then_starve(FirmwareConfig(watchdog_timeout_ms=20, watchdog_stop_s=0.0), SGK)
    assert rig.fw.state[0] == State.FAULT and np.all(rig.fw.pwm_q15 == 0)


def test_watchdog_stop_that_finishes_in_time_still_reaches_the_posture():
    cfg = FirmwareConfig(watchdog_timeout_ms=20, watchdog_stop_s=2.0, stand_speed=8.0)
    rig = run_then_starve(cfg, SGK)  # one cycle = 0.79 s < 2 s
    fw = rig.fw
    ticks = 0
    while fw.state[0] == State.STOPPING:
        rig.tick()
        ticks += 1
    assert ticks < cfg.consts.watchdog_stop_ticks
    assert fw.state[0] == State.FAULT and fw.phase_q32[0] == 0


def test_stand_speed_reference_is_the_rounded_angle_step():
    """The ANGLE-per-tick -> SPEED conversion in the tick is fixedpoint's shift_round."""
    rig = Rig()
    fw = rig.fw
    fw.stage_gait(0, OPT, 1)
    fw.stage_mode(0, ModeRequest.STAND)
    rig.tick()
    prev = fw.theta_ref_q24[0].copy()
    for _ in range(30):
        rig.tick()
        step = fw.theta_ref_q24[0] - prev
        prev = fw.theta_ref_q24[0].copy()
        expected = [
            math.floor(Fraction(int(d) * fw.tick_hz, 1 << 8) + Fraction(1, 2)) for d in step
        ]
        assert fw.omega_ref_q16[0].tolist() == expected
        assert np.any(step != 0)
