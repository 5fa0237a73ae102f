# over ~450 lines: one short record class per DBC message (and page), with the one naming rule they are bound by
"""The typed record of every frame the board sends, one class per DBC message (or per page of
the multiplexed BOARD_INFO and LOAD_TELEM), the names of signals at the host, and the TickLo
arithmetic.

Fields follow the DBC by one rule (:func:`field_name`): the signal's name in snake_case,
without the multiplexer value it repeats (when that number names the page) and without a
leading owner word (:data:`OWNER_WORDS`; kept when the rest is a Python keyword):
``LegAngle3`` -> ``leg_angle``, ``ClockTickLo`` -> ``tick_lo``, ``AckedSeq`` -> ``seq``,
``LoadTorque4`` -> ``torque_4``, ``GroundClass`` -> ``ground_class``. A field made of
several signals is named for what it is (``Status.faults`` holds the four ``Fault*`` flags,
``Ack.signal`` the name AckSignalStart points at, ``LoadSample.torque`` a page's three
``LoadTorque<k>``); a few fields are the host's, never on the bus (``Ack.has_gait``,
``Ack.values``). :mod:`host_tools.logs.decode` checks at import that
each record's fields are exactly its message's signals by the rule, and fills them.

Names kept from before the fields followed the DBC, as read-only properties, for callers
outside this package: ``MotorSample.motor`` (motor_index), ``angle_rad`` (leg_angle),
``velocity_rad_s`` (leg_velocity), ``tracking_error_rad`` (tracking_error),
``Status.active_gait_seq`` and ``GaitStatus.seq`` (gait_seq), ``GaitStatus.d_c``
(duty_cycle), ``DeviceInfo.tick_hz`` (tick_rate).

Physical values are SI (rad, rad/s, s, m) unless the name says otherwise.
"""

from __future__ import annotations

import keyword
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, ClassVar, TypeVar

import cantools
import numpy as np
from numpy.typing import NDArray

from firmware import ground
from firmware.config import FirmwareConfig
from firmware.dbc import database
from firmware.states import Fault, ResultCode, State

#: the sense of each leg's PWM (motor coordinates; the left legs 0, 2, 4 are mounted
#: mirrored, FirmwareConfig.direction_sign): what a positive duty does to the leg angle
PWM_SENSE = tuple("down" if s < 0 else "up" for s in FirmwareConfig().direction_sign)
PWM_NOTE = "PWM in motor coordinates: + drives the leg angle " + ", ".join(
    f"{sense} on legs {', '.join(str(i) for i, x in enumerate(PWM_SENSE) if x == sense)}"
    for sense in ("up", "down")
)


# ---------------------------------------------------------------------------------------------
# Names: the rule, and the host's names of command values
# ---------------------------------------------------------------------------------------------
#: leading words that name a signal's owner (its message, page or sender), not the quantity
OWNER_WORDS = frozenset({"Acked", "Ack", "Active", "Bench", "Board", "Cfg", "Clock", "Gait",
                         "Ground", "Load", "Session", "Status", "Stroke"})  # fmt: skip
_WORD = re.compile(r"[A-Z][a-z]*|[a-z]+|[0-9]+")


def field_name(
    signal: cantools.database.can.Signal, message: cantools.database.can.Message | None = None
) -> str:
    """The record field of ``signal`` of ``message`` (module doc): ``LegAngle3`` ->
    ``leg_angle``, ``LoadTorque4`` -> ``torque_4``, ``GroundClass`` -> ``ground_class``.

    A trailing number is dropped when it repeats the signal's multiplexer value and names
    the page: no other signal of that page has the same name but for its number (MOTOR_TELEM's
    ``LegAngle3`` on page 3; LOAD_TELEM's ``LoadTorque0`` .. ``LoadTorque2`` on page 0 are
    three legs and keep theirs). An owner word is kept when what is left is a Python keyword.
    ``message`` defaults to the shipped DBC's message holding ``signal``."""
    words = _WORD.findall(signal.name)
    ids = signal.multiplexer_ids or []
    if len(ids) == 1 and len(words) > 1 and words[-1] == str(ids[0]):
        if message is None:
            message = _message_of(signal)
        stem = words[:-1]
        siblings = [] if message is None else [
            s for s in message.signals
            if s is not signal and s.multiplexer_ids == ids and _numbered_stem(s.name) == stem
        ]  # fmt: skip
        if not siblings:
            words.pop()
    if len(words) > 1 and words[0] in OWNER_WORDS and not keyword.iskeyword(words[1].lower()):
        words.pop(0)
    return "_".join(w.lower() for w in words)


def _numbered_stem(name: str) -> list[str] | None:
    """The words of a signal name before its trailing number (None: it ends in none)."""
    words = _WORD.findall(name)
    return words[:-1] if len(words) > 1 and words[-1].isdigit() else None


def _message_of(signal: cantools.database.can.Signal) -> cantools.database.can.Message | None:
    """The shipped DBC's message that holds ``signal`` (None: a signal of another database)."""
    return next((m for m in database().messages if any(s is signal for s in m.signals)), None)


def field_names(message: cantools.database.can.Message) -> dict[str, str]:
    """DBC signal name -> record field (:func:`field_name`) of every signal of ``message``."""
    return {s.name: field_name(s, message) for s in message.signals}


def snake_case(camel: str) -> str:
    """``TickPeriodUs`` -> ``tick_period_us``, ``Theta0`` -> ``theta_0``."""
    return "_".join(w.lower() for w in _WORD.findall(camel))


#: the builders' argument names of the command values (FirmwareConfig and Gait fields)
GAIT_LABELS = {"ThetaS": "theta_s", "Theta0": "theta_0", "DutyCycle": "d_c", "Omega": "omega"}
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
#: ADAPT_CMD's values under the names of :meth:`SandbotClient.set_adaptive
#: <host_tools.client.sandbot_client.SandbotClient.set_adaptive>`'s arguments
ADAPT_LABELS = {
    "AdaptThetaSLo": "theta_s_lo",
    "AdaptThetaSHi": "theta_s_hi",
    "AdaptTheta0Lo": "theta_0_lo",
    "AdaptTheta0Hi": "theta_0_hi",
    "AdaptDutyLo": "d_c_lo",
    "AdaptDutyHi": "d_c_hi",
    "AdaptStepThetaS": "max_step_theta_s",
    "AdaptStepTheta0": "max_step_theta_0",
    "AdaptStepDuty": "max_step_d_c",
    "AdaptEnable": "enable",
}


def page_values(message: str) -> dict[str, int]:
    """The pages of multiplexed ``message`` by name (its multiplexer's value table)."""
    m = database().get_message_by_name(message)
    muxer = next(s for s in m.signals if s.is_multiplexer)
    return {str(name): int(value) for value, name in (muxer.choices or {}).items()}


#: BOARD_INFO pages by name (the DBC's InfoPage table)
PAGES: dict[str, int] = page_values("BOARD_INFO")
#: LOAD_TELEM pages by name (the DBC's LoadPage table)
LOAD_PAGES: dict[str, int] = page_values("LOAD_TELEM")
#: ADAPT_CMD pages by name (the DBC's AdaptPage table)
ADAPT_PAGES: dict[str, int] = page_values("ADAPT_CMD")


class GroundClass(IntEnum):
    """What a leg met in a stroke (LOAD_TELEM GroundClass; ``firmware.ground``'s values)."""

    NO_CONTACT = ground.NO_CONTACT
    SOLID = ground.SOLID  # solid ground: rotary walking
    FLUID = ground.FLUID  # fluidised ground: swimming
    UNKNOWN = ground.UNKNOWN  # no stroke finished yet


def _table(message: str, signal: str) -> dict[int, str]:
    """A signal's value table in the DBC: value -> name."""
    sig = database().get_message_by_name(message).get_signal_by_name(signal)
    return {int(v): str(n) for v, n in (sig.choices or {}).items()}


#: names of LOAD_TELEM's LoadPhase values (``firmware.ground``'s PHASE_*)
LOAD_PHASES: dict[int, str] = _table("LOAD_TELEM", "LoadPhase0")
if _table("LOAD_TELEM", "GroundClass") != {int(c): c.name for c in GroundClass} or (
    LOAD_PHASES != {ground.PHASE_AIR: "AIR", ground.PHASE_SLOW: "SLOW", ground.PHASE_FAST: "FAST"}
):
    raise TypeError("LOAD_TELEM's GroundClass / LoadPhase tables differ from firmware.ground")


#: signals a message gained after its first layout, 0 when their feature is off (sandbot-4:
#: GAIT_STATUS's adaptive mode)
ADDED_SIGNALS: dict[str, frozenset[str]] = {
    "GAIT_STATUS": frozenset({"GaitAdaptive", "GaitTableBin", "GaitChanges"}),
}


def specific_names(message: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` for ``message`` under its DBC signal names, given under looser ones (to
    build frames in tests): a DBC name, or the same without its motor index or owner word
    in either (``TickLo`` for ClockTickLo, ``LegAngle`` for LegAngle3 of the frame's
    MotorIndex, ``ActiveGaitSeq`` for StatusGaitSeq), and STATUS's ``Faults`` as one bit
    field; flags (1-bit signals) not given are clear, and so are the signals a message
    gained later (:data:`ADDED_SIGNALS`: a frame built as before still encodes)."""
    m = database().get_message_by_name(message)
    muxer = next((s for s in m.signals if s.is_multiplexer), None)
    mux = None if muxer is None else int(values.get(muxer.name, 0))
    signals = [s for s in m.signals if s.multiplexer_ids is None or mux in s.multiplexer_ids]
    by_stem = {_stem(field_name(s, m)): s.name for s in signals}
    added = ADDED_SIGNALS.get(message, frozenset())
    out: dict[str, Any] = {s.name: 0 for s in signals if s.length == 1 or s.name in added}
    for key, value in values.items():
        if key == "Faults" and message == "STATUS":
            for s in signals:
                if s.name.startswith("Fault"):
                    out[s.name] = int(bool(int(value) & fault_flag(field_name(s, m))))
        else:
            out[by_stem.get(_stem(snake_case(key)), key)] = value
    return out


def fault_flag(field: str) -> Fault:
    """The fault bit of a STATUS flag's field: ``fault_encoder_jump`` -> ENCODER_JUMP."""
    return Fault[field.removeprefix("fault_").upper()]


def _stem(name: str) -> str:
    """A snake_case name without its leading owner words (``active_gait_seq`` -> ``seq``)."""
    first, _, rest = name.partition("_")
    return _stem(rest) if rest and first.capitalize() in OWNER_WORDS else name


@dataclass(frozen=True)
class Ack:
    """CMD_ACK. ``values``: filled in by the client, the command's signals as the board
    holds them (the sent frame decoded: SI values quantised to the DBC's resolution)."""

    MESSAGE: ClassVar[str] = "CMD_ACK"
    HOST_FIELDS: ClassVar[tuple[str, ...]] = ("has_gait", "max_leg_speed", "values")

    node_id: int
    msg_type: int  # AckedMsgType
    seq: int
    result: ResultCode
    last_accepted_seq: int
    state: State = State.BOOT  # the board's state when it handled the command (before it)
    seq_valid: bool = False  # the board has accepted a command of this type this session
    #: the board holds an accepted gait: not on the bus (BOARD_INFO SEQUENCES says it); the
    #: client fills it from the SEQUENCES it read before the command
    has_gait: bool = False
    #: the refused signal (CONFIG_/VALUE_OUT_OF_RANGE): the DBC name of the signal of the
    #: acked message that starts at AckSignalStart, when AckSignalValid
    signal: str | None = None
    #: [rad/s] the limit (LEG_SPEED_TOO_HIGH): not on the bus; the client reads it
    max_leg_speed: float | None = None
    #: the tick (mod 2**16) from which the command took effect: STATUS at or after it shows it
    tick_lo: int | None = None
    run_pending: bool = False  # an accepted RUN waiting in STAND for the posture
    #: byte 7 (the CRC) of the frame answered (0: a frame without one): names it, with the
    #: type and counter, apart from another host's command with the same counter
    crc: int | None = None
    values: dict[str, float] = field(default_factory=dict, compare=False)

    def shown_by(self, status: Status) -> bool:
        """Whether ``status`` was sent after this command took effect (AckTickLo <= Tick,
        modulo 2**16); True when the ack carries no tick."""
        if self.tick_lo is None:
            return True
        return ((status.tick - self.tick_lo) & 0xFFFF) < 0x8000

    @property
    def accepted(self) -> bool:
        return self.result == ResultCode.ACCEPTED

    @property
    def next_seq(self) -> int:
        """The counter the next command of this type should carry."""
        return (self.last_accepted_seq + 1) & 0xFF if self.seq_valid else 1


@dataclass(frozen=True)
class Status:
    """STATUS; ``faults`` holds the four Fault* flags."""

    MESSAGE: ClassVar[str] = "STATUS"

    node_id: int
    state: State
    faults: Fault
    gait_seq: int  # the accepted gait in use (0: none yet)
    tick_period_us: int
    tick: int  # firmware tick mod 2^32
    run_pending: bool = False  # an accepted RUN waits in STAND for the posture
    id_conflict: bool = False  # the board saw another source send as this node

    @property
    def active_gait_seq(self) -> int:
        """``gait_seq`` (the name before the DBC-derived fields)."""
        return self.gait_seq


@dataclass(frozen=True)
class Counters:
    """STATUS_COUNTERS (each wraps modulo 65536)."""

    MESSAGE: ClassVar[str] = "STATUS_COUNTERS"

    node_id: int
    rx_frames: int
    cmd_rejected: int
    rx_overflows: int
    tx_dropped: int


@dataclass(frozen=True)
class GaitStatus:
    """GAIT_STATUS: the gait in use (all zero before one is accepted), and the adaptive
    mode's part. A frame of sandbot-3's 7 bytes (a log recorded before the mode) decodes
    too: bits 44..47 were reserved zeros there (the mode off, table bin 0) and ``changes``
    is None (the count did not exist)."""

    MESSAGE: ClassVar[str] = "GAIT_STATUS"
    #: [bytes] the shortest frame decoded: GAIT_STATUS before GaitChanges (byte 7) came
    MIN_LENGTH: ClassVar[int] = 7

    node_id: int
    theta_s: float  # [rad]
    theta_0: float  # [rad]
    duty_cycle: float
    omega: float  # [rad/s]
    gait_seq: int  # the host gait the gait in use comes from (the mode keeps its seq)
    adaptive: bool = False  # the adaptive mode runs (it moves the gait within the box)
    table_bin: int = 0  # the table entry the mode steers to (0..7)
    #: gait changes since boot (a host GAIT_CMD or the mode's own), mod 256; None: a
    #: sandbot-3 frame
    changes: int | None = None

    @property
    def d_c(self) -> float:
        """``duty_cycle`` (the name before the DBC-derived fields)."""
        return self.duty_cycle

    @property
    def seq(self) -> int:
        """``gait_seq`` (the name before the DBC-derived fields)."""
        return self.gait_seq


@dataclass(frozen=True)
class ClockSample:
    """CLOCK_TELEM."""

    MESSAGE: ClassVar[str] = "CLOCK_TELEM"

    node_id: int
    tick_lo: int  # firmware tick mod 65536
    phase: float  # [cycle] 0..1
    cycle_count: int
    gait_seq: int


@dataclass(frozen=True)
class MotorSample:
    """MOTOR_TELEM of one motor (its signals' motor index dropped: LegAngle3 -> leg_angle)."""

    MESSAGE: ClassVar[str] = "MOTOR_TELEM"

    node_id: int
    motor_index: int
    pwm: float  # duty, -1..1, in motor coordinates (PWM_SENSE)
    leg_velocity: float  # [rad/s]
    tick_lo: int  # firmware tick mod 65536
    leg_angle: float  # [rad] wrapped to [-pi, pi)
    tracking_error: float  # [rad] target - angle

    @property
    def motor(self) -> int:
        """``motor_index`` (the name before the DBC-derived fields)."""
        return self.motor_index

    @property
    def angle_rad(self) -> float:
        """``leg_angle`` [rad] (the name before the DBC-derived fields)."""
        return self.leg_angle

    @property
    def velocity_rad_s(self) -> float:
        """``leg_velocity`` [rad/s] (the name before the DBC-derived fields)."""
        return self.leg_velocity

    @property
    def tracking_error_rad(self) -> float:
        """``tracking_error`` [rad] (the name before the DBC-derived fields)."""
        return self.tracking_error


@dataclass(frozen=True)
class LoadSample:
    """LOAD_TELEM page LEGS_0_2 or LEGS_3_5: three legs' estimated external load torque and
    its phase at one tick. ``torque`` holds the page's LoadTorque<k> and ``phase`` its
    LoadPhase<k>, leg by leg in the order of ``legs``."""

    MESSAGE: ClassVar[str] = "LOAD_TELEM"
    PAGES: ClassVar[tuple[str, ...]] = ("LEGS_0_2", "LEGS_3_5")

    node_id: int
    tick_lo: int  # firmware tick mod 65536
    legs: tuple[int, ...]  # the legs of the page (0, 1, 2 or 3, 4, 5)
    torque: tuple[float, ...]  # [N m] leg coordinates: + pushes the leg angle up
    phase: tuple[int, ...]  # 0 air, 1 slow phase in the ground, 2 fast (LOAD_PHASES)

    def per_leg(self) -> list[tuple[int, float, int]]:
        """(leg, torque [N m], phase) of each leg of the page."""
        return list(zip(self.legs, self.torque, self.phase, strict=True))


@dataclass(frozen=True)
class StrokeEvent:
    """LOAD_TELEM page STROKE: one leg finished a stroke; what the firmware made of it."""

    MESSAGE: ClassVar[str] = "LOAD_TELEM"
    PAGES: ClassVar[tuple[str, ...]] = ("STROKE",)

    node_id: int
    leg: int
    ground_class: GroundClass
    resistance: float  # [N/m] the resistance it felt (0: unknown)
    solid_score: float  # [N m] its mean load in the slow phase
    tick_lo: int  # firmware tick at the stroke's end mod 65536
    count: int  # strokes the leg finished since boot, mod 256 (a gap: frames lost)
    table_bin: int  # the table entry the adaptive mode steered to when it ended

    @property
    def class_name(self) -> str:
        """``SOLID``, ``FLUID``, ``NO_CONTACT`` or ``UNKNOWN``."""
        return self.ground_class.name


@dataclass(frozen=True)
class DeviceInfo:
    """BOARD_INFO page DEVICE_INFO; ``firmware_version`` is (major, minor, patch)."""

    MESSAGE: ClassVar[str] = "BOARD_INFO"
    PAGES: ClassVar[tuple[str, ...]] = ("DEVICE_INFO",)

    node_id: int
    firmware_version: tuple[int, int, int]
    dbc_version: int
    tick_rate: int  # [Hz]

    @property
    def tick_hz(self) -> int:
        """``tick_rate`` [Hz] (the name before the DBC-derived fields)."""
        return self.tick_rate


@dataclass(frozen=True)
class Sequences:
    """BOARD_INFO page SEQUENCES: per sequenced message type, the last accepted counter
    (None before the first since boot): ``last`` holds the SeqX / SeqValidX pairs."""

    MESSAGE: ClassVar[str] = "BOARD_INFO"
    PAGES: ClassVar[tuple[str, ...]] = ("SEQUENCES",)

    node_id: int
    last: dict[int, int | None]
    has_gait: bool
    state: State

    def next_seq(self, msg_type: int) -> int:
        last = self.last.get(msg_type)
        return 1 if last is None else (last + 1) & 0xFF


@dataclass(frozen=True)
class AdaptSequences:
    """BOARD_INFO page ADAPT: the last accepted ADAPT_CMD counter (None before the first
    since boot), in ``last`` as :class:`Sequences` holds the others (SEQUENCES is full)."""

    MESSAGE: ClassVar[str] = "BOARD_INFO"
    PAGES: ClassVar[tuple[str, ...]] = ("ADAPT",)

    node_id: int
    last: dict[int, int | None]


@dataclass(frozen=True)
class ConfigPage:
    """BOARD_INFO page CONFIG_PD, CONFIG_LIMITS or CONFIG_COMM: ``values`` holds its CfgX
    signals, each under the name of the command value it echoes (the FirmwareConfig field:
    CfgStallError -> stall_error_rad), in SI or the field's unit (Hz, ms)."""

    MESSAGE: ClassVar[str] = "BOARD_INFO"
    PAGES: ClassVar[tuple[str, ...]] = ("CONFIG_PD", "CONFIG_LIMITS", "CONFIG_COMM")

    node_id: int
    page: str
    values: dict[str, float]


@dataclass(frozen=True)
class SessionInfo:
    """BOARD_INFO page SESSION: the nonce commands must carry in this boot, and the frames
    the board received with its own identifiers (another source as this node)."""

    MESSAGE: ClassVar[str] = "BOARD_INFO"
    PAGES: ClassVar[tuple[str, ...]] = ("SESSION",)

    node_id: int
    nonce: int
    id_conflicts: int


@dataclass(frozen=True)
class BenchBody:
    """BENCH_BODY: the test bench's measurement of the body (not the robot's frame)."""

    MESSAGE: ClassVar[str] = "BENCH_BODY"

    node_id: int
    position: float  # [m]
    speed: float  # [m/s]
    tick_lo: int  # the board's tick mod 65536 at the measurement


@dataclass(frozen=True)
class BenchGround:
    """BENCH_GROUND: the ground under the robot as the test bench sees it (not the robot's
    frame): the track patch under the body, its packing fraction, the legs in solid ground."""

    MESSAGE: ClassVar[str] = "BENCH_GROUND"

    node_id: int
    patch: int  # index of the track's patch under the body's position
    phi: float  # [1] that patch's volume fraction
    solid_legs: int  # legs standing in solid ground (0..6)
    tick_lo: int  # the board's tick mod 65536 at the measurement (BENCH_BODY's)


@dataclass(frozen=True)
class Command:
    """A host-to-board frame seen on the bus (for monitors and tests): its signals by their
    DBC names, scaled."""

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
    | AdaptSequences
    | LoadSample
    | StrokeEvent
    | ConfigPage
    | SessionInfo
    | BenchBody
    | BenchGround
    | Command
)
#: the records of the board's (and the bench's) messages, each bound to its DBC message
BOARD_RECORDS: tuple[type[Any], ...] = (
    Ack, Status, Counters, GaitStatus, ClockSample, MotorSample, LoadSample, StrokeEvent,
    DeviceInfo, Sequences, AdaptSequences, ConfigPage, SessionInfo, BenchBody, BenchGround,
)  # fmt: skip


#: bits of TickLo (CLOCK_TELEM, MOTOR_TELEM, LOAD_TELEM, CMD_ACK, BENCH_BODY, BENCH_GROUND):
#: the firmware tick mod 2**16
TICK_LO_BITS = 16
_Ticks = TypeVar("_Ticks", int, NDArray[np.int64])


def tick_lo_step(tick_lo: _Ticks, ref: _Ticks) -> _Ticks:
    """The signed step from tick ``ref`` to the nearest tick whose low 16 bits are
    ``tick_lo``, in [-32768, 32768); ints or integer arrays (elementwise). The one TickLo
    unwrapping of the host tools (client stream, :func:`unwrap_tick`, and the log reader's
    vectorised pass)."""
    half, mask = 1 << (TICK_LO_BITS - 1), (1 << TICK_LO_BITS) - 1
    return ((tick_lo - ref + half) & mask) - half


def unwrap_tick(tick_lo: int, ref: int | None) -> int:
    """The full tick whose low 16 bits are ``tick_lo``, nearest to the full tick ``ref``
    (within half a wrap); ``tick_lo`` itself when there is no ``ref``."""
    if ref is None:
        return tick_lo
    return ref + tick_lo_step(tick_lo, ref)
