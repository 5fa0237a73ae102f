"""Time-domain body integrator: ideal legs against the closed form, no gait input, batching,
incremental form, and sensitivity to the clock's timing (not just to the angles)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware.clock import BuehlerClock
from firmware.config import quantize_gaits
from firmware.fixedpoint import ANGLE_ONE
from host_tools.plant import body, ideal, model
from host_tools.plant.body import interval_step
from host_tools.plant.forces import ANISOTROPIC, ISOTROPIC, ForceLaw, make_law, wrap_pi

OMEGA = 8.0


def ideal_speed(ts: float, t0: float, dc: float, law: ForceLaw = ANISOTROPIC, **kw) -> float:
    return ideal.ideal_speed(ts, t0, dc, OMEGA, law=law, **kw)


def rel_err(v: float, ref: float) -> float:
    return abs(v - ref) / ref


def test_buehler_profile_phases_and_tripod_lag() -> None:
    ts, t0, dc = model.GAITS["sgk"]
    period = 2 * math.pi / OMEGA
    t = np.linspace(0, 2 * period, 2001)
    a = ideal.buehler_angle(t, ts, t0, dc, OMEGA)
    assert a[0] == pytest.approx(t0 - ts / 2)
    assert ideal.buehler_angle(dc * period, ts, t0, dc, OMEGA) == pytest.approx(t0 + ts / 2)
    assert ideal.buehler_angle(period, ts, t0, dc, OMEGA) == pytest.approx(a[0] + 2 * math.pi)
    assert np.all(np.diff(a) > 0) and np.max(np.abs(np.diff(a))) < 0.02  # continuous, forward
    slope = np.diff(a) / np.diff(t)
    in_slow = (t[:-1] % period) < dc * period - 1e-9
    np.testing.assert_allclose(slope[in_slow], model.slow_phase_speed(ts, dc, OMEGA), rtol=1e-6)
    legs = ideal.ideal_leg_angles(t, ts, t0, dc, OMEGA)
    np.testing.assert_allclose(legs[:, list(body.TRIPOD_A)], a[:, None] * np.ones((1, 3)))
    b = ideal.buehler_angle(t - period / 2, ts, t0, dc, OMEGA)
    np.testing.assert_allclose(legs[:, list(body.TRIPOD_B)], b[:, None] * np.ones((1, 3)))


# -- agreement with the closed form -------------------------------------------------------------
@pytest.mark.parametrize("name", ["hgk", "sgk", "opt"])
def test_named_gaits_match_closed_form_within_3_percent_aniso(name: str) -> None:
    ts, t0, dc = model.GAITS[name]
    v_cf = float(model.speed(ts, t0, dc, OMEGA))
    assert v_cf > 0
    assert rel_err(ideal_speed(ts, t0, dc), v_cf) <= 0.03


@pytest.mark.parametrize("name", ["hgk", "sgk", "opt"])
def test_named_gaits_match_closed_form_within_3_percent_iso(name: str) -> None:
    ts, t0, dc = model.GAITS[name]
    v_cf = float(model.speed(ts, t0, dc, OMEGA, ISOTROPIC))
    assert v_cf > 0
    assert rel_err(ideal_speed(ts, t0, dc, ISOTROPIC), v_cf) <= 0.03


def test_isotropic_named_gaits_with_the_mean_rule() -> None:
    """The simpler mean rule: SGK (d_c < 0.5) within 3 %; HGK and OPT (tripod overlap) lose
    ~3.1 % and ~4.3 %, which is why the measured rule is the default."""
    errs = {}
    for name in ("hgk", "sgk", "opt"):
        ts, t0, dc = model.GAITS[name]
        v_cf = float(model.speed(ts, t0, dc, OMEGA, ISOTROPIC))
        errs[name] = (ideal_speed(ts, t0, dc, ISOTROPIC, overlap_rule="mean") - v_cf) / v_cf
    assert abs(errs["sgk"]) <= 0.03
    assert -0.05 <= errs["hgk"] < -0.03 and -0.05 <= errs["opt"] < -0.03


def random_gaits(seed: int = 20100101) -> tuple[list, list]:
    """Seeded draws from the controller's box (theta_s [0, 2], theta_0 [-2, 2],
    d_c [0.05, 0.5]) until 20 walk in the closed form; also returns the non-walking draws."""
    rng = np.random.default_rng(seed)
    walking: list[tuple[float, float, float]] = []
    other: list[tuple[float, float, float]] = []
    while len(walking) < 20:
        g = (float(rng.uniform(0, 2)), float(rng.uniform(-2, 2)), float(rng.uniform(0.05, 0.5)))
        (walking if float(model.speed(*g, OMEGA)) > 0 else other).append(g)
    return walking, other


WALKING, NOT_WALKING = random_gaits()


@pytest.mark.parametrize("law", [ANISOTROPIC, ISOTROPIC], ids=["aniso", "iso"])
def test_twenty_random_walking_gaits_match_within_3_percent(law: ForceLaw) -> None:
    errs = []
    for g in WALKING:
        v_cf = float(model.speed(*g, OMEGA, law))
        v_td = ideal_speed(*g, law)
        if law is ANISOTROPIC:
            assert v_cf > 0
        if v_cf == 0.0:  # the draw walks for the anisotropic law only
            assert v_td == 0.0
            continue
        errs.append(rel_err(v_td, v_cf))
    assert len(errs) >= 10
    assert max(errs) <= 0.03, max(errs)


def test_swimming_and_missing_random_gaits_give_zero_in_both() -> None:
    preds = [model.predict(*g, OMEGA) for g in NOT_WALKING]
    assert sum(bool(p.swimming) for p in preds) >= 1  # the sample holds fluidised gaits
    assert sum(not bool(p.swimming) for p in preds) >= 1  # and slow phases missing the range
    for g in NOT_WALKING:
        assert ideal_speed(*g) == 0.0


@pytest.mark.parametrize("dc", [0.6, 0.75, 0.9])
def test_mean_overlap_rule_against_the_papers_linear_correction(dc: float) -> None:
    v_lin = float(model.speed(1.5, -0.5, dc))
    v_none = float(model.speed(1.5, -0.5, dc, overlap=False))
    v_mean = ideal_speed(1.5, -0.5, dc)
    assert 0.5 * v_none < v_mean <= v_lin * 1.001  # between s per period and the paper's line
    assert rel_err(v_mean, v_lin) <= 0.10
    v_sum = ideal_speed(1.5, -0.5, dc, overlap_rule="sum")
    assert rel_err(v_sum, v_none) <= 0.01  # summing everything is the uncorrected model


def test_overlap_rules_on_both_tripods_slow() -> None:
    adv = np.array([[1.0, 2.0, 2.0, 1.0, 1.0, 2.0]])  # A = {0, 3, 4} -> 1, B -> 2
    slow = np.ones_like(adv, dtype=bool)
    both, flag = body.combine_tripods(adv, slow, 6, "mean")
    assert flag.tolist() == [True] and both.tolist() == [1.5]
    one_fast_leg = slow.copy()
    one_fast_leg[0, 0] = False  # A still slow by majority
    assert body.combine_tripods(adv, one_fast_leg, 6, "mean")[0].tolist() == [1.5]
    only_a = slow.copy()
    only_a[:, list(body.TRIPOD_B)] = False
    total, flag = body.combine_tripods(adv, only_a, 6, "mean")
    assert flag.tolist() == [False] and total.tolist() == [3.0]
    assert body.combine_tripods(adv, slow, 6, "sum")[0].tolist() == [3.0]
    with pytest.raises(ValueError, match="overlap_rule"):
        body.combine_tripods(adv, slow, 6, "linear")


# -- the plant judges the grains from the legs' motion alone ----------------------------------
def spin_speed(omega: float, law: ForceLaw = ANISOTROPIC) -> float:
    t = np.linspace(0.0, 3 * 2 * math.pi / omega, 6001)
    traj = body.integrate_body(t, ideal.constant_spin_angles(t, omega, 0.3), law=law)
    return body.whole_cycle_speed(
        traj.t_s, traj.position_m, traj.leg_angle_rad[:, 0]
    ).average_speed_m_s


def test_constant_spin_above_the_critical_speed_swims() -> None:
    assert spin_speed(8.0) == 0.0  # the old gait-aware plant gave SGK's 8.29 cm/s here
    assert spin_speed(ANISOTROPIC.omega_fluid_rad_s * 1.02) == 0.0
    assert spin_speed(8.0, make_law("aniso", omega_fluid_rad_s=9.0)) > 0.0  # the cutoff did it


@pytest.mark.parametrize("omega", [3.0, 5.0])
def test_constant_spin_below_the_critical_speed_walks_as_predicted(omega: float) -> None:
    # both tripods always slow: the body moves at the mean rate, one step s per turn
    beta_i, beta_f, walks = ANISOTROPIC.solid_range(omega)
    assert bool(walks)
    s = ANISOTROPIC.radius_m * (math.sin(float(beta_f)) - math.sin(float(beta_i)))
    assert spin_speed(omega) == pytest.approx(s * omega / (2 * math.pi), rel=1e-6)


def firmware_clock_angles(
    gaits: list[tuple[float, float, float]], seconds: float, tick_hz: int = 1000
) -> tuple[np.ndarray, np.ndarray]:
    """Leg angles (N, T, 6) [rad] commanded by the firmware's fixed-point clock, one robot per
    gait, at omega = 8 rad/s."""
    ts, t0, dc = (np.array(x) for x in zip(*gaits, strict=True))
    n = len(gaits)
    clock = BuehlerClock(n)
    clock.load(np.arange(n), quantize_gaits(ts, t0, dc, OMEGA, tick_hz))
    clock.evaluate()
    steps = int(round(seconds * tick_hz))
    out = np.empty((n, steps + 1, 6))
    out[:, 0] = clock.angle_q24 * (2 * math.pi / ANGLE_ONE)
    running, stopping = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
    for k in range(1, steps + 1):
        clock.step(running, stopping)
        out[:, k] = clock.angle_q24 * (2 * math.pi / ANGLE_ONE)
    return np.arange(steps + 1) / tick_hz, out


def test_plant_speed_follows_the_firmware_clocks_duty_cycle() -> None:
    """Same slow-phase angles, different d_c: only the timing differs, and the plant sees it."""
    ts, t0 = 1.5, -0.5
    duties = [0.3, 0.38, 0.5, 0.7]
    t, ang = firmware_clock_angles([(ts, t0, d) for d in duties], 3 * 2 * math.pi / OMEGA)
    traj = body.integrate_body(t, ang)  # one batch, a robot per d_c
    speeds = [
        body.whole_cycle_speed(traj.t_s, traj.position_m[i], ang[i, :, 0]).average_speed_m_s
        for i in range(len(duties))
    ]
    for v, dc in zip(speeds, duties, strict=True):
        v_cf = float(model.speed(ts, t0, dc, OMEGA))
        if v_cf == 0.0:
            assert v == 0.0
        elif dc <= 0.5:
            assert rel_err(v, v_cf) <= 0.03
        # the fixed-point clock on its 1 ms grid gives the ideal profile's speed; with tripod
        # overlap the measured walking fraction of the first turn differs a little (~1 %)
        rel = 0.01 if dc <= 0.5 else 0.02
        assert v == pytest.approx(ideal_speed(ts, t0, dc), rel=rel, abs=1e-9)
    v30, v38, v50, v70 = speeds
    assert v30 == 0.0  # omega_s = 6.4 rad/s: fluidised, the robot swims
    assert v38 < v50 * 0.995  # the faster slow phase needs more force: shorter step
    assert v70 < 0.85 * v50  # tripod overlap (the linear correction gives 0.8 at d_c = 0.7)


# -- shapes, batching, incremental form --------------------------------------------------------
def test_two_tripod_columns_equal_six_legs() -> None:
    ts, t0, dc = model.GAITS["opt"]
    t = ideal.ideal_time_grid(dc, OMEGA, 2, 1e-3)
    six = ideal.ideal_leg_angles(t, ts, t0, dc, OMEGA)
    a = body.integrate_body(t, six).position_m
    b = body.integrate_body(t, six[:, [0, 1]]).position_m
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_batch_axis_equals_single_robot_runs() -> None:
    gaits = [model.GAITS[n] for n in ("hgk", "sgk", "opt")]
    t = np.linspace(0, 2.0, 2001)
    ang = np.stack([ideal.ideal_leg_angles(t, *g, OMEGA) for g in gaits])  # (3, T, 6)
    batch = body.integrate_body(t, ang).position_m
    assert batch.shape == (3, 2001)
    for i in range(3):
        np.testing.assert_allclose(batch[i], body.integrate_body(t, ang[i]).position_m, atol=1e-12)


def test_incremental_integrator_equals_whole_array() -> None:
    gaits = [model.GAITS[n] for n in ("hgk", "sgk", "opt")]
    t = np.arange(0, 1.6, 1e-3)
    ang = np.stack([ideal.ideal_leg_angles(t, *g, OMEGA) for g in gaits])
    whole = body.integrate_body(t, ang, max_step_s=None).position_m
    integ = body.BodyIntegrator(3)
    integ_w = body.BodyIntegrator(3)
    wrapped = (ang + np.pi) % (2 * np.pi) - np.pi  # the rig may hand over wrapped angles
    vel = np.gradient(ang, t, axis=1)
    out = np.empty((3, t.size))
    out_w = np.empty((3, t.size))
    for k in range(t.size):
        out[:, k] = integ.update(t[k], ang[:, k])
        out_w[:, k] = integ_w.update(t[k], wrapped[:, k], vel[:, k])
    np.testing.assert_allclose(out, whole, atol=1e-12)
    np.testing.assert_allclose(out_w, whole, rtol=0.02, atol=2e-4)  # grains judged by velocity
    assert integ.solid.shape == (3, 6) and integ.load_share.shape == (3, 6)


def test_integrator_takes_no_gait() -> None:
    with pytest.raises(TypeError):
        body.BodyIntegrator(1, 1.1, -0.5, 0.45)  # type: ignore[misc]
    assert not hasattr(body.BodyIntegrator, "set_gait")
    with pytest.raises(TypeError):
        body.integrate_body(np.arange(3.0), np.zeros((3, 6)), 1.1, -0.5, 0.45)  # type: ignore[misc]


def test_incremental_solid_flags_follow_speed_and_force() -> None:
    ts, t0, dc = model.GAITS["sgk"]
    integ = body.BodyIntegrator(1)
    t = np.arange(0, 2 * math.pi / OMEGA, 1e-3)
    ang = ideal.ideal_leg_angles(t, ts, t0, dc, OMEGA)
    seen, slow, share = [], [], []
    for k in range(t.size):
        integ.update(t[k], ang[k][None, :])
        seen.append(bool(integ.solid[0, 0]))
        slow.append(bool(integ.slow[0, 0]))
        share.append(float(integ.load_share[0, 0]))
    seen_a, slow_a = np.array(seen[1:]), np.array(slow[1:])
    wrapped = (ang[1:, 0] + np.pi) % (2 * np.pi) - np.pi
    inside = (wrapped > t0 - ts / 2 + 0.01) & (wrapped < t0 + ts / 2 - 0.01)  # slow phase
    outside = (wrapped < t0 - ts / 2 - 0.01) | (wrapped > t0 + ts / 2 + 0.01)
    assert seen_a[inside].all() and not seen_a[outside].any()  # the fast phase fluidises
    assert slow_a[inside].all() and not slow_a[outside].any()
    assert set(share) == {1.0}  # d_c < 0.5: never both tripods solid


def test_both_tripods_solid_share_the_load() -> None:
    share = body.load_shares(np.array([[True, False, True, False, False, False]]), 6)
    assert share.tolist() == [[0.5] * 6]
    assert body.load_shares(np.array([[True, False, False, True, False, False]]), 6).max() == 1.0


def test_validation() -> None:
    with pytest.raises(ValueError, match="overlap_rule"):
        body.BodyIntegrator(2, overlap_rule="linear")
    with pytest.raises(ValueError, match="6 legs or 2"):
        body.BodyIntegrator(2, n_legs=4)
    integ = body.BodyIntegrator(2)
    integ.update(0.0, np.zeros((2, 6)))
    with pytest.raises(ValueError, match="increase"):
        integ.update(0.0, np.zeros((2, 6)))


def test_reset_after_updates() -> None:
    integ = body.BodyIntegrator(1)
    t = np.arange(0, 0.2, 1e-3)
    ang = ideal.ideal_leg_angles(t, *model.GAITS["sgk"], OMEGA)
    for k in range(t.size):
        integ.update(t[k], ang[k][None, :])
    assert integ.position_m[0] > 0
    integ.reset(0.25)
    assert integ.position_m.tolist() == [0.25] and not integ.solid.any() and integ.slow.all()
    assert integ.update(1.0, ang[0][None, :]).tolist() == [0.25]  # first sample: no interval


def test_backward_rotation_moves_the_body_back() -> None:
    ts, t0, dc = model.GAITS["sgk"]
    t = np.linspace(0.0, 2 * 2 * math.pi / OMEGA, 3001)  # uniform: reversal mirrors intervals
    ang = ideal.ideal_leg_angles(t, ts, t0, dc, OMEGA)
    fwd = body.integrate_body(t, ang).position_m
    back = body.integrate_body(t, ang[::-1].copy()).position_m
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
    # the span each average is over: from the first kept boundary to the last whole cycle
    assert figs.window_s == pytest.approx((0.0, 10.0), abs=1e-9)
    assert skipped.window_s == pytest.approx((2.0, 10.0), abs=1e-9)
    assert short.window_s == (0.0, t[499])


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="6 legs or 2"):
        body.integrate_body(np.arange(3.0), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="increasing"):
        body.integrate_body(np.array([0.0, 1.0, 1.0]), np.zeros((3, 6)))
    with pytest.raises(ValueError, match="need t_s"):
        body.integrate_body(np.arange(3.0), np.zeros((4, 6)))
    with pytest.raises(ValueError, match="duty"):
        ideal.buehler_angle(0.0, 1.0, 0.0, 1.0, OMEGA)


# -- the gait-independent "measured" overlap rule ----------------------------------------------
@pytest.mark.parametrize("law", [ANISOTROPIC, ISOTROPIC], ids=["aniso", "iso"])
@pytest.mark.parametrize("name", ["hgk", "sgk", "opt"])
def test_measured_rule_named_gaits_within_3_percent(name: str, law: ForceLaw) -> None:
    ts, t0, dc = model.GAITS[name]
    v_cf = float(model.speed(ts, t0, dc, OMEGA, law))
    assert rel_err(ideal_speed(ts, t0, dc, law, overlap_rule="measured"), v_cf) <= 0.03


@pytest.mark.parametrize("law", [ANISOTROPIC, ISOTROPIC], ids=["aniso", "iso"])
def test_measured_rule_tracks_the_linear_correction_better_than_mean(law: ForceLaw) -> None:
    for dc in (0.55, 0.65, 0.75, 0.85, 0.95):
        v_lin = float(model.speed(1.5, -0.5, dc, OMEGA, law))
        e_meas = rel_err(ideal_speed(1.5, -0.5, dc, law, overlap_rule="measured"), v_lin)
        e_mean = rel_err(ideal_speed(1.5, -0.5, dc, law, overlap_rule="mean"), v_lin)
        assert e_meas < e_mean and e_meas <= 0.04, (dc, e_meas, e_mean)


@pytest.mark.parametrize("law", [ANISOTROPIC, ISOTROPIC], ids=["aniso", "iso"])
def test_measured_rule_leaves_walking_gaits_below_half_duty_alone(law: ForceLaw) -> None:
    for g in WALKING[:8]:
        v_mean = ideal_speed(*g, law, overlap_rule="mean")
        assert ideal_speed(*g, law, overlap_rule="measured") == pytest.approx(v_mean, abs=1e-12)


def test_walk_fraction_is_measured_from_the_motion() -> None:
    ts, t0, dc = 1.5, -0.5, 0.7
    period = 2 * math.pi / OMEGA
    t = ideal.ideal_time_grid(dc, OMEGA, 3, 5e-4)
    ang = ideal.ideal_leg_angles(t, ts, t0, dc, OMEGA)
    adv, slow, _ = body.interval_step(ang[:-1], ang[1:], np.diff(t)[:, None], ANISOTROPIC)
    f = body.walk_fractions(
        t, body.tripod_travel(np.diff(ang, axis=0), 6), body.tripod_slow(slow, 6)
    )
    assert f.shape == (t.size - 1, 2)
    late = t[1:] > 1.6 * period  # both tripods past their first whole turn
    np.testing.assert_allclose(f[late], dc, atol=1e-9)
    early = t[1:] < 0.5 * dc * period  # A slow from the start: fraction so far is 1
    np.testing.assert_allclose(f[early, 0], 1.0)
    spin = ideal.constant_spin_angles(t, 3.0)  # slow all the time, no clock
    f_spin = body.walk_fractions(
        t, body.tripod_travel(np.diff(spin, axis=0), 6), np.ones((t.size - 1, 2), dtype=bool)
    )
    np.testing.assert_allclose(f_spin, 1.0)
    spin_traj = body.integrate_body(t, spin, overlap_rule="measured").position_m
    np.testing.assert_allclose(spin_traj, body.integrate_body(t, spin).position_m, atol=1e-15)


@pytest.mark.parametrize("window", [body.WALK_WINDOW_SAMPLES, 300])
def test_measured_rule_incremental_equals_whole_array(window: int) -> None:
    gaits = [model.GAITS["hgk"], model.GAITS["opt"], (1.5, -0.5, 0.8)]
    t = np.arange(0, 2.0, 1e-3)
    ang = np.stack([ideal.ideal_leg_angles(t, *g, OMEGA) for g in gaits])
    kw = dict(overlap_rule="measured", window_samples=window)
    whole = body.integrate_body(t, ang, max_step_s=None, **kw).position_m
    integ = body.BodyIntegrator(3, **kw)
    out = np.empty((3, t.size))
    for k in range(t.size):
        out[:, k] = integ.update(t[k], ang[:, k])
    np.testing.assert_allclose(out, whole, atol=1e-12)
    mean = body.integrate_body(t, ang, max_step_s=None, overlap_rule="mean").position_m
    assert not np.allclose(whole, mean)
    expected = [g[2] for g in gaits] if window > 1000 else None
    if expected is not None:  # whole turns in the window: the commanded d_c is recovered
        want = np.repeat(np.array(expected)[:, None], 2, axis=1)
        np.testing.assert_allclose(integ.walk_fraction, want, atol=0.01)
    integ.reset()
    assert integ.walk_fraction.tolist() == [[1.0, 1.0]] * 3
    integ.update(0.0, ang[:, 0])
    integ.update(1e-3, ang[:, 1])
    np.testing.assert_allclose(integ.position_m, whole[:, 1], atol=1e-15)


def test_measured_rule_weights_and_validation() -> None:
    adv = np.array([[1.0, 2.0, 2.0, 1.0, 1.0, 2.0]])  # A -> 1, B -> 2
    slow = np.ones_like(adv, dtype=bool)
    frac = np.array([[0.6, 1.0]])
    got, _ = body.combine_tripods(adv, slow, 6, "measured", frac)
    assert got.tolist() == [pytest.approx(0.7 * 1.0 + 0.5 * 2.0)]
    with pytest.raises(ValueError, match="walk_fraction"):
        body.combine_tripods(adv, slow, 6, "measured")
    with pytest.raises(ValueError, match="window_samples"):
        body.BodyIntegrator(1, overlap_rule="measured", window_samples=0)


def _interval_by_the_range(law: ForceLaw, a: float, b: float, omega: float) -> tuple:
    """The per-interval rule written out from the law's public range (the test's oracle)."""
    lo, hi, ok = (float(v) for v in law.solid_range(np.array(omega)))
    ok = bool(ok)
    two_pi = 2.0 * math.pi
    start = min(a, b)
    a_w = start - two_pi * math.floor((start + math.pi) / two_pi)
    b_w = a_w + abs(b - a)
    adv = 0.0
    for turn in range(2):
        low, high = max(a_w, lo + two_pi * turn), min(b_w, hi + two_pi * turn)
        if ok and high > low + 1e-12:
            adv += math.sin(high) - math.sin(low)
    end = wrap_pi(b)
    return (
        adv * law.radius_m * np.sign(b - a),
        not bool(law.fluidised(omega)),
        ok and lo <= end <= hi,
    )


@pytest.mark.parametrize("law", [ANISOTROPIC, ISOTROPIC], ids=["aniso", "iso"])
@settings(max_examples=300, deadline=None)
@given(
    omega=st.floats(-6.0, 6.0),
    where=st.sampled_from(["inside", "at_lo", "at_hi", "anywhere"]),
    offset=st.floats(-3e-7, 3e-7),
    width=st.floats(0.0, 0.02),
    turns=st.integers(-3, 3),
)
def test_interval_near_and_far_from_the_range_ends(
    law: ForceLaw, omega: float, where: str, offset: float, width: float, turns: int
) -> None:
    """Whether or not the exact range is evaluated (it is skipped well inside the range),
    the slow and solid flags are the rule's exactly and the advance agrees to float
    rounding, also within 3e-7 rad of the range's ends."""
    lo, hi, ok = (float(v) for v in law.solid_range(np.array(omega)))
    mid = 0.5 * (lo + hi) if ok else 0.3
    a = {"inside": mid, "at_lo": lo + offset, "at_hi": hi + offset - width,
         "anywhere": mid + 100 * offset}[where] + 2.0 * math.pi * turns  # fmt: skip
    b = a + width
    adv, slow, solid = interval_step(np.array([a]), np.array([b]), 1e-3, law, np.array([omega]))
    want = _interval_by_the_range(law, a, b, omega)
    assert (bool(slow[0]), bool(solid[0])) == want[1:]
    assert adv[0] == pytest.approx(want[0], rel=1e-9, abs=1e-14)
