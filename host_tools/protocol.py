"""Sans-IO SandBot frames for the host, built with cantools from the DBC (``firmware.dbc``).

``build_*`` functions return a ready :class:`can.Message` (sequence counter and CRC filled
in); nothing here touches a bus. :func:`parse` turns any received frame into a typed record
(or None for frames that are not SandBot's). Physical values are SI (rad, rad/s, s) unless
the name says otherwise.

Identifiers: ``firmware.dbc`` (one id arithmetic and one strict loader for firmware and
host); the DBC holds node 1's ids, other nodes are derived with it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import can
import cantools
from crccheck.crc import Crc8SaeJ1850

from firmware import dbc
from firmware.dbc import DBC_PATH, DEFAULT_NODE, NODE_MASK, msg_type_of, node_of
from firmware.states import Fault, ModeRequest, ResultCode, State
from host_tools.errors import ProtocolError

__all__ = ["DBC_PATH", "DEFAULT_NODE", "NODE_MASK", "ProtocolError"]

DB = dbc.database()

BROADCAST = dbc.BROADCAST_NODE
_BY_TYPE = {msg_type_of(m.frame_id): m for m in DB.messages if m.name != "ESTOP_ALL"}
MSG_TYPE: dict[str, int] = {m.name: msg_type_of(m.frame_id) for m in DB.messages}
#: [s] HOST_HEARTBEAT period: the DBC's GenMsgCycleTime (the client's default, and busload's)
_HEARTBEAT_CYCLE_MS = DB.get_message_by_name("HOST_HEARTBEAT").cycle_time
if _HEARTBEAT_CYCLE_MS is None:
    raise TypeError(f"{DBC_PATH}: HOST_HEARTBEAT has no GenMsgCycleTime")
HEARTBEAT_PERIOD_S: float = _HEARTBEAT_CYCLE_MS / 1000


def frame_id(name: str, node_id: int = DEFAULT_NODE) -> int:
    """Arbitration id of message ``name`` for ``node_id`` (0 = broadcast, ESTOP only)."""
    check_node(node_id, allow_broadcast=name in ("ESTOP", "ESTOP_ALL"))
    return dbc.make_id(MSG_TYPE[name], node_id)


def check_node(node_id: int, allow_broadcast: bool = False) -> int:
    lo, hi = (0 if allow_broadcast else 1), dbc.MAX_NODE
    if not isinstance(node_id, int) or not lo <= node_id <= hi:
        raise ProtocolError(f"node id must be an integer in [{lo}, {hi}] (got {node_id!r})")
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
    name, signal = ("ESTOP_ALL", "EstopAllSeq") if node_id == BROADCAST else ("ESTOP", "EstopSeq")
    return _encode(name, node_id, {signal: _seq(seq)}, True, {})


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


#: BOARD_INFO pages (the DBC's InfoPage table) and the BOARD_QUERY flag asking for each
PAGES: dict[str, int] = {
    "DEVICE_INFO": 0,
    "SEQUENCES": 1,
    "CONFIG_PD": 2,
    "CONFIG_LIMITS": 3,
    "CONFIG_COMM": 4,
}
_QUERY_FLAG = {
    "DEVICE_INFO": "QueryDeviceInfo",
    "SEQUENCES": "QuerySequences",
    "CONFIG_PD": "QueryConfigPd",
    "CONFIG_LIMITS": "QueryConfigLimits",
    "CONFIG_COMM": "QueryConfigComm",
}


def build_query(*pages: str, node_id: int = DEFAULT_NODE) -> can.Message:
    """BOARD_QUERY asking for the BOARD_INFO ``pages`` (names of :data:`PAGES`)."""
    unknown = set(pages) - set(PAGES)
    if not pages or unknown:
        raise ProtocolError(f"pages must be some of {sorted(PAGES)} (got {pages!r})")
    flags = {flag: int(page in pages) for page, flag in _QUERY_FLAG.items()}
    return _encode("BOARD_QUERY", node_id, flags, True, {})


# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Ack:
    """CMD_ACK. ``values``: filled in by the client, the command's signals as the board
    holds them (the sent frame decoded: SI values quantised to the DBC's resolution)."""

    node_id: int
    msg_type: int  # AckedMsgType
    seq: int
    result: ResultCode
    last_accepted_seq: int
    state: State = State.BOOT  # the board's state when it handled the command
    seq_valid: bool = False  # the board has accepted a command of this type since boot
    has_gait: bool = False  # the board holds an accepted gait
    signal: str | None = None  # the refused signal (CONFIG_/VALUE_OUT_OF_RANGE)
    max_leg_speed: float | None = None  # [rad/s] the limit (LEG_SPEED_TOO_HIGH)
    values: dict[str, float] = field(default_factory=dict, compare=False)

    @property
    def accepted(self) -> bool:
        return self.result == ResultCode.ACCEPTED

    @property
    def next_seq(self) -> int:
        """The counter the next command of this type should carry."""
        return (self.last_accepted_seq + 1) & 0xFF if self.seq_valid else 1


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
class DeviceInfo:
    """BOARD_INFO page DEVICE_INFO."""

    node_id: int
    firmware_version: tuple[int, int, int]
    dbc_version: int
    tick_hz: int


@dataclass(frozen=True)
class Sequences:
    """BOARD_INFO page SEQUENCES: per sequenced message type, the last accepted counter
    (None before the first since boot)."""

    node_id: int
    last: dict[int, int | None]
    has_gait: bool
    state: State

    def next_seq(self, msg_type: int) -> int:
        last = self.last.get(msg_type)
        return 1 if last is None else (last + 1) & 0xFF


@dataclass(frozen=True)
class ConfigPage:
    """BOARD_INFO page CONFIG_PD, CONFIG_LIMITS or CONFIG_COMM: FirmwareConfig field ->
    value the board holds (SI, or the field's unit: Hz, ms)."""

    node_id: int
    page: str
    values: dict[str, float]


_SEQ_SUFFIX = {"MODE_CMD": "Mode", "GAIT_CMD": "Gait", "CONFIG_PD": "Pd"}
_SEQ_SUFFIX |= {"CONFIG_LIMITS": "Limits", "CONFIG_COMM": "Comm"}
#: BOARD_INFO config signal -> FirmwareConfig field
CONFIG_READBACK: dict[str, str] = {
    "CfgKp": "kp",
    "CfgKd": "kd",
    "CfgMaxDuty": "max_duty",
    "CfgMaxLegSpeed": "max_leg_speed",
    "CfgStallError": "stall_error_rad",
    "CfgStallTime": "stall_time_s",
    "CfgStandSpeed": "stand_speed",
    "CfgTelemetryRate": "telemetry_hz",
    "CfgWatchdogTimeout": "watchdog_timeout_ms",
    "CfgWatchdogStop": "watchdog_stop_s",
}
_INT_FIELDS = {"telemetry_hz", "watchdog_timeout_ms"}


@dataclass(frozen=True)
class Command:
    """A host-to-board frame seen on the bus (for monitors and tests)."""

    node_id: int
    name: str
    signals: dict[str, Any]


Record = (
    Ack
    | Status
    | Counters
    | GaitStatus
    | ClockSample
    | MotorSample
    | DeviceInfo
    | Sequences
    | ConfigPage
    | Command
)

#: multiplexed and per-message signal names -> the name without the message prefix or the
#: motor suffix (LegAngle3 -> LegAngle, ClockTickLo -> TickLo), for code that reads one
#: kind of signal from several messages or motors
_GENERIC = {"ClockTickLo": "TickLo", "ClockGaitSeq": "ActiveGaitSeq"}
_GENERIC |= {"StatusGaitSeq": "ActiveGaitSeq", "EstopAllSeq": "EstopSeq"}
_MOTOR_SIGNALS = ("Pwm", "LegVelocity", "TickLo", "LegAngle", "TrackingError")
_GENERIC |= {f"{n}{i}": n for n in _MOTOR_SIGNALS for i in range(6)}


def generic_names(decoded: Any) -> dict[str, Any]:
    """``decoded`` (a cantools decode of one frame) with generic signal names: the motor
    suffix of MOTOR_TELEM's multiplexed signals dropped (LegAngle3 -> LegAngle), TickLo and
    ActiveGaitSeq under one name in every message that carries them."""
    if not isinstance(decoded, Mapping):  # a container message's list (none in this DBC)
        raise TypeError(f"a decoded frame's signals expected, got {type(decoded)}")
    return {_GENERIC.get(str(k), str(k)): v for k, v in decoded.items()}


def specific_names(message: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`generic_names` for ``message``: generic signal names (TickLo,
    ActiveGaitSeq, LegAngle, and Faults as one bit field) turned into the DBC's."""
    out = dict(values)
    if message == "MOTOR_TELEM":
        i = int(out["MotorIndex"])
        out = {f"{k}{i}" if k in _MOTOR_SIGNALS else k: v for k, v in out.items()}
    rename = {
        "STATUS": {"ActiveGaitSeq": "StatusGaitSeq"},
        "CLOCK_TELEM": {"TickLo": "ClockTickLo", "ActiveGaitSeq": "ClockGaitSeq"},
        "ESTOP_ALL": {"EstopSeq": "EstopAllSeq"},
    }.get(message, {})
    out = {rename.get(k, k): v for k, v in out.items()}
    if message == "STATUS" and "Faults" in out:
        bits = int(out.pop("Faults"))
        for j, name in enumerate(("FaultStall", "FaultEncoderJump", "FaultEstop", "FaultWatchdog")):
            out[name] = (bits >> j) & 1
    return out


#: bits of TickLo (CLOCK_TELEM, MOTOR_TELEM): the firmware tick modulo 2**16
TICK_LO_BITS = 16


def unwrap_tick(tick_lo: int, ref: int | None) -> int:
    """The full tick whose low 16 bits are ``tick_lo``, nearest to the full tick ``ref``
    (within half a wrap, [-32768, 32768)); ``tick_lo`` itself when there is no ``ref``.
    The one TickLo unwrapping of the host tools (client stream and log reader)."""
    if ref is None:
        return tick_lo
    half, mask = 1 << (TICK_LO_BITS - 1), (1 << TICK_LO_BITS) - 1
    return ref + (((tick_lo - ref) + half) & mask) - half


def faults_of(v: Mapping[str, int | float]) -> Fault:
    """The fault bits of a decoded STATUS (one signal per bit)."""
    bits = ("FaultStall", "FaultEncoderJump", "FaultEstop", "FaultWatchdog")
    flags = (Fault.STALL, Fault.ENCODER_JUMP, Fault.ESTOP, Fault.WATCHDOG)
    out = Fault.NONE
    for name, flag in zip(bits, flags, strict=True):
        if int(v[name]):
            out |= flag
    return out


def sent_values(msg: can.Message) -> dict[str, float]:
    """The values a command frame carries as the board reads them (SI, quantised to the
    DBC's resolution), by the builders' argument names; counters and CRCs left out."""
    message = _BY_TYPE.get(msg_type_of(msg.arbitration_id))
    if message is None:
        return {}
    decoded = message.decode(bytes(msg.data), decode_choices=False, scaling=True)
    labels = GAIT_LABELS | PD_LABELS | LIMITS_LABELS | COMM_LABELS
    out: dict[str, float] = {}
    for name, value in cast(Mapping[str, float], decoded).items():
        if name in labels:
            out[labels[name]] = round(float(value), 6)  # the DBC's decimal steps, exactly
        elif name == "RequestedState":
            out["requested_state"] = float(value)
    return out


def _signal_at(msg_type: int, start: int) -> str | None:
    message = _BY_TYPE.get(msg_type)
    if message is None:
        return None
    return next((s.name for s in message.signals if s.start == start), None)


def parse(msg: can.Message) -> Record | None:
    """Decode ``msg`` into a record; None if it is not a well-formed SandBot frame."""
    if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
        return None
    msg_type, node = msg_type_of(msg.arbitration_id), node_of(msg.arbitration_id)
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
    v = cast(Mapping[str, int | float], generic_names(decoded))
    name = message.name
    if name == "CMD_ACK":
        try:
            result, state = ResultCode(int(v["Result"])), State(int(v["AckState"]))
        except ValueError:
            return None
        acked = int(v["AckedMsgType"])
        return Ack(
            node,
            acked,
            int(v["AckedSeq"]),
            result,
            int(v["LastAcceptedSeq"]),
            state,
            bool(v["AckSeqValid"]),
            bool(v["AckHasGait"]),
            _signal_at(acked, int(v["AckSignalStart"])) if v["AckSignalValid"] else None,
            float(v["AckMaxLegSpeed"]) if result == ResultCode.LEG_SPEED_TOO_HIGH else None,
        )
    if name == "BOARD_INFO":
        return _board_info(node, v)
    if name == "STATUS":
        try:
            state = State(int(v["State"]))
        except ValueError:
            return None
        return Status(
            node,
            state,
            faults_of(v),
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


def _board_info(node: int, v: Mapping[str, int | float]) -> Record | None:
    page = int(v["InfoPage"])
    if page == PAGES["DEVICE_INFO"]:
        version = (int(v["FirmwareMajor"]), int(v["FirmwareMinor"]), int(v["FirmwarePatch"]))
        return DeviceInfo(node, version, int(v["DbcVersion"]), int(v["BoardTickRate"]))
    if page == PAGES["SEQUENCES"]:
        last: dict[int, int | None] = {}
        for name, suffix in _SEQ_SUFFIX.items():
            valid = bool(v[f"SeqValid{suffix}"])
            last[MSG_TYPE[name]] = int(v[f"Seq{suffix}"]) if valid else None
        try:
            state = State(int(v["BoardState"]))
        except ValueError:
            return None
        return Sequences(node, last, bool(v["BoardHasGait"]), state)
    names = {n: p for n, p in PAGES.items() if p == page}
    if not names:
        return None
    values: dict[str, float] = {}
    for sig, field_name in CONFIG_READBACK.items():
        if sig in v:
            x = v[sig]
            values[field_name] = int(round(x)) if field_name in _INT_FIELDS else float(x)
    return ConfigPage(node, next(iter(names)), values)
