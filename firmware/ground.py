"""Ground state from the load: per leg, per stroke, what the leg met and how hard it pushed.

A *stroke* is one pass of a leg through the ground arc |theta| < ``ground_contact_rad``
(measured angle, wrapped to one turn) while the clock runs (RUN, STOPPING), from outside the
arc (a leg already in the ground when RUN began has no whole stroke yet). Over it the
firmware sums its own load estimate (``firmware.load_estimator``), all in integers (TORQUE_Q24
loads, m^2 Q24 shapes), and compares it with the fluidised ground's load per unit
resistance, ``G(theta) = 2 R^2 (cos(b (theta - beta_0)) + 1)`` (``ground_g_q24``: a table over
the arc from the configuration's leg radius and force-law shape):

* every sample: the count and the sum of |load| (contact), and in the slow phase (the clock's
  commanded segment) the sum of the load (the solid score);
* a *settled* sample (2 x 2**shift ticks after the stroke began or the clock changed segment,
  so the estimate's filter has caught up) is compared with G at the angle the leg had one
  filter delay (2**shift - 1/2 ticks) earlier. It *looks solid* if the ground takes less than
  3/4 of ``k_ref G`` (fluid ground takes ``k G``; solid ground at most ``W R |sin theta|``, and
  gives it back while the body is lowered), with ``k_ref`` the lower of the leg's last
  measured resistance and ``resistance_default_n_m`` (never a firmer ground's: a leg that
  walked on packed grains and now swims in loose ones must not look solid);
* the *fluid window*: settled samples whose commanded speed is at least ``fluid_speed_rad_s``,
  where no sand holds a leg: sums of the load and of G.

At the stroke's end (the leg leaves the arc) it decides, once:

* NO_CONTACT if the mean |load| is below ``contact_threshold_nm``;
* SOLID if at least ``solid_share`` of the settled samples looked solid, else FLUID (UNKNOWN
  if too few samples settled);
* the resistance k [N/m] = -sum(load) / sum(G) over the fluid window, or, for a FLUID stroke
  without one, over its samples that did not look solid; 0 (none) otherwise.

It publishes the class, the resistance, the solid score (the slow phase's mean load) and a
stroke counter per leg (LOAD_TELEM); ``leg_k_q16`` keeps each leg's last measured resistance
for the adaptive mode (``firmware.adapt``). Nothing here reads the plant.
"""

from __future__ import annotations

import numpy as np

from firmware.clock import N_LEGS
from firmware.config import GROUND_TABLE_SIZE
from firmware.fixedpoint import ANGLE_ONE
from firmware.jit import called, inlined
from firmware.memory import Field, Records

#: ground classes of a stroke (LOAD_TELEM GroundClass)
NO_CONTACT, SOLID, FLUID, UNKNOWN = 0, 1, 2, 3
#: the phase a leg's load belongs to (LOAD_TELEM LoadPhase)
PHASE_AIR, PHASE_SLOW, PHASE_FAST = 0, 1, 2
#: fewest samples of a stroke that is classified (shorter passes are dropped)
MIN_STROKE_TICKS = 8
#: fewest samples of a window that is used
MIN_WINDOW_TICKS = 4

_HALF_TURN = ANGLE_ONE >> 1
_TURN_MASK = ANGLE_ONE - 1

#: The classifier's part of the firmware state record (``firmware.core.FIRMWARE_STATE_FIELDS``).
GROUND_STATE_FIELDS: tuple[Field, ...] = (
    ("load_phase", np.int64, (N_LEGS,)),  # PHASE_AIR / PHASE_SLOW / PHASE_FAST this tick
    ("stroke_class", np.int64, (N_LEGS,)),  # class of the last finished stroke (UNKNOWN: none)
    ("stroke_k_q16", np.int64, (N_LEGS,)),  # [N/m Q16] resistance of the last stroke (0: none)
    ("stroke_score_q24", np.int64, (N_LEGS,)),  # [TORQUE Q24] the last stroke's solid score
    ("stroke_count", np.int64, (N_LEGS,)),  # strokes finished since boot
    ("stroke_tick", np.int64, (N_LEGS,)),  # tick count at the last stroke's end
    ("leg_k_q16", np.int64, (N_LEGS,)),  # [N/m Q16] the leg's last measured resistance
    # the stroke in progress (sums over its samples, reset when it starts)
    ("st_on", np.int64, (N_LEGS,)),  # 1 while the leg is in a stroke
    ("st_armed", np.int64, (N_LEGS,)),  # 1 once the running leg was out of the ground
    ("st_seg", np.int64, (N_LEGS,)),  # 1 slow, 0 fast: the clock segment of the last tick
    ("st_guard", np.int64, (N_LEGS,)),  # [ticks] left before samples count in the windows
    ("st_n", np.int64, (N_LEGS,)),  # samples
    ("st_abs", np.int64, (N_LEGS,)),  # [TORQUE Q24] sum |load|
    ("st_slow_n", np.int64, (N_LEGS,)),  # slow-phase samples
    ("st_slow_t", np.int64, (N_LEGS,)),  # [TORQUE Q24] slow phase: sum load
    ("st_set_n", np.int64, (N_LEGS,)),  # settled samples (after the guard)
    ("st_sol_n", np.int64, (N_LEGS,)),  # settled samples that look solid
    ("st_liq_t", np.int64, (N_LEGS,)),  # [TORQUE Q24] settled samples that do not: sum load
    ("st_liq_g", np.int64, (N_LEGS,)),  # [m^2 Q24] ... and sum G
    ("st_fl_n", np.int64, (N_LEGS,)),  # fluid window: samples
    ("st_fl_t", np.int64, (N_LEGS,)),  # [TORQUE Q24] fluid window: sum load
    ("st_fl_g", np.int64, (N_LEGS,)),  # [m^2 Q24] fluid window: sum G
)

#: The classifier's part of the constants record (``firmware.core.FIRMWARE_CONSTS_FIELDS``).
GROUND_CONSTS_FIELDS: tuple[Field, ...] = (
    ("ground_g", np.int64, (GROUND_TABLE_SIZE,)),  # [m^2 Q24] G at each angle bin's centre
    ("ground_contact", np.int64, ()),  # [ANGLE Q24] the ground arc's half width
    ("contact_thr", np.int64, ()),  # [TORQUE Q24]
    ("solid_thr", np.int64, ()),  # [Q16] share of settled samples that makes a stroke solid
    ("k_default", np.int64, ()),  # [N/m Q16] resistance assumed before a leg measured one
    ("fluid_speed", np.int64, ()),  # [SPEED Q16]
)


@inlined
def _resistance_q16(sum_t: int, sum_g: int) -> int:
    """k [N/m Q16] = -sum_t / sum_g (loads and shapes both Q24), 0 if not positive."""
    if sum_g <= 0 or sum_t >= 0:
        return 0
    return ((-sum_t) << 16) // sum_g


@inlined
def _finish_stroke(f: Records, k: Records, r: int, leg: int) -> None:
    """Classify the stroke just ended and publish it (see the module doc)."""
    n = f.st_n[r, leg]
    if n < MIN_STROKE_TICKS:
        return
    settled = f.st_set_n[r, leg]
    if f.st_abs[r, leg] < k.contact_thr[r] * n:
        cls = NO_CONTACT
    elif settled < MIN_WINDOW_TICKS:
        cls = UNKNOWN
    elif (f.st_sol_n[r, leg] << 16) >= k.solid_thr[r] * settled:
        cls = SOLID
    else:
        cls = FLUID
    k_hat = 0
    if f.st_fl_n[r, leg] >= MIN_WINDOW_TICKS:
        k_hat = _resistance_q16(f.st_fl_t[r, leg], f.st_fl_g[r, leg])
    if k_hat == 0 and cls == FLUID and settled - f.st_sol_n[r, leg] >= MIN_WINDOW_TICKS:
        k_hat = _resistance_q16(f.st_liq_t[r, leg], f.st_liq_g[r, leg])
    if cls == NO_CONTACT:
        k_hat = 0
    slow_n = f.st_slow_n[r, leg]
    f.stroke_class[r, leg] = cls
    f.stroke_k_q16[r, leg] = k_hat
    f.stroke_score_q24[r, leg] = f.st_slow_t[r, leg] // slow_n if slow_n > 0 else 0
    f.stroke_count[r, leg] += 1
    f.stroke_tick[r, leg] = f.tick_count[r]
    if k_hat > 0:
        f.leg_k_q16[r, leg] = k_hat


@called
def step_ground(f: Records, k: Records, c: Records, r: int, running: bool) -> None:
    """Tick step 2c (after the load estimate): each leg's load phase, and its stroke's sums;
    a stroke that ends is classified. ``c``: the clock's state (its commanded segment)."""
    contact = k.ground_contact[r]
    # the load filter's delay, 2**shift - 1/2 ticks, as ANGLE per SPEED (Q8): a speed of
    # w [SPEED Q16] moves the leg w * 2**8 * delay / tick_hz [ANGLE Q24] in that time
    guard = 2 << k.load_shift[r]
    delay_q8 = (((2 << k.load_shift[r]) - 1) << 15) // k.tick_hz[r]
    for leg in range(N_LEGS):
        th = ((f.theta_q24[r, leg] + _HALF_TURN) & _TURN_MASK) - _HALF_TURN
        inside = -contact < th < contact
        slow = c.leg_phase_q32[r, leg] < c.pd_q32[r]
        f.load_phase[r, leg] = (PHASE_SLOW if slow else PHASE_FAST) if inside else PHASE_AIR
        if not running:
            f.st_on[r, leg] = 0
            f.st_armed[r, leg] = 0
            continue
        if not inside:
            if f.st_on[r, leg]:
                _finish_stroke(f, k, r, leg)
                f.st_on[r, leg] = 0
            f.st_armed[r, leg] = 1
            continue
        if not f.st_armed[r, leg]:  # in the ground since before RUN: not a whole stroke
            continue
        if not f.st_on[r, leg]:
            f.st_on[r, leg] = 1
            f.st_n[r, leg] = 0
            f.st_abs[r, leg] = 0
            f.st_slow_n[r, leg] = 0
            f.st_slow_t[r, leg] = 0
            f.st_set_n[r, leg] = 0
            f.st_sol_n[r, leg] = 0
            f.st_liq_t[r, leg] = 0
            f.st_liq_g[r, leg] = 0
            f.st_fl_n[r, leg] = 0
            f.st_fl_t[r, leg] = 0
            f.st_fl_g[r, leg] = 0
            f.st_guard[r, leg] = guard
        seg = 1 if slow else 0
        if seg != f.st_seg[r, leg]:  # a new segment: the estimate settles again
            f.st_seg[r, leg] = seg
            f.st_guard[r, leg] = guard
        tau = f.load_q24[r, leg]
        f.st_n[r, leg] += 1
        f.st_abs[r, leg] += abs(tau)
        if f.st_guard[r, leg] > 0:
            f.st_guard[r, leg] -= 1
            continue
        # the estimate lags the load by the filter's delay: compare it with the shape at the
        # angle the leg had then
        lag = (f.omega_ref_q16[r, leg] * delay_q8) >> 8
        th_lag = max(-contact, min(contact - 1, th - lag))
        g = k.ground_g[r, ((th_lag + contact) * GROUND_TABLE_SIZE) // (2 * contact)]
        if slow:
            f.st_slow_n[r, leg] += 1
            f.st_slow_t[r, leg] += tau
        # solid-looking: the ground takes less than 3/4 of what fluid ground of the leg's
        # resistance would (fluid takes k G; solid takes at most W R |sin theta|, and gives
        # back while the body is lowered)
        f.st_set_n[r, leg] += 1
        k_ref = k.k_default[r]  # the loosest of the default and the leg's last reading
        if 0 < f.leg_k_q16[r, leg] < k_ref:
            k_ref = f.leg_k_q16[r, leg]
        if 4 * tau > -3 * ((k_ref * g) >> 16):
            f.st_sol_n[r, leg] += 1
        else:
            f.st_liq_t[r, leg] += tau
            f.st_liq_g[r, leg] += g
        if abs(f.omega_ref_q16[r, leg]) >= k.fluid_speed[r]:
            f.st_fl_n[r, leg] += 1
            f.st_fl_t[r, leg] += tau
            f.st_fl_g[r, leg] += g
