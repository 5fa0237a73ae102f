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

Each leg has its own phase accumulator (``leg_phase_q32``) and turn count (``leg_turns``);
the robot's master phase (``phase_q32``) advances by ``inc`` per tick, ``inc`` =
round(omega * dt / 2 pi * 2**32). A leg's *desired* phase is master + offset, offset 0 for
tripod A = {0, 3, 4} and 2**31 for tripod B = {1, 2, 5} (B lags A by half a period). Master
phase 0 is the start of tripod A's slow phase.

Gait switch (``switch``): every leg's phase is remapped by inverting the new profile at its
current commanded angle (exactly, so the angle does not move), and the master is placed so
that every leg is at or ahead of its desired phase by at most half a cycle. Each tick a leg
that is ``e`` ahead advances ``inc - min(e, inc // 2)``: legs are only ever slowed, to no
less than half speed, so speed stays within the limit, nothing reverses, and the tripod
offset is exact again within one cycle of the last switch.

Feed-forward: the target velocity is the profile slope of the leg's segment times the leg's
actual phase increment, ``(inc_leg * K_seg + 2**31) >> 32`` in SPEED_Q16, with ``K_seg``
(FF_SCALE_Q32) precomputed per gait.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware.fixedpoint import ANGLE_ONE, PHASE_HALF, PHASE_MASK, PHASE_ONE, TURN_RAD

N_LEGS = 6
TRIPOD_A = (0, 3, 4)  # left front, right middle, left rear
TRIPOD_B = (1, 2, 5)  # right front, left middle, right rear
#: Desired phase of each leg relative to the master phase (PHASE_Q32).
LEG_PHASE_OFFSET_Q32 = np.array(
    [0 if leg in TRIPOD_A else PHASE_HALF for leg in range(N_LEGS)], dtype=np.int64
)
_OFFSET = LEG_PHASE_OFFSET_Q32[None, :]
_ANGLE_MASK = ANGLE_ONE - 1


@dataclass(frozen=True)
class GaitQ:
    """Quantised gaits and their precomputed clock constants, int64 arrays of one shape.

    ``a0_q24`` slow-phase start theta_0 - theta_s/2 [ANGLE]; ``s_q24`` theta_s [ANGLE];
    ``pd_q32`` d_c [PHASE]; ``inc_q32`` phase advance per tick [PHASE];
    ``k_slow``/``k_fast`` feed-forward scales [FF_SCALE_Q32].
    """

    a0_q24: np.ndarray
    s_q24: np.ndarray
    pd_q32: np.ndarray
    inc_q32: np.ndarray
    k_slow: np.ndarray
    k_fast: np.ndarray


def quantize_gaits(theta_s, theta_0, d_c, omega, tick_hz) -> GaitQ:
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
    inc = np.floor(om / TURN_RAD * PHASE_ONE / hz + 0.5).astype(np.int64)
    hz_i = hz.astype(np.int64)
    fast = ANGLE_ONE - s
    span = PHASE_ONE - pd
    # K = slope * tick_hz * 2**24 (see module doc); numerators < 2**24 * 10**4 * 2**24 < 2**62
    k_slow = (2 * s * hz_i * ANGLE_ONE + pd) // (2 * pd)
    k_fast = (2 * fast * hz_i * ANGLE_ONE + span) // (2 * span)
    return GaitQ(a0, s, pd, inc, k_slow, k_fast)


def leg_speed_ok(q: GaitQ, max_step_q24) -> np.ndarray:
    """True where neither segment moves a leg more than ``max_step_q24`` ANGLE LSB per tick.

    Exact integer test on the quantised gait: inc * S <= max_step * Pd and
    inc * F <= max_step * (2**32 - Pd). The commanded step can then exceed max_step by at most
    1 LSB (the floor in ``rel``).
    """
    m = np.asarray(max_step_q24, dtype=np.int64)
    slow_ok = q.inc_q32 * q.s_q24 <= m * q.pd_q32
    fast_ok = q.inc_q32 * (ANGLE_ONE - q.s_q24) <= m * (PHASE_ONE - q.pd_q32)
    return slow_ok & fast_ok


class BuehlerClock:
    """Gait clocks of ``n_robots`` robots, six legs each (all arrays int64, leading robot axis).

    State: ``phase_q32`` (N,) master phase, ``cycle_count`` (N,) master wraps,
    ``leg_phase_q32`` / ``leg_turns`` (N, 6). Outputs of the last ``step``/``evaluate``:
    ``angle_q24`` (N, 6) commanded leg angle, ``omega_q16`` (N, 6) commanded leg speed.
    A robot without a gait holds a harmless placeholder gait (theta_s 0, d_c 1/2, omega 0).
    """

    def __init__(self, n_robots: int):
        n = int(n_robots)
        self.n_robots = n
        z = np.zeros(n, dtype=np.int64)
        self.a0_q24, self.s_q24, self.inc_q32 = z.copy(), z.copy(), z.copy()
        self.pd_q32 = np.full(n, PHASE_HALF, dtype=np.int64)
        self.k_slow, self.k_fast = z.copy(), z.copy()
        self.fast_q24 = np.full(n, ANGLE_ONE, dtype=np.int64)  # F = 2**24 - S
        self.span_q32 = np.full(n, PHASE_ONE - PHASE_HALF, dtype=np.int64)  # 2**32 - Pd
        self.phase_q32 = z.copy()
        self.cycle_count = z.copy()
        shape = (n, N_LEGS)
        self.leg_phase_q32 = np.broadcast_to(_OFFSET, shape).copy()
        self.leg_turns = np.zeros(shape, dtype=np.int64)
        self.angle_q24 = np.zeros(shape, dtype=np.int64)
        self.omega_q16 = np.zeros(shape, dtype=np.int64)
        # scratch, preallocated so that step() does not allocate (N, 6) arrays
        self._inc_leg = np.zeros(shape, dtype=np.int64)
        self._t1 = np.zeros(shape, dtype=np.int64)
        self._t2 = np.zeros(shape, dtype=np.int64)
        self._seg = np.zeros(shape, dtype=bool)
        self._inc_m = z.copy()
        self._rem_m = z.copy()
        self._half_inc = z.copy()
        self.evaluate()

    # ----- gait loading (acceptance / tick boundary, not per tick) -----------------------
    def load(self, robots: np.ndarray, q: GaitQ) -> None:
        """Install gait constants for ``robots`` (index array; q arrays of the same length)."""
        self.a0_q24[robots] = q.a0_q24
        self.s_q24[robots] = q.s_q24
        self.pd_q32[robots] = q.pd_q32
        self.inc_q32[robots] = q.inc_q32
        self.k_slow[robots] = q.k_slow
        self.k_fast[robots] = q.k_fast
        self.fast_q24[robots] = ANGLE_ONE - q.s_q24
        self.span_q32[robots] = PHASE_ONE - q.pd_q32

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
        turns = rel >> 24
        r = rel & _ANGLE_MASK
        # smallest phase whose profile value is >= r; both slopes < 1 so the value is exactly r
        p_slow = np.where(s > 0, (r * pd + s - 1) // np.maximum(s, 1), 0)
        p_fast = pd + ((r - s) * span + fast - 1) // fast
        phase = np.where(r <= s, p_slow, p_fast)
        self.leg_phase_q32[robots] = phase
        self.leg_turns[robots] = turns
        # master candidates: the phase each leg implies for the master
        d = (phase - _OFFSET) & PHASE_MASK
        lead = (d[:, None, :] - d[:, :, None]) & PHASE_MASK  # [robot, candidate, leg]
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
        self.leg_phase_q32[robots] = _OFFSET
        self.leg_turns[robots] = 0
        self.evaluate(robots)
        base = self.angle_q24[robots]
        turns = (np.asarray(near_q24, dtype=np.int64) - base + (ANGLE_ONE >> 1)) >> 24
        self.leg_turns[robots] = turns
        self.angle_q24[robots] = base + (turns << 24)
        self.omega_q16[robots] = 0

    # ----- per tick ----------------------------------------------------------------------
    def step(self, running: np.ndarray, stopping: np.ndarray) -> np.ndarray:
        """Advance one tick; ``running``/``stopping`` (N,) bool. Returns (N,) bool ``done``.

        Running robots advance (legs ahead of their desired phase at reduced rate); a robot
        that is also ``stopping`` clamps each leg, and the master, at its posture phase
        (offset, master 0) and is ``done`` once all of them are there. Others stay frozen.
        Integer only; no (N, 6) allocation.
        """
        inc = self.inc_q32
        inc_leg, t1, t2 = self._inc_leg, self._t1, self._t2
        # lead over the desired phase: (leg - master - offset) mod 2**32, in [0, 2**31]
        np.subtract(self.leg_phase_q32, self.phase_q32[:, None], out=t1)
        t1 -= _OFFSET
        t1 &= PHASE_MASK
        np.right_shift(inc, 1, out=self._half_inc)
        np.minimum(t1, self._half_inc[:, None], out=t1)
        np.subtract(inc[:, None], t1, out=inc_leg)
        np.copyto(self._inc_m, inc)
        # stopping: no further than the posture phase
        np.subtract(_OFFSET, self.leg_phase_q32, out=t2)
        t2 &= PHASE_MASK
        np.minimum(inc_leg, t2, out=t2)
        np.copyto(inc_leg, t2, where=stopping[:, None])
        np.negative(self.phase_q32, out=self._rem_m)
        self._rem_m &= PHASE_MASK
        np.minimum(self._inc_m, self._rem_m, out=self._rem_m)
        np.copyto(self._inc_m, self._rem_m, where=stopping)
        # frozen robots do not move
        inc_leg *= running[:, None]
        self._inc_m *= running
        self._accumulate(inc_leg, self._inc_m)
        self.evaluate()
        # feed-forward: segment slope times the leg's actual advance
        np.less(self.leg_phase_q32, self.pd_q32[:, None], out=self._seg)
        np.copyto(t1, self.k_fast[:, None])
        np.copyto(t1, self.k_slow[:, None], where=self._seg)
        np.multiply(inc_leg, t1, out=t1)
        t1 += PHASE_HALF
        np.right_shift(t1, 32, out=self.omega_q16)
        at_post = np.equal(self.leg_phase_q32, _OFFSET, out=self._seg).all(axis=1)
        return stopping & at_post & (self.phase_q32 == 0)

    def _accumulate(self, inc_leg: np.ndarray, inc_master: np.ndarray) -> None:
        """Add phase increments (>= 0) with carry into the turn/cycle counters."""
        self.leg_phase_q32 += inc_leg
        np.right_shift(self.leg_phase_q32, 32, out=self._t2)
        self.leg_turns += self._t2
        self.leg_phase_q32 &= PHASE_MASK
        self.phase_q32 += inc_master
        self.cycle_count += self.phase_q32 >> 32
        self.phase_q32 &= PHASE_MASK

    def evaluate(self, robots: np.ndarray | None = None) -> None:
        """Recompute ``angle_q24`` from phases and turns (all robots, or an index array)."""
        if robots is None:
            p, turns = self.leg_phase_q32, self.leg_turns
            a0, s, pd = self.a0_q24[:, None], self.s_q24[:, None], self.pd_q32[:, None]
            fast, span = self.fast_q24[:, None], self.span_q32[:, None]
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
            np.left_shift(turns, 24, out=out)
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
        self.angle_q24[robots] = (self.leg_turns[robots] << 24) + self.a0_q24[robots][:, None] + rel

    def advance_phase(self, robot: int, delta_q32: int) -> None:
        """Advance one robot's master and all its legs by ``delta_q32`` PHASE LSB (>= 0).

        The same accumulate-with-carry as a tick, but any size (many cycles at once, up to
        2**62): for tests of periodicity and drift. The legs keep their relative phases.
        """
        if not 0 <= delta_q32 < (1 << 62):
            raise ValueError("delta_q32 must be in [0, 2**62)")
        inc_leg = np.zeros_like(self.leg_phase_q32)
        inc_m = np.zeros_like(self.phase_q32)
        inc_leg[robot] = delta_q32
        inc_m[robot] = delta_q32
        self._accumulate(inc_leg, inc_m)
        self.evaluate()
        self.omega_q16[robot] = 0
