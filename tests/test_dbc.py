"""dbc/sandbot.dbc: strict load, documentation, id scheme, value tables = firmware enums."""

from __future__ import annotations

import cantools
import pytest
from crccheck.crc import Crc8SaeJ1850

from firmware import config as fc
from firmware import protocol as P
from firmware.states import Fault, ModeRequest, ResultCode, State

DB = cantools.database.load_file(str(P.DBC_PATH), strict=True)
HOST_TO_BOARD = [m for m in DB.messages if m.senders == ["HOST"]]
BOARD_TO_HOST = [m for m in DB.messages if m.senders == ["SANDBOT"]]


def test_nodes_and_every_message_and_signal_documented_with_units() -> None:
    assert sorted(n.name for n in DB.nodes) == ["HOST", "SANDBOT"]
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
    }
    for m in DB.messages:
        if m.send_type == "Event":
            assert m.cycle_time is None, m.name


def test_id_scheme_node_bits_and_priorities() -> None:
    for m in DB.messages:
        assert m.frame_id <= 0x7FF and not m.is_extended_frame
        assert m.frame_id & 0xF == (0 if m.name == "ESTOP_ALL" else 1), m.name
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
    assert all(m.frame_id >> 4 < 8 for m in HOST_TO_BOARD)
    assert all(m.frame_id >> 4 >= 8 for m in BOARD_TO_HOST)
    assert "arbitration_id = (msg_type << 4) | node_id" in _db_comment()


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
        ("STATUS", "Faults", Fault),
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


def test_resolutions_meet_the_issue() -> None:
    gait = DB.get_message_by_name("GAIT_CMD")
    assert gait.get_signal_by_name("ThetaS").scale <= 0.001
    assert gait.get_signal_by_name("Theta0").scale <= 0.001
    assert gait.get_signal_by_name("DutyCycle").scale <= 0.001
    assert gait.get_signal_by_name("Omega").scale <= 0.01
    assert DB.get_message_by_name("MOTOR_TELEM").get_signal_by_name("LegAngle").scale < 0.001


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


def test_status_split_is_documented() -> None:
    assert "STATUS_COUNTERS" in DB.get_message_by_name("STATUS").comment
    for m in DB.messages:
        assert m.length <= 8
