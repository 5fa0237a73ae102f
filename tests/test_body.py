"""Time-domain body integrator: ideal legs against the closed form, batching, incremental form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from host_tools.plant import body, model
from host_tools.plant.forces import ANISOTROPIC, ISOTROPIC, ForceLaw

OMEGA = 8.0


def ideal_speed(ts: float, t0: float, dc: float, law: ForceLaw = ANISOTROPIC, **kw) -> float:
    t = body.ideal_time_grid(dc, OMEGA, 3, 5e-4)
    ang = body.ideal_leg_angles(t, ts, t0, dc, OMEGA)
    traj = body.integrate_body(t, ang, ts, t0, dc, law, **kw)
    return body.whole_cycle_speed(
        traj.t_s, traj.position_m, traj.leg_angle_rad[:, 0]
    ).average_speed_m_s


def test_buehler_profile_phases_and_tripod_lag() -> None:
    ts, t0, dc = model.GAITS["sgk"]
    period = 2 * math.pi / OMEGA
    t = np.linspace(0, 2 * period, 2001)
    a = body.buehler_angle(t, ts, t0, dc, OMEGA)
    assert a[0] == pytest.approx(t0 - ts / 2)
    assert body.buehler_angle(dc * period, ts, t0, dc, OMEGA) == pytest.approx(t0 + ts / 2)
    assert body.buehler_angle(period, ts, t0, dc, OMEGA) == pytest.approx(a[0] + 2 * math.pi)
    assert np.all(np.diff(a) > 0) and np.max(np.abs(np.diff(a))) < 0.02  # continuous, forward
    slope = np.diff(a) / np.diff(t)
    in_slow = (t[:-1] % period) < dc * period - 1e-9
    np.testing.assert_allclose(slope[in_slow], model.slow_phase_speed(ts, dc, OMEGA), rtol=1e-6)
    legs = body.ideal_leg_angles(t, ts, t0, dc, OMEGA)
    np.testing.assert_allclose(legs[:, list(body.TRIPOD_A)], a[:, None] * np.ones((1, 3)))
    b = body.buehler_angle(t - period / 2, ts, t0, dc, OMEGA)
    np.testing.assert_allclose(legs[:, list(body.TRIPOD_B)], b[:, None] * np.ones((1, 3)))


@pytest.mark.parametrize("name", ["hgk", "sgk", "opt"])
@pytest.mark.parametrize("law", [ANISOTROPIC, ISOTROPIC], ids=["aniso", "iso"])
def test_named_gaits_match_closed_form_within_3_percent(name: str, law: ForceLaw) -> None:
    ts, t0, dc = model.GAITS[name]
    v_cf = float(model.speed(ts, t0, dc, OMEGA, law))
    v_td = ideal_speed(ts, t0, dc, law)
    assert v_cf > 0
    assert abs(v_td - v_cf) <= 0.03 * v_cf


def random_gaits(n: int = 20, seed: int = 20100101) -> list[tuple[float, float, float]]:
    """Uniform over the controller's box: theta_s [0, 2], theta_0 [-2, 2], d_c [0.05, 0.5]."""
    rng = np.random.default_rng(seed)
    return [
        (float(rng.uniform(0, 2)), float(rng.uniform(-2, 2)), float(rng.uniform(0.05, 0.5)))
        for _ in range(n)
    ]


@pytest.mark.parametrize("gait", random_gaits(), ids=lambda g: "{:.2f},{:.2f},{:.2f}".format(*g))
def test_random_gaits_match_closed_form_within_3_percent(gait: tuple[float, float, float]) -> None:
    ts, t0, dc = gait
    v_cf = float(model.speed(ts, t0, dc, OMEGA))
    v_td = ideal_speed(ts, t0, dc)
    if v_cf == 0.0:  # swimming or no overlap: both must say 0
        assert v_td == 0.0
    else:
        assert abs(v_td - v_cf) <= 0.03 * v_cf


def test_random_gaits_include_walking_and_zero_cases() -> None:
    preds = [model.predict(*g) for g in random_gaits()]
    assert sum(float(p.speed_m_s) > 0 for p in preds) >= 8  # the sample is not degenerate:
    assert sum(bool(p.swimming) for p in preds) >= 1  # it walks, swims,
    assert sum(float(p.step_m) == 0 and not bool(p.swimming) for p in preds) >= 1  # and misses


@pytest.mark.parametrize("dc", [0.6, 0.75, 0.9])
def test_linear_overlap_rule_follows_the_papers_correction(dc: float) -> None:
    v_cf = float(model.speed(1.5, -0.5, dc))
    assert abs(ideal_speed(1.5, -0.5, dc) - v_cf) <= 0.03 * v_cf
    v_mean = ideal_speed(1.5, -0.5, dc, overlap_rule="mean")
    v_none = float(model.speed(1.5, -0.5, dc, overlap=False))
    assert 0.5 * v_none < v_mean < v_cf  # equal shares lose more than the linear line


def test_overlap_rules_on_both_tripods_in_slow_phase() -> None:
    adv = np.array([[1.0, 2.0, 2.0, 1.0, 1.0, 2.0]])  # A = {0, 3, 4} -> 1, B -> 2
    slow = np.ones_like(adv, dtype=bool)
    both, flag = body.combine_tripods(adv, slow, 6, weight=0.5)
    assert flag.tolist() == [True] and both.tolist() == [1.5]
    only_a = slow.copy()
    only_a[:, list(body.TRIPOD_B)] = False
    total, flag = body.combine_tripods(adv, only_a, 6, weight=0.5)
    assert flag.tolist() == [False] and total.tolist() == [3.0]
    assert body.overlap_weight(0.6).item() == pytest.approx(0.7)
    assert body.overlap_weight(1.0).item() == 0.5 == body.overlap_weight(0.7, "mean").item()
    with pytest.raises(ValueError, match="overlap_rule"):
        body.overlap_weight(0.5, "max")


def test_fast_phase_walks_switch_adds_a_second_step_for_hgk() -> None:
    ts, t0, dc = model.GAITS["hgk"]
    slow_only = ideal_speed(ts, t0, dc)
    both_phases = ideal_speed(ts, t0, dc, fast_phase_walks=True)
    assert both_phases > 1.5 * slow_only  # the fast phase of HGK does not fluidise the ground


def test_two_tripod_columns_equal_six_legs() -> None:
    ts, t0, dc = model.GAITS["opt"]
    t = body.ideal_time_grid(dc, OMEGA, 2, 1e-3)
    six = body.ideal_leg_angles(t, ts, t0, dc, OMEGA)
    two = six[:, [0, 1]]
    a = body.integrate_body(t, six, ts, t0, dc).position_m
    b = body.integrate_body(t, two, ts, t0, dc).position_m
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_batch_axis_equals_single_robot_runs() -> None:
    gaits = [model.GAITS[n] for n in ("hgk", "sgk", "opt")]
    t = np.linspace(0, 2.0, 2001)
    ang = np.stack([body.ideal_leg_angles(t, *g, OMEGA) for g in gaits])  # (3, T, 6)
    ts, t0, dc = (np.array(x) for x in zip(*gaits, strict=True))
    batch = body.integrate_body(t, ang, ts, t0, dc).position_m
    assert batch.shape == (3, 2001)
    for i, g in enumerate(gaits):
        single = body.integrate_body(t, ang[i], *g).position_m
        np.testing.assert_allclose(batch[i], single, atol=1e-12)


def test_incremental_integrator_equals_whole_array() -> None:
    gaits = [model.GAITS[n] for n in ("hgk", "sgk", "opt")]
    t = np.arange(0, 1.6, 1e-3)
    ang = np.stack([body.ideal_leg_angles(t, *g, OMEGA) for g in gaits])
    ts, t0, dc = (np.array(x) for x in zip(*gaits, strict=True))
    whole = body.integrate_body(t, ang, ts, t0, dc, max_step_s=None).position_m
    integ = body.BodyIntegrator(3, ts, t0, dc)
    wrapped = (ang + np.pi) % (2 * np.pi) - np.pi  # the rig may hand over wrapped angles
    vel = np.gradient(ang, t, axis=1)
    integ_w = body.BodyIntegrator(3, ts, t0, dc)
    out = np.empty((3, t.size))
    out_w = np.empty((3, t.size))
    for k in range(t.size):
        out[:, k] = integ.update(t[k], ang[:, k])
        out_w[:, k] = integ_w.update(t[k], wrapped[:, k], vel[:, k])
    np.testing.assert_allclose(out, whole, atol=1e-12)
    np.testing.assert_allclose(out_w, whole, rtol=0.02, atol=2e-4)  # W from measured velocity
    assert integ.solid.shape == (3, 6) and integ.load_share.shape == (3, 6)


def test_incremental_solid_flags_follow_slow_phase_and_force() -> None:
    ts, t0, dc = model.GAITS["sgk"]
    integ = body.BodyIntegrator(1, ts, t0, dc)
    t = np.arange(0, 2 * math.pi / OMEGA, 1e-3)
    ang = body.ideal_leg_angles(t, ts, t0, dc, OMEGA)
    seen_a = []
    for k in range(t.size):
        integ.update(t[k], ang[k][None, :])
        seen_a.append(bool(integ.solid[0, 0]))
    seen = np.array(seen_a[1:])
    wrapped = (ang[1:, 0] + np.pi) % (2 * np.pi) - np.pi
    inside = (wrapped > t0 - ts / 2 + 0.01) & (wrapped < t0 + ts / 2 - 0.01)
    outside = (wrapped < t0 - ts / 2 - 0.01) | (wrapped > t0 + ts / 2 + 0.01)
    assert seen[inside].all() and not seen[outside].any()


def test_set_gait_per_robot_and_validation() -> None:
    integ = body.BodyIntegrator(2, 1.0, 0.0, 0.5)
    integ.set_gait(1.5, -0.5, 0.55, robots=[1])
    assert integ.theta_s.tolist() == [1.0, 1.5] and integ.duty.tolist() == [0.5, 0.55]
    with pytest.raises(ValueError, match="duty"):
        integ.set_gait(1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="slow phase"):
        integ.set_gait(2.0, 3.0, 0.5)
    integ.update(0.0, np.zeros((2, 6)))
    with pytest.raises(ValueError, match="increase"):
        integ.update(0.0, np.zeros((2, 6)))


def test_backward_rotation_moves_the_body_back() -> None:
    ts, t0, dc = model.GAITS["sgk"]
    t = np.linspace(0.0, 2 * 2 * math.pi / OMEGA, 3001)  # uniform: reversal mirrors intervals
    ang = body.ideal_leg_angles(t, ts, t0, dc, OMEGA)
    fwd = body.integrate_body(t, ang, ts, t0, dc).position_m
    back = body.integrate_body(t, ang[::-1].copy(), ts, t0, dc).position_m
    assert fwd[-1] > 0 and back[-1] == pytest.approx(-fwd[-1], rel=1e-9)


def test_whole_cycle_speed_and_skip() -> None:
    t = np.linspace(0, 10, 10001)
    ref = 2 * math.pi * t / 2.0  # one cycle every 2 s: 5 cycles
    x = 0.1 * t + 0.05 * (t < 2.0) * t  # faster in the first cycle
    figs = body.whole_cycle_speed(t, x, ref)
    assert figs.cycles == 5 and figs.distance_m == pytest.approx(x[-1])
    assert figs.average_speed_m_s == pytest.approx(x[-1] / 10.0, rel=1e-6)
    skipped = body.whole_cycle_speed(t, x, ref, skip_cycles=1)
    assert skipped.cycles == 4 and skipped.average_speed_m_s == pytest.approx(0.1, rel=1e-4)
    short = body.whole_cycle_speed(t[:500], x[:500], ref[:500])
    assert short.cycles == 0 and short.average_speed_m_s == pytest.approx(x[499] / t[499])


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="6 legs or 2"):
        body.integrate_body(np.arange(3.0), np.zeros((3, 4)), 1.0, 0.0, 0.5)
    with pytest.raises(ValueError, match="increasing"):
        body.integrate_body(np.array([0.0, 1.0, 1.0]), np.zeros((3, 6)), 1.0, 0.0, 0.5)
    with pytest.raises(ValueError, match="need t_s"):
        body.integrate_body(np.arange(3.0), np.zeros((4, 6)), 1.0, 0.0, 0.5)
    with pytest.raises(ValueError, match="duty"):
        body.buehler_angle(0.0, 1.0, 0.0, 1.0, OMEGA)
