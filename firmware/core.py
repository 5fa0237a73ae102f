# over ~450 lines: the tick's steps, the state they read and its owner, as one MCU C file
"""The firmware: named state for N robots and the compiled control tick in its fixed order.

Commands from the bus never touch live control state: the staging API
(``firmware.staging.StagingMixin``: ``stage_*``, ``feed_watchdog``) validates a complete
command *now* and parks it in the robot's staging record (``firmware.staging.STAGED_FIELDS``);
the tick swaps parked commands in at its start. Every component's state is one record per
robot (``firmware.memory``); lanes never interact, so lane i of an N-robot run is
bit-identical to a one-robot run with lane i's inputs.

The tick is :func:`firmware_tick`, a numba kernel (``firmware.jit``) on one robot, written as
the MCU's C would be: one function per step, called in the documented order, each reading
and writing only the records it is given:

* ``FirmwareState`` (:data:`FIRMWARE_STATE_FIELDS`) -- the state machine, watchdog, encoder
  extension, references, estimates, PD outputs;
* ``FirmwareConsts`` (:data:`FIRMWARE_CONSTS_FIELDS`) -- integer constants derived from a
  configuration, live and staged;
* the clock's own ``ClockState`` (``firmware.clock.CLOCK_FIELDS``).

``Firmware.tick()`` runs it once for every robot; the emulator and the batch rig call the
same kernel inside the one tick loop (``emulator.ticks``).
"""

from __future__ import annotations

import numpy as np

from firmware import codec as P
from firmware.adapt import (
    ADAPT_CONSTS_FIELDS,
    ADAPT_DISABLE,
    ADAPT_ENABLE,
    ADAPT_INITIAL,
    ADAPT_STATE_FIELDS,
    adapt_arm,
    adapt_leave,
    step_adapt,
)
from firmware.clock import (
    GAITQ_FIELDS,
    N_LEGS,
    BuehlerClock,
    ClockState,
    clock_load,
    clock_reset_to_posture,
    clock_step,
    clock_switch,
)
from firmware.config import FirmwareConfig, Gait
from firmware.fixedpoint import ANGLE_TO_SPEED_SHIFT, saturate, shift_round, wrap_i16, wrap_u16
from firmware.ground import GROUND_CONSTS_FIELDS, GROUND_STATE_FIELDS, UNKNOWN, step_ground
from firmware.jit import compile_lock, inlined, kernel
from firmware.load_estimator import LOAD_CONSTS_FIELDS, LOAD_STATE_FIELDS, step_load
from firmware.memory import Field, Records, allocate, copy_fields, copy_record, kernel_view
from firmware.pd import (
    count_delta,
    counts_to_angle_q24,
    pd_law,
    stall_update,
    tracking_error,
    velocity_update,
)
from firmware.staging import Staged, StagingMixin
from firmware.states import Fault, ModeRequest, State

BOOT, IDLE, STAND, RUN, STOPPING, FAULT = (int(s) for s in State)
F_WATCHDOG = int(Fault.WATCHDOG)
F_ESTOP = int(Fault.ESTOP)
F_STALL = int(Fault.STALL)
F_ENCODER_JUMP = int(Fault.ENCODER_JUMP)
REQ_IDLE, REQ_STAND, REQ_RUN, REQ_STOP = (
    int(ModeRequest.IDLE),
    int(ModeRequest.STAND),
    int(ModeRequest.RUN),
    int(ModeRequest.STOP),
)


#: Live firmware state, one record per robot (``FirmwareState``).
FIRMWARE_STATE_FIELDS: tuple[Field, ...] = (
    ("state", np.int64, ()),  # State (firmware.states)
    ("faults", np.int64, ()),  # Fault bits latched since the last clear
    ("tick_count", np.int64, ()),  # control ticks run since boot
    ("active_seq", np.int64, ()),  # sequence counter of the active gait; -1: none yet
    ("has_gait", np.int64, ()),  # 1 once a gait was accepted
    ("slot", np.int64, ()),  # gait slot (0/1) of the active gait (Firmware._gait_slots)
    ("wd_left", np.int64, ()),  # [ticks] watchdog ticks left before a timeout
    ("wd_stop_left", np.int64, ()),  # [ticks] left of a watchdog stop before FAULT
    ("run_pending", np.int64, ()),  # 1: RUN asked, waiting for the legs to reach the posture
    ("need_posture", np.int64, ()),  # 1: the clock step computes the STAND posture
    ("entered_stand", np.int64, ()),  # 1: STAND entered this tick (references follow the legs)
    ("config_gen", np.int64, ()),  # configurations swapped in since boot
    ("stop_to_idle", np.int64, ()),  # 1: the stop in progress ends at rest in IDLE, not STAND
    ("gait_raws", np.int64, (4,)),  # GAIT_CMD raw values of the active gait (GAIT_STATUS)
    ("counts_in", np.int64, (N_LEGS,)),  # [counts] encoder registers as read this tick
    ("last16", np.int64, (N_LEGS,)),  # [counts] last 16-bit encoder register
    ("multi", np.int64, (N_LEGS,)),  # [counts] multi-turn motor counts
    ("theta_q24", np.int64, (N_LEGS,)),  # [ANGLE Q24] measured leg angle, leg coordinates
    ("theta_ref_q24", np.int64, (N_LEGS,)),  # [ANGLE Q24] commanded leg angle
    ("omega_ref_q16", np.int64, (N_LEGS,)),  # [SPEED Q16] commanded leg speed
    ("omega_est_q16", np.int64, (N_LEGS,)),  # [SPEED Q16] estimated leg speed
    ("error_q24", np.int64, (N_LEGS,)),  # [ANGLE Q24] theta_ref - theta
    ("pwm_q15", np.int64, (N_LEGS,)),  # [DUTY Q15] PWM output, motor coordinates
    ("stand_target_q24", np.int64, (N_LEGS,)),  # [ANGLE Q24] the STAND posture's angles
    ("stall_count", np.int64, (N_LEGS,)),  # [ticks] consecutive ticks over the stall error
    *LOAD_STATE_FIELDS,  # the load estimator's (firmware.load_estimator): load_q24 etc.
    *GROUND_STATE_FIELDS,  # the stroke classifier's (firmware.ground): stroke_class etc.
    *ADAPT_STATE_FIELDS,  # the adaptive mode's (firmware.adapt): adapt_on, gait_gen etc.
)
FirmwareState = Records  # FIRMWARE_STATE_FIELDS records

#: Integer constants of each robot's configuration (``FirmwareConstants``), one record per
#: robot (``FirmwareConsts``); the live ones and the staged ones (a configuration parked for
#: the next tick) have this layout.
FIRMWARE_CONSTS_FIELDS: tuple[Field, ...] = (
    ("tick_hz", np.int64, ()),  # [Hz] control tick rate
    ("cpl", np.int64, ()),  # [counts] encoder counts per leg turn
    ("kp", np.int64, ()),  # [KP Q] proportional gain
    ("kd", np.int64, ()),  # [KD Q] derivative gain
    ("max_duty", np.int64, ()),  # [DUTY Q15] PD output limit
    ("stall_lim", np.int64, ()),  # [ANGLE Q24] tracking error counted as stalling
    ("stall_n", np.int64, ()),  # [ticks] stalling ticks in a row that fault
    ("jump", np.int64, ()),  # [counts] largest plausible encoder change per tick
    ("vel_scale", np.int64, ()),  # velocity estimate: counts per tick -> SPEED Q16 factor
    ("vel_shift", np.int64, ()),  # velocity estimate: filter shift
    ("stand_step", np.int64, ()),  # [ANGLE Q24 per tick] STAND slew step
    ("wd_ticks", np.int64, ()),  # [ticks] watchdog timeout (0: off)
    ("wd_stop_ticks", np.int64, ()),  # [ticks] longest watchdog stop before FAULT
    ("max_step", np.int64, ()),  # [ANGLE Q24 per tick] fastest commanded leg step
    ("telemetry_hz", np.int64, ()),  # [Hz] CLOCK_TELEM / MOTOR_TELEM rate (the CAN stack's)
    ("status_ticks", np.int64, ()),  # [ticks] STATUS period (the CAN stack's)
    ("sign", np.int64, (N_LEGS,)),  # [-] leg direction sign, +1 or -1
    ("offset_q24", np.int64, (N_LEGS,)),  # [ANGLE Q24] leg angle at encoder count 0
    *LOAD_CONSTS_FIELDS,  # the load estimator's (firmware.load_estimator)
    *GROUND_CONSTS_FIELDS,  # the stroke classifier's (firmware.ground)
    *ADAPT_CONSTS_FIELDS,  # the adaptive mode's (firmware.adapt)
)
FirmwareConsts = Records  # FIRMWARE_CONSTS_FIELDS records


#: STATUS, STATUS_COUNTERS and GAIT_STATUS period [ms] (the DBC's GenMsgCycleTime)
STATUS_PERIOD_MS = P.STATUS.cycle_time_ms or 100


def new_firmware_state(n: int) -> np.recarray:
    """BOOT state of ``n`` robots."""
    return allocate(FIRMWARE_STATE_FIELDS, n, active_seq=-1, stroke_class=UNKNOWN, **ADAPT_INITIAL)


def new_consts(n: int) -> np.recarray:
    """All-zero constants of ``n`` robots (filled by :func:`load_constants`)."""
    return allocate(FIRMWARE_CONSTS_FIELDS, n)


def constants_of(cfg: FirmwareConfig) -> np.recarray:
    """``cfg``'s integer constants as one ``FIRMWARE_CONSTS_FIELDS`` record."""
    c = cfg.consts
    return allocate(
        FIRMWARE_CONSTS_FIELDS,
        1,
        tick_hz=c.tick_hz,
        cpl=c.counts_per_leg_turn,
        kp=c.kp_q,
        kd=c.kd_q,
        max_duty=c.max_duty_q15,
        stall_lim=c.stall_error_q24,
        stall_n=c.stall_ticks,
        jump=c.jump_counts,
        vel_scale=c.vel_scale,
        vel_shift=c.vel_shift,
        stand_step=c.stand_step_q24,
        wd_ticks=c.watchdog_ticks,
        wd_stop_ticks=c.watchdog_stop_ticks,
        max_step=c.max_step_q24,
        telemetry_hz=min(int(cfg.telemetry_hz), c.tick_hz),
        status_ticks=max(1, c.tick_hz * STATUS_PERIOD_MS // 1000),
        sign=c.direction_sign,
        offset_q24=c.zero_offset_q24,
        load_kj=c.load_kj_q24,
        load_kb=c.load_kb_q24,
        load_kv=c.load_kv_q24,
        load_fc=c.load_fc_q24,
        load_kw=c.load_kw_q16,
        load_shift=c.load_shift,
        ground_g=np.array(c.ground_g_q24),
        ground_contact=c.ground_contact_q24,
        contact_thr=c.contact_threshold_q24,
        solid_thr=c.solid_share_q16,
        k_default=c.resistance_default_q16,
        fluid_speed=c.fluid_speed_q16,
        adapt_n=c.adapt_n,
        adapt_k_lo=np.array(c.adapt_k_lo_q16),
        adapt_gaits=np.array(c.adapt_gait_raws).reshape(-1, 3),
        adapt_hyst=c.adapt_hyst_q16,
        adapt_q_up=c.adapt_q_up,
        adapt_q_down=c.adapt_q_down,
    )


def load_constants(k: np.ndarray, r: int, cfg: FirmwareConfig) -> None:
    """Write ``cfg``'s integer constants into record ``r`` of ``k`` (configuration time)."""
    copy_fields(k[r : r + 1], constants_of(cfg))


# ----- the tick, step by step (one robot r) ------------------------------------------------
@kernel
def driven(state: int) -> bool:
    """STAND, RUN and STOPPING drive the motors."""
    return state == STAND or state == RUN or state == STOPPING


@inlined
def enter_fault(f: FirmwareState, r: int, bits: int) -> None:
    """FAULT with ``bits`` added; a pending RUN, a stop's target and the stall counts are
    dropped."""
    f.state[r] = FAULT
    f.faults[r] |= bits
    f.run_pending[r] = False
    f.stop_to_idle[r] = False
    for leg in range(N_LEGS):
        f.stall_count[r, leg] = 0


@inlined
def step_watchdog(f: FirmwareState, k: FirmwareConsts, s: Staged, r: int) -> None:
    """Feeds restart the count (this tick is its tick 0); else count down and time out.

    A timeout in STAND faults at once; in RUN (or STOPPING) it starts a controlled stop
    bounded by ``watchdog_stop_s``: still STOPPING after that many ticks -> FAULT.
    """
    wd = driven(f.state[r]) and k.wd_ticks[r] > 0
    if s.feed[r]:
        f.wd_left[r] = k.wd_ticks[r]
        wd = False
        s.feed[r] = False
    if wd:
        f.wd_left[r] -= 1
    if wd and f.wd_left[r] <= 0 and (f.faults[r] & F_WATCHDOG) == 0:
        f.faults[r] |= F_WATCHDOG
        st = f.state[r]
        if st == STAND:
            enter_fault(f, r, 0)
        elif st == RUN or st == STOPPING:
            f.state[r] = STOPPING
            f.wd_stop_left[r] = k.wd_stop_ticks[r]
    if f.state[r] == STOPPING and (f.faults[r] & F_WATCHDOG) != 0:
        f.wd_stop_left[r] -= 1
        if f.wd_stop_left[r] < 0:
            enter_fault(f, r, 0)


@inlined
def apply_staged(
    f: FirmwareState, k: FirmwareConsts, s: Staged, sk: FirmwareConsts, c: ClockState, r: int
) -> None:
    """Swap in what the staging API parked: config, the adaptive mode's box and request,
    gait, mode request, e-stop (in order)."""
    if s.config[r]:
        copy_record(k, sk, r)  # every constant of the lane, the whole record
        f.config_gen[r] += 1
        s.config[r] = False
    if s.adapt_box[r]:
        if not (f.adapt_on[r] or f.adapt_armed[r]):
            for j in range(6):
                f.adapt_box_raws[r, j] = s.adapt_box_raws[r, j]
        s.adapt_box[r] = False
    areq = s.adapt_req[r]
    if areq == ADAPT_ENABLE and (f.state[r] == RUN or f.state[r] == STAND):
        if not f.adapt_on[r]:
            adapt_arm(f, s, r)
    elif areq == ADAPT_DISABLE:
        f.adapt_armed[r] = 0
        if f.adapt_on[r]:
            adapt_leave(f, c, r)
    s.adapt_req[r] = 0
    if s.gait[r]:
        f.adapt_on[r] = 0  # a host gait ends the adaptive mode: the host's gait wins
        f.adapt_armed[r] = 0
        f.gait_gen[r] += 1
        st = f.state[r]
        if st == RUN or st == STOPPING:  # running lanes switch with continuity
            clock_switch(c, r, s, r)
        else:
            clock_load(c, r, s, r)
        f.slot[r] = 1 - f.slot[r]
        f.has_gait[r] = True
        f.active_seq[r] = s.seq[r]
        for j in range(4):
            f.gait_raws[r, j] = s.raws[r, j]
        if st == STAND:
            f.need_posture[r] = True
        s.gait[r] = False
    req = s.mode[r]
    if req != 0:
        st = f.state[r]
        if st != s.from_state[r]:  # the state changed since (a fault): drop it
            req = 0
        if (st == FAULT and req == REQ_IDLE) or (
            st == STAND and (req == REQ_IDLE or req == REQ_STOP)
        ):
            f.faults[r] = 0
            f.run_pending[r] = False
            f.state[r] = IDLE
        elif st == STAND and req == REQ_RUN and f.has_gait[r]:
            f.run_pending[r] = True
        elif st == RUN and (req == REQ_STOP or req == REQ_STAND):
            f.state[r] = STOPPING  # STOP ends at rest (IDLE), STAND standing
            f.stop_to_idle[r] = req == REQ_STOP
        elif st == STOPPING and req == REQ_STOP:
            f.stop_to_idle[r] = True
        elif st == IDLE and req == REQ_STAND:
            f.state[r] = STAND
            f.wd_left[r] = k.wd_ticks[r]
            f.entered_stand[r] = True
            f.need_posture[r] = True
        s.mode[r] = 0
    if s.estop[r]:
        enter_fault(f, r, F_ESTOP)
        s.estop[r] = False


@inlined
def step_inputs(
    f: FirmwareState,
    k: FirmwareConsts,
    s: Staged,
    sk: FirmwareConsts,
    c: ClockState,
    r: int,
    counts: np.ndarray,
) -> None:
    """Tick step 1: BOOT -> IDLE, watchdog, staged commands, encoder-jump check."""
    if f.state[r] == BOOT:
        for leg in range(N_LEGS):
            f.last16[r, leg] = counts[leg]
            f.multi[r, leg] = wrap_i16(counts[leg])
        f.state[r] = IDLE
    step_watchdog(f, k, s, r)
    apply_staged(f, k, s, sk, c, r)
    jump = False
    for leg in range(N_LEGS):
        if abs(count_delta(counts[leg], f.last16[r, leg])) > k.jump[r]:
            jump = True
    if jump:
        enter_fault(f, r, F_ENCODER_JUMP)


@inlined
def step_encoders(f: FirmwareState, k: FirmwareConsts, r: int, counts: np.ndarray) -> None:
    """Tick step 2: 16-bit -> multi-turn counts, leg angle, velocity estimate."""
    for leg in range(N_LEGS):
        delta = count_delta(counts[leg], f.last16[r, leg])
        f.multi[r, leg] += delta
        f.delta_counts[r, leg] = delta
        f.last16[r, leg] = counts[leg]
        sign = k.sign[r, leg]
        f.theta_q24[r, leg] = counts_to_angle_q24(
            f.multi[r, leg], k.cpl[r], sign, k.offset_q24[r, leg]
        )
        f.omega_est_q16[r, leg] = velocity_update(
            f.omega_est_q16[r, leg], delta, sign, k.vel_scale[r], k.vel_shift[r]
        )


@inlined
def step_clock(f: FirmwareState, k: FirmwareConsts, c: ClockState, r: int) -> None:
    """Tick step 3: advance the clock (RUN, STOPPING) and take its targets; the STAND slew
    toward the posture; RUN once the posture is reached; after a stop IDLE (STOP), STAND
    (a STAND request) or FAULT (the watchdog's stop)."""
    st = f.state[r]
    running = st == RUN or st == STOPPING
    stand = st == STAND
    done = clock_step(c, r, running, st == STOPPING)
    if not (running or stand):  # idle: follow the legs
        for leg in range(N_LEGS):
            f.theta_ref_q24[r, leg] = f.theta_q24[r, leg]
    if f.entered_stand[r]:
        for leg in range(N_LEGS):
            f.theta_ref_q24[r, leg] = f.theta_q24[r, leg]
    if f.need_posture[r] and stand:
        if f.has_gait[r]:
            clock_reset_to_posture(c, r, f.theta_ref_q24[r])
            for leg in range(N_LEGS):
                f.stand_target_q24[r, leg] = c.angle_q24[r, leg]
        else:  # no gait yet: hold where the legs are
            for leg in range(N_LEGS):
                f.stand_target_q24[r, leg] = f.theta_ref_q24[r, leg]
    f.need_posture[r] = False
    f.entered_stand[r] = False
    at_posture = True
    step = k.stand_step[r]
    for leg in range(N_LEGS):
        if running:
            f.theta_ref_q24[r, leg] = c.angle_q24[r, leg]
        slew = 0
        if stand:  # STAND: slew toward the posture at stand_speed
            slew = saturate(f.stand_target_q24[r, leg] - f.theta_ref_q24[r, leg], -step, step)
        f.theta_ref_q24[r, leg] += slew
        if running:
            f.omega_ref_q16[r, leg] = c.omega_q16[r, leg]
        else:  # ANGLE per tick -> SPEED_Q16
            f.omega_ref_q16[r, leg] = shift_round(slew * k.tick_hz[r], ANGLE_TO_SPEED_SHIFT)
        if f.theta_ref_q24[r, leg] != f.stand_target_q24[r, leg]:
            at_posture = False
    if f.run_pending[r] and stand and at_posture:
        f.state[r] = RUN
        f.run_pending[r] = False
    if done:
        for leg in range(N_LEGS):
            f.stand_target_q24[r, leg] = c.angle_q24[r, leg]
        if (f.faults[r] & F_WATCHDOG) != 0:
            enter_fault(f, r, 0)
        elif f.stop_to_idle[r]:
            f.state[r] = IDLE
            f.stop_to_idle[r] = False
        else:
            f.state[r] = STAND


@inlined
def step_pd(f: FirmwareState, k: FirmwareConsts, r: int) -> None:
    """Tick step 4: u = Kp e + Kd (omega_ref - omega_est), saturated; stall check."""
    active = driven(f.state[r])
    stalled = False
    for leg in range(N_LEGS):
        e = tracking_error(f.theta_ref_q24[r, leg], f.theta_q24[r, leg])
        f.error_q24[r, leg] = e
        # the PD output is kept in pwm_q15 (leg coordinates) until step_outputs
        f.pwm_q15[r, leg] = pd_law(
            e, f.omega_ref_q16[r, leg], f.omega_est_q16[r, leg], k.kp[r], k.kd[r], k.max_duty[r]
        )
        n = stall_update(f.stall_count[r, leg], e, k.stall_lim[r], active)
        f.stall_count[r, leg] = n
        if n >= k.stall_n[r]:
            stalled = True
    if stalled:
        enter_fault(f, r, F_STALL)


@inlined
def step_outputs(f: FirmwareState, k: FirmwareConsts, r: int) -> None:
    """Tick step 5: PWM = sign * u (motor coordinates) while driven, else exactly 0."""
    on = driven(f.state[r])
    for leg in range(N_LEGS):
        f.pwm_q15[r, leg] = f.pwm_q15[r, leg] * k.sign[r, leg] if on else 0


@kernel
def firmware_tick(
    f: FirmwareState,
    k: FirmwareConsts,
    s: Staged,
    sk: FirmwareConsts,
    c: ClockState,
    r: int,
    counts: np.ndarray,
) -> None:
    """One control tick of robot ``r``; ``counts`` (6,) int64 encoder registers (wrapped
    here to 16 bits). PWM out in ``f.pwm_q15[r]``. The order is the loop's documentation:

    1. inputs and checks: BOOT -> IDLE; watchdog (feeds, then timeout, then the bound on
       a watchdog stop); staged config, gait, mode and e-stop; encoder-jump check
    2. encoders: 16-bit -> multi-turn (wrap-safe), leg angle, velocity estimate; then
       the load estimate from the count change and the last tick's duty
       (firmware.load_estimator), each leg's stroke sums and, at a stroke's end, its ground
       class and resistance (firmware.ground); at a cycle wrap in RUN the adaptive mode's
       gait decision, or its end outside RUN (firmware.adapt)
    3. clock: advance the phase (RUN, STOPPING), targets; STAND approach
    4. PD: u = Kp e + Kd (omega_ref - omega_est), saturated; stall check
    5. outputs: PWM = sign * u on driven lanes (STAND, RUN, STOPPING), else exactly 0
    """
    for leg in range(N_LEGS):
        counts[leg] = wrap_u16(counts[leg])
    step_inputs(f, k, s, sk, c, r, counts)
    step_encoders(f, k, r, counts)
    step_load(f, k, r)
    st = f.state[r]
    step_ground(f, k, c, r, st == RUN or st == STOPPING)
    step_adapt(f, k, c, r, st == RUN, st == STAND)
    step_clock(f, k, c, r)
    step_pd(f, k, r)
    step_outputs(f, k, r)
    f.tick_count[r] += 1


@kernel
def firmware_tick_all(
    f: FirmwareState,
    k: FirmwareConsts,
    s: Staged,
    sk: FirmwareConsts,
    c: ClockState,
    counts_in: np.ndarray,
) -> None:
    """``firmware_tick`` for every robot; ``counts_in`` (N, 6) integer registers."""
    for r in range(f.state.shape[0]):
        for leg in range(N_LEGS):
            f.counts_in[r, leg] = counts_in[r, leg]
        firmware_tick(f, k, s, sk, c, r, f.counts_in[r])


def _ro(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


class Firmware(StagingMixin):
    """Motor-controller firmware of ``n_robots`` robots (six motors each).

    Read-only state (int64 numpy views): ``state`` (N,) State, ``faults`` (N,) Fault bits,
    ``tick_count`` (N,), ``active_gait_seq`` (N,) (-1: none), ``theta_q24`` measured leg
    angle, ``theta_ref_q24`` commanded angle (ANGLE_Q24, leg coordinates, multi-turn),
    ``omega_ref_q16`` / ``omega_est_q16`` commanded / estimated leg speed (SPEED_Q16),
    ``error_q24`` theta_ref - theta, ``load_q24`` estimated load torque (TORQUE_Q24, leg
    coordinates, + pushes theta up; ``firmware.load_estimator``), ``pwm_q15`` last output
    (DUTY_Q15, motor coordinates),
    all (N, 6); ``phase_q32`` (N,) master clock phase and ``cycle_count`` (N,) its wraps.

    The records the kernels run on, one per robot each: ``fw`` (``FIRMWARE_STATE_FIELDS``),
    ``consts`` and ``staged_consts`` (``FIRMWARE_CONSTS_FIELDS``), ``staged``
    (``firmware.staging.STAGED_FIELDS``) and ``clock.state`` (``firmware.clock.CLOCK_FIELDS``);
    :meth:`records` gives their kernel views, in that order. They are never replaced: new
    values are copied in (``firmware.memory.copy_fields``).
    """

    def __init__(self, config: FirmwareConfig | None = None, n_robots: int = 1):
        cfg = FirmwareConfig() if config is None else config
        if not isinstance(cfg, FirmwareConfig):
            raise TypeError("config must be a FirmwareConfig")
        if not isinstance(n_robots, int) or isinstance(n_robots, bool) or n_robots < 1:
            raise ValueError(f"n_robots must be an integer >= 1 (got {n_robots!r})")
        n = self.n_robots = n_robots
        self.tick_hz: int = cfg.consts.tick_hz  # [Hz], common to all lanes
        self.tick_us: int = cfg.consts.tick_us  # [us]
        self._configs: list[FirmwareConfig] = [cfg] * n
        self.consts = new_consts(n)
        self.staged_consts = new_consts(n)
        for r in range(n):
            load_constants(self.consts, r, cfg)
        self.fw = new_firmware_state(n)
        self._gait_slots = np.full((n, 2, 4), np.nan)  # SI floats, written only when staging
        self.clock = BuehlerClock(n)
        self._init_staging(n)
        # the staging mixin reads these
        self._state, self._has_gait, self._slot = self.fw.state, self.fw.has_gait, self.fw.slot
        self._max_step = self.consts.max_step
        self._adapt_on, self._adapt_box = self.fw.adapt_on, self.fw.adapt_box_raws
        self._adapt_armed = self.fw.adapt_armed
        self._adapt_steps, self._gait_raws = self.fw.adapt_step_raws, self.fw.gait_raws
        self._read_only = {name: _ro(getattr(self.fw, name)) for name in _READ_ONLY}
        self._run_pending = self.fw.run_pending
        self._pwm_view = self._read_only["pwm_q15"]
        clock = self.clock.state
        self._phase_ro, self._cycles_ro = _ro(clock.phase_q32), _ro(clock.cycle_count)
        self._counts = np.zeros((n, N_LEGS), np.int64)
        self._loaded = False  # firmware_tick_all called once (firmware.jit.compile_lock)
        self._records = (
            kernel_view(self.fw), kernel_view(self.consts), kernel_view(self.staged),
            kernel_view(self.staged_consts), kernel_view(self.clock.state),
        )  # fmt: skip

    def records(self) -> tuple[Records, Records, Records, Records, Records]:
        """The kernel views of the firmware's records: ``(fw, consts, staged, staged_consts,
        clock state)``, the firmware's arguments of every tick loop (``emulator.ticks``)."""
        return self._records

    # ----- configuration -----------------------------------------------------------------
    def _stage_constants(self, r: int, config: FirmwareConfig) -> None:
        load_constants(self.staged_consts, r, config)

    def sync_configs(self) -> None:
        """Record the configurations the tick has swapped in (after a kernel run)."""
        if self._st_config:
            for r in [r for r in self._st_config if not self._st_config_flag[r]]:
                self._configs[r] = self._st_config.pop(r)

    def config(self, robot: int) -> FirmwareConfig:
        """The configuration of lane ``robot``."""
        return self._configs[self._robot(robot)]

    def active_gait(self, robot: int) -> Gait | None:
        """The gait lane ``robot`` runs (or would run), None before one is accepted; in the
        adaptive mode the mode's gait (the host's omega)."""
        r = self._robot(robot)
        if not self._has_gait[r]:
            return None
        host = Gait(*(float(v) for v in self._gait_slots[r, self._slot[r]]))
        if not self.fw.adapt_on[r]:
            return host
        ts, t0, dc = (int(v) for v in self.fw.gait_raws[r, :3])
        return Gait(ts / 1000.0, t0 / 1000.0, dc / 1000.0, host.omega)

    # ----- read-only state -----------------------------------------------------------------
    state = property(lambda self: self._read_only["state"])
    faults = property(lambda self: self._read_only["faults"])
    tick_count = property(lambda self: self._read_only["tick_count"])
    active_gait_seq = property(lambda self: self._read_only["active_seq"])
    theta_q24 = property(lambda self: self._read_only["theta_q24"])
    theta_ref_q24 = property(lambda self: self._read_only["theta_ref_q24"])
    omega_ref_q16 = property(lambda self: self._read_only["omega_ref_q16"])
    omega_est_q16 = property(lambda self: self._read_only["omega_est_q16"])
    load_q24 = property(lambda self: self._read_only["load_q24"])
    load_phase = property(lambda self: self._read_only["load_phase"])
    stroke_class = property(lambda self: self._read_only["stroke_class"])
    stroke_k_q16 = property(lambda self: self._read_only["stroke_k_q16"])
    stroke_score_q24 = property(lambda self: self._read_only["stroke_score_q24"])
    stroke_count = property(lambda self: self._read_only["stroke_count"])
    adapt_on = property(lambda self: self._read_only["adapt_on"])
    adapt_bin = property(lambda self: self._read_only["adapt_bin"])
    gait_gen = property(lambda self: self._read_only["gait_gen"])
    gait_raws = property(lambda self: self._read_only["gait_raws"])
    error_q24 = property(lambda self: self._read_only["error_q24"])
    pwm_q15 = property(lambda self: self._pwm_view)
    phase_q32 = property(lambda self: self._phase_ro)
    cycle_count = property(lambda self: self._cycles_ro)
    run_pending = property(lambda self: _ro(self._run_pending.astype(bool)))

    # ----- the tick ------------------------------------------------------------------------
    def tick(self, encoder_counts: np.ndarray) -> np.ndarray:
        """Run one control tick; return PWM duties (N, 6) int64 DUTY_Q15, motor coordinates.

        ``encoder_counts``: (N, 6) 16-bit counter readings (motor coordinates; wrapping).
        The returned array is a read-only view overwritten by the next tick. The order is
        :func:`firmware_tick`'s.
        """
        counts = np.asarray(encoder_counts)
        if counts.shape != (self.n_robots, N_LEGS) or counts.dtype.kind not in "iu":
            raise ValueError(
                f"encoder_counts must be an integer array of shape "
                f"({self.n_robots}, {N_LEGS}) (got {counts.dtype} {counts.shape})"
            )
        np.copyto(self._counts, counts, casting="unsafe")
        if self._loaded:
            firmware_tick_all(*self._records, self._counts)
        else:  # the first call compiles or loads the kernel: one process at a time
            with compile_lock():
                firmware_tick_all(*self._records, self._counts)
            self._loaded = True
        self.sync_configs()
        return self._pwm_view


#: the firmware state fields Firmware shows read-only (its properties)
_READ_ONLY = (
    "state", "faults", "tick_count", "active_seq", "theta_q24", "theta_ref_q24",
    "omega_ref_q16", "omega_est_q16", "error_q24", "pwm_q15", "load_q24", "load_phase",
    "stroke_class", "stroke_k_q16", "stroke_score_q24", "stroke_count", "adapt_on",
    "adapt_bin", "gait_gen", "gait_raws",
)  # fmt: skip


__all__ = [
    "FIRMWARE_CONSTS_FIELDS",
    "FIRMWARE_STATE_FIELDS",
    "GAITQ_FIELDS",
    "Firmware",
    "FirmwareConsts",
    "FirmwareState",
    "firmware_tick",
    "load_constants",
]
