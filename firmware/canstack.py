"""The firmware's CAN stack: RX decode -> validate whole -> stage; TX queue; telemetry.

Per control tick (the emulator calls these around ``Firmware.tick``):

``before_tick()``, for each robot: drain the controller's RX FIFO; for each frame check, in
this order, DLC, CRC, sequence counter, DBC value ranges, then hand the complete command to
the firmware's staging API (which checks values and state and applies at the tick
boundary). Every command gets a CMD_ACK with ACCEPTED or the first failed check; nothing
is applied unless every check passed. HOST_HEARTBEAT feeds the watchdog; ESTOP is never
refused.

``after_tick()``, for each robot: queue STATUS, STATUS_COUNTERS and GAIT_STATUS every
100 ms of firmware ticks, CLOCK_TELEM and MOTOR_TELEM at the configured telemetry rate
(each of the six motors staggered over the period).

The TX queue (:class:`~firmware.canstack_tx.TxQueue`) is bounded. Telemetry is dropped first (and counted);
acknowledgements and status are never dropped: a command is only processed while the
queue has room for its acknowledgement (otherwise it waits in the RX FIFO, whose overflow
is counted), and a status frame still queued from the previous cycle is replaced by the
newer one of the same id.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from fractions import Fraction
from typing import Any

from firmware import fixedpoint as FX
from firmware import protocol as P
from firmware.board.can_controller import CanController, Frame
from firmware.canstack_tx import ACK_TYPE, STATUS_TYPES, TELEMETRY_TYPES, TxQueue
from firmware.config import Gait
from firmware.states import ModeRequest, ResultCode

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

# Codegen-time checks: the firmware hands gaits to the core in these protocol units.
P.exact_lsb(P.GAIT_CMD.signal("ThetaS"), Fraction(1, 1000))
P.exact_lsb(P.GAIT_CMD.signal("Theta0"), Fraction(1, 1000))
P.exact_lsb(P.GAIT_CMD.signal("DutyCycle"), Fraction(1, 1000))
P.exact_lsb(P.GAIT_CMD.signal("Omega"), Fraction(1, 100))

_MT = P.MOTOR_TELEM
_MAP_PWM = P.int_map(_MT.signal("Pwm"), DUTY_LSB)
_MAP_VEL = P.int_map(_MT.signal("LegVelocity"), SPEED_LSB_RAD_S)
_MAP_ANGLE = P.int_map(_MT.signal("LegAngle"), ANGLE_LSB_RAD, wrap=True)
_MAP_ERR = P.int_map(_MT.signal("TrackingError"), ANGLE_LSB_RAD)
_MAP_PHASE = P.int_map(P.CLOCK_TELEM.signal("ClockPhase"), PHASE_LSB_CYCLE, wrap=True, floor=True)
_MOTOR_ORDER = tuple(s.name for s in _MT.signals)
assert _MOTOR_ORDER == ("MotorIndex", "Pwm", "LegVelocity", "TickLo", "LegAngle", "TrackingError")

# Which result a DBC range violation gives, per signal (all others: the message default).
_RANGE_CODE: dict[str, ResultCode] = {
    "ThetaS": ResultCode.THETA_S_OUT_OF_RANGE,
    "Theta0": ResultCode.THETA_0_OUT_OF_RANGE,
    "DutyCycle": ResultCode.DUTY_OUT_OF_RANGE,
    "Omega": ResultCode.OMEGA_OUT_OF_RANGE,
}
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

STATUS_PERIOD_MS = P.STATUS.cycle_time_ms or 100
N_MOTORS = _MT.signal("MotorIndex").raw_max + 1


def seq_is_fresh(last: int | None, seq: int) -> bool:
    """Sequence rule: anything first; then only (seq - last) mod 256 in 1..127."""
    return last is None or 1 <= ((seq - last) & 0xFF) <= 127


class _RobotComm:
    """Per-robot CAN state: counters, sequence memory, telemetry phase, TX queue."""

    def __init__(self, node_id: int, tx_depth: int) -> None:
        self.node_id = node_id
        self.txq = TxQueue(tx_depth)
        self.last_seq: dict[int, int | None] = dict.fromkeys(P.COMMAND_TYPES)
        self.rx_frames = 0
        self.cmd_rejected = 0
        self.config: object = None  # the config the cached constants below belong to
        self.tick_hz = 1000
        self.tick_period_us = 1000
        self.status_period_ticks = 100
        self.telemetry_hz = 100
        self.motor_acc = [0] * N_MOTORS
        self.clock_acc = 0
        # GAIT_STATUS raws: gaits accepted from the bus keep their GAIT_CMD raws by sequence
        # counter until the firmware switches one in; the active one's are then cached.
        self.accepted_gaits: dict[int, tuple[int, int, int, int]] = {}
        self.gait_key: int | None = None  # firmware active_gait_seq the cache belongs to
        self.gait_raws: tuple[int, int, int, int] = (0, 0, 0, 0)
        ids = {m.name: m.frame_id_for(node_id) for m in P.LAYOUTS.values()}
        self.ids = ids


class CanStack:
    """The CAN stack of ``firmware`` (a ``firmware.core.Firmware``) for its N robots.

    ``controllers[i]`` is robot ``i``'s emulated controller with node id ``node_ids[i]``.
    """

    def __init__(
        self,
        firmware: Any,
        controllers: Sequence[CanController],
        node_ids: Sequence[int],
        tx_queue_depth: int = 32,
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
        self.robots = [_RobotComm(node, tx_queue_depth) for node in node_ids]
        for c, rc in zip(self.controllers, self.robots, strict=True):
            c.tx_source = rc.txq.pop
        for r in range(n):
            self._refresh_config(r, self.robots[r])

    # -- counters -----------------------------------------------------------------------------
    def counters(self, robot: int) -> dict[str, int]:
        """The STATUS_COUNTERS values of ``robot`` (not wrapped)."""
        rc, c = self.robots[robot], self.controllers[robot]
        return {
            "RxFrames": rc.rx_frames,
            "CmdRejected": rc.cmd_rejected,
            "RxOverflows": c.rx_overflows,
            "TxDropped": rc.txq.dropped,
        }

    # -- RX -----------------------------------------------------------------------------------
    def before_tick(self) -> None:
        """Drain every RX FIFO: decode, validate whole, stage, queue acknowledgements."""
        for r, ctrl in enumerate(self.controllers):
            rc = self.robots[r]
            while ctrl.rx_pending and rc.txq.room_for_ack():
                frame = ctrl.read()
                assert frame is not None
                rc.rx_frames += 1
                self._handle(r, rc, frame)

    def _ack(self, rc: _RobotComm, msg_type: int, seq: int, result: ResultCode) -> None:
        if result != ResultCode.ACCEPTED:
            rc.cmd_rejected += 1
        last = rc.last_seq.get(msg_type)
        data = P.pack(P.CMD_ACK, (msg_type, seq, int(result), 0 if last is None else last))
        rc.txq.push(Frame(rc.ids["CMD_ACK"], data))

    def _handle(self, r: int, rc: _RobotComm, frame: Frame) -> None:
        msg_type, node = P.split_id(frame.can_id)
        data = frame.data
        fw = self.firmware
        if msg_type == P.ESTOP.msg_type:  # ESTOP and ESTOP_ALL: never refused
            fw.stage_estop(r)
            seq = data[0] if data else 0
            rc.last_seq[msg_type] = seq
            self._ack(rc, msg_type, seq, ResultCode.ACCEPTED)
            return
        if node == P.BROADCAST_NODE or msg_type in P.BOARD_TYPES:
            return  # only ESTOP_ALL is broadcast; board-to-host frames are not commands
        if msg_type == P.HOST_HEARTBEAT.msg_type:
            if len(data) != P.HOST_HEARTBEAT.dlc:
                self._ack(rc, msg_type, 0, ResultCode.BAD_DLC)
            else:
                fw.feed_watchdog(r)
            return
        layout = P.BY_TYPE.get(msg_type)
        if layout is None or msg_type not in P.COMMAND_TYPES:
            self._ack(
                rc,
                msg_type,
                data[P.SEQ_BYTE] if len(data) > P.SEQ_BYTE else 0,
                ResultCode.UNKNOWN_COMMAND,
            )
            return
        result, seq = self._validate_and_stage(r, rc, layout, data)
        if result == ResultCode.ACCEPTED:
            rc.last_seq[msg_type] = seq
            if layout is P.GAIT_CMD:
                lay = P.GAIT_CMD
                raws = P.unpack(lay, data)
                rc.accepted_gaits[seq] = tuple(  # type: ignore[assignment]
                    raws[lay.index(n)] for n in ("ThetaS", "Theta0", "DutyCycle", "Omega")
                )
        self._ack(rc, msg_type, seq, result)

    def _validate_and_stage(
        self, r: int, rc: _RobotComm, layout: P.MessageLayout, data: bytes
    ) -> tuple[ResultCode, int]:
        seq = data[P.SEQ_BYTE] if len(data) > P.SEQ_BYTE else 0
        if len(data) != layout.dlc:
            return ResultCode.BAD_DLC, seq
        if P.crc8(data[: P.CRC_BYTE]) != data[P.CRC_BYTE]:
            return ResultCode.BAD_CRC, seq
        if not seq_is_fresh(rc.last_seq[layout.msg_type], seq):
            return ResultCode.BAD_SEQUENCE, seq
        raws = P.unpack(layout, data)
        bad = P.out_of_range(layout, raws)
        fw = self.firmware
        if layout is P.GAIT_CMD:
            if bad is not None:
                return _RANGE_CODE.get(bad, ResultCode.VALUE_OUT_OF_RANGE), seq
            return self._stage_gait(r, raws, seq), seq
        if layout is P.MODE_CMD:
            if bad is not None:
                return ResultCode.VALUE_OUT_OF_RANGE, seq
            return ResultCode(fw.stage_mode(r, ModeRequest(raws[0]))), seq
        if layout.msg_type in _CONFIG_TYPES:
            if bad is not None:
                return ResultCode.CONFIG_OUT_OF_RANGE, seq
            return self._stage_config(r, layout, raws), seq
        return ResultCode.UNKNOWN_COMMAND, seq  # pragma: no cover - every command type is above

    def _stage_gait(self, r: int, raws: tuple[int, ...], seq: int) -> ResultCode:
        lay = P.GAIT_CMD
        ts, t0, dc, om = (raws[lay.index(n)] for n in ("ThetaS", "Theta0", "DutyCycle", "Omega"))
        try:
            gait = Gait.from_protocol(ts, t0, dc, om)
        except ValueError:
            return ResultCode.VALUE_OUT_OF_RANGE
        return ResultCode(self.firmware.stage_gait(r, gait, seq))

    def _stage_config(self, r: int, layout: P.MessageLayout, raws: tuple[int, ...]) -> ResultCode:
        changes: dict[str, Any] = {}
        for sig, raw in zip(layout.signals, raws, strict=True):
            if sig.name in CONFIG_FIELDS:
                field, kind = CONFIG_FIELDS[sig.name]
                value = sig.scale * raw
                changes[field] = int(value) if kind is int else float(value)
        try:
            config = dataclasses.replace(self.firmware.config(r), **changes)
        except ValueError:  # ConfigError: the firmware's validation names the field
            return ResultCode.CONFIG_OUT_OF_RANGE
        return ResultCode(self.firmware.stage_config(r, config))

    # -- TX -----------------------------------------------------------------------------------
    def _refresh_config(self, r: int, rc: _RobotComm) -> None:
        cfg = self.firmware.config(r)
        rc.config = cfg
        rc.tick_hz = int(cfg.tick_hz)
        rc.tick_period_us = 1_000_000 // rc.tick_hz
        rc.status_period_ticks = max(1, rc.tick_hz * STATUS_PERIOD_MS // 1000)
        rc.telemetry_hz = min(int(cfg.telemetry_hz), rc.tick_hz)
        # stagger: motor i first fires i/6 of a period after the clock frame
        rc.motor_acc = [rc.tick_hz - 1 - (i * rc.tick_hz) // N_MOTORS for i in range(N_MOTORS)]
        rc.clock_acc = rc.tick_hz - 1

    def _gait_raws(self, r: int, rc: _RobotComm, active_seq: int) -> tuple[int, int, int, int]:
        """GAIT_STATUS raws of the active gait: integer lookups, no Gait built per cycle.

        Keyed by the firmware's active gait sequence (-1: none). On a change, the raws of
        the gait accepted from the bus with that counter are taken (after the tick, every
        accepted gait is either active or superseded, so the rest are forgotten); a gait
        staged through the firmware API directly (not from the bus) is converted once.
        """
        if rc.gait_key != active_seq:
            rc.gait_key = active_seq
            if active_seq < 0:  # no gait yet: all zero
                raws: tuple[int, int, int, int] | None = (0, 0, 0, 0)
            else:
                raws = rc.accepted_gaits.pop(active_seq & 0xFF, None)
            rc.accepted_gaits.clear()
            if raws is None:
                gait = self.firmware.active_gait(r)
                raws = (0, 0, 0, 0) if gait is None else gait.to_protocol()
            rc.gait_raws = raws
        return rc.gait_raws

    def after_tick(self) -> None:
        """Queue the cyclic status and telemetry frames due after this tick."""
        fw = self.firmware
        tick_counts = fw.tick_count
        for r, rc in enumerate(self.robots):
            if fw.config(r) is not rc.config:
                self._refresh_config(r, rc)
            tick = int(tick_counts[r])
            txq = rc.txq
            if tick % rc.status_period_ticks == 0:
                self._queue_status(r, rc, tick)
            rate = rc.telemetry_hz
            if rate <= 0:
                continue
            hz = rc.tick_hz
            tick_lo = tick & 0xFFFF
            rc.clock_acc += rate
            if rc.clock_acc >= hz:
                rc.clock_acc -= hz
                data = P.pack(
                    P.CLOCK_TELEM,
                    (
                        tick_lo,
                        _MAP_PHASE(int(fw.phase_q32[r])),
                        int(fw.cycle_count[r]) & 0xFFFF,
                        max(0, int(fw.active_gait_seq[r])) & 0xFF,
                    ),
                )
                txq.push(Frame(rc.ids["CLOCK_TELEM"], data))
            acc = rc.motor_acc
            motor_id = rc.ids["MOTOR_TELEM"]
            for i in range(N_MOTORS):
                acc[i] += rate
                if acc[i] >= hz:
                    acc[i] -= hz
                    data = P.pack(
                        _MT,
                        (
                            i,
                            _MAP_PWM(int(fw.pwm_q15[r, i])),
                            _MAP_VEL(int(fw.omega_est_q16[r, i])),
                            tick_lo,
                            _MAP_ANGLE(int(fw.theta_q24[r, i])),
                            _MAP_ERR(int(fw.error_q24[r, i])),
                        ),
                    )
                    txq.push(Frame(motor_id, data))

    def _queue_status(self, r: int, rc: _RobotComm, tick: int) -> None:
        fw = self.firmware
        active_seq = int(fw.active_gait_seq[r])  # -1 before the first gait
        seq = max(0, active_seq) & 0xFF
        status = (
            int(fw.state[r]),
            rc.tick_period_us,
            int(fw.faults[r]) & 0xFF,
            seq,
            tick & 0xFFFFFFFF,
        )
        counters = self.counters(r)
        txq = rc.txq
        txq.push(Frame(rc.ids["STATUS"], P.pack(P.STATUS, status)))
        txq.push(
            Frame(
                rc.ids["STATUS_COUNTERS"],
                P.pack(P.STATUS_COUNTERS, tuple(v & 0xFFFF for v in counters.values())),
            )
        )
        ts, t0, dc, om = self._gait_raws(r, rc, active_seq)
        txq.push(Frame(rc.ids["GAIT_STATUS"], P.pack(P.GAIT_STATUS, (ts, t0, dc, om, seq))))
