"""The safety rules in the adaptive gait mode, leaving it, and its command checks (issue 23,
point 3; firmware.adapt, firmware.staging).

Twin lanes of one board-less firmware on ideal motors (adaptive_helpers.IDEAL_CFG): both run
the host's gait and read the same resistances, lane 0 in the mode; once the mode has changed
lane 0's gait, both get the same event. Where a rule acts at once (e-stop, encoder jump, a
watchdog timeout with no stop time) the two lanes' states and their PWM-0 ticks are the same
tick for tick; where its timing follows the reference (a stall, a controlled stop) the states
come in the same order and each lane meets the rule's own bound. Then leaving the mode, a
host gait in it, and the commands' checks (an enable in STAND arms the mode for RUN).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from adaptive_helpers import (
    IDEAL_CFG,
    clock_gait,
    quantised,
    raws_of,
    set_resistance,
    start_ideal,
)
from core_rig import HGK, SGK, Rig, rig_in
from test_clock import check_motion

from firmware.adapt import ADAPT_ENABLE
from firmware.config import FirmwareConfig, Gait
from firmware.core import Firmware
from firmware.fixedpoint import ANGLE_ONE
from firmware.states import Fault, ModeRequest, ResultCode, State

#: [N/m] a packed ground's resistance (the default table's last row) and a loose one's
PACKED_K, LOOSE_K = 80.0, 40.0
HOST = HGK
ACCEPTED = ResultCode.ACCEPTED


def twin(cfg: FirmwareConfig = IDEAL_CFG, host: Gait = HOST, feed: bool = False) -> Rig:
    """Two lanes in RUN on ``host``, lane 0 in the mode, after the mode's first change."""
    rig = Rig(cfg, 2)
    fw = rig.fw
    start_ideal(rig, [host, host], feed=feed)
    for r in (0, 1):
        set_resistance(rig, r, PACKED_K)
    assert fw.stage_adapt(0, True) == ACCEPTED
    gen = int(fw.gait_gen[0])
    for _ in range(10 * cfg.consts.tick_hz):
        if feed:
            fw.feed_watchdog(0)
            fw.feed_watchdog(1)
        rig.tick()
        if fw.gait_gen[0] != gen:
            break
    assert fw.adapt_on[0] == 1 and fw.adapt_on[1] == 0
    assert (fw.gait_raws[0] != fw.gait_raws[1]).any(), "the mode never changed the gait"
    assert (fw.state == State.RUN).all()
    return rig


@dataclasses.dataclass
class Trace:
    state: np.ndarray  # (T, 2)
    faults: np.ndarray  # (T, 2)
    pwm_zero: np.ndarray  # (T, 2) every leg's PWM exactly 0
    adapt_on: np.ndarray  # (T, 2)
    raws: np.ndarray  # (T, 2, 4)
    theta_ref: np.ndarray  # (T, 2, 6)
    omega_ref: np.ndarray  # (T, 2, 6)
    error: np.ndarray  # (T, 2, 6)


def follow(rig: Rig, ticks: int, counts: np.ndarray | None = None) -> Trace:
    """``ticks`` ticks on ideal motors (or on ``counts``, held), row 0 the state before."""
    fw = rig.fw
    rows = []

    def grab(pwm: np.ndarray) -> None:
        rows.append((fw.state.copy(), fw.faults.copy(), (pwm == 0).all(axis=1),
                     fw.adapt_on.copy(), fw.gait_raws.copy(), fw.theta_ref_q24.copy(),
                     fw.omega_ref_q16.copy(), fw.error_q24.copy()))  # fmt: skip

    grab(fw.pwm_q15)
    for _ in range(ticks):
        grab(rig.tick(counts))
    return Trace(*(np.array(x) for x in zip(*rows, strict=True)))


def runs(states: np.ndarray) -> list[int]:
    """The states in the order they came, each once per stay."""
    return [int(s) for i, s in enumerate(states) if i == 0 or s != states[i - 1]]


def assert_twins_agree(tr: Trace) -> None:
    assert np.array_equal(tr.state[:, 0], tr.state[:, 1])
    assert np.array_equal(tr.faults[:, 0], tr.faults[:, 1])
    assert np.array_equal(tr.pwm_zero[:, 0], tr.pwm_zero[:, 1])


def assert_mode_ended_on_the_host_gait(tr: Trace, host: Gait = HOST) -> None:
    assert tr.adapt_on[-1, 0] == 0
    assert (tr.raws[-1, 0] == raws_of(host)).all()


def test_estop_in_the_mode_acts_as_without_it():
    rig = twin()
    rig.fw.stage_estop()
    tr = follow(rig, 50)
    assert_twins_agree(tr)
    assert (tr.state[1:] == State.FAULT).all() and (tr.faults[1:] == Fault.ESTOP).all()
    assert tr.pwm_zero[1:].all()
    assert (tr.adapt_on[1:, 0] == 0).all()
    assert_mode_ended_on_the_host_gait(tr)


def test_an_encoder_jump_in_the_mode_acts_as_without_it():
    rig = twin()
    counts = rig.fw.fw.counts_in.copy()  # the registers as the last tick read them
    counts[:, 4] += IDEAL_CFG.consts.jump_counts + 1
    pwm = rig.tick((counts % 65536).astype(np.uint16))
    assert (pwm == 0).all()
    tr = follow(rig, 20)
    assert_twins_agree(tr)
    assert (tr.state == State.FAULT).all() and (tr.faults == Fault.ENCODER_JUMP).all()
    assert_mode_ended_on_the_host_gait(tr)


def test_a_watchdog_timeout_with_no_stop_time_acts_as_without_it():
    cfg = IDEAL_CFG.replace(watchdog_timeout_ms=20, watchdog_stop_s=0.0)
    rig = twin(cfg, feed=True)
    tr = follow(rig, 100)  # no feeds from here
    assert_twins_agree(tr)
    assert runs(tr.state[:, 0]) == [State.RUN, State.FAULT]
    assert (tr.faults[-1] == Fault.WATCHDOG).all()
    t_fault = int(np.flatnonzero(tr.state[:, 0] == State.FAULT)[0])
    assert t_fault == cfg.consts.watchdog_ticks  # the last feed's tick is the count's 0
    assert tr.pwm_zero[t_fault:].all() and not tr.pwm_zero[:t_fault].any()
    assert (tr.adapt_on[t_fault:, 0] == 0).all() and (tr.adapt_on[:t_fault, 0] == 1).all()
    assert_mode_ended_on_the_host_gait(tr)


@pytest.mark.parametrize("cause", ["watchdog", "stop request"])
def test_a_controlled_stop_in_the_mode_ends_at_the_host_gaits_posture(cause):
    """The watchdog's stop (or a host's STOP): RUN -> STOPPING on the same tick for both
    lanes; the mode ends there and the stop finishes the host's gait to its posture, in the
    watchdog's time bound, with no step in the reference; then FAULT (or IDLE)."""
    watchdog = cause == "watchdog"
    cfg = IDEAL_CFG.replace(watchdog_timeout_ms=20) if watchdog else IDEAL_CFG
    rig = twin(cfg, feed=watchdog)
    if not watchdog:
        for r in (0, 1):
            assert rig.fw.stage_mode(r, ModeRequest.STOP) == ACCEPTED
    tr = follow(rig, 2 * cfg.consts.watchdog_stop_ticks)
    end = State.FAULT if watchdog else State.IDLE
    for r in (0, 1):
        assert runs(tr.state[:, r]) == [State.RUN, State.STOPPING, end]
    stopping = np.flatnonzero(tr.state[:, 0] == State.STOPPING)
    assert np.array_equal(stopping[:1], np.flatnonzero(tr.state[:, 1] == State.STOPPING)[:1])
    assert (tr.adapt_on[stopping[0] :, 0] == 0).all()
    assert len(stopping) <= cfg.consts.watchdog_stop_ticks + 1
    last = stopping[-1] + 1  # the first tick at rest
    check_motion(tr.theta_ref[:last, 0], tr.omega_ref[1:last, 0], cfg)
    posture = [
        tr.theta_ref[np.flatnonzero(tr.state[:, r] == end)[0], r] % ANGLE_ONE for r in (0, 1)
    ]
    assert np.array_equal(*posture)
    if watchdog:
        assert tr.pwm_zero[last:].all()
    assert_mode_ended_on_the_host_gait(tr)


def test_a_stall_in_the_mode_faults_by_the_same_rule():
    """The motors seize (the counts held): each lane faults on its stall_ticks-th tick in a
    row over the error limit, PWM 0 from then on."""
    cfg = IDEAL_CFG.replace(stall_time_s=0.05, stall_error_rad=0.2)
    rig = twin(cfg)
    tr = follow(rig, 400, counts=rig.counts.copy())
    lim = cfg.consts.stall_error_q24
    for r in (0, 1):
        assert runs(tr.state[:, r]) == [State.RUN, State.FAULT]
        t_fault = int(np.flatnonzero(tr.state[:, r] == State.FAULT)[0])
        over = (np.abs(tr.error[1:t_fault, r]) > lim).any(axis=1)
        assert over.sum() == cfg.consts.stall_ticks - 1
        assert tr.faults[t_fault, r] == Fault.STALL
        # the stall is found after the mode's step (the PD step): it ends on the next tick
        assert (tr.adapt_on[t_fault + 1 :, r] == 0).all()
        assert tr.pwm_zero[t_fault:, r].all() and not tr.pwm_zero[:t_fault, r].any()
    assert_mode_ended_on_the_host_gait(tr)


# ----- leaving the mode ------------------------------------------------------------------------
def test_leaving_restores_the_host_gait_without_a_step():
    cfg = IDEAL_CFG
    rig = twin(cfg)
    fw = rig.fw
    before = follow(rig, 2000)
    assert (fw.gait_raws[0] != raws_of(HOST)).any()
    gen = int(fw.gait_gen[0])
    assert fw.stage_adapt(0, False) == ACCEPTED
    after = follow(rig, 2000)
    assert fw.adapt_on[0] == 0 and fw.gait_gen[0] == gen + 1
    assert (fw.gait_raws[0] == raws_of(HOST)).all()
    assert clock_gait(rig, 0) == clock_gait(rig, 1) == quantised(HOST, cfg)
    refs = np.concatenate([before.theta_ref[:, 0], after.theta_ref[1:, 0]])
    omegas = np.concatenate([before.omega_ref[:, 0], after.omega_ref[1:, 0]])
    check_motion(refs, omegas, cfg)
    assert (after.raws[1:, 0] == raws_of(HOST)).all()  # no decision after it


def test_leaving_restores_a_host_gait_off_the_command_grid():
    """A host gait with parts below a GAIT_CMD unit (the staging API takes SI floats): the mode
    goes to another row and back to the row whose raws are the host's; leaving must put the
    host's own quantised gait back in the clock, as the twin that never entered runs it."""
    host = Gait(0.8504, 0.1304, 0.5604, 8.0)
    table = ((0.0, 0.85, 0.13, 0.56), (60.0, 1.30, -0.55, 0.65))
    cfg = IDEAL_CFG.replace(tick_hz=250, adapt_table=table)
    rig = twin(cfg, host=host)
    fw = rig.fw
    follow(rig, 3000)  # to the packed row
    assert (fw.gait_raws[0, :3] == (1300, -550, 650)).all()
    for r in (0, 1):
        set_resistance(rig, r, LOOSE_K)
    follow(rig, 3000)  # back to the loose row: the host's raws
    assert (fw.gait_raws[0] == raws_of(host)).all() and fw.adapt_on[0] == 1
    assert fw.stage_adapt(0, False) == ACCEPTED
    rig.tick()
    assert fw.adapt_on[0] == 0
    assert clock_gait(rig, 0) == clock_gait(rig, 1) == quantised(host, cfg)


def test_a_host_gait_in_the_mode_ends_it_with_the_new_gait():
    cfg = IDEAL_CFG
    rig = twin(cfg)
    fw = rig.fw
    before = follow(rig, 100)
    assert fw.stage_gait(0, SGK, 2) == ACCEPTED
    after = follow(rig, 3000)
    assert (after.adapt_on[1:, 0] == 0).all()
    assert (after.raws[1:, 0] == raws_of(SGK)).all()
    assert clock_gait(rig, 0) == quantised(SGK, cfg)
    refs = np.concatenate([before.theta_ref[:, 0], after.theta_ref[1:, 0]])
    check_motion(refs, np.concatenate([before.omega_ref[:, 0], after.omega_ref[1:, 0]]), cfg)


# ----- the commands' checks ----------------------------------------------------------------------
@pytest.mark.parametrize("state", [State.IDLE, State.STOPPING, State.FAULT])
def test_enable_is_refused_outside_run_and_stand(state):
    rig = rig_in(state, IDEAL_CFG)
    fw = rig.fw
    assert fw.stage_adapt(0, True) == ResultCode.WRONG_STATE
    assert fw.stage_adapt(0, False) == ACCEPTED  # leaving is accepted in every state
    rig.tick()
    assert fw.adapt_on[0] == 0


def to_run(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """RUN from STAND; the state and adapt_on after every tick until RUN ran a cycle."""
    fw = rig.fw
    assert fw.stage_mode(0, ModeRequest.RUN) == ACCEPTED
    rows = []
    for _ in range(5000):
        rig.tick()
        rows.append((int(fw.state[0]), int(fw.adapt_on[0])))
        if fw.state[0] == State.RUN and fw.cycle_count[0] > 1:
            states, on = np.array(rows).T
            return states, on
    raise AssertionError("never ran a cycle")


def test_an_enable_in_stand_starts_the_mode_with_run():
    """Armed in STAND, the mode starts with RUN: RUN begins at the end of a tick (the clock
    step), the mode on the next tick, before the clock first advances."""
    rig = rig_in(State.STAND, IDEAL_CFG)
    set_resistance(rig, 0, PACKED_K)
    assert rig.fw.stage_adapt(0, True) == ACCEPTED
    rig.tick()
    assert rig.fw.adapt_on[0] == 0  # armed, not running
    cycles = int(rig.fw.cycle_count[0])
    states, on = to_run(rig)
    first = int(np.flatnonzero(states == State.RUN)[0])
    assert not on[:first].any() and on[first + 1 :].all()
    assert rig.fw.cycle_count[0] > cycles and rig.fw.gait_gen[0] > 1  # it changed the gait


def test_a_rest_drops_an_armed_mode():
    rig = rig_in(State.STAND, IDEAL_CFG)
    fw = rig.fw
    assert fw.stage_adapt(0, True) == ACCEPTED
    rig.tick()
    assert fw.stage_mode(0, ModeRequest.IDLE) == ACCEPTED
    rig.tick()
    assert fw.stage_mode(0, ModeRequest.STAND) == ACCEPTED
    rig.tick()
    states, on = to_run(rig)
    assert (states[-1] == State.RUN) and not on.any()


def test_a_box_staged_while_the_mode_is_armed_never_lets_the_gait_leave_it():
    """Armed in STAND the mode's box is fixed as while it runs (stage_adapt_box: WRONG_STATE
    while the mode runs or is armed), so the enable's check, the host's gait in the box,
    still holds when RUN starts it: every gait it applies lies in the box in force."""
    rig = rig_in(State.STAND, IDEAL_CFG)  # SGK: theta_s 1.1 rad
    fw = rig.fw
    set_resistance(rig, 0, PACKED_K)
    assert fw.stage_adapt(0, True) == ACCEPTED
    rig.tick()
    code = fw.stage_adapt_box(0, (1.8, 1.9), (-2.0, 2.0), (0.05, 0.95))
    to_run(rig)
    tr = follow(rig, 3000)
    box = fw.adapt_box(0)
    applied = tr.raws[tr.adapt_on[:, 0] == 1, 0, :3]
    assert len(applied) and (box[0::2] <= applied).all() and (applied <= box[1::2]).all(), (
        f"gaits {np.unique(applied, axis=0).tolist()} outside the box {box.tolist()}"
    )
    assert code == ResultCode.WRONG_STATE


def test_enable_is_refused_before_the_first_tick():
    fw = Firmware(IDEAL_CFG)  # BOOT until its first tick
    assert fw.stage_adapt(0, True) == ResultCode.WRONG_STATE


@pytest.mark.parametrize("var", [0, 1, 2])
@pytest.mark.parametrize("side", ["below", "above"])
def test_enable_is_refused_with_the_host_gait_outside_the_box(var, side):
    rig = rig_in(State.RUN, IDEAL_CFG)
    fw = rig.fw
    host = raws_of(SGK)[:3] / 1000  # rig_in runs SGK
    box = [[v - 0.1, v + 0.1] for v in host]
    box[var] = (
        [host[var] + 0.01, host[var] + 0.1]
        if side == "below"
        else [host[var] - 0.1, host[var] - 0.01]
    )
    assert fw.stage_adapt_box(0, *box) == ACCEPTED
    assert fw.stage_adapt(0, True) == ResultCode.VALUE_OUT_OF_RANGE
    rig.tick()
    assert (
        fw.adapt_box(0)[2 * var : 2 * var + 2] == np.floor(np.array(box[var]) * 1000 + 0.5)
    ).all()
    assert fw.stage_adapt(0, True) == ResultCode.VALUE_OUT_OF_RANGE  # the box in force
    rig.tick()
    assert fw.adapt_on[0] == 0


def test_the_box_is_refused_while_the_mode_runs_or_is_about_to():
    rig = rig_in(State.RUN, IDEAL_CFG)
    fw = rig.fw
    full = ((0.0, 2.0), (-2.0, 2.0), (0.05, 0.95))
    assert fw.stage_adapt(0, True) == ACCEPTED
    assert fw.fw.adapt_on[0] == 0 and fw.staged.adapt_req[0] == ADAPT_ENABLE
    assert fw.stage_adapt_box(0, *full) == ResultCode.WRONG_STATE  # an enable is parked
    rig.tick()
    assert fw.adapt_on[0] == 1
    assert fw.stage_adapt_box(0, *full) == ResultCode.WRONG_STATE
    assert fw.stage_adapt(0, False) == ACCEPTED
    rig.tick()
    assert fw.adapt_on[0] == 0
    assert fw.stage_adapt_box(0, *full) == ACCEPTED
    fw.stage_estop(0)
    rig.tick()
    assert fw.stage_adapt_box(0, *full) == ResultCode.WRONG_STATE  # FAULT
