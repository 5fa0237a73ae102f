# over ~450 lines: the RX path's checks read in their order, one command type after another
"""The firmware's CAN stack: RX decode -> validate whole -> stage; TX queue; telemetry.

Per control tick (the emulator calls these around ``Firmware.tick``):

``before_tick()``, for each robot: drain the controller's RX FIFO; for each frame check, in
this order, DLC, session and CRC, sequence counter, DBC value ranges, then hand the complete command to
the firmware's staging API (which checks values and state and applies at the tick
boundary). Every command gets a CMD_ACK with ACCEPTED or the first failed check, the
board's state, its sequence memory for that type and, for some reasons, the limit or the
signal refused; nothing is applied unless every check passed. The exact frame last accepted
for a type, sent again (a host's retransmission after a lost CMD_ACK), is acknowledged
ACCEPTED again and not applied twice. HOST_HEARTBEAT feeds the watchdog; ESTOP is never
refused; BOARD_QUERY is answered with the BOARD_INFO pages it asks for
(``firmware.board_info``).

Session (docs/protocol.md, "Session"): each boot draws a 32-bit nonce from the board's
random source; every command's CRC covers it and MODE_CMD carries it, so a frame of another
boot, or of a host that never read the nonce, is refused (BAD_SESSION) and never applied.
After ``SESSION_COMMANDS`` accepted commands of one type the board draws a new nonce and
forgets its counters, so no frame of an earlier session comes back into the counter window.
A frame with one of the board's own board-to-host identifiers can only come from another
source: it is counted (``id_conflicts``, BOARD_INFO SESSION) and flagged in STATUS.

After each tick, for each robot: queue STATUS, STATUS_COUNTERS and GAIT_STATUS every
100 ms of firmware ticks, CLOCK_TELEM and MOTOR_TELEM at the configured telemetry rate
(each of the six motors staggered over the period). That half is a kernel
(``firmware.can_tx.can_after_tick``) that the emulator's compiled tick runs; the RX half
here stays in Python and runs only on ticks with a frame to handle.

The TX queue (:class:`~firmware.tx_queue.TxQueue`) is bounded. Telemetry is dropped first (and counted);
acknowledgements and status are never dropped: a command is only processed while the
queue has room for its acknowledgement (otherwise it waits in the RX FIFO, whose overflow
is counted), and a status frame still queued from the previous cycle is replaced by the
newer one of the same id.
"""

from __future__ import annotations

import dataclasses
import math
import secrets
from collections import deque
from collections.abc import Callable, Sequence
from fractions import Fraction
from typing import Any, Protocol

from firmware import board_info as INFO
from firmware import can_tx as cantx
from firmware import codec as P
from firmware import fixedpoint as FX
from firmware.board.can_controller import CanController, Frame
from firmware.config import ConfigError, Gait
from firmware.memory import Records
from firmware.states import ModeRequest, ResultCode, State
from firmware.tx_queue import ACK_TYPE, STATUS_TYPES, TELEMETRY_TYPES, TxQueue

__all__ = [
    "ACK_TYPE",
    "CONFIG_FIELDS",
    "STATUS_TYPES",
    "TELEMETRY_TYPES",
    "CanStack",
    "TxQueue",
    "seq_is_fresh",
]

# Firmware fixed-point formats the telemetry is converted from (firmware/fixedpoint.py).
_TWO_PI = Fraction(2 * math.pi)  # the float 2*pi, exactly
ANGLE_LSB_RAD = _TWO_PI / FX.ANGLE.scale  # ANGLE: turns Q24
SPEED_LSB_RAD_S = _TWO_PI / FX.SPEED.scale  # SPEED: turns/s Q16
DUTY_LSB = Fraction(1, FX.DUTY.scale)  # DUTY: Q15
PHASE_LSB_CYCLE = Fraction(1, FX.PHASE_ONE)  # PHASE: 2^32 per cycle
TORQUE_LSB_NM = Fraction(1, FX.TORQUE.scale)  # TORQUE: N m Q24
RESISTANCE_LSB = Fraction(1, 1 << 16)  # the stroke's resistance: N/m Q16

# Codegen-time checks: the firmware hands gaits to the core in these protocol units.
P.exact_lsb(P.GAIT_CMD.signal("ThetaS"), Fraction(1, 1000))
P.exact_lsb(P.GAIT_CMD.signal("Theta0"), Fraction(1, 1000))
P.exact_lsb(P.GAIT_CMD.signal("DutyCycle"), Fraction(1, 1000))
P.exact_lsb(P.GAIT_CMD.signal("Omega"), Fraction(1, 100))

_MT = P.MOTOR_TELEM
_MAP_PWM = P.int_map(_MT.signal("Pwm0"), DUTY_LSB)
_MAP_VEL = P.int_map(_MT.signal("LegVelocity0"), SPEED_LSB_RAD_S)
_MAP_ANGLE = P.int_map(_MT.signal("LegAngle0"), ANGLE_LSB_RAD, wrap=True)
_MAP_ERR = P.int_map(_MT.signal("TrackingError0"), ANGLE_LSB_RAD)
_MAP_PHASE = P.int_map(P.CLOCK_TELEM.signal("ClockPhase"), PHASE_LSB_CYCLE, wrap=True, floor=True)
_LT = P.LOAD_TELEM
# mN m = shift_round(load_q24 * 1000, 24), saturated: exact (the ratio 1000 / 2^24 is kept)
_MAP_TORQUE = P.int_map(_LT.signal("LoadTorque0"), TORQUE_LSB_NM)
_MAP_RESIST = P.int_map(_LT.signal("Resistance"), RESISTANCE_LSB)
_MAP_SCORE = P.int_map(_LT.signal("SolidScore"), TORQUE_LSB_NM)
# codegen-time checks of the kernels' signal order (firmware.can_tx.can_after_tick)
_MOTOR = ("MotorIndex", "Pwm", "LegVelocity", "TickLo", "LegAngle", "TrackingError")
for _i in range(6):
    _names = tuple(s.name for s in _MT.variant(_i))
    assert _names == (_MOTOR[0], *(f"{n}{_i}" for n in _MOTOR[1:])), _names
    assert [(s.start, s.length) for s in _MT.variant(_i)] == [
        (s.start, s.length) for s in _MT.variant(0)
    ]
for _p in range(cantx.LOAD_PAGES):  # LOAD_TELEM's leg pages: legs 0-2, then 3-5
    _legs = range(_p * cantx.LEGS_PER_PAGE, (_p + 1) * cantx.LEGS_PER_PAGE)
    _pairs = (f"Load{n}{k}" for k in _legs for n in ("Torque", "Phase"))
    _want = ("LoadPage", f"LoadTickLo{_p}", *_pairs)
    assert tuple(s.name for s in _LT.variant(_p)) == _want, _want
    assert [(s.start, s.length) for s in _LT.variant(_p)] == [
        (s.start, s.length) for s in _LT.variant(0)
    ]
assert tuple(s.name for s in _LT.variant(cantx.LOAD_STROKE_PAGE)) == (
    "LoadPage", "StrokeLeg", "GroundClass", "Resistance", "SolidScore", "StrokeTickLo",
    "StrokeCount", "TableBin",
)  # fmt: skip
assert tuple(s.name for s in P.GAIT_STATUS.signals) == (
    "ActiveThetaS", "ActiveTheta0", "ActiveDutyCycle", "ActiveOmega", "GaitAdaptive",
    "GaitTableBin", "ActiveGaitSeq", "GaitChanges",
)  # fmt: skip
assert tuple(s.name for s in P.STATUS.signals) == (
    "State", "TickPeriodUs", "FaultStall", "FaultEncoderJump", "FaultEstop", "FaultWatchdog",
    "RunPending", "IdConflict", "StatusGaitSeq", "Tick",
)  # fmt: skip
#: the layout table and the integer maps the TX kernels pack with (rows in cantx.M_* and
#: cantx.X_* order)
TX_LAYOUT, TX_MAPS = cantx.make_layout(
    (_MAP_PWM, _MAP_VEL, _MAP_ANGLE, _MAP_ERR, _MAP_PHASE, _MAP_TORQUE, _MAP_RESIST, _MAP_SCORE)
)

# Which result a DBC range violation gives, per signal (all others: the message default).
_RANGE_CODE: dict[str, ResultCode] = {
    "ThetaS": ResultCode.THETA_S_OUT_OF_RANGE,
    "Theta0": ResultCode.THETA_0_OUT_OF_RANGE,
    "DutyCycle": ResultCode.DUTY_OUT_OF_RANGE,
    "Omega": ResultCode.OMEGA_OUT_OF_RANGE,
    "AdaptThetaSLo": ResultCode.THETA_S_OUT_OF_RANGE,
    "AdaptThetaSHi": ResultCode.THETA_S_OUT_OF_RANGE,
    "AdaptStepThetaS": ResultCode.THETA_S_OUT_OF_RANGE,
    "AdaptTheta0Lo": ResultCode.THETA_0_OUT_OF_RANGE,
    "AdaptTheta0Hi": ResultCode.THETA_0_OUT_OF_RANGE,
    "AdaptStepTheta0": ResultCode.THETA_0_OUT_OF_RANGE,
    "AdaptDutyLo": ResultCode.DUTY_OUT_OF_RANGE,
    "AdaptDutyHi": ResultCode.DUTY_OUT_OF_RANGE,
    "AdaptStepDuty": ResultCode.DUTY_OUT_OF_RANGE,
}
_AD = P.ADAPT_CMD
ADAPT_BOX_PAGE, ADAPT_DUTY_PAGE = 0, 1  # AdaptPage: THETA_BOX, DUTY_STEPS
#: the box's bounds as (lo, hi) signal pairs, in the order of firmware.adapt.FULL_BOX_RAWS
_BOX_SIGNALS = (
    ("AdaptThetaSLo", "AdaptThetaSHi"),
    ("AdaptTheta0Lo", "AdaptTheta0Hi"),
    ("AdaptDutyLo", "AdaptDutyHi"),
)
_STEP_SIGNALS = ("AdaptStepThetaS", "AdaptStepTheta0", "AdaptStepDuty")
# codegen-time checks: the box is in GAIT_CMD units, and the staging API takes SI values
for _pair in _BOX_SIGNALS:
    for _name in _pair:
        P.exact_lsb(_AD.signal(_name), Fraction(1, 1000))
#: [GAIT_CMD units] per raw LSB of a step signal (0.005 rad or 0.005 = 5 mrad or 5/1000)
_STEP_UNITS = 5
for _name in _STEP_SIGNALS:
    P.exact_lsb(_AD.signal(_name), Fraction(_STEP_UNITS, 1000))
_GAIT_UNIT = Fraction(1, 1000)  # rad per mrad, d_c per 1/1000
_CONFIG_TYPES = {P.CONFIG_PD.msg_type, P.CONFIG_LIMITS.msg_type, P.CONFIG_COMM.msg_type}
#: CONFIG_* signal -> FirmwareConfig field, converted from raw at acceptance (not in the tick)
CONFIG_FIELDS: dict[str, tuple[str, type]] = {
    "Kp": ("kp", float),
    "Kd": ("kd", float),
    "MaxDuty": ("max_duty", float),
    "MaxLegSpeed": ("max_leg_speed", float),
    "StallError": ("stall_error_rad", float),
    "StallTime": ("stall_time_s", float),
    "StandSpeed": ("stand_speed", float),
    "TelemetryRate": ("telemetry_hz", int),
    "WatchdogTimeout": ("watchdog_timeout_ms", int),
    "WatchdogStop": ("watchdog_stop_s", float),
}
_FIELD_SIGNAL = {field: sig for sig, (field, _) in CONFIG_FIELDS.items()}
_ACK = P.CMD_ACK
#: e-stop acknowledgements that may wait for TX room (more e-stops than that in a row share one)
OWED_ACKS_MAX = 64
_STATUS_TYPE_SET = frozenset(int(t) for t in STATUS_TYPES)
#: accepted commands of one type a session takes; then the board draws a new nonce. Below
#: the counter window (127), so a frame of this session is never ahead of the counter again
SESSION_COMMANDS = 128
#: where a board draws its session nonces (the MCU's random number generator)
NonceSource = Callable[[], int]
_MODE_SESSION = P.MODE_CMD.signal("ModeSession")
assert _MODE_SESSION.start % 8 == 0 and _MODE_SESSION.length == 32
#: the bytes of MODE_CMD that carry the nonce (little-endian, as the CRC takes it)
_SESSION_BYTES = slice(_MODE_SESSION.start // 8, _MODE_SESSION.start // 8 + 4)


def seq_is_fresh(last: int | None, seq: int) -> bool:
    """Sequence rule: anything first; then only (seq - last) mod 256 in 1..127."""
    return last is None or 1 <= ((seq - last) & 0xFF) <= 127


class _RobotComm:
    """Per-robot RX state: the session (nonce, commands accepted in it) and the sequence
    memory (last accepted counter and frame per type); the counters and the TX queue are
    kernel state."""

    def __init__(self, robot: int, node_id: int, txq: TxQueue, draw: NonceSource) -> None:
        self.robot = robot
        self.node_id = node_id
        self.txq = txq
        self._draw = draw
        #: CMD_ACKs of e-stops already staged, waiting for room in the TX queue
        self.owed_estop_acks: deque[int] = deque(maxlen=OWED_ACKS_MAX)
        ids = {m.name: m.frame_id_for(node_id) for m in P.LAYOUTS.values()}
        self.ids = ids
        self.last_frame: dict[int, bytes] = {}
        self.new_session()

    def new_session(self) -> None:
        """Draw a nonce (never 0: 0 is a host that never joined) and forget the counters;
        the frames last accepted stay known, so their retransmissions are still answered."""
        nonce = 0
        while nonce == 0:
            nonce = int(self._draw()) & 0xFFFFFFFF
        self.session = nonce
        self.session_bytes = nonce.to_bytes(4, "little")
        self.last_seq: dict[int, int | None] = dict.fromkeys(P.COMMAND_TYPES)
        self.accepted = dict.fromkeys(P.SEQUENCED_TYPES, 0)


class _Outcome:
    """A command's result and the details its CMD_ACK carries."""

    __slots__ = ("result", "signal", "run_pending")

    def __init__(
        self, result: ResultCode, signal: str | None = None, run_pending: bool = False
    ) -> None:
        self.result = result
        self.signal = signal  # the refused signal (CONFIG_/VALUE_OUT_OF_RANGE)
        self.run_pending = run_pending  # an accepted RUN that waits for the posture


class TxSide(Protocol):
    """Where the stack's TX records live (the emulator's bus segment is one): ``tx``, one
    ``firmware.can_tx.tx_state_fields`` record per robot, and robot ``i``'s queue view."""

    tx: Records

    def queue(self, index: int) -> TxQueue: ...


class CanStack:
    """The CAN stack of ``firmware`` (a ``firmware.core.Firmware``) for its N robots.

    ``controllers[i]`` is robot ``i``'s emulated controller with node id ``node_ids[i]``;
    ``segment`` holds their TX queues and mailbox registers (:class:`TxSide`).
    """

    def __init__(
        self,
        firmware: Any,
        controllers: Sequence[CanController],
        node_ids: Sequence[int],
        segment: TxSide,
        nonce_source: NonceSource | None = None,
    ) -> None:
        n = firmware.n_robots
        if len(controllers) != n or len(node_ids) != n:
            raise ValueError(f"need one controller and one node id per robot ({n})")
        if len(set(node_ids)) != n:
            raise ValueError("node ids must be distinct")
        for c, node in zip(controllers, node_ids, strict=True):
            if c.node_id != node:
                raise ValueError(f"controller node {c.node_id} != node id {node}")
        self.firmware = firmware
        self.controllers = list(controllers)
        self.node_ids = list(node_ids)
        self.segment = segment
        self.tx = segment.tx
        tx = self.tx  # the field views the per-tick paths use (a recarray's lookup is slow)
        self._rx_frames, self._rx_overflows = tx.rx_frames, tx.rx_overflows
        self._q_id, self._q_len, self._mb_id = tx.q_id, tx.q_len, tx.mb_id
        draw = nonce_source if nonce_source is not None else lambda: secrets.randbits(32)
        self.robots = [
            _RobotComm(r, node, segment.queue(r), draw) for r, node in enumerate(node_ids)
        ]

    def session(self, robot: int) -> int:
        """The session nonce robot ``robot`` holds now (what BOARD_INFO SESSION says)."""
        return self.robots[robot].session

    # -- counters -----------------------------------------------------------------------------
    def counters(self, robot: int) -> dict[str, int]:
        """The STATUS_COUNTERS values of ``robot`` (not wrapped)."""
        tx = self.tx
        return {
            "RxFrames": int(tx.rx_frames[robot]),
            "CmdRejected": int(tx.cmd_rejected[robot]),
            "RxOverflows": self.controllers[robot].rx_overflows,
            "TxDropped": int(tx.dropped[robot]),
            "IdConflicts": int(tx.id_conflicts[robot]),
        }

    # -- RX -----------------------------------------------------------------------------------
    def before_tick(self) -> bool:
        """Drain every RX FIFO: decode, validate whole, stage, queue acknowledgements.

        E-stops (FIFO 1) first, and staged at once whatever the TX queue holds (their
        CMD_ACKs follow as soon as there is room). Other frames are taken only while the TX
        queue has room for their answers and no status frame is waiting to be sent, so a
        command flood cannot starve STATUS (acknowledgements have the lower id and would win
        every arbitration). Returns True if a frame is still waiting.
        """
        waiting = False
        rx_frames = self._rx_frames
        for r, ctrl in enumerate(self.controllers):
            rc = self.robots[r]
            self._rx_overflows[r] = ctrl.rx_overflows
            while ctrl.estop_pending:
                frame = ctrl.read()
                assert frame is not None
                rx_frames[r] += 1
                self._estop(r, rc, frame)
            while rc.owed_estop_acks and rc.txq.room_for_ack():
                self._ack(rc, P.ESTOP.msg_type, rc.owed_estop_acks.popleft(), ResultCode.ACCEPTED)
            while (
                ctrl.rx_pending
                and not rc.owed_estop_acks
                and self._room_for(rc, ctrl.peek())
                and not self._status_waiting(r)
            ):
                frame = ctrl.read()
                assert frame is not None
                rx_frames[r] += 1
                self._handle(r, rc, frame)
            waiting |= bool(ctrl.rx_pending) or bool(rc.owed_estop_acks)
        return waiting

    def _status_waiting(self, r: int) -> bool:
        """A STATUS, STATUS_COUNTERS or GAIT_STATUS frame of robot ``r`` not yet sent."""
        # plain ints and a frozenset: np.isin is slow per call (docs/performance.md), run once per command
        bits = P.NODE_BITS
        for can_id in self._q_id[r, : int(self._q_len[r])].tolist() + self._mb_id[r].tolist():
            if can_id >= 0 and can_id >> bits in _STATUS_TYPE_SET:
                return True
        return False

    def _estop(self, r: int, rc: _RobotComm, frame: Frame) -> None:
        """ESTOP / ESTOP_ALL: never refused, staged now; its CMD_ACK owed until there is room."""
        self.firmware.stage_estop(r)
        seq = frame.data[0] if frame.data else 0
        rc.last_seq[P.ESTOP.msg_type] = seq
        rc.owed_estop_acks.append(seq)

    @staticmethod
    def _room_for(rc: _RobotComm, frame: Frame | None) -> bool:
        """Room in the TX queue for every answer ``frame`` may need (one per query page)."""
        answers = 1
        if frame is not None and P.msg_type_of(frame.can_id) == P.BOARD_QUERY.msg_type:
            answers = len(INFO.QUERY_FLAGS)
        q = rc.txq  # non-telemetry frames queued + answers must leave the status reserve
        return q.non_telemetry + answers <= q.depth - q.status_reserve

    def _ack(
        self,
        rc: _RobotComm,
        msg_type: int,
        seq: int,
        outcome: _Outcome | ResultCode,
        crc: int = 0,
    ) -> None:
        """Queue the CMD_ACK of the frame (``msg_type``, ``seq``, CRC byte ``crc``: 0 for a
        frame shorter than 8 bytes), which names it for the host that sent it."""
        out = outcome if isinstance(outcome, _Outcome) else _Outcome(outcome)
        if out.result != ResultCode.ACCEPTED:
            self.tx.cmd_rejected[rc.robot] += 1
        last = rc.last_seq.get(msg_type)
        r = rc.robot
        raws = {
            "AckedMsgType": msg_type & 0x7F,
            "AckedSeq": seq,
            "AckedCrc": crc,
            "Result": int(out.result),
            "LastAcceptedSeq": 0 if last is None else last,
            "AckState": int(self.firmware.state[r]),
            "AckSeqValid": int(last is not None),
            "AckRunPending": int(out.run_pending),
            # the command takes effect in the coming tick: the STATUS sent after it shows it
            "AckTickLo": (int(self.firmware.tick_count[r]) + 1) & 0xFFFF,
        }
        layout = P.BY_TYPE.get(msg_type)
        if out.signal is not None and layout is not None:
            raws["AckSignalStart"] = layout.signal(out.signal).start
            raws["AckSignalValid"] = 1
        rc.txq.push(Frame(rc.ids["CMD_ACK"], P.pack_named(_ACK, raws)))

    def _answer_query(self, r: int, rc: _RobotComm, data: bytes) -> None:
        layout = P.BOARD_QUERY
        if len(data) != layout.dlc:
            self._ack(rc, layout.msg_type, 0, ResultCode.BAD_DLC)
            return
        pages = INFO.query_pages(data[0])
        if pages is None:
            self._ack(rc, layout.msg_type, 0, _Outcome(ResultCode.VALUE_OUT_OF_RANGE))
            return
        config = self.firmware.config(r)
        has_gait = self.firmware.holds_gait(r)
        session = INFO.Session(rc.session, int(self.tx.id_conflicts[r]))
        for page in pages:
            state = int(self.firmware.state[r])
            payload = INFO.page_frame(page, config, rc.last_seq, has_gait, state, session)
            rc.txq.push(Frame(rc.ids["BOARD_INFO"], payload))

    def _handle(self, r: int, rc: _RobotComm, frame: Frame) -> None:
        msg_type, node = P.split_id(frame.can_id)
        data = frame.data
        fw = self.firmware
        if msg_type == P.ESTOP.msg_type:  # ESTOP and ESTOP_ALL (routed to FIFO 1 normally)
            self._estop(r, rc, frame)
            return
        if msg_type in P.BOARD_TYPES:  # not a command: another source as this node?
            if node == rc.node_id:
                self.tx.id_conflicts[r] += 1
            return
        if node == P.BROADCAST_NODE:
            return  # only ESTOP_ALL is broadcast
        if msg_type == P.HOST_HEARTBEAT.msg_type:
            if len(data) != P.HOST_HEARTBEAT.dlc:
                self._ack(rc, msg_type, 0, ResultCode.BAD_DLC)
            else:
                fw.feed_watchdog(r)
            return
        if msg_type == P.BOARD_QUERY.msg_type:
            self._answer_query(r, rc, data)
            return
        layout = P.BY_TYPE.get(msg_type)
        seq = data[P.SEQ_BYTE] if len(data) > P.SEQ_BYTE else 0
        crc = data[P.CRC_BYTE] if len(data) > P.CRC_BYTE else 0
        if layout is None or msg_type not in P.SEQUENCED_TYPES:
            self._ack(rc, msg_type, seq, ResultCode.UNKNOWN_COMMAND, crc)
            return
        if rc.last_frame.get(msg_type) == data:  # also across a session's end
            self._ack(rc, msg_type, seq, ResultCode.ACCEPTED, crc)  # a retransmission: once
            return
        outcome = self._validate_and_stage(r, rc, layout, data, seq)
        if outcome.result == ResultCode.ACCEPTED:
            rc.last_seq[msg_type] = seq
            rc.last_frame[msg_type] = bytes(data)
            rc.accepted[msg_type] += 1
        self._ack(rc, msg_type, seq, outcome, crc)
        if rc.accepted.get(msg_type, 0) >= SESSION_COMMANDS:
            rc.new_session()  # after the ack: it still names the counter it accepted

    def _validate_and_stage(
        self, r: int, rc: _RobotComm, layout: P.MessageLayout, data: bytes, seq: int
    ) -> _Outcome:
        if len(data) != layout.dlc:
            return _Outcome(ResultCode.BAD_DLC)
        refused = self._session_check(rc, layout, data)
        if refused is not None:
            return _Outcome(refused)
        if not seq_is_fresh(rc.last_seq[layout.msg_type], seq):
            return _Outcome(ResultCode.BAD_SEQUENCE)
        if layout is _AD:
            return self._stage_adapt(r, data)
        raws = P.unpack(layout, data)
        bad = P.out_of_range(layout, raws)
        fw = self.firmware
        if layout is P.GAIT_CMD:
            if bad is not None:
                return _Outcome(_RANGE_CODE.get(bad, ResultCode.VALUE_OUT_OF_RANGE), bad)
            return self._stage_gait(r, raws, seq)
        if layout is P.MODE_CMD:
            if bad is not None:
                return _Outcome(ResultCode.VALUE_OUT_OF_RANGE, bad)
            req = ModeRequest(raws[0])
            standing = int(fw.state[r]) == State.STAND
            code = ResultCode(fw.stage_mode(r, req))
            pending = code == ResultCode.ACCEPTED and req == ModeRequest.RUN and standing
            return _Outcome(code, run_pending=pending)
        if layout.msg_type in _CONFIG_TYPES:
            if bad is not None:
                return _Outcome(ResultCode.CONFIG_OUT_OF_RANGE, bad)
            return self._stage_config(r, layout, raws)
        return _Outcome(ResultCode.UNKNOWN_COMMAND)  # pragma: no cover - all types are above

    @staticmethod
    def _session_check(rc: _RobotComm, layout: P.MessageLayout, data: bytes) -> ResultCode | None:
        """None if ``data`` belongs to this session; else BAD_SESSION (a MODE_CMD naming
        another nonce, or a CRC that holds only for a host that never joined: nonce 0, or
        no nonce as in sandbot-2) or BAD_CRC."""
        crc = data[P.CRC_BYTE]
        if layout is P.MODE_CMD:
            if data[_SESSION_BYTES] != rc.session_bytes:
                return ResultCode.BAD_SESSION
        if P.command_crc(rc.session, data) == crc:
            return None
        if layout is not P.MODE_CMD and crc in (P.command_crc(0, data), P.crc8(data[: P.CRC_BYTE])):
            return ResultCode.BAD_SESSION
        return ResultCode.BAD_CRC

    def _stage_gait(self, r: int, raws: tuple[int, ...], seq: int) -> _Outcome:
        lay = P.GAIT_CMD
        ts, t0, dc, om = (raws[lay.index(n)] for n in ("ThetaS", "Theta0", "DutyCycle", "Omega"))
        try:
            gait = Gait.from_protocol(ts, t0, dc, om)
        except ValueError:
            return _Outcome(ResultCode.VALUE_OUT_OF_RANGE)
        return _Outcome(ResultCode(self.firmware.stage_gait(r, gait, seq)))

    def _stage_adapt(self, r: int, data: bytes) -> _Outcome:
        """ADAPT_CMD after its DLC, session and sequence checks: the page's value ranges (the
        multiplexer, every signal of the page, lo <= hi), the gait in the box, the state; then
        the staging API. Page 0 stages the theta bounds (with the d_c bounds in force), page 1
        enters the mode with its d_c bounds (the theta bounds in force) and steps, or leaves
        it. Box and enable are staged together or not at all."""
        v = P.unpack_named(_AD, data)  # the page's signals
        page = v["AdaptPage"]
        for sig in _AD.variant(page):  # the multiplexer first, then the page's signals
            if not sig.raw_min <= v[sig.name] <= sig.raw_max:
                return _Outcome(_RANGE_CODE.get(sig.name, ResultCode.VALUE_OUT_OF_RANGE), sig.name)
        fw = self.firmware
        if page == ADAPT_DUTY_PAGE and not v["AdaptEnable"]:
            return _Outcome(ResultCode(fw.stage_adapt(r, False)))
        box = [int(x) for x in fw.adapt_box(r)]  # the bounds in force, GAIT_CMD units
        pairs = _BOX_SIGNALS[:2] if page == ADAPT_BOX_PAGE else _BOX_SIGNALS[2:]
        first = 0 if page == ADAPT_BOX_PAGE else 2  # the first variable the page sets
        for i, (lo, hi) in enumerate(pairs, start=first):
            if v[lo] > v[hi]:
                return _Outcome(_RANGE_CODE[lo], lo)
            box[2 * i], box[2 * i + 1] = v[lo], v[hi]
        if page == ADAPT_DUTY_PAGE:  # the enable's own checks, before anything is staged
            gait = fw.gait_raws[r]
            for i in range(3):
                if not box[2 * i] <= gait[i] <= box[2 * i + 1]:
                    signal = _BOX_SIGNALS[i][0] if i >= first else None  # on this page?
                    return _Outcome(ResultCode.VALUE_OUT_OF_RANGE, signal)
            if not fw.adapt_enable_allowed(r):  # the staging API's own state check
                return _Outcome(ResultCode.WRONG_STATE)
        si = [float(raw * _GAIT_UNIT) for raw in box]
        before = fw.staged[r].copy()  # the lane's parked commands, restored on a refusal
        code = ResultCode(fw.stage_adapt_box(r, (si[0], si[1]), (si[2], si[3]), (si[4], si[5])))
        if code == ResultCode.ACCEPTED and page == ADAPT_DUTY_PAGE:
            steps = tuple(float(v[n] * _STEP_UNITS * _GAIT_UNIT) for n in _STEP_SIGNALS)
            code = ResultCode(fw.stage_adapt(r, True, steps))
            if code != ResultCode.ACCEPTED:  # not expected after the checks above
                fw.staged[r] = before
        return _Outcome(code)

    def _stage_config(self, r: int, layout: P.MessageLayout, raws: tuple[int, ...]) -> _Outcome:
        changes: dict[str, Any] = {}
        for sig, raw in zip(layout.signals, raws, strict=True):
            if sig.name in CONFIG_FIELDS:
                field, kind = CONFIG_FIELDS[sig.name]
                value = sig.scale * raw
                changes[field] = int(value) if kind is int else float(value)
        try:
            config = dataclasses.replace(self.firmware.config(r), **changes)
        except ConfigError as exc:  # the firmware's validation names the field
            signal = _FIELD_SIGNAL.get(exc.field)
            if signal is None or signal not in {s.name for s in layout.signals}:
                signal = None
            return _Outcome(ResultCode.CONFIG_OUT_OF_RANGE, signal)
        except ValueError:
            return _Outcome(ResultCode.CONFIG_OUT_OF_RANGE)
        return _Outcome(ResultCode(self.firmware.stage_config(r, config)))
