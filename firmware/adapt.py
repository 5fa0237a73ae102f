"""The adaptive gait mode: the firmware moves its gait cycle by cycle toward the gait of the
ground it measures.

Policy (a table learnt offline, ``FirmwareConfig.adapt_table``): each row is a gait and the
lowest ground resistance k [N/m] it is for. Once per clock cycle (at the master phase's wrap)
in RUN, and the first time on the tick a leg has first measured the ground, the mode

1. sorts the six legs' last measured resistances (``firmware.ground``: ``leg_k_q16``; legs
   without one are left out, and with none the mode waits) and takes two quantiles of them,
   ``adapt_quantiles`` (up, down): the legs cross a boundary one after another, front first,
   and the quantiles say how many must have crossed before the mode moves to firmer (up) or
   looser (down) ground's row. The defaults (0.6, 0.8) move up once three legs read firmer
   ground and down once five read looser; up <= down, so the two never hold at once (with
   up > down, two legs on packed grains and four on loose would move the mode up and down on
   alternate cycles);
2. moves up, row by row, past every edge the up-quantile has passed by ``adapt_hysteresis``
   (a fraction); or else down, row by row, past every edge the down-quantile is below by that
   fraction; so a reading near an edge does not toggle it;
3. clips the row's gait to the host's box and moves the running gait toward it by at most the
   host's step per cycle in each of theta_s, theta_0 and d_c (GAIT_CMD units);
4. quantises the result with integer arithmetic only and applies it through the clock's
   continuity switch (``clock_switch``: the commanded angles do not move) if both phases pass
   the leg-speed limit; otherwise it halves the step (at most four times) and else stays.

omega is always the host's. The mode only chooses gaits: the watchdog, e-stop, stall, encoder
jump and every state transition run as without it. It lives in RUN: an enable in STAND arms
it, and it starts on the first tick in RUN, before the clock's first step there; leaving RUN (a stop, a fault), an ADAPT disable or a
new host gait ends it (and disarms it); all but the last switch back to the host's gait
through the same continuity switch.
"""

from __future__ import annotations

import numpy as np

from firmware.clock import (
    GAIT_FIELDS,
    N_LEGS,
    clock_restore_gait,
    clock_save_gait,
    clock_switch,
    ff_scales,
    leg_speed_ok,
)
from firmware.config import (
    ADAPT_TABLE_MAX,
    D_C_MILLI_RANGE,
    THETA_0_MRAD_RANGE,
    THETA_S_MRAD_RANGE,
)
from firmware.fixedpoint import ANGLE_ONE, PHASE_ONE, TURN_RAD
from firmware.jit import called, inlined
from firmware.memory import Field, Records

#: the host's box of gaits, GAIT_CMD units: theta_s lo, hi [mrad], theta_0 lo, hi [mrad],
#: d_c lo, hi [1/1000]; the default box is every gait the firmware accepts
FULL_BOX_RAWS = (*THETA_S_MRAD_RANGE, *THETA_0_MRAD_RANGE, *D_C_MILLI_RANGE)
#: largest change per cycle (theta_s [mrad], theta_0 [mrad], d_c [1/1000]) by default
DEFAULT_STEP_RAWS = (200, 200, 50)
#: the number of GAIT fields a stored gait keeps (firmware.clock.GAIT_FIELDS)
N_GAIT_FIELDS = len(GAIT_FIELDS)
#: halvings of a step that fails the leg-speed limit before the mode stays where it is
MAX_HALVINGS = 4
#: the quantiles' unit (FirmwareConfig.adapt_quantiles)
QUANTILE_ONE = 1000
#: [ANGLE Q24 per mrad, Q32] theta in mrad -> ANGLE: 2**24 / (2000 pi), in Q32
MRAD_TO_ANGLE_Q32 = round(ANGLE_ONE / (1000.0 * TURN_RAD) * 2**32)

#: The mode's part of the firmware state record (``firmware.core.FIRMWARE_STATE_FIELDS``).
ADAPT_STATE_FIELDS: tuple[Field, ...] = (
    ("adapt_on", np.int64, ()),  # 1 while the adaptive mode runs
    ("adapt_armed", np.int64, ()),  # 1: enabled in STAND, the mode starts with RUN
    ("adapt_bin", np.int64, ()),  # the table row the mode steers to (-1 before its first)
    ("adapt_cycle", np.int64, ()),  # the clock's cycle count at the mode's last decision
    ("adapt_changes", np.int64, ()),  # gait changes the mode made since boot
    ("adapt_box_raws", np.int64, (6,)),  # the host's box (FULL_BOX_RAWS's layout)
    ("adapt_step_raws", np.int64, (3,)),  # the host's largest change per cycle
    ("host_raws", np.int64, (4,)),  # GAIT_CMD raws of the host's gait (restored on leaving)
    ("host_gait", np.int64, (N_GAIT_FIELDS,)),  # the host's quantised gait (GAIT_FIELDS order)
    ("gait_gen", np.int64, ()),  # gait changes applied since boot (host or mode): GAIT_STATUS
    ("adapt_work", np.int64, (N_LEGS,)),  # scratch of the median (no allocation in the tick)
)
#: initial values of the mode's state (firmware.core.new_firmware_state)
ADAPT_INITIAL = {
    "adapt_bin": -1,  # no row chosen yet
    "adapt_box_raws": np.array(FULL_BOX_RAWS),
    "adapt_step_raws": np.array(DEFAULT_STEP_RAWS),
}

#: The mode's part of the constants record (``firmware.core.FIRMWARE_CONSTS_FIELDS``).
ADAPT_CONSTS_FIELDS: tuple[Field, ...] = (
    ("adapt_n", np.int64, ()),  # table rows in use
    ("adapt_k_lo", np.int64, (ADAPT_TABLE_MAX,)),  # [N/m Q16] each row's lower edge
    ("adapt_gaits", np.int64, (ADAPT_TABLE_MAX, 3)),  # each row's gait, GAIT_CMD units
    ("adapt_hyst", np.int64, ()),  # [Q16] hysteresis fraction
    ("adapt_q_up", np.int64, ()),  # [1/QUANTILE_ONE] quantile of the legs' k to move up by
    ("adapt_q_down", np.int64, ()),  # [1/QUANTILE_ONE] quantile to move down by
)

#: The mode's commands parked for the next tick (``firmware.staging.STAGED_FIELDS``).
ADAPT_STAGED_FIELDS: tuple[Field, ...] = (
    ("adapt_box", np.bool_, ()),  # a new box is parked in adapt_box_raws
    ("adapt_box_raws", np.int64, (6,)),
    ("adapt_req", np.int64, ()),  # 0 none, ADAPT_ENABLE or ADAPT_DISABLE
    ("adapt_step_raws", np.int64, (3,)),  # the enable's largest change per cycle
)
ADAPT_ENABLE, ADAPT_DISABLE = 1, 2


@inlined
def _angle_q24(half_mrad: int) -> int:
    """An angle in half-mrad as ANGLE Q24, rounded half up."""
    return (half_mrad * MRAD_TO_ANGLE_Q32 + (1 << 32)) >> 33


@inlined
def _quantize_raws(ts: int, t0: int, dc: int) -> tuple[int, int, int]:
    """(a0, s, pd) of a gait in GAIT_CMD units (theta_s, theta_0 [mrad], d_c [1/1000]) as
    ANGLE Q24 and PHASE Q32, integers only: the quantities ``firmware.clock.quantize_gait``
    computes from floats, within one LSB of its rounding."""
    return _angle_q24(2 * t0 - ts), _angle_q24(2 * ts), (dc * PHASE_ONE + 500) // 1000


@inlined
def adapt_arm(f: Records, s: Records, r: int) -> None:
    """An accepted enable: take its steps; the mode starts now (RUN) or with RUN (STAND)."""
    for j in range(3):
        f.adapt_step_raws[r, j] = s.adapt_step_raws[r, j]
    f.adapt_armed[r] = 1


@inlined
def adapt_enter(f: Records, c: Records, r: int) -> None:
    """Start the mode (the host's gait is the clock's now): keep the host's gait to return
    to; the first decision comes once a leg has measured the ground."""
    clock_save_gait(c, r, f.host_gait[r])
    for j in range(4):
        f.host_raws[r, j] = f.gait_raws[r, j]
    f.adapt_armed[r] = 0
    f.adapt_on[r] = 1
    f.adapt_bin[r] = -1
    f.adapt_cycle[r] = c.cycle_count[r]


@inlined
def adapt_leave(f: Records, c: Records, r: int) -> None:
    """End the mode and switch back to the host's quantised gait with the commanded angles
    unchanged (the host's own quantisation: its gait may lie off the GAIT_CMD grid the mode
    steps on, so equal raws are not enough)."""
    f.adapt_on[r] = 0
    for j in range(4):
        f.gait_raws[r, j] = f.host_raws[r, j]
    if clock_restore_gait(c, r, f.host_gait[r]):
        f.gait_gen[r] += 1


@inlined
def _sorted_k(f: Records, r: int) -> int:
    """Sort the legs' last measured resistances into ``adapt_work`` (ascending, integers
    only; legs without one are left out); return how many there are."""
    vals = f.adapt_work[r]
    n = 0
    for leg in range(N_LEGS):
        v = f.leg_k_q16[r, leg]
        if v > 0:
            j = n
            while j > 0 and vals[j - 1] > v:  # insertion sort
                vals[j] = vals[j - 1]
                j -= 1
            vals[j] = v
            n += 1
    return n


@inlined
def _quantile_k(f: Records, r: int, n: int, q: int) -> int:
    """The ``q`` / QUANTILE_ONE quantile of the ``n`` sorted resistances (linear between the
    two nearest, rounded down)."""
    vals = f.adapt_work[r]
    pos = q * (n - 1)  # in 1/QUANTILE_ONE of a rank
    lo = pos // QUANTILE_ONE
    frac = pos - lo * QUANTILE_ONE
    if frac == 0:
        return vals[lo]
    return vals[lo] + ((vals[lo + 1] - vals[lo]) * frac) // QUANTILE_ONE


@inlined
def _row_of(k: Records, r: int, kq: int) -> int:
    """The last table row whose edge ``kq`` [N/m Q16] has reached."""
    row = 0
    for i in range(1, k.adapt_n[r]):
        if kq >= k.adapt_k_lo[r, i]:
            row = i
    return row


@inlined
def _next_row(k: Records, r: int, k_up: int, k_down: int, current: int) -> int:
    """The row to steer to from ``current``: up past every further row whose edge the
    ``k_up`` statistic has passed by the hysteresis; else down past every row whose edge
    ``k_down`` is below by it (the first decision takes the row of ``k_up`` as it is)."""
    if current < 0:
        return _row_of(k, r, k_up)
    h = k.adapt_hyst[r]
    row = current
    while row + 1 < k.adapt_n[r] and k_up * 65536 >= k.adapt_k_lo[r, row + 1] * (65536 + h):
        row += 1
    if row != current:
        return row
    while row > 0 and k_down * 65536 < k.adapt_k_lo[r, row] * (65536 - h):
        row -= 1
    return row


@called
def step_adapt(f: Records, k: Records, c: Records, r: int, run: bool, stand: bool) -> None:
    """Tick step 2d (after the stroke classifier, before the clock): an armed mode starts
    in RUN (and is dropped outside STAND and RUN); the mode's decision at each cycle wrap in
    RUN; outside RUN the mode ends (see the module doc)."""
    if f.adapt_armed[r]:
        if run:
            adapt_enter(f, c, r)
        elif not stand:
            f.adapt_armed[r] = 0
    if not f.adapt_on[r]:
        return
    if not run:
        adapt_leave(f, c, r)
        return
    first = f.adapt_bin[r] < 0  # no decision yet: as soon as a leg has measured the ground
    if c.cycle_count[r] == f.adapt_cycle[r] and not first:
        return
    n = _sorted_k(f, r)
    if n == 0:
        return
    f.adapt_cycle[r] = c.cycle_count[r]
    k_up = _quantile_k(f, r, n, k.adapt_q_up[r])
    k_down = _quantile_k(f, r, n, k.adapt_q_down[r])
    row = _next_row(k, r, k_up, k_down, f.adapt_bin[r])
    f.adapt_bin[r] = row
    box = f.adapt_box_raws[r]
    t_s = max(box[0], min(box[1], k.adapt_gaits[r, row, 0]))
    t_0 = max(box[2], min(box[3], k.adapt_gaits[r, row, 1]))
    t_d = max(box[4], min(box[5], k.adapt_gaits[r, row, 2]))
    c_s, c_0, c_d = f.gait_raws[r, 0], f.gait_raws[r, 1], f.gait_raws[r, 2]
    step = f.adapt_step_raws[r]
    for h in range(MAX_HALVINGS + 1):
        n_s = c_s + max(-(step[0] >> h), min(step[0] >> h, t_s - c_s))
        n_0 = c_0 + max(-(step[1] >> h), min(step[1] >> h, t_0 - c_0))
        n_d = c_d + max(-(step[2] >> h), min(step[2] >> h, t_d - c_d))
        if n_s == c_s and n_0 == c_0 and n_d == c_d:
            return
        a0, s_q24, pd = _quantize_raws(n_s, n_0, n_d)
        if leg_speed_ok(s_q24, pd, c.inc_q32[r], c.inc_ext[r], k.max_step[r]):
            c.a0_q24[r], c.s_q24[r], c.pd_q32[r] = a0, s_q24, pd
            c.k_slow[r], c.k_fast[r] = ff_scales(s_q24, pd, k.tick_hz[r])
            clock_switch(c, r, c, r)
            f.gait_raws[r, 0], f.gait_raws[r, 1], f.gait_raws[r, 2] = n_s, n_0, n_d
            f.gait_gen[r] += 1
            f.adapt_changes[r] += 1
            return
