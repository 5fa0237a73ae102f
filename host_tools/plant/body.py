"""Time-domain body integrator: the body's forward position from both tripods' leg angles.

The same physics as the closed-form model (:mod:`host_tools.plant.model`), applied at each
instant instead of once per cycle, from the leg angles alone -- the plant does not know the
gait (the choices are argued in ``docs/physics-choices.md``):

* Per leg, over each sample interval, the leg speed ``omega = d theta / dt`` (or the mean
  measured velocity) decides the state of the grains under it. The ground is solid (the leg
  rotary-walks) where the leg is in the ground, ``|omega| <= omega_fluid`` (the law's critical
  limb speed) and ``F_p(theta) >= W = m (g + R |omega| / dt_law)``
  (:meth:`ForceLaw.solid_range`). Elsewhere it is fluidised and the leg gives no advance
  (swimming thrust is neglected, as in the model).
* A rotary-walking leg turns about its centre of curvature, so the body advances at
  ``R cos(theta) d theta / dt``; over a solid stretch ``[th1, th2]`` that is
  ``R (sin th2 - sin th1)``. Because the angle is piecewise linear between samples and the
  solid set is one interval for constant ``omega``, each interval's advance is exact.
* A tripod's advance is the mean of its legs' advances (its legs carry the body together). A
  tripod is *slow* over an interval when the majority of its legs turn no faster than
  ``omega_fluid``.
* Overlap rule: while both tripods are slow, the body advances at the mean of the two
  tripods' rates (``overlap_rule="mean"``, default); otherwise at their sum.
  ``overlap_rule="sum"`` always sums (the counterpart of the model's ``overlap=False``).

Legs follow ``docs/ARCHITECTURE.md``: tripod A = {0, 3, 4}, tripod B = {1, 2, 5}. Two-column
input (one representative leg per tripod: column 0 = A, column 1 = B) is also accepted.
Ideal clock-following legs for tests and figures are in :mod:`host_tools.plant.ideal`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from host_tools.plant.forces import ANISOTROPIC, ForceLaw

TRIPOD_A = (0, 3, 4)
TRIPOD_B = (1, 2, 5)
TWO_PI = 2.0 * np.pi
OVERLAP_RULES = ("mean", "sum")
ANGLE_EPS = 1e-12  # [rad] smallest solid stretch counted (round-off guard)


def check_overlap_rule(rule: str) -> str:
    """The rule, or ``ValueError`` naming the allowed values."""
    if rule not in OVERLAP_RULES:
        raise ValueError(f"overlap_rule must be one of {OVERLAP_RULES}, got {rule!r}")
    return rule


def tripod_masks(n_legs: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Boolean masks (n_legs,) of tripod A and B for 6 legs or 2 tripod columns."""
    if n_legs == 6:
        a = np.zeros(6, dtype=bool)
        a[list(TRIPOD_A)] = True
        return a, ~a
    if n_legs == 2:
        return np.array([True, False]), np.array([False, True])
    raise ValueError(f"leg angle arrays need 6 legs or 2 tripod columns, got {n_legs}")


# -- the per-interval kernel -----------------------------------------------------------------
def _wrap(theta: NDArray) -> NDArray:
    return (theta + np.pi) % TWO_PI - np.pi


def interval_step(
    theta_a: NDArray,
    theta_b: NDArray,
    dt_s: NDArray | float,
    law: ForceLaw,
    omega_rad_s: NDArray | None = None,
) -> tuple[NDArray, NDArray, NDArray]:
    """Exact per-leg advance over the intervals ``[theta_a, theta_b]`` (any broadcast shape).

    ``omega_rad_s`` overrides the interval's speed ``(theta_b - theta_a) / dt`` [rad/s] when
    judging the grains. Returns ``(advance_m, slow, solid_end)``: the forward advance the leg
    alone would give [m], whether the leg turns no faster than the critical speed, and
    whether the ground under it is solid at ``theta_b``.
    """
    d_theta = theta_b - theta_a
    omega = d_theta / dt_s if omega_rad_s is None else omega_rad_s
    lo, hi, ok = law.solid_range(omega)
    start = np.minimum(theta_a, theta_b)
    shift = TWO_PI * np.floor((start + np.pi) / TWO_PI)
    a_w = start - shift  # in [-pi, pi)
    b_w = a_w + np.abs(d_theta)
    advance = np.zeros(np.broadcast(a_w, lo).shape)
    for k in (0.0, TWO_PI):  # an interval that crosses +pi meets the next turn's interval
        low = np.maximum(a_w, lo + k)
        high = np.minimum(b_w, hi + k)
        # overlaps below ANGLE_EPS are wrap round-off at a boundary, not a step
        advance += np.where(ok & (high > low + ANGLE_EPS), np.sin(high) - np.sin(low), 0.0)
    advance *= law.radius_m * np.sign(d_theta)
    slow = ~law.fluidised(omega)
    end = _wrap(theta_b)
    solid_end = ok & (end >= lo) & (end <= hi)
    return advance, np.broadcast_to(slow, advance.shape).copy(), solid_end


def combine_tripods(
    advance: NDArray, slow: NDArray, n_legs: int, overlap_rule: str = "mean"
) -> tuple[NDArray, NDArray]:
    """Body advance [m] from per-leg advances (..., L) and the overlap rule.

    ``slow`` (..., L) marks legs at or below the critical speed; a tripod is slow when the
    majority of its legs are. Returns ``(body_advance (...), both_slow (...))``.
    """
    mask_a, mask_b = tripod_masks(n_legs)
    adv_a = advance[..., mask_a].mean(axis=-1)
    adv_b = advance[..., mask_b].mean(axis=-1)
    slow_a = slow[..., mask_a].mean(axis=-1) > 0.5  # majority of the tripod's legs
    slow_b = slow[..., mask_b].mean(axis=-1) > 0.5
    both = slow_a & slow_b
    total = adv_a + adv_b
    if check_overlap_rule(overlap_rule) == "mean":
        return np.where(both, 0.5 * total, total), both
    return total, both


def load_shares(solid: NDArray, n_legs: int) -> NDArray:
    """Fraction of W each leg carries (..., L): 1/2 while both tripods have a solid leg, else 1."""
    mask_a, mask_b = tripod_masks(n_legs)
    both = np.any(solid[..., mask_a], axis=-1) & np.any(solid[..., mask_b], axis=-1)
    return np.where(np.expand_dims(both, -1), 0.5, 1.0) * np.ones(solid.shape)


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
    *,
    law: ForceLaw = ANISOTROPIC,
    max_step_s: float | None = 1e-3,
    overlap_rule: str = "mean",
    leg_velocity_rad_s: ArrayLike | None = None,
) -> BodyTrajectory:
    """Integrate the body's forward position from multi-turn leg angles.

    ``t_s`` (T,) increasing [s]; ``leg_angle_rad`` (T, L) or (N, T, L) [rad] with L = 6 legs or
    2 tripod columns. Intervals longer than ``max_step_s`` [s] are refined by linear
    interpolation (``None``: use the samples as they are). With measured
    ``leg_velocity_rad_s`` [rad/s] (same shape as the angles), the mean of an interval's two
    end velocities judges the grains instead of the angle change over the interval.
    """
    check_overlap_rule(overlap_rule)
    t = np.asarray(t_s, dtype=np.float64)
    ang = np.asarray(leg_angle_rad, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or ang.ndim not in (2, 3) or ang.shape[-2] != t.size:
        raise ValueError("need t_s (T,) with T >= 2 and leg angles (T, L) or (N, T, L)")
    if np.any(np.diff(t) <= 0.0):
        raise ValueError("sample times must be strictly increasing")
    vel = None if leg_velocity_rad_s is None else np.asarray(leg_velocity_rad_s, np.float64)
    if vel is not None and vel.shape != ang.shape:
        raise ValueError("leg_velocity_rad_s must have the shape of leg_angle_rad")
    if max_step_s is not None:
        t_given = t
        t, ang = refine(t_given, ang, max_step_s)
        if vel is not None:
            _, vel = refine(t_given, vel, max_step_s)
    adv, slow, _ = interval_step(
        ang[..., :-1, :],
        ang[..., 1:, :],
        np.diff(t)[:, None],
        law,
        None if vel is None else 0.5 * (vel[..., :-1, :] + vel[..., 1:, :]),
    )
    body, _ = combine_tripods(adv, slow, ang.shape[-1], overlap_rule)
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
    ground, ``slow`` (N, L) which legs turn no faster than the critical speed, and
    ``load_share`` (N, L) the fraction of W each carries (1, or 1/2 while both tripods have a
    solid leg); ``solid`` and ``load_share`` feed :func:`host_tools.plant.load.load_torque`.
    No gait input: the grains are judged from the legs' motion alone.
    """

    def __init__(
        self,
        n_robots: int,
        *,
        law: ForceLaw = ANISOTROPIC,
        n_legs: int = 6,
        overlap_rule: str = "mean",
    ) -> None:
        tripod_masks(n_legs)  # validates n_legs
        self.overlap_rule = check_overlap_rule(overlap_rule)
        if int(n_robots) < 1:
            raise ValueError(f"n_robots must be >= 1, got {n_robots!r}")
        self.n_robots = int(n_robots)
        self.n_legs = n_legs
        self.law = law
        self.position_m = np.zeros(self.n_robots)
        self.solid = np.zeros((self.n_robots, n_legs), dtype=bool)
        self.slow = np.ones((self.n_robots, n_legs), dtype=bool)
        self.load_share = np.ones((self.n_robots, n_legs))
        self._t: float | None = None
        self._angle = np.zeros((self.n_robots, n_legs))
        self._velocity: NDArray | None = None

    def reset(self, position_m: ArrayLike = 0.0) -> None:
        """Forget the previous sample and set the body position [m]."""
        self.position_m[:] = position_m
        self._t = None
        self._velocity = None
        self.solid[:] = False
        self.slow[:] = True
        self.load_share[:] = 1.0

    def update(
        self,
        t_s: float,
        leg_angle_rad: ArrayLike,
        leg_velocity_rad_s: ArrayLike | None = None,
    ) -> NDArray:
        """Advance to time ``t_s`` [s] with leg angles (N, L) [rad], multi-turn or wrapped.

        With velocities (N, L) [rad/s], their mean over the interval judges the grains and
        picks the 2 pi branch of a wrapped angle's change; without, the change of angle does.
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
        adv, slow, solid = interval_step(self._angle, self._angle + d_theta, dt, self.law, omega)
        body, _ = combine_tripods(adv, slow, self.n_legs, self.overlap_rule)
        self.position_m = self.position_m + body
        self.solid = solid
        self.slow = slow
        self.load_share = load_shares(solid, self.n_legs)
        self._t, self._angle, self._velocity = float(t_s), angle.copy(), vel
        return self.position_m
