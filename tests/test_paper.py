"""Issue 4, section 3: the paper's results reproduced by the closed-form model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from host_tools.plant import model
from host_tools.plant.forces import ANISOTROPIC, ISOTROPIC


@pytest.fixture(scope="module")
def aniso_landscape() -> model.Landscape:
    return model.landscape(0.5, 8.0, ANISOTROPIC)


@pytest.fixture(scope="module")
def iso_landscape() -> model.Landscape:
    return model.landscape(0.5, 8.0, ISOTROPIC)


def test_anisotropic_peak_near_1p5_minus_0p5(aniso_landscape: model.Landscape) -> None:
    ts, t0, v = aniso_landscape.peak()
    assert math.hypot(ts - 1.5, t0 + 0.5) < 0.1
    assert 0.07 < v < 0.13  # the paper measured ~9 cm/s at the peak


def test_isotropic_peak_at_zero_and_symmetric(iso_landscape: model.Landscape) -> None:
    _, t0, _ = iso_landscape.peak()
    assert abs(t0) <= 0.05
    v = iso_landscape.speed_m_s
    np.testing.assert_allclose(v, v[:, ::-1], rtol=0, atol=1e-12)
    assert np.max(np.abs(v - v[:, ::-1])) < 1e-12 < v.max()


@pytest.mark.parametrize("duty_of", ["own", "half"])
def test_isotropic_predicts_sgk_slower_than_hgk(duty_of: str) -> None:
    def v(name: str) -> float:
        ts, t0, dc = model.GAITS[name]
        return float(model.speed(ts, t0, dc if duty_of == "own" else 0.5, law=ISOTROPIC))

    assert v("sgk") < v("hgk")


@pytest.mark.parametrize("duty_of", ["own", "half"])
def test_anisotropic_predicts_sgk_faster_than_hgk(duty_of: str) -> None:
    def v(name: str) -> float:
        ts, t0, dc = model.GAITS[name]
        return float(model.speed(ts, t0, dc if duty_of == "own" else 0.5))

    assert v("sgk") > v("hgk")


def test_anisotropic_sgk_within_15_percent_of_measured() -> None:
    v = float(model.speed(*model.GAITS["sgk"]))
    assert abs(v - model.MEASURED_SPEED_M_S["sgk"]) <= 0.15 * model.MEASURED_SPEED_M_S["sgk"]


def test_speed_vs_duty_swims_then_rises_then_flat_then_halves_with_overlap() -> None:
    """Fig. 6b with the critical limb speed: at small d_c the slow phase (omega_s = 1.91 / d_c)
    fluidises the ground and the model predicts 0 (region I, measured ~1 cm/s); above
    d_c = 1.91 / 5.5 ~ 0.35 it walks, rising while the force range binds (to ~0.42), then
    flat; with the overlap correction it falls to half as d_c -> 1."""
    dc_swim = 1.5 * 8.0 / (2 * math.pi * ANISOTROPIC.omega_fluid_rad_s)
    assert dc_swim == pytest.approx(0.347, abs=1e-3)
    dc_low = np.linspace(0.02, 0.5, 481)
    v_low = model.speed(1.5, -0.5, dc_low, overlap=False)
    assert np.all(v_low[dc_low < dc_swim * 0.999] == 0.0)  # swimming
    walking = dc_low > dc_swim * 1.001
    assert np.all(v_low[walking] > 0.09)
    rising = walking & (dc_low < 0.40)
    assert np.all(np.diff(v_low[rising]) > 0)  # rises while F_p >= W limits the range ...
    assert v_low[-1] > 1.01 * v_low[walking][0]  # ... by a few per cent
    plateau = dc_low[np.argmax(v_low >= v_low[-1] * (1 - 1e-12))]
    assert 0.40 <= plateau <= 0.46  # ... up to ~0.42, then flat
    dc_high = np.linspace(0.5, 1.0, 51)
    v_flat = model.speed(1.5, -0.5, dc_high, overlap=False)
    np.testing.assert_allclose(v_flat, v_flat[0], rtol=1e-9)  # flat without the correction
    v_half = float(model.speed(1.5, -0.5, 0.5))
    v_one = float(model.speed(1.5, -0.5, 1.0))
    assert v_one == pytest.approx(0.5 * v_half, rel=1e-9)
    v_corr = model.speed(1.5, -0.5, dc_high)
    assert np.all(np.diff(v_corr) < 0)  # falls with the correction


def test_speed_vs_theta_s_saturates_near_1p5() -> None:
    ts = np.linspace(0.0, 2.0, 401)
    v = model.speed(ts, -0.5, 0.5)
    vmax = v.max()
    first = ts[np.argmax(v >= 0.98 * vmax)]  # where the curve reaches its plateau
    assert 1.35 <= first <= 1.6
    assert np.all(np.diff(v[ts < first]) > 0)  # rises until then
    assert np.all(v[ts >= first] >= 0.95 * vmax)  # and stays near the top up to theta_s = 2
