"""SandbotClient: drive one SandBot board over any python-can bus.

- Commands (``set_gait``, ``set_mode``, ``start``, ``stop``, ``estop``, ``clear``,
  ``configure``) block until the board's CMD_ACK with the same message type and sequence
  counter arrives; they return the :class:`~host_tools.protocol.Ack` or raise
  :class:`CommandRejected` (naming the reason) or :class:`CommandTimeout`.
- Sequence counters: one per message type, starting at 1. The first command of each type
  that the board answers BAD_SEQUENCE (because an earlier host session used the counter)
  is re-sent once with the board's ``LastAcceptedSeq + 1``; later BAD_SEQUENCE answers raise.
- A background thread sends HOST_HEARTBEAT every ``heartbeat_period_s`` while connected
  (``heartbeat=False`` disables it, e.g. to test the watchdog).
- Telemetry (MOTOR_TELEM, CLOCK_TELEM) arrives as :class:`TelemetrySample` records with the
  firmware tick unwrapped to a full count (anchored on STATUS.Tick) and converted to
  seconds, in ``client.telemetry`` (a bounded stream; oldest samples go first when full).
- ``close()`` (or leaving the ``with`` block) stops the heartbeat thread and the notifier; a
  bus the client opened itself (:meth:`SandbotClient.open`) is shut down too.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import can

from firmware.config import FirmwareConfig, Gait
from firmware.states import ModeRequest, ResultCode, State
from host_tools import protocol as hp
from host_tools.protocol import Ack, ClockSample, Counters, GaitStatus, MotorSample, Status
from host_tools.telemetry_stream import SampleStream, TelemetrySample, TickUnwrapper

__all__ = [
    "DEFAULT_HEARTBEAT_PERIOD_S",
    "CommandRejected",
    "CommandTimeout",
    "SampleStream",
    "SandbotClient",
    "TelemetrySample",
]

MT = hp.MSG_TYPE
#: [s] the client's heartbeat period by default: the DBC's HOST_HEARTBEAT cycle time
DEFAULT_HEARTBEAT_PERIOD_S = hp.HEARTBEAT_PERIOD_S
#: [s] how long ``start()`` waits for a first STATUS before deciding whether to send STAND
START_STATUS_WAIT_S = 0.3


class CommandRejected(Exception):
    """The board answered a command with a result other than ACCEPTED."""

    def __init__(self, message_name: str, ack: Ack) -> None:
        self.message_name = message_name
        self.ack = ack
        self.reason: ResultCode = ack.result
        super().__init__(
            f"{message_name} (seq {ack.seq}) rejected by node {ack.node_id}: {ack.result.name}"
        )


class CommandTimeout(TimeoutError):
    """No CMD_ACK arrived within the timeout."""


class _Waiter:
    __slots__ = ("event", "ack")

    def __init__(self) -> None:
        self.event = threading.Event()
        self.ack: Ack | None = None


class SandbotClient:
    """Host-side driver of the board with ``node_id`` on ``bus`` (any python-can bus)."""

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
        self.resync = resync
        self._own_bus = own_bus
        self._send_lock = threading.Lock()
        self._cmd_lock = threading.Lock()
        self._pending: dict[tuple[int, int], _Waiter] = {}
        self._pending_lock = threading.Lock()
        self._next_seq: dict[int, int] = {}
        self._synced: set[int] = set()
        self._status_cond = threading.Condition()
        self.status: Status | None = None
        self.counters: Counters | None = None
        self.gait_status: GaitStatus | None = None
        self.telemetry = SampleStream(telemetry_buffer)
        self.acks_received = 0
        self._ticks = TickUnwrapper()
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
        """Open a bus (see :func:`host_tools.transports.open_bus`) and a client that owns it."""
        from host_tools.transports import open_bus

        bus = open_bus(interface, channel, bitrate, node_id=node_id)
        try:
            return cls(bus, node_id=node_id, own_bus=True, **kwargs)  # type: ignore[arg-type]
        except BaseException:
            bus.shutdown()
            raise

    # -- receive ------------------------------------------------------------------------------
    def _on_message(self, msg: can.Message) -> None:
        rec = hp.parse(msg)
        if rec is None or rec.node_id != self.node_id:
            return
        if isinstance(rec, Ack):
            self.acks_received += 1
            with self._pending_lock:
                waiter = self._pending.get((rec.msg_type, rec.seq))
            if waiter is not None:
                waiter.ack = rec
                waiter.event.set()
        elif isinstance(rec, MotorSample | ClockSample):
            tick = self._ticks.unwrap(rec.tick_lo)
            self.telemetry.put(
                TelemetrySample(rec.node_id, tick, tick * self._tick_period_us / 1e6, rec)
            )
        elif isinstance(rec, Status):
            self._tick_period_us = rec.tick_period_us or 1000
            self._ticks.anchor(rec.tick)
            with self._status_cond:
                self.status = rec
                self._status_cond.notify_all()
        elif isinstance(rec, Counters):
            self.counters = rec
        elif isinstance(rec, GaitStatus):
            self.gait_status = rec

    def wait_status(
        self, predicate: Callable[[Status], bool] | None = None, timeout: float = 1.0
    ) -> Status:
        """The next STATUS (satisfying ``predicate``) within ``timeout`` s, else CommandTimeout."""
        deadline = time.monotonic() + timeout
        with self._status_cond:
            first = self.status
            while True:
                st = self.status
                if st is not None and st is not first and (predicate is None or predicate(st)):
                    return st
                left = deadline - time.monotonic()
                if left <= 0:
                    raise CommandTimeout(
                        f"no matching STATUS from node {self.node_id} within {timeout} s"
                    )
                self._status_cond.wait(left)

    def wait_state(self, state: State, timeout: float = 2.0) -> Status:
        """Wait until STATUS reports ``state``."""
        return self.wait_status(lambda s: s.state == state, timeout)

    # -- send ---------------------------------------------------------------------------------
    def send(self, msg: can.Message) -> None:
        """Send a raw frame (thread-safe with the heartbeat)."""
        with self._send_lock:
            self.bus.send(msg)

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(self.heartbeat_period_s):
            self._hb_counter = (self._hb_counter + 1) & 0xFF
            try:
                self.send(hp.build_heartbeat(self._hb_counter, self.node_id))
            except (can.CanError, OSError, ValueError):
                continue  # a failed heartbeat is what the watchdog is for

    def _transact(self, msg_type: int, seq: int, msg: can.Message, name: str) -> Ack:
        waiter = _Waiter()
        key = (msg_type, seq)
        with self._pending_lock:
            self._pending[key] = waiter
        try:
            self.send(msg)
            if not waiter.event.wait(self.ack_timeout_s):
                raise CommandTimeout(
                    f"no CMD_ACK for {name} (seq {seq}) from node {self.node_id} within {self.ack_timeout_s} s"
                )
        finally:
            with self._pending_lock:
                self._pending.pop(key, None)
        assert waiter.ack is not None
        return waiter.ack

    def _command(self, name: str, build: Callable[[int], can.Message]) -> Ack:
        if self._closed:
            raise RuntimeError("client is closed")
        msg_type = MT[name]
        with self._cmd_lock:
            seq = self._next_seq.get(msg_type, 1)
            msg = build(seq)  # raises ProtocolError before anything is sent
            ack = self._transact(msg_type, seq, msg, name)
            if (
                ack.result == ResultCode.BAD_SEQUENCE
                and self.resync
                and msg_type not in self._synced
            ):
                seq = (ack.last_accepted_seq + 1) & 0xFF
                ack = self._transact(msg_type, seq, build(seq), name)
            self._synced.add(msg_type)
            self._next_seq[msg_type] = (seq + 1) & 0xFF
        if not ack.accepted:
            raise CommandRejected(name, ack)
        return ack

    # -- commands -----------------------------------------------------------------------------
    def set_gait(
        self,
        theta_s: float | Gait,
        theta_0: float | None = None,
        d_c: float | None = None,
        omega: float = 8.0,
    ) -> Ack:
        """Upload a gait: ``set_gait(Gait)`` or ``set_gait(theta_s, theta_0, d_c, omega)`` [rad, rad, -, rad/s]."""
        if isinstance(theta_s, Gait):
            g = theta_s
            theta_s, theta_0, d_c, omega = g.theta_s, g.theta_0, g.d_c, g.omega
        if theta_0 is None or d_c is None:
            raise TypeError("set_gait needs a Gait or theta_s, theta_0 and d_c")
        ts, t0, dc, om = float(theta_s), float(theta_0), float(d_c), float(omega)
        return self._command(
            "GAIT_CMD", lambda seq: hp.build_gait(ts, t0, dc, om, seq, self.node_id)
        )

    def set_mode(self, request: ModeRequest | int) -> Ack:
        """Request a state transition (ModeRequest)."""
        req = int(request)
        return self._command("MODE_CMD", lambda seq: hp.build_mode(req, seq, self.node_id))

    def start(self, timeout: float = 5.0) -> Ack:
        """STAND, then RUN once the board accepts it (within ``timeout`` s); returns RUN's ack.

        A client that has not heard the board yet waits up to ``START_STATUS_WAIT_S`` for a
        STATUS first, so a board already standing is sent RUN only; if STAND is still
        refused WRONG_STATE while the board reports STAND, the request is moot and RUN
        follows.
        """
        deadline = time.monotonic() + timeout
        st = self.status
        if st is None:
            try:
                st = self.wait_status(timeout=START_STATUS_WAIT_S)
            except CommandTimeout:
                st = None  # no STATUS yet: ask for STAND and let the ack decide
        if st is None or st.state != State.STAND:
            try:
                self.set_mode(ModeRequest.STAND)
            except CommandRejected as exc:
                if exc.reason != ResultCode.WRONG_STATE or not self._reports_stand():
                    raise
        while True:
            try:
                return self.set_mode(ModeRequest.RUN)
            except CommandRejected as exc:
                if exc.reason != ResultCode.WRONG_STATE or time.monotonic() > deadline:
                    raise
                time.sleep(0.02)  # still driving to the starting posture

    def _reports_stand(self) -> bool:
        """True if the next STATUS (within START_STATUS_WAIT_S) reports STAND."""
        try:
            return self.wait_status(timeout=START_STATUS_WAIT_S).state == State.STAND
        except CommandTimeout:
            return False

    def stop(self) -> Ack:
        """Finish the current cycle, then stand (STOP)."""
        return self.set_mode(ModeRequest.STOP)

    def clear(self) -> Ack:
        """Clear latched faults / return to IDLE (MODE_CMD IDLE)."""
        return self.set_mode(ModeRequest.IDLE)

    def estop(self, broadcast: bool = False) -> Ack:
        """Emergency stop (ESTOP, or ESTOP_ALL with ``broadcast``); returns this node's ack."""
        if self._closed:
            raise RuntimeError("client is closed")
        with self._cmd_lock:
            seq = self._next_seq.get(MT["ESTOP"], 1)
            self._next_seq[MT["ESTOP"]] = (seq + 1) & 0xFF
        msg = hp.build_estop(seq, hp.BROADCAST if broadcast else self.node_id)
        return self._transact(MT["ESTOP"], seq, msg, "ESTOP")

    def configure_pd(self, kp: float, kd: float, max_duty: float) -> Ack:
        """CONFIG_PD (IDLE only): kp [duty/rad], kd [duty/(rad/s)], max_duty [fraction]."""
        return self._command(
            "CONFIG_PD", lambda seq: hp.build_config_pd(kp, kd, max_duty, seq, self.node_id)
        )

    def configure_limits(
        self, max_leg_speed: float, stall_error_rad: float, stall_time_s: float, stand_speed: float
    ) -> Ack:
        """CONFIG_LIMITS (IDLE only): [rad/s], [rad], [s], [rad/s]."""
        return self._command(
            "CONFIG_LIMITS",
            lambda seq: hp.build_config_limits(
                max_leg_speed, stall_error_rad, stall_time_s, stand_speed, seq, self.node_id
            ),
        )

    def configure_comm(
        self,
        telemetry_hz: int,
        watchdog_timeout_ms: int,
        watchdog_stop_s: float = hp.DEFAULT_WATCHDOG_STOP_S,
    ) -> Ack:
        """CONFIG_COMM (IDLE only): telemetry_hz [Hz], watchdog_timeout_ms [ms] (0 = off),
        watchdog_stop_s [s] (longest controlled stop after a watchdog timeout)."""
        return self._command(
            "CONFIG_COMM",
            lambda seq: hp.build_config_comm(
                telemetry_hz,
                watchdog_timeout_ms,
                seq,
                self.node_id,
                watchdog_stop_s=watchdog_stop_s,
            ),
        )

    def configure(self, config: FirmwareConfig | None = None, **fields: float) -> list[Ack]:
        """Send configuration: all of ``config``'s CAN-settable fields, or ``fields`` by name.

        With ``fields``, each CONFIG message touched must be given complete (the board has
        no partial update): kp/kd/max_duty; max_leg_speed/stall_error_rad/stall_time_s/
        stand_speed; telemetry_hz/watchdog_timeout_ms (with watchdog_stop_s optional, default
        2 s). Returns the acks in send order.
        """
        # each sender takes its group's fields positionally (floats, or ints for CONFIG_COMM)
        groups: tuple[tuple[tuple[str, ...], Callable[..., Ack]], ...] = (
            (("kp", "kd", "max_duty"), self.configure_pd),
            (
                ("max_leg_speed", "stall_error_rad", "stall_time_s", "stand_speed"),
                self.configure_limits,
            ),
            (("telemetry_hz", "watchdog_timeout_ms", "watchdog_stop_s"), self.configure_comm),
        )
        optional = {"watchdog_stop_s"}  # has a default in its frame's builder
        known = {n for names, _ in groups for n in names}
        unknown = set(fields) - known
        if unknown:
            raise TypeError(
                f"unknown configuration fields {sorted(unknown)}; known: {sorted(known)}"
            )
        acks = []
        for names, send in groups:
            if config is not None:
                acks.append(send(*(getattr(config, n) for n in names)))
            elif any(n in fields for n in names):
                missing = [n for n in names if n not in fields and n not in optional]
                if missing:
                    raise TypeError(
                        f"{', '.join(names)} travel in one frame: give {', '.join(missing)} too"
                    )
                acks.append(send(*(fields[n] for n in names if n in fields)))
        return acks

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
