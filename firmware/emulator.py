"""The emulator: firmware + emulated board + CAN stack, joined to a python-can bus.

One control tick (:meth:`Emulator.step`), always in this order::

    bridge.receive()            frames from the python-can bus -> controller RX FIFOs
    stack.before_tick()         decode, validate whole, stage, queue acknowledgements
    pwm = firmware.tick(counts) the control tick (applies staged commands first)
    stack.after_tick()          queue status and telemetry
    bridge.transmit()           frames the bit rate lets through -> python-can bus
    pre_step_hooks(emulator)    e.g. the rig sets board.load_torque_nm
    board.step(pwm)             motor physics for one tick
    post_tick_hooks(emulator)

The tick period is the firmware configuration's at construction.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable, Sequence

import can
import numpy as np

from firmware.board.board import Board, BoardConfig
from firmware.board.bridge import CanBridge
from firmware.board.can_controller import BusSegment, CanController
from firmware.board.scheduler import LockstepScheduler, RealTimeScheduler, RunReport
from firmware.canstack import CanStack
from firmware.config import FirmwareConfig
from firmware.core import Firmware

Hook = Callable[["Emulator"], None]

DEFAULT_CHANNEL = "sandbot"
#: the real-time scheduler re-anchors rather than run a backlog longer than this [us]
MAX_LAG_US = 200_000


def _board_config_for(cfg: FirmwareConfig) -> BoardConfig:
    """A BoardConfig whose mounting and encoder match the firmware configuration."""
    names = {f.name for f in dataclasses.fields(BoardConfig)}
    shared = ("direction_sign", "zero_offset_rad", "counts_per_motor_rev", "gear_ratio")
    return BoardConfig(**{k: getattr(cfg, k) for k in shared if k in names})


class Emulator:
    """``n_robots`` SandBot boards on one CAN bus, with node ids ``node_ids`` (1..N by default).

    ``bus``: any python-can bus; by default an in-process ``virtual`` bus on ``channel``,
    which :meth:`close` shuts down (a bus passed in stays the caller's).
    """

    def __init__(
        self,
        n_robots: int = 1,
        node_ids: Sequence[int] | None = None,
        firmware_config: FirmwareConfig | None = None,
        board_config: BoardConfig | None = None,
        bus: can.BusABC | None = None,
        bitrate: int = 1_000_000,
        channel: str = DEFAULT_CHANNEL,
        rx_fifo_depth: int = 16,
        tx_queue_depth: int = 32,
    ) -> None:
        if node_ids is None:
            node_ids = list(range(1, n_robots + 1))
        node_ids = list(node_ids)
        if len(node_ids) != n_robots:
            raise ValueError(f"need {n_robots} node ids (got {len(node_ids)})")
        cfg = firmware_config if firmware_config is not None else FirmwareConfig()
        self.firmware = Firmware(cfg, n_robots)
        self.tick_us: int = 1_000_000 // cfg.tick_hz
        self.board = Board(n_robots, board_config or _board_config_for(cfg), self.tick_us)
        self.controllers = [CanController(node, rx_fifo_depth) for node in node_ids]
        self.segment = BusSegment(self.controllers, bitrate, self.tick_us)
        self.stack = CanStack(self.firmware, self.controllers, node_ids, tx_queue_depth)
        self._own_bus = bus is None
        self.bus: can.BusABC = (
            bus if bus is not None else can.Bus(interface="virtual", channel=channel)
        )
        self.bridge = CanBridge(self.bus, self.controllers, self.segment)
        self.node_ids = node_ids
        self.n_robots = n_robots
        self.bitrate = bitrate
        self.pre_step_hooks: list[Hook] = []
        self.post_tick_hooks: list[Hook] = []
        self.stop_event = threading.Event()
        self.last_pwm: np.ndarray | None = None  # PWM of the last tick, (N, 6)
        self._closed = False

    # -- stepping -----------------------------------------------------------------------------
    def _tick(self) -> None:
        self.bridge.receive()
        self.stack.before_tick()
        pwm = self.firmware.tick(self.board.encoder_counts)
        self.stack.after_tick()
        self.bridge.transmit()
        for hook in self.pre_step_hooks:
            hook(self)
        self.board.step(pwm)
        self.last_pwm = pwm
        for hook in self.post_tick_hooks:
            hook(self)

    def step(self, n_ticks: int = 1) -> None:
        """Run ``n_ticks`` control ticks back-to-back."""
        if self._closed:
            raise RuntimeError("emulator is closed")
        tick = self._tick
        for _ in range(n_ticks):
            tick()

    def run_lockstep(self, n_ticks: int) -> RunReport:
        """Run ``n_ticks`` ticks as fast as possible (stops early if ``stop_event`` is set)."""
        return LockstepScheduler(self._tick, self.tick_us, stop_event=self.stop_event).run(n_ticks)

    def run_realtime(self, seconds: float, stop_event: threading.Event | None = None) -> RunReport:
        """Run ``seconds`` of ticks paced to the wall clock (stops early on ``stop_event``)."""
        sched = RealTimeScheduler(
            self._tick,
            self.tick_us,
            stop_event=stop_event if stop_event is not None else self.stop_event,
            max_lag_us=MAX_LAG_US,
        )
        return sched.run_for(seconds)

    # -- lifetime -----------------------------------------------------------------------------
    def close(self) -> None:
        """Shut down the bus if the emulator created it (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.stop_event.set()
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self) -> Emulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
