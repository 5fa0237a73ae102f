"""Time-domain body integrator: the body's forward position from both tripods' leg angles.

The same physics as the closed-form model (:mod:`host_tools.plant.model`), applied at each
instant instead of once per cycle (the choices are argued in ``docs/physics-choices.md``):

* Per leg, over each sample interval, the leg speed ``omega = d theta / dt`` gives
  ``a = R |omega| / dt_law`` and ``W = m (g + a)``; the ground under the leg is solid (the
  leg rotary-walks) where the leg is in the ground, ``F_p(theta) >= W`` and -- unless
  ``fast_phase_walks`` -- the leg's wrapped angle lies in its slow phase
  ``[theta_0 - theta_s / 2, theta_0 + theta_s / 2]``. Elsewhere the ground is fluidised and the
  leg gives no advance (swimming thrust is neglected, as in the model).
* A rotary-walking leg turns about its centre of curvature, so the body advances at
  ``R cos(theta) d theta / dt``; over a solid stretch ``[th1, th2]`` that is
  ``R (sin th2 - sin th1)``. Because the angle is piecewise linear between samples and the
  solid set is one interval for constant ``W``, each interval's advance is computed exactly.
* A tripod's advance is the mean of its legs' advances (its legs carry the body together).
* Overlap rule: while both tripods are in their slow phase, the body advances at
  ``w (rate_A + rate_B)`` instead of the sum. ``overlap_rule="linear"`` (default) takes
  ``w = 1 - d_c / 2``: for a step spread evenly over the slow phase this makes the advance per
  period fall linearly from ``2 s`` at ``d_c = 0.5`` to ``s`` at ``d_c = 1``, the paper's
  assumption. ``overlap_rule="mean"`` takes ``w = 1 / 2`` (equal shares; the same limits, but
  up to ~9 % below the paper's line in between).

Legs follow ``docs/ARCHITECTURE.md``: tripod A = {0, 3, 4}, tripod B = {1, 2, 5}. Two-column
input (one representative leg per tripod: column 0 = A, column 1 = B) is also accepted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from host_tools.plant.forces import ANISOTROPIC, ForceLaw

TRIPOD_A = (0, 3, 4)
TRIPOD_B = (1, 2, 5)
TWO_PI = 2.0 * np.pi
OVERLAP_RULES = ("linear", "mean")
ANGLE_EPS = 1e-12  # [rad] smallest solid stretch counted (round-off guard)


def overlap_weight(duty: ArrayLike, rule: str = "linear") -> NDArray:
    """Weight w of each tripod's rate while both tripods are in their slow phase [1]."""
    if rule == "linear":
        return 1.0 - 0.5 * np.asarray(duty, dtype=np.float64)
    if rule == "mean":
        return np.full(np.shape(duty), 0.5)
    raise ValueError(f"overlap_rule must be one of {OVERLAP_RULES}, got {rule!r}")


def tripod_masks(n_legs: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Boolean masks (n_legs,) of tripod A and B for 6 legs or 2 tripod columns."""
    if n_legs == 6:
        a = np.zeros(6, dtype=bool)
        a[list(TRIPOD_A)] = True
        return a, ~a
    if n_legs == 2:
        return np.array([True, False]), np.array([False, True])
    raise ValueError(f"leg angle arrays need 6 legs or 2 tripod columns, got {n_legs}")


# -- ideal clock-following legs ---------------------------------------------------------------
def buehler_angle(
    t_s: ArrayLike,
    theta_s: float,
    theta_0: float,
    duty: float,
    omega: float,
    lag_s: float = 0.0,
) -> NDArray[np.float64]:
    """Multi-turn leg angle [rad] of the Buehler clock at times ``t_s`` [s].

    Phase 0 is the start of the slow phase (angle ``theta_0 - theta_s / 2``); the slow phase
    lasts ``d_c T`` and sweeps ``theta_s``, the fast phase sweeps the remaining ``2 pi -
    theta_s``. ``lag_s`` delays the profile (tripod B lags A by ``T / 2``).
    """
    if not 0.0 < duty < 1.0:
        raise ValueError(f"duty = {duty!r} out of range; the ideal clock needs (0, 1)")
    period = TWO_PI / omega
    tau = (np.asarray(t_s, dtype=np.float64) - lag_s) / period
    turns = np.floor(tau)
    f = tau - turns
    theta_i = theta_0 - 0.5 * theta_s
    slow = theta_i + theta_s * f / duty
    fast = theta_i + theta_s + (TWO_PI - theta_s) * (f - duty) / (1.0 - duty)
    return np.where(f < duty, slow, fast) + TWO_PI * turns


def ideal_leg_angles(
    t_s: ArrayLike, theta_s: float, theta_0: float, duty: float, omega: float
) -> NDArray[np.float64]:
    """Leg angles (T, 6) [rad] of six legs following the clock exactly (B lags A by T / 2)."""
    t = np.asarray(t_s, dtype=np.float64)
    half = np.pi / omega
    a = buehler_angle(t, theta_s, theta_0, duty, omega)
    b = buehler_angle(t, theta_s, theta_0, duty, omega, lag_s=half)
    mask_a, _ = tripod_masks(6)
    return np.where(mask_a[None, :], a[:, None], b[:, None])


def ideal_time_grid(duty: float, omega: float, n_cycles: int, step_s: float) -> NDArray:
    """Sample times [s] over ``n_cycles`` periods: a uniform grid plus every clock kink.

    Including the slow/fast switching instants of both tripods makes the piecewise-linear
    interpolation of the ideal angle exact.
    """
    period = TWO_PI / omega
    end = n_cycles * period
    uniform = np.arange(0.0, end + 0.5 * step_s, step_s)
    k = np.arange(n_cycles + 1)
    kinks = np.concatenate(
        [k * period, (k + duty) * period, (k + 0.5) * period, (k + 0.5 + duty) * period]
    )
    t = np.unique(np.concatenate([uniform, kinks]))
    t = t[(t >= 0.0) & (t <= end + 1e-12)]
    return t[np.concatenate([[True], np.diff(t) > 1e-9 * period])]  # no near-duplicate times


# -- the per-interval kernel -----------------------------------------------------------------
def _wrap(theta: NDArray) -> NDArray:
    return (theta + np.pi) % TWO_PI - np.pi


def interval_step(
    theta_a: NDArray,
    theta_b: NDArray,
    dt_s: NDArray | float,
    theta_i: NDArray | float,
    theta_f: NDArray | float,
    law: ForceLaw,
    fast_phase_walks: bool,
    omega_rad_s: NDArray | None = None,
) -> tuple[NDArray, NDArray, NDArray]:
    """Exact per-leg advance over the intervals ``[theta_a, theta_b]`` (any broadcast shape).

    ``omega_rad_s`` overrides the interval's speed ``(theta_b - theta_a) / dt`` when setting
    ``W``. Returns ``(advance_m, in_slow_mid, solid_end)``: the forward advance the leg alone
    would give [m], whether its angle at the interval's midpoint is in the slow phase, and
    whether the ground under it is solid at ``theta_b``.
    """
    d_theta = theta_b - theta_a
    omega = d_theta / dt_s if omega_rad_s is None else omega_rad_s
    beta_i, beta_f, walks = law.rotary_range(law.required_force(omega))
    if fast_phase_walks:
        lo, hi = beta_i, beta_f
    else:
        lo, hi = np.maximum(beta_i, theta_i), np.minimum(beta_f, theta_f)
    ok = walks & (hi > lo)
    start = np.minimum(theta_a, theta_b)
    shift = TWO_PI * np.floor((start + np.pi) / TWO_PI)
    a_w = start - shift  # in [-pi, pi)
    b_w = a_w + np.abs(d_theta)
    advance = np.zeros(np.broadcast(a_w, lo).shape)
    for k in (0.0, TWO_PI):  # an interval that crosses +pi meets the next turn's interval
        low = np.maximum(a_w, lo + k)
        high = np.minimum(b_w, hi + k)
        # overlaps below ANGLE_EPS are wrap round-off at a phase boundary, not a step
        advance += np.where(ok & (high > low + ANGLE_EPS), np.sin(high) - np.sin(low), 0.0)
    advance *= law.radius_m * np.sign(d_theta)
    mid = _wrap(0.5 * (theta_a + theta_b))
    in_slow_mid = (mid >= theta_i) & (mid <= theta_f)
    end = _wrap(theta_b)
    solid_end = ok & (end >= lo) & (end <= hi)
    return advance, in_slow_mid, solid_end


def combine_tripods(
    advance: NDArray, in_slow: NDArray, n_legs: int, weight: ArrayLike = 0.5
) -> tuple[NDArray, NDArray]:
    """Body advance [m] from per-leg advances (..., L) and the overlap rule.

    ``weight`` (broadcast against ``advance[..., 0]``) is each tripod's weight while both are in
    their slow phase. Returns ``(body_advance (...), both_slow (...))``.
    """
    mask_a, mask_b = tripod_masks(n_legs)
    adv_a = advance[..., mask_a].mean(axis=-1)
    adv_b = advance[..., mask_b].mean(axis=-1)
    slow_a = in_slow[..., mask_a].mean(axis=-1) >= 0.5  # majority of the tripod's legs
    slow_b = in_slow[..., mask_b].mean(axis=-1) >= 0.5
    both = slow_a & slow_b
    return np.where(both, weight * (adv_a + adv_b), adv_a + adv_b), both


# -- whole arrays ------------------------------------------------------------------------------
@dataclass(frozen=True)
class BodyTrajectory:
    """Body position over time. Shapes: (T,) or (N, T) with a leading robot axis."""

    t_s: NDArray  # (T,) sample times [s] (after refinement)
    position_m: NDArray  # (T,) or (N, T) forward body position, 0 at the first sample [m]
    leg_angle_rad: NDArray  # (T, L) or (N, T, L) leg angles used [rad]


def refine(t_s: NDArray, leg_angle_rad: NDArray, max_step_s: float) -> tuple[NDArray, NDArray]:
    """Split intervals longer than ``max_step_s`` by linear interpolation of the angles.

    The original samples are kept (so an ideal clock's kinks stay exact). ``leg_angle_rad`` is
    (T, L) or (N, T, L), multi-turn.
    """
    dt = np.diff(t_s)
    pieces = np.maximum(1, np.ceil(dt / max_step_s - 1e-9)).astype(np.int64)
    if np.all(pieces == 1):
        return t_s, leg_angle_rad
    idx = np.repeat(np.arange(len(dt)), pieces)
    sub = np.arange(len(idx)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    frac = sub / np.repeat(pieces, pieces)
    new_t = np.append(t_s[idx] + frac * dt[idx], t_s[-1])
    a0 = leg_angle_rad[..., idx, :]
    a1 = leg_angle_rad[..., idx + 1, :]
    new_a = a0 + frac[:, None] * (a1 - a0)
    new_a = np.concatenate([new_a, leg_angle_rad[..., -1:, :]], axis=-2)
    return new_t, new_a


def integrate_body(
    t_s: ArrayLike,
    leg_angle_rad: ArrayLike,
    theta_s: ArrayLike,
    theta_0: ArrayLike,
    duty: ArrayLike,
    law: ForceLaw = ANISOTROPIC,
    fast_phase_walks: bool = False,
    max_step_s: float | None = 1e-3,
    overlap_rule: str = "linear",
    leg_velocity_rad_s: ArrayLike | None = None,
) -> BodyTrajectory:
    """Integrate the body's forward position from multi-turn leg angles.

    ``t_s`` (T,) increasing [s]; ``leg_angle_rad`` (T, L) or (N, T, L) [rad] with L = 6 legs or
    2 tripod columns; the gait values are scalars or (N,) arrays (the slow phase is located by
    angle; ``duty`` sets the overlap weight). Intervals longer than ``max_step_s`` are
    refined by linear interpolation (``None``: use the samples as they are). With measured
    ``leg_velocity_rad_s`` (same shape as the angles), the mean of an interval's two end
    velocities sets ``W`` instead of the angle change over the interval.
    """
    t = np.asarray(t_s, dtype=np.float64)
    ang = np.asarray(leg_angle_rad, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or ang.shape[-2] != t.size or ang.ndim not in (2, 3):
        raise ValueError("need t_s (T,) with T >= 2 and leg angles (T, L) or (N, T, L)")
    if np.any(np.diff(t) <= 0.0):
        raise ValueError("sample times must be strictly increasing")
    vel = None if leg_velocity_rad_s is None else np.asarray(leg_velocity_rad_s, np.float64)
    if vel is not None and vel.shape != ang.shape:
        raise ValueError("leg_velocity_rad_s must have the shape of leg_angle_rad")
    if max_step_s is not None:
        t0_grid = t
        t, ang = refine(t0_grid, ang, max_step_s)
        if vel is not None:
            _, vel = refine(t0_grid, vel, max_step_s)
    n_legs = ang.shape[-1]
    ts = np.asarray(theta_s, dtype=np.float64)
    t0 = np.asarray(theta_0, dtype=np.float64)
    weight = overlap_weight(duty, overlap_rule)
    if ang.ndim == 3:  # gait per robot: (N,) -> (N, 1, 1)
        n = ang.shape[0]
        ts = np.broadcast_to(ts, (n,))[:, None, None]
        t0 = np.broadcast_to(t0, (n,))[:, None, None]
        weight = np.broadcast_to(weight, (n,))[:, None]
    adv, in_slow, _ = interval_step(
        ang[..., :-1, :],
        ang[..., 1:, :],
        np.diff(t)[:, None],
        t0 - 0.5 * ts,
        t0 + 0.5 * ts,
        law,
        fast_phase_walks,
        None if vel is None else 0.5 * (vel[..., :-1, :] + vel[..., 1:, :]),
    )
    body, _ = combine_tripods(adv, in_slow, n_legs, weight)
    zero = np.zeros(body.shape[:-1] + (1,))
    position = np.concatenate([zero, np.cumsum(body, axis=-1)], axis=-1)
    return BodyTrajectory(t_s=t, position_m=position, leg_angle_rad=ang)


@dataclass(frozen=True)
class SpeedFigures:
    """Distance and average speed of one robot's run."""

    distance_m: float  # body travel over the whole record [m]
    duration_s: float  # length of the record [s]
    average_speed_m_s: float  # over whole cycles (over the whole record if < 1 cycle) [m/s]
    cycles: int  # whole leg cycles the average spans (0: whole record used)


def whole_cycle_speed(
    t_s: NDArray, position_m: NDArray, ref_angle_rad: NDArray, skip_cycles: int = 0
) -> SpeedFigures:
    """Average speed over whole cycles of the reference leg (multi-turn angle, (T,)).

    Cycle boundaries are the instants the reference leg passes its starting angle plus
    ``2 pi k``; the first ``skip_cycles`` cycles are left out of the average.
    """
    t = np.asarray(t_s, dtype=np.float64)
    x = np.asarray(position_m, dtype=np.float64)
    ref = np.maximum.accumulate(np.asarray(ref_angle_rad, dtype=np.float64))
    distance = float(x[-1] - x[0])
    duration = float(t[-1] - t[0])
    turns = int(np.floor((ref[-1] - ref[0]) / TWO_PI + 1e-9))
    if turns - skip_cycles >= 1:
        # first instant the (monotone) envelope reaches each boundary angle
        bounds = ref[0] + TWO_PI * np.array([skip_cycles, turns], dtype=np.float64)
        tb = np.array([_first_reach(t, ref, b) for b in bounds])
        xb = np.interp(tb, t, x)
        avg = float((xb[1] - xb[0]) / (tb[1] - tb[0]))
        return SpeedFigures(distance, duration, avg, turns - skip_cycles)
    avg = distance / duration if duration > 0 else 0.0
    return SpeedFigures(distance, duration, avg, 0)


def _first_reach(t: NDArray, env: NDArray, level: float) -> float:
    """First time [s] a non-decreasing sampled signal reaches ``level`` (linear in between)."""
    i = int(np.searchsorted(env, level - 1e-12, side="left"))
    if i <= 0:
        return float(t[0])
    i = min(i, len(t) - 1)
    span = env[i] - env[i - 1]
    frac = 1.0 if span <= 0.0 else min(1.0, max(0.0, (level - env[i - 1]) / span))
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


# -- incremental form for the rig ---------------------------------------------------------------
class BodyIntegrator:
    """Stateful body integrator for N robots, advanced one sample (e.g. one tick) at a time.

    ``update(t_s, leg_angle_rad (N, L), leg_velocity_rad_s (N, L) | None)`` returns the body
    position (N,) [m]. After each update ``solid`` (N, L) tells which legs stand on solidified
    ground and ``load_share`` (N, L) the fraction of W each carries (1, or 1/2 while both
    tripods are in their slow phase); both feed :func:`host_tools.plant.load.load_torque`.
    """

    def __init__(
        self,
        n_robots: int,
        theta_s: ArrayLike,
        theta_0: ArrayLike,
        duty: ArrayLike,
        law: ForceLaw = ANISOTROPIC,
        fast_phase_walks: bool = False,
        n_legs: int = 6,
        overlap_rule: str = "linear",
    ) -> None:
        tripod_masks(n_legs)  # validates n_legs
        overlap_weight(0.5, overlap_rule)  # validates the rule
        self.overlap_rule = overlap_rule
        self.n_robots = int(n_robots)
        self.n_legs = n_legs
        self.law = law
        self.fast_phase_walks = fast_phase_walks
        self.theta_s = np.zeros(self.n_robots)
        self.theta_0 = np.zeros(self.n_robots)
        self.duty = np.full(self.n_robots, 0.5)
        self.set_gait(theta_s, theta_0, duty)
        self.position_m = np.zeros(self.n_robots)
        self.solid = np.zeros((self.n_robots, n_legs), dtype=bool)
        self.load_share = np.ones((self.n_robots, n_legs))
        self._t: float | None = None
        self._angle = np.zeros((self.n_robots, n_legs))
        self._velocity: NDArray | None = None

    def set_gait(
        self,
        theta_s: ArrayLike,
        theta_0: ArrayLike,
        duty: ArrayLike,
        robots: ArrayLike | None = None,
    ) -> None:
        """Set the gait (scalars or (N,)) of all robots, or of the robots indexed by ``robots``."""
        sel = slice(None) if robots is None else np.asarray(robots)
        ts = np.asarray(theta_s, dtype=np.float64)
        t0 = np.asarray(theta_0, dtype=np.float64)
        if np.any(~np.isfinite(ts)) or np.any((ts < 0.0) | (ts > 2.0 * np.pi)):
            raise ValueError("theta_s must be in [0, 2 pi] rad")
        if np.any(~np.isfinite(t0)) or np.any(np.abs(t0) + 0.5 * ts > np.pi + 1e-12):
            raise ValueError("the slow phase theta_0 -+ theta_s / 2 must lie in [-pi, pi] rad")
        dc = np.asarray(duty, dtype=np.float64)
        if np.any(~np.isfinite(dc)) or np.any((dc <= 0.0) | (dc > 1.0)):
            raise ValueError("duty must be in (0, 1]")
        self.theta_s[sel] = ts
        self.theta_0[sel] = t0
        self.duty[sel] = dc

    def reset(self, position_m: ArrayLike = 0.0) -> None:
        """Forget the previous sample and set the body position [m]."""
        self.position_m[:] = position_m
        self._t = None
        self._velocity = None
        self.solid[:] = False
        self.load_share[:] = 1.0

    def update(
        self,
        t_s: float,
        leg_angle_rad: ArrayLike,
        leg_velocity_rad_s: ArrayLike | None = None,
    ) -> NDArray:
        """Advance to time ``t_s`` [s] with leg angles (N, L) [rad], multi-turn or wrapped.

        With velocities (N, L) [rad/s], their mean over the interval sets ``W`` and picks the
        2 pi branch of a wrapped angle's change; without, the change of angle does.
        Returns the body position (N,) [m].
        """
        angle = np.asarray(leg_angle_rad, dtype=np.float64).reshape(self.n_robots, self.n_legs)
        vel = None
        if leg_velocity_rad_s is not None:
            vel = np.asarray(leg_velocity_rad_s, dtype=np.float64).reshape(angle.shape)
        if self._t is None:
            self._t, self._angle, self._velocity = float(t_s), angle.copy(), vel
            return self.position_m
        dt = float(t_s) - self._t
        if dt <= 0.0:
            raise ValueError(f"update times must increase (got dt = {dt} s)")
        omega = None
        if vel is not None:
            omega = vel if self._velocity is None else 0.5 * (vel + self._velocity)
            expected = omega * dt
        else:
            expected = np.zeros_like(angle)
        raw = angle - self._angle
        d_theta = raw - TWO_PI * np.round((raw - expected) / TWO_PI)
        theta_i = (self.theta_0 - 0.5 * self.theta_s)[:, None]
        theta_f = (self.theta_0 + 0.5 * self.theta_s)[:, None]
        adv, in_slow, solid = interval_step(
            self._angle,
            self._angle + d_theta,
            dt,
            theta_i,
            theta_f,
            self.law,
            self.fast_phase_walks,
            omega,
        )
        weight = overlap_weight(self.duty, self.overlap_rule)
        body, both = combine_tripods(adv, in_slow, self.n_legs, weight)
        self.position_m = self.position_m + body
        self.solid = solid
        self.load_share = np.where(both[:, None], 0.5, 1.0) * np.ones_like(angle)
        self._t, self._angle, self._velocity = float(t_s), angle.copy(), vel
        return self.position_m
