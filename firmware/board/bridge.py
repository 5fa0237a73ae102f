"""Joins the emulated CAN controllers of a board to a python-can bus.

``receive()`` takes what is waiting on the python-can bus without blocking (``recv(0)``),
at most ``max_rx_per_tick`` frames per tick so that a flood cannot stall the control tick
(the rest waits for the next tick), and shows each frame to every controller's acceptance
filter. Error frames and CAN FD frames are dropped here: the emulated controller is classic
CAN only. ``transmit()`` sends, in bus order, the frames the :class:`BusSegment` lets
through this tick. A python-can send error is counted, never raised into the tick.
"""

from __future__ import annotations

from collections.abc import Sequence

import can

from firmware.board.can_controller import BusSegment, CanController, Frame


class CanBridge:
    """The wire between ``controllers`` (sharing ``segment``) and the python-can ``bus``."""

    def __init__(
        self,
        bus: can.BusABC,
        controllers: Sequence[CanController],
        segment: BusSegment,
        max_rx_per_tick: int = 256,
        send_timeout_s: float = 0.005,
    ) -> None:
        self.bus = bus
        self.controllers = list(controllers)
        self.segment = segment
        self.max_rx_per_tick = max_rx_per_tick
        self.send_timeout_s = send_timeout_s
        self.rx_frames = 0  # frames taken from the python-can bus
        self.rx_ignored = 0  # error / FD frames not shown to the controllers
        self.tx_frames = 0
        self.tx_errors = 0
        #: when a list, transmit() appends (tick, Frame) for every frame it sends
        self.frame_log: list[tuple[int, Frame]] | None = None

    def receive(self) -> int:
        """Move waiting frames from the bus into the controllers' RX FIFOs; returns count."""
        recv = self.bus.recv
        ctrls = self.controllers
        n = 0
        for _ in range(self.max_rx_per_tick):
            msg = recv(0.0)
            if msg is None:
                break
            n += 1
            if msg.is_error_frame or msg.is_fd:
                self.rx_ignored += 1
                continue
            frame = Frame(
                msg.arbitration_id,
                bytes(msg.data[: msg.dlc]),
                msg.is_extended_id,
                msg.is_remote_frame,
            )
            for ctrl in ctrls:
                ctrl.deliver(frame)
        self.rx_frames += n
        return n

    def transmit(self) -> int:
        """Send the frames the bus segment has released since the last call (in bus order);
        returns how many were sent."""
        sent = 0
        log = self.frame_log
        for tick, frame in self.segment.drain():
            if log is not None:
                log.append((tick, frame))
            msg = can.Message(
                arbitration_id=frame.can_id,
                data=frame.data,
                is_extended_id=False,
                dlc=len(frame.data),
            )
            try:
                self.bus.send(msg, timeout=self.send_timeout_s)
            except can.CanError:
                self.tx_errors += 1
            else:
                sent += 1
        self.tx_frames += sent
        return sent
