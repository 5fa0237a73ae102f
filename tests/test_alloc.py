"""The tick allocates no array memory: its traced peak does not grow with the robot count.

numpy reports its data buffers to tracemalloc, so any (N,) or (N, 6) temporary inside
``Firmware.tick()`` (a mask, a carry, a buffer numpy makes for a broadcasting or
mixed-dtype ufunc) shows up as a peak proportional to N. What remains is a few hundred bytes
of Python objects (array views, numpy scalars), the same for one robot or a thousand.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from firmware.board.board import Board
from firmware.config import PRESETS, FirmwareConfig
from firmware.core import Firmware
from firmware.states import ModeRequest, State

PEAK_BOUND_BYTES = 8 * 1024  # one (1000, 6) int64 temporary alone is 48 KB


def running(n: int, watchdog: bool) -> tuple[Firmware, list[np.ndarray]]:
    """``n`` robots in RUN (SGK) on the board, and a few encoder readings to replay."""
    cfg = FirmwareConfig(watchdog_timeout_ms=250 if watchdog else 0, stand_speed=8.0)
    fw, board = Firmware(cfg, n), Board(n, tick_us=cfg.consts.tick_us)
    g = PRESETS["sgk"]
    fw.stage_gait_arrays(np.arange(n), g.theta_s, g.theta_0, g.d_c, g.omega, 1)
    board.step(fw.tick(board.encoder_counts))
    for r in range(n):
        fw.stage_mode(r, ModeRequest.STAND)
    board.step(fw.tick(board.encoder_counts))
    for r in range(n):
        fw.stage_mode(r, ModeRequest.RUN)
    readings: list[np.ndarray] = []
    for _ in range(2000):
        if watchdog:
            for r in range(n):
                fw.feed_watchdog(r)
        board.step(fw.tick(board.encoder_counts))
        if np.all(fw.state == State.RUN):
            readings.append(board.encoder_counts.copy())
            if len(readings) == 3:
                break
    assert len(readings) == 3
    return fw, readings


def tick_peak_bytes(n: int, watchdog: bool) -> int:
    """Peak traced allocation [bytes] above the start while 100 RUN ticks run."""
    fw, readings = running(n, watchdog)
    for k in range(10):  # warm: the kernel's dispatcher caches its argument types
        fw.tick(readings[k % len(readings)])
    peaks = []
    # twice: the first traced round can include a one-time lazy allocation of the
    # interpreter or of numba (seen as ~3 kB in a fresh process, whatever N); an
    # allocation per tick that grows with N shows in both rounds
    for _ in range(2):
        tracemalloc.start()
        try:
            base = tracemalloc.get_traced_memory()[0]
            for k in range(100):
                if watchdog:
                    fw.feed_watchdog(k % n)
                fw.tick(readings[k % len(readings)])
            peaks.append(tracemalloc.get_traced_memory()[1] - base)
        finally:
            tracemalloc.stop()
    assert np.all(fw.state == State.RUN) and np.all(fw.faults == 0)
    return min(peaks)


@pytest.mark.parametrize("watchdog", [False, True], ids=["no-watchdog", "fed-watchdog"])
def test_tick_peak_allocation_is_small_and_independent_of_n(watchdog):
    one, many = tick_peak_bytes(1, watchdog), tick_peak_bytes(1000, watchdog)
    print(f"\npeak traced allocation over 100 ticks: N=1 {one} B, N=1000 {many} B")
    assert one < PEAK_BOUND_BYTES and many < PEAK_BOUND_BYTES
    assert abs(many - one) < 1024
