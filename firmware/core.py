"""The firmware: state arrays for N robots and ``tick()`` in its fixed order.

Commands from the bus never touch live control state: the staging API
(``firmware.staging.StagingMixin``: ``stage_*``, ``feed_watchdog``) validates a complete
command *now* and parks it; ``tick()`` swaps parked commands in at its start. All state has
a leading robot axis; lanes never interact, so lane i of an N-robot run is bit-identical to a
one-robot run with lane i's inputs.

Allocation: every array the tick writes is preallocated here (robot masks, carries, (N, 6)
copies of per-robot constants), and every ufunc runs on operands of one dtype with ``out=``,
so a tick in steady RUN allocates no array memory whatever N is (tests/test_alloc.py). Rare
events (a staged command, a fault, entering STAND) may allocate.
"""

from __future__ import annotations

import numpy as np

from firmware.clock import GAITQ_FIELDS, N_LEGS, BuehlerClock, GaitQ
from firmware.config import FirmwareConfig, Gait
from firmware.fixedpoint import ANGLE_TO_SPEED_SHIFT, shift_round, wrap_i16, wrap_u16
from firmware.pd import count_delta, counts_to_angle_q24, pd_law, stall_update, velocity_update
from firmware.staging import StagingMixin
from firmware.states import Fault, ModeRequest, State

_BOOT, _IDLE, _STAND, _RUN, _STOPPING, _FAULT = (int(s) for s in State)
_WATCHDOG = int(Fault.WATCHDOG)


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
    ``error_q24`` theta_ref - theta, ``pwm_q15`` last output (DUTY_Q15, motor coordinates),
    all (N, 6); ``phase_q32`` (N,) master clock phase and ``cycle_count`` (N,) its wraps.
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

        def z6(d: type = np.int64) -> np.ndarray:
            return np.zeros((n, N_LEGS), d)

        def z1(d: type = np.int64) -> np.ndarray:
            return np.zeros(n, d)

        # per-robot constants from the config, as (N, 6) copies (no broadcasting in the tick)
        self._cpl, self._kp, self._kd, self._maxd, self._mind = z6(), z6(), z6(), z6(), z6()
        self._half_cpl = z6()
        self._stall_lim, self._stall_n, self._jump, self._vscale = z6(), z6(), z6(), z6()
        self._vshift, self._vhalf, self._stand_step, self._nstand_step = z6(), z6(), z6(), z6()
        self._sign, self._offset = z6(), z6()
        self._wd_ticks, self._wd_stop_ticks, self._max_step = z1(), z1(), z1()
        self._wd_on = z1(bool)
        for r in range(n):
            self._load_constants(r, cfg)
        # state
        self._state = np.full(n, _BOOT, np.int64)
        self._faults, self._tick_count = z1(), z1()
        self._seq = np.full(n, -1, np.int64)
        self._has_gait = z1(bool)
        self._gait_slots = np.full((n, 2, 4), np.nan)  # SI floats, written only when staging
        self._slot = z1()  # active slot; the tick only flips this integer
        self._counts, self._last16, self._multi, self._delta = z6(), z6(), z6(), z6()
        self._theta, self._theta_ref, self._omega_ref = z6(), z6(), z6()
        self._omega_est, self._error, self._u, self._pwm = z6(), z6(), z6(), z6()
        self._stand_target, self._stall_count = z6(), z6()
        self._s1, self._b6 = z6(), z6(bool)
        self._wd_left, self._wd_stop_left = z1(), z1()
        self._run_pending, self._need_posture, self._entered_stand = z1(bool), z1(bool), z1(bool)
        # robot masks, recomputed in place every tick
        self._running, self._stopping, self._stand = z1(bool), z1(bool), z1(bool)
        self._driven, self._idle, self._b1, self._b2 = z1(bool), z1(bool), z1(bool), z1(bool)
        self._i1, self._driven6 = z1(), z6(bool)
        self.clock = BuehlerClock(n)
        self._init_staging(n)
        self._any_boot = True
        self._posture_dirty = False
        self._wd_stopping = False  # some lane is in a watchdog-bounded stop
        self._pwm_view = _ro(self._pwm)
        self._update_masks()

    # ----- configuration -----------------------------------------------------------------
    def _load_constants(self, r: int, cfg: FirmwareConfig) -> None:
        c = cfg.consts
        self._cpl[r], self._kp[r], self._kd[r] = c.counts_per_leg_turn, c.kp_q, c.kd_q
        self._half_cpl[r] = c.counts_per_leg_turn >> 1
        self._maxd[r], self._mind[r] = c.max_duty_q15, -c.max_duty_q15
        self._stall_lim[r], self._stall_n[r] = c.stall_error_q24, c.stall_ticks
        self._jump[r], self._vscale[r], self._vshift[r] = c.jump_counts, c.vel_scale, c.vel_shift
        self._vhalf[r] = (1 << c.vel_shift) >> 1
        self._stand_step[r], self._nstand_step[r] = c.stand_step_q24, -c.stand_step_q24
        self._sign[r], self._offset[r] = c.direction_sign, c.zero_offset_q24
        self._wd_ticks[r], self._max_step[r] = c.watchdog_ticks, c.max_step_q24
        self._wd_on[r] = c.watchdog_ticks > 0
        self._wd_stop_ticks[r] = c.watchdog_stop_ticks
        self._configs[r] = cfg

    def config(self, robot: int) -> FirmwareConfig:
        """The configuration of lane ``robot``."""
        return self._configs[self._robot(robot)]

    def active_gait(self, robot: int) -> Gait | None:
        """The gait lane ``robot`` runs (or would run), None before one is accepted."""
        r = self._robot(robot)
        if not self._has_gait[r]:
            return None
        return Gait(*(float(v) for v in self._gait_slots[r, self._slot[r]]))

    # ----- read-only state -----------------------------------------------------------------
    state = property(lambda self: _ro(self._state))
    faults = property(lambda self: _ro(self._faults))
    tick_count = property(lambda self: _ro(self._tick_count))
    active_gait_seq = property(lambda self: _ro(self._seq))
    theta_q24 = property(lambda self: _ro(self._theta))
    theta_ref_q24 = property(lambda self: _ro(self._theta_ref))
    omega_ref_q16 = property(lambda self: _ro(self._omega_ref))
    omega_est_q16 = property(lambda self: _ro(self._omega_est))
    error_q24 = property(lambda self: _ro(self._error))
    pwm_q15 = property(lambda self: self._pwm_view)
    phase_q32 = property(lambda self: _ro(self.clock.phase_q32))
    cycle_count = property(lambda self: _ro(self.clock.cycle_count))
    run_pending = property(lambda self: _ro(self._run_pending))

    # ----- the tick ------------------------------------------------------------------------
    def tick(self, encoder_counts: np.ndarray) -> np.ndarray:
        """Run one control tick; return PWM duties (N, 6) int64 DUTY_Q15, motor coordinates.

        ``encoder_counts``: (N, 6) 16-bit counter readings (motor coordinates; wrapping).
        The returned array is a read-only view overwritten by the next tick. Fixed order:

        1. inputs and checks: BOOT -> IDLE; watchdog (feeds, then timeout, then the bound on
           a watchdog stop); staged config, gait, mode and e-stop; encoder-jump check
        2. encoders: 16-bit -> multi-turn (wrap-safe), leg angle, velocity estimate
        3. clock: advance the phase (RUN, STOPPING), targets; STAND approach
        4. PD: u = Kp e + Kd (omega_ref - omega_est), saturated; stall check
        5. outputs: PWM = sign * u on driven lanes (STAND, RUN, STOPPING), else exactly 0
        """
        counts = np.asarray(encoder_counts)
        if counts.shape != (self.n_robots, N_LEGS) or counts.dtype.kind not in "iu":
            raise ValueError(
                f"encoder_counts must be an integer array of shape "
                f"({self.n_robots}, {N_LEGS}) (got {counts.dtype} {counts.shape})"
            )
        np.copyto(self._counts, counts, casting="unsafe")  # 16-bit register values
        counts = wrap_u16(self._counts, out=self._counts)
        self._step_inputs(counts)
        self._step_encoders(counts)
        self._step_clock()
        self._step_pd()
        self._step_outputs()
        self._tick_count += 1
        return self._pwm_view

    def _enter_fault(self, mask: np.ndarray, bits: int) -> None:
        self._state[mask] = _FAULT
        self._faults[mask] |= bits
        self._run_pending[mask] = False
        self._stall_count[mask] = 0
        self._update_masks()

    def _update_masks(self) -> None:
        """Robot masks of the current state, in place; called after every state change
        (state changes are rare events, so steady ticks do not pay for this)."""
        st = self._state
        np.equal(st, _RUN, out=self._running)
        np.equal(st, _STOPPING, out=self._stopping)
        self._running |= self._stopping
        np.equal(st, _STAND, out=self._stand)
        np.logical_or(self._running, self._stand, out=self._driven)
        np.logical_not(self._driven, out=self._idle)
        np.copyto(self._driven6, self._driven[:, None])

    def _step_inputs(self, counts: np.ndarray) -> None:
        st = self._state
        if self._any_boot:
            boot = st == _BOOT
            np.copyto(self._last16, counts, where=boot[:, None])
            np.copyto(self._multi, wrap_i16(counts), where=boot[:, None])
            st[boot] = _IDLE
            self._any_boot = False
            self._update_masks()
        self._step_watchdog()
        if self._dirty:
            self._apply_staged()
        count_delta(counts, self._last16, self._delta)
        np.abs(self._delta, out=self._s1)
        np.greater(self._s1, self._jump, out=self._b6)
        jump = np.any(self._b6, axis=1, out=self._b1)
        if jump.any():
            self._enter_fault(jump, int(Fault.ENCODER_JUMP))

    def _step_watchdog(self) -> None:
        """Feeds restart the count (this tick is its tick 0); else count down and time out.

        A timeout in STAND faults at once; in RUN (or STOPPING) it starts a controlled stop
        bounded by ``watchdog_stop_s``: still STOPPING after that many ticks -> FAULT.
        """
        st, wd, b1 = self._state, self._b2, self._b1
        np.logical_and(self._driven, self._wd_on, out=wd)
        if self._fed:
            np.copyto(self._wd_left, self._wd_ticks, where=self._st_feed)
            np.logical_not(self._st_feed, out=b1)
            wd &= b1
            self._st_feed[:] = False
            self._fed = False
        np.copyto(self._i1, wd)
        self._wd_left -= self._i1
        np.less_equal(self._wd_left, 0, out=b1)
        wd &= b1
        np.bitwise_and(self._faults, _WATCHDOG, out=self._i1)
        np.equal(self._i1, 0, out=b1)
        wd &= b1
        if wd.any():
            self._faults[wd] |= _WATCHDOG
            self._enter_fault(wd & (st == _STAND), 0)
            moving = wd & self._running
            st[moving] = _STOPPING
            self._wd_stop_left[moving] = self._wd_stop_ticks[moving]
            self._wd_stopping = True
            self._update_masks()
        if self._wd_stopping:
            stop = self._stopping & ((self._faults & _WATCHDOG) != 0)
            self._wd_stop_left[stop] -= 1
            self._enter_fault(stop & (self._wd_stop_left < 0), 0)
            self._wd_stopping = bool((self._stopping & ((self._faults & _WATCHDOG) != 0)).any())

    def _apply_staged(self) -> None:
        st = self._state
        for r, cfg in self._st_config.items():
            self._load_constants(r, cfg)
        self._st_config.clear()
        if self._st_gait.any():
            lanes = np.flatnonzero(self._st_gait)
            running = (st[lanes] == _RUN) | (st[lanes] == _STOPPING)
            for sub, apply in (
                (lanes[running], self.clock.switch),
                (lanes[~running], self.clock.load),
            ):
                if sub.size:  # running lanes switch with continuity; others just load
                    apply(sub, GaitQ(**{f: self._st_q[f][sub] for f in GAITQ_FIELDS}))
            self._slot[lanes] = 1 - self._slot[lanes]
            self._has_gait[lanes] = True
            self._seq[lanes] = self._st_seq[lanes]
            self._need_posture[lanes] |= st[lanes] == _STAND
            self._posture_dirty = True
            self._st_gait[:] = False
        req = self._st_mode
        if req.any():
            req[st != self._st_from] = 0  # the state changed since (a fault): drop it
            to_stand = (st == _IDLE) & (req == ModeRequest.STAND)
            to_idle = ((st == _STAND) | (st == _FAULT)) & (req == ModeRequest.IDLE)
            run = (st == _STAND) & (req == ModeRequest.RUN) & self._has_gait
            stop = (st == _RUN) & ((req == ModeRequest.STOP) | (req == ModeRequest.STAND))
            self._faults[to_idle] = 0
            self._run_pending[to_idle] = False
            st[to_idle] = _IDLE
            self._run_pending |= run
            st[stop] = _STOPPING
            st[to_stand] = _STAND
            self._wd_left[to_stand] = self._wd_ticks[to_stand]
            self._entered_stand |= to_stand
            self._need_posture |= to_stand
            self._posture_dirty = True
            req[:] = 0
        if self._st_estop.any():
            self._enter_fault(self._st_estop, int(Fault.ESTOP))
            self._st_estop[:] = False
        self._dirty = False
        self._update_masks()

    def _step_encoders(self, counts: np.ndarray) -> None:
        self._multi += self._delta
        np.copyto(self._last16, counts)
        counts_to_angle_q24(
            self._multi, self._cpl, self._sign, self._offset, self._theta, self._s1, self._half_cpl
        )
        velocity_update(
            self._omega_est,
            self._delta,
            self._sign,
            self._vscale,
            self._vshift,
            self._vhalf,
            self._s1,
        )

    def _step_clock(self) -> None:
        st, ref, clk = self._state, self._theta_ref, self.clock
        running, stand = self._running, self._stand
        done = clk.step(running, self._stopping)
        np.copyto(ref, self._theta, where=self._idle[:, None])  # idle: follow
        if self._posture_dirty:
            np.copyto(ref, self._theta, where=self._entered_stand[:, None])
            lanes = np.flatnonzero(self._need_posture & stand)
            gl = lanes[self._has_gait[lanes]]
            clk.reset_to_posture(gl, ref[gl])
            self._stand_target[gl] = clk.angle_q24[gl]
            ngl = lanes[~self._has_gait[lanes]]
            self._stand_target[ngl] = ref[ngl]  # no gait yet: hold where the legs are
            self._need_posture[:] = False
            self._entered_stand[:] = False
            self._posture_dirty = False
        np.copyto(ref, clk.angle_q24, where=running[:, None])
        # STAND: slew toward the posture at stand_speed
        s1 = self._s1
        np.subtract(self._stand_target, ref, out=s1)
        np.clip(s1, self._nstand_step, self._stand_step, out=s1)
        np.logical_not(stand, out=self._b1)
        np.copyto(s1, 0, where=self._b1[:, None])
        ref += s1
        s1 *= self.tick_hz  # ANGLE per tick -> SPEED_Q16
        shift_round(s1, ANGLE_TO_SPEED_SHIFT, out=s1)
        np.copyto(self._omega_ref, s1)
        np.copyto(self._omega_ref, clk.omega_q16, where=running[:, None])
        if self._run_pending.any():
            go = self._run_pending & stand & (ref == self._stand_target).all(axis=1)
            st[go] = _RUN
            self._run_pending[go] = False
            self._update_masks()
        if done.any():
            wd = (self._faults & Fault.WATCHDOG) != 0
            self._stand_target[done] = clk.angle_q24[done]
            st[done & ~wd] = _STAND
            self._enter_fault(done & wd, 0)  # (updates the masks)

    def _step_pd(self) -> None:
        pd_law(
            self._theta_ref,
            self._theta,
            self._omega_ref,
            self._omega_est,
            self._kp,
            self._kd,
            self._mind,
            self._maxd,
            self._error,
            self._u,
            self._s1,
        )
        stall_update(
            self._stall_count, self._error, self._stall_lim, self._driven6, self._s1, self._b6
        )
        np.greater_equal(self._stall_count, self._stall_n, out=self._b6)
        stalled = np.any(self._b6, axis=1, out=self._b1)
        if stalled.any():
            self._enter_fault(stalled, int(Fault.STALL))

    def _step_outputs(self) -> None:
        np.multiply(self._u, self._sign, out=self._pwm)
        np.copyto(self._pwm, 0, where=self._idle[:, None])
