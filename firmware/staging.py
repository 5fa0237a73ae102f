"""The staging API of the firmware: validate a whole command now, apply it at the next tick.

Commands from the bus never touch live control state. Each ``stage_*`` method checks the
complete command against the lane's current state and configuration and returns a
``ResultCode`` (or raises ``IndexError``/``ValueError`` for arguments no frame can carry, such
as a robot index outside the board or a sequence counter outside 0..255); accepted commands
are parked in per-lane slots, which ``Firmware.tick()`` swaps in at its start (tick step 1).

``StagingMixin`` is one half of ``firmware.core.Firmware``; it owns the slots, a
``STAGED_FIELDS`` record per robot that the compiled tick reads and clears
(``_init_staging``), and reads the core's state arrays (``_state``, ``_has_gait``, ...).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from firmware.adapt import ADAPT_DISABLE, ADAPT_ENABLE, ADAPT_STAGED_FIELDS
from firmware.clock import GAIT_FIELDS, GAITQ_FIELDS
from firmware.config import (
    D_C_MILLI_RANGE,
    THETA_0_MRAD_RANGE,
    THETA_S_MRAD_RANGE,
    FirmwareConfig,
    Gait,
    check_gait_arrays,
    gaits_to_protocol,
)
from firmware.memory import Field, Records, allocate
from firmware.states import ModeRequest, ResultCode, State

_IDLE, _STAND, _RUN, _STOPPING, _FAULT = (
    int(s) for s in (State.IDLE, State.STAND, State.RUN, State.STOPPING, State.FAULT)
)
#: (state, request) pairs a mode request is accepted in; anything else is WRONG_STATE
ALLOWED_REQUESTS = {
    (_IDLE, ModeRequest.STAND),
    # a rest request at rest changes nothing and is never refused (idempotent stop / clear)
    (_IDLE, ModeRequest.IDLE),
    (_IDLE, ModeRequest.STOP),
    (_STAND, ModeRequest.RUN),
    (_STAND, ModeRequest.IDLE),
    (_STAND, ModeRequest.STOP),  # rest at once
    (_RUN, ModeRequest.STOP),  # finish the cycle, then rest in IDLE
    (_RUN, ModeRequest.STAND),  # finish the cycle, then stand
    (int(State.STOPPING), ModeRequest.STOP),  # the stop in progress ends in IDLE
    (int(State.FAULT), ModeRequest.IDLE),
    # requests that change nothing are accepted (a host need not know the state first)
    (_RUN, ModeRequest.RUN),
    (int(State.FAULT), ModeRequest.STOP),  # at rest already: the fault stays latched
}
SEQ_RANGE = (0, 255)  # a command's sequence counter (one byte on the bus)
#: (SI -> protocol scale, raw range, the code a value outside it gets) of the box's variables
_BOX_VARS = (
    (1000, THETA_S_MRAD_RANGE, ResultCode.THETA_S_OUT_OF_RANGE),
    (1000, THETA_0_MRAD_RANGE, ResultCode.THETA_0_OUT_OF_RANGE),
    (1000, D_C_MILLI_RANGE, ResultCode.DUTY_OUT_OF_RANGE),
)
#: largest change per cycle the mode accepts (theta_s, theta_0 [mrad], d_c [1/1000]): a raw
#: in 1..span of the variable's range
STEP_RAW_MAX = tuple(hi - lo for _, (lo, hi), _ in _BOX_VARS)


#: Commands validated and parked for the next tick, one record per robot (``Staged``).
STAGED_FIELDS: tuple[Field, ...] = (
    ("mode", np.int64, ()),  # 0, or the ModeRequest parked
    ("from_state", np.int64, ()),  # the State the mode request was checked in
    ("gait", np.bool_, ()),  # a quantised gait is parked in the gait fields below
    *GAIT_FIELDS,  # the parked gait, quantised (firmware.clock.GAIT_FIELDS)
    ("seq", np.int64, ()),  # the parked gait's sequence counter (0..255)
    ("raws", np.int64, (4,)),  # the parked gait's GAIT_CMD raw values (for GAIT_STATUS)
    ("estop", np.bool_, ()),  # an emergency stop is parked
    ("feed", np.bool_, ()),  # a watchdog feed is parked
    ("config", np.bool_, ()),  # a configuration is parked in the staged constants
    *ADAPT_STAGED_FIELDS,  # the adaptive mode's box and enable/disable (firmware.adapt)
)
Staged = Records  # STAGED_FIELDS records


def _is_int(v: object) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


class StagingMixin:
    """``stage_gait``, ``stage_gait_arrays``, ``stage_mode``, ``stage_config``,
    ``stage_estop`` and ``feed_watchdog`` for ``Firmware`` (see the module doc)."""

    n_robots: int
    tick_hz: int
    _state: np.ndarray
    _has_gait: np.ndarray
    _slot: np.ndarray
    _gait_slots: np.ndarray
    _max_step: np.ndarray
    _adapt_on: np.ndarray
    _adapt_armed: np.ndarray
    _adapt_box: np.ndarray  # (N, 6) the box in force (GAIT_CMD units)
    _adapt_steps: np.ndarray  # (N, 3) the largest change per cycle in force
    _gait_raws: np.ndarray  # (N, 4) the active gait's GAIT_CMD raws

    def _init_staging(self, n: int) -> None:
        self.staged = allocate(STAGED_FIELDS, n)
        st = self.staged
        self._st_mode, self._st_from, self._st_gait = st.mode, st.from_state, st.gait
        self._st_q = {f: getattr(st, f) for f in GAITQ_FIELDS}
        self._st_seq, self._st_estop, self._st_feed = st.seq, st.estop, st.feed
        self._st_raws, self._st_config_flag = st.raws, st.config
        self._st_config: dict[int, FirmwareConfig] = {}  # the configs behind st.config

    def _stage_constants(self, r: int, config: FirmwareConfig) -> None:  # pragma: no cover
        raise NotImplementedError  # Firmware provides it

    def _robot(self, robot: int) -> int:
        if not _is_int(robot) or not 0 <= robot < self.n_robots:
            raise IndexError(f"robot must be an integer in [0, {self.n_robots - 1}]")
        return int(robot)

    def _robots(self, robots: object) -> np.ndarray:
        """``robots`` (an int or an array of ints) as a flat int64 index array."""
        idx = np.asarray(robots)
        if idx.size and (idx.dtype.kind not in "iu" or idx.min() < 0 or idx.max() >= self.n_robots):
            raise IndexError(f"robots must be integers in [0, {self.n_robots - 1}]")
        return idx.astype(np.int64).ravel()

    @staticmethod
    def _seqs(seq: object, shape: tuple[int, ...]) -> np.ndarray:
        lo, hi = SEQ_RANGE
        s = np.asarray(seq)
        if s.size and (s.dtype.kind not in "iu" or s.min() < lo or s.max() > hi):
            raise ValueError(f"seq must be an integer in [{lo}, {hi}] (got {seq!r})")
        try:
            return np.broadcast_to(s.astype(np.int64), shape)
        except ValueError:
            raise ValueError(f"seq must be one integer or one per robot (got {seq!r})") from None

    def stage_gait(self, robot: int, gait: Gait, seq: int) -> ResultCode:
        """Validate ``gait`` for lane ``robot``; if ACCEPTED it becomes active at the next tick.

        ``seq`` (0..255) is reported back as the lane's ``active_gait_seq``.
        """
        r = self._robot(robot)
        if not _is_int(seq):
            raise ValueError(f"seq must be an integer in [{SEQ_RANGE[0]}, {SEQ_RANGE[1]}]")
        self._seqs(seq, ())
        if not isinstance(gait, Gait):
            return ResultCode.VALUE_OUT_OF_RANGE
        vals = []
        for v in (gait.theta_s, gait.theta_0, gait.d_c, gait.omega):
            ok = isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
            vals.append(float(v) if ok else np.nan)
        ts, t0, dc, om = vals
        codes = self.stage_gait_arrays(np.array([r]), ts, t0, dc, om, seq)
        return ResultCode(int(codes[0]))

    def stage_gait_arrays(
        self,
        robots: ArrayLike,
        theta_s: ArrayLike,
        theta_0: ArrayLike,
        d_c: ArrayLike,
        omega: ArrayLike,
        seq: ArrayLike,
    ) -> np.ndarray:
        """Vectorised ``stage_gait``: int arrays of robots and per-robot gaits (SI) and seqs.

        Returns the ResultCode values (int64 array, one per entry). With repeated robots the
        last accepted entry wins. Robot indices must be integers in [0, n_robots - 1]
        (IndexError otherwise) and seqs integers in [0, 255] (ValueError otherwise).
        """
        idx = self._robots(robots)
        sq = self._seqs(seq, idx.shape)
        given = np.empty((len(idx), 4), np.float64)  # one row per entry: ts, t0, dc, omega
        for col, v in enumerate((theta_s, theta_0, d_c, omega)):
            try:
                given[:, col] = v
            except ValueError:
                raise ValueError(
                    f"gait fields must be numbers, one or one per robot (got {v!r})"
                ) from None
        ts, t0, dc, om = given.T
        codes, q = check_gait_arrays(ts, t0, dc, om, self.tick_hz, self._max_step[idx])
        # the state is the last check (docs/protocol.md): a gait that fails a range or the
        # leg-speed check is refused for that reason in any state
        accepted = codes == int(ResultCode.ACCEPTED)
        codes[accepted & (self._state[idx] == _FAULT)] = int(ResultCode.WRONG_STATE)
        ok = codes == int(ResultCode.ACCEPTED)
        lanes = idx[ok]
        for f in GAITQ_FIELDS:
            self._st_q[f][lanes] = getattr(q, f)[ok]
        self._st_seq[lanes] = sq[ok]
        values = given[ok]
        self._st_raws[lanes] = gaits_to_protocol(values)
        slots = 1 - self._slot[lanes]
        self._gait_slots[lanes, slots] = values
        self._st_gait[lanes] = True
        return codes

    def stage_mode(self, robot: int, request: ModeRequest) -> ResultCode:
        """Request a state change; WRONG_STATE unless allowed now (see docs/firmware.md)."""
        r = self._robot(robot)
        try:
            req = ModeRequest(request)
        except ValueError:
            return ResultCode.VALUE_OUT_OF_RANGE
        if (int(self._state[r]), req) not in ALLOWED_REQUESTS:
            return ResultCode.WRONG_STATE
        if req == ModeRequest.RUN and not (self._has_gait[r] or self._st_gait[r]):
            return ResultCode.WRONG_STATE
        self._st_mode[r] = int(req)
        self._st_from[r] = self._state[r]
        return ResultCode.ACCEPTED

    def stage_config(self, robot: int, config: FirmwareConfig) -> ResultCode:
        """Replace lane ``robot``'s configuration at the next tick; only in IDLE.

        CONFIG_OUT_OF_RANGE if ``config`` is not a FirmwareConfig or changes tick_hz (common
        to all lanes); the gait's own code if the lane's gait would be invalid under it.
        """
        r = self._robot(robot)
        if not isinstance(config, FirmwareConfig) or config.consts.tick_hz != self.tick_hz:
            return ResultCode.CONFIG_OUT_OF_RANGE
        if self._has_gait[r] or self._st_gait[r]:  # the leg-speed check comes before the state's
            slot = self._slot[r] if not self._st_gait[r] else 1 - self._slot[r]
            ts, t0, dc, om = self._gait_slots[r, slot]
            codes, _ = check_gait_arrays(ts, t0, dc, om, self.tick_hz, config.consts.max_step_q24)
            if int(codes) != ResultCode.ACCEPTED:
                return ResultCode(int(codes))
        if self._state[r] != _IDLE:
            return ResultCode.WRONG_STATE
        self._st_config[r] = config
        self._stage_constants(r, config)
        self._st_config_flag[r] = True
        return ResultCode.ACCEPTED

    def holds_gait(self, robot: int) -> bool:
        """True if lane ``robot`` has a gait accepted (active, or staged for the next tick)."""
        r = self._robot(robot)
        return bool(self._has_gait[r] or self._st_gait[r])

    def stage_adapt_box(
        self,
        robot: int,
        theta_s: tuple[float, float],
        theta_0: tuple[float, float],
        d_c: tuple[float, float],
    ) -> ResultCode:
        """Set the box of gaits the adaptive mode may use (SI, (lo, hi) each, rounded to
        GAIT_CMD units half up), from the next tick.

        The variable's ResultCode (THETA_S_ / THETA_0_ / DUTY_OUT_OF_RANGE) if a bound lies
        outside the gait's range or lo > hi; WRONG_STATE in FAULT or while the mode runs or is
        armed (the box is fixed while it steers)."""
        r = self._robot(robot)
        raws = np.zeros(6, np.int64)
        for i, ((scale, (lo, hi), code), pair) in enumerate(
            zip(_BOX_VARS, (theta_s, theta_0, d_c), strict=True)
        ):
            try:
                a, b = (float(v) for v in pair)
            except (TypeError, ValueError):
                return code
            if not (np.isfinite(a) and np.isfinite(b)):
                return code
            ra, rb = (int(np.floor(v * scale + 0.5)) for v in (a, b))
            if not (lo <= ra <= rb <= hi):
                return code
            raws[2 * i], raws[2 * i + 1] = ra, rb
        busy = self._adapt_on[r] or self._adapt_armed[r] or self.staged.adapt_req[r] == ADAPT_ENABLE
        if self._state[r] == _FAULT or busy:
            return ResultCode.WRONG_STATE
        self.staged.adapt_box_raws[r] = raws
        self.staged.adapt_box[r] = True
        return ResultCode.ACCEPTED

    def adapt_box(self, robot: int) -> np.ndarray:
        """The box lane ``robot``'s mode uses, or will use once a parked box is applied
        (GAIT_CMD units, ``firmware.adapt.FULL_BOX_RAWS``'s layout)."""
        r = self._robot(robot)
        src = self.staged.adapt_box_raws if self.staged.adapt_box[r] else self._adapt_box
        return src[r].copy()

    def adapt_enable_allowed(self, robot: int) -> bool:
        """True if lane ``robot``'s state lets the adaptive mode be entered now: RUN or
        STAND, a gait held and none parked, the mode neither on nor armed nor an enable
        parked (the one state check of an enable, the CAN stack's too)."""
        r = self._robot(robot)
        on = self._adapt_on[r] or self._adapt_armed[r] or self.staged.adapt_req[r] == ADAPT_ENABLE
        state_ok = self._state[r] in (_RUN, _STAND) and self._has_gait[r]
        return bool(state_ok and not self._st_gait[r] and not on)

    def stage_adapt(
        self, robot: int, enable: bool, max_step: tuple[float, float, float] | None = None
    ) -> ResultCode:
        """Enter (``enable``) or leave the adaptive gait mode at the next tick.

        Entering: in RUN, or in STAND (the mode then starts before the clock's first step in
        RUN; a rest drops it), with the mode neither on nor armed, else WRONG_STATE; with the host's gait inside the box (else
        VALUE_OUT_OF_RANGE); ``max_step`` (theta_s [rad], theta_0 [rad], d_c) is the largest
        change per cycle, each in (0, the variable's span] after rounding to GAIT_CMD units
        (else the variable's code); None keeps the last. Leaving is accepted in every state.
        """
        r = self._robot(robot)
        if not enable:
            self.staged.adapt_req[r] = ADAPT_DISABLE
            return ResultCode.ACCEPTED
        steps = self.staged.adapt_step_raws[r].copy()
        if max_step is not None:
            try:
                vals = [float(v) for v in max_step]
            except (TypeError, ValueError):
                return ResultCode.VALUE_OUT_OF_RANGE
            if len(vals) != 3:
                return ResultCode.VALUE_OUT_OF_RANGE
            for i, ((scale, _, code), v, top) in enumerate(
                zip(_BOX_VARS, vals, STEP_RAW_MAX, strict=True)
            ):
                raw = int(np.floor(v * scale + 0.5)) if np.isfinite(v) else 0
                if not 1 <= raw <= top:
                    return code
                steps[i] = raw
        elif not steps.any():
            steps[:] = self._adapt_steps[r]
        if not self.adapt_enable_allowed(r):
            return ResultCode.WRONG_STATE
        box = self.adapt_box(r)
        g = self._gait_raws[r]
        for i in range(3):
            if not box[2 * i] <= g[i] <= box[2 * i + 1]:
                return ResultCode.VALUE_OUT_OF_RANGE
        self.staged.adapt_step_raws[r] = steps
        self.staged.adapt_req[r] = ADAPT_ENABLE
        return ResultCode.ACCEPTED

    def stage_estop(self, robot: int | None = None) -> None:
        """Emergency stop of one lane (or all with None): FAULT and PWM 0 on the next tick."""
        if robot is None:
            self._st_estop[:] = True
        else:
            self._st_estop[self._robot(robot)] = True

    def feed_watchdog(self, robot: int) -> None:
        """Host heartbeat for lane ``robot``: restarts its watchdog at the next tick."""
        self._st_feed[self._robot(robot)] = True
