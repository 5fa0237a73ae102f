"""The host client's streams: telemetry samples, and the STATUS tick streams of one node.

MOTOR_TELEM, CLOCK_TELEM and LOAD_TELEM carry only the low 16 bits of the firmware tick (``TickLo``);
:class:`TickUnwrapper` extends them to a full tick count, anchored on STATUS.Tick (32 bits)
whenever a STATUS arrives. :class:`SampleStream` is the bounded, thread-safe FIFO of
timestamped samples the client's receive thread fills and user code drains.
:class:`StatusStreams` tells one board from two sources sending as the same node (the
client's and the monitor's conflict check).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

from host_tools.logs.messages import (
    TICK_LO_BITS,
    ClockSample,
    LoadSample,
    MotorSample,
    Status,
    StrokeEvent,
    unwrap_tick,
)

__all__ = ["TICK_LO_BITS", "SampleStream", "StatusStreams", "TelemetrySample", "TickUnwrapper"]

#: [s] a STATUS stream counts as another source's while it was heard this recently
CONFLICT_WINDOW_S = 1.0
#: [s] how far a STATUS's tick may be from its stream's prediction (elapsed x rate)
_STREAM_SLACK_S = 0.5


@dataclass(frozen=True)
class TelemetrySample:
    """A telemetry record with its firmware timestamp (tick since boot, and seconds)."""

    node_id: int
    tick: int  # [ticks] since boot, unwrapped
    time_s: float  # [s] tick * tick period
    record: MotorSample | ClockSample | LoadSample | StrokeEvent


class TickUnwrapper:
    """Extend 16-bit ``TickLo`` values to full tick counts, nearest to the last known tick.

    ``anchor(tick)`` sets the reference from a full count (STATUS.Tick); ``unwrap(tick_lo)``
    returns the full tick within half a wrap (32768 ticks) of the reference and moves the
    reference there. Before any anchor the first ``tick_lo`` is taken as is.
    """

    __slots__ = ("_ref",)

    def __init__(self) -> None:
        self._ref: int | None = None

    def anchor(self, tick: int) -> None:
        self._ref = tick

    def unwrap(self, tick_lo: int) -> int:
        full = unwrap_tick(tick_lo, self._ref)
        self._ref = full
        return full


class SampleStream:
    """Thread-safe bounded FIFO of telemetry samples (drops the oldest when full)."""

    def __init__(self, maxlen: int) -> None:
        self._items: deque[TelemetrySample] = deque(maxlen=maxlen)
        self._cond = threading.Condition()
        self.received = 0  # samples put since creation (dropped ones included)

    def put(self, sample: TelemetrySample) -> None:
        with self._cond:
            self._items.append(sample)
            self.received += 1
            self._cond.notify_all()

    def get(self, timeout: float | None = None) -> TelemetrySample | None:
        """Oldest sample, waiting up to ``timeout`` seconds; None if none came."""
        with self._cond:
            if not self._items and not self._cond.wait_for(lambda: bool(self._items), timeout):
                return None
            return self._items.popleft()

    def drain(self) -> list[TelemetrySample]:
        """Every buffered sample, oldest first; the buffer is emptied."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def iter(self, timeout: float = 1.0) -> Iterator[TelemetrySample]:
        """Yield samples as they come; stops after ``timeout`` seconds without one."""
        while (sample := self.get(timeout)) is not None:
            yield sample

    def __len__(self) -> int:
        return len(self._items)


def id_conflict_text(node: int) -> str:
    """What a STATUS with IdConflict set says of ``node``, in one line."""
    return (
        f"node {node} reports frames with its own identifiers that it did not "
        "send (IdConflict): another source is on the bus as this node"
    )


class StatusStreams:
    """The STATUS tick streams seen for one node. One board gives one stream whose tick
    advances with the wall clock; a board that restarts starts a new one and its old one
    falls silent (no conflict); a second source as the same node gives a second stream that
    goes on being heard after the other one started: that is a conflict."""

    __slots__ = ("_streams",)

    def __init__(self) -> None:
        #: per stream: [first heard, last heard (monotonic s), last tick, tick period s]
        self._streams: list[list[float]] = []

    def heard(self, st: Status, now: float) -> None:
        period = (st.tick_period_us or 1000) / 1e6
        slack = _STREAM_SLACK_S / period
        for x in self._streams:
            predicted = x[2] + (now - x[1]) / x[3]
            if abs(((st.tick - predicted + 2**31) % 2**32) - 2**31) <= slack:
                x[1], x[2], x[3] = now, st.tick, period
                return
        self._streams.append([now, now, st.tick, period])
        self._streams = [x for x in self._streams if now - x[1] <= CONFLICT_WINDOW_S][-4:]

    def describe(self, node: int, now: float) -> str | None:
        """One line naming two sources heard at once as ``node``, or None."""
        ticks = self.conflicting(now)
        if not ticks:
            return None
        return (
            f"two sources send as node {node}: STATUS ticks {' and '.join(map(str, ticks))} "
            "at once (a replayed log, or a second board with this node id)"
        )

    def conflicting(self, now: float) -> list[int]:
        """The last ticks of streams heard at once within the window ([] if none)."""
        live = [x for x in self._streams if now - x[1] <= CONFLICT_WINDOW_S]
        clash = {
            id(a): a
            for a in live
            for b in live
            if a is not b and a[0] <= b[0] < a[1]  # a was still heard after b started
        }
        if not clash:
            return []
        return [int(x[2]) for x in live]
