"""The firmware codec (derived from the DBC) against cantools, and the host's sans-IO frames."""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction

import cantools
import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware import codec as P
from firmware.canstack import ANGLE_LSB_RAD
from firmware.states import ModeRequest, ResultCode, State
from host_tools.client import frames as hp

DB = cantools.database.load_file(str(P.DBC_PATH), strict=True)
NAMES = sorted(P.LAYOUTS)


def _raws(layout: P.MessageLayout) -> st.SearchStrategy[tuple[int, ...]]:
    """Any raw values that fit each signal's bit field (in and out of the DBC ranges)."""
    return st.tuples(*(st.integers(s.bits_min, s.bits_max) for s in layout.signals))


def _variant(layout: P.MessageLayout, data: st.DataObject) -> P.MessageLayout:
    """``layout`` itself, or for a multiplexed message one drawn variant of it."""
    if layout.multiplexer is None:
        return layout
    mux = data.draw(st.sampled_from(layout.mux_values()))
    return P.dataclasses.replace(layout, signals=layout.variant(mux))


# every message of the DBC, each with its own hypothesis run (none left to chance)
@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_pack_is_bit_exact_with_cantools_encode(name: str, data: st.DataObject) -> None:
    full = P.LAYOUTS[name]
    layout = _variant(full, data)
    raws = data.draw(_raws(layout))
    named = dict(zip((s.name for s in layout.signals), raws, strict=True))
    if full.multiplexer is not None:  # the multiplexer's value picks the variant
        named[full.multiplexer] = next(s.mux for s in layout.signals if s.mux is not None)
    msg = DB.get_message_by_name(name)
    expected = msg.encode(named, scaling=False, strict=False)
    assert P.pack_named(full, named) == expected
    assert P.unpack_named(full, expected) == named


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_unpack_is_bit_exact_with_cantools_decode(name: str, data: st.DataObject) -> None:
    layout = P.LAYOUTS[name]
    payload = bytearray(data.draw(st.binary(min_size=layout.dlc, max_size=layout.dlc)))
    if layout.multiplexer is not None:  # a multiplexer value the DBC defines
        payload[0] = data.draw(st.sampled_from(layout.mux_values()))
    decoded = DB.get_message_by_name(name).decode(
        bytes(payload), scaling=False, decode_choices=False
    )
    assert P.unpack_named(layout, payload) == dict(decoded)


def test_the_property_tests_cover_every_dbc_message() -> None:
    assert NAMES == sorted(m.name for m in DB.messages)


def test_layout_tables_follow_the_dbc() -> None:
    for msg in DB.messages:
        layout = P.LAYOUTS[msg.name]
        assert layout.dlc == msg.length and layout.msg_type == P.msg_type_of(msg.frame_id)
        for sig, s in zip(layout.signals, msg.signals, strict=True):
            assert (sig.name, sig.start, sig.length, sig.signed) == (
                s.name,
                s.start,
                s.length,
                s.is_signed,
            )
            assert float(sig.scale) == s.scale
    assert P.GAIT_CMD.has_crc and P.MODE_CMD.has_crc and not P.STATUS.has_crc


def test_pack_refuses_values_outside_the_bit_field() -> None:
    with pytest.raises(OverflowError, match="ThetaS"):
        P.pack(P.GAIT_CMD, (2048, 0, 500, 800, 1, 0))
    with pytest.raises(OverflowError, match="Theta0"):
        P.pack(P.GAIT_CMD, (0, -2049, 500, 800, 1, 0))


def test_pack_command_writes_the_crc_of_the_session_and_bytes_0_to_6() -> None:
    session = 0x1234ABCD
    data = P.pack_command(P.MODE_CMD, (int(ModeRequest.STAND), session, 9, 0), session)
    assert data[7] == Crc8SaeJ1850.calc(session.to_bytes(4, "little") + data[:7])
    assert data[1:5] == session.to_bytes(4, "little")  # MODE_CMD carries it too
    assert P.unpack(P.MODE_CMD, data)[:3] == (2, session, 9)
    # any other session gives another CRC for the same bytes (here, the nonce off by one bit)
    assert P.command_crc(session ^ 1, data) != data[7]


@settings(max_examples=300, deadline=None)
@given(st.integers(-(1 << 40), 1 << 40))
def test_angle_map_wraps_and_rounds_like_exact_arithmetic(theta_q24: int) -> None:
    sig = P.MOTOR_TELEM.signal("LegAngle0")
    m = P.int_map(sig, ANGLE_LSB_RAD, wrap=True)
    raw = m(theta_q24)
    assert -32768 <= raw <= 32767
    # exact: raw is round-half-up(theta / 256) wrapped to 16 bits
    exact = math.floor(Fraction(theta_q24, 256) + Fraction(1, 2))
    assert (raw - exact) % 65536 == 0
    # and the decoded angle is within half an LSB of the true angle, modulo a turn
    true = theta_q24 / (1 << 24) * 2 * math.pi
    err = (raw * sig.scale - Fraction(true)) % Fraction(2 * math.pi)
    assert min(err, Fraction(2 * math.pi) - err) <= sig.scale / 2 + Fraction(1, 10**9)


@settings(max_examples=300, deadline=None)
@given(st.integers(-40000, 40000))
def test_pwm_map_rounds_and_saturates(pwm_q15: int) -> None:
    sig = P.MOTOR_TELEM.signal("Pwm0")
    raw = P.int_map(sig, Fraction(1, 32768))(pwm_q15)
    exact = math.floor(Fraction(pwm_q15 * 255, 32768) + Fraction(1, 2))
    assert raw == max(-255, min(255, exact))


def test_id_helpers() -> None:
    assert P.make_id(2, 1) == 0x021 and P.split_id(0x0D3) == (13, 3)
    assert hp.frame_id("GAIT_CMD", 5) == 0x025
    assert hp.frame_id("ESTOP", 0) == 0x000
    with pytest.raises(hp.ProtocolError, match=r"\[1, 15\]"):
        hp.frame_id("GAIT_CMD", 0)


# ---- host side, byte for byte, no bus --------------------------------------------------------
def _expected_gait_bytes(ts: int, t0: int, dc: int, om: int, seq: int) -> bytes:
    word = ts | ((t0 & 0xFFF) << 11) | (dc << 23) | (om << 33) | (seq << 48)
    data = bytearray(word.to_bytes(8, "little"))
    data[7] = Crc8SaeJ1850.calc(bytes(4) + bytes(data[:7]))  # session 0: never joined
    return bytes(data)


def test_build_gait_byte_for_byte() -> None:
    msg = hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=3)
    assert msg.arbitration_id == 0x021 and not msg.is_extended_id and msg.dlc == 8
    assert bytes(msg.data) == _expected_gait_bytes(1100, -500, 450, 800, 3)
    msg2 = hp.build_gait(2.0, -2.0, 0.95, 20.0, seq=255, node_id=7)
    assert msg2.arbitration_id == 0x027
    assert bytes(msg2.data) == _expected_gait_bytes(2000, -2000, 950, 2000, 255)


def test_build_mode_estop_heartbeat_and_config_byte_for_byte() -> None:
    m = hp.build_mode(ModeRequest.RUN, seq=17, node_id=2)
    expected = bytearray([3, 0, 0, 0, 0, 0, 17, 0])
    expected[7] = Crc8SaeJ1850.calc(bytes(4) + bytes(expected[:7]))
    assert (m.arbitration_id, bytes(m.data)) == (0x012, bytes(expected))
    e = hp.build_estop(seq=4)
    assert (e.arbitration_id, bytes(e.data)) == (0x001, b"\x04")
    assert hp.build_estop(seq=4, node_id=0).arbitration_id == 0x000
    h = hp.build_heartbeat(300)
    assert (h.arbitration_id, bytes(h.data)) == (0x061, bytes([300 & 0xFF]))
    c = hp.build_config_comm(100, 250, seq=1)  # watchdog stop: the firmware default, 2 s
    word = 100 | (250 << 16) | (2000 << 32) | (1 << 48)
    cexp = bytearray(word.to_bytes(8, "little"))
    cexp[7] = Crc8SaeJ1850.calc(bytes(4) + bytes(cexp[:7]))
    assert (c.arbitration_id, bytes(c.data)) == (0x051, bytes(cexp))
    c2 = hp.build_config_comm(100, 250, seq=1, watchdog_stop_s=0.5)
    assert P.unpack(P.CONFIG_COMM, c2.data)[:3] == (100, 250, 500)
    pd = hp.build_config_pd(12.0, 0.25, 1.0, seq=2)
    assert P.unpack(P.CONFIG_PD, pd.data)[:4] == (12000, 2500, 1000, 2)


def test_builders_name_the_allowed_range() -> None:
    with pytest.raises(hp.ProtocolError, match=r"theta_s must be in \[0, 2\] rad"):
        hp.build_gait(2.001, 0, 0.5, 8, seq=1)
    with pytest.raises(hp.ProtocolError, match=r"d_c must be in \[0.05, 0.95\]"):
        hp.build_gait(1, 0, 0.99, 8, seq=1)
    with pytest.raises(hp.ProtocolError, match="sequence counter"):
        hp.build_mode(ModeRequest.RUN, seq=256)
    # strict=False builds out-of-range values that fit the bit field (to test rejections)
    raw = P.unpack(P.GAIT_CMD, hp.build_gait(2.001, 0, 0.5, 8, seq=1, strict=False).data)
    assert raw[0] == 2001


def test_whole_number_signals_reject_fractions_instead_of_rounding() -> None:
    # TelemetryRate / WatchdogTimeout have scale 1: 100.5 Hz used to go out as 100 Hz
    with pytest.raises(
        hp.ProtocolError, match=r"telemetry_hz must be an integer in \[1, 1000\] Hz"
    ):
        hp.build_config_comm(100.5, 250, seq=1)
    with pytest.raises(hp.ProtocolError, match=r"watchdog_timeout_ms must be an integer"):
        hp.build_config_comm(100, 250.7, seq=1)
    # an integral float is exact and still accepted; scaled signals still round to resolution
    assert (
        hp.build_config_comm(100.0, 250, seq=1).data == hp.build_config_comm(100, 250, seq=1).data
    )
    assert hp.build_gait(1.1004, 0, 0.5, 8, seq=1).data == hp.build_gait(1.1, 0, 0.5, 8, seq=1).data


def test_parse_board_frames_into_records() -> None:
    import can

    def frame(layout: P.MessageLayout, raws: tuple[int, ...], node: int = 1) -> can.Message:
        return can.Message(
            arbitration_id=layout.frame_id_for(node),
            data=P.pack(layout, raws),
            is_extended_id=False,
        )

    # AckedMsgType, AckRunPending, AckedSeq, Result, AckState, LastAcceptedSeq, AckedCrc,
    # AckSignalStart, AckSignalValid, AckSeqValid, AckTickLo
    raws = (2, 0, 9, int(ResultCode.LEG_SPEED_TOO_HIGH), int(State.RUN), 8, 0x5A, 0, 0, 1, 3000)
    ack = hp.parse(frame(P.CMD_ACK, raws, node=3))
    assert ack == hp.Ack(
        3, 2, 9, ResultCode.LEG_SPEED_TOO_HIGH, 8, State.RUN, True, False, None, None, 3000,
        False, 0x5A,
    )  # fmt: skip
    assert not ack.accepted and ack.next_seq == 9 and not ack.run_pending
    status = hp.parse(frame(P.STATUS, (int(State.RUN), 1000, 1, 0, 0, 1, 0, 1, 5, 123456)))
    assert isinstance(status, hp.Status) and status.state == State.RUN and status.tick == 123456
    assert status.faults == hp.Fault.STALL | hp.Fault.WATCHDOG
    assert status.id_conflict and not status.run_pending
    # the ack's tick orders STATUS frames: at or after it (mod 2**16), or before it
    later = dataclasses.replace(status, tick=(1 << 20) + 3000)
    earlier = dataclasses.replace(status, tick=(1 << 20) + 2999)
    assert ack.shown_by(later) and not ack.shown_by(earlier)
    assert ack.shown_by(dataclasses.replace(status, tick=3000 + 32767))
    assert not ack.shown_by(dataclasses.replace(status, tick=3000 + 32768))
    motor_raws = {"MotorIndex": 4, "Pwm4": -255, "LegVelocity4": 600, "TickLo4": 65535}
    motor_raws |= {"LegAngle4": -32768, "TrackingError4": 127}
    motor_frame = can.Message(
        arbitration_id=P.MOTOR_TELEM.frame_id,
        data=P.pack_named(P.MOTOR_TELEM, motor_raws),
        is_extended_id=False,
    )
    motor = hp.parse(motor_frame)
    assert isinstance(motor, hp.MotorSample) and motor.motor == 4 and motor.tick_lo == 65535
    assert motor.pwm == pytest.approx(-1.0) and motor.velocity_rad_s == pytest.approx(12.0)
    assert motor.angle_rad == pytest.approx(-math.pi) and motor.tracking_error_rad == pytest.approx(
        0.254
    )
    clock = hp.parse(frame(P.CLOCK_TELEM, (7, 32768, 3, 1)))
    assert isinstance(clock, hp.ClockSample) and clock.phase == pytest.approx(0.5)
    cmd = hp.parse(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=3))
    assert (
        isinstance(cmd, hp.Command)
        and cmd.name == "GAIT_CMD"
        and cmd.signals["Theta0"] == pytest.approx(-0.5)
    )
    # not ours: extended ids, short frames, unknown types
    assert hp.parse(can.Message(arbitration_id=0x091, data=b"\x00", is_extended_id=False)) is None
    assert hp.parse(can.Message(arbitration_id=0x091, data=bytes(8), is_extended_id=True)) is None
    assert hp.parse(can.Message(arbitration_id=0x111, data=bytes(8), is_extended_id=False)) is None
    adapt = hp.parse(can.Message(arbitration_id=0x0F1, data=bytes(8), is_extended_id=False))
    assert isinstance(adapt, hp.Command) and adapt.name == "ADAPT_CMD"  # type 15 is a command


@pytest.mark.parametrize("request_value", [1.5, "2", None, True])
def test_mode_request_must_be_an_integer_state(request_value: object) -> None:
    with pytest.raises(ValueError, match="ModeRequest"):
        hp.build_mode(request_value, 1)  # type: ignore[arg-type]
