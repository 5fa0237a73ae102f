"""SandbotClient: drive one SandBot board over any python-can bus.

- Commands (``set_gait``, ``set_adaptive``, ``set_mode``, ``start``, ``stop``, ``estop``,
  ``clear``, ``configure``) block until the board's CMD_ACK with the same message type and sequence
  counter arrives; they return the :class:`~host_tools.logs.messages.Ack` (its ``values``: the
  command's values as the board holds them, quantised) or raise :class:`CommandRejected`
  (the reason, the board's state and the allowed range or next step) or
  :class:`CommandTimeout`. Every error is a :class:`~host_tools.errors.SandbotError`.
- Counters, session and retries: :mod:`host_tools.client.sequencing` (the counters are read
  from the board before each command; a lost CMD_ACK is answered by the same frame again,
  boundedly). Which CMD_ACK and BOARD_INFO answer which question:
  :mod:`host_tools.client.exchange`.
- One ordered view: every CMD_ACK names the tick from which its command took effect
  (``Ack.tick_lo``); :meth:`SandbotClient.wait_after` takes only a STATUS sent at or after
  it, so no outcome is judged from a frame older than the answer. :meth:`run` waits for
  RUN through the pending posture approach (bounded by pi / stand_speed), :meth:`rest`
  brings the board to rest in IDLE from any state, heartbeating meanwhile
  (:mod:`host_tools.client.workflow`).
- Two sources for one node (a replayed log, a second board with the same id) are seen in
  STATUS (the board's IdConflict flag, or two tick streams): :meth:`conflict` names it.
- ``read_device_info()`` and ``read_config()`` ask the board what it is and what it holds.
- A background thread sends HOST_HEARTBEAT every ``heartbeat_period_s`` while connected
  (``heartbeat=False`` disables it, e.g. to test the watchdog).
- Telemetry (MOTOR_TELEM, CLOCK_TELEM, LOAD_TELEM's load samples and stroke events)
  arrives as :class:`TelemetrySample` records with the
  firmware tick unwrapped to a full count (anchored on STATUS.Tick) and converted to
  seconds, in ``client.telemetry`` (a bounded stream; oldest samples go first when full).
- ``close()`` (or leaving the ``with`` block) stops the heartbeat thread and the notifier; a
  bus the client opened itself (:meth:`SandbotClient.open`) is shut down too.
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Callable

import can

from host_tools.client import frames as hp
from host_tools.client import workflow
from host_tools.client.exchange import Exchange
from host_tools.client.sequencing import MT, SequencedCommands
from host_tools.client.stream import (
    CONFLICT_WINDOW_S,
    SampleStream,
    StatusStreams,
    TelemetrySample,
    TickUnwrapper,
    id_conflict_text,
)
from host_tools.client.workflow import STATUS_PERIOD_S
from host_tools.errors import (
    ClientClosed,
    CommandRejected,
    CommandTimeout,
    NotReady,
    SandbotError,
    SourceConflict,
    StateError,
)
from host_tools.logs.messages import (
    Ack,
    AdaptSequences,
    ClockSample,
    ConfigPage,
    Counters,
    DeviceInfo,
    GaitStatus,
    LoadSample,
    MotorSample,
    Sequences,
    SessionInfo,
    Status,
    StrokeEvent,
)

__all__ = [
    "CONFLICT_WINDOW_S",
    "DEFAULT_HEARTBEAT_PERIOD_S",
    "STATUS_PERIOD_S",
    "ClientClosed",
    "CommandRejected",
    "CommandTimeout",
    "NotReady",
    "SampleStream",
    "SandbotClient",
    "SandbotError",
    "SourceConflict",
    "StateError",
    "StatusStreams",
    "TelemetrySample",
]

#: [s] the client's heartbeat period by default: the DBC's HOST_HEARTBEAT cycle time
DEFAULT_HEARTBEAT_PERIOD_S = hp.HEARTBEAT_PERIOD_S
#: transport losses a command or query survives: it is sent at most 1 + this many times
DEFAULT_RETRIES = 2


class SandbotClient(SequencedCommands):
    """Host-side driver of the board with ``node_id`` on ``bus`` (any python-can bus). Its
    queries and commands are :class:`~host_tools.client.sequencing.SequencedCommands`' (module doc)."""

    def __init__(
        self,
        bus: can.BusABC,
        node_id: int = 1,
        heartbeat_period_s: float = DEFAULT_HEARTBEAT_PERIOD_S,
        ack_timeout_s: float = 1.0,
        heartbeat: bool = True,
        telemetry_buffer: int = 100_000,
        resync: bool = True,
        own_bus: bool = False,
        retries: int = DEFAULT_RETRIES,
    ) -> None:
        hp.check_node(node_id)
        if not 0.001 <= heartbeat_period_s <= 10.0:
            raise ValueError(
                f"heartbeat_period_s must be in [0.001, 10] s (got {heartbeat_period_s})"
            )
        self.bus = bus
        self.node_id = node_id
        self.heartbeat_period_s = heartbeat_period_s
        self.ack_timeout_s = ack_timeout_s
        self.resync = resync  # read the board's counters before each command
        if not isinstance(retries, int) or not 0 <= retries <= 10:
            raise ValueError(f"retries must be an integer in [0, 10] (got {retries!r})")
        self.retries = retries
        #: frames sent for the last command (1: no retry); for tests and diagnostics
        self.last_attempts = 0
        self._own_bus = own_bus
        self._exchange = Exchange(bus, node_id)
        self._bus_clock = self._exchange.clock  # which answer came after a question
        self._cmd_lock = threading.Lock()
        self._seq_lock = threading.Lock()
        # e-stops carry a counter of the sender's choosing: start anywhere, so two hosts'
        # e-stops rarely share one (their acks are told apart by it)
        self._next_seq = {MT["ESTOP"]: random.randrange(256)}
        self._rejected_run = {}
        self._status_cond = threading.Condition()
        self._streams = StatusStreams()
        #: the board's session nonce this client joined (None: not yet)
        self.session = None
        #: the latest BOARD_INFO SESSION read (the board's count of frames as this node)
        self.session_info = None
        #: IdConflict was set in a STATUS within the conflict window (monotonic time)
        self._conflict_flag_at: float | None = None
        self.status: Status | None = None
        #: called with every STATUS of this node, in the receive thread (e.g. a log of states)
        self.on_status: Callable[[Status], None] | None = None
        self.counters: Counters | None = None
        self.gait_status: GaitStatus | None = None
        self.telemetry = SampleStream(telemetry_buffer)
        self.acks_received = 0
        self._ticks = TickUnwrapper()
        #: the latest firmware tick decoded from the board (telemetry or STATUS; None: none yet)
        self.last_tick: int | None = None
        self._tick_period_us = 1000
        self._hb_counter = 0
        self._closed = False
        self._stop = threading.Event()
        self._notifier = can.Notifier(bus, [self._on_message], timeout=0.05)
        self._hb_thread: threading.Thread | None = None
        if heartbeat:
            self._hb_thread = threading.Thread(
                target=self._heartbeat_loop, name=f"sandbot-heartbeat-{node_id}", daemon=True
            )
            self._hb_thread.start()

    @classmethod
    def open(
        cls,
        interface: str | None = None,
        channel: str | None = None,
        bitrate: int | None = None,
        node_id: int = 1,
        **kwargs: object,
    ) -> SandbotClient:
        """Open a bus (see :func:`host_tools.link.transports.open_bus`) and a client that owns it."""
        from host_tools.link.transports import open_bus

        bus = open_bus(interface, channel, bitrate, node_id=node_id)
        try:
            return cls(bus, node_id=node_id, own_bus=True, **kwargs)  # type: ignore[arg-type]
        except BaseException:
            bus.shutdown()
            raise

    # -- receive ------------------------------------------------------------------------------
    def _on_message(self, msg: can.Message) -> None:
        self._exchange.read(msg)
        rec = hp.parse(msg)
        if rec is None or rec.node_id != self.node_id:
            return
        if isinstance(
            rec, Ack | DeviceInfo | Sequences | AdaptSequences | ConfigPage | SessionInfo
        ):
            self.acks_received += isinstance(rec, Ack)
            self._exchange.answer(rec, msg)
        elif isinstance(rec, MotorSample | ClockSample | LoadSample | StrokeEvent):
            tick = self._ticks.unwrap(rec.tick_lo)
            self.last_tick = tick
            self.telemetry.put(
                TelemetrySample(rec.node_id, tick, tick * self._tick_period_us / 1e6, rec)
            )
        elif isinstance(rec, Status):
            now = time.monotonic()
            if rec.id_conflict:
                self._conflict_flag_at = now
            self._streams.heard(rec, now)
            self._tick_period_us = rec.tick_period_us or 1000
            self._ticks.anchor(rec.tick)
            self.last_tick = rec.tick
            with self._status_cond:
                self.status = rec
                self._status_cond.notify_all()
            if self.on_status is not None:
                self.on_status(rec)
        elif isinstance(rec, Counters):
            self.counters = rec
        elif isinstance(rec, GaitStatus):
            self.gait_status = rec

    def wait_status(
        self, predicate: Callable[[Status], bool] | None = None, timeout: float = 1.0
    ) -> Status:
        """The next STATUS (satisfying ``predicate``) within ``timeout`` s, else CommandTimeout."""
        with self._status_cond:
            first = self.status
        return self._wait(
            lambda st: st is not first and (predicate is None or predicate(st)),
            timeout,
            f"no matching STATUS from node {self.node_id} within {timeout} s",
        )

    def _wait(self, accept: Callable[[Status], bool], timeout: float, why: str) -> Status:
        """The latest STATUS once ``accept`` takes it, within ``timeout`` s (else
        CommandTimeout saying ``why``); woken by every STATUS received."""
        deadline = time.monotonic() + timeout
        with self._status_cond:
            while True:
                st = self.status
                if st is not None and accept(st):
                    return st
                left = deadline - time.monotonic()
                if left <= 0:
                    raise CommandTimeout(why)
                self._status_cond.wait(left)

    def wait_state(self, state: hp.State, timeout: float = 2.0) -> Status:
        """Wait until STATUS reports ``state``."""
        return self.wait_status(lambda s: s.state == state, timeout)

    def wait_after(
        self,
        ack: Ack,
        predicate: Callable[[Status], bool] | None = None,
        timeout: float = 1.0,
    ) -> Status:
        """The first STATUS sent at or after ``ack``'s command took effect (by the board's
        tick, whatever order frames arrived in) that satisfies ``predicate``, the one
        already received included; CommandTimeout after ``timeout`` s."""
        return self._wait(
            lambda st: ack.shown_by(st) and (predicate is None or predicate(st)),
            timeout,
            f"no STATUS from node {self.node_id} after its seq {ack.seq} ack within {timeout:g} s",
        )

    def conflict(self) -> str | None:
        """What shows another source on the bus as this node, or None: the board's own
        IdConflict flag within the last second, or two STATUS tick streams heard at once."""
        now = time.monotonic()
        two = self._streams.describe(self.node_id, now)
        if two is not None:
            return two
        flag = self._conflict_flag_at
        if flag is not None and now - flag <= CONFLICT_WINDOW_S:
            return id_conflict_text(self.node_id)
        return None

    # -- send ---------------------------------------------------------------------------------
    def send(self, msg: can.Message, urgent: bool = False) -> None:
        """Send a raw frame (thread-safe with the heartbeat); ``urgent`` (e-stops) goes ahead
        of every other frame waiting to be sent."""
        self._exchange.send(msg, urgent)

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(self.heartbeat_period_s):
            self._hb_counter = (self._hb_counter + 1) & 0xFF
            try:
                self.send(hp.build_heartbeat(self._hb_counter, self.node_id))
            except (can.CanError, OSError, ValueError):
                continue  # a failed heartbeat is what the watchdog is for

    # -- the run/rest workflow (host_tools.client.workflow) -----------------------------------
    def start(self, timeout: float | None = None) -> Ack:
        """STAND (unless the board stands already), then RUN; returns RUN's ack, at once.

        RUN is acknowledged as soon as it is accepted and is then pending in STAND until the
        legs reach the starting posture (``Ack.run_pending``; the board enters RUN by
        itself): :meth:`run` also waits for that. ``timeout`` is accepted for older callers
        and not needed: every exchange is bounded by ``ack_timeout_s`` and ``retries``.

        Reads the board first: with no gait accepted it raises :class:`NotReady` (run
        ``sandbot gait set``) before sending anything; in FAULT the STAND request is
        rejected with the next step (``sandbot clear``). Nothing is retried on WRONG_STATE.
        """
        del timeout
        return workflow.start(self)

    def approach_bound_s(self) -> float:
        """[s] longest wait for a pending RUN: the STAND approach covers at most half a turn
        per leg at the board's stand_speed, plus two status periods and an ack's timeout."""
        return workflow.approach_bound_s(self)

    def gait_period_s(self) -> float:
        """[s] one period of the gait the board holds (2 pi / omega, from GAIT_STATUS): the
        longest a STOPPING lasts. 60 s when the board has said no gait within 3 periods."""
        return workflow.gait_period_s(self)

    def wait_run(self, ack: Ack, timeout: float | None = None) -> Status:
        """After RUN's ``ack``: the first STATUS after it that is not a pending STAND,
        within ``timeout`` s (default :meth:`approach_bound_s`). Returns it if it says RUN;
        raises :class:`StateError` naming what the board did instead (a fault, a stop or
        e-stop from elsewhere) or :class:`CommandTimeout`."""
        return workflow.wait_run(self, ack, timeout)

    def run(self, timeout: float | None = None) -> Status:
        """:meth:`start`, then :meth:`wait_run`: returns the first STATUS that shows RUN."""
        return self.wait_run(self.start(), timeout)

    def rest(self, timeout: float | None = None) -> Status:
        """Bring the board to rest and wait for it, heartbeating meanwhile: returns the first
        STATUS after the command that shows IDLE, or FAULT (latched, PWM 0, left for the
        operator to read and ``clear``). STOP is sent in every state (at rest it changes
        nothing), so the answer is always ordered after this call. ``timeout`` [s] defaults
        to one gait period plus two status periods and an ack's timeout (the longest
        STOPPING)."""
        return workflow.rest(self, timeout)

    # -- lifetime -----------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the heartbeat and the notifier (and the bus if the client opened it)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(2.0)
        self._notifier.stop(timeout=2.0)
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self) -> SandbotClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
