"""Sans-IO SandBot command frames for the host, built with cantools from the DBC (``firmware.dbc``).

``build_*`` functions return a ready :class:`can.Message` (sequence counter and CRC filled
in). A command carries the board's session nonce of this boot (``session``, read from
BOARD_INFO page SESSION): every CRC covers it and MODE_CMD sends it; with the default 0 (a
host that never joined) the board answers BAD_SESSION. Nothing here touches a bus (received
frames: :func:`host_tools.logs.decode.parse`). Physical values are SI (rad, rad/s, s) unless
the name says otherwise. Use it through ``host_tools.client.frames``.

Identifiers: ``firmware.dbc`` (one id arithmetic and one strict loader for firmware and
host); the DBC holds node 1's ids, other nodes are derived with it.
"""

from __future__ import annotations

import typing
from typing import Any

import can
import cantools
from crccheck.crc import Crc8SaeJ1850

from firmware import dbc
from firmware.adapt import DEFAULT_STEP_RAWS, FULL_BOX_RAWS
from firmware.dbc import DBC_PATH, DEFAULT_NODE, NODE_MASK, msg_type_of, node_of
from firmware.states import Fault, ModeRequest, ResultCode, State
from host_tools.errors import ProtocolError
from host_tools.logs.decode import BY_TYPE, COUNTER_PAGE, DB, MSG_TYPE, parse
from host_tools.logs.messages import (
    ADAPT_LABELS,
    ADAPT_PAGES,
    COMM_LABELS,
    GAIT_LABELS,
    LIMITS_LABELS,
    PAGES,
    PD_LABELS,
    Command,
    snake_case,
)

__all__ = [
    "ADAPT_LABELS",
    "Bounds",
    "COMM_LABELS",
    "COUNTER_PAGE",
    "DB",
    "DBC_PATH",
    "DEFAULT_NODE",
    "GAIT_LABELS",
    "LIMITS_LABELS",
    "MSG_TYPE",
    "NODE_MASK",
    "PAGES",
    "PD_LABELS",
    "Fault",
    "ModeRequest",
    "ProtocolError",
    "ResultCode",
    "State",
    "msg_type_of",
    "node_of",
]

BROADCAST = dbc.BROADCAST_NODE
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


def _session(session: int) -> int:
    if isinstance(session, bool) or not isinstance(session, int) or not 0 <= session <= 0xFFFFFFFF:
        raise ProtocolError(
            f"session nonce must be an integer in [0, 4294967295] (got {session!r})"
        )
    return session


def command_crc(session: int, data: bytes | bytearray) -> int:
    """A command's CRC: CRC-8/SAE-J1850 over the session nonce (4 bytes little-endian, not
    sent) followed by data bytes 0..6 (the DBC's database comment)."""
    return crc8(_session(session).to_bytes(4, "little") + bytes(data[:7]))


def seal(msg: can.Message, session: int) -> can.Message:
    """``msg`` (a command built for session 0, or by hand) re-sealed for ``session``: its
    CRC recomputed over the nonce (MODE_CMD's ModeSession set too). A frame whose CRC was
    wrong for session 0 stays exactly as wrong: test harnesses seal every frame they send."""
    data = bytearray(msg.data)
    name = BY_TYPE.get(msg_type_of(msg.arbitration_id))
    if name is None or len(data) != 8 or not any(s.name.endswith("Crc") for s in name.signals):
        return msg
    unjoined_mode = name.name == "MODE_CMD" and int.from_bytes(data[1:5], "little") == 0
    if data[7] == command_crc(session, data) and not (unjoined_mode and session != 0):
        return msg  # sealed for this session already
    error = data[7] ^ command_crc(0, data)  # 0 for a frame that was right for session 0
    if unjoined_mode:  # (a damaged CRC may be right for the nonce by chance: still set it)
        data[1:5] = _session(session).to_bytes(4, "little")
    data[7] = command_crc(session, data) ^ error
    return can.Message(
        arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=msg.is_extended_id
    )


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
    name: str,
    node_id: int,
    values: dict[str, Any],
    strict: bool,
    label: dict[str, str],
    session: int = 0,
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
        data[7] = command_crc(session, data)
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
    request: ModeRequest | int,
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
    session: int = 0,
) -> can.Message:
    """MODE_CMD requesting ``request`` (ModeRequest) in ``session`` (the board's nonce)."""
    if strict and (isinstance(request, bool) or not isinstance(request, int)):
        raise ProtocolError(f"requested state must be a ModeRequest (1..4), got {request!r}")
    values = {
        "RequestedState": int(request),
        "ModeSession": _session(session),
        "ModeSeq": _seq(seq),
    }
    return _encode(
        "MODE_CMD", node_id, values, strict, {"RequestedState": "requested state"}, session
    )


def build_gait(
    theta_s: float,
    theta_0: float,
    d_c: float,
    omega: float,
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
    session: int = 0,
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
    return _encode("GAIT_CMD", node_id, values, strict, GAIT_LABELS, session)


#: The firmware's default longest watchdog stop [s] (FirmwareConfig.watchdog_stop_s).
DEFAULT_WATCHDOG_STOP_S = 2.0


def build_config_pd(
    kp: float,
    kd: float,
    max_duty: float,
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
    session: int = 0,
) -> can.Message:
    """CONFIG_PD: kp [duty/rad], kd [duty/(rad/s)], max_duty [fraction]."""
    values = {"Kp": kp, "Kd": kd, "MaxDuty": max_duty, "PdSeq": _seq(seq)}
    return _encode("CONFIG_PD", node_id, values, strict, PD_LABELS, session)


def build_config_limits(
    max_leg_speed: float,
    stall_error_rad: float,
    stall_time_s: float,
    stand_speed: float,
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
    session: int = 0,
) -> can.Message:
    """CONFIG_LIMITS: max_leg_speed [rad/s], stall_error_rad [rad], stall_time_s [s], stand_speed [rad/s]."""
    values = {
        "MaxLegSpeed": max_leg_speed,
        "StallError": stall_error_rad,
        "StallTime": stall_time_s,
        "StandSpeed": stand_speed,
        "LimitsSeq": _seq(seq),
    }
    return _encode("CONFIG_LIMITS", node_id, values, strict, LIMITS_LABELS, session)


def build_config_comm(
    telemetry_hz: int,
    watchdog_timeout_ms: int,
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
    watchdog_stop_s: float = DEFAULT_WATCHDOG_STOP_S,
    session: int = 0,
) -> can.Message:
    """CONFIG_COMM: telemetry_hz [Hz] per motor, watchdog_timeout_ms [ms] (0 = off),
    watchdog_stop_s [s] (longest controlled stop after a watchdog timeout)."""
    values = {
        "TelemetryRate": telemetry_hz,
        "WatchdogTimeout": watchdog_timeout_ms,
        "WatchdogStop": watchdog_stop_s,
        "CommSeq": _seq(seq),
    }
    return _encode("CONFIG_COMM", node_id, values, strict, COMM_LABELS, session)


Bounds = tuple[float, float]
#: THE adaptive mode's defaults where :meth:`SandbotClient.set_adaptive
#: <host_tools.client.sandbot_client.SandbotClient.set_adaptive>` is given no value, in SI:
#: the box is every gait the firmware accepts (theta_s [rad], theta_0 [rad], d_c) and the
#: largest change per cycle the firmware's own default; both from ``firmware.adapt``
#: (FULL_BOX_RAWS, DEFAULT_STEP_RAWS: GAIT_CMD units of 1/1000), so host and board agree
ADAPT_FULL_BOX: dict[str, Bounds] = {
    name: (FULL_BOX_RAWS[2 * i] / 1000, FULL_BOX_RAWS[2 * i + 1] / 1000)
    for i, name in enumerate(("theta_s", "theta_0", "d_c"))
}
ADAPT_DEFAULT_STEP: tuple[float, float, float] = (
    DEFAULT_STEP_RAWS[0] / 1000,  # theta_s [rad]
    DEFAULT_STEP_RAWS[1] / 1000,  # theta_0 [rad]
    DEFAULT_STEP_RAWS[2] / 1000,  # d_c
)


def _bounds(name: str, pair: object) -> Bounds:
    """``pair`` as (lo, hi) floats, else ProtocolError naming ``name``. lo > hi passes: the
    board refuses it with the variable's code (its rule, one place)."""
    try:
        lo, hi = typing.cast(tuple[Any, Any], pair)
        return float(lo), float(hi)
    except (TypeError, ValueError):
        raise ProtocolError(f"{name} must be a (lo, hi) pair of numbers (got {pair!r})") from None


def build_adapt_box(
    theta_s: Bounds,
    theta_0: Bounds,
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
    session: int = 0,
) -> can.Message:
    """ADAPT_CMD page THETA_BOX: the adaptive mode's theta_s and theta_0 bounds [rad], each
    (lo, hi), rounded to 0.001 rad (the d_c bounds in force stay)."""
    (ts_lo, ts_hi), (t0_lo, t0_hi) = _bounds("theta_s", theta_s), _bounds("theta_0", theta_0)
    values = {
        "AdaptPage": ADAPT_PAGES["THETA_BOX"],
        "AdaptThetaSLo": ts_lo,
        "AdaptThetaSHi": ts_hi,
        "AdaptTheta0Lo": t0_lo,
        "AdaptTheta0Hi": t0_hi,
        "AdaptSeq": _seq(seq),
    }
    return _encode("ADAPT_CMD", node_id, values, strict, ADAPT_LABELS, session)


def build_adapt_steps(
    enable: bool,
    d_c: Bounds,
    max_step: tuple[float, float, float],
    seq: int,
    node_id: int = DEFAULT_NODE,
    strict: bool = True,
    session: int = 0,
) -> can.Message:
    """ADAPT_CMD page DUTY_STEPS: the d_c bounds (lo, hi), the largest change per cycle
    (theta_s [rad], theta_0 [rad], d_c; 0.005 steps) and AdaptEnable (``enable``: enter the
    mode; False: leave it, the other values only range-checked)."""
    lo, hi = _bounds("d_c", d_c)
    try:
        step_ts, step_t0, step_dc = (float(v) for v in max_step)
    except (TypeError, ValueError):
        raise ProtocolError(
            f"max_step must be three numbers (theta_s [rad], theta_0 [rad], d_c) (got {max_step!r})"
        ) from None
    values = {
        "AdaptPage": ADAPT_PAGES["DUTY_STEPS"],
        "AdaptDutyLo": lo,
        "AdaptDutyHi": hi,
        "AdaptStepThetaS": step_ts,
        "AdaptStepTheta0": step_t0,
        "AdaptStepDuty": step_dc,
        "AdaptEnable": int(bool(enable)),
        "AdaptSeq": _seq(seq),
    }
    return _encode("ADAPT_CMD", node_id, values, strict, ADAPT_LABELS, session)


def build_heartbeat(counter: int, node_id: int = DEFAULT_NODE) -> can.Message:
    """HOST_HEARTBEAT (feeds the watchdog)."""
    return _encode("HOST_HEARTBEAT", node_id, {"HeartbeatCounter": counter & 0xFF}, True, {})


#: the BOARD_QUERY flag asking for each BOARD_INFO page: QueryX for page X (CONFIG_PD: ConfigPd)
_QUERY_FLAG = {
    page: next(s.name for s in DB.get_message_by_name("BOARD_QUERY").signals
               if snake_case(s.name) == f"query_{page.lower()}")
    for page in PAGES
}  # fmt: skip


def build_query(*pages: str, node_id: int = DEFAULT_NODE) -> can.Message:
    """BOARD_QUERY asking for the BOARD_INFO ``pages`` (names of :data:`PAGES`)."""
    unknown = set(pages) - set(PAGES)
    if not pages or unknown:
        raise ProtocolError(f"pages must be some of {sorted(PAGES)} (got {pages!r})")
    flags = {flag: int(page in pages) for page, flag in _QUERY_FLAG.items()}
    return _encode("BOARD_QUERY", node_id, flags, True, {})


def sent_values(msg: can.Message) -> dict[str, float]:
    """The values a command frame carries as the board reads them (SI, quantised to the
    DBC's resolution), by the builders' argument names; counters and CRCs left out."""
    rec = parse(msg)
    if not isinstance(rec, Command):
        return {}
    labels = GAIT_LABELS | PD_LABELS | LIMITS_LABELS | COMM_LABELS | ADAPT_LABELS
    out: dict[str, float] = {}
    for name, value in rec.signals.items():
        if name in labels:
            out[labels[name]] = round(float(value), 6)  # the DBC's decimal steps, exactly
        elif name == "RequestedState":
            out["requested_state"] = float(value)
    return out
