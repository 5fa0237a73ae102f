"""Firmware tick rate and closed-loop real-time factors (prints figures, asserts nothing).

Run: ``python benchmarks/bench_firmware.py [--seconds 1.0]``.

Figures, each measured side by side in this one run:

* ``Firmware.tick()`` alone in RUN (SGK), for N = 1, 100 and 10 000 robots: ticks/s and
  robot-ticks/s (the leading robot axis at work), and the peak memory tracemalloc sees
  during 100 ticks (numpy temporaries would show up here, growing with N);
* one robot closed loop on the emulated board (firmware + motors), with the CAN stack
  (the ``Emulator``), and with the terrain rig: real-time factor at 1 kHz;
* the batch against one robot at a time: the same robot-ticks of firmware + board, as one
  N = 1000 batch or as 1000 single-robot loops (extrapolated from a timed slice).
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from collections.abc import Callable

import numpy as np

from firmware.board.board import Board
from firmware.config import PRESETS, FirmwareConfig
from firmware.core import Firmware
from firmware.emulator import Emulator
from firmware.states import ModeRequest
from host_tools.rig import TerrainRig

CFG = FirmwareConfig(watchdog_timeout_ms=0)


def _rate(step: Callable[[], None], seconds: float) -> float:
    """Calls per second of ``step`` over about ``seconds``."""
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(50):
            step()
        n += 50
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def _peak_bytes(fw: Firmware, counts: np.ndarray, ticks: int = 100) -> int:
    """Peak traced allocation [bytes] above the start while ``ticks`` ticks run."""
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for _ in range(ticks):
            fw.tick(counts)
        return tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()


def _running(n: int) -> tuple[Firmware, Board]:
    fw, board = Firmware(CFG, n), Board(n, tick_us=CFG.consts.tick_us)
    idx = np.arange(n)
    g = PRESETS["sgk"]
    fw.stage_gait_arrays(
        idx,
        *(np.full(n, v) for v in (g.theta_s, g.theta_0, g.d_c, g.omega)),
        np.ones(n, dtype=np.int64),
    )
    board.step(fw.tick(board.encoder_counts))
    for r in range(n):
        fw.stage_mode(r, ModeRequest.STAND)
    board.step(fw.tick(board.encoder_counts))
    for r in range(n):
        fw.stage_mode(r, ModeRequest.RUN)
    for _ in range(1500):
        board.step(fw.tick(board.encoder_counts))
    return fw, board


def _emulator(rig: bool) -> Emulator:
    emu = Emulator(firmware_config=CFG, channel=f"bench-{rig}")
    if rig:
        TerrainRig(emu)
    fw = emu.firmware
    fw.stage_gait(0, PRESETS["sgk"], 1)
    emu.step(2)
    fw.stage_mode(0, ModeRequest.STAND)
    emu.step(1)
    fw.stage_mode(0, ModeRequest.RUN)
    emu.step(1500)
    return emu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="time per figure [s]")
    args = ap.parse_args()
    s = args.seconds
    tick_hz = CFG.consts.tick_hz

    print("Firmware.tick() in RUN (SGK):")
    for n in (1, 100, 10_000):
        fw, board = _running(n)
        counts = board.encoder_counts.copy()
        r = _rate(lambda fw=fw, counts=counts: fw.tick(counts), s)
        peak = _peak_bytes(fw, counts)
        print(
            f"  N={n:>6}: {r:>10.0f} ticks/s  {r * n:>12.3g} robot-ticks/s  "
            f"peak alloc/100 ticks {peak:>6} B"
        )

    print(f"One robot closed loop at {tick_hz} Hz (real-time factor = ticks/s / {tick_hz}):")
    fw, board = _running(1)
    r = _rate(lambda: board.step(fw.tick(board.encoder_counts)), s)
    print(f"  firmware + board            {r:>8.0f} ticks/s  x{r / tick_hz:.1f} real time")
    for rig in (False, True):
        emu = _emulator(rig)
        r = _rate(lambda emu=emu: emu.step(1), s)
        label = "emulator (+ CAN stack) + rig" if rig else "emulator (+ CAN stack)"
        print(f"  {label:<28}{r:>8.0f} ticks/s  x{r / tick_hz:.1f} real time")
        emu.close()

    n = 1000
    fw, board = _running(n)
    batch = _rate(lambda: board.step(fw.tick(board.encoder_counts)), s) * n
    fw1, board1 = _running(1)
    single = _rate(lambda: board1.step(fw1.tick(board1.encoder_counts)), s)
    print(f"Batch of {n} vs one robot at a time (firmware + board):")
    print(f"  batch {batch:.3g} robot-ticks/s, one at a time {single:.3g}: x{batch / single:.0f}")


if __name__ == "__main__":
    main()
