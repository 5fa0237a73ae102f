"""Tracking on the emulated board (no ground load): the firmware's PD loop follows the clock.

Issue 2, section 8: running SGK at omega = 8 rad/s, after the first cycle every leg's
tracking error (true leg angle vs the clock's commanded angle) stays below 0.05 rad RMS and
0.15 rad peak. The figures are printed (pytest -s) for the record.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware.board.board import Board, BoardConfig
from firmware.config import PRESETS, FirmwareConfig, Gait
from firmware.core import Firmware
from firmware.fixedpoint import ANGLE_ONE
from firmware.states import ModeRequest, State

TAU = 2 * math.pi


def track(
    gait: Gait, cfg: FirmwareConfig, cycles: float = 3.0, speeds: list | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Run ``gait`` closed loop on the board; per-leg RMS and peak error [rad] after cycle 1.

    With ``speeds``, the legs' true speeds (6,) [rad/s] after each tick are appended to it.
    """
    board = Board(n_robots=1, config=BoardConfig(), tick_us=cfg.consts.tick_us)
    fw = Firmware(cfg)
    fw.tick(board.encoder_counts)
    assert fw.stage_gait(0, gait, 1) == 0 and fw.stage_mode(0, ModeRequest.STAND) == 0

    def step() -> None:
        fw.feed_watchdog(0)
        board.step(fw.tick(board.encoder_counts))

    step()
    assert fw.stage_mode(0, ModeRequest.RUN) == 0
    for _ in range(5000):
        if fw.state[0] == State.RUN:
            break
        step()
    assert fw.state[0] == State.RUN
    hz = cfg.consts.tick_hz
    period = round(TAU / gait.omega * hz)
    # the error both where the firmware samples it (start of the tick) and one tick later
    errors = np.empty((2, round(cycles * period), 6))
    for k in range(errors.shape[1]):
        fw.feed_watchdog(0)
        sampled = board.leg_angle_rad[0].copy()
        pwm = fw.tick(board.encoder_counts)
        ref = fw.theta_ref_q24[0] * (TAU / ANGLE_ONE)  # the clock's command for this tick
        board.step(pwm)
        errors[0, k] = ref - sampled
        errors[1, k] = ref - board.leg_angle_rad[0]
        if speeds is not None and k >= period:
            speeds.append(board.leg_velocity_rad_s[0].copy())
    assert fw.state[0] == State.RUN and fw.faults[0] == 0
    after = errors[:, period:]
    return np.sqrt((after**2).mean(axis=1)).max(axis=0), np.abs(after).max(axis=(0, 1))


def test_sgk_tracking_on_the_emulated_motors_meets_the_bound():
    rms, peak = track(PRESETS["sgk"], FirmwareConfig())
    print(
        f"\nSGK omega=8 at 1 kHz: RMS per leg {np.round(rms, 4).tolist()} rad, "
        f"peak per leg {np.round(peak, 4).tolist()} rad"
    )
    assert np.all(rms < 0.05)
    assert np.all(peak < 0.15)


@pytest.mark.parametrize("name", ["hgk", "opt"])
def test_other_presets_track_as_well(name):
    rms, peak = track(PRESETS[name], FirmwareConfig(), cycles=2.0)
    print(f"\n{name.upper()} omega=8: RMS max {rms.max():.4f} rad, peak max {peak.max():.4f} rad")
    assert np.all(rms < 0.05) and np.all(peak < 0.15)


def test_tracking_fails_the_bound_with_a_useless_gain():
    """The bound is not vacuous: a weak loop misses it."""
    rms, peak = track(
        PRESETS["sgk"], FirmwareConfig(kp=0.5, kd=0.0, stall_error_rad=6.0), cycles=2.0
    )
    assert rms.max() > 0.05 or peak.max() > 0.15


@pytest.mark.parametrize("name", ["hgk", "sgk", "opt"])
def test_legs_never_turn_backwards_while_running(name):
    """The loop is damped enough that no leg chatters backwards in its slow phase.

    A PD loop can meet the angle bound while its velocity rings through zero every few ticks;
    on sand that would undo rotary walking (the plant counts backward rotation), so the true
    leg speed must stay positive all cycle long, and not far below the slow-phase speed.
    """
    gait = PRESETS[name]
    speeds: list = []
    track(gait, FirmwareConfig(), cycles=2.0, speeds=speeds)
    v = np.array(speeds)
    assert v.min() > 0.5 * min(gait.omega_s, gait.omega_f), v.min()
