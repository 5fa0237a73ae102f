"""Encoder extension, velocity estimate, PD law and stall check: one motor per element.

All functions work in place on int64 arrays of shape (N, 6) with per-robot constants of
shape (N, 1) (or (N, 6)), so one call serves one robot or thousands. Integer only; every
wrap, shift and rounding is a ``firmware.fixedpoint`` operation (the ones its tests check)
with widths taken from the format definitions there.

- Encoder: the 16-bit hardware counter (motor coordinates) is extended to a multi-turn
  count by adding the wrap-safe difference ``wrap_i16(new - old)`` each tick (correct while
  |change| < 32768 counts per tick; larger changes are flagged as encoder jumps first).
- Angle: leg = sign * motor + offset, with motor [ANGLE] = whole leg turns * 2**24 +
  round(remainder * 2**24 / counts_per_leg_turn): exact over any number of turns.
- Velocity: per-tick count change times VEL_SCALE, in leg coordinates, through a first-order
  integer IIR ``v += shift_round(v_count - v, k)`` (k = ``velocity_filter_shift``; time
  constant ~2**k ticks; k = 0 is the raw one-tick difference).
- PD: u = shift_round(Kp * e, 24) + shift_round(Kd * (omega_ref - omega_est), 16) in
  DUTY_Q15 (the shifts are GAIN_KP's and GAIN_KD's fractional bits), with e and the speed error saturated to int32 first (so each 64-bit product
  stays below 2**62), the sum saturated to +-max_duty.
"""

from __future__ import annotations

import numpy as np

from firmware.fixedpoint import (
    ANGLE,
    GAIN_KD,
    GAIN_KP,
    VEL_SCALE,
    mul_shift_round,
    sat_i32,
    saturate,
    shift_round_var,
    wrap_i16,
)

VEL_SCALE_BITS = VEL_SCALE.frac_bits  # fractional bits of vel_scale (VEL_SCALE_Q16)
_ANGLE_BITS = ANGLE.frac_bits  # ANGLE LSBs per turn = 2**_ANGLE_BITS


def count_delta(counts_u16: np.ndarray, last_u16: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Signed change between 16-bit readings, ``wrap_i16(counts - last)`` (in ``out``)."""
    np.subtract(counts_u16, last_u16, out=out)
    return wrap_i16(out, out=out)


def counts_to_angle_q24(
    multi_counts: np.ndarray,
    counts_per_leg_turn: np.ndarray,
    sign: np.ndarray,
    offset_q24: np.ndarray,
    out: np.ndarray,
    scratch: np.ndarray,
    half_cpl: np.ndarray | None = None,
) -> np.ndarray:
    """Leg angle [ANGLE_Q24] of multi-turn motor counts: ``sign * motor + offset``.

    Whole turns are carried exactly; the remainder is converted rounding half up.
    ``half_cpl`` = ``counts_per_leg_turn >> 1``, precomputed by the caller (else computed).
    """
    cpl = counts_per_leg_turn
    if half_cpl is None:
        half_cpl = cpl >> 1
    np.floor_divide(multi_counts, cpl, out=out)  # whole leg turns (floor)
    np.multiply(out, cpl, out=scratch)
    np.subtract(multi_counts, scratch, out=scratch)  # remainder in [0, cpl)
    scratch <<= _ANGLE_BITS  # < 2**24 * 2**24: no overflow
    scratch += half_cpl
    np.floor_divide(scratch, cpl, out=scratch)
    out <<= _ANGLE_BITS
    out += scratch
    out *= sign
    out += offset_q24
    return out


def velocity_update(
    omega_est_q16: np.ndarray,
    delta_counts: np.ndarray,
    sign: np.ndarray,
    vel_scale: np.ndarray,
    shift: np.ndarray,
    half: np.ndarray,
    scratch: np.ndarray,
) -> np.ndarray:
    """Update the leg-speed estimate [SPEED_Q16] in place from the per-tick count change.

    v_count = shift_round(sign * delta * vel_scale, 16); v += shift_round(v_count - v, k)
    with a per-robot ``shift`` k and ``half`` = (1 << k) >> 1 (arrays). |delta| < 2**15 and
    vel_scale < 2**40 keep the product below 2**55.
    """
    np.multiply(delta_counts, sign, out=scratch)
    mul_shift_round(scratch, vel_scale, VEL_SCALE_BITS, out=scratch)
    scratch -= omega_est_q16
    shift_round_var(scratch, shift, half, out=scratch)  # per-robot k
    omega_est_q16 += scratch
    return omega_est_q16


def pd_law(
    theta_ref_q24: np.ndarray,
    theta_q24: np.ndarray,
    omega_ref_q16: np.ndarray,
    omega_est_q16: np.ndarray,
    kp_q24: np.ndarray,
    kd_q16: np.ndarray,
    min_duty_q15: np.ndarray,
    max_duty_q15: np.ndarray,
    error_q24: np.ndarray,
    out_q15: np.ndarray,
    scratch: np.ndarray,
) -> np.ndarray:
    """u = Kp e + Kd (omega_ref - omega_est) [DUTY_Q15], saturated to [min_duty, max_duty] (in
    ``out``; the firmware passes -max_duty, max_duty).

    Also stores the saturated int32 tracking error e = theta_ref - theta in ``error_q24``.
    Rounding: each term half up (add-then-shift); saturation: int32 on e and the speed
    error, then +-max_duty on the sum.
    """
    np.subtract(theta_ref_q24, theta_q24, out=error_q24)
    sat_i32(error_q24, out=error_q24)
    mul_shift_round(error_q24, kp_q24, GAIN_KP.frac_bits, out=out_q15)
    np.subtract(omega_ref_q16, omega_est_q16, out=scratch)
    sat_i32(scratch, out=scratch)
    mul_shift_round(scratch, kd_q16, GAIN_KD.frac_bits, out=scratch)
    out_q15 += scratch
    saturate(out_q15, min_duty_q15, max_duty_q15, out=out_q15)
    return out_q15


def stall_update(
    stall_ticks: np.ndarray,
    error_q24: np.ndarray,
    limit_q24: np.ndarray,
    active: np.ndarray,
    scratch: np.ndarray,
    over: np.ndarray,
) -> np.ndarray:
    """Count consecutive ticks with |error| > limit on driven robots; reset otherwise.

    ``stall_ticks`` (N, 6) is updated in place; ``active`` is (N, 1) bool; ``scratch`` and
    ``over`` are (N, 6) int64 and bool work arrays (``over`` ends up holding the ticks that
    were *not* over the limit). Returns ``stall_ticks``.
    """
    np.abs(error_q24, out=scratch)
    np.greater(scratch, limit_q24, out=over)
    over &= active
    stall_ticks += 1
    np.logical_not(over, out=over)
    np.copyto(stall_ticks, 0, where=over)
    return stall_ticks
