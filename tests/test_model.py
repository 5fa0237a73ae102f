"""The closed-form kinematic model: step, speed, overlap correction, swimming, theta_s bound."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from host_tools.plant import model
from host_tools.plant.forces import ANISOTROPIC, ISOTROPIC, make_law

R = 0.0355


def test_named_gaits_and_omega() -> None:
    assert model.GAITS == {
        "hgk": (0.85, 0.13, 0.56),
        "sgk": (1.10, -0.50, 0.45),
        "opt": (1.5, -0.5, 0.55),
    }
    assert model.OMEGA_RAD_S == 8.0


def test_slow_and_fast_phase_speeds() -> None:
    ts, dc, om = 1.1, 0.45, 8.0
    period = 2 * math.pi / om
    assert model.slow_phase_speed(ts, dc, om) == pytest.approx(ts / (period * dc))
    assert model.fast_phase_speed(ts, dc, om) == pytest.approx(
        (2 * math.pi - ts) / (period * (1 - dc))
    )


def test_step_is_the_overlap_of_slow_phase_and_rotary_range() -> None:
    # SGK: slow phase [-1.05, 0.05]; check against an independent evaluation of each stage
    ts, t0, dc = model.GAITS["sgk"]
    omega_s = ts * 8.0 / (2 * math.pi * dc)
    w = (2.3 / 3) * (9.81 + R * omega_s / 0.4)
    c = w / (2 * R * 65.0) - 1.0
    half = math.acos(c) / 0.8
    beta_i, beta_f = max(-0.75 - half, -math.acos(0.025 / (2 * R))), -0.75 + half
    psi_i, psi_f = max(beta_i, t0 - ts / 2), min(beta_f, t0 + ts / 2)
    s = R * (math.sin(psi_f) - math.sin(psi_i))
    p = model.predict(ts, t0, dc)
    assert float(p.step_m) == pytest.approx(s, rel=1e-12)
    assert float(p.speed_m_s) == pytest.approx(s * 8.0 / math.pi, rel=1e-12)
    assert float(p.beta_i_rad) == pytest.approx(beta_i) and float(p.beta_f_rad) == pytest.approx(
        beta_f
    )
    assert float(p.required_force_n) == pytest.approx(w)


def test_no_overlap_gives_zero_step() -> None:
    p = model.predict(0.4, 1.8, 0.5)  # slow phase [1.6, 2.0] is out of the ground
    assert float(p.step_m) == 0.0 and float(p.speed_m_s) == 0.0 and not bool(p.swimming)


def test_overlap_correction_is_linear_above_half_duty_and_switchable() -> None:
    assert model.overlap_factor(np.array([0.1, 0.5, 0.75, 1.0])).tolist() == [1.0, 1.0, 0.75, 0.5]
    ts, t0 = 1.5, -0.5
    for dc in (0.6, 0.8, 1.0):
        v_off = float(model.speed(ts, t0, dc, overlap=False))
        v_on = float(model.speed(ts, t0, dc))
        assert v_on == pytest.approx(v_off * (1.0 - (dc - 0.5)))
    assert float(model.speed(ts, t0, 0.45)) == float(model.speed(ts, t0, 0.45, overlap=False))


def test_swimming_predicts_zero() -> None:
    p = model.predict(1.5, -0.5, 0.05)  # omega_s ~ 38 rad/s: F_p never reaches W
    assert bool(p.swimming) and float(p.speed_m_s) == 0.0
    assert float(p.required_force_n) > ANISOTROPIC.peak_force_n


@pytest.mark.parametrize("law", [ANISOTROPIC, ISOTROPIC, make_law("aniso", k_n_m=80.0)])
@pytest.mark.parametrize("dc, omega", [(0.05, 8.0), (0.1, 8.0), (0.2, 12.0), (0.5, 20.0)])
def test_theta_s_bound_is_where_the_rotary_range_vanishes(law, dc: float, omega: float) -> None:
    # the paper's force bound alone: lift the critical speed out of the way
    law = dataclasses.replace(law, omega_fluid_rad_s=1e3)
    bound = float(model.theta_s_bound(dc, omega, law))
    below = model.predict(bound * (1 - 1e-6), law.peak_angle_rad, dc, omega, law)
    above = model.predict(bound * (1 + 1e-6), law.peak_angle_rad, dc, omega, law)
    assert bool(below.slow_walks) and not bool(above.slow_walks)
    # the range shrinks to nothing as theta_s approaches the bound
    assert float(below.beta_f_rad - below.beta_i_rad) < 0.05


@pytest.mark.parametrize("dc, omega", [(0.05, 8.0), (0.3, 8.0), (0.5, 8.0), (0.5, 20.0)])
def test_slow_phase_walks_only_below_both_bounds(dc: float, omega: float) -> None:
    fluid = float(model.theta_s_fluid_bound(dc, omega))
    assert fluid == pytest.approx(2 * math.pi * dc * 5.5 / omega)
    limit = min(fluid, float(model.theta_s_bound(dc, omega)))
    below = model.predict(limit * (1 - 1e-6), -0.75, dc, omega)
    above = model.predict(limit * (1 + 1e-6), -0.75, dc, omega)
    assert bool(below.slow_walks) and not bool(above.slow_walks)
    assert bool(above.slow_fluidised) == (fluid < float(model.theta_s_bound(dc, omega)))


def test_critical_speed_numbers_of_the_papers_landscape() -> None:
    """At omega = 8 every slow phase of the d_c = 0.5 landscape walks-capable and no fast phase
    of a gait with theta_s <= 2, d_c >= 0.05 does, so the cutoff leaves the landscape alone."""
    assert float(model.slow_phase_speed(2.0, 0.5, 8.0)) == pytest.approx(16 / (2 * math.pi * 0.5))
    assert float(model.slow_phase_speed(2.0, 0.5, 8.0)) < 5.5
    ts = np.linspace(0.0, 2.0, 201)[:, None]
    dc = np.linspace(0.05, 0.95, 181)[None, :]
    omega_f = model.fast_phase_speed(ts, dc, 8.0)
    assert omega_f.min() == pytest.approx((2 * math.pi - 2) * 8 / (2 * math.pi * 0.95))
    assert omega_f.min() > 5.7 > 5.5
    assert not model.predict(ts, 0.0, dc).fast_walks.any()
    no_cut = dataclasses.replace(ANISOTROPIC, omega_fluid_rad_s=1e3)
    land = model.landscape()
    # the slow phase alone, without any cutoff, gives the very same landscape
    v_pure = model.predict(land.theta_s_rad[:, None], land.theta_0_rad[None, :], 0.5, law=no_cut)
    np.testing.assert_array_equal(land.speed_m_s, v_pure.slow_step_m * 8.0 / math.pi)


def test_fast_phase_steps_when_slower_than_the_critical_speed() -> None:
    # omega = 3: omega_s = 0.95, omega_f = 5.05 rad/s, both below 5.5: both phases walk
    p = model.predict(1.0, 0.0, 0.5, 3.0)
    assert bool(p.slow_walks) and bool(p.fast_walks)
    bi, bf, _ = ANISOTROPIC.solid_range(float(p.omega_f_rad_s))
    # the fast phase covers [0.5, 2 pi - 0.5]: the range below -0.5 only
    expect = R * (math.sin(-0.5) - math.sin(float(bi)))
    assert float(bf) < 0.5 and float(p.fast_step_m) == pytest.approx(expect)
    assert float(p.step_m) == pytest.approx(float(p.slow_step_m) + expect)
    assert float(p.factor) == 0.5  # always slow: both tripods always share the body
    assert not bool(model.predict(1.0, 0.0, 0.5, 8.0).fast_walks)


def test_fast_phase_step_in_two_pieces() -> None:
    # a slow phase inside the range leaves range on both sides for the fast phase
    p = model.predict(0.2, -0.5, 0.9, 1.0)  # omega_f = (2 pi - 0.2) / (2 pi 0.1): 9.7 rad/s
    assert not bool(p.fast_walks)
    law = dataclasses.replace(ANISOTROPIC, omega_fluid_rad_s=12.0)
    p = model.predict(0.2, -0.5, 0.9, 1.0, law)
    bi, bf, _ = law.solid_range(float(p.omega_f_rad_s))
    expect = R * (math.sin(-0.6) - math.sin(float(bi)) + math.sin(float(bf)) - math.sin(-0.4))
    assert float(p.fast_step_m) == pytest.approx(expect)


def test_plant_and_model_agree_when_the_fast_phase_walks() -> None:
    from host_tools.plant import ideal

    for ts, t0, dc in ((1.0, 0.0, 0.5), (1.5, -0.5, 0.4)):
        v_cf = float(model.speed(ts, t0, dc, 3.0))
        assert bool(model.predict(ts, t0, dc, 3.0).fast_walks)
        v_td = ideal.ideal_speed(ts, t0, dc, 3.0)
        assert v_td == pytest.approx(v_cf, rel=0.03)


def test_theta_s_bound_matches_the_papers_formula_for_the_anisotropic_law() -> None:
    dc, om, dt, k, m, g = 0.3, 8.0, 0.4, 65.0, 2.3 / 3, 9.81
    paper = (2 * math.pi * dc * dt / om) * (4 * k / m - g / R)
    assert float(model.theta_s_bound(dc, om)) == pytest.approx(paper, rel=1e-12)


def test_vectorised_landscape_equals_pointwise_evaluation() -> None:
    land = model.landscape()
    assert land.speed_m_s.shape == (401, 801)
    rng = np.random.default_rng(3)
    for _ in range(20):
        i, j = rng.integers(401), rng.integers(801)
        v = float(model.speed(float(land.theta_s_rad[i]), float(land.theta_0_rad[j]), 0.5))
        assert land.speed_m_s[i, j] == v


def test_speed_scales_with_law_and_omega_sensibly() -> None:
    ts, t0, dc = model.GAITS["sgk"]
    stronger = make_law("aniso", k_n_m=80.0)
    assert model.speed(ts, t0, dc, law=stronger) >= model.speed(ts, t0, dc)
    # faster limbs: larger a, narrower rotary range, a shorter step where the range binds
    fast_ok = make_law("aniso", omega_fluid_rad_s=20.0)
    s8 = float(model.predict(1.5, 0.0, 0.5, omega=8.0, law=fast_ok).step_m)
    s20 = float(model.predict(1.5, 0.0, 0.5, omega=20.0, law=fast_ok).step_m)
    assert 0.0 < s20 < s8
    assert not bool(model.predict(1.5, -0.75, 0.1, omega=20.0, law=fast_ok).slow_walks)
    # with the default critical speed, omega_s = 9.5 rad/s fluidises the ground
    p20 = model.predict(1.5, 0.0, 0.5, omega=20.0)
    assert bool(p20.swimming) and bool(p20.slow_fluidised) and float(p20.speed_m_s) == 0.0


@pytest.mark.parametrize(
    "args, match",
    [
        ((2.1, 0.0, 0.5, 8.0), r"theta_s .* allowed \[0, 2\] rad"),
        ((1.0, -2.5, 0.5, 8.0), r"theta_0 .* allowed \[-2, 2\] rad"),
        ((1.0, 0.0, 0.0, 8.0), r"d_c .* allowed \(0, 1\]"),
        ((1.0, 0.0, 0.5, 25.0), r"omega .* allowed \(0, 20\] rad/s"),
        ((float("nan"), 0.0, 0.5, 8.0), "theta_s"),
    ],
)
def test_validate_gait_names_the_range(args, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        model.validate_gait(*args)
    model.validate_gait(1.0, 0.0, 0.5, 8.0)


def test_paper_variant_rises_smoothly_where_the_project_model_jumps() -> None:
    """As published: no critical limb speed, only the slow phase steps (v zero only at very
    small d_c); the project's model is 0 until the slow phase drops below 5.5 rad/s."""
    dc = np.linspace(0.05, 0.5, 91)
    paper = model.speed(1.5, -0.5, dc, paper=True)
    project = model.speed(1.5, -0.5, dc)
    assert paper[0] == 0.0 and np.all(paper[dc >= 0.08] > 0)
    assert np.all(np.diff(paper) >= 0)  # rising, then flat
    # steepest change between neighbours 0.005 apart: < 4 cm/s, against a 10 cm/s jump
    assert np.max(np.diff(paper)) < 0.04 < 0.1 < np.max(np.diff(project))
    jump = np.flatnonzero(project > 0)[0]
    assert 0.3 < dc[jump] < 0.4 and project[jump - 1] == 0.0
    # once the slow phase is below the critical speed the two agree
    assert np.allclose(paper[dc >= 0.36], project[dc >= 0.36])
