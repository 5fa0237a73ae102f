"""Test helpers shared by the firmware-core tests: a Firmware on ideal motors.

Not a test module (pytest collects only ``test_*.py``); the tests import it by name.
"""

from __future__ import annotations

import math

import numpy as np

from firmware.config import PRESETS, FirmwareConfig, Gait
from firmware.core import Firmware
from firmware.fixedpoint import ANGLE_ONE
from firmware.states import ModeRequest, ResultCode, State

TAU = 2 * math.pi
CFG = FirmwareConfig(watchdog_timeout_ms=0, stand_speed=8.0)
SGK, HGK, OPT = PRESETS["sgk"], PRESETS["hgk"], PRESETS["opt"]


def ideal_counts(fw: Firmware) -> np.ndarray:
    """Encoder readings of a perfect motor that sits exactly at the commanded angle."""
    out = np.zeros((fw.n_robots, 6), np.int64)
    for r in range(fw.n_robots):
        c = fw.config(r).consts
        leg = fw.theta_ref_q24[r] - np.array(c.zero_offset_q24)
        motor = np.array(c.direction_sign) * leg
        out[r] = np.floor_divide(motor * c.counts_per_leg_turn + ANGLE_ONE // 2, ANGLE_ONE)
    return (out % 65536).astype(np.uint16)


class Rig:
    """A firmware on ideal motors (the encoders follow the reference)."""

    def __init__(self, cfg: FirmwareConfig = CFG, n: int = 1):
        self.fw = Firmware(cfg, n)
        self.counts = np.zeros((n, 6), np.uint16)
        self.pwm = self.tick()

    def tick(self, counts: np.ndarray | None = None) -> np.ndarray:
        pwm = self.fw.tick(self.counts if counts is None else counts).copy()
        self.counts = ideal_counts(self.fw)
        return pwm

    def ticks(self, n: int) -> np.ndarray:
        refs = np.empty((n + 1, self.fw.n_robots, 6), np.int64)
        refs[0] = self.fw.theta_ref_q24
        for k in range(n):
            self.tick()
            refs[k + 1] = self.fw.theta_ref_q24
        return refs

    def run_fed(self, gait: Gait, limit: int = 20_000) -> None:
        """Upload ``gait``, STAND, RUN, feeding the watchdog every tick until RUN is reached."""
        fw = self.fw
        assert fw.stage_gait(0, gait, 1) == ResultCode.ACCEPTED
        assert fw.stage_mode(0, ModeRequest.STAND) == ResultCode.ACCEPTED
        self.tick()
        assert fw.stage_mode(0, ModeRequest.RUN) == ResultCode.ACCEPTED
        for _ in range(limit):
            if fw.state[0] == State.RUN:
                return
            fw.feed_watchdog(0)
            self.tick()
        raise AssertionError("never reached RUN")

    def until(self, state: State, limit: int = 20_000) -> int:
        for k in range(limit):
            if self.fw.state[0] == state:
                return k
            self.tick()
        raise AssertionError(f"never reached {state!r}; state {State(int(self.fw.state[0]))!r}")


def rig_in(state: State, cfg: FirmwareConfig = CFG) -> Rig:
    rig = Rig(cfg)
    fw = rig.fw
    if state == State.IDLE:
        return rig
    if state == State.FAULT:
        fw.stage_estop(0)
        rig.tick()
        return rig
    assert fw.stage_gait(0, SGK, 1) == ResultCode.ACCEPTED
    assert fw.stage_mode(0, ModeRequest.STAND) == ResultCode.ACCEPTED
    rig.tick()
    if state == State.STAND:
        return rig
    assert fw.stage_mode(0, ModeRequest.RUN) == ResultCode.ACCEPTED
    rig.until(State.RUN)
    rig.ticks(100)
    if state == State.RUN:
        return rig
    assert fw.stage_mode(0, ModeRequest.STOP) == ResultCode.ACCEPTED
    rig.tick()
    assert fw.state[0] == State.STOPPING
    return rig
