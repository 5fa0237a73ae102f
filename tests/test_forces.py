"""Penetration force laws: presets, overrides, geometry and the closed-form rotary range."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host_tools.plant.forces import ANISOTROPIC, ISOTROPIC, PRESETS, ForceLaw, make_law


def test_presets_hold_the_papers_parameters() -> None:
    assert PRESETS["iso"] is ISOTROPIC and PRESETS["aniso"] is ANISOTROPIC
    assert (ISOTROPIC.kind, ISOTROPIC.k_n_m, ISOTROPIC.dt_s) == ("iso", 210.0, 0.37)
    a = ANISOTROPIC
    assert (a.kind, a.k_n_m, a.dt_s, a.b, a.beta_0_rad) == ("aniso", 65.0, 0.4, 0.8, -0.75)
    for law in (ISOTROPIC, ANISOTROPIC):
        assert law.radius_m == 0.0355 and law.hip_height_m == 0.025
        assert law.mass_kg == pytest.approx(2.3 / 3) and law.g_m_s2 == 9.81


def test_ground_limit_is_where_depth_vanishes() -> None:
    lim = ANISOTROPIC.ground_limit_rad
    assert lim == pytest.approx(1.2110, abs=1e-4)
    r, h = ANISOTROPIC.radius_m, ANISOTROPIC.hip_height_m
    assert 2 * r * math.cos(lim) - h == pytest.approx(0.0, abs=1e-12)
    for law in (ISOTROPIC, ANISOTROPIC):
        inside = np.linspace(-lim + 1e-6, lim - 1e-6, 101)
        outside = np.concatenate(
            [np.linspace(lim + 1e-9, math.pi, 50), np.linspace(-math.pi, -lim - 1e-9, 50)]
        )
        assert np.all(law.force(inside) > 0.0)
        assert np.all(law.force(outside) == 0.0)


def test_isotropic_force_is_k_times_depth() -> None:
    theta = np.linspace(-1.2, 1.2, 49)
    z = 2 * ISOTROPIC.radius_m * np.cos(theta) - ISOTROPIC.hip_height_m
    np.testing.assert_allclose(ISOTROPIC.force(theta), 210.0 * z, rtol=1e-12)
    np.testing.assert_allclose(ISOTROPIC.force(theta), ISOTROPIC.force(-theta), rtol=1e-12)


def test_anisotropic_force_peaks_at_beta_0_before_deepest_point() -> None:
    theta = np.linspace(-1.2, 1.2, 24001)
    f = ANISOTROPIC.force(theta)
    assert theta[np.argmax(f)] == pytest.approx(-0.75, abs=1e-3)
    assert f.max() == pytest.approx(4 * 0.0355 * 65.0, rel=1e-9)  # 2 R k' (cos 0 + 1)
    assert ANISOTROPIC.peak_force_n == pytest.approx(4 * 0.0355 * 65.0)
    assert ANISOTROPIC.force(-0.5) > ANISOTROPIC.force(0.5)  # asymmetric about 0


def test_force_wraps_multi_turn_angles() -> None:
    theta = np.linspace(-1.0, 1.0, 11)
    for law in (ISOTROPIC, ANISOTROPIC):
        np.testing.assert_allclose(law.force(theta + 4 * math.pi), law.force(theta), atol=1e-9)


def test_overrides_change_the_law_and_leave_the_preset() -> None:
    law = make_law("aniso", k_n_m=130.0, beta_0_rad=-0.5)
    assert law.k_n_m == 130.0 and law.beta_0_rad == -0.5 and law.dt_s == 0.4
    assert ANISOTROPIC.k_n_m == 65.0
    theta = np.array([-0.2, 0.3])
    ref = make_law("aniso", beta_0_rad=-0.5)
    np.testing.assert_allclose(law.force(theta), 2.0 * ref.force(theta))
    assert make_law("iso", dt_s=0.5).required_force(8.0) < ISOTROPIC.required_force(8.0)
    assert make_law("iso", g_m_s2=1.62).required_force(0.0) == pytest.approx(2.3 / 3 * 1.62)


@pytest.mark.parametrize(
    "name, overrides, match",
    [
        ("mud", {}, "unknown force law"),
        ("aniso", {"stiffness": 1.0}, "unknown force-law parameter"),
        ("aniso", {"k_n_m": -1.0}, "k_n_m must be"),
        ("iso", {"dt_s": 0.0}, "dt_s must be"),
        ("iso", {"hip_height_m": 0.08}, r"hip_height_m must be in \[0, 2 R\)"),
        ("aniso", {"b": 3.0}, "unimodal"),
        ("aniso", {"mass_kg": float("nan")}, "mass_kg must be"),
        ("aniso", {"omega_fluid_rad_s": 0.0}, "omega_fluid_rad_s must be"),
        ("iso", {"omega_fluid_rad_s": float("inf")}, "omega_fluid_rad_s must be"),
    ],
)
def test_invalid_parameters_are_rejected(name: str, overrides: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_law(name, **overrides)


def test_unknown_kind_is_rejected() -> None:
    with pytest.raises(ValueError, match="'iso' or 'aniso'"):
        ForceLaw(kind="foam", k_n_m=1.0, dt_s=1.0)  # type: ignore[arg-type]


@settings(max_examples=60, deadline=None)
@given(
    law_name=st.sampled_from(["iso", "aniso"]),
    frac=st.floats(min_value=0.6, max_value=1.3),
    k_scale=st.floats(min_value=0.5, max_value=2.0),
)
def test_rotary_range_is_exactly_where_force_reaches_w(
    law_name: str, frac: float, k_scale: float
) -> None:
    base = PRESETS[law_name]
    law = make_law(law_name, k_n_m=base.k_n_m * k_scale)
    w = frac * law.peak_force_n
    beta_i, beta_f, walks = law.rotary_range(w)
    theta = np.linspace(-math.pi, math.pi, 20001)
    strong = law.force(theta) >= w
    assert bool(walks) == bool(strong.any()) or abs(frac - 1.0) < 1e-6
    if walks:
        inside = (theta >= beta_i) & (theta <= beta_f)
        near_edge = (np.abs(theta - beta_i) < 1e-3) | (np.abs(theta - beta_f) < 1e-3)
        assert np.array_equal(inside[~near_edge], strong[~near_edge])


def test_rotary_range_vectorised_and_swimming() -> None:
    law = ANISOTROPIC
    w = np.array([[7.0, 8.0], [law.peak_force_n * 1.01, 5.0]])
    bi, bf, walks = law.rotary_range(w)
    assert bi.shape == w.shape and walks.tolist() == [[True, True], [False, True]]
    assert bi[1, 0] == bf[1, 0]  # empty interval when swimming
    assert bf[0, 0] - bi[0, 0] > bf[0, 1] - bi[0, 1]  # more force needed: narrower range
    edge = float(law.force(law.ground_limit_rad - 1e-9))  # smaller of the two edge forces
    bi4, bf4, _ = law.rotary_range(0.99 * edge)  # weaker than at both edges: all in-ground angles
    assert bi4 == pytest.approx(-law.ground_limit_rad) and bf4 == pytest.approx(
        law.ground_limit_rad
    )
    ibi, ibf, _ = ISOTROPIC.rotary_range(7.7)
    assert ibi == pytest.approx(-ibf)


def test_critical_limb_speed_default_and_override() -> None:
    for law in (ISOTROPIC, ANISOTROPIC):
        assert law.omega_fluid_rad_s == 5.5
    assert make_law("aniso", omega_fluid_rad_s=7.0).omega_fluid_rad_s == 7.0
    # the paper's a = R omega / dt alone fluidises the anisotropic ground only near 25 rad/s
    w_max = ANISOTROPIC.peak_force_n
    omega_force = (w_max / ANISOTROPIC.mass_kg - 9.81) * 0.4 / 0.0355
    assert omega_force == pytest.approx(25.1, abs=0.1)


def test_solid_range_is_empty_above_the_critical_speed() -> None:
    omega = np.array([-6.0, -5.5, 0.0, 3.0, 5.5, 5.50001, 8.0])
    bi, bf, walks = ANISOTROPIC.solid_range(omega)
    assert walks.tolist() == [False, True, True, True, True, False, False]
    rbi, rbf, rwalks = ANISOTROPIC.rotary_range(ANISOTROPIC.required_force(omega))
    assert rwalks.all()  # the force alone would let every one of them walk
    np.testing.assert_array_equal(bi[walks], rbi[walks])
    np.testing.assert_array_equal(bf[walks], rbf[walks])
    assert np.all(bi[~walks] == bf[~walks])
    assert ANISOTROPIC.fluidised(omega).tolist() == (~walks).tolist()


def test_acos_bracket_is_within_half_its_documented_bound() -> None:
    """The interval kernel skips the exact acos only by more than ACOS_BRACKET_RAD; the
    bracket must hold with that room everywhere on [-1, 1]."""
    from firmware.jit import kernel
    from host_tools.plant.forces import ACOS_BRACKET_RAD, acos_bracket

    @kernel
    def brackets(x: np.ndarray, out: np.ndarray) -> None:
        for i in range(x.size):
            out[i] = acos_bracket(x[i])

    x = np.concatenate([np.linspace(-1.0, 1.0, 2_000_001), [-1.0, -0.0, 0.0, 1.0]])
    out = np.empty_like(x)
    brackets(x, out)
    assert np.abs(out - np.arccos(x)).max() < 0.5 * ACOS_BRACKET_RAD


@pytest.mark.parametrize("law", [ANISOTROPIC, ISOTROPIC], ids=["aniso", "iso"])
@settings(max_examples=300, deadline=None)
@given(
    where=st.sampled_from(["ground_edge", "beta_edge", "anywhere"]),
    offset=st.floats(-1e-5, 1e-5),
    turns=st.integers(-3, 3),
)
def test_force_surely_positive_only_where_the_law_is(
    law: ForceLaw, where: str, offset: float, turns: int
) -> None:
    """The load torque skips the force law where law_force_positive says it is > 0; that
    must never say so where it is not, also at the ground's edge and the law's zero."""
    from host_tools.plant.forces import law_force_positive

    k = law.consts
    edge = {"ground_edge": law.ground_limit_rad,
            "beta_edge": k.beta_0_rad - math.pi / k.b if law.kind == "aniso" else -law.ground_limit_rad,
            "anywhere": 0.0}[where]  # fmt: skip
    theta = edge + (offset if where != "anywhere" else 1e5 * offset) + 2.0 * math.pi * turns
    if law_force_positive(k, theta):
        assert float(law.force(theta)) > 0.0
    if abs(((theta + math.pi) % (2 * math.pi)) - math.pi) < law.ground_limit_rad - 2e-6:
        if (
            law.kind == "iso"
            or abs(k.b * (((theta + math.pi) % (2 * math.pi)) - math.pi - k.beta_0_rad))
            < math.pi - 2e-6
        ):
            assert law_force_positive(k, theta)  # and it does say so well inside
