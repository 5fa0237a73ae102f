"""The adaptive gait mode: the firmware moves its gait cycle by cycle toward the gait of the
ground it measures.

Policy (a table learnt offline, ``FirmwareConfig.adapt_table``): each row is a gait and the
lowest ground resistance k [N/m] it is for. Once per clock cycle (at the master phase's wrap)
in RUN, the mode

1. takes the median of the six legs' last measured resistances (``firmware.ground``:
   ``leg_k_q16``; legs without one are left out, and with none the mode waits);
2. picks the row whose edge the median has passed; it changes rows only when the median is
   past the edge by ``adapt_hysteresis`` (a fraction), so a stroke at the edge does not toggle
   it;
3. clips the row's gait to the host's box and moves the running gait toward it by at most the
   host's step per cycle in each of theta_s, theta_0 and d_c (GAIT_CMD units);
4. quantises the result with integer arithmetic only and applies it through the clock's
   continuity switch (``clock_switch``: the commanded angles do not move) if both phases pass
   the leg-speed limit; otherwise it halves the step (at most four times) and else stays.

omega is always the host's. The mode only chooses gaits: the watchdog, e-stop, stall, encoder
jump and every state transition run as without it. It lives in RUN: leaving RUN (a stop, a
fault), an ADAPT disable or a new host gait ends it; all but the last switch back to the
host's gait through the same continuity switch.
"""

from __future__ import annotations

import numpy as np

from firmware.clock import N_LEGS, clock_switch, leg_speed_ok
from firmware.config import (
    ADAPT_TABLE_MAX,
    D_C_MILLI_RANGE,
    THETA_0_MRAD_RANGE,
    THETA_S_MRAD_RANGE,
)
from firmware.fixedpoint import ANGLE_ONE, PHASE_ONE, TURN_RAD
from firmware.jit import inlined
from firmware.memory import Field, Records

#: the host's box of gaits, GAIT_CMD units: theta_s lo, hi [mrad], theta_0 lo, hi [mrad],
#: d_c lo, hi [1/1000]; the default box is every gait the firmware accepts
FULL_BOX_RAWS = (*THETA_S_MRAD_RANGE, *THETA_0_MRAD_RANGE, *D_C_MILLI_RANGE)
#: largest change per cycle (theta_s [mrad], theta_0 [mrad], d_c [1/1000]) by default
DEFAULT_STEP_RAWS = (200, 200, 50)
#: the number of GAIT fields a stored gait keeps (firmware.clock.GAIT_FIELDS)
N_GAIT_FIELDS = 7
#: halvings of a step that fails the leg-speed limit before the mode stays where it is
MAX_HALVINGS = 4
#: [ANGLE Q24 per mrad, Q32] theta in mrad -> ANGLE: 2**24 / (2000 pi), in Q32
MRAD_TO_ANGLE_Q32 = round(ANGLE_ONE / (1000.0 * TURN_RAD) * 2**32)

#: The mode's part of the firmware state record (``firmware.core.FIRMWARE_STATE_FIELDS``).
ADAPT_STATE_FIELDS: tuple[Field, ...] = (
    ("adapt_on", np.int64, ()),  # 1 while the adaptive mode runs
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
    "adapt_box_raws": np.array(FULL_BOX_RAWS),
    "adapt_step_raws": np.array(DEFAULT_STEP_RAWS),
}

#: The mode's part of the constants record (``firmware.core.FIRMWARE_CONSTS_FIELDS``).
ADAPT_CONSTS_FIELDS: tuple[Field, ...] = (
    ("adapt_n", np.int64, ()),  # table rows in use
    ("adapt_k_lo", np.int64, (ADAPT_TABLE_MAX,)),  # [N/m Q16] each row's lower edge
    ("adapt_gaits", np.int64, (ADAPT_TABLE_MAX, 3)),  # each row's gait, GAIT_CMD units
    ("adapt_hyst", np.int64, ()),  # [Q16] hysteresis fraction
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
def _load_raws(c: Records, r: int, ts: int, t0: int, dc: int, hz: int) -> None:
    """Write the gait (theta_s, theta_0 [mrad], d_c [1/1000]) into robot ``r``'s clock
    fields, integers only; the advance per tick (omega) is kept. The same quantities as
    ``firmware.clock.quantize_gait`` (within one LSB of its float rounding)."""
    s = _angle_q24(2 * ts)
    pd = (dc * PHASE_ONE + 500) // 1000
    c.s_q24[r] = s
    c.a0_q24[r] = _angle_q24(2 * t0 - ts)
    c.pd_q32[r] = pd
    c.k_slow[r] = (2 * s * hz * ANGLE_ONE + pd) // (2 * pd)
    c.k_fast[r] = (2 * (ANGLE_ONE - s) * hz * ANGLE_ONE + (PHASE_ONE - pd)) // (
        2 * (PHASE_ONE - pd)
    )


@inlined
def _save_gait(f: Records, c: Records, r: int) -> None:
    f.host_gait[r, 0] = c.a0_q24[r]
    f.host_gait[r, 1] = c.s_q24[r]
    f.host_gait[r, 2] = c.pd_q32[r]
    f.host_gait[r, 3] = c.inc_q32[r]
    f.host_gait[r, 4] = c.inc_ext[r]
    f.host_gait[r, 5] = c.k_slow[r]
    f.host_gait[r, 6] = c.k_fast[r]


@inlined
def adapt_enter(f: Records, s: Records, c: Records, r: int) -> None:
    """Start the mode (the host's gait is the clock's now): keep the host's gait to return
    to; the first decision comes at the next cycle wrap."""
    _save_gait(f, c, r)
    for j in range(4):
        f.host_raws[r, j] = f.gait_raws[r, j]
    for j in range(3):
        f.adapt_step_raws[r, j] = s.adapt_step_raws[r, j]
    f.adapt_on[r] = 1
    f.adapt_bin[r] = -1
    f.adapt_cycle[r] = c.cycle_count[r]


@inlined
def adapt_leave(f: Records, c: Records, r: int) -> None:
    """End the mode and switch back to the host's gait with the commanded angles unchanged."""
    f.adapt_on[r] = 0
    same = True
    for j in range(4):
        if f.gait_raws[r, j] != f.host_raws[r, j]:
            same = False
        f.gait_raws[r, j] = f.host_raws[r, j]
    if same:
        return
    c.a0_q24[r] = f.host_gait[r, 0]
    c.s_q24[r] = f.host_gait[r, 1]
    c.pd_q32[r] = f.host_gait[r, 2]
    c.inc_q32[r] = f.host_gait[r, 3]
    c.inc_ext[r] = f.host_gait[r, 4]
    c.k_slow[r] = f.host_gait[r, 5]
    c.k_fast[r] = f.host_gait[r, 6]
    clock_switch(c, r, c, r)
    f.gait_gen[r] += 1


@inlined
def _median_k(f: Records, r: int) -> int:
    """Median of the legs' last measured resistances (0 if none), integers only."""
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
    if n == 0:
        return 0
    return (vals[(n - 1) // 2] + vals[n // 2]) // 2


@inlined
def _row_for(k: Records, r: int, kq: int, current: int) -> int:
    """The table row for resistance ``kq`` [N/m Q16], with hysteresis around ``current``."""
    row = 0
    for i in range(1, k.adapt_n[r]):
        if kq >= k.adapt_k_lo[r, i]:
            row = i
    if current < 0 or row == current:
        return row
    h = k.adapt_hyst[r]
    if row > current:  # up: past the new row's edge by the hysteresis
        if kq * 65536 >= k.adapt_k_lo[r, row] * (65536 + h):
            return row
        return current
    # down: below the current row's edge by the hysteresis
    if kq * 65536 < k.adapt_k_lo[r, current] * (65536 - h):
        return row
    return current


@inlined
def step_adapt(f: Records, k: Records, c: Records, r: int, run: bool) -> None:
    """Tick step 2d (after the stroke classifier, before the clock): the mode's decision at
    each cycle wrap in RUN; outside RUN the mode ends (see the module doc)."""
    if not f.adapt_on[r]:
        return
    if not run:
        adapt_leave(f, c, r)
        return
    if c.cycle_count[r] == f.adapt_cycle[r]:
        return
    f.adapt_cycle[r] = c.cycle_count[r]
    kq = _median_k(f, r)
    if kq == 0:
        return
    row = _row_for(k, r, kq, f.adapt_bin[r])
    f.adapt_bin[r] = row
    box = f.adapt_box_raws[r]
    t_s = max(box[0], min(box[1], k.adapt_gaits[r, row, 0]))
    t_0 = max(box[2], min(box[3], k.adapt_gaits[r, row, 1]))
    t_d = max(box[4], min(box[5], k.adapt_gaits[r, row, 2]))
    c_s, c_0, c_d = f.gait_raws[r, 0], f.gait_raws[r, 1], f.gait_raws[r, 2]
    step = f.adapt_step_raws[r]
    hz = k.tick_hz[r]
    for h in range(MAX_HALVINGS + 1):
        n_s = c_s + max(-(step[0] >> h), min(step[0] >> h, t_s - c_s))
        n_0 = c_0 + max(-(step[1] >> h), min(step[1] >> h, t_0 - c_0))
        n_d = c_d + max(-(step[2] >> h), min(step[2] >> h, t_d - c_d))
        if n_s == c_s and n_0 == c_0 and n_d == c_d:
            return
        s_q24 = _angle_q24(2 * n_s)
        pd = (n_d * PHASE_ONE + 500) // 1000
        if leg_speed_ok(s_q24, pd, c.inc_q32[r], c.inc_ext[r], k.max_step[r]):
            _load_raws(c, r, n_s, n_0, n_d, hz)
            clock_switch(c, r, c, r)
            f.gait_raws[r, 0], f.gait_raws[r, 1], f.gait_raws[r, 2] = n_s, n_0, n_d
            f.gait_gen[r] += 1
            f.adapt_changes[r] += 1
            return
