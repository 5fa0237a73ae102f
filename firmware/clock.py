# over ~450 lines: the clock and every kernel that touches its gait fields (quantise, load, switch, save and restore), one owner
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

from typing import NamedTuple, TypeVar

import numpy as np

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
    shift_round,
    wrap_u32,
)
from firmware.jit import inlined, kernel
from firmware.memory import Field, Records, allocate, field_names, kernel_view

N_LEGS = 6
TRIPOD_A = (0, 3, 4)  # left front, right middle, left rear
TRIPOD_B = (1, 2, 5)  # right front, left middle, right rear
#: Desired phase of each leg relative to the master phase (PHASE_Q32).
LEG_PHASE_OFFSET_Q32 = np.array(
    [0 if leg in TRIPOD_A else PHASE_HALF for leg in range(N_LEGS)], dtype=np.int64
)
_ANGLE_MASK = ANGLE_ONE - 1
_TURN_SHIFT = ANGLE.frac_bits  # ANGLE: whole turns above this bit
_CARRY_SHIFT = PHASE.frac_bits  # PHASE: the cycle carry out of the 32-bit word
_FF_SHIFT = FF_SCALE.frac_bits  # feed-forward product -> SPEED
_ADVANCE_LIMIT = 1 << (ANGLE.word_bits - 2)  # advance_phase: the int64 sums cannot overflow


class GaitQ(NamedTuple):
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


GAITQ_FIELDS: tuple[str, ...] = GaitQ._fields


#: PHASE_EXT's scale as a float (a kernel's constant)
_PHASE_EXT_SCALE = float(PHASE_EXT.scale)


#: an integer argument of a kernel that Python calls with ints and numba with int64
I64 = TypeVar("I64", int, np.int64)

#: one quantised gait: the fields of GaitQ, in order
GaitFields = tuple[np.int64, np.int64, np.int64, np.int64, np.int64, np.int64, np.int64]


@inlined
def quantize_gait(
    theta_s: float, theta_0: float, d_c: float, omega: float, tick_hz: float
) -> GaitFields:
    """One gait (SI floats, range-checked) quantised for a tick rate [Hz]: the fields of
    :class:`GaitQ`, in order. Rounding: half up for every quantity."""
    s = np.int64(np.floor(theta_s / TURN_RAD * ANGLE_ONE + 0.5))
    a0 = np.int64(np.floor((theta_0 - theta_s / 2.0) / TURN_RAD * ANGLE_ONE + 0.5))
    pd = np.int64(np.floor(d_c * PHASE_ONE + 0.5))
    # Q56 advance per tick: omega <= 20 rad/s and tick_hz >= 250 keep it below 2**50, where a
    # float64 holds every integer exactly
    inc56 = np.int64(np.floor(omega / TURN_RAD * _PHASE_EXT_SCALE / tick_hz + 0.5))
    inc = inc56 >> PHASE_EXT_BITS
    inc_ext = inc56 & PHASE_EXT_MASK
    k_slow, k_fast = ff_scales(s, pd, np.int64(tick_hz))
    return a0, s, pd, inc, inc_ext, k_slow, k_fast


@inlined
def ff_scales(s_q24: I64, pd_q32: I64, tick_hz: I64) -> tuple[I64, I64]:
    """The feed-forward scales (k_slow, k_fast) [FF_SCALE Q32] of a quantised gait:
    K = slope * tick_hz * 2**24 (see the module doc), rounded half up; the numerators are
    below 2**24 * 10**4 * 2**24 < 2**62."""
    k_slow = (2 * s_q24 * tick_hz * ANGLE_ONE + pd_q32) // (2 * pd_q32)
    rest = PHASE_ONE - pd_q32
    k_fast = (2 * (ANGLE_ONE - s_q24) * tick_hz * ANGLE_ONE + rest) // (2 * rest)
    return k_slow, k_fast


@inlined
def leg_speed_ok(
    s_q24: int | np.int64,
    pd_q32: int | np.int64,
    inc_q32: int | np.int64,
    inc_ext: int | np.int64,
    max_step_q24: int | np.int64,
) -> bool:
    """True if neither segment of a quantised gait moves a leg more than ``max_step_q24``
    ANGLE LSB per tick.

    Exact integer test with the largest whole-LSB advance of a tick,
    ``inc = inc_q32 + (inc_ext > 0)``: inc * S <= max_step * Pd and
    inc * (2**24 - S) <= max_step * (2**32 - Pd). The commanded step can then exceed max_step
    by at most 1 LSB (the floor in ``rel``).
    """
    inc = inc_q32 + (1 if inc_ext > 0 else 0)
    slow_ok = inc * s_q24 <= max_step_q24 * pd_q32
    fast_ok = inc * (ANGLE_ONE - s_q24) <= max_step_q24 * (PHASE_ONE - pd_q32)
    return bool(slow_ok and fast_ok)


#: The quantised gait a clock runs (the fields of :class:`GaitQ`, one value per record);
#: the clock's state and the staging slots both carry these fields.
GAIT_FIELDS: tuple[Field, ...] = (
    ("a0_q24", np.int64, ()),  # [ANGLE Q24] slow-phase start theta_0 - theta_s / 2
    ("s_q24", np.int64, ()),  # [ANGLE Q24] theta_s, the slow phase's sweep
    ("pd_q32", np.int64, ()),  # [PHASE Q32] d_c, where the fast phase starts
    ("inc_q32", np.int64, ()),  # [PHASE Q32] whole LSBs of the per-tick advance
    ("inc_ext", np.int64, ()),  # [PHASE_EXT low word] sub-LSB part of the per-tick advance
    ("k_slow", np.int64, ()),  # [FF_SCALE Q32] feed-forward scale of the slow phase
    ("k_fast", np.int64, ()),  # [FF_SCALE Q32] feed-forward scale of the fast phase
)
assert tuple(name for name, _, _ in GAIT_FIELDS) == GAITQ_FIELDS

#: The clock's state, one record per robot (a kernel argument: ``ClockState``).
CLOCK_FIELDS: tuple[Field, ...] = (
    *GAIT_FIELDS,  # the gait this robot's clock runs
    ("phase_q32", np.int64, ()),  # [PHASE Q32] master phase
    ("phase_ext", np.int64, ()),  # [PHASE_EXT low word] the master's sub-LSB extension
    ("cycle_count", np.int64, ()),  # master phase wraps since boot
    ("leg_phase_q32", np.int64, (N_LEGS,)),  # [PHASE Q32] each leg's phase accumulator
    ("leg_turns", np.int64, (N_LEGS,)),  # whole leg turns of each leg's profile
    ("angle_q24", np.int64, (N_LEGS,)),  # [ANGLE Q24] commanded angle (last step/evaluation)
    ("omega_q16", np.int64, (N_LEGS,)),  # [SPEED Q16] commanded speed (feed-forward)
)
ClockState = Records  # CLOCK_FIELDS records


def new_clock_state(n: int) -> np.recarray:
    """Clocks of ``n`` robots with the placeholder gait (theta_s 0, d_c 1/2, omega 0)."""
    c = allocate(CLOCK_FIELDS, n, pd_q32=PHASE_HALF, leg_phase_q32=LEG_PHASE_OFFSET_Q32)
    view = kernel_view(c)
    for r in range(n):
        clock_evaluate(view, r)
    return c


def gait_records(q: GaitQ) -> np.recarray:
    """Quantised gaits ``q`` (arrays of any one shape) as ``GAIT_FIELDS`` records, flat."""
    flat = {f: np.atleast_1d(np.asarray(getattr(q, f), np.int64)).reshape(-1) for f in GAITQ_FIELDS}
    return allocate(GAIT_FIELDS, len(flat["a0_q24"]), **flat)


# ----- kernels: one robot ``r`` of a ClockState ---------------------------------------------
@kernel
def clock_rel(p: int, s: int, pd: int) -> int:
    """Profile angle above a0 at leg phase ``p`` [ANGLE] (see the module doc)."""
    # products < 2**32 * 2**24 = 2**56: no 64-bit overflow
    if p < pd:
        return (p * s) // pd
    return s + ((p - pd) * (ANGLE_ONE - s)) // (PHASE_ONE - pd)


@kernel
def clock_evaluate(c: ClockState, r: int) -> None:
    """Recompute robot ``r``'s commanded angles from its leg phases and turns."""
    a0, s, pd = c.a0_q24[r], c.s_q24[r], c.pd_q32[r]
    for leg in range(N_LEGS):
        c.angle_q24[r, leg] = (
            (c.leg_turns[r, leg] << _TURN_SHIFT) + a0 + clock_rel(c.leg_phase_q32[r, leg], s, pd)
        )


@kernel
def clock_load(c: ClockState, r: int, q: Records, i: int) -> None:
    """Install record ``i`` of ``q`` (records with the ``GAIT_FIELDS``: the staging slots,
    or :func:`gait_records`) as robot ``r``'s gait."""
    c.a0_q24[r] = q.a0_q24[i]
    c.s_q24[r] = q.s_q24[i]
    c.pd_q32[r] = q.pd_q32[i]
    c.inc_q32[r] = q.inc_q32[i]
    c.inc_ext[r] = q.inc_ext[i]
    c.k_slow[r] = q.k_slow[i]
    c.k_fast[r] = q.k_fast[i]


@kernel
def clock_switch(c: ClockState, r: int, q: Records, i: int) -> None:
    """Change robot ``r``'s running gait with its commanded angles unchanged.

    Each leg's phase and turn count are recomputed by inverting the new profile at its
    current ``angle_q24``; then the master phase is placed at the leg that is furthest
    behind its desired phase (see the module doc), so no leg ever needs to speed up.
    """
    clock_load(c, r, q, i)
    a0_q24, s_q24, pd_q32 = c.a0_q24[r], c.s_q24[r], c.pd_q32[r]
    fast = ANGLE_ONE - s_q24
    span = PHASE_ONE - pd_q32
    for leg in range(N_LEGS):
        rel = c.angle_q24[r, leg] - a0_q24
        turns = rel >> _TURN_SHIFT
        rr = rel & _ANGLE_MASK
        # smallest phase whose profile value is >= rr; both slopes < 1 so it is exactly rr
        if rr <= s_q24:
            phase = (rr * pd_q32 + s_q24 - 1) // s_q24 if s_q24 > 0 else 0
        else:
            phase = pd_q32 + ((rr - s_q24) * span + fast - 1) // fast
        c.leg_phase_q32[r, leg] = phase
        c.leg_turns[r, leg] = turns
    # master candidates: the phase each leg implies for the master; take the one that
    # minimises the largest lead of any leg over it (first such leg on a tie)
    best_lead = PHASE_ONE
    best = 0
    for cand in range(N_LEGS):
        d_c = wrap_u32(c.leg_phase_q32[r, cand] - LEG_PHASE_OFFSET_Q32[cand])
        worst = 0
        for leg in range(N_LEGS):
            d = wrap_u32(c.leg_phase_q32[r, leg] - LEG_PHASE_OFFSET_Q32[leg])
            lead = wrap_u32(d - d_c)
            if lead > worst:
                worst = lead
        if worst < best_lead:
            best_lead = worst
            best = d_c
    c.phase_q32[r] = best
    clock_evaluate(c, r)


@kernel
def clock_save_gait(c: ClockState, r: int, out: np.ndarray) -> None:
    """Copy robot ``r``'s gait (the GAIT_FIELDS, in order) into ``out`` (7,)."""
    out[0], out[1], out[2] = c.a0_q24[r], c.s_q24[r], c.pd_q32[r]
    out[3], out[4] = c.inc_q32[r], c.inc_ext[r]
    out[5], out[6] = c.k_slow[r], c.k_fast[r]


@kernel
def clock_restore_gait(c: ClockState, r: int, saved: np.ndarray) -> bool:
    """Switch robot ``r`` (with continuity: :func:`clock_switch`) to the gait
    :func:`clock_save_gait` wrote into ``saved``; False (nothing done) if it runs it
    already."""
    same = (
        c.a0_q24[r] == saved[0] and c.s_q24[r] == saved[1] and c.pd_q32[r] == saved[2]
        and c.inc_q32[r] == saved[3] and c.inc_ext[r] == saved[4]
        and c.k_slow[r] == saved[5] and c.k_fast[r] == saved[6]
    )  # fmt: skip
    if same:
        return False
    c.a0_q24[r], c.s_q24[r], c.pd_q32[r] = saved[0], saved[1], saved[2]
    c.inc_q32[r], c.inc_ext[r] = saved[3], saved[4]
    c.k_slow[r], c.k_fast[r] = saved[5], saved[6]
    clock_switch(c, r, c, r)
    return True


@kernel
def clock_reset_to_posture(c: ClockState, r: int, near_q24: np.ndarray) -> None:
    """Freeze robot ``r`` at the starting posture (master phase 0), nearest to ``near_q24``.

    Tripod A legs go to phase 0, B legs to phase 1/2; each leg's turn count is chosen so
    that its posture angle is within half a turn of ``near_q24[leg]``.
    """
    c.phase_q32[r] = 0
    c.phase_ext[r] = 0
    a0, s, pd = c.a0_q24[r], c.s_q24[r], c.pd_q32[r]
    for leg in range(N_LEGS):
        p = LEG_PHASE_OFFSET_Q32[leg]
        c.leg_phase_q32[r, leg] = p
        base = a0 + clock_rel(p, s, pd)
        turns = (near_q24[leg] - base + (ANGLE_ONE >> 1)) >> _TURN_SHIFT
        c.leg_turns[r, leg] = turns
        c.angle_q24[r, leg] = base + (turns << _TURN_SHIFT)
        c.omega_q16[r, leg] = 0


@kernel
def clock_step(c: ClockState, r: int, running: bool, stopping: bool) -> bool:
    """Advance robot ``r``'s clock one tick; return True when a stop is complete (``done``).

    A running robot advances (legs ahead of their desired phase at reduced rate); one that
    is also ``stopping`` clamps each leg, and the master, at its posture phase (offset,
    master 0) and is done once all of them are there. Otherwise it stays frozen.
    """
    ext = c.phase_ext[r] + c.inc_ext[r]
    inc = (ext >> PHASE_EXT_BITS) + c.inc_q32[r]  # this tick's whole-LSB advance
    if running:
        c.phase_ext[r] = ext & PHASE_EXT_MASK
    master = c.phase_q32[r]
    inc_m = inc
    if stopping:
        inc_m = min(inc_m, wrap_u32(-master))
    if not running:
        inc_m = 0
    pd = c.pd_q32[r]
    all_home = True
    for leg in range(N_LEGS):
        p = c.leg_phase_q32[r, leg]
        off = LEG_PHASE_OFFSET_Q32[leg]
        # lead over the desired phase, (leg - master - offset) mod 2**32: slowed by it
        inc_leg = inc - min(wrap_u32(p - master - off), inc >> 1)
        if stopping:  # no further than the posture phase
            inc_leg = min(inc_leg, wrap_u32(off - p))
        if not running:
            inc_leg = 0
        p += inc_leg
        c.leg_turns[r, leg] += p >> _CARRY_SHIFT
        p = wrap_u32(p)
        c.leg_phase_q32[r, leg] = p
        # feed-forward: segment slope times the leg's actual advance
        k = c.k_slow[r] if p < pd else c.k_fast[r]
        c.omega_q16[r, leg] = shift_round(inc_leg * k, _FF_SHIFT)
        if p != off:
            all_home = False
    master += inc_m
    c.cycle_count[r] += master >> _CARRY_SHIFT
    c.phase_q32[r] = wrap_u32(master)
    clock_evaluate(c, r)
    done = all_home and stopping and c.phase_q32[r] == 0
    if done:  # a finished stop sits exactly at phase 0: drop the sub-LSB remainder too
        c.phase_ext[r] = 0
    return done


@kernel
def clock_advance(c: ClockState, r: int, delta_q32: int) -> None:
    """Advance robot ``r``'s master and legs by ``delta_q32`` PHASE LSB with carries."""
    for leg in range(N_LEGS):
        p = c.leg_phase_q32[r, leg] + delta_q32
        c.leg_turns[r, leg] += p >> _CARRY_SHIFT
        c.leg_phase_q32[r, leg] = wrap_u32(p)
        c.omega_q16[r, leg] = 0
    m = c.phase_q32[r] + delta_q32
    c.cycle_count[r] += m >> _CARRY_SHIFT
    c.phase_q32[r] = wrap_u32(m)
    clock_evaluate(c, r)


@kernel
def clock_step_all(
    c: ClockState, running: np.ndarray, stopping: np.ndarray, done: np.ndarray
) -> None:
    """``clock_step`` for every robot (``done`` (N,) bool is written)."""
    for r in range(c.phase_q32.shape[0]):
        done[r] = clock_step(c, r, running[r], stopping[r])


class BuehlerClock:
    """Gait clocks of ``n_robots`` robots, six legs each (all arrays int64, leading robot axis).

    A thin owner of a ``CLOCK_FIELDS`` record per robot (``self.state``) for tests, figures
    and set-up; the firmware's tick calls the kernels on the state directly. The state's
    fields are also attributes (``phase_q32``, ``leg_phase_q32``, ``angle_q24``, ...). A robot
    without a gait holds a harmless placeholder gait (theta_s 0, d_c 1/2, omega 0).
    """

    def __init__(self, n_robots: int):
        n = int(n_robots)
        self.n_robots = n
        self.state = new_clock_state(n)
        self._view = kernel_view(self.state)
        for name in field_names(self.state):
            setattr(self, name, getattr(self.state, name))
        self._done = np.zeros(n, dtype=bool)

    def load(self, robots: np.ndarray, q: GaitQ) -> None:
        """Install gait constants for ``robots`` (index array; q arrays of the same length)."""
        qa = kernel_view(gait_records(q))
        for i, r in enumerate(np.asarray(robots, dtype=np.int64).ravel()):
            clock_load(self._view, int(r), qa, i)

    def switch(self, robots: np.ndarray, q: GaitQ) -> None:
        """Change the gait of running ``robots`` with the commanded angles unchanged."""
        qa = kernel_view(gait_records(q))
        for i, r in enumerate(np.asarray(robots, dtype=np.int64).ravel()):
            clock_switch(self._view, int(r), qa, i)

    def reset_to_posture(self, robots: np.ndarray, near_q24: np.ndarray) -> None:
        """Freeze ``robots`` at the starting posture, each leg nearest its row of ``near_q24``."""
        near = np.asarray(near_q24, dtype=np.int64).reshape(-1, N_LEGS)
        for i, r in enumerate(np.asarray(robots, dtype=np.int64).ravel()):
            clock_reset_to_posture(self._view, int(r), near[i])

    def step(self, running: np.ndarray, stopping: np.ndarray) -> np.ndarray:
        """Advance one tick; ``running``/``stopping`` (N,) bool. Returns (N,) bool ``done``
        (a scratch array overwritten by the next call)."""
        clock_step_all(
            self._view,
            np.asarray(running, dtype=bool),
            np.asarray(stopping, dtype=bool),
            self._done,
        )
        return self._done

    def evaluate(self, robots: np.ndarray | None = None) -> None:
        """Recompute ``angle_q24`` from phases and turns (all robots, or an index array)."""
        idx = range(self.n_robots) if robots is None else np.asarray(robots).ravel()
        for r in idx:
            clock_evaluate(self._view, int(r))

    def advance_phase(self, robot: int, delta_q32: int) -> None:
        """Advance one robot's master and all its legs by ``delta_q32`` PHASE LSB (>= 0).

        The same accumulate-with-carry as a tick, but any size (many cycles at once, up to
        2**62): for tests of periodicity and drift. The legs keep their relative phases and
        the sub-LSB extension word is left as it is.
        """
        if not 0 <= delta_q32 < _ADVANCE_LIMIT:
            raise ValueError(f"delta_q32 must be in [0, {_ADVANCE_LIMIT})")
        clock_advance(self._view, int(robot), int(delta_q32))
