"""The CAN stack's bounded software TX queue (lowest identifier first, telemetry dropped first).

The firmware's transmit path: :class:`TxQueue` holds the frames the stack queued after a
tick until the emulated controller's mailboxes take them. Acknowledgements and status are
never dropped; telemetry is evicted, oldest first, to make room for them, and counted in
``dropped`` (STATUS_COUNTERS.TxDropped). The queue is kernel state (``firmware.can_tx``);
this class is one robot's view of it, for the Python side of the stack and for tests.
"""

from __future__ import annotations

import numpy as np

from firmware import can_tx as cantx
from firmware import codec as P
from firmware.board.can_controller import Frame
from firmware.memory import kernel_view

ACK_TYPE = P.CMD_ACK.msg_type
STATUS_TYPES = frozenset({P.STATUS.msg_type, P.STATUS_COUNTERS.msg_type, P.GAIT_STATUS.msg_type})
TELEMETRY_TYPES = frozenset({P.CLOCK_TELEM.msg_type, P.MOTOR_TELEM.msg_type, P.LOAD_TELEM.msg_type})


def frame_kind(can_id: int) -> int:
    """cantx.KIND_* of a frame by its message type."""
    msg_type = can_id >> P.NODE_BITS
    if msg_type in TELEMETRY_TYPES:
        return cantx.KIND_TELEMETRY
    if msg_type in STATUS_TYPES:
        return cantx.KIND_STATUS
    return cantx.KIND_OTHER


class TxQueue:
    """Bounded software TX queue, released lowest identifier first (FIFO within an id).

    ``depth`` frames in all. Telemetry may use every slot but is evicted (oldest first) to
    make room for an acknowledgement or a status frame; ``room_for_ack()`` keeps
    ``status_reserve`` slots that acknowledgements cannot take, so status always fits.
    """

    def __init__(self, depth: int = 32, status_reserve: int = 3) -> None:
        if not isinstance(depth, int) or depth < status_reserve + 2:
            raise ValueError(f"depth must be an integer >= {status_reserve + 2} (got {depth!r})")
        self._bind(cantx.new_tx_state([0], depth, status_reserve), 0)

    @classmethod
    def of(cls, tx: np.recarray, robot: int) -> TxQueue:
        """Robot ``robot``'s queue in shared TX records (``cantx.tx_state_fields``)."""
        q = cls.__new__(cls)
        q._bind(tx, robot)
        return q

    def _bind(self, tx: np.recarray, robot: int) -> None:
        self.tx, self.robot = tx, robot
        self.depth, self.status_reserve = int(tx.depth[robot]), int(tx.reserve[robot])
        self._view = kernel_view(tx)
        self._q_len, self._dropped, self._non_tel = tx.q_len, tx.dropped, tx.non_tel

    @property
    def dropped(self) -> int:
        """Telemetry frames dropped."""
        return int(self._dropped[self.robot])

    @property
    def non_telemetry(self) -> int:
        """Acknowledgements and status frames queued."""
        return int(self._non_tel[self.robot])

    def __len__(self) -> int:
        return int(self._q_len[self.robot])

    def room_for_ack(self) -> bool:
        """True if one more acknowledgement may be queued without risking a status frame."""
        return bool(cantx.tx_room_for_ack(self._view, self.robot))

    def push(self, frame: Frame) -> bool:
        """Queue ``frame``; returns False if it (telemetry only) was dropped."""
        data = np.zeros(8, np.int64)
        data[: len(frame.data)] = np.frombuffer(frame.data, np.uint8)
        kind = frame_kind(frame.can_id)
        ok = bool(cantx.tx_push(self._view, self.robot, frame.can_id, len(frame.data), data, kind))
        if not ok and kind != cantx.KIND_TELEMETRY:
            raise OverflowError(
                "TX queue full of acknowledgements and status (room_for_ack not honoured)"
            )
        return ok

    def pop(self) -> Frame | None:
        """Remove and return the queued frame with the lowest id (oldest first), or None."""
        data = np.zeros(8, np.int64)
        can_id, dlc = cantx.tx_take(self._view, self.robot, data)
        if can_id < 0:
            return None
        return Frame(int(can_id), bytes(data[:dlc].astype(np.uint8)))
