"""dbc/sandbot.dbc: strict load, documentation, id scheme, value tables = firmware enums."""

from __future__ import annotations

import cantools
import pytest
from crccheck.crc import Crc8SaeJ1850

from firmware import codec as P
from firmware import config as fc
from firmware.canstack import CONFIG_FIELDS
from firmware.dbc import node_of
from firmware.states import Fault, ModeRequest, ResultCode, State

DB = cantools.database.load_file(str(P.DBC_PATH), strict=True)
HOST_TO_BOARD = [m for m in DB.messages if m.senders == ["HOST"]]
BOARD_TO_HOST = [m for m in DB.messages if m.senders == ["SANDBOT"]]


def test_nodes_and_every_message_and_signal_documented_with_units() -> None:
    assert sorted(n.name for n in DB.nodes) == ["BENCH", "HOST", "SANDBOT"]  # BENCH: the rig
    for msg in DB.messages:
        assert msg.comment and len(msg.comment) > 20, msg.name
        assert msg.send_type in ("Cyclic", "Event"), msg.name
        for sig in msg.signals:
            assert sig.comment, f"{msg.name}.{sig.name}"
            assert sig.unit, f"{msg.name}.{sig.name} has no unit"
            assert sig.byte_order == "little_endian"


def test_cyclic_messages_carry_cycle_time_and_send_type() -> None:
    cyclic = {m.name: m.cycle_time for m in DB.messages if m.send_type == "Cyclic"}
    assert cyclic == {
        "HOST_HEARTBEAT": 50,
        "STATUS": 100,
        "STATUS_COUNTERS": 100,
        "GAIT_STATUS": 100,
        "CLOCK_TELEM": 10,
        "MOTOR_TELEM": 10,
        "LOAD_TELEM": 10,  # the leg pages; the stroke page is an event on top
        "BENCH_BODY": 100,  # the test-bench rig's messages, not the board's
        "BENCH_GROUND": 100,
    }
    for m in DB.messages:
        if m.send_type == "Event":
            assert m.cycle_time is None, m.name


def test_id_scheme_node_bits_and_priorities() -> None:
    for m in DB.messages:
        if m.senders == ["BENCH"]:  # the bench node: 29 bits, so no board's filter takes it
            assert m.is_extended_frame and m.frame_id > 0x7FF and node_of(m.frame_id) == 1
            continue
        assert m.frame_id <= 0x7FF and not m.is_extended_frame
        assert node_of(m.frame_id) == (0 if m.name == "ESTOP_ALL" else 1), m.name
    by_name = {m.name: m.frame_id for m in DB.messages}
    estop = max(by_name["ESTOP"], by_name["ESTOP_ALL"])
    commands = [
        by_name[n]
        for n in (
            "MODE_CMD",
            "GAIT_CMD",
            "CONFIG_PD",
            "CONFIG_LIMITS",
            "CONFIG_COMM",
            "HOST_HEARTBEAT",
        )
    ]
    acks_status = [by_name[n] for n in ("CMD_ACK", "STATUS", "STATUS_COUNTERS", "GAIT_STATUS")]
    telemetry = [by_name[n] for n in ("CLOCK_TELEM", "MOTOR_TELEM")]
    assert (
        estop < min(commands)
        and max(commands) < min(acks_status)
        and max(acks_status) < min(telemetry)
    )
    # ADAPT_CMD (type 15) sits below the telemetry and the information pages, above LOAD_TELEM
    assert max(telemetry + [by_name["BOARD_INFO"]]) < by_name["ADAPT_CMD"] < by_name["LOAD_TELEM"]
    assert all(P.msg_type_of(m.frame_id) < 8 for m in HOST_TO_BOARD if m.name != "ADAPT_CMD")
    assert P.msg_type_of(by_name["ADAPT_CMD"]) == 15 and P.msg_type_of(by_name["LOAD_TELEM"]) == 16
    assert all(P.msg_type_of(m.frame_id) >= 8 for m in BOARD_TO_HOST)
    comment = _db_comment()
    assert "arbitration_id = (msg_type << 4) | node_id" in comment
    assert "msg_type is 0..127 (7 bits)" in comment


def _db_comment() -> str:
    text = P.DBC_PATH.read_text()
    start = text.index('CM_ "')
    return text[start : text.index('";', start)]


@pytest.mark.parametrize(
    ("message", "signal", "enum"),
    [
        ("STATUS", "State", State),
        ("MODE_CMD", "RequestedState", ModeRequest),
        ("CMD_ACK", "Result", ResultCode),
    ],
)
def test_value_tables_equal_firmware_enums(message: str, signal: str, enum: type) -> None:
    choices = DB.get_message_by_name(message).get_signal_by_name(signal).choices
    assert {int(k): str(v) for k, v in choices.items()} == {
        int(e): e.name for e in enum.__members__.values()
    }
    tables = DB.dbc.value_tables
    assert {int(k): str(v) for k, v in tables[enum.__name__].items()} == {
        int(e): e.name for e in enum.__members__.values()
    }


def test_every_fault_bit_is_its_own_named_signal() -> None:
    status = DB.get_message_by_name("STATUS")
    names = {Fault.STALL: "FaultStall", Fault.ENCODER_JUMP: "FaultEncoderJump"}
    names |= {Fault.ESTOP: "FaultEstop", Fault.WATCHDOG: "FaultWatchdog"}
    assert set(names) == {f for f in Fault if f != Fault.NONE}
    for flag, name in names.items():
        sig = status.get_signal_by_name(name)
        assert (sig.start, sig.length) == (16 + int(flag).bit_length() - 1, 1)
        assert {int(k): str(v) for k, v in sig.choices.items()} == {0: "CLEAR", 1: "LATCHED"}


def test_resolutions_meet_the_issue() -> None:
    gait = DB.get_message_by_name("GAIT_CMD")
    assert gait.get_signal_by_name("ThetaS").scale <= 0.001
    assert gait.get_signal_by_name("Theta0").scale <= 0.001
    assert gait.get_signal_by_name("DutyCycle").scale <= 0.001
    assert gait.get_signal_by_name("Omega").scale <= 0.01
    assert DB.get_message_by_name("MOTOR_TELEM").get_signal_by_name("LegAngle0").scale < 0.001


def test_crc_is_named_in_the_dbc_and_matches_the_reference() -> None:
    comment = _db_comment()
    for words in ("CRC-8/SAE-J1850", "0x1D", "initial value 0xFF", "bytes 0..6", "0x4B"):
        assert words in comment
    assert P.crc8(b"123456789") == 0x4B
    for data in (b"", b"\x00" * 7, bytes(range(7)), b"\xff" * 7, b"sandbot"):
        assert P.crc8(data) == Crc8SaeJ1850.calc(data)


def test_dbc_gait_ranges_equal_the_firmware_validation_ranges() -> None:
    g = P.GAIT_CMD
    assert (g.signal("ThetaS").raw_min, g.signal("ThetaS").raw_max) == fc.THETA_S_MRAD_RANGE
    assert (g.signal("Theta0").raw_min, g.signal("Theta0").raw_max) == fc.THETA_0_MRAD_RANGE
    assert (g.signal("DutyCycle").raw_min, g.signal("DutyCycle").raw_max) == fc.D_C_MILLI_RANGE
    assert (g.signal("Omega").raw_min, g.signal("Omega").raw_max) == fc.OMEGA_CENTI_RANGE
    # every bit field can carry values just outside its range, so each rejection is reachable
    for name in ("ThetaS", "Theta0", "DutyCycle", "Omega"):
        sig = g.signal(name)
        assert sig.bits_max > sig.raw_max


def test_adapt_cmd_ranges_are_the_firmware_gait_ranges_and_step_ranges() -> None:
    from firmware.staging import STEP_RAW_MAX

    a = P.ADAPT_CMD
    for (lo, hi), rng in zip(
        (("AdaptThetaSLo", "AdaptThetaSHi"), ("AdaptTheta0Lo", "AdaptTheta0Hi"),
         ("AdaptDutyLo", "AdaptDutyHi")),
        (fc.THETA_S_MRAD_RANGE, fc.THETA_0_MRAD_RANGE, fc.D_C_MILLI_RANGE),
        strict=True,
    ):  # fmt: skip
        for name in (lo, hi):
            sig = a.signal(name)
            assert (sig.raw_min, sig.raw_max) == rng and sig.bits_max > sig.raw_max, name
    for name, top in zip(("AdaptStepThetaS", "AdaptStepTheta0", "AdaptStepDuty"), STEP_RAW_MAX,
                         strict=True):  # fmt: skip
        sig = a.signal(name)
        # raw 0 is refused (a step of at least one LSB); the largest step is one the API takes
        assert sig.raw_min == 1 and sig.raw_max == sig.bits_max and 5 * sig.raw_max <= top
    assert a.has_crc and (a.signal("AdaptSeq").start, a.signal("AdaptCrc").start) == (48, 56)
    assert a.mux_values() == (0, 1) and a.signal("AdaptPage").raw_max == 1


def test_load_telem_tables_are_the_firmware_constants() -> None:
    from firmware import ground

    msg = DB.get_message_by_name("LOAD_TELEM")
    classes = {int(k): str(v) for k, v in msg.get_signal_by_name("GroundClass").choices.items()}
    assert classes == {ground.NO_CONTACT: "NO_CONTACT", ground.SOLID: "SOLID",
                       ground.FLUID: "FLUID", ground.UNKNOWN: "UNKNOWN"}  # fmt: skip
    for k in range(6):
        phases = {
            int(c): str(v) for c, v in msg.get_signal_by_name(f"LoadPhase{k}").choices.items()
        }
        assert phases == {
            ground.PHASE_AIR: "AIR",
            ground.PHASE_SLOW: "SLOW",
            ground.PHASE_FAST: "FAST",
        }
    for page in (0, 1, 2):  # every page fills the 64 bits it uses without overlaps
        bits = sorted((s.start, s.length) for s in P.LOAD_TELEM.variant(page))
        assert all(a + n <= b for (a, n), (b, _) in zip(bits, bits[1:], strict=False))
    assert sum(s.length for s in P.LOAD_TELEM.variant(0)) == 64


def test_status_split_is_documented() -> None:
    assert "STATUS_COUNTERS" in DB.get_message_by_name("STATUS").comment
    for m in DB.messages:
        assert m.length <= 8


# ---- DBC ranges = what the firmware accepts --------------------------------------------------
# A base that every edge value of one signal is compatible with (cross-field rules:
# stand_speed <= max_leg_speed, the fast-phase leg speed of a gait <= max_leg_speed).
_PROBE_BASE = fc.FirmwareConfig(max_leg_speed=fc.MAX_LEG_SPEED_MAX, stand_speed=0.01)
_CONFIG_LAYOUTS = [P.LAYOUTS[n] for n in sorted(P.LAYOUTS) if n.startswith("CONFIG_")]
_CONFIG_SIGNALS = [
    (lay.name, sig.name)
    for lay in _CONFIG_LAYOUTS
    for sig in lay.signals
    if sig.name in CONFIG_FIELDS
]


def _config_accepts(signal: str, raw: int) -> bool:
    field, kind = CONFIG_FIELDS[signal]
    layout = next(lay for lay in _CONFIG_LAYOUTS if signal in {s.name for s in lay.signals})
    value = layout.signal(signal).scale * raw  # exact, as the CAN stack converts it
    cfg, _ = fc.try_config(_PROBE_BASE, **{field: int(value) if kind is int else float(value)})
    return cfg is not None


def test_every_config_signal_is_probed() -> None:
    # every CONFIG_* signal below the sequence counter (byte 6) and CRC (byte 7) is a setting
    settings = {s.name for lay in _CONFIG_LAYOUTS for s in lay.signals if s.start < 8 * P.SEQ_BYTE}
    assert {s for _, s in _CONFIG_SIGNALS} == settings and len(settings) == 10


@pytest.mark.parametrize(("message", "signal"), _CONFIG_SIGNALS)
def test_dbc_config_ranges_equal_the_firmware_validation(message: str, signal: str) -> None:
    """Both DBC limits are accepted by FirmwareConfig; one raw step beyond either is
    rejected, unless the limit is the bit field's own (nothing beyond can be sent)."""
    sig = P.LAYOUTS[message].signal(signal)
    assert _config_accepts(signal, sig.raw_min), f"{signal} minimum {sig.raw_min * sig.scale}"
    assert _config_accepts(signal, sig.raw_max), f"{signal} maximum {sig.raw_max * sig.scale}"
    if sig.raw_min > sig.bits_min:
        assert not _config_accepts(signal, sig.raw_min - 1), f"{signal}: DBC minimum too high"
    if sig.raw_max < sig.bits_max:
        assert not _config_accepts(signal, sig.raw_max + 1), f"{signal}: DBC maximum too low"


_GAIT_SIGNALS = {
    "ThetaS": ResultCode.THETA_S_OUT_OF_RANGE,
    "Theta0": ResultCode.THETA_0_OUT_OF_RANGE,
    "DutyCycle": ResultCode.DUTY_OUT_OF_RANGE,
    "Omega": ResultCode.OMEGA_OUT_OF_RANGE,
}
_GAIT_BASE = {"ThetaS": 1100, "Theta0": -500, "DutyCycle": 450, "Omega": 800}  # SGK, raw


@pytest.mark.parametrize("signal", sorted(_GAIT_SIGNALS))
def test_dbc_gait_edges_are_the_firmware_validation_edges(signal: str) -> None:
    sig = P.GAIT_CMD.signal(signal)

    def result(raw: int) -> ResultCode:
        raws = dict(_GAIT_BASE, **{signal: raw})
        return fc.validate_gait_protocol(
            raws["ThetaS"], raws["Theta0"], raws["DutyCycle"], raws["Omega"], _PROBE_BASE
        )

    assert result(sig.raw_min) == ResultCode.ACCEPTED
    assert result(sig.raw_max) == ResultCode.ACCEPTED
    if sig.raw_min > sig.bits_min:
        assert result(sig.raw_min - 1) == _GAIT_SIGNALS[signal]
    assert sig.raw_max < sig.bits_max  # the rejection above the range is reachable
    assert result(sig.raw_max + 1) == _GAIT_SIGNALS[signal]


def test_leg_velocity_saturation_is_documented() -> None:
    sig = DB.get_message_by_name("MOTOR_TELEM").get_signal_by_name("LegVelocity0")
    assert "saturating" in sig.comment and "40.96" in sig.comment and "40.94" in sig.comment
    assert (sig.minimum, sig.maximum) == (-40.96, 40.94)
