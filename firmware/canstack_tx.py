"""The CAN stack's bounded software TX queue (lowest identifier first, telemetry dropped first).

The firmware's transmit path: :class:`TxQueue` holds the frames the stack queued after a
tick until the emulated controller's mailboxes take them (``CanController.tx_source`` is
``TxQueue.pop``). Acknowledgements and status are never dropped; telemetry is evicted,
oldest first, to make room for them, and counted in ``dropped`` (STATUS_COUNTERS.TxDropped).
"""

from __future__ import annotations

from typing import Any

from firmware import protocol as P
from firmware.board.can_controller import Frame

ACK_TYPE = P.CMD_ACK.msg_type
STATUS_TYPES = frozenset({P.STATUS.msg_type, P.STATUS_COUNTERS.msg_type, P.GAIT_STATUS.msg_type})
TELEMETRY_TYPES = frozenset({P.CLOCK_TELEM.msg_type, P.MOTOR_TELEM.msg_type})


class TxQueue:
    """Bounded software TX queue, released lowest identifier first (FIFO within an id).

    ``depth`` frames in all. Telemetry may use every slot but is evicted (oldest first) to
    make room for an acknowledgement or a status frame; ``room_for_ack()`` keeps
    ``status_reserve`` slots that acknowledgements cannot take, so status always fits.
    """

    def __init__(self, depth: int = 32, status_reserve: int = 3) -> None:
        if not isinstance(depth, int) or depth < status_reserve + 2:
            raise ValueError(f"depth must be an integer >= {status_reserve + 2} (got {depth!r})")
        self.depth = depth
        self.status_reserve = status_reserve
        self._items: list[list[Any]] = []  # [can_id, order, is_telemetry, frame]
        self._order = 0
        self._non_telemetry = 0
        self.dropped = 0  # telemetry frames dropped

    def __len__(self) -> int:
        return len(self._items)

    def room_for_ack(self) -> bool:
        """True if one more acknowledgement may be queued without risking a status frame."""
        return self._non_telemetry < self.depth - self.status_reserve

    def _evict_telemetry(self) -> bool:
        items = self._items
        oldest = -1
        for i, item in enumerate(items):
            if item[2] and (oldest < 0 or item[1] < items[oldest][1]):
                oldest = i
        if oldest < 0:
            return False
        del items[oldest]
        self.dropped += 1
        return True

    def push(self, frame: Frame) -> bool:
        """Queue ``frame``; returns False if it (telemetry only) was dropped."""
        msg_type = frame.can_id >> P.NODE_BITS
        items = self._items
        self._order += 1
        if msg_type in TELEMETRY_TYPES:
            if len(items) >= self.depth and not self._evict_telemetry():
                self.dropped += 1
                return False
            items.append([frame.can_id, self._order, True, frame])
            return True
        if msg_type in STATUS_TYPES:
            for item in items:  # coalesce with an older status of the same id
                if item[0] == frame.can_id:
                    item[3] = frame
                    return True
        if len(items) >= self.depth and not self._evict_telemetry():
            raise OverflowError(
                "TX queue full of acknowledgements and status (room_for_ack not honoured)"
            )
        items.append([frame.can_id, self._order, False, frame])
        self._non_telemetry += 1
        return True

    def pop(self) -> Frame | None:
        """Remove and return the queued frame with the lowest id (oldest first), or None."""
        items = self._items
        if not items:
            return None
        best = 0
        for i in range(1, len(items)):
            a, b = items[i], items[best]
            if a[0] < b[0] or (a[0] == b[0] and a[1] < b[1]):
                best = i
        item = items.pop(best)
        if not item[2]:
            self._non_telemetry -= 1
        return item[3]
