"""Sans-IO SandBot frames for the host, built with cantools from ``dbc/sandbot.dbc``.

``build_*`` functions return a ready :class:`can.Message` (sequence counter and CRC filled
in); nothing here touches a bus. :func:`parse` turns any received frame into a typed record
(or None for frames that are not SandBot's). Physical values are SI (rad, rad/s, s) unless
the name says otherwise.

Identifiers: ``(msg_type << 4) | node_id`` (see the DBC's database comment); the DBC holds
node 1's ids, other nodes are derived here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import can
import cantools
from crccheck.crc import Crc8SaeJ1850

from firmware.states import Fault, ModeRequest, ResultCode, State

DBC_PATH = Path(__file__).resolve().parents[1] / "dbc" / "sandbot.dbc"


def _load_can_db(path: Path) -> cantools.database.can.Database:
    """The CAN database in the DBC file at ``path`` (TypeError for a diagnostics database)."""
    db = cantools.database.load_file(str(path), strict=True)
    if not isinstance(db, cantools.database.can.Database):
        raise TypeError(f"{path} is not a CAN database")
    return db


DB = _load_can_db(DBC_PATH)

NODE_MASK = 0x00F
BROADCAST = 0
DEFAULT_NODE = 1
_BY_TYPE = {m.frame_id >> 4: m for m in DB.messages if m.name != "ESTOP_ALL"}
MSG_TYPE: dict[str, int] = {m.name: m.frame_id >> 4 for m in DB.messages}
#: [s] HOST_HEARTBEAT period: the DBC's GenMsgCycleTime (the client's default, and busload's)
_HEARTBEAT_CYCLE_MS = DB.get_message_by_name("HOST_HEARTBEAT").cycle_time
if _HEARTBEAT_CYCLE_MS is None:
    raise TypeError(f"{DBC_PATH}: HOST_HEARTBEAT has no GenMsgCycleTime")
HEARTBEAT_PERIOD_S: float = _HEARTBEAT_CYCLE_MS / 1000


class ProtocolError(ValueError):
    """A value that cannot be sent (the message names the allowed range)."""


def frame_id(name: str, node_id: int = DEFAULT_NODE) -> int:
    """Arbitration id of message ``name`` for ``node_id`` (0 = broadcast, ESTOP only)."""
    check_node(node_id, allow_broadcast=name in ("ESTOP", "ESTOP_ALL"))
    return (MSG_TYPE[name] << 4) | node_id


def check_node(node_id: int, allow_broadcast: bool = False) -> int:
    lo = 0 if allow_broadcast else 1
    if not isinstance(node_id, int) or not lo <= node_id <= 15:
        raise ProtocolError(f"node id must be an integer in [{lo}, 15] (got {node_id!r})")
    return node_id


def crc8(data: bytes | bytearray) -> int:
    """CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) as named in the DBC."""
    return int(Crc8SaeJ1850.calc(bytes(data)))


def signal_range(message: str, signal: str) -> tuple[float, float, str]:
    """``(minimum, maximum, unit)`` of a signal as the DBC gives it."""
    sig = DB.get_message_by_name(message).get_signal_by_name(signal)
    if sig.minimum is None or sig.maximum is None:
        raise ValueError(f"{message}.{signal} has no range in the DBC")
    return float(sig.minimum), float(sig.maximum), sig.unit or ""


def _check_ranges(
    message: cantools.database.Message, values: dict[str, Any], label: dict[str, str]
) -> None:
    for name, value in values.items():
        sig = message.get_signal_by_name(name)
        if sig.minimum is None or sig.maximum is None:
            continue
        # a unit-scaled signal carries whole numbers: a fraction would be rounded silently
        whole = sig.scale == 1 and sig.offset == 0 and not sig.is_float
        if (
            not isinstance(value, int | float)
            or not sig.minimum <= value <= sig.maximum
            or (whole and not float(value).is_integer())
        ):
            unit = f" {sig.unit}" if sig.unit and sig.unit not in ("count", "enum") else ""
            kind = " an integer" if whole else ""
            raise ProtocolError(
                f"{label.get(name, name)} must be{kind} in [{sig.minimum:g}, {sig.maximum:g}]{unit} (got {value!r})"
            )


def _encode(
    name: str, node_id: int, values: dict[str, Any], strict: bool, label: dict[str, str]
) -> can.Message:
    message = DB.get_message_by_name(name)
    crc_signal = next(
        (s.name for s in message.signals if s.start == 56 and s.name.endswith("Crc")), None
    )
    if strict:
        _check_ranges(message, values, label)
    full = dict(values)
    if crc_signal is not None:
        full[crc_signal] = 0
    try:
        data = bytearray(message.encode(full, scaling=True, strict=False))
    except (OverflowError, cantools.database.EncodeError, ValueError) as exc:
        raise ProtocolError(f"{name}: cannot encode {values}: {exc}") from None
    if crc_signal is not None:
        data[7] = crc8(data[:7])
    return can.Message(
        arbitration_id=frame_id(name, node_id), data=bytes(data), is_extended_id=False
    )


def _seq(seq: int) -> int:
    if not isinstance(seq, int) or not 0 <= seq <= 255:
        raise ProtocolError(f"sequence counter must be in [0, 255] (got {seq!r})")
    return seq


# ---------------------------------------------------------------------------------------------
# Builders
# ---------------------------------------------------------------------------------------------
def build_estop(seq: int = 0, node_id: int = DEFAULT_NODE) -> can.Message:
    """ESTOP for ``node_id``, or ESTOP_ALL (id 0x000) when ``node_id`` is 0."""
    name = "ESTOP_ALL" if node_id == BROADCAST else "ESTOP"
    return _encode(name, node_id, {"EstopSeq": _seq(seq)}, True, {})


def build_mode(
    request: ModeRequest | int, seq: int, node_id: int = DEFAULT_NODE, strict: bool = True
) -> can.Message:
    """MODE_CMD requesting ``request`` (ModeRequest)."""
    if strict and (isinstance(request, bool) or not isinstance(request, int)):
        raise ValueError(f"requested state must be a ModeRequest (1..4), got {request!r}")
    return _encode(
        "MODE_CMD",
        node_id,
        {"RequestedState": int(request), "ModeSeq": _seq(seq)},
        strict,
        {"RequestedState": "requested state"},
    )


GAIT_LABELS = {"ThetaS": "theta_s", "Theta0": "theta_0", "DutyCycle": "d_c", "Omega": "omega"}


def build_gait(
    theta_s: float,
    theta_0: float,
    d_c: float,
    omega: float,
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
) -> can.Message:
    """GAIT_CMD for {theta_s [rad], theta_0 [rad], d_c [-]} at omega [rad/s].

    Values are rounded to the DBC resolution (0.001 rad, 0.001, 0.01 rad/s). ``strict``
    (default) raises :class:`ProtocolError` naming the allowed range before anything is
    built; ``strict=False`` builds any value the bit field can hold (to test rejections).
    """
    values = {
        "ThetaS": theta_s,
        "Theta0": theta_0,
        "DutyCycle": d_c,
        "Omega": omega,
        "GaitSeq": _seq(seq),
    }
    return _encode("GAIT_CMD", node_id, values, strict, GAIT_LABELS)


PD_LABELS = {"Kp": "kp", "Kd": "kd", "MaxDuty": "max_duty"}
LIMITS_LABELS = {
    "MaxLegSpeed": "max_leg_speed",
    "StallError": "stall_error_rad",
    "StallTime": "stall_time_s",
    "StandSpeed": "stand_speed",
}
COMM_LABELS = {
    "TelemetryRate": "telemetry_hz",
    "WatchdogTimeout": "watchdog_timeout_ms",
    "WatchdogStop": "watchdog_stop_s",
}
#: The firmware's default longest watchdog stop [s] (FirmwareConfig.watchdog_stop_s).
DEFAULT_WATCHDOG_STOP_S = 2.0


def build_config_pd(
    kp: float,
    kd: float,
    max_duty: float,
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
) -> can.Message:
    """CONFIG_PD: kp [duty/rad], kd [duty/(rad/s)], max_duty [fraction]."""
    values = {"Kp": kp, "Kd": kd, "MaxDuty": max_duty, "PdSeq": _seq(seq)}
    return _encode("CONFIG_PD", node_id, values, strict, PD_LABELS)


def build_config_limits(
    max_leg_speed: float,
    stall_error_rad: float,
    stall_time_s: float,
    stand_speed: float,
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
) -> can.Message:
    """CONFIG_LIMITS: max_leg_speed [rad/s], stall_error_rad [rad], stall_time_s [s], stand_speed [rad/s]."""
    values = {
        "MaxLegSpeed": max_leg_speed,
        "StallError": stall_error_rad,
        "StallTime": stall_time_s,
        "StandSpeed": stand_speed,
        "LimitsSeq": _seq(seq),
    }
    return _encode("CONFIG_LIMITS", node_id, values, strict, LIMITS_LABELS)


def build_config_comm(
    telemetry_hz: int,
    watchdog_timeout_ms: int,
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
    watchdog_stop_s: float = DEFAULT_WATCHDOG_STOP_S,
) -> can.Message:
    """CONFIG_COMM: telemetry_hz [Hz] per motor, watchdog_timeout_ms [ms] (0 = off),
    watchdog_stop_s [s] (longest controlled stop after a watchdog timeout)."""
    values = {
        "TelemetryRate": telemetry_hz,
        "WatchdogTimeout": watchdog_timeout_ms,
        "WatchdogStop": watchdog_stop_s,
        "CommSeq": _seq(seq),
    }
    return _encode("CONFIG_COMM", node_id, values, strict, COMM_LABELS)


def build_heartbeat(counter: int, node_id: int = DEFAULT_NODE) -> can.Message:
    """HOST_HEARTBEAT (feeds the watchdog)."""
    return _encode("HOST_HEARTBEAT", node_id, {"HeartbeatCounter": counter & 0xFF}, True, {})


# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Ack:
    node_id: int
    msg_type: int  # AckedMsgType
    seq: int
    result: ResultCode
    last_accepted_seq: int

    @property
    def accepted(self) -> bool:
        return self.result == ResultCode.ACCEPTED


@dataclass(frozen=True)
class Status:
    node_id: int
    state: State
    faults: Fault
    active_gait_seq: int
    tick_period_us: int
    tick: int  # firmware tick mod 2^32


@dataclass(frozen=True)
class Counters:
    node_id: int
    rx_frames: int
    cmd_rejected: int
    rx_overflows: int
    tx_dropped: int


@dataclass(frozen=True)
class GaitStatus:
    node_id: int
    theta_s: float  # [rad]
    theta_0: float  # [rad]
    d_c: float
    omega: float  # [rad/s]
    seq: int


@dataclass(frozen=True)
class ClockSample:
    node_id: int
    tick_lo: int  # firmware tick mod 65536
    phase: float  # [cycle] 0..1
    cycle_count: int
    gait_seq: int


@dataclass(frozen=True)
class MotorSample:
    node_id: int
    motor: int
    tick_lo: int  # firmware tick mod 65536
    angle_rad: float  # wrapped to [-pi, pi)
    velocity_rad_s: float
    pwm: float  # duty, -1..1
    tracking_error_rad: float


@dataclass(frozen=True)
class Command:
    """A host-to-board frame seen on the bus (for monitors and tests)."""

    node_id: int
    name: str
    signals: dict[str, Any]


Record = Ack | Status | Counters | GaitStatus | ClockSample | MotorSample | Command


def parse(msg: can.Message) -> Record | None:
    """Decode ``msg`` into a record; None if it is not a well-formed SandBot frame."""
    if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
        return None
    msg_type, node = msg.arbitration_id >> 4, msg.arbitration_id & NODE_MASK
    message = (
        DB.get_message_by_name("ESTOP_ALL") if msg.arbitration_id == 0 else _BY_TYPE.get(msg_type)
    )
    if message is None or len(msg.data) < message.length:
        return None
    try:
        decoded = message.decode(
            bytes(msg.data[: message.length]), decode_choices=False, scaling=True
        )
    except (cantools.database.DecodeError, ValueError):
        return None
    if not isinstance(decoded, Mapping):  # a container message's list (none in this DBC)
        return None
    # decode_choices=False: every value is a number (int, or float where scaled)
    v = cast(Mapping[str, int | float], decoded)
    name = message.name
    if name == "CMD_ACK":
        try:
            result = ResultCode(int(v["Result"]))
        except ValueError:
            return None
        return Ack(
            node, int(v["AckedMsgType"]), int(v["AckedSeq"]), result, int(v["LastAcceptedSeq"])
        )
    if name == "STATUS":
        try:
            state = State(int(v["State"]))
        except ValueError:
            return None
        return Status(
            node,
            state,
            Fault(int(v["Faults"])),
            int(v["ActiveGaitSeq"]),
            int(v["TickPeriodUs"]),
            int(v["Tick"]),
        )
    if name == "STATUS_COUNTERS":
        return Counters(
            node,
            int(v["RxFrames"]),
            int(v["CmdRejected"]),
            int(v["RxOverflows"]),
            int(v["TxDropped"]),
        )
    if name == "GAIT_STATUS":
        return GaitStatus(
            node,
            float(v["ActiveThetaS"]),
            float(v["ActiveTheta0"]),
            float(v["ActiveDutyCycle"]),
            float(v["ActiveOmega"]),
            int(v["ActiveGaitSeq"]),
        )
    if name == "CLOCK_TELEM":
        return ClockSample(
            node,
            int(v["TickLo"]),
            float(v["ClockPhase"]),
            int(v["CycleCount"]),
            int(v["ActiveGaitSeq"]),
        )
    if name == "MOTOR_TELEM":
        return MotorSample(
            node,
            int(v["MotorIndex"]),
            int(v["TickLo"]),
            float(v["LegAngle"]),
            float(v["LegVelocity"]),
            float(v["Pwm"]),
            float(v["TrackingError"]),
        )
    return Command(node, name, dict(v))
