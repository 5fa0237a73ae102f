# over ~450 lines: every configuration field with its validation and its integer form
"""Firmware configuration and gaits: validated dataclasses (SI units) and their integer form.

A ``FirmwareConfig`` is validated completely when it is built (``ConfigError`` names the
field and its allowed range; nothing is clamped) and carries its fixed-point constants in
``consts`` (a ``FirmwareConstants``), computed once then. A ``Gait`` is checked against a
config by ``validate_gait`` (a ``ResultCode`` per reason) and quantised by
``check_gait_arrays``; the firmware never sees a float after that.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, TypeGuard

import numpy as np
from numpy.typing import ArrayLike

from firmware.clock import N_LEGS, GaitQ, leg_speed_ok, quantize_gait
from firmware.fixedpoint import (
    ANGLE,
    ANGLE_ONE,
    DUTY_MAX,
    GAIN_KD,
    GAIN_KP,
    SPEED,
    TORQUE,
    TURN_RAD,
)
from firmware.jit import kernel
from firmware.pd import VEL_SCALE_BITS
from firmware.states import ResultCode

TICK_HZ_MIN, TICK_HZ_MAX = 250, 10_000
US_PER_S = 1_000_000
KP_MAX = 10_000.0  # [duty/rad]     (GAIN_KP holds up to ~10430)
KD_MAX = 10_000.0  # [duty/(rad/s)] (GAIN_KD holds up to ~10430)
MAX_LEG_SPEED_MAX = 200.0  # [rad/s]
COUNTS_PER_LEG_TURN_RANGE = (64, 1 << 24)
ENCODER_JUMP_MARGIN = 3  # derived jump limit = 3x the count change per tick at max_leg_speed
ENCODER_JUMP_MIN = 16  # [counts] floor of the derived jump limit

# Gait ranges (SI) and the same ranges in protocol units (integers: no float edge effects)
THETA_S_RANGE = (0.0, 2.0)  # [rad]
THETA_0_RANGE = (-2.0, 2.0)  # [rad]
D_C_RANGE = (0.05, 0.95)  # [-]
OMEGA_MAX = 20.0  # [rad/s], range (0, OMEGA_MAX]
THETA_S_MRAD_RANGE = (0, 2000)
THETA_0_MRAD_RANGE = (-2000, 2000)
D_C_MILLI_RANGE = (50, 950)
OMEGA_CENTI_RANGE = (1, 2000)


#: Default PD gains per tick rate: tick_hz [Hz] -> (kp [duty/rad], kd [duty/(rad/s)]).
#: Tuned on the emulated board's RHex-class proxy motors with no load (HGK, SGK and OPT at
#: omega = 8 rad/s): each entry meets the tracking bound (0.05 rad RMS, 0.15 rad peak) with
#: margin and keeps every leg at or above half its slow-phase speed (no backward motion);
#: figures in docs/firmware.md. A rate between entries uses the entry below it.
DEFAULT_GAINS: dict[int, tuple[float, float]] = {
    250: (3.5, 0.02),
    500: (5.5, 0.03),
    1000: (10.0, 0.06),
    2000: (16.0, 0.09),
    5000: (24.0, 0.18),
    10000: (24.0, 0.18),
}
WATCHDOG_STOP_S_MAX = 60.0  # [s]
LOAD_FILTER_SHIFT_RANGE = (0, 6)  # load estimate's low-pass: 2**shift ticks
#: fraction bits of the Coulomb ramp's count-sum factor (FirmwareConstants.load_kw_q16)
LOAD_KW_BITS = 16
#: entries of the resistance shape table (FirmwareConstants.ground_g_q24) over the ground arc
GROUND_TABLE_SIZE = 256
#: most entries of the adaptive mode's table (FirmwareConfig.adapt_table)
ADAPT_TABLE_MAX = 16
#: The adaptive mode's table: (k_lo [N/m], theta_s [rad], theta_0 [rad], d_c), ascending in
#: k_lo, the first at 0. Learnt offline from the closed-loop sweep at omega 8 rad/s
#: (host_tools.studies.adapt_table.table_at): each row is the fastest gait on uniform ground
#: of phi 0.58, 0.605 and 0.63 (k 55.0, 65.0 and 76.9 N/m), each edge halfway (geometrically)
#: between two rows' grounds; docs/adaptation.md, "The table".
DEFAULT_ADAPT_TABLE: tuple[tuple[float, float, float, float], ...] = (
    (0.0, 1.05, -0.70, 0.725),
    (59.78, 1.80, -0.45, 0.60),
    (70.68, 1.90, -0.25, 0.50),
)


def default_gains(tick_hz: int) -> tuple[float, float]:
    """(kp, kd) defaults for ``tick_hz``: the DEFAULT_GAINS entry at or below that rate."""
    rate = max(r for r in DEFAULT_GAINS if r <= max(tick_hz, min(DEFAULT_GAINS)))
    return DEFAULT_GAINS[rate]


class ConfigError(ValueError):
    """A configuration value outside its allowed range; the message names field and range,
    ``field`` is the FirmwareConfig field's name."""

    def __init__(self, message: str, field: str = "") -> None:
        super().__init__(message)
        self.field = field


def _is_int(v: object) -> TypeGuard[int | np.integer]:
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


def _is_real(v: object) -> TypeGuard[int | float | np.integer | np.floating]:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


@dataclass(frozen=True)
class FirmwareConstants:
    """Integer constants derived from a FirmwareConfig (formats per ``firmware.fixedpoint``)."""

    tick_hz: int  # [Hz]
    tick_us: int  # [us]
    counts_per_leg_turn: int  # encoder counts per leg (output-shaft) turn
    kp_q: int  # GAIN_KP_Q24
    kd_q: int  # GAIN_KD_Q16
    max_duty_q15: int  # DUTY_Q15, 1.0 -> 32767
    max_step_q24: int  # ANGLE LSB per tick at max_leg_speed (floor)
    max_speed_q16: int  # SPEED_Q16 of max_leg_speed (floor)
    stand_step_q24: int  # ANGLE LSB per tick at stand_speed (floor, >= 1)
    stall_error_q24: int  # ANGLE
    stall_ticks: int  # consecutive ticks above stall_error_q24 that raise STALL
    jump_counts: int  # largest |count change| per tick that is not an encoder jump
    watchdog_ticks: int  # 0 = disabled
    watchdog_stop_ticks: int  # longest controlled stop after a watchdog timeout (ceil)
    vel_scale: int  # VEL_SCALE_Q16: SPEED LSB per count per tick
    vel_shift: int  # IIR shift of the velocity estimate
    direction_sign: tuple[int, ...]
    zero_offset_q24: tuple[int, ...]  # ANGLE
    # the load estimator's constants (firmware.load_estimator; design in docs/adaptation.md)
    load_kj_q24: int  # TORQUE per count/tick^2: J q / dt^2
    load_kb_q24: int  # TORQUE per count/tick, times (Dc_n + Dc_n-1): (b / 2) q / dt
    load_kv_q24: int  # TORQUE per DUTY LSB, times (d_n + d_n-1): (K / R) (V_s / 32768) / 2
    load_fc_q24: int  # TORQUE: Coulomb friction
    load_kw_q16: int  # Coulomb ramp per count of (Dc_n + Dc_n-1), Q16: q / (2 dt w_eps)
    load_shift: int  # low-pass shift of the estimate
    # the stroke classifier's (firmware.ground) and the adaptive mode's (firmware.adapt)
    ground_g_q24: tuple[int, ...]  # [m^2 Q24] fluid load per N/m of resistance, by angle
    ground_contact_q24: int  # ANGLE: largest |theta| of a leg in the ground
    contact_threshold_q24: int  # TORQUE: mean |load| under which a stroke had no contact
    solid_share_q16: int  # [Q16] share of a stroke's settled samples held: solid
    resistance_default_q16: int  # [N/m Q16] resistance assumed before a leg measured one
    fluid_speed_q16: int  # SPEED: commanded leg speed from which the grains are fluid
    adapt_n: int  # table rows in use
    adapt_k_lo_q16: tuple[int, ...]  # [N/m Q16] each row's lower resistance edge (8 slots)
    adapt_gait_raws: tuple[int, ...]  # each row's theta_s, theta_0, d_c in GAIT_CMD units (24)
    adapt_hyst_q16: int  # [Q16] hysteresis: fraction past an edge before the bin changes
    adapt_q_up: int  # [1/1000] quantile of the legs' resistances that moves the mode up
    adapt_q_down: int  # [1/1000] quantile that moves it down


@dataclass(frozen=True)
class FirmwareConfig:
    """Motor-controller configuration (SI units unless stated); validated on construction."""

    tick_hz: int = 1000  # [Hz] 250..10000, must divide 1_000_000
    counts_per_motor_rev: int = 2000  # [counts/motor turn] 1..1_000_000
    gear_ratio: float = 33.0625  # [-] motor turns per leg turn; cpr*ratio must be whole
    direction_sign: tuple[int, ...] = (-1, 1, -1, 1, -1, 1)  # leg = sign*motor + offset
    zero_offset_rad: tuple[float, ...] = (0.0,) * 6  # [rad] each in [-pi, pi]
    kp: float | None = None  # [duty/rad] 0..10000; None = DEFAULT_GAINS for tick_hz
    kd: float | None = None  # [duty/(rad/s)] 0..10000; None = DEFAULT_GAINS for tick_hz
    max_duty: float = 1.0  # [fraction] (0, 1]; PWM saturation
    max_leg_speed: float = 30.0  # [rad/s] (0, 200]; gait validation and clock slew limit
    stand_speed: float = 2.0  # [rad/s] (0, max_leg_speed]; speed of the STAND approach
    stall_error_rad: float = 0.5  # [rad] (0, 2 pi]
    stall_time_s: float = 0.5  # [s] [one tick, 60]
    encoder_jump_counts: int | None = None  # [counts/tick] 1..32767; None = derived
    telemetry_hz: int = 100  # [Hz] 1..min(1000, tick_hz); MOTOR_TELEM rate per motor
    watchdog_timeout_ms: int = 250  # [ms] 0..60000; 0 disables the watchdog
    watchdog_stop_s: float = 2.0  # [s] [0, 60]: longest controlled stop after a timeout
    velocity_filter_shift: int = 0  # [-] 0..8: v += (v_count - v) / 2**shift each tick
    # the motor model of the load estimator (firmware.load_estimator), at the leg shaft;
    # defaults are the emulated board's (firmware.board.motor.MotorParams, BoardConfig.supply_v)
    motor_resistance_ohm: float = 1.33  # [ohm] (0, 100]
    torque_constant_nm_per_a: float = 0.0161  # [N m/A] (0, 10], at the motor shaft
    rotor_inertia_kgm2: float = 1.1e-6  # [kg m^2] (0, 0.01], at the motor shaft
    leg_inertia_kgm2: float = 4.5e-5  # [kg m^2] [0, 1], about the leg axle
    viscous_friction_nm_s: float = 1.0e-3  # [N m s/rad] [0, 10], at the leg shaft
    coulomb_friction_nm: float = 0.01  # [N m] [0, 10], at the leg shaft
    coulomb_smoothing_rad_s: float = 0.1  # [rad/s] (0, 100]: Coulomb ramp width
    supply_v: float = 24.0  # [V] (0, 1000]: H-bridge supply (duty 32768 = supply_v)
    load_filter_shift: int = 3  # [-] 0..6: load estimate low-pass over 2**shift ticks
    # the ground model the stroke classifier assumes (firmware.ground): the leg's geometry and
    # the shape of the fluidised ground's penetration force F = 2 R k (cos(b (theta - beta_0)) + 1)
    leg_radius_m: float = 0.0355  # [m] (0, 1]: c-leg radius R
    ground_contact_rad: float = 1.211  # [rad] (0, pi): largest |theta| of a leg in the ground
    resistance_shape: tuple[float, float] = (0.8, -0.75)  # (b [-] (0, 4], beta_0 [rad] [-pi, pi])
    contact_threshold_nm: float = 0.03  # [N m] [0, 10]: mean |load| below it: no contact
    solid_share: float = 0.2  # [-] [0, 1]: share of a stroke's samples held that makes it solid
    resistance_default_n_m: float = 65.0  # [N/m] (0, 1000]: assumed before a leg measured one
    fluid_speed_rad_s: float = 14.0  # [rad/s] (0, 200]: from this leg speed the grains are fluid
    # the adaptive gait mode (firmware.adapt): rows (k_lo [N/m], theta_s, theta_0, d_c)
    adapt_table: tuple[tuple[float, float, float, float], ...] = DEFAULT_ADAPT_TABLE
    adapt_hysteresis: float = 0.02  # [-] [0, 0.5]: fraction past an edge to change rows
    adapt_quantiles: tuple[float, float] = (0.6, 0.8)  # [-] (up, down), 0 <= up <= down <= 1
    consts: FirmwareConstants = field(init=False, repr=False, compare=False)
    #: (kp, kd) were left at None and taken from DEFAULT_GAINS
    gains_from_table: tuple[bool, bool] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("direction_sign", "zero_offset_rad"):
            object.__setattr__(self, name, _six_tuple(self, name))
        auto = (self.kp is None, self.kd is None)
        if any(auto):
            hz = _tick_hz(self)
            for name, is_auto, value in zip(("kp", "kd"), auto, default_gains(hz), strict=True):
                if is_auto:
                    object.__setattr__(self, name, value)
        object.__setattr__(self, "gains_from_table", auto)
        object.__setattr__(self, "consts", _derive(self))

    def replace(self, **changes: Any) -> FirmwareConfig:
        """A copy with ``changes`` applied and validated (raises ConfigError).

        Gains that came from DEFAULT_GAINS follow a new ``tick_hz`` (they are looked up
        again) unless ``changes`` sets them. ``dataclasses.replace`` does not do this: it
        keeps the resolved values.
        """
        if "tick_hz" in changes:
            for name, is_auto in zip(("kp", "kd"), self.gains_from_table, strict=True):
                if is_auto:
                    changes.setdefault(name, None)
        return dataclasses.replace(self, **changes)


def _bad(name: str, value: object, allowed: str) -> ConfigError:
    return ConfigError(
        f"FirmwareConfig.{name} = {value!r} is outside the allowed range {allowed}", name
    )


def _int_in(cfg: FirmwareConfig, name: str, lo: int, hi: int, unit: str = "") -> int:
    v = getattr(cfg, name)
    if not _is_int(v) or not lo <= v <= hi:
        raise _bad(name, v, f"[{lo}, {hi}]{unit} (an integer)")
    return int(v)


def _real_in(
    cfg: FirmwareConfig, name: str, lo: float, hi: float, unit: str, lo_open: bool = False
) -> float:
    v = getattr(cfg, name)
    try:
        ok = _is_real(v) and math.isfinite(v) and (lo < v if lo_open else lo <= v) and v <= hi
    except OverflowError:  # an int too large for a float
        ok = False
    if not ok:
        raise _bad(name, v, f"{'(' if lo_open else '['}{lo:g}, {hi:g}] {unit}")
    return float(v)


_SIX_ALLOWED = {
    "direction_sign": "six values, each -1 or 1",
    "zero_offset_rad": "six values, each in [-pi, pi] rad",
}


def _six_tuple(cfg: FirmwareConfig, name: str) -> tuple:
    """Field ``name`` as a tuple (the six values are checked in ``_derive``); ConfigError
    if it is not a sequence at all."""
    v = getattr(cfg, name)
    try:
        if isinstance(v, str | bytes):
            raise TypeError
        return tuple(v)
    except TypeError:
        raise _bad(name, v, _SIX_ALLOWED[name]) from None


def _tick_hz(cfg: FirmwareConfig) -> int:
    hz = _int_in(cfg, "tick_hz", TICK_HZ_MIN, TICK_HZ_MAX, " Hz")
    if US_PER_S % hz:
        raise _bad("tick_hz", hz, f"[{TICK_HZ_MIN}, {TICK_HZ_MAX}] Hz dividing 1000000")
    return hz


def _derive(cfg: FirmwareConfig) -> FirmwareConstants:
    """Validate every field of ``cfg`` and compute its integer constants."""
    hz = _tick_hz(cfg)
    cpr = _int_in(cfg, "counts_per_motor_rev", 1, 1_000_000)
    ratio = _real_in(cfg, "gear_ratio", 0.0, 1000.0, "", lo_open=True)
    cpl_f = cpr * ratio
    cpl = round(cpl_f)
    lo_c, hi_c = COUNTS_PER_LEG_TURN_RANGE
    if abs(cpl_f - cpl) > 1e-9 * cpl_f or not lo_c <= cpl <= hi_c:
        raise _bad(
            "gear_ratio",
            ratio,
            f"such that counts_per_motor_rev * gear_ratio is a whole number in [{lo_c}, {hi_c}]",
        )
    signs = cfg.direction_sign
    if len(signs) != N_LEGS or any(not _is_int(s) or s not in (-1, 1) for s in signs):
        raise _bad("direction_sign", signs, _SIX_ALLOWED["direction_sign"])
    offs = cfg.zero_offset_rad
    if len(offs) != N_LEGS or any(
        not _is_real(o) or not math.isfinite(o) or abs(o) > math.pi for o in offs
    ):
        raise _bad("zero_offset_rad", offs, _SIX_ALLOWED["zero_offset_rad"])
    kp = _real_in(cfg, "kp", 0.0, KP_MAX, "duty/rad")
    kd = _real_in(cfg, "kd", 0.0, KD_MAX, "duty/(rad/s)")
    max_duty = _real_in(cfg, "max_duty", 0.0, 1.0, "", lo_open=True)
    vmax = _real_in(cfg, "max_leg_speed", 0.0, MAX_LEG_SPEED_MAX, "rad/s", lo_open=True)
    vstand = _real_in(cfg, "stand_speed", 0.0, vmax, "rad/s (max_leg_speed)", lo_open=True)
    stall_err = _real_in(cfg, "stall_error_rad", 0.0, TURN_RAD, "rad", lo_open=True)
    stall_t = _real_in(cfg, "stall_time_s", 1.0 / hz, 60.0, "s")
    tel = _int_in(cfg, "telemetry_hz", 1, min(1000, hz), " Hz")
    del tel
    wd_ms = _int_in(cfg, "watchdog_timeout_ms", 0, 60_000, " ms")
    wd_stop = _real_in(cfg, "watchdog_stop_s", 0.0, WATCHDOG_STOP_S_MAX, "s")
    vshift = _int_in(cfg, "velocity_filter_shift", 0, 8)
    load: dict[str, Any] = {**_load_constants(cfg, hz, cpl, ratio), **_ground_constants(cfg)}

    step_per_rad = ANGLE_ONE / TURN_RAD / hz  # ANGLE LSB per tick per rad/s
    counts_per_tick = vmax / TURN_RAD * cpl / hz  # at max_leg_speed
    if cfg.encoder_jump_counts is None:
        jump = max(ENCODER_JUMP_MIN, math.ceil(ENCODER_JUMP_MARGIN * counts_per_tick))
        if jump > 32767:
            raise _bad(
                "max_leg_speed",
                vmax,
                f"(0, {32767 / ENCODER_JUMP_MARGIN / cpl * hz * TURN_RAD:.4g}] rad/s for "
                "this tick rate and encoder (16-bit counter change per tick)",
            )
    else:
        jump = _int_in(cfg, "encoder_jump_counts", 1, 32767, " counts")
    return FirmwareConstants(
        tick_hz=hz,
        tick_us=US_PER_S // hz,
        counts_per_leg_turn=cpl,
        kp_q=GAIN_KP.from_real(kp * TURN_RAD * 2**15 / ANGLE.scale),
        kd_q=GAIN_KD.from_real(kd * TURN_RAD * 2**15 / SPEED.scale),
        max_duty_q15=math.floor(max_duty * DUTY_MAX + 0.5),
        max_step_q24=math.floor(vmax * step_per_rad),
        max_speed_q16=math.floor(vmax / TURN_RAD * SPEED.scale),
        stand_step_q24=max(1, math.floor(vstand * step_per_rad)),
        stall_error_q24=math.floor(stall_err / TURN_RAD * ANGLE_ONE + 0.5),
        stall_ticks=max(1, math.ceil(stall_t * hz - 1e-9)),
        jump_counts=jump,
        watchdog_ticks=math.ceil(wd_ms * hz / 1000) if wd_ms else 0,
        watchdog_stop_ticks=math.ceil(wd_stop * hz - 1e-9),
        vel_scale=(2 * hz * SPEED.scale * (1 << VEL_SCALE_BITS) + cpl) // (2 * cpl),
        vel_shift=vshift,
        direction_sign=tuple(int(s) for s in signs),
        zero_offset_q24=tuple(math.floor(o / TURN_RAD * ANGLE_ONE + 0.5) for o in offs),
        **load,
    )


def _load_constants(cfg: FirmwareConfig, hz: int, cpl: int, ratio: float) -> dict[str, int]:
    """The load estimator's integer constants (FirmwareConstants.load_*), validating the
    motor fields; a constant that does not fit TORQUE_Q24 names the field that drives it."""
    r_ohm = _real_in(cfg, "motor_resistance_ohm", 0.0, 100.0, "ohm", lo_open=True)
    kt = _real_in(cfg, "torque_constant_nm_per_a", 0.0, 10.0, "N m/A", lo_open=True)
    j_rotor = _real_in(cfg, "rotor_inertia_kgm2", 0.0, 0.01, "kg m^2", lo_open=True)
    j_leg = _real_in(cfg, "leg_inertia_kgm2", 0.0, 1.0, "kg m^2")
    b_v = _real_in(cfg, "viscous_friction_nm_s", 0.0, 10.0, "N m s/rad")
    f_c = _real_in(cfg, "coulomb_friction_nm", 0.0, 10.0, "N m")
    w_eps = _real_in(cfg, "coulomb_smoothing_rad_s", 0.0, 100.0, "rad/s", lo_open=True)
    v_s = _real_in(cfg, "supply_v", 0.0, 1000.0, "V", lo_open=True)
    shift = _int_in(cfg, "load_filter_shift", *LOAD_FILTER_SHIFT_RANGE)
    k = kt * ratio  # [N m/A] = [V s/rad] at the leg shaft
    j = j_rotor * ratio * ratio + j_leg  # [kg m^2]
    b = k * k / r_ohm + b_v  # [N m s/rad]
    q = TURN_RAD / cpl  # [rad] per count
    out: dict[str, int] = {}
    for name, value, driver in (
        ("load_kj_q24", j * q * hz * hz, "rotor_inertia_kgm2"),
        ("load_kb_q24", b / 2 * q * hz, "torque_constant_nm_per_a"),
        ("load_kv_q24", k / r_ohm * v_s / (DUTY_MAX + 1) / 2, "supply_v"),
        ("load_fc_q24", f_c, "coulomb_friction_nm"),
    ):
        try:
            out[name] = TORQUE.from_real(value)
        except ValueError as exc:
            raise _bad(driver, getattr(cfg, driver), f"such that {name} fits: {exc}") from exc
    kw = math.floor(q * hz / (2 * w_eps) * (1 << LOAD_KW_BITS) + 0.5)
    if kw > 1 << 31:
        raise _bad("coulomb_smoothing_rad_s", w_eps, "such that the Coulomb ramp fits int32")
    out["load_kw_q16"] = kw
    out["load_shift"] = shift
    return out


def _ground_constants(cfg: FirmwareConfig) -> dict[str, Any]:
    """The classifier's and the adaptive mode's integer constants, validating their fields."""
    radius = _real_in(cfg, "leg_radius_m", 0.0, 1.0, "m", lo_open=True)
    contact = _real_in(cfg, "ground_contact_rad", 0.0, math.pi, "rad", lo_open=True)
    shape = cfg.resistance_shape
    if (
        not isinstance(shape, tuple)
        or len(shape) != 2
        or not all(_is_real(v) and math.isfinite(v) for v in shape)
        or not 0.0 < shape[0] <= 4.0
        or abs(shape[1]) > math.pi
    ):
        raise _bad("resistance_shape", shape, "(b in (0, 4], beta_0 in [-pi, pi] rad)")
    b, beta_0 = (float(v) for v in shape)
    thr_c = _real_in(cfg, "contact_threshold_nm", 0.0, 10.0, "N m")
    share = _real_in(cfg, "solid_share", 0.0, 1.0, "")
    k_default = _real_in(cfg, "resistance_default_n_m", 0.0, 1000.0, "N/m", lo_open=True)
    v_fluid = _real_in(cfg, "fluid_speed_rad_s", 0.0, MAX_LEG_SPEED_MAX, "rad/s", lo_open=True)
    hyst = _real_in(cfg, "adapt_hysteresis", 0.0, 0.5, "")
    qs = cfg.adapt_quantiles
    if (
        not isinstance(qs, tuple)
        or len(qs) != 2
        or not all(_is_real(v) and 0.0 <= v <= 1.0 for v in qs)
        or qs[0] > qs[1]
    ):
        # up > down would let both hold at once (some legs on firmer ground, more on
        # looser): the mode would move up and down on alternate cycles
        raise _bad("adapt_quantiles", qs, "(up, down) with 0 <= up <= down <= 1")
    # the fluid load per N/m at the centre of each of the table's angle bins: torque
    # -F R = -k 2 R^2 (cos(b (theta - beta_0)) + 1)
    g = []
    for i in range(GROUND_TABLE_SIZE):
        th = -contact + (i + 0.5) * 2.0 * contact / GROUND_TABLE_SIZE
        g.append(TORQUE.from_real(2.0 * radius * radius * (math.cos(b * (th - beta_0)) + 1.0)))
    table = cfg.adapt_table
    allowed = (
        f"1..{ADAPT_TABLE_MAX} rows (k_lo [N/m] in [0, 1000], ascending, the first 0; "
        "theta_s [0, 2] rad, theta_0 [-2, 2] rad, d_c [0.05, 0.95])"
    )
    if not isinstance(table, tuple) or not 1 <= len(table) <= ADAPT_TABLE_MAX:
        raise _bad("adapt_table", table, allowed)
    k_lo: list[int] = []
    raws: list[int] = []
    for row in table:
        if (
            not isinstance(row, tuple)
            or len(row) != 4
            or not all(_is_real(v) and math.isfinite(v) for v in row)
        ):
            raise _bad("adapt_table", table, allowed)
        kq = math.floor(float(row[0]) * 65536 + 0.5)
        gait = gaits_to_protocol([row[1], row[2], row[3], 1.0])[:3]
        ok_k = 0 <= row[0] <= 1000 and (kq > k_lo[-1] if k_lo else kq == 0)
        ok_g = (
            THETA_S_MRAD_RANGE[0] <= gait[0] <= THETA_S_MRAD_RANGE[1]
            and THETA_0_MRAD_RANGE[0] <= gait[1] <= THETA_0_MRAD_RANGE[1]
            and D_C_MILLI_RANGE[0] <= gait[2] <= D_C_MILLI_RANGE[1]
        )
        if not (ok_k and ok_g):
            raise _bad("adapt_table", table, allowed)
        k_lo.append(kq)
        raws.extend(int(v) for v in gait)
    n = len(k_lo)
    k_lo += [k_lo[-1]] * (ADAPT_TABLE_MAX - n)
    raws += raws[-3:] * (ADAPT_TABLE_MAX - n)
    return {
        "ground_g_q24": tuple(g),
        "ground_contact_q24": math.floor(contact / TURN_RAD * ANGLE_ONE + 0.5),
        "contact_threshold_q24": TORQUE.from_real(thr_c),
        "solid_share_q16": math.floor(share * 65536 + 0.5),
        "resistance_default_q16": math.floor(k_default * 65536 + 0.5),
        "fluid_speed_q16": math.floor(v_fluid / TURN_RAD * SPEED.scale + 0.5),
        "adapt_n": n,
        "adapt_k_lo_q16": tuple(k_lo),
        "adapt_gait_raws": tuple(raws),
        "adapt_hyst_q16": math.floor(hyst * 65536 + 0.5),
        "adapt_q_up": math.floor(float(qs[0]) * 1000 + 0.5),
        "adapt_q_down": math.floor(float(qs[1]) * 1000 + 0.5),
    }


def try_config(base: FirmwareConfig, **changes: object) -> tuple[FirmwareConfig | None, str]:
    """``base`` with ``changes``, or (None, the ConfigError message) if one is invalid."""
    try:
        return base.replace(**changes), ""
    except (ConfigError, TypeError) as exc:
        return None, str(exc)


# ----- gaits --------------------------------------------------------------------------------
#: GAIT_CMD LSBs per SI unit of (theta_s, theta_0, d_c, omega): mrad, mrad, 1/1000, 0.01 rad/s
GAIT_PROTOCOL_SCALE = (1000, 1000, 1000, 100)


def gaits_to_protocol(values: ArrayLike) -> np.ndarray:
    """Gaits (..., 4) in SI (theta_s, theta_0, d_c, omega) -> GAIT_CMD raws, rounded half up."""
    scale = np.array(GAIT_PROTOCOL_SCALE, dtype=np.float64)
    return np.floor(np.asarray(values, dtype=np.float64) * scale + 0.5).astype(np.int64)


@dataclass(frozen=True)
class Gait:
    """A Buehler-clock gait in SI units; checked against a config by ``validate_gait``."""

    theta_s: float  # [rad] [0, 2]: angular extent of the slow phase
    theta_0: float  # [rad] [-2, 2]: centre of the slow phase
    d_c: float  # [-] [0.05, 0.95]: fraction of the period in the slow phase
    omega: float  # [rad/s] (0, 20]: cycle-averaged leg frequency

    @classmethod
    def from_protocol(
        cls, theta_s_mrad: int, theta_0_mrad: int, d_c_milli: int, omega_centi: int
    ) -> Gait:
        """Gait from CAN units: theta_s/theta_0 in 0.001 rad, d_c in 0.001, omega 0.01 rad/s."""
        sc = GAIT_PROTOCOL_SCALE
        return cls(
            theta_s_mrad / sc[0], theta_0_mrad / sc[1], d_c_milli / sc[2], omega_centi / sc[3]
        )

    @property
    def omega_s(self) -> float:
        """Slow-phase leg speed theta_s * omega / (2 pi d_c) [rad/s]."""
        return self.theta_s * self.omega / (TURN_RAD * self.d_c)

    @property
    def omega_f(self) -> float:
        """Fast-phase leg speed (2 pi - theta_s) * omega / (2 pi (1 - d_c)) [rad/s]."""
        return (TURN_RAD - self.theta_s) * self.omega / (TURN_RAD * (1.0 - self.d_c))


PRESETS: dict[str, Gait] = {
    "hgk": Gait(0.85, 0.13, 0.56, 8.0),  # hard-ground kinematics
    "sgk": Gait(1.10, -0.50, 0.45, 8.0),  # soft-ground kinematics
    "opt": Gait(1.5, -0.5, 0.55, 8.0),  # optimum on poppy seeds
}


_ACCEPTED = int(ResultCode.ACCEPTED)
_THETA_S_BAD = int(ResultCode.THETA_S_OUT_OF_RANGE)
_THETA_0_BAD = int(ResultCode.THETA_0_OUT_OF_RANGE)
_D_C_BAD = int(ResultCode.DUTY_OUT_OF_RANGE)
_OMEGA_BAD = int(ResultCode.OMEGA_OUT_OF_RANGE)
_TOO_FAST = int(ResultCode.LEG_SPEED_TOO_HIGH)
_TS_LO, _TS_HI = THETA_S_RANGE
_T0_LO, _T0_HI = THETA_0_RANGE
_DC_LO, _DC_HI = D_C_RANGE


def _flat_arrays(
    values: tuple[ArrayLike, ...], dtypes: tuple[type, ...]
) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """``values``, each converted to its dtype, broadcast together: their shape, and each
    as a flat array (owned and writeable, as a kernel's argument)."""
    arrays = np.broadcast_arrays(
        *(np.asarray(v, dtype=t) for v, t in zip(values, dtypes, strict=True))
    )
    return arrays[0].shape, [np.array(a).ravel() for a in arrays]


@kernel
def _check_gaits(
    ts: np.ndarray, t0: np.ndarray, dc: np.ndarray, om: np.ndarray, hz: np.ndarray,
    max_step: np.ndarray, codes: np.ndarray, a0: np.ndarray, s: np.ndarray, pd: np.ndarray,
    inc: np.ndarray, inc_ext: np.ndarray, k_slow: np.ndarray, k_fast: np.ndarray,
) -> None:  # fmt: skip
    """Each gait's result code (the first failing check, in the order theta_s, theta_0,
    d_c, omega, leg speed; NaN fails its range) and its quantised fields (placeholders
    0, 0, 0.5, 1.0 quantised where a range check failed, never NaN or a zero duty cycle)."""
    for i in range(ts.shape[0]):
        x_ts, x_t0, x_dc, x_om = ts[i], t0[i], dc[i], om[i]
        if not _TS_LO <= x_ts <= _TS_HI:
            code = _THETA_S_BAD
        elif not _T0_LO <= x_t0 <= _T0_HI:
            code = _THETA_0_BAD
        elif not _DC_LO <= x_dc <= _DC_HI:
            code = _D_C_BAD
        elif not 0.0 < x_om <= OMEGA_MAX:
            code = _OMEGA_BAD
        else:
            code = _ACCEPTED
        if code != _ACCEPTED:
            x_ts, x_t0, x_dc, x_om = 0.0, 0.0, 0.5, 1.0
        q = quantize_gait(x_ts, x_t0, x_dc, x_om, np.float64(hz[i]))
        if code == _ACCEPTED and not leg_speed_ok(q[1], q[2], q[3], q[4], max_step[i]):
            code = _TOO_FAST
        codes[i] = code
        a0[i], s[i], pd[i], inc[i], inc_ext[i], k_slow[i], k_fast[i] = q


def check_gait_arrays(
    theta_s: ArrayLike,
    theta_0: ArrayLike,
    d_c: ArrayLike,
    omega: ArrayLike,
    tick_hz: ArrayLike,
    max_step_q24: ArrayLike,
) -> tuple[np.ndarray, GaitQ]:
    """Validate and quantise gaits elementwise (any broadcastable shapes), in one kernel.

    Returns (codes, GaitQ): codes is an int64 array of ResultCode values (the first failing
    check, in the order theta_s, theta_0, d_c, omega, leg speed); GaitQ holds the quantised
    gait where the code is ACCEPTED (placeholder values elsewhere). The leg-speed check is
    exact on the quantised gait, in both segments (fast and slow), against max_step_q24.
    """
    shape, flat = _flat_arrays(
        (theta_s, theta_0, d_c, omega, tick_hz, max_step_q24), (np.float64,) * 4 + (np.int64,) * 2
    )
    n = flat[0].shape
    codes = np.empty(n, np.int64)
    q = [np.empty(n, np.int64) for _ in GaitQ._fields]
    ts, t0, dc, om, hz, max_step = flat
    a0, s, pd, inc, inc_ext, k_slow, k_fast = q
    _check_gaits(ts, t0, dc, om, hz, max_step, codes, a0, s, pd, inc, inc_ext, k_slow, k_fast)
    return codes.reshape(shape), GaitQ(*(f.reshape(shape) for f in q))


def quantize_gaits(
    theta_s: ArrayLike, theta_0: ArrayLike, d_c: ArrayLike, omega: ArrayLike, tick_hz: ArrayLike
) -> GaitQ:
    """Quantise gaits (SI, any broadcastable shapes; ``tick_hz`` integer) for a tick rate:
    the acceptance's quantisation (:func:`check_gait_arrays`) without its verdict on the leg
    speed. ValueError if a gait fails a range check (check it first: ``validate_gait``)."""
    codes, q = check_gait_arrays(theta_s, theta_0, d_c, omega, tick_hz, 0)
    out_of_range = (codes != _ACCEPTED) & (codes != _TOO_FAST)
    if out_of_range.any():
        first = ResultCode(int(codes[out_of_range].flat[0]))
        raise ValueError(f"gait out of range ({first.name}): quantize range-checked gaits only")
    return q


def _float_or_nan(v: object) -> float:
    return float(v) if _is_real(v) else math.nan


def validate_gait(g: Gait, cfg: FirmwareConfig) -> ResultCode:
    """ACCEPTED, or the specific reason ``g`` cannot run under ``cfg``."""
    if not isinstance(g, Gait):
        return ResultCode.VALUE_OUT_OF_RANGE
    ts, t0, dc, om = (_float_or_nan(v) for v in (g.theta_s, g.theta_0, g.d_c, g.omega))
    codes, _ = check_gait_arrays(ts, t0, dc, om, cfg.consts.tick_hz, cfg.consts.max_step_q24)
    return ResultCode(int(codes))


def validate_gait_protocol(
    theta_s_mrad: int, theta_0_mrad: int, d_c_milli: int, omega_centi: int, cfg: FirmwareConfig
) -> ResultCode:
    """``validate_gait`` for CAN units, with the range checks done on the integers.

    2000 mrad is accepted and 2001 rejected whatever float rounding would do; the leg-speed
    check then runs on the quantised gait, as in ``validate_gait``.
    """
    for v, (lo, hi), code in (
        (theta_s_mrad, THETA_S_MRAD_RANGE, ResultCode.THETA_S_OUT_OF_RANGE),
        (theta_0_mrad, THETA_0_MRAD_RANGE, ResultCode.THETA_0_OUT_OF_RANGE),
        (d_c_milli, D_C_MILLI_RANGE, ResultCode.DUTY_OUT_OF_RANGE),
        (omega_centi, OMEGA_CENTI_RANGE, ResultCode.OMEGA_OUT_OF_RANGE),
    ):
        if not _is_int(v) or not lo <= v <= hi:
            return code
    return validate_gait(
        Gait.from_protocol(theta_s_mrad, theta_0_mrad, d_c_milli, omega_centi), cfg
    )
