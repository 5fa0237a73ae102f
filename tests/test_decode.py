"""The one host decoder: every record's fields are its DBC message's signals by the naming
rule, with cantools' values; a record that does not match its message fails when bound."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import can
import pytest
from cantools.database import DecodeError
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware.dbc import node_of
from firmware.states import Fault, ResultCode, State
from host_tools.client import frames as hp
from host_tools.logs import decode as D
from host_tools.logs import messages as M

BOARD = [m for m in D.DB.messages if m.senders != ["HOST"]]
COMMANDS = [m for m in D.DB.messages if m.senders == ["HOST"]]
#: signals whose record field is an enumeration
ENUMS = {"Result": ResultCode, "AckState": State, "State": State, "BoardState": State,
         "GroundClass": M.GroundClass}  # fmt: skip


@pytest.mark.parametrize(
    ("message", "signal", "field"),
    [
        ("MOTOR_TELEM", "LegAngle3", "leg_angle"),
        ("MOTOR_TELEM", "MotorIndex", "motor_index"),
        ("CLOCK_TELEM", "ClockTickLo", "tick_lo"),
        ("CMD_ACK", "AckedSeq", "seq"),
        ("CMD_ACK", "AckTickLo", "tick_lo"),
        ("STATUS", "TickPeriodUs", "tick_period_us"),
        ("STATUS", "StatusGaitSeq", "gait_seq"),
        ("GAIT_STATUS", "ActiveTheta0", "theta_0"),
        ("BOARD_INFO", "CfgMaxLegSpeed", "max_leg_speed"),
        ("BOARD_INFO", "SessionNonce", "nonce"),
        ("BENCH_BODY", "BenchPosition", "position"),
        ("GAIT_STATUS", "GaitChanges", "changes"),
        ("GAIT_STATUS", "GaitTableBin", "table_bin"),
        ("LOAD_TELEM", "LoadTickLo1", "tick_lo"),  # the page's number: dropped
        ("LOAD_TELEM", "LoadTorque0", "torque_0"),  # leg 0 on page 0: a leg's number, kept
        ("LOAD_TELEM", "LoadPhase4", "phase_4"),
        ("LOAD_TELEM", "GroundClass", "ground_class"),  # not the keyword "class"
        ("LOAD_TELEM", "StrokeCount", "count"),
        ("BOARD_INFO", "SeqAdapt", "seq_adapt"),
    ],
)
def test_the_naming_rule(message: str, signal: str, field: str) -> None:
    assert M.field_name(D.DB.get_message_by_name(message).get_signal_by_name(signal)) == field


def _frame(message, data: bytes) -> can.Message:
    return can.Message(
        arbitration_id=message.frame_id, data=data, is_extended_id=message.is_extended_frame
    )


@pytest.mark.parametrize("message", BOARD, ids=lambda m: m.name)
@settings(max_examples=80, deadline=None)
@given(data=st.binary(min_size=0, max_size=8))
def test_a_board_frame_decodes_into_its_record_with_cantools_values(message, data) -> None:
    rec = hp.parse(_frame(message, data))
    # a message that grew (GAIT_STATUS) reads its shorter frames as cantools' truncated decode
    shortest = D.min_length(message.name)
    truncated = shortest is not None and shortest <= len(data) < message.length
    try:
        want = message.decode(data, decode_choices=False, scaling=True, allow_truncated=truncated)
    except DecodeError:
        assert rec is None
        return
    assert isinstance(want, dict)
    if rec is None:  # only for an enumeration's value the firmware does not have
        assert any(
            name in want and int(want[name]) not in {int(e) for e in kind}
            for name, kind in ENUMS.items()
        ), (message.name, data)
        return
    assert type(rec).MESSAGE == message.name and rec.node_id == node_of(message.frame_id)
    fields = {f.name for f in dataclasses.fields(rec)}
    for signal in message.signals:
        if signal.name not in want:
            continue
        name = M.field_name(signal)
        if name in fields:  # a field of its own (else folded: faults, signal, values ...)
            value = getattr(rec, name)
            assert value == want[signal.name], (signal.name, name)
            assert type(value) is not float or isinstance(want[signal.name], float), name


def test_status_folds_its_fault_flags_and_config_pages_echo_the_commands_names() -> None:
    status = D.DB.get_message_by_name("STATUS")
    data = status.encode(M.specific_names("STATUS", {
        "State": 5, "TickPeriodUs": 1000, "Faults": int(Fault.ESTOP | Fault.STALL),
        "ActiveGaitSeq": 7, "Tick": 99,
    }))  # fmt: skip
    rec = hp.parse(_frame(status, data))
    assert isinstance(rec, hp.Status) and rec.faults == Fault.ESTOP | Fault.STALL
    assert rec.gait_seq == rec.active_gait_seq == 7 and not rec.run_pending
    info = D.DB.get_message_by_name("BOARD_INFO")
    page = info.encode({"InfoPage": M.PAGES["CONFIG_LIMITS"], "CfgMaxLegSpeed": 30.0,
                        "CfgStallError": 0.5, "CfgStallTime": 0.25, "CfgStandSpeed": 2.0})  # fmt: skip
    cfg = hp.parse(_frame(info, page))
    assert isinstance(cfg, hp.ConfigPage) and cfg.page == "CONFIG_LIMITS"
    assert cfg.values == {"max_leg_speed": 30.0, "stall_error_rad": 0.5, "stall_time_s": 0.25,
                          "stand_speed": 2.0}  # fmt: skip


@pytest.mark.parametrize("message", COMMANDS, ids=lambda m: m.name)
def test_a_host_frame_is_a_command_by_dbc_names(message) -> None:
    data = bytes(message.length)
    rec = hp.parse(_frame(message, data))
    assert isinstance(rec, hp.Command) and rec.name == message.name
    assert rec.signals == message.decode(data, decode_choices=False, scaling=True)


def test_a_record_that_is_not_its_message_fails_when_bound() -> None:
    @dataclasses.dataclass(frozen=True)
    class NoGaitSeq:  # CLOCK_TELEM without its ClockGaitSeq
        MESSAGE: ClassVar[str] = "CLOCK_TELEM"
        node_id: int
        tick_lo: int
        phase: float
        cycle_count: int

    with pytest.raises(TypeError, match="gait_seq"):
        D._bind(NoGaitSeq)

    @dataclasses.dataclass(frozen=True)
    class Extra(NoGaitSeq):
        gait_seq: int = 0
        temperature: float = 0.0  # not a signal of CLOCK_TELEM

    with pytest.raises(TypeError, match="temperature"):
        D._bind(Extra)
    assert set(D._bind(hp.ClockSample)) == {None}


def test_every_message_of_the_dbc_has_a_decoder_and_the_board_ones_a_record() -> None:
    bound = {cls.MESSAGE for cls in M.BOARD_RECORDS}
    assert bound == {m.name for m in BOARD}
    assert set(D._TARGETS) == {m.name for m in D.DB.messages}
