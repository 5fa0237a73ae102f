"""Compile the numba kernels the suite uses, in parallel, before the test workers start.

On a cold cache (a fresh clone) every process that reaches a kernel before it is cached
compiles it itself: with ``-n auto`` both workers compiled the emulator's tick at the same
time, and each ``sandbot emulate`` child the suite starts compiled it once more. Run from
the conftest once per session (the xdist controller, or the only process), this compiles
each group in its own process, all at once, into the shared on-disk cache; every later
process loads the machine code. A warm cache costs one ``is_cached`` check per kernel.

``python tests/kernel_warmup.py GROUP`` is one child.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _emulator() -> None:
    """The emulator's event loop (run_ticks, the CAN side) and its tick-by-tick path."""
    from firmware.emulator import Emulator

    with Emulator(channel=f"warm-{uuid.uuid4().hex}") as emu:
        emu.step(3)
        emu.post_tick_hooks.append(lambda e: None)
        emu.step(1)  # tick_to_plant / tick_from_plant from Python


def _rig() -> None:
    """The emulator on terrain (run_ticks_with_rig) and the batch rig (run_batch_kernel)."""
    from firmware.emulator import Emulator
    from host_tools.rig import BatchRig, TerrainRig

    with Emulator(channel=f"warm-{uuid.uuid4().hex}") as emu:
        TerrainRig(emu)
        emu.step(3)
    BatchRig(1).run(2, threads=1)


def _firmware() -> None:
    """The firmware tick alone (Firmware.tick: firmware_tick_all) and the board model."""
    import numpy as np

    from firmware.board.board import Board
    from firmware.config import FirmwareConfig
    from firmware.core import Firmware

    cfg = FirmwareConfig()
    fw, board = Firmware(cfg, 1), Board(1, tick_us=cfg.consts.tick_us)
    board.step(fw.tick(np.asarray(board.encoder_counts)))


GROUPS: dict[str, Callable[[], None]] = {"emulator": _emulator, "rig": _rig, "firmware": _firmware}


def _cold() -> bool:
    from firmware import ticks
    from firmware.core import firmware_tick_all
    from firmware.jit import JIT_DISABLED, is_cached
    from host_tools import rig

    kernels = (ticks.run_ticks, rig.run_ticks_with_rig, rig.run_batch_kernel, firmware_tick_all)
    return not JIT_DISABLED and not all(is_cached(k) for k in kernels)


def warm_up() -> float:
    """Compile every group at once, each in its own process, if the cache is cold; the wall
    time it took [s] (0 when warm). Three groups of 15-30 s of compile CPU each: on two
    cores the three together take about half their sum."""
    if not _cold():
        return 0.0
    t0 = time.monotonic()
    path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "PYTHONPATH": path}
    children = [
        subprocess.Popen([sys.executable, __file__, g], env=env, stdout=subprocess.DEVNULL)
        for g in GROUPS
    ]
    for child in children:  # a failure shows again in the tests that use the kernel
        child.wait()
    return time.monotonic() - t0


if __name__ == "__main__":
    GROUPS[sys.argv[1]]()
