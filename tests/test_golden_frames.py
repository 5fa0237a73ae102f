"""Golden frames: the exact bytes of every message for one fixed set of raw values.

Both codecs read the same DBC, so they agree even when the DBC is wrong; this table does
not move with it. A changed start bit, length, sign, id or DLC fails here, in the firmware's
codec (``firmware.codec``) and in cantools alike. Commands carry their real CRC-8 for the
session nonce ``SESSION`` (computed apart, with crccheck, over the nonce and bytes 0..6).
"""

from __future__ import annotations

import pytest

from firmware import codec as P
from firmware import dbc

DB = dbc.database()
#: the session nonce the commands below were sealed for
SESSION = 0xA1B2C3D4

# (message, arbitration id for node 1, data bytes, raw values)
GOLDEN: list[tuple[str, int, str, dict[str, int]]] = [
    ("ESTOP_ALL", 0x000, "a5", {"EstopAllSeq": 165}),
    ("ESTOP", 0x001, "07", {"EstopSeq": 7}),
    ("MODE_CMD", 0x011, "03d4c3b2a10042da",
     {"RequestedState": 3, "ModeSession": SESSION, "ModeSeq": 66, "ModeCrc": 0xDA}),
    ("GAIT_CMD", 0x021, "4c6470e1400601e3",
     {"ThetaS": 1100, "Theta0": -500, "DutyCycle": 450, "Omega": 800, "GaitSeq": 1,
      "GaitCrc": 0xE3}),
    ("CONFIG_PD", 0x031, "10275802e80302f8",
     {"Kp": 10000, "Kd": 600, "MaxDuty": 1000, "PdSeq": 2, "PdCrc": 0xF8}),
    ("CONFIG_LIMITS", 0x041, "2c411ff4810c033a",
     {"MaxLegSpeed": 300, "StallError": 500, "StallTime": 500, "StandSpeed": 200,
      "LimitsSeq": 3, "LimitsCrc": 0x3A}),
    ("CONFIG_COMM", 0x051, "6400fa00d0070428",
     {"TelemetryRate": 100, "WatchdogTimeout": 250, "WatchdogStop": 2000, "CommSeq": 4,
      "CommCrc": 0x28}),
    ("HOST_HEARTBEAT", 0x061, "5a", {"HeartbeatCounter": 90}),
    ("BOARD_QUERY", 0x071, "75",
     {"QueryDeviceInfo": 1, "QuerySequences": 0, "QueryConfigPd": 1, "QueryConfigLimits": 0,
      "QueryConfigComm": 1, "QuerySession": 1, "QueryAdapt": 1}),
    ("CMD_ACK", 0x081, "02093808" "5a80b80b",
     {"AckedMsgType": 2, "AckRunPending": 0, "AckedSeq": 9, "Result": 8, "AckState": 3,
      "LastAcceptedSeq": 8, "AckedCrc": 0x5A, "AckSignalStart": 0, "AckSignalValid": 0,
      "AckSeqValid": 1, "AckTickLo": 3000}),
    ("CMD_ACK", 0x081, "030a1901" "11600000",
     {"AckedMsgType": 3, "AckRunPending": 0, "AckedSeq": 10, "Result": 9, "AckState": 1,
      "LastAcceptedSeq": 1, "AckedCrc": 0x11, "AckSignalStart": 32, "AckSignalValid": 1,
      "AckSeqValid": 0, "AckTickLo": 0}),
    # an accepted RUN in STAND: pending (bit 7) until the posture, effective from tick 0xBEEF
    ("CMD_ACK", 0x081, "810a200a" "c480efbe",
     {"AckedMsgType": 1, "AckRunPending": 1, "AckedSeq": 10, "Result": 0, "AckState": 2,
      "LastAcceptedSeq": 10, "AckedCrc": 0xC4, "AckSignalStart": 0, "AckSignalValid": 0,
      "AckSeqValid": 1, "AckTickLo": 0xBEEF}),
    ("CMD_ACK", 0x081, "010b2d0a" "0700efbe",
     {"AckedMsgType": 1, "AckRunPending": 0, "AckedSeq": 11, "Result": 13, "AckState": 2,
      "LastAcceptedSeq": 10, "AckedCrc": 0x07, "AckSignalStart": 0, "AckSignalValid": 0,
      "AckSeqValid": 0, "AckTickLo": 0xBEEF}),
    ("STATUS", 0x091, "853e3dc878563412",
     {"State": 5, "TickPeriodUs": 1000, "FaultStall": 1, "FaultEncoderJump": 0,
      "FaultEstop": 1, "FaultWatchdog": 1, "RunPending": 1, "IdConflict": 1,
      "StatusGaitSeq": 200, "Tick": 0x12345678}),
    ("STATUS", 0x091, "823e10c878563412",
     {"State": 2, "TickPeriodUs": 1000, "FaultStall": 0, "FaultEncoderJump": 0,
      "FaultEstop": 0, "FaultWatchdog": 0, "RunPending": 1, "IdConflict": 0,
      "StatusGaitSeq": 200, "Tick": 0x12345678}),
    ("STATUS_COUNTERS", 0x0A1, "34120300ffff0201",
     {"RxFrames": 0x1234, "CmdRejected": 3, "RxOverflows": 0xFFFF, "TxDropped": 0x0102}),
    # sandbot-4: 8 bytes, the adaptive mode's flag and table entry, the gait change count
    ("GAIT_STATUS", 0x0B1, "5213041841b611a5",
     {"ActiveThetaS": 850, "ActiveTheta0": 130, "ActiveDutyCycle": 560, "ActiveOmega": 800,
      "GaitAdaptive": 1, "GaitTableBin": 5, "ActiveGaitSeq": 17, "GaitChanges": 0xA5}),
    ("CLOCK_TELEM", 0x0C1, "efbe00800c0011",
     {"ClockTickLo": 0xBEEF, "ClockPhase": 0x8000, "CycleCount": 12, "ClockGaitSeq": 17}),
    ("MOTOR_TELEM", 0x0D1, "0c0880efbe00807f",
     {"MotorIndex": 4, "Pwm4": -255, "LegVelocity4": -2048, "TickLo4": 0xBEEF,
      "LegAngle4": -32768, "TrackingError4": 127}),
    ("MOTOR_TELEM", 0x0D1, "f8f77f0100ff7f80",
     {"MotorIndex": 0, "Pwm0": 255, "LegVelocity0": 2047, "TickLo0": 1, "LegAngle0": 32767,
      "TrackingError0": -128}),
    ("BOARD_INFO", 0x0E1, "000003000300e803",
     {"InfoPage": 0, "FirmwareMajor": 0, "FirmwareMinor": 3, "FirmwarePatch": 0,
      "DbcVersion": 3, "BoardTickRate": 1000}),
    ("BOARD_INFO", 0x0E1, "0105fa0001023b02",
     {"InfoPage": 1, "SeqMode": 5, "SeqGait": 250, "SeqPd": 0, "SeqLimits": 1, "SeqComm": 2,
      "SeqValidMode": 1, "SeqValidGait": 1, "SeqValidPd": 0, "SeqValidLimits": 1,
      "SeqValidComm": 1, "BoardHasGait": 1, "BoardState": 2}),
    ("BOARD_INFO", 0x0E1, "0210275802e80300",
     {"InfoPage": 2, "CfgKp": 10000, "CfgKd": 600, "CfgMaxDuty": 1000}),
    ("BOARD_INFO", 0x0E1, "032c411ff4810c00",
     {"InfoPage": 3, "CfgMaxLegSpeed": 300, "CfgStallError": 500, "CfgStallTime": 500,
      "CfgStandSpeed": 200}),
    ("BOARD_INFO", 0x0E1, "046400fa00d00700",
     {"InfoPage": 4, "CfgTelemetryRate": 100, "CfgWatchdogTimeout": 250,
      "CfgWatchdogStop": 2000}),
    ("BOARD_INFO", 0x0E1, "05d4c3b2a1020100",
     {"InfoPage": 5, "SessionNonce": SESSION, "IdConflicts": 0x0102}),
    ("BOARD_INFO", 0x0E1, "064d010000000000", {"InfoPage": 6, "SeqAdapt": 77, "SeqValidAdapt": 1}),
    # the adaptive mode's box (page 0) and its d_c bounds, steps and enable (page 1)
    ("ADAPT_CMD", 0x0F1, "6009afe0cc120592",
     {"AdaptPage": 0, "AdaptThetaSLo": 600, "AdaptThetaSHi": 1400, "AdaptTheta0Lo": -800,
      "AdaptTheta0Hi": 300, "AdaptSeq": 5, "AdaptCrc": 0x92}),
    ("ADAPT_CMD", 0x0F1, "b1c42b0a851206b2",
     {"AdaptPage": 1, "AdaptDutyLo": 300, "AdaptDutyHi": 700, "AdaptStepThetaS": 40,
      "AdaptStepTheta0": 20, "AdaptStepDuty": 10, "AdaptEnable": 1, "AdaptSeq": 6,
      "AdaptCrc": 0xB2}),
    # the load pages (legs 0-2 at the torque field's ends, legs 3-5) and a stroke's result
    ("LOAD_TELEM", 0x101, "78f70580febffe3f",
     {"LoadPage": 0, "LoadTickLo0": 0xBEEF, "LoadTorque0": -4096, "LoadPhase0": 2,
      "LoadTorque1": 4095, "LoadPhase1": 1, "LoadTorque2": -1, "LoadPhase2": 0}),
    ("LOAD_TELEM", 0x101, "0900902625770100",
     {"LoadPage": 1, "LoadTickLo1": 1, "LoadTorque3": 1234, "LoadPhase3": 1,
      "LoadTorque4": -567, "LoadPhase4": 2, "LoadTorque5": 0, "LoadPhase5": 0}),
    ("LOAD_TELEM", 0x101, "6aff00f8ee8b7c00",
     {"LoadPage": 2, "StrokeLeg": 5, "GroundClass": 1, "Resistance": 255, "SolidScore": -2048,
      "StrokeTickLo": 0xBEEF, "StrokeCount": 200, "TableBin": 7}),
    # the test-bench node's message (29-bit id: no board's acceptance filter takes it)
    ("BENCH_BODY", 0x1BE0001, "c01dfeff2003efbe",
     {"BenchPosition": -123456, "BenchSpeed": 800, "BenchTickLo": 0xBEEF}),
    ("BENCH_GROUND", 0x1BE0011, "03a81803efbe",
     {"GroundPatch": 3, "GroundPhi": 6312, "GroundSolidLegs": 3, "GroundTickLo": 0xBEEF}),
]  # fmt: skip
IDS = [f"{name}-{i}" for i, (name, *_) in enumerate(GOLDEN)]


def test_the_table_covers_every_message_and_every_variant() -> None:
    assert {name for name, *_ in GOLDEN} == {m.name for m in DB.messages}
    for m in DB.messages:
        layout = P.LAYOUTS[m.name]
        if layout.multiplexer is not None:
            seen = {raws[layout.multiplexer] for name, _, _, raws in GOLDEN if name == m.name}
            assert seen >= set(layout.mux_values()) - {1, 2, 3, 5}  # motors share a layout
            if m.name in ("BOARD_INFO", "ADAPT_CMD", "LOAD_TELEM"):
                assert seen == set(layout.mux_values())


@pytest.mark.parametrize(("name", "can_id", "hex_data", "raws"), GOLDEN, ids=IDS)
def test_firmware_codec_gives_the_golden_bytes(
    name: str, can_id: int, hex_data: str, raws: dict[str, int]
) -> None:
    layout = P.LAYOUTS[name]
    assert layout.frame_id_for(1 if can_id else 0) == can_id
    data = bytes.fromhex(hex_data)
    assert len(data) == layout.dlc
    assert P.pack_named(layout, raws) == data
    assert P.unpack_named(layout, data) == raws
    if layout.has_crc:
        assert P.command_crc(SESSION, data) == data[P.CRC_BYTE]
        assert P.command_crc(0, data) != data[P.CRC_BYTE]  # a host that never joined


@pytest.mark.parametrize(("name", "can_id", "hex_data", "raws"), GOLDEN, ids=IDS)
def test_cantools_gives_the_golden_bytes(
    name: str, can_id: int, hex_data: str, raws: dict[str, int]
) -> None:
    message = DB.get_message_by_frame_id(can_id)
    assert (message.name, message.length) == (name, len(bytes.fromhex(hex_data)))
    data = bytes.fromhex(hex_data)
    assert message.encode(raws, scaling=False, strict=False) == data
    assert dict(message.decode(data, scaling=False, decode_choices=False)) == raws
