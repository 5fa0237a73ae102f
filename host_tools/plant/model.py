"""The paper's closed-form kinematic model of SandBot's speed (Li et al. 2010, Sec. 4).

For a gait ``{theta_s, theta_0, d_c}`` at cycle-averaged limb frequency ``omega``:

1. slow-phase limb speed ``omega_s = theta_s omega / (2 pi d_c)`` sets the acceleration
   ``a = R omega_s / dt`` and the required force ``W = m (g + a)``;
2. the rotary walking range ``[beta_i, beta_f]`` is where the leg is in the ground and
   ``F_p >= W`` -- and empty if ``omega_s`` exceeds the law's critical limb speed
   ``omega_fluid_rad_s`` (fluidised ground; :meth:`ForceLaw.solid_range`). Where no phase can
   rotary-walk the robot swims and the model predicts 0 (the paper measured ~1 cm/s there:
   thrust from slipping legs that the model neglects);
3. the slow-phase step is the overlap of the slow phase ``[theta_0 -+ theta_s / 2]`` with the
   range: ``s = R (sin psi_f - sin psi_i)``, ``psi_i = max(beta_i, theta_i)``,
   ``psi_f = min(beta_f, theta_f)``, or 0 without overlap;
4. the fast phase (speed ``omega_f``, the complement of the slow interval) adds its own step
   over its overlap with the range at ``omega_f`` (up to two pieces) -- only if
   ``omega_f <= omega_fluid_rad_s``, which never happens at the paper's 8 rad/s;
5. ``v = 2 s / T = s omega / pi``, times the tripod-overlap factor ``1 - (d_c - 0.5)`` for
   ``d_c > 0.5`` (2 s per period at ``d_c = 0.5`` falling linearly to s at ``d_c = 1``;
   switchable). With a walking fast phase the factor uses the fraction of the period the leg
   spends below the critical speed instead of ``d_c`` (1 when both phases are slow: factor 1/2).

Everything is vectorised: pass arrays of any broadcastable shape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from host_tools.plant.forces import ANISOTROPIC, ForceLaw

#: The paper's named gaits {theta_s [rad], theta_0 [rad], d_c [1]}.
GAITS: dict[str, tuple[float, float, float]] = {
    "hgk": (0.85, 0.13, 0.56),  # hard-ground kinematics
    "sgk": (1.10, -0.50, 0.45),  # soft-ground kinematics
    "opt": (1.5, -0.5, 0.55),  # optimum found on poppy seeds
}
#: How each variant is labelled wherever a model speed is printed (``paper`` switch).
VARIANT_LABEL = {
    False: "project's model (critical limb speed; either phase may step)",
    True: "model as published (only the slow phase steps; no critical limb speed)",
}
#: The paper's cycle-averaged limb frequency [rad/s].
OMEGA_RAD_S = 8.0
#: Speeds the paper measured on poppy seeds at omega = 8 rad/s [m/s] (OPT: ~20 % above SGK).
MEASURED_SPEED_M_S: dict[str, float] = {"hgk": 0.02, "sgk": 0.08, "opt": 0.096}

#: Gait domain the model accepts (the robot controller's limits in the paper; d_c in (0, 1]).
THETA_S_RANGE = (0.0, 2.0)  # [rad], closed
THETA_0_RANGE = (-2.0, 2.0)  # [rad], closed
DUTY_RANGE = (0.0, 1.0)  # [1], open below, closed above
OMEGA_RANGE = (0.0, 20.0)  # [rad/s], open below, closed above


def validate_gait(theta_s: float, theta_0: float, duty: float, omega: float) -> None:
    """Raise ``ValueError`` naming the allowed range if a gait value is outside the domain."""
    checks = [
        ("theta_s", theta_s, THETA_S_RANGE[0] <= theta_s <= THETA_S_RANGE[1], "[0, 2] rad"),
        ("theta_0", theta_0, THETA_0_RANGE[0] <= theta_0 <= THETA_0_RANGE[1], "[-2, 2] rad"),
        ("d_c", duty, DUTY_RANGE[0] < duty <= DUTY_RANGE[1], "(0, 1]"),
        ("omega", omega, OMEGA_RANGE[0] < omega <= OMEGA_RANGE[1], "(0, 20] rad/s"),
    ]
    for name, value, ok, allowed in checks:
        if not (math.isfinite(value) and ok):
            raise ValueError(f"{name} = {value!r} is out of range; allowed {allowed}")


def slow_phase_speed(theta_s: ArrayLike, duty: ArrayLike, omega: ArrayLike) -> NDArray:
    """omega_s = theta_s / (T d_c) = theta_s omega / (2 pi d_c) [rad/s]."""
    return np.asarray(theta_s) * np.asarray(omega) / (2.0 * np.pi * np.asarray(duty))


def fast_phase_speed(theta_s: ArrayLike, duty: ArrayLike, omega: ArrayLike) -> NDArray:
    """omega_f = (2 pi - theta_s) / (T (1 - d_c)) [rad/s] (inf at d_c = 1)."""
    with np.errstate(divide="ignore"):
        return (
            (2.0 * np.pi - np.asarray(theta_s))
            * np.asarray(omega)
            / (2.0 * np.pi * (1.0 - np.asarray(duty)))
        )


def overlap_factor(duty: ArrayLike) -> NDArray:
    """Tripod-overlap speed factor: 1 for d_c <= 0.5, linear to 1/2 at d_c = 1 [1]."""
    d = np.asarray(duty, dtype=np.float64)
    return np.where(d > 0.5, 1.0 - (d - 0.5), 1.0)


def theta_s_bound(duty: ArrayLike, omega: ArrayLike, law: ForceLaw = ANISOTROPIC) -> NDArray:
    """Slow-phase extent above which F_p can no longer reach W (the paper's bound) [rad].

    ``F_max >= m (g + R omega_s / dt)`` fails for ``theta_s >= (2 pi d_c dt / omega)
    (F_max / (m R) - g / R)``; for the anisotropic law ``F_max = 4 R k'``, which gives the
    paper's ``(2 pi d_c dt / omega)(4 k' / m - g / R)``. The critical limb speed gives a
    second bound, :func:`theta_s_fluid_bound`; the slow phase walks only below both.
    """
    per_omega_s = 2.0 * np.pi * np.asarray(duty) / np.asarray(omega)  # theta_s per omega_s
    omega_s_max = law.dt_s * (
        law.peak_force_n / (law.mass_kg * law.radius_m) - law.g_m_s2 / law.radius_m
    )
    return per_omega_s * omega_s_max


def theta_s_fluid_bound(duty: ArrayLike, omega: ArrayLike, law: ForceLaw = ANISOTROPIC) -> NDArray:
    """Slow-phase extent above which ``omega_s > omega_fluid`` (fluidised) [rad].

    ``theta_s = 2 pi d_c omega_fluid / omega``; at d_c = 0.5, omega = 8 it is 2.16 rad, just
    outside the controller's 0..2 rad.
    """
    return 2.0 * np.pi * np.asarray(duty) * law.omega_fluid_rad_s / np.asarray(omega)


def _fast_phase_step(
    beta_i: NDArray, beta_f: NDArray, theta_i: NDArray, theta_f: NDArray, radius_m: float
) -> NDArray:
    """Advance [m] over the fast phase's angles (the complement of [theta_i, theta_f] within
    [-pi, pi), which holds the whole slow phase in the model's domain) inside [beta_i, beta_f]:
    up to two pieces, below and above the slow interval."""
    lo_hi = np.minimum(beta_f, theta_i)
    hi_lo = np.maximum(beta_i, theta_f)
    below = np.where(lo_hi > beta_i, np.sin(lo_hi) - np.sin(beta_i), 0.0)
    above = np.where(beta_f > hi_lo, np.sin(beta_f) - np.sin(hi_lo), 0.0)
    return radius_m * (below + above)


@dataclass(frozen=True)
class Prediction:
    """The model's figures for one gait (or arrays of them). Units in the names; SI otherwise."""

    speed_m_s: NDArray  # average forward speed v
    step_m: NDArray  # step size s of one tripod per cycle (slow + fast phase)
    omega_s_rad_s: NDArray  # slow-phase limb speed
    required_force_n: NDArray  # W = m (g + a) in the slow phase
    beta_i_rad: NDArray  # slow-phase rotary walking range start (peak angle if none)
    beta_f_rad: NDArray  # slow-phase rotary walking range end
    theta_i_rad: NDArray  # slow phase start theta_0 - theta_s / 2
    theta_f_rad: NDArray  # slow phase end theta_0 + theta_s / 2
    psi_i_rad: NDArray  # overlap start (meaningful where slow_step > 0)
    psi_f_rad: NDArray  # overlap end
    swimming: NDArray  # bool: neither phase can rotary-walk (F_p < W or fluidised)
    factor: NDArray  # tripod-overlap factor applied to v
    slow_step_m: NDArray  # step over the slow phase
    slow_walks: NDArray  # bool: the slow phase can rotary-walk (F_p reaches W, not fluidised)
    slow_fluidised: NDArray  # bool: omega_s > omega_fluid
    omega_f_rad_s: NDArray  # fast-phase limb speed
    fast_step_m: NDArray  # step over the fast phase (0 unless omega_f <= omega_fluid)
    fast_walks: NDArray  # bool: the fast phase can rotary-walk


def predict(
    theta_s: ArrayLike,
    theta_0: ArrayLike,
    duty: ArrayLike,
    omega: ArrayLike = OMEGA_RAD_S,
    law: ForceLaw = ANISOTROPIC,
    overlap: bool = True,
    paper: bool = False,
) -> Prediction:
    """Evaluate the closed-form model; all arguments broadcast together. No validation.

    ``paper=True`` is the model as published: only the slow phase can step and there is no
    critical limb speed (the slow phase walks wherever the penetration force reaches W).
    The default is the project's model (steps 2 and 4 of the module doc), which the plant
    follows.
    """
    ts = np.asarray(theta_s, dtype=np.float64)
    t0 = np.asarray(theta_0, dtype=np.float64)
    dc = np.asarray(duty, dtype=np.float64)
    om = np.asarray(omega, dtype=np.float64)
    omega_s = slow_phase_speed(ts, dc, om)
    w = law.required_force(omega_s)
    if paper:
        beta_i, beta_f, walks = law.rotary_range(w)
    else:
        beta_i, beta_f, walks = law.solid_range(omega_s)
    theta_i = t0 - 0.5 * ts
    theta_f = t0 + 0.5 * ts
    psi_i = np.maximum(beta_i, theta_i)
    psi_f = np.minimum(beta_f, theta_f)
    slow_step = np.where(
        walks & (psi_f > psi_i), law.radius_m * (np.sin(psi_f) - np.sin(psi_i)), 0.0
    )
    omega_f = fast_phase_speed(ts, dc, om)
    fbeta_i, fbeta_f, fast_walks = law.solid_range(np.where(dc < 1.0, omega_f, np.inf))
    fast_walks = fast_walks & (dc < 1.0) & (not paper)
    fast_step = np.where(
        fast_walks, _fast_phase_step(fbeta_i, fbeta_f, theta_i, theta_f, law.radius_m), 0.0
    )
    step = slow_step + fast_step
    # fraction of the period below the critical speed: d_c for the paper's gaits
    slow_duty = np.where(walks, dc, 0.0) + np.where(fast_walks, 1.0 - dc, 0.0)
    slow_duty = np.where(walks | fast_walks, slow_duty, dc)
    factor = overlap_factor(slow_duty) if overlap else np.ones_like(slow_duty)
    speed = step * om / np.pi * factor
    return Prediction(
        speed_m_s=speed,
        step_m=step,
        omega_s_rad_s=omega_s,
        required_force_n=w,
        beta_i_rad=beta_i,
        beta_f_rad=beta_f,
        theta_i_rad=theta_i,
        theta_f_rad=theta_f,
        psi_i_rad=psi_i,
        psi_f_rad=psi_f,
        swimming=~(walks | fast_walks),
        factor=np.broadcast_to(factor, speed.shape),
        slow_step_m=slow_step,
        slow_walks=walks,
        slow_fluidised=law.fluidised(omega_s),
        omega_f_rad_s=omega_f,
        fast_step_m=fast_step,
        fast_walks=fast_walks,
    )


def speed(
    theta_s: ArrayLike,
    theta_0: ArrayLike,
    duty: ArrayLike,
    omega: ArrayLike = OMEGA_RAD_S,
    law: ForceLaw = ANISOTROPIC,
    overlap: bool = True,
    paper: bool = False,
) -> NDArray:
    """Average forward speed v(theta_s, theta_0, d_c, omega) [m/s]; broadcasts (``paper``:
    the model as published, see :func:`predict`)."""
    return predict(theta_s, theta_0, duty, omega, law, overlap, paper).speed_m_s


@dataclass(frozen=True)
class Landscape:
    """Speed over a (theta_s, theta_0) grid at fixed d_c and omega."""

    theta_s_rad: NDArray  # (n_s,)
    theta_0_rad: NDArray  # (n_0,)
    speed_m_s: NDArray  # (n_s, n_0)
    duty: float
    omega_rad_s: float

    def peak(self) -> tuple[float, float, float]:
        """(theta_s [rad], theta_0 [rad], speed [m/s]) of the largest speed on the grid."""
        i, j = np.unravel_index(int(np.argmax(self.speed_m_s)), self.speed_m_s.shape)
        return float(self.theta_s_rad[i]), float(self.theta_0_rad[j]), float(self.speed_m_s[i, j])


def landscape(
    duty: float = 0.5,
    omega: float = OMEGA_RAD_S,
    law: ForceLaw = ANISOTROPIC,
    overlap: bool = True,
    n_theta_s: int = 401,
    n_theta_0: int = 801,
    paper: bool = False,
) -> Landscape:
    """Speed landscape over theta_s in [0, 2] and theta_0 in [-2, 2] (Fig. 3b / 5c)."""
    ts = np.linspace(THETA_S_RANGE[0], THETA_S_RANGE[1], n_theta_s)
    t0 = np.linspace(THETA_0_RANGE[0], THETA_0_RANGE[1], n_theta_0)
    v = speed(ts[:, None], t0[None, :], duty, omega, law, overlap, paper)
    return Landscape(ts, t0, v, float(duty), float(omega))
