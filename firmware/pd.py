"""Encoder extension, velocity estimate, PD law and stall check: one motor per element.

Each function is a compiled kernel on one motor's integers (the firmware's tick calls them in
its loop over robots and legs). Integer only; every wrap, shift and rounding is a
``firmware.fixedpoint`` operation (the ones its tests check) with widths taken from the
format definitions there.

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

from firmware.fixedpoint import (
    ANGLE,
    GAIN_KD,
    GAIN_KP,
    VEL_SCALE,
    mul_shift_round,
    sat_i32,
    saturate,
    shift_round,
    wrap_i16,
)
from firmware.jit import kernel

VEL_SCALE_BITS = VEL_SCALE.frac_bits  # fractional bits of vel_scale (VEL_SCALE_Q16)
_ANGLE_BITS = ANGLE.frac_bits  # ANGLE LSBs per turn = 2**_ANGLE_BITS
_KP_BITS = GAIN_KP.frac_bits
_KD_BITS = GAIN_KD.frac_bits


@kernel
def count_delta(counts_u16: int, last_u16: int) -> int:
    """Signed change between 16-bit readings, ``wrap_i16(counts - last)``."""
    return wrap_i16(counts_u16 - last_u16)


@kernel
def counts_to_angle_q24(
    multi_counts: int, counts_per_leg_turn: int, sign: int, offset_q24: int
) -> int:
    """Leg angle [ANGLE_Q24] of multi-turn motor counts: ``sign * motor + offset``.

    Whole turns are carried exactly; the remainder is converted rounding half up.
    """
    cpl = counts_per_leg_turn
    turns = multi_counts // cpl  # whole leg turns (floor)
    rem = multi_counts - turns * cpl  # in [0, cpl)
    # rem << 24 < 2**24 * 2**24: no overflow
    frac = ((rem << _ANGLE_BITS) + (cpl >> 1)) // cpl
    return ((turns << _ANGLE_BITS) + frac) * sign + offset_q24


@kernel
def velocity_update(
    omega_est_q16: int, delta_counts: int, sign: int, vel_scale: int, shift: int
) -> int:
    """The new leg-speed estimate [SPEED_Q16] from the per-tick count change.

    v_count = shift_round(sign * delta * vel_scale, 16); v += shift_round(v_count - v, k)
    with k = ``shift``. |delta| < 2**15 and vel_scale < 2**40 keep the product below 2**55.
    """
    v_count = mul_shift_round(delta_counts * sign, vel_scale, VEL_SCALE_BITS)
    return omega_est_q16 + shift_round(v_count - omega_est_q16, shift)


@kernel
def tracking_error(theta_ref_q24: int, theta_q24: int) -> int:
    """e = theta_ref - theta [ANGLE_Q24], saturated to int32."""
    return sat_i32(theta_ref_q24 - theta_q24)


@kernel
def pd_law(
    error_q24: int,
    omega_ref_q16: int,
    omega_est_q16: int,
    kp_q24: int,
    kd_q16: int,
    max_duty_q15: int,
) -> int:
    """u = Kp e + Kd (omega_ref - omega_est) [DUTY_Q15], saturated to +-max_duty.

    ``error_q24`` is :func:`tracking_error`'s (int32). Rounding: each term half up
    (add-then-shift); saturation: int32 on the speed error, then +-max_duty on the sum.
    """
    u = mul_shift_round(error_q24, kp_q24, _KP_BITS)
    u += mul_shift_round(sat_i32(omega_ref_q16 - omega_est_q16), kd_q16, _KD_BITS)
    return saturate(u, -max_duty_q15, max_duty_q15)


@kernel
def stall_update(stall_ticks: int, error_q24: int, limit_q24: int, active: bool) -> int:
    """Consecutive ticks with |error| > limit on a driven motor; 0 otherwise."""
    if active and abs(error_q24) > limit_q24:
        return stall_ticks + 1
    return 0
