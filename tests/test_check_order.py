"""Observation 7 of issue 10: the check order of docs/protocol.md ("How the board handles a
frame", step 3: ... value ranges, leg speed, then state) and AckedMsgType's range in the DBC."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import can
import cantools
import pytest

from emulator.emulator import Emulator
from firmware.dbc import DBC_PATH, make_id
from firmware.states import ModeRequest, ResultCode, State
from host_tools.client import frames as hp

_channels = itertools.count()
TOO_FAST = (0.1, 0.0, 0.95, 20.0)  # theta_s, theta_0, d_c, omega: a fast phase far too fast


@pytest.fixture
def emu_host() -> Iterator[tuple[Emulator, can.BusABC]]:
    ch = f"check-order-{next(_channels)}"
    emu = Emulator(channel=ch)
    host = can.Bus(interface="virtual", channel=ch)
    try:
        emu.step(1)
        yield emu, host
    finally:
        host.shutdown()
        emu.close()


def _acks(emu: Emulator, host: can.BusABC, msg: can.Message) -> list[hp.Ack]:
    host.send(hp.seal(msg, emu.session()))  # a host that joined the board's session
    emu.step(3)
    out = []
    while (m := host.recv(0)) is not None:
        rec = hp.parse(m)
        if isinstance(rec, hp.Ack):
            out.append(rec)
    return out


def test_a_too_fast_gait_in_fault_is_refused_for_its_speed(emu_host) -> None:
    emu, host = emu_host
    (a,) = _acks(emu, host, hp.build_estop(seq=1))
    assert emu.firmware.state[0] == State.FAULT
    (a,) = _acks(emu, host, hp.build_gait(*TOO_FAST, seq=1))
    assert (a.result, a.state) == (ResultCode.LEG_SPEED_TOO_HIGH, State.FAULT)
    (a,) = _acks(emu, host, hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1))  # a valid one
    assert (a.result, a.state) == (ResultCode.WRONG_STATE, State.FAULT)  # state: the last check


def test_limits_a_held_gait_breaks_outside_idle_are_refused_for_the_speed(emu_host) -> None:
    emu, host = emu_host
    assert _acks(emu, host, hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1))[0].accepted
    assert _acks(emu, host, hp.build_mode(ModeRequest.STAND, seq=1))[0].accepted
    (a,) = _acks(emu, host, hp.build_config_limits(2.0, 0.4, 0.3, 0.5, seq=1))
    assert (a.result, a.state) == (ResultCode.LEG_SPEED_TOO_HIGH, State.STAND)
    (a,) = _acks(emu, host, hp.build_config_limits(25.0, 0.4, 0.3, 1.5, seq=1))
    assert a.result == ResultCode.WRONG_STATE


@pytest.mark.parametrize("msg_type", [17, 64, 127])
def test_unknown_types_are_acked_within_the_dbc_range(emu_host, msg_type: int) -> None:
    emu, host = emu_host
    msg = can.Message(arbitration_id=make_id(msg_type, 1), data=bytes(8), is_extended_id=False)
    (a,) = _acks(emu, host, msg)
    assert (a.msg_type, a.result) == (msg_type, ResultCode.UNKNOWN_COMMAND)
    db = cantools.database.load_file(DBC_PATH, strict=True)
    ack = db.get_message_by_name("CMD_ACK")
    sig = ack.get_signal_by_name("AckedMsgType")
    assert sig.minimum == 0 and sig.maximum == 127
    host.send(msg)
    emu.step(3)
    frames = [m for m in iter(lambda: host.recv(0), None) if m.arbitration_id == ack.frame_id]
    values = db.decode_message(ack.frame_id, frames[-1].data, decode_choices=False)
    db.encode_message(ack.frame_id, values, strict=True)  # every value within its range
