"""Buehler clock for six legs in two tripods, batched over robots, integers only.

Profile of one leg (leg coordinates, ANGLE_Q24; phase ``p`` in PHASE_Q32, ``P`` = 2**32)::

    angle(turns, p) = turns * 2**24 + a0 + rel(p)
    rel(p) = floor(p * S / Pd)                       0  <= p < Pd    slow phase
           = S + floor((p - Pd) * F / (P - Pd))      Pd <= p < P     fast phase

with ``a0`` = theta_0 - theta_s / 2, ``S`` = theta_s, ``F`` = 2**24 - S, ``Pd`` = d_c * 2**32
(all quantised once, when the gait is accepted). ``rel`` is exactly 0 at p = 0, exactly S at
p = Pd and tends to exactly 2**24 at p = P, so the profile is continuous and monotone and
``angle`` after N whole cycles is exactly N * 2**24 further on: there is no drift, by
construction. Both slopes are below 1 ANGLE LSB per PHASE LSB (S/Pd <= 0.32/0.05 * 2**-8),
so every angle value is reached by some phase, which the gait switch uses.

Phase accumulator. The robot's master phase is held in Q56 (``fixedpoint.PHASE_EXT``): the
PHASE_Q32 word ``phase_q32`` plus a 24-bit extension word ``phase_ext`` below it. The per-tick
increment is ``round(omega * dt / 2 pi * 2**56)``, split into a whole PHASE part ``inc_q32``
and a sub-LSB part ``inc_ext``; each tick ``phase_ext += inc_ext`` and its carry (0 or 1) is
added to this tick's whole-LSB advance ``inc_q32 + carry``. The rounding error is then at most
2**-57 cycle per tick: at 10 kHz and the steepest accepted profile (125 rad per cycle) an
angle error of 1e-3 rad would take ~3.6 years to build up. The profile only ever sees whole
PHASE LSBs, so the no-drift property above is unchanged.

Each leg has its own phase accumulator (``leg_phase_q32``) and turn count (``leg_turns``);
a leg's *desired* phase is master + offset, offset 0 for tripod A = {0, 3, 4} and 2**31 for
tripod B = {1, 2, 5} (B lags A by half a period). Master phase 0 is the start of tripod A's
slow phase. All legs of a robot share the master's extension word (they advance by the same
carry), so legs in step stay exactly in step.

Gait switch (``switch``): every leg's phase is remapped by inverting the new profile at its
current commanded angle (exactly, so the angle does not move), and the master is placed so
that every leg is at or ahead of its desired phase by at most half a cycle. Each tick a leg
that is ``e`` ahead advances ``inc - min(e, inc // 2)`` (``inc`` this tick's whole-LSB
advance): legs are only ever slowed, to no less than half speed, so speed stays within the
limit, nothing reverses, and the tripod offset is exact again within one cycle of the last
switch.

Feed-forward: the target velocity is the profile slope of the leg's segment times the leg's
actual phase increment, ``shift_round(inc_leg * K_seg, 32)`` in SPEED_Q16, with ``K_seg``
(FF_SCALE_Q32) precomputed per gait.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from firmware.fixedpoint import (
    ANGLE,
    ANGLE_ONE,
    FF_SCALE,
    PHASE,
    PHASE_EXT,
    PHASE_EXT_BITS,
    PHASE_EXT_MASK,
    PHASE_HALF,
    PHASE_ONE,
    TURN_RAD,
    asr,
    shift_round,
    wrap_u32,
)

N_LEGS = 6
TRIPOD_A = (0, 3, 4)  # left front, right middle, left rear
TRIPOD_B = (1, 2, 5)  # right front, left middle, right rear
#: Desired phase of each leg relative to the master phase (PHASE_Q32).
LEG_PHASE_OFFSET_Q32 = np.array(
    [0 if leg in TRIPOD_A else PHASE_HALF for leg in range(N_LEGS)], dtype=np.int64
)
_OFFSET = LEG_PHASE_OFFSET_Q32[None, :]
_ANGLE_MASK = ANGLE_ONE - 1
_TURN_SHIFT = ANGLE.frac_bits  # ANGLE: whole turns above this bit
_CARRY_SHIFT = PHASE.frac_bits  # PHASE: the cycle carry out of the 32-bit word
_FF_SHIFT = FF_SCALE.frac_bits  # feed-forward product -> SPEED
_ADVANCE_LIMIT = 1 << (ANGLE.word_bits - 2)  # advance_phase: the int64 sums cannot overflow


@dataclass(frozen=True)
class GaitQ:
    """Quantised gaits and their precomputed clock constants, int64 arrays of one shape.

    ``a0_q24`` slow-phase start theta_0 - theta_s/2 [ANGLE]; ``s_q24`` theta_s [ANGLE];
    ``pd_q32`` d_c [PHASE]; ``inc_q32`` whole PHASE LSBs of the per-tick advance and
    ``inc_ext`` its sub-LSB part [PHASE_EXT low word]; ``k_slow``/``k_fast`` feed-forward
    scales [FF_SCALE_Q32].
    """

    a0_q24: np.ndarray
    s_q24: np.ndarray
    pd_q32: np.ndarray
    inc_q32: np.ndarray
    inc_ext: np.ndarray
    k_slow: np.ndarray
    k_fast: np.ndarray


GAITQ_FIELDS = tuple(f.name for f in fields(GaitQ))


def quantize_gaits(
    theta_s: ArrayLike, theta_0: ArrayLike, d_c: ArrayLike, omega: ArrayLike, tick_hz: ArrayLike
) -> GaitQ:
    """Quantise gaits (SI floats, any broadcastable shapes) for a tick rate [Hz].

    Inputs must already be range-checked (config.validate_gait does it). Rounding: half up
    for every quantity. Runs at acceptance time, never in the tick.
    """
    ts, t0, dc, om, hz = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (theta_s, theta_0, d_c, omega, tick_hz))
    )
    s = np.floor(ts / TURN_RAD * ANGLE_ONE + 0.5).astype(np.int64)
    a0 = np.floor((t0 - ts / 2.0) / TURN_RAD * ANGLE_ONE + 0.5).astype(np.int64)
    pd = np.floor(dc * PHASE_ONE + 0.5).astype(np.int64)
    # Q56 advance per tick: omega <= 20 rad/s and tick_hz >= 250 keep it below 2**50, where a
    # float64 holds every integer exactly
    inc56 = np.floor(om / TURN_RAD * float(PHASE_EXT.scale) / hz + 0.5).astype(np.int64)
    inc = asr(inc56, PHASE_EXT_BITS)
    inc_ext = np.bitwise_and(inc56, PHASE_EXT_MASK)
    hz_i = hz.astype(np.int64)
    fast = ANGLE_ONE - s
    span = PHASE_ONE - pd
    # K = slope * tick_hz * 2**24 (see module doc); numerators < 2**24 * 10**4 * 2**24 < 2**62
    k_slow = (2 * s * hz_i * ANGLE_ONE + pd) // (2 * pd)
    k_fast = (2 * fast * hz_i * ANGLE_ONE + span) // (2 * span)
    return GaitQ(a0, s, pd, inc, inc_ext, k_slow, k_fast)


def leg_speed_ok(q: GaitQ, max_step_q24: ArrayLike) -> np.ndarray:
    """True where neither segment moves a leg more than ``max_step_q24`` ANGLE LSB per tick.

    Exact integer test on the quantised gait with the largest whole-LSB advance of a tick,
    ``inc = inc_q32 + (inc_ext > 0)``: inc * S <= max_step * Pd and
    inc * (2**24 - S) <= max_step * (2**32 - Pd). The commanded step can then exceed max_step
    by at most 1 LSB (the floor in ``rel``).
    """
    m = np.asarray(max_step_q24, dtype=np.int64)
    inc = q.inc_q32 + (q.inc_ext > 0)
    slow_ok = inc * q.s_q24 <= m * q.pd_q32
    fast_ok = inc * (ANGLE_ONE - q.s_q24) <= m * (PHASE_ONE - q.pd_q32)
    return slow_ok & fast_ok


class BuehlerClock:
    """Gait clocks of ``n_robots`` robots, six legs each (all arrays int64, leading robot axis).

    State: ``phase_q32`` (N,) master phase and ``phase_ext`` (N,) its sub-LSB extension,
    ``cycle_count`` (N,) master wraps, ``leg_phase_q32`` / ``leg_turns`` (N, 6). Outputs of
    the last ``step``/``evaluate``: ``angle_q24`` (N, 6) commanded leg angle, ``omega_q16``
    (N, 6) commanded leg speed. A robot without a gait holds a harmless placeholder gait
    (theta_s 0, d_c 1/2, omega 0).
    """

    def __init__(self, n_robots: int):
        n = int(n_robots)
        self.n_robots = n
        z = np.zeros(n, dtype=np.int64)
        self.a0_q24, self.s_q24, self.inc_q32, self.inc_ext = z.copy(), z.copy(), z.copy(), z.copy()
        self.pd_q32 = np.full(n, PHASE_HALF, dtype=np.int64)
        self.k_slow, self.k_fast = z.copy(), z.copy()
        self.fast_q24 = np.full(n, ANGLE_ONE, dtype=np.int64)  # F = 2**24 - S
        self.span_q32 = np.full(n, PHASE_ONE - PHASE_HALF, dtype=np.int64)  # 2**32 - Pd
        self.phase_q32 = z.copy()
        self.phase_ext = z.copy()
        self.cycle_count = z.copy()
        shape = (n, N_LEGS)
        # (N, 6) copies of the per-robot gait constants and of the leg offsets: numpy
        # allocates a buffer for a ufunc that broadcasts (N, 1) against (N, 6)
        self._off6 = np.broadcast_to(_OFFSET, shape).copy()
        self._a06, self._s6, self._k_slow6, self._k_fast6 = (
            np.zeros(shape, dtype=np.int64) for _ in range(4)
        )
        self._pd6 = np.full(shape, PHASE_HALF, dtype=np.int64)
        self._fast6 = np.full(shape, ANGLE_ONE, dtype=np.int64)
        self._span6 = np.full(shape, PHASE_ONE - PHASE_HALF, dtype=np.int64)
        self.leg_phase_q32 = self._off6.copy()
        self.leg_turns = np.zeros(shape, dtype=np.int64)
        self.angle_q24 = np.zeros(shape, dtype=np.int64)
        self.omega_q16 = np.zeros(shape, dtype=np.int64)
        # scratch, preallocated so that step() allocates no array memory
        self._inc_leg = np.zeros(shape, dtype=np.int64)
        self._t1 = np.zeros(shape, dtype=np.int64)
        self._t2 = np.zeros(shape, dtype=np.int64)
        self._seg = np.zeros(shape, dtype=bool)
        self._inc = z.copy()  # this tick's whole-LSB advance of the master
        self._ext = z.copy()
        self._inc_m = z.copy()
        self._rem_m = z.copy()
        self._half_inc = z.copy()
        self._carry = z.copy()
        self._frozen = np.zeros(n, dtype=bool)
        self._b1 = np.zeros(n, dtype=bool)
        self._done = np.zeros(n, dtype=bool)
        self.evaluate()

    # ----- gait loading (acceptance / tick boundary, not per tick) -----------------------
    def load(self, robots: np.ndarray, q: GaitQ) -> None:
        """Install gait constants for ``robots`` (index array; q arrays of the same length)."""
        self.a0_q24[robots] = q.a0_q24
        self.s_q24[robots] = q.s_q24
        self.pd_q32[robots] = q.pd_q32
        self.inc_q32[robots] = q.inc_q32
        self.inc_ext[robots] = q.inc_ext
        self.k_slow[robots] = q.k_slow
        self.k_fast[robots] = q.k_fast
        self.fast_q24[robots] = ANGLE_ONE - q.s_q24
        self.span_q32[robots] = PHASE_ONE - q.pd_q32
        for six, one in (
            (self._a06, self.a0_q24),
            (self._s6, self.s_q24),
            (self._pd6, self.pd_q32),
            (self._k_slow6, self.k_slow),
            (self._k_fast6, self.k_fast),
            (self._fast6, self.fast_q24),
            (self._span6, self.span_q32),
        ):
            six[robots] = one[robots][:, None]

    def switch(self, robots: np.ndarray, q: GaitQ) -> None:
        """Change the gait of running ``robots`` with the commanded angles unchanged.

        Each leg's phase and turn count are recomputed by inverting the new profile at its
        current ``angle_q24``; then the master phase is placed at the leg that is furthest
        behind its desired phase (see the module doc), so no leg ever needs to speed up.
        """
        robots = np.asarray(robots, dtype=np.intp)
        theta = self.angle_q24[robots]
        self.load(robots, q)
        a0 = self.a0_q24[robots][:, None]
        s = self.s_q24[robots][:, None]
        pd = self.pd_q32[robots][:, None]
        fast = self.fast_q24[robots][:, None]
        span = self.span_q32[robots][:, None]
        rel = theta - a0
        turns = asr(rel, _TURN_SHIFT)
        r = rel & _ANGLE_MASK
        # smallest phase whose profile value is >= r; both slopes < 1 so the value is exactly r
        p_slow = np.where(s > 0, (r * pd + s - 1) // np.maximum(s, 1), 0)
        p_fast = pd + ((r - s) * span + fast - 1) // fast
        phase = np.where(r <= s, p_slow, p_fast)
        self.leg_phase_q32[robots] = phase
        self.leg_turns[robots] = turns
        # master candidates: the phase each leg implies for the master
        d = wrap_u32(phase - _OFFSET)
        lead = wrap_u32(d[:, None, :] - d[:, :, None])  # [robot, candidate, leg]
        best = np.argmin(lead.max(axis=2), axis=1)
        self.phase_q32[robots] = d[np.arange(len(robots)), best]
        self.evaluate(robots)

    def reset_to_posture(self, robots: np.ndarray, near_q24: np.ndarray) -> None:
        """Freeze ``robots`` at the starting posture (master phase 0), nearest to ``near_q24``.

        Tripod A legs go to phase 0, B legs to phase 1/2; each leg's turn count is chosen so
        that its posture angle is within half a turn of ``near_q24`` (its row of (len, 6)).
        """
        robots = np.asarray(robots, dtype=np.intp)
        self.phase_q32[robots] = 0
        self.phase_ext[robots] = 0
        self.leg_phase_q32[robots] = _OFFSET
        self.leg_turns[robots] = 0
        self.evaluate(robots)
        base = self.angle_q24[robots]
        turns = asr(np.asarray(near_q24, dtype=np.int64) - base + (ANGLE_ONE >> 1), _TURN_SHIFT)
        self.leg_turns[robots] = turns
        self.angle_q24[robots] = base + (turns << _TURN_SHIFT)
        self.omega_q16[robots] = 0

    # ----- per tick ----------------------------------------------------------------------
    def step(self, running: np.ndarray, stopping: np.ndarray) -> np.ndarray:
        """Advance one tick; ``running``/``stopping`` (N,) bool. Returns (N,) bool ``done``.

        Running robots advance (legs ahead of their desired phase at reduced rate); a robot
        that is also ``stopping`` clamps each leg, and the master, at its posture phase
        (offset, master 0) and is ``done`` once all of them are there. Others stay frozen.
        Integer only; every array written is preallocated (the returned ``done`` is a
        scratch array overwritten by the next call).
        """
        inc, inc_leg, t1, t2, off = self._inc, self._inc_leg, self._t1, self._t2, self._off6
        frozen = np.logical_not(running, out=self._frozen)
        # this tick's whole-LSB advance: inc_q32 + the carry out of the Q56 extension word
        np.add(self.phase_ext, self.inc_ext, out=self._ext)
        np.right_shift(self._ext, PHASE_EXT_BITS, out=inc)
        inc += self.inc_q32
        np.bitwise_and(self._ext, PHASE_EXT_MASK, out=self._ext)
        np.copyto(self.phase_ext, self._ext, where=running)
        # lead over the desired phase: (leg - master - offset) mod 2**32, in [0, 2**31]
        np.copyto(t1, self.phase_q32[:, None])
        np.subtract(self.leg_phase_q32, t1, out=t1)
        t1 -= off
        wrap_u32(t1, out=t1)
        np.right_shift(inc, 1, out=self._half_inc)
        np.copyto(inc_leg, self._half_inc[:, None])
        np.minimum(t1, inc_leg, out=t1)
        np.copyto(inc_leg, inc[:, None])
        inc_leg -= t1
        np.copyto(self._inc_m, inc)
        # stopping: no further than the posture phase
        np.subtract(off, self.leg_phase_q32, out=t2)
        wrap_u32(t2, out=t2)
        np.minimum(inc_leg, t2, out=t2)
        np.copyto(inc_leg, t2, where=stopping[:, None])
        np.negative(self.phase_q32, out=self._rem_m)
        wrap_u32(self._rem_m, out=self._rem_m)
        np.minimum(self._inc_m, self._rem_m, out=self._rem_m)
        np.copyto(self._inc_m, self._rem_m, where=stopping)
        # frozen robots do not move
        np.copyto(inc_leg, 0, where=frozen[:, None])
        np.copyto(self._inc_m, 0, where=frozen)
        self._accumulate(inc_leg, self._inc_m)
        self.evaluate()
        # feed-forward: segment slope times the leg's actual advance
        np.less(self.leg_phase_q32, self._pd6, out=self._seg)
        np.copyto(t1, self._k_fast6)
        np.copyto(t1, self._k_slow6, where=self._seg)
        np.multiply(inc_leg, t1, out=t1)
        shift_round(t1, _FF_SHIFT, out=self.omega_q16)
        np.equal(self.leg_phase_q32, off, out=self._seg)
        done = np.all(self._seg, axis=1, out=self._done)
        done &= stopping
        np.equal(self.phase_q32, 0, out=self._b1)
        done &= self._b1
        # a finished stop sits exactly at phase 0: drop the sub-LSB remainder too
        np.copyto(self.phase_ext, 0, where=done)
        return done

    def _accumulate(self, inc_leg: np.ndarray, inc_master: np.ndarray) -> None:
        """Add phase increments (>= 0) with carry into the turn/cycle counters."""
        self.leg_phase_q32 += inc_leg
        np.right_shift(self.leg_phase_q32, _CARRY_SHIFT, out=self._t2)
        self.leg_turns += self._t2
        wrap_u32(self.leg_phase_q32, out=self.leg_phase_q32)
        self.phase_q32 += inc_master
        np.right_shift(self.phase_q32, _CARRY_SHIFT, out=self._carry)
        self.cycle_count += self._carry
        wrap_u32(self.phase_q32, out=self.phase_q32)

    def evaluate(self, robots: np.ndarray | None = None) -> None:
        """Recompute ``angle_q24`` from phases and turns (all robots, or an index array)."""
        if robots is None:
            p, turns = self.leg_phase_q32, self.leg_turns
            a0, s, pd, fast, span = self._a06, self._s6, self._pd6, self._fast6, self._span6
            t1, t2, seg, out = self._t1, self._t2, self._seg, self.angle_q24
            # products < 2**32 * 2**24 = 2**56: no 64-bit overflow
            np.multiply(p, s, out=t1)
            np.floor_divide(t1, pd, out=t1)
            np.subtract(p, pd, out=t2)
            t2 *= fast
            np.floor_divide(t2, span, out=t2)
            t2 += s
            np.less(p, pd, out=seg)
            np.copyto(t2, t1, where=seg)
            np.left_shift(turns, _TURN_SHIFT, out=out)
            out += a0
            out += t2
            return
        robots = np.asarray(robots, dtype=np.intp)
        p = self.leg_phase_q32[robots]
        s = self.s_q24[robots][:, None]
        pd = self.pd_q32[robots][:, None]
        rel = np.where(
            p < pd,
            p * s // pd,
            s + (p - pd) * self.fast_q24[robots][:, None] // self.span_q32[robots][:, None],
        )
        self.angle_q24[robots] = (
            (self.leg_turns[robots] << _TURN_SHIFT) + self.a0_q24[robots][:, None] + rel
        )

    def advance_phase(self, robot: int, delta_q32: int) -> None:
        """Advance one robot's master and all its legs by ``delta_q32`` PHASE LSB (>= 0).

        The same accumulate-with-carry as a tick, but any size (many cycles at once, up to
        2**62): for tests of periodicity and drift. The legs keep their relative phases and
        the sub-LSB extension word is left as it is.
        """
        if not 0 <= delta_q32 < _ADVANCE_LIMIT:
            raise ValueError(f"delta_q32 must be in [0, {_ADVANCE_LIMIT})")
        inc_leg = np.zeros_like(self.leg_phase_q32)
        inc_m = np.zeros_like(self.phase_q32)
        inc_leg[robot] = delta_q32
        inc_m[robot] = delta_q32
        self._accumulate(inc_leg, inc_m)
        self.evaluate()
        self.omega_q16[robot] = 0
