"""The test bench in the real-time emulator: terrain under the legs, and its measurement.

:func:`start_bench` gives an :class:`~firmware.emulator.Emulator` the HIL rig
(:class:`~host_tools.rig.TerrainRig`, anisotropic or isotropic grains, or legs in the air)
and, with a bus, a bench node that publishes the body's position and speed in BENCH_BODY
every 100 ms (DBC node BENCH). The bench is an instrument beside the robot, not the robot:
its frames use a 29-bit id (``0x1BE0000 | node``) that no board's acceptance filter takes,
and it reads only the rig's body, never the firmware. ``sandbot monitor`` shows it;
``sandbot speed`` puts it beside the speed it computes from the legs.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable

import can

from firmware.emulator import Emulator
from firmware.jit import announce_first_compile
from host_tools.bench_frame import BENCH, build_bench_body
from host_tools.plant.forces import PRESETS
from host_tools.rig import TerrainRig, run_ticks_with_rig

TERRAINS = ("aniso", "iso", "none")
#: [s] BENCH_BODY period (the DBC's cycle time)
PERIOD_S = (BENCH.cycle_time or 100) / 1000
#: [s] the published speed is the body's advance over this long
SPEED_WINDOW_S = 1.0


class Bench:
    """The rig on ``emulator`` and, with ``bus``, its BENCH_BODY publisher thread."""

    def __init__(self, emulator: Emulator, terrain: str, bus: can.BusABC | None) -> None:
        if terrain not in TERRAINS:
            raise ValueError(f"terrain must be one of {', '.join(TERRAINS)} (got {terrain!r})")
        self.emulator = emulator
        # legs in the air: no rig at all, the emulator exactly as without a bench
        self.rig = None if terrain == "none" else TerrainRig(emulator, law=PRESETS[terrain])
        self.terrain = terrain
        self.bus = bus
        self._stop = threading.Event()
        self._seen: list[deque[tuple[float, float]]] = [deque() for _ in emulator.node_ids]
        self.frames_sent = 0
        self._thread: threading.Thread | None = None
        if bus is not None:
            self._thread = threading.Thread(target=self._loop, name="sandbot-bench", daemon=True)
            self._thread.start()

    def messages(self) -> list[can.Message]:
        """One BENCH_BODY per board, measured now (sans-IO; the thread sends these)."""
        if self.rig is None:
            return []
        board = self.emulator.board
        t_s, tick = board.now_us * 1e-6, board.timer.ticks
        out = []
        for r, node in enumerate(self.emulator.node_ids):
            x = float(self.rig.body_position_m[r])
            seen = self._seen[r]
            seen.append((t_s, x))
            while len(seen) > 1 and seen[0][0] < t_s - SPEED_WINDOW_S:
                seen.popleft()
            t0, x0 = seen[0]
            speed = (x - x0) / (t_s - t0) if t_s > t0 else 0.0
            out.append(build_bench_body(x, speed, tick, node))
        return out

    def _loop(self) -> None:
        assert self.bus is not None
        while not self._stop.wait(PERIOD_S):
            for msg in self.messages():
                try:
                    self.bus.send(msg)
                    self.frames_sent += 1
                except can.CanError:
                    pass  # a bench frame lost is a measurement missed, nothing more

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.bus is not None:
            self.bus.shutdown()
        if self.rig is not None:
            self.rig.close()


def start_bench(
    emulator: Emulator,
    terrain: str,
    open_bus: Callable[[], can.BusABC] | None,
    say: Callable[[str], object] | None = None,
) -> Bench:
    """The bench for ``sandbot emulate --terrain``: the rig, and a publisher on a bus of its
    own from ``open_bus`` (the same bus as the emulator's) unless the legs are in the air.
    ``say`` hears that the rig's kernels are being compiled (first run only)."""
    if say is not None:
        announce_first_compile(run_ticks_with_rig, say)
    bus = open_bus() if open_bus is not None and terrain != "none" else None
    return Bench(emulator, terrain, bus)
