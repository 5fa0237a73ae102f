"""The firmware: state arrays for N robots, the staging API, and ``tick()`` in its fixed order.

Commands from the bus never touch live control state: ``stage_*`` validates a complete
command against the current state and configuration *now* (returning a ``ResultCode``) and
parks it; ``tick()`` swaps parked commands in at its start. All state has a leading robot
axis; lanes never interact, so lane i of an N-robot run is bit-identical to a one-robot run
with lane i's inputs.
"""

from __future__ import annotations

import numpy as np

from firmware.clock import N_LEGS, BuehlerClock, GaitQ
from firmware.config import FirmwareConfig, Gait, check_gait_arrays
from firmware.pd import count_delta, counts_to_angle_q24, pd_law, stall_update, velocity_update
from firmware.states import Fault, ModeRequest, ResultCode, State

_BOOT, _IDLE, _STAND, _RUN, _STOPPING, _FAULT = (int(s) for s in State)
_ALLOWED = {
    (_IDLE, ModeRequest.STAND),
    (_STAND, ModeRequest.RUN),
    (_STAND, ModeRequest.IDLE),
    (_RUN, ModeRequest.STOP),
    (_RUN, ModeRequest.STAND),
    (_FAULT, ModeRequest.IDLE),
}
_Q_FIELDS = ("a0_q24", "s_q24", "pd_q32", "inc_q32", "k_slow", "k_fast")


def _ro(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


class Firmware:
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
        z1, z6 = (lambda d=np.int64: np.zeros((n, 1), d)), (lambda d=np.int64: np.zeros((n, 6), d))
        # per-robot constants (from the config), shaped to broadcast against (N, 6)
        self._cpl, self._kp, self._kd, self._maxd, self._mind = z1(), z1(), z1(), z1(), z1()
        self._stall_lim, self._stall_n, self._jump, self._vscale = z1(), z1(), z1(), z1()
        self._vshift, self._vhalf, self._stand_step, self._nstand_step = z1(), z1(), z1(), z1()
        self._sign, self._offset = z6(), z6()
        self._wd_ticks = np.zeros(n, np.int64)
        self._max_step = np.zeros(n, np.int64)
        for r in range(n):
            self._load_constants(r, cfg)
        # state
        self._state = np.full(n, _BOOT, np.int64)
        self._faults = np.zeros(n, np.int64)
        self._tick_count = np.zeros(n, np.int64)
        self._seq = np.full(n, -1, np.int64)
        self._has_gait = np.zeros(n, bool)
        self._gait_slots = np.full((n, 2, 4), np.nan)  # SI floats, written only when staging
        self._slot = np.zeros(n, np.int64)  # active slot; the tick only flips this integer
        self._counts, self._last16, self._multi, self._delta = z6(), z6(), z6(), z6()
        self._theta, self._theta_ref, self._omega_ref = z6(), z6(), z6()
        self._omega_est, self._error, self._u, self._pwm = z6(), z6(), z6(), z6()
        self._stand_target, self._stall_count = z6(), z6()
        self._s1, self._s2, self._b6 = z6(), z6(), z6(bool)
        self._wd_left = np.zeros(n, np.int64)
        self._run_pending = np.zeros(n, bool)
        self._need_posture = np.zeros(n, bool)
        self._entered_stand = np.zeros(n, bool)
        self.clock = BuehlerClock(n)
        # staging slots
        self._st_mode = np.zeros(n, np.int64)  # 0 = none, else a ModeRequest
        self._st_from = np.zeros(n, np.int64)  # the state the request was checked against
        self._st_gait = np.zeros(n, bool)
        self._st_q = {f: np.zeros(n, np.int64) for f in _Q_FIELDS}
        self._st_seq = np.zeros(n, np.int64)
        self._st_config: dict[int, FirmwareConfig] = {}
        self._st_estop = np.zeros(n, bool)
        self._st_feed = np.zeros(n, bool)
        self._dirty = False  # something is staged
        self._any_boot = True
        self._posture_dirty = False
        self._pwm_view = _ro(self._pwm)

    # ----- configuration -----------------------------------------------------------------
    def _load_constants(self, r: int, cfg: FirmwareConfig) -> None:
        c = cfg.consts
        self._cpl[r], self._kp[r], self._kd[r] = c.counts_per_leg_turn, c.kp_q, c.kd_q
        self._maxd[r], self._mind[r] = c.max_duty_q15, -c.max_duty_q15
        self._stall_lim[r], self._stall_n[r] = c.stall_error_q24, c.stall_ticks
        self._jump[r], self._vscale[r], self._vshift[r] = c.jump_counts, c.vel_scale, c.vel_shift
        self._vhalf[r] = (1 << c.vel_shift) >> 1
        self._stand_step[r], self._nstand_step[r] = c.stand_step_q24, -c.stand_step_q24
        self._sign[r], self._offset[r] = c.direction_sign, c.zero_offset_q24
        self._wd_ticks[r], self._max_step[r] = c.watchdog_ticks, c.max_step_q24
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

    # ----- staging API (validate whole now, apply at the next tick boundary) ---------------
    def _robot(self, robot: int) -> int:
        if not isinstance(robot, int | np.integer) or not 0 <= robot < self.n_robots:
            raise IndexError(f"robot must be an integer in [0, {self.n_robots - 1}]")
        return int(robot)

    def stage_gait(self, robot: int, gait: Gait, seq: int) -> ResultCode:
        """Validate ``gait`` for lane ``robot``; if ACCEPTED it becomes active at the next tick."""
        r = self._robot(robot)
        if not isinstance(gait, Gait):
            return ResultCode.VALUE_OUT_OF_RANGE
        vals = []
        for v in (gait.theta_s, gait.theta_0, gait.d_c, gait.omega):
            ok = isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
            vals.append(float(v) if ok else np.nan)
        codes = self.stage_gait_arrays(np.array([r]), *vals, seq)
        return ResultCode(int(codes[0]))

    def stage_gait_arrays(self, robots, theta_s, theta_0, d_c, omega, seq) -> np.ndarray:
        """Vectorised ``stage_gait``: int arrays of robots and per-robot gaits (SI) and seqs.

        Returns the ResultCode values (int64 array, one per entry). With repeated robots the
        last accepted entry wins.
        """
        idx = np.asarray(robots, dtype=np.int64).ravel()
        if idx.size and (idx.min() < 0 or idx.max() >= self.n_robots):
            raise IndexError(f"robots must be integers in [0, {self.n_robots - 1}]")
        ts, t0, dc, om, sq = (
            np.broadcast_to(np.asarray(v), idx.shape) for v in (theta_s, theta_0, d_c, omega, seq)
        )
        codes, q = check_gait_arrays(ts, t0, dc, om, self.tick_hz, self._max_step[idx])
        codes[self._state[idx] == _FAULT] = int(ResultCode.WRONG_STATE)
        ok = codes == int(ResultCode.ACCEPTED)
        lanes = idx[ok]
        for f in _Q_FIELDS:
            self._st_q[f][lanes] = getattr(q, f)[ok]
        self._st_seq[lanes] = sq[ok].astype(np.int64)
        slots = 1 - self._slot[lanes]
        self._gait_slots[lanes, slots] = np.stack([ts[ok], t0[ok], dc[ok], om[ok]], axis=-1)
        self._st_gait[lanes] = True
        self._dirty |= bool(lanes.size)
        return codes

    def stage_mode(self, robot: int, request: ModeRequest) -> ResultCode:
        """Request a state change; WRONG_STATE unless allowed now (see docs/firmware.md)."""
        r = self._robot(robot)
        try:
            req = ModeRequest(request)
        except ValueError:
            return ResultCode.VALUE_OUT_OF_RANGE
        if (int(self._state[r]), req) not in _ALLOWED:
            return ResultCode.WRONG_STATE
        if req == ModeRequest.RUN and not (self._has_gait[r] or self._st_gait[r]):
            return ResultCode.WRONG_STATE
        self._st_mode[r] = int(req)
        self._st_from[r] = self._state[r]
        self._dirty = True
        return ResultCode.ACCEPTED

    def stage_config(self, robot: int, config: FirmwareConfig) -> ResultCode:
        """Replace lane ``robot``'s configuration at the next tick; only in IDLE.

        CONFIG_OUT_OF_RANGE if ``config`` is not a FirmwareConfig or changes tick_hz (common
        to all lanes); the gait's own code if the lane's gait would be invalid under it.
        """
        r = self._robot(robot)
        if not isinstance(config, FirmwareConfig) or config.consts.tick_hz != self.tick_hz:
            return ResultCode.CONFIG_OUT_OF_RANGE
        if self._state[r] != _IDLE:
            return ResultCode.WRONG_STATE
        if self._has_gait[r] or self._st_gait[r]:
            slot = self._slot[r] if not self._st_gait[r] else 1 - self._slot[r]
            codes, _ = check_gait_arrays(
                *self._gait_slots[r, slot], self.tick_hz, config.consts.max_step_q24
            )
            if int(codes) != ResultCode.ACCEPTED:
                return ResultCode(int(codes))
        self._st_config[r] = config
        self._dirty = True
        return ResultCode.ACCEPTED

    def stage_estop(self, robot: int | None = None) -> None:
        """Emergency stop of one lane (or all with None): FAULT and PWM 0 on the next tick."""
        if robot is None:
            self._st_estop[:] = True
        else:
            self._st_estop[self._robot(robot)] = True
        self._dirty = True

    def feed_watchdog(self, robot: int) -> None:
        """Host heartbeat for lane ``robot``: restarts its watchdog at the next tick."""
        self._st_feed[self._robot(robot)] = True
        self._dirty = True

    # ----- the tick ------------------------------------------------------------------------
    def tick(self, encoder_counts: np.ndarray) -> np.ndarray:
        """Run one control tick; return PWM duties (N, 6) int64 DUTY_Q15, motor coordinates.

        ``encoder_counts``: (N, 6) 16-bit counter readings (motor coordinates; wrapping).
        The returned array is a read-only view overwritten by the next tick. Fixed order:

        1. inputs and checks: BOOT -> IDLE; watchdog (feeds, then timeout); staged config,
           gait, mode and e-stop; encoder-jump check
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
        counts = self._counts
        counts &= 0xFFFF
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

    def _step_inputs(self, counts: np.ndarray) -> None:
        st = self._state
        if self._any_boot:
            boot = st == _BOOT
            np.copyto(self._last16, counts, where=boot[:, None])
            np.copyto(self._multi, ((counts + 0x8000) & 0xFFFF) - 0x8000, where=boot[:, None])
            st[boot] = _IDLE
            self._any_boot = False
        # watchdog: a feed restarts the count (this tick is its tick 0); else count down
        wd = (st >= _STAND) & (st <= _STOPPING) & (self._wd_ticks > 0)
        if self._dirty and self._st_feed.any():
            np.copyto(self._wd_left, self._wd_ticks, where=self._st_feed)
            wd &= ~self._st_feed
            self._st_feed[:] = False
        self._wd_left -= wd
        wd &= self._wd_left <= 0
        wd &= (self._faults & Fault.WATCHDOG) == 0
        if wd.any():
            self._faults[wd] |= int(Fault.WATCHDOG)
            self._enter_fault(wd & (st == _STAND), 0)
            st[wd & (st == _RUN)] = _STOPPING
        if self._dirty:
            self._apply_staged()
        count_delta(counts, self._last16, self._delta)
        np.abs(self._delta, out=self._s1)
        jump = np.greater(self._s1, self._jump, out=self._b6).any(axis=1)
        if jump.any():
            self._enter_fault(jump, int(Fault.ENCODER_JUMP))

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
                    apply(sub, GaitQ(**{f: self._st_q[f][sub] for f in _Q_FIELDS}))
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

    def _step_encoders(self, counts: np.ndarray) -> None:
        self._multi += self._delta
        np.copyto(self._last16, counts)
        counts_to_angle_q24(self._multi, self._cpl, self._sign, self._offset, self._theta, self._s1)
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
        running = (st == _RUN) | (st == _STOPPING)
        stand = st == _STAND
        done = clk.step(running, st == _STOPPING)
        np.copyto(ref, self._theta, where=~(running | stand)[:, None])  # idle: follow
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
        s1 *= stand[:, None]
        ref += s1
        s1 *= self.tick_hz  # ANGLE per tick -> SPEED_Q16: * tick_hz / 2**8, rounded half up
        s1 += 1 << 7
        s1 >>= 8
        np.copyto(self._omega_ref, s1)
        np.copyto(self._omega_ref, clk.omega_q16, where=running[:, None])
        if self._run_pending.any():
            go = self._run_pending & stand & (ref == self._stand_target).all(axis=1)
            st[go] = _RUN
            self._run_pending[go] = False
        if done.any():
            wd = (self._faults & Fault.WATCHDOG) != 0
            self._stand_target[done] = clk.angle_q24[done]
            st[done & ~wd] = _STAND
            self._enter_fault(done & wd, 0)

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
        st = self._state
        driven = ((st >= _STAND) & (st <= _STOPPING))[:, None]
        stall_update(self._stall_count, self._error, self._stall_lim, driven, self._s1, self._b6)
        stalled = np.greater_equal(self._stall_count, self._stall_n, out=self._b6).any(axis=1)
        if stalled.any():
            self._enter_fault(stalled, int(Fault.STALL))

    def _step_outputs(self) -> None:
        st = self._state
        np.multiply(self._u, self._sign, out=self._pwm)
        self._pwm *= ((st >= _STAND) & (st <= _STOPPING))[:, None]
