"""Compiled-tick figures (prints figures, asserts nothing).

Run: ``python benchmarks/bench_kernels.py [--ticks 100000]``. Measured side by side in one
run: one robot with the CAN stack and the terrain rig (ticks/s, x real time), event-driven
(one kernel call up to the next CAN event) against tick by tick (one kernel call per
tick); the batch rig (firmware + board + terrain, no CAN) at N = 1, 100, 3321 and
100 000 (robot-ticks/s and the batch's array memory). Figures from before the kernels are
in docs/performance.md (measured with the numpy tick on the same machine).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from firmware.config import PRESETS, FirmwareConfig
from firmware.emulator import Emulator
from firmware.states import ModeRequest
from host_tools.rig import BatchRig, TerrainRig

CFG = FirmwareConfig(watchdog_timeout_ms=0)


def _emulator_rate(ticks: int, chunk: int) -> float:
    emu = Emulator(firmware_config=CFG, channel=f"bench-kernels-{chunk}")
    emu.max_chunk_ticks = chunk
    TerrainRig(emu)
    fw = emu.firmware
    fw.stage_gait(0, PRESETS["sgk"], 1)
    emu.step(2)
    fw.stage_mode(0, ModeRequest.STAND)
    emu.step(1)
    fw.stage_mode(0, ModeRequest.RUN)
    emu.step(2000)
    t0 = time.perf_counter()
    emu.step(ticks)
    rate = ticks / (time.perf_counter() - t0)
    emu.close()
    return rate


def _batch(n: int, ticks: int) -> tuple[float, int]:
    b = BatchRig(n, CFG)
    fw, g = b.firmware, PRESETS["sgk"]
    fw.stage_gait_arrays(np.arange(n), g.theta_s, g.theta_0, g.d_c, g.omega, 1)
    b.run(2)
    for r in range(n):
        fw.stage_mode(r, ModeRequest.STAND)
    b.run(1)
    for r in range(n):
        fw.stage_mode(r, ModeRequest.RUN)
    b.run(200)
    t0 = time.perf_counter()
    b.run(ticks)
    rate = n * ticks / (time.perf_counter() - t0)
    arrays = [*fw.fw, *fw.consts, *b.board.state, *b.body.state, *fw.clock.state]
    return rate, sum(a.nbytes for a in arrays)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ticks", type=int, default=100_000)
    args = ap.parse_args()
    ev = _emulator_rate(args.ticks, 1000)
    one = _emulator_rate(max(1, args.ticks // 10), 1)
    print("one robot, CAN stack + terrain rig, 1 kHz")
    print(f"  event-driven : {ev:12,.0f} ticks/s  ({ev / 1000:6.1f}x real time)")
    print(f"  tick by tick : {one:12,.0f} ticks/s  ({one / 1000:6.1f}x real time)")
    print("batch rig (firmware + board + terrain, no CAN), both cores")
    for n, ticks in ((1, 20_000), (100, 5_000), (3321, 1_000), (100_000, 100)):
        rate, mem = _batch(n, ticks)
        print(f"  N = {n:7d}: {rate:14,.0f} robot-ticks/s   state {mem / 2**20:9.1f} MiB")


if __name__ == "__main__":
    main()
