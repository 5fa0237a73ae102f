"""The client's exchanges with its board: one sender at a time, and answers matched to questions.

- :class:`_SendGate`: the client's one sender at a time, e-stops first.
- A command's CMD_ACK is its own when the type, counter and CRC byte (AckedCrc) are the
  frame's and it was not on the bus before the frame went out; the first such answer is the
  one (:meth:`Exchange.transact`).
- A BOARD_INFO answers the queries sent before it was (:meth:`Exchange.query`): one already on
  the bus when a query went out (another host's answer, or this one's to an earlier try,
  still in the receive queue) is older than what was asked and would give a stale counter.
- "Before" is told from the frames' timestamps where the bus stamps them with this machine's
  wall clock (:class:`_BusClock`); elsewhere it is not told (no answer is refused for it).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from collections.abc import Iterator

import can

from host_tools.errors import CommandTimeout
from host_tools.logs.messages import (
    Ack,
    AdaptSequences,
    ConfigPage,
    DeviceInfo,
    Sequences,
    SessionInfo,
)

InfoRecord = DeviceInfo | Sequences | AdaptSequences | ConfigPage | SessionInfo
#: buses (by class, or a base class) that stamp each frame with this machine's wall clock
#: when it is put on the bus or received (virtual, socketcan's kernel stamps, the served
#: bus's server, UDP multicast): their stamps are compared with a query's send time as such.
#: A bus that wraps one of them says so with a true ``stamps_host_clock`` attribute.
HOST_CLOCK_BUSES = frozenset({"VirtualBus", "SocketcanBus", "RemoteBus", "UdpMulticastBus"})
#: [s] on other buses, the delays (read time - stamp) of the frames read this long ago
#: at most tell the stamps' offset from this machine's clock (a short horizon: clocks drift)
_DELAY_HORIZON_S = 1.0
#: [s] ... and the stamps count as this machine's clock when the least of them is in [0, this]
_HOST_CLOCK_WITHIN_S = 0.005
#: [s] on such another bus, a frame counts as sent before a query only if it was this much
#: earlier still (its clock may have drifted since the delays were read)
_BEFORE_MARGIN_S = 0.0005
#: [s] the wall clock counts as set since a query when it and the monotonic clock disagree
#: by more than this on the time since
_CLOCK_STEP_S = 0.0005


class _BusClock:
    """Whether a received frame was on the bus before a query, from its timestamp, where
    the bus's stamps are this machine's wall clock: always for :data:`HOST_CLOCK_BUSES`;
    for another bus, when the least delay of the frames read in the last second is within
    0-5 ms (a hardware clock set to this machine's when the bus opened), moved by that
    delay. Fed every frame read, by the receive thread; "don't know" (no comparison)
    elsewhere, and across a step of the wall clock."""

    __slots__ = ("_delays", "_host_clock")

    def __init__(self, bus: can.BusABC) -> None:
        self._host_clock = bool(getattr(bus, "stamps_host_clock", False)) or any(
            c.__name__ in HOST_CLOCK_BUSES for c in type(bus).__mro__
        )
        self._delays: deque[tuple[float, float]] = deque(maxlen=4096)  # (monotonic, delay)

    def read(self, msg: can.Message) -> None:
        if msg.timestamp > 0 and not self._host_clock:
            self._delays.append((time.monotonic(), time.time() - msg.timestamp))

    def offset(self) -> tuple[float, float] | None:
        """[s] (what to add to a stamp to put it on this machine's clock, the margin to
        leave); None: unknown."""
        if self._host_clock:  # a frame stamped before the query was sent was sent before it
            return 0.0, 0.0
        since = time.monotonic() - _DELAY_HORIZON_S
        recent = [delay for at, delay in self._delays if at >= since]
        least = min(recent) if recent else None
        if least is None or not 0 <= least <= _HOST_CLOCK_WITHIN_S:
            return None
        return least, _BEFORE_MARGIN_S

    @staticmethod
    def sent_before(msg: can.Message, offset: tuple[float, float] | None, waiter: _Waiter) -> bool:
        """Whether ``msg`` (its stamp moved by ``offset``) was on the bus before
        ``waiter``'s query went out; False when that cannot be told."""
        if offset is None or msg.timestamp <= 0:
            return False
        stepped = (time.time() - waiter.asked_at) - (time.monotonic() - waiter.asked_mono)
        if abs(stepped) > _CLOCK_STEP_S:  # the wall clock was set meanwhile
            return False
        shift, margin = offset
        return msg.timestamp + shift < waiter.asked_at - margin


class _SendGate:
    """The client's one sender at a time, e-stops first: a sender marked ``urgent`` goes
    ahead of every ordinary sender waiting (heartbeats, commands, queries), as a CAN
    controller's e-stop mailbox wins arbitration over everything the host has queued."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._busy = False
        self._urgent = 0

    @contextlib.contextmanager
    def hold(self, urgent: bool = False) -> Iterator[None]:
        with self._cond:
            self._urgent += urgent
            try:
                while self._busy or (not urgent and self._urgent):
                    self._cond.wait()
            finally:
                self._urgent -= urgent
            self._busy = True
        try:
            yield
        finally:
            with self._cond:
                self._busy = False
                self._cond.notify_all()


class _Waiter:
    __slots__ = ("event", "ack", "info", "asked_at", "asked_mono")

    def __init__(self, asked_at: float = 0.0, asked_mono: float = 0.0) -> None:
        self.event = threading.Event()
        self.ack: Ack | None = None
        self.info: InfoRecord | None = None
        self.asked_at = asked_at  # [s, wall clock] when its query was sent
        self.asked_mono = asked_mono  # [s, time.monotonic()] the same moment


class Exchange:
    """Sends for one client on ``bus`` and matches the board's answers to what it asked
    (module doc). The client's receive thread hands it every frame (:meth:`read`) and every
    CMD_ACK and BOARD_INFO record of its node (:meth:`answer`)."""

    def __init__(self, bus: can.BusABC, node_id: int) -> None:
        self.bus = bus
        self.node_id = node_id
        self.clock = _BusClock(bus)  # which answer came after a question
        self._gate = _SendGate()
        self._lock = threading.Lock()
        self._acks: dict[tuple[int, int, int], _Waiter] = {}
        self._pages: dict[str, list[_Waiter]] = {}

    def send(self, msg: can.Message, urgent: bool = False) -> None:
        """Send a frame, one sender at a time; ``urgent`` (e-stops) goes ahead of every
        other frame waiting to be sent."""
        with self._gate.hold(urgent):
            self.bus.send(msg)

    def read(self, msg: can.Message) -> None:
        """A frame the client read (its timestamp teaches the bus clock)."""
        self.clock.read(msg)

    def answer(self, rec: Ack | InfoRecord, msg: can.Message) -> None:
        """A CMD_ACK or BOARD_INFO of this node, received as ``msg``: to its waiter(s)."""
        if isinstance(rec, Ack):
            with self._lock:
                waiter = self._acks.get((rec.msg_type, rec.seq, rec.crc or 0))
                if waiter is not None and (
                    waiter.ack is not None  # the first answer is the one
                    or _BusClock.sent_before(msg, self.clock.offset(), waiter)
                ):  # on the bus before the command went out: another frame's answer
                    waiter = None
            if waiter is not None:
                waiter.ack = rec
                waiter.event.set()
            return
        page = rec.page if isinstance(rec, ConfigPage) else type(rec).PAGES[0]
        with self._lock:
            waiting = self._pages.get(page, [])
            offset = self.clock.offset() if waiting else None
            answered = [w for w in waiting if not _BusClock.sent_before(msg, offset, w)]
            for w in answered:
                waiting.remove(w)
        for w in answered:
            w.info = rec
            w.event.set()

    def transact(
        self, msg_type: int, seq: int, msg: can.Message, what: str, timeout: float, urgent: bool
    ) -> Ack:
        """Send command ``msg`` and return its CMD_ACK; CommandTimeout (naming ``what``)
        after ``timeout`` s without it."""
        # the frame's answer names its type, counter and CRC byte (AckedCrc): another host's
        # command with the same counter has another CRC (or, the same bytes, the same answer)
        crc = msg.data[7] if len(msg.data) > 7 else 0
        waiter = _Waiter(time.time(), time.monotonic())  # an answer comes after the send
        key = (msg_type, seq, crc)
        with self._lock:
            self._acks[key] = waiter
        try:
            self.send(msg, urgent)
            if not waiter.event.wait(timeout):
                raise CommandTimeout(
                    f"no CMD_ACK for {what} (seq {seq}) from node {self.node_id} within {timeout} s"
                )
        finally:
            with self._lock:
                self._acks.pop(key, None)
        assert waiter.ack is not None
        return waiter.ack

    def query(
        self, msg: can.Message, pages: tuple[str, ...], timeout: float, tries: int
    ) -> list[InfoRecord]:
        """Send BOARD_QUERY ``msg`` for ``pages``, up to ``tries`` times until every page has
        come within ``timeout`` s of a try; the records in ``pages`` order (else
        CommandTimeout)."""
        for _ in range(tries):
            asked_at, asked_mono = time.time(), time.monotonic()  # the answer comes after
            waiters = {p: _Waiter(asked_at, asked_mono) for p in pages}
            with self._lock:
                for p, w in waiters.items():
                    self._pages.setdefault(p, []).append(w)
            try:
                self.send(msg)
                deadline = time.monotonic() + timeout
                if all(
                    w.event.wait(max(0.0, deadline - time.monotonic())) for w in waiters.values()
                ):
                    return [w.info for w in waiters.values() if w.info is not None]
            finally:
                with self._lock:
                    for p, w in waiters.items():
                        if w in self._pages.get(p, []):
                            self._pages[p].remove(w)
        raise CommandTimeout(
            f"no BOARD_INFO {', '.join(pages)} from node {self.node_id} within "
            f"{timeout} s ({tries} tries)"
        )
