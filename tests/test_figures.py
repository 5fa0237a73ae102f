"""The reproduction figures: the data they plot (measured points, the firmware's rejected
gaits, the omega and phi curves) and that each is written as a PNG."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from host_tools.plant import model
from host_tools.plant.forces import ANISOTROPIC
from host_tools.studies import figures as F
from host_tools.studies import figures_adapt as FA
from host_tools.studies import figures_ground as G

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path: Path) -> bool:
    data = path.read_bytes()
    return data[:8] == PNG_MAGIC and len(data) > 20_000  # a drawn figure, not an empty canvas


def test_measured_points_are_the_papers() -> None:
    m = G.MEASURED
    assert m["hgk"].speed_m_s == pytest.approx(0.02) and m["sgk"].speed_m_s == pytest.approx(0.08)
    assert m["opt"].speed_m_s == pytest.approx(1.2 * m["sgk"].speed_m_s)  # ~20 % above SGK
    assert (m["peak"].theta_s, m["peak"].theta_0, m["peak"].duty) == (1.5, -0.5, 0.5)
    assert m["peak"].speed_m_s == pytest.approx(0.09)
    assert m["swim"].speed_m_s == pytest.approx(0.01) and m["swim"].duty_span == (0.0, 0.1)
    for name in ("hgk", "sgk", "opt"):
        assert (m[name].theta_s, m[name].theta_0, m[name].duty) == model.GAITS[name]


def test_firmware_rejection_bounds_on_the_duty_cut() -> None:
    """At {1.5, -0.5}, omega 8 the board (30 rad/s) rejects the fast phase above d_c =
    1 - (2 pi - 1.5) 8 / (2 pi 30) and the slow phase below 1.5 * 8 / (2 pi 30)."""
    x = np.linspace(0.0, 1.0, 2001)
    spans = G.rejected_spans(x, G.firmware_codes(1.5, -0.5, x, 8.0))
    assert len(spans) == 2
    (lo0, hi0, why0), (lo1, hi1, why1) = spans
    slow_bound = 1.5 * 8.0 / (2 * math.pi * 30.0)
    fast_bound = 1.0 - (2 * math.pi - 1.5) * 8.0 / (2 * math.pi * 30.0)
    assert lo0 == 0.0 and abs(hi0 - slow_bound) < 1e-3 and "leg speed > 30" in why0
    assert abs(lo1 - fast_bound) < 1e-3 and hi1 == 1.0 and "leg speed > 30" in why1
    assert "d_c outside [0.05, 0.95]" in why0 and "d_c outside" in why1
    assert G.firmware_accepts(*model.GAITS["sgk"], 8.0)


def test_duty_cut_draws_no_speed_where_rejected() -> None:
    dc = np.array([0.03, 0.3, 0.5, 0.79, 0.85])
    cut = F.duty_cut(dc)
    assert np.isnan(cut["paper"][[0, 4]]).all() and np.isnan(cut["overlap"][[0, 4]]).all()
    ok = slice(1, 4)
    paper = model.speed(1.5, -0.5, dc[ok], paper=True) * 100
    np.testing.assert_allclose(cut["paper"][ok], paper)
    np.testing.assert_allclose(
        cut["no_overlap"][ok], model.speed(1.5, -0.5, dc[ok], overlap=False) * 100
    )


def test_omega_curve_is_the_model_and_the_paper_model() -> None:
    om = np.array([2.0, 8.0, 16.0])
    c = G.omega_curve("sgk", om)
    ts, t0, dc = model.GAITS["sgk"]
    np.testing.assert_allclose(c.paper_cm_s, model.speed(ts, t0, dc, om, paper=True) * 100)
    np.testing.assert_allclose(c.model_cm_s, model.speed(ts, t0, dc, om) * 100)
    assert c.paper_cm_s[1] == pytest.approx(float(model.speed(ts, t0, dc, 8.0, paper=True)) * 100)
    hgk = G.omega_curve("hgk", om)  # its fast phase passes 30 rad/s above omega ~15.3
    assert np.isfinite(hgk.model_cm_s[:2]).all() and np.isnan(hgk.model_cm_s[2])
    assert np.isnan(hgk.paper_cm_s[2]) and hgk.codes[2] != 0


def test_phi_curve_uses_the_law_at_each_phi() -> None:
    ph = np.array([0.58, 0.605, 0.63])
    c = G.phi_curve("opt", ph)
    ts, t0, dc = model.GAITS["opt"]
    for i, p in enumerate(ph):
        law = ANISOTROPIC.at_phi(p)
        assert c.model_cm_s[i] == pytest.approx(float(model.speed(ts, t0, dc, 8.0, law)) * 100)
        assert c.paper_cm_s[i] == pytest.approx(
            float(model.speed(ts, t0, dc, 8.0, law, paper=True)) * 100
        )
    assert c.model_cm_s[1] == pytest.approx(float(model.speed(ts, t0, dc)) * 100)  # phi 0.605


def test_a_line_breaks_at_a_step_not_on_a_slope() -> None:
    x = np.array([0.0, 1.0, 2.0, 3.0])
    y = np.array([0.0, 0.5, 5.0, 5.5])
    yb, xb = F.broken_at_jumps(y, 1.0), F.broken_x(x, y, 1.0)
    assert yb.size == xb.size == 5 and np.isnan(yb[2]) and xb[2] == 1.5
    np.testing.assert_array_equal(F.broken_at_jumps(y, 10.0), y)


def test_omega_and_phi_figures_are_written(tmp_path: Path) -> None:
    om = np.linspace(2.0, 16.0, 29)
    res = G.omega_figure(tmp_path / "om.png", omegas=om, closed_step=7.0)  # 2, 9, 16 rad/s
    assert _is_png(tmp_path / "om.png")
    c, om_cl, v_cl = res["sgk"]
    np.testing.assert_array_equal(om_cl, [2.0, 9.0, 16.0])
    ts, t0, dc = model.GAITS["sgk"]
    # the closed loop beside the model it follows (tracking lag, a few cycles)
    np.testing.assert_allclose(v_cl, model.speed(ts, t0, dc, om_cl) * 100, atol=1.0)
    assert np.isnan(res["hgk"][2][2])  # HGK at 16 rad/s: rejected, not run
    res_phi = G.phi_figure(tmp_path / "phi.png", phis=np.linspace(0.55, 0.64, 10),
                           closed_phis=(0.605,))  # fmt: skip
    assert _is_png(tmp_path / "phi.png")
    v = res_phi["sgk"][1][0]
    assert v == pytest.approx(float(model.speed(ts, t0, dc)) * 100, abs=0.5)


@pytest.mark.slow
def test_make_all_writes_every_figure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(F, "CLOSED_LOOP_GRID", (5, 9))  # the code paths, not the detail
    monkeypatch.setattr(G, "OMEGA_STEP", 7.0)
    monkeypatch.setattr(G, "CLOSED_LOOP_PHI", (0.605,))
    monkeypatch.setattr(FA, "SECONDS", 13.5)  # the first loose-to-packed boundary
    paths = F.make_all(tmp_path)
    names = [p.name for p in paths]
    assert {"speed_vs_omega.png", "speed_vs_phi.png", "adaptation_boundary.png"} <= set(names)
    assert sorted(names) == sorted(p.name for p in tmp_path.iterdir()) and len(names) == 10
    for p in paths:
        assert _is_png(p), p
