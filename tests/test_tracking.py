"""Tracking on the emulated board (no ground load): the firmware's PD loop follows the clock.

Issue 2, section 8: running SGK at omega = 8 rad/s, after the first cycle every leg's
tracking error (true leg angle vs the clock's commanded angle) stays below 0.05 rad RMS and
0.15 rad peak. The default gains depend on the tick rate (``config.DEFAULT_GAINS``); at every
rate from 250 Hz to 10 kHz the three presets meet that bound and no leg turns backwards.

The error is taken at one instant: the reference a tick returns is the clock's angle for the
*end* of that tick (the clock has already advanced), so it is compared with the leg angle
after the board has run the tick. (Against the angle at the start of the tick it would carry
a built-in lag of one tick of motion, 0.06 rad at 250 Hz in HGK's fast phase; that figure is
printed too.) The figures are printed (pytest -s) for the record.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from firmware.board.board import Board, BoardConfig
from firmware.config import PRESETS, FirmwareConfig, Gait
from firmware.core import Firmware
from firmware.fixedpoint import ANGLE_ONE
from firmware.states import ModeRequest, State

TAU = 2 * math.pi
RATES = [250, 500, 1000, 2000, 5000, 10000]
NAMES = ["hgk", "sgk", "opt"]


@dataclass
class Tracking:
    """Per lane: RMS and peak error [rad] (worst leg), the same against the tick-start angle,
    and the lowest true leg speed [rad/s], all after the first cycle."""

    rms: np.ndarray
    peak: np.ndarray
    rms_start: np.ndarray
    peak_start: np.ndarray
    min_speed: np.ndarray


def track(gaits: list[Gait], cfg: FirmwareConfig, cycles: float = 2.0) -> Tracking:
    """Run ``gaits`` (one per lane) closed loop on the board and measure after cycle 1.

    The STAND approach is allowed as long as half a turn at ``stand_speed`` takes (plus
    0.5 s), in ticks of ``cfg.tick_hz``; the measurement starts once every lane is in RUN.
    """
    n = len(gaits)
    board = Board(n_robots=n, config=BoardConfig(), tick_us=cfg.consts.tick_us)
    fw = Firmware(cfg, n)
    fw.tick(board.encoder_counts)
    for r, g in enumerate(gaits):
        assert fw.stage_gait(r, g, 1) == 0 and fw.stage_mode(r, ModeRequest.STAND) == 0

    def step() -> None:
        for r in range(n):
            fw.feed_watchdog(r)
        board.step(fw.tick(board.encoder_counts))

    step()
    for r in range(n):
        assert fw.stage_mode(r, ModeRequest.RUN) == 0
    hz = cfg.consts.tick_hz
    for _ in range(math.ceil((math.pi / cfg.stand_speed + 0.5) * hz)):
        if np.all(fw.state == State.RUN):
            break
        step()
    assert np.all(fw.state == State.RUN), fw.state
    period = round(TAU / min(g.omega for g in gaits) * hz)
    ticks = round(cycles * period)
    err = np.empty((ticks, n, 6))
    err_start = np.empty((ticks, n, 6))
    speeds = np.empty((ticks, n, 6))
    for k in range(ticks):
        for r in range(n):
            fw.feed_watchdog(r)
        start = board.leg_angle_rad.copy()
        pwm = fw.tick(board.encoder_counts)
        ref = fw.theta_ref_q24 * (TAU / ANGLE_ONE)  # the clock's angle for the tick's end
        board.step(pwm)
        err[k] = ref - board.leg_angle_rad
        err_start[k] = ref - start
        speeds[k] = board.leg_velocity_rad_s
    assert np.all(fw.state == State.RUN) and np.all(fw.faults == 0)

    def rms(e: np.ndarray) -> np.ndarray:
        return np.sqrt((e[period:] ** 2).mean(axis=0)).max(axis=1)

    def peak(e: np.ndarray) -> np.ndarray:
        return np.abs(e[period:]).max(axis=(0, 2))

    return Tracking(
        rms(err), peak(err), rms(err_start), peak(err_start), speeds[period:].min(axis=(0, 2))
    )


@functools.cache
def presets_at(tick_hz: int) -> Tracking:
    """HGK, SGK and OPT (lanes 0, 1, 2) with the default gains at ``tick_hz`` (cached: the
    tracking and the backwards tests share one run per rate)."""
    cfg = FirmwareConfig(tick_hz=tick_hz)
    res = track([PRESETS[name] for name in NAMES], cfg)
    print(
        f"\n{tick_hz} Hz (kp {cfg.kp}, kd {cfg.kd}): "
        + "; ".join(
            f"{name.upper()} {res.rms[i]:.4f}/{res.peak[i]:.4f} rad RMS/peak "
            f"(tick start {res.rms_start[i]:.4f}/{res.peak_start[i]:.4f}), "
            f"min speed {res.min_speed[i]:.2f} rad/s"
            for i, name in enumerate(NAMES)
        )
    )
    return res


def test_sgk_tracking_on_the_emulated_motors_meets_the_bound():
    res = track([PRESETS["sgk"]], FirmwareConfig(), cycles=3.0)
    print(f"\nSGK omega=8 at 1 kHz: RMS {res.rms[0]:.4f} rad, peak {res.peak[0]:.4f} rad")
    assert res.rms[0] < 0.05
    assert res.peak[0] < 0.15


@pytest.mark.slow
@pytest.mark.parametrize("tick_hz", RATES)
def test_presets_track_within_the_bound_at_every_tick_rate(tick_hz):
    res = presets_at(tick_hz)
    assert np.all(res.rms < 0.05), res.rms
    assert np.all(res.peak < 0.15), res.peak


def test_tracking_fails_the_bound_with_a_useless_gain():
    """The bound is not vacuous: a weak loop misses it."""
    res = track([PRESETS["sgk"]], FirmwareConfig(kp=0.5, kd=0.0, stall_error_rad=6.0))
    assert res.rms[0] > 0.05 or res.peak[0] > 0.15


@pytest.mark.slow
@pytest.mark.parametrize("tick_hz", RATES)
@pytest.mark.parametrize("name", NAMES)
def test_legs_never_turn_backwards_while_running(name, tick_hz):
    """The loop is damped enough that no leg chatters backwards in its slow phase.

    A PD loop can meet the angle bound while its velocity rings through zero every few ticks;
    on sand that would undo rotary walking (the plant counts backward rotation), so the true
    leg speed must stay positive all cycle long, and not far below the slow-phase speed.
    """
    gait = PRESETS[name]
    v_min = presets_at(tick_hz).min_speed[NAMES.index(name)]
    assert v_min > 0.5 * min(gait.omega_s, gait.omega_f), v_min


def test_gains_tuned_for_1_khz_ring_the_legs_backwards_at_250_hz():
    """Why the defaults depend on the tick rate: the 1 kHz gains at 250 Hz reverse the legs."""
    res = track([PRESETS["sgk"]], FirmwareConfig(tick_hz=250, kp=10.0, kd=0.06))
    assert res.min_speed[0] < 0.0
