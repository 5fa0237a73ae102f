"""What :class:`~host_tools.client.sandbot_client.SandbotClient` sends: the board's pages it
reads (BOARD_QUERY -> BOARD_INFO) and its commands, with their counters and retries.

- Sequence counters (docs/protocol.md, "Sequence design"): before each sequenced command the
  client reads the board's last accepted counter of that type (page SEQUENCES) and sends the
  next one, so it never needs a rejection to learn it; a rejected command consumes no counter
  on the board (the client steps past its own rejected counters within the board's window, so
  a late CMD_ACK is never taken for a newer one).
- A command whose CMD_ACK does not come is sent again, the same frame, up to ``retries``
  times (the board acknowledges a repeat of the frame it accepted last without applying it
  twice); a BAD_SEQUENCE (another host got in between, nothing was applied) is sent again
  with the counter the ack names, up to ``retries`` times. Nothing else is retried: a
  WRONG_STATE is raised at once.
- Session (docs/protocol.md, "Session"): page SESSION is read with SEQUENCES before each
  command; every command carries its nonce. A BAD_SESSION (the board restarted, or drew a
  new nonce) is answered by reading the session again and sending once more.

:class:`SequencedCommands` is a part of the client class (a mixin): the attributes it names at its top
are the client's.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable

import can

from firmware.config import FirmwareConfig, Gait
from firmware.states import ModeRequest, ResultCode
from host_tools.client import frames as hp
from host_tools.client.exchange import Exchange, InfoRecord
from host_tools.client.rejection import rejected
from host_tools.errors import ClientClosed, CommandTimeout
from host_tools.logs.messages import (
    Ack,
    AdaptSequences,
    ConfigPage,
    DeviceInfo,
    Sequences,
    SessionInfo,
)

MT = hp.MSG_TYPE
#: the board accepts a counter up to this far ahead of its last accepted one (1..127)
SEQ_WINDOW = 127
#: results answered by reading the session again and sending once more (the board drew a
#: new nonce: restarted, or its session ran out of counters)
_SESSION_RESULTS = (ResultCode.BAD_SESSION, ResultCode.BAD_CRC)
#: the configuration each CONFIG command carries (FirmwareConfig fields, in frame order)
_CONFIG_GROUPS = (
    ("CONFIG_PD", tuple(hp.PD_LABELS.values())),
    ("CONFIG_LIMITS", tuple(hp.LIMITS_LABELS.values())),
    ("CONFIG_COMM", tuple(hp.COMM_LABELS.values())),
)


class SequencedCommands:
    """The client's queries and commands (module doc)."""

    node_id: int
    retries: int
    resync: bool
    ack_timeout_s: float
    last_attempts: int
    session: int | None
    session_info: SessionInfo | None
    _closed: bool
    _exchange: Exchange
    _cmd_lock: threading.Lock  # held for one whole command
    _seq_lock: threading.Lock  # the e-stop counter
    _next_seq: dict[int, int]
    #: per type: (the board's next counter, counters skipped) while commands are rejected
    _rejected_run: dict[int, tuple[int, int]]

    # -- board information --------------------------------------------------------------------
    def _query(self, *pages: str) -> list[InfoRecord]:
        """Ask for BOARD_INFO ``pages``; the records in that order (CommandTimeout after
        ``1 + retries`` tries without every answer)."""
        if self._closed:
            raise ClientClosed("client is closed")
        msg = hp.build_query(*pages, node_id=self.node_id)
        return self._exchange.query(msg, pages, self.ack_timeout_s, 1 + self.retries)

    def read_sequences(self, msg_type: int | None = None) -> Sequences:
        """The board's last accepted sequence counter per command type, and its state (and
        its session nonce, read in the same query: this joins the board's boot). With
        ``msg_type`` whose counter another page reports (ADAPT_CMD: page ADAPT), that page
        is read in the same query and its counter is in ``last`` too."""
        page = hp.COUNTER_PAGE.get(msg_type, "SEQUENCES") if msg_type is not None else "SEQUENCES"
        seqs, info, *more = self._query("SEQUENCES", "SESSION", *{page} - {"SEQUENCES"})
        assert isinstance(seqs, Sequences) and isinstance(info, SessionInfo)
        for extra in more:
            assert isinstance(extra, AdaptSequences)
            seqs = dataclasses.replace(seqs, last=seqs.last | extra.last)
        self.session, self.session_info = info.nonce, info
        return seqs

    def read_session(self) -> SessionInfo:
        """BOARD_INFO page SESSION: the nonce of the board's boot (joined from now on) and
        the frames it saw with its own identifiers."""
        (info,) = self._query("SESSION")
        assert isinstance(info, SessionInfo)
        self.session, self.session_info = info.nonce, info
        return info

    def read_limits(self) -> dict[str, float]:
        """The board's CONFIG_LIMITS page (max_leg_speed, stall limits, stand_speed)."""
        (rec,) = self._query("CONFIG_LIMITS")
        assert isinstance(rec, ConfigPage)
        return dict(rec.values)

    def read_device_info(self) -> DeviceInfo:
        """Firmware version, DBC version and tick rate of the board."""
        (rec,) = self._query("DEVICE_INFO")
        assert isinstance(rec, DeviceInfo)
        return rec

    def read_config(self) -> dict[str, float]:
        """The configuration the board holds (FirmwareConfig field -> value; SI, Hz, ms)."""
        values: dict[str, float] = {}
        for rec in self._query(*(page for page, _ in _CONFIG_GROUPS)):
            assert isinstance(rec, ConfigPage)
            values |= rec.values
        return values

    # -- one command: counter, session, retries -----------------------------------------------
    def _command(self, name: str, build: Callable[[int, int], can.Message]) -> Ack:
        """Send command ``name`` (``build(seq, session)`` makes its frame) and return its
        accepted ack, the values it carried filled in; CommandRejected otherwise."""
        if self._closed:
            raise ClientClosed("client is closed")
        msg_type = MT[name]
        build(0, 0)  # raises ProtocolError before anything is sent
        has_gait = False
        with self._cmd_lock:
            if self.resync:
                board = self.read_sequences(msg_type)
                has_gait = board.has_gait
                base = board.next_seq(msg_type)
                seq = self._past_own_rejections(msg_type, base)
            else:
                if self.session is None:
                    self.read_session()
                base = seq = self._next_seq.get(msg_type, 1)
            answer, msg, seq, base = self._until_answered(name, build, seq, base)
            self._next_seq[msg_type] = answer.next_seq
            if answer.result not in (ResultCode.ACCEPTED, ResultCode.BAD_SEQUENCE):
                skip = (seq - base) & 0xFF
                self._rejected_run[msg_type] = (base, (skip + 1) % SEQ_WINDOW)
        has_gait |= name == "GAIT_CMD" and answer.accepted
        ack = dataclasses.replace(answer, values=hp.sent_values(msg), has_gait=has_gait)
        if ack.result == ResultCode.LEG_SPEED_TOO_HIGH:
            ack = dataclasses.replace(ack, max_leg_speed=self._limit_of(name, ack))
        if not ack.accepted:
            raise rejected(name, ack)
        return ack

    def _until_answered(
        self, name: str, build: Callable[[int, int], can.Message], seq: int, base: int
    ) -> tuple[Ack, can.Message, int, int]:
        """Send the command at counter ``seq`` until it is answered for good: again after a
        lost ack (the same frame), a BAD_SEQUENCE (at the counter the ack names) or a new
        session (once). The answer, the frame it answers, its counter and the counter base."""
        msg_type = MT[name]
        assert self.session is not None
        msg = build(seq, self.session)
        attempts, resent, rejoined = 0, 0, False
        while True:
            attempts += 1
            self.last_attempts = attempts
            try:
                answer = self._exchange.transact(
                    msg_type, seq, msg, name, self.ack_timeout_s, msg_type == MT["ESTOP"]
                )
            except CommandTimeout:
                if attempts > self.retries:
                    raise
                continue  # transport loss: the same frame again (applied once)
            if answer.result == ResultCode.BAD_SEQUENCE and self.resync and resent < self.retries:
                # another host took the counter (its command of this type came first):
                # nothing was applied; again at the counter the ack names, boundedly
                resent += 1
                seq = answer.next_seq
                msg = build(seq, self.session)
                continue
            if answer.result in _SESSION_RESULTS and not rejoined:
                rejoined = True  # the board drew a new nonce: join it, send once more
                old = self.session
                base = seq = self.read_sequences(msg_type).next_seq(msg_type)
                if self.session != old or answer.result == ResultCode.BAD_SESSION:
                    msg = build(seq, self.session)
                    continue
            return answer, msg, seq, base

    def _limit_of(self, name: str, ack: Ack) -> float | None:
        """The max leg speed a LEG_SPEED_TOO_HIGH was checked against: the refused
        CONFIG_LIMITS's own, else the board's (read from it; None if it does not answer)."""
        if name == "CONFIG_LIMITS" and "max_leg_speed" in ack.values:
            return ack.values["max_leg_speed"]
        try:
            return self.read_limits().get("max_leg_speed")
        except CommandTimeout:
            return None

    def _past_own_rejections(self, msg_type: int, base: int) -> int:
        """The counter for the next command: the board's next (``base``), stepped past the
        counters of this client's own commands rejected since (the board's window takes any
        of the next 127), so a late CMD_ACK of a rejected command can never be taken for
        the answer to the next one."""
        run_base, skip = self._rejected_run.get(msg_type, (base, 0))
        if run_base != base:  # the board accepted something since: a new run
            skip = 0
            self._rejected_run.pop(msg_type, None)
        return (base + skip) & 0xFF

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
            "GAIT_CMD",
            lambda seq, ses: hp.build_gait(ts, t0, dc, om, seq, self.node_id, session=ses),
        )

    def set_adaptive(
        self,
        enable: bool,
        *,
        theta_s: hp.Bounds | None = None,
        theta_0: hp.Bounds | None = None,
        d_c: hp.Bounds | None = None,
        max_step: tuple[float, float, float] | None = None,
    ) -> Ack:
        """Enter (``enable``) or leave the board's adaptive gait mode (ADAPT_CMD), as
        :meth:`set_gait` sends a gait: each page is one command (counter, session, retries),
        its CMD_ACK returned or :class:`CommandRejected` raised with the ResultCode and the
        allowed range or next step.

        Entering: with ``theta_s`` or ``theta_0`` given ((lo, hi) [rad]), page THETA_BOX
        first (the board keeps the theta box in force otherwise); then page DUTY_STEPS with
        ``d_c`` (lo, hi), ``max_step`` (theta_s [rad], theta_0 [rad], d_c: the largest change
        per cycle) and AdaptEnable 1. The board takes it in RUN, or in STAND (the mode then
        starts with RUN, before the clock's first step), with the gait in use
        inside the box (else WRONG_STATE, VALUE_OUT_OF_RANGE); a bound with lo > hi is
        refused with the variable's code (THETA_S_ / THETA_0_ / DUTY_OUT_OF_RANGE). A theta
        box accepted is the board's from then on, also when the enable after it is refused.
        Values not given are ``hp.ADAPT_FULL_BOX`` and ``hp.ADAPT_DEFAULT_STEP``
        (``host_tools.client.commands``: the full gait ranges, steps 0.2 rad, 0.2 rad,
        0.05). Every value is range-checked before anything is sent (ProtocolError).

        Leaving (``enable`` False): page DUTY_STEPS with AdaptEnable 0, accepted in every
        state; the board returns to the last host gait without a step. Bounds and steps
        are not taken (TypeError): the board ignores them there.

        Returns the last page's ack; its ``values`` hold every value sent (``theta_s_lo``
        ... ``max_step_d_c``, ``enable``) as the board holds them."""
        if not isinstance(enable, bool):
            raise TypeError(f"enable must be True or False (got {enable!r})")
        given = {"theta_s": theta_s, "theta_0": theta_0, "d_c": d_c, "max_step": max_step}
        if not enable and any(v is not None for v in given.values()):
            raise TypeError("set_adaptive(False) leaves the mode: it takes no bounds or steps")
        box = hp.ADAPT_FULL_BOX
        steps = max_step if max_step is not None else hp.ADAPT_DEFAULT_STEP
        dc = d_c if d_c is not None else box["d_c"]
        node = self.node_id

        def page_1(seq: int, ses: int) -> can.Message:
            return hp.build_adapt_steps(enable, dc, steps, seq, node, session=ses)

        page_1(0, 0)  # raises ProtocolError before anything is sent
        sent: dict[str, float] = {}
        if theta_s is not None or theta_0 is not None:
            ts = theta_s if theta_s is not None else box["theta_s"]
            t0 = theta_0 if theta_0 is not None else box["theta_0"]
            sent = self._command(
                "ADAPT_CMD", lambda seq, ses: hp.build_adapt_box(ts, t0, seq, node, session=ses)
            ).values
        ack = self._command("ADAPT_CMD", page_1)
        return dataclasses.replace(ack, values=sent | ack.values)

    def set_mode(self, request: ModeRequest | int) -> Ack:
        """Request a state transition (ModeRequest)."""
        req = int(request)
        return self._command(
            "MODE_CMD", lambda seq, ses: hp.build_mode(req, seq, self.node_id, session=ses)
        )

    def stop(self) -> Ack:
        """STOP: from RUN the legs finish the cycle, then the board rests in IDLE (no fault);
        from STAND it rests at once; at rest (IDLE) it changes nothing. Returns at the ack:
        :meth:`rest` also waits for IDLE."""
        return self.set_mode(ModeRequest.STOP)

    def clear(self) -> Ack:
        """Clear latched faults / return to IDLE (MODE_CMD IDLE; a no-op in IDLE)."""
        return self.set_mode(ModeRequest.IDLE)

    def estop(self, broadcast: bool = False) -> Ack:
        """Emergency stop (ESTOP, or ESTOP_ALL with ``broadcast``); returns this node's ack.
        Sent again, up to ``retries`` times, while no CMD_ACK comes (stopping is idempotent)."""
        if self._closed:
            raise ClientClosed("client is closed")
        with self._seq_lock:  # not _cmd_lock: that one is held for a whole command
            seq = self._next_seq.get(MT["ESTOP"], 1)
            self._next_seq[MT["ESTOP"]] = (seq + 1) & 0xFF
        msg = hp.build_estop(seq, hp.BROADCAST if broadcast else self.node_id)
        for attempt in range(1 + self.retries):
            try:
                return self._exchange.transact(
                    MT["ESTOP"], seq, msg, "ESTOP", self.ack_timeout_s, urgent=True
                )
            except CommandTimeout:
                if attempt == self.retries:
                    raise
        raise AssertionError("unreachable")  # pragma: no cover

    def configure_pd(self, kp: float, kd: float, max_duty: float) -> Ack:
        """CONFIG_PD (IDLE only): kp [duty/rad], kd [duty/(rad/s)], max_duty [fraction]."""
        return self._command(
            "CONFIG_PD",
            lambda seq, ses: hp.build_config_pd(kp, kd, max_duty, seq, self.node_id, session=ses),
        )

    def configure_limits(
        self, max_leg_speed: float, stall_error_rad: float, stall_time_s: float, stand_speed: float
    ) -> Ack:
        """CONFIG_LIMITS (IDLE only): [rad/s], [rad], [s], [rad/s]."""
        return self._command(
            "CONFIG_LIMITS",
            lambda seq, ses: hp.build_config_limits(
                max_leg_speed,
                stall_error_rad,
                stall_time_s,
                stand_speed,
                seq,
                self.node_id,
                session=ses,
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
            lambda seq, ses: hp.build_config_comm(
                telemetry_hz,
                watchdog_timeout_ms,
                seq,
                self.node_id,
                watchdog_stop_s=watchdog_stop_s,
                session=ses,
            ),
        )

    def configure(self, config: FirmwareConfig | None = None, **fields: float) -> list[Ack]:
        """Send configuration: all of ``config``'s CAN-settable fields, or ``fields`` by name.

        With ``fields``, each CONFIG message touched must be given complete (the board has
        no partial update): kp/kd/max_duty; max_leg_speed/stall_error_rad/stall_time_s/
        stand_speed; telemetry_hz/watchdog_timeout_ms (with watchdog_stop_s optional, default
        2 s). Returns the acks in send order.
        """
        # each sender takes its frame's fields positionally (floats, or ints for CONFIG_COMM)
        senders: dict[str, Callable[..., Ack]] = {
            "CONFIG_PD": self.configure_pd,
            "CONFIG_LIMITS": self.configure_limits,
            "CONFIG_COMM": self.configure_comm,
        }
        optional = {"watchdog_stop_s"}  # has a default in its frame's builder
        known = {n for _, names in _CONFIG_GROUPS for n in names}
        unknown = set(fields) - known
        if unknown:
            raise TypeError(
                f"unknown configuration fields {sorted(unknown)}; known: {sorted(known)}"
            )
        acks = []
        for frame, names in _CONFIG_GROUPS:
            send = senders[frame]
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
