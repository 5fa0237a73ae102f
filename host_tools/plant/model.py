"""The paper's closed-form kinematic model of SandBot's speed (Li et al. 2010, Sec. 4).

For a gait ``{theta_s, theta_0, d_c}`` at cycle-averaged limb frequency ``omega``:

1. slow-phase limb speed ``omega_s = theta_s omega / (2 pi d_c)`` sets the acceleration
   ``a = R omega_s / dt`` and the required force ``W = m (g + a)``;
2. the rotary walking range ``[beta_i, beta_f]`` is where the leg is in the ground and
   ``F_p >= W`` (:meth:`ForceLaw.rotary_range`); if ``F_p`` never reaches ``W`` the robot swims
   and the model predicts 0 (the paper measured ~1 cm/s there: thrust from slipping legs that
   the model neglects);
3. the step is the overlap of the slow phase ``[theta_0 -+ theta_s / 2]`` with the range:
   ``s = R (sin psi_f - sin psi_i)``, ``psi_i = max(beta_i, theta_i)``,
   ``psi_f = min(beta_f, theta_f)``, or 0 without overlap;
4. ``v = 2 s / T = s omega / pi``, times the tripod-overlap factor ``1 - (d_c - 0.5)`` for
   ``d_c > 0.5`` (2 s per period at ``d_c = 0.5`` falling linearly to s at ``d_c = 1``;
   switchable).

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
    """Slow-phase extent above which rotary walking is impossible [rad].

    ``F_max >= m (g + R omega_s / dt)`` fails for ``theta_s >= (2 pi d_c dt / omega)
    (F_max / (m R) - g / R)``; for the anisotropic law ``F_max = 4 R k'``, which gives the
    paper's ``(2 pi d_c dt / omega)(4 k' / m - g / R)``.
    """
    per_omega_s = 2.0 * np.pi * np.asarray(duty) / np.asarray(omega)  # theta_s per omega_s
    omega_s_max = law.dt_s * (
        law.peak_force_n / (law.mass_kg * law.radius_m) - law.g_m_s2 / law.radius_m
    )
    return per_omega_s * omega_s_max


@dataclass(frozen=True)
class Prediction:
    """The model's figures for one gait (or arrays of them). Units in the names; SI otherwise."""

    speed_m_s: NDArray  # average forward speed v
    step_m: NDArray  # step size s of one tripod
    omega_s_rad_s: NDArray  # slow-phase limb speed
    required_force_n: NDArray  # W = m (g + a)
    beta_i_rad: NDArray  # rotary walking range start (peak angle if swimming)
    beta_f_rad: NDArray  # rotary walking range end
    theta_i_rad: NDArray  # slow phase start theta_0 - theta_s / 2
    theta_f_rad: NDArray  # slow phase end theta_0 + theta_s / 2
    psi_i_rad: NDArray  # overlap start (meaningful where step > 0)
    psi_f_rad: NDArray  # overlap end
    swimming: NDArray  # bool: F_p never reaches W
    factor: NDArray  # tripod-overlap factor applied to v


def predict(
    theta_s: ArrayLike,
    theta_0: ArrayLike,
    duty: ArrayLike,
    omega: ArrayLike = OMEGA_RAD_S,
    law: ForceLaw = ANISOTROPIC,
    overlap: bool = True,
) -> Prediction:
    """Evaluate the closed-form model; all arguments broadcast together. No validation."""
    ts = np.asarray(theta_s, dtype=np.float64)
    t0 = np.asarray(theta_0, dtype=np.float64)
    dc = np.asarray(duty, dtype=np.float64)
    om = np.asarray(omega, dtype=np.float64)
    omega_s = slow_phase_speed(ts, dc, om)
    w = law.required_force(omega_s)
    beta_i, beta_f, walks = law.rotary_range(w)
    theta_i = t0 - 0.5 * ts
    theta_f = t0 + 0.5 * ts
    psi_i = np.maximum(beta_i, theta_i)
    psi_f = np.minimum(beta_f, theta_f)
    step = np.where(walks & (psi_f > psi_i), law.radius_m * (np.sin(psi_f) - np.sin(psi_i)), 0.0)
    factor = overlap_factor(dc) if overlap else np.ones_like(dc)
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
        swimming=~walks,
        factor=np.broadcast_to(factor, speed.shape),
    )


def speed(
    theta_s: ArrayLike,
    theta_0: ArrayLike,
    duty: ArrayLike,
    omega: ArrayLike = OMEGA_RAD_S,
    law: ForceLaw = ANISOTROPIC,
    overlap: bool = True,
) -> NDArray:
    """Average forward speed v(theta_s, theta_0, d_c, omega) [m/s]; broadcasts."""
    return predict(theta_s, theta_0, duty, omega, law, overlap).speed_m_s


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
) -> Landscape:
    """Speed landscape over theta_s in [0, 2] and theta_0 in [-2, 2] (Fig. 3b / 5c)."""
    ts = np.linspace(THETA_S_RANGE[0], THETA_S_RANGE[1], n_theta_s)
    t0 = np.linspace(THETA_0_RANGE[0], THETA_0_RANGE[1], n_theta_0)
    v = speed(ts[:, None], t0[None, :], duty, omega, law, overlap)
    return Landscape(ts, t0, v, float(duty), float(omega))
