"""A third party with only the DBC, cantools and python-can drives the emulator.

Deliberately no host_tools (and no firmware) import here: ids, scaling, the session nonce,
the CRC, the sequence rule and the ordering of STATUS after an acknowledgement all come from
the DBC and its comments. The emulator runs as ``sandbot
emulate`` in another process and is reached through python-can's ``remote`` interface.
"""

from __future__ import annotations

import time
from pathlib import Path

import can
import cantools
import pytest

from firmware.dbc import id_for_node

pytestmark = pytest.mark.slow

DBC = Path(__file__).resolve().parents[1] / "dbc" / "sandbot.dbc"
NODE = 1


def crc8_sae_j1850(data: bytes) -> int:
    """As the DBC comment states: poly 0x1D, init 0xFF, not reflected, xorout 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_crc_check_value() -> None:
    assert crc8_sae_j1850(b"123456789") == 0x4B


def command(
    db: cantools.database.Database, name: str, session: int, **signals: float
) -> can.Message:
    """A command of this boot's ``session``: the CRC covers the nonce's 4 bytes
    (little-endian) before data bytes 0..6, and MODE_CMD carries it (ModeSession)."""
    msg = db.get_message_by_name(name)
    crc_name = next((s.name for s in msg.signals if s.name.endswith("Crc")), None)
    if crc_name:
        signals[crc_name] = 0
    if name == "MODE_CMD":
        signals["ModeSession"] = session
    data = bytearray(msg.encode(signals, strict=True))
    if crc_name:
        data[7] = crc8_sae_j1850(session.to_bytes(4, "little") + bytes(data[:7]))
    return can.Message(
        arbitration_id=id_for_node(msg.frame_id, NODE), data=bytes(data), is_extended_id=False
    )


def wait_for(
    bus: can.BusABC,
    db: cantools.database.Database,
    name: str,
    timeout: float = 2.0,
    **match: object,
) -> dict:
    frame_id = db.get_message_by_name(name).frame_id
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = bus.recv(0.1)
        if m is None or m.arbitration_id != frame_id:
            continue
        values = db.decode_message(m.arbitration_id, m.data)
        if all(values[k] == v for k, v in match.items()):
            return values
    raise AssertionError(f"no {name} matching {match}")


def heartbeat_frame(db: cantools.database.Database) -> can.Message:
    heartbeat = db.get_message_by_name("HOST_HEARTBEAT")
    return can.Message(
        arbitration_id=id_for_node(heartbeat.frame_id, NODE),
        data=heartbeat.encode({"HeartbeatCounter": 0}),
        is_extended_id=False,
    )


def status_after(
    bus: can.BusABC, db: cantools.database.Database, ack: dict, timeout: float, **match: object
) -> dict:
    """The first STATUS sent at or after ``ack``'s command took effect ((Tick - AckTickLo)
    mod 65536 below 32768, as the DBC says) that matches, heartbeating every 50 ms."""
    frame_id = db.get_message_by_name("STATUS").frame_id
    deadline, next_hb = time.monotonic() + timeout, 0.0
    while time.monotonic() < deadline:
        if time.monotonic() >= next_hb:
            bus.send(heartbeat_frame(db))
            next_hb = time.monotonic() + 0.05
        m = bus.recv(0.01)
        if m is None or m.arbitration_id != frame_id:
            continue
        st = db.decode_message(m.arbitration_id, m.data)
        after = (int(st["Tick"]) - int(ack["AckTickLo"])) % 65536 < 32768
        if after and all(st[k] == v for k, v in match.items()):
            return st
    raise AssertionError(f"no STATUS matching {match} after the ack")


def test_upload_sgk_start_and_read_telemetry(emulator_process) -> None:
    db = cantools.database.load_file(str(DBC), strict=True)
    node_filter = [{"can_id": NODE, "can_mask": 0x00F, "extended": False}]
    with can.Bus(interface="remote", channel=emulator_process.url, can_filters=node_filter) as bus:
        query = db.get_message_by_name("BOARD_QUERY")
        gait = dict(ThetaS=1.10, Theta0=-0.50, DutyCycle=0.45, Omega=8.0, GaitSeq=1)
        # a host that never read the session is refused, and nothing is applied
        bus.send(command(db, "GAIT_CMD", 0, **gait))
        ack = wait_for(bus, db, "CMD_ACK", AckedMsgType="GAIT_CMD", AckedSeq=1)
        assert ack["Result"] == "BAD_SESSION"
        # join the boot: BOARD_INFO page SESSION carries the nonce every command must carry
        flags = {s.name: 0 for s in query.signals} | {"QuerySession": 1}
        bus.send(
            can.Message(
                arbitration_id=id_for_node(query.frame_id, NODE),
                data=query.encode(flags),
                is_extended_id=False,
            )
        )
        session = int(wait_for(bus, db, "BOARD_INFO", InfoPage="SESSION")["SessionNonce"])
        assert session != 0
        bus.send(command(db, "GAIT_CMD", session, **gait))
        ack = wait_for(bus, db, "CMD_ACK", AckedMsgType="GAIT_CMD", AckedSeq=1)
        assert ack["Result"] == "ACCEPTED"
        bus.send(command(db, "MODE_CMD", session, RequestedState="STAND", ModeSeq=1))
        ack = wait_for(bus, db, "CMD_ACK", AckedMsgType="MODE_CMD", AckedSeq=1)
        assert (ack["Result"], ack["AckState"]) == ("ACCEPTED", "IDLE")  # the state before
        bus.send(command(db, "MODE_CMD", session, RequestedState="RUN", ModeSeq=2))
        ack = wait_for(bus, db, "CMD_ACK", AckedMsgType="MODE_CMD", AckedSeq=2)
        assert (ack["Result"], ack["AckRunPending"]) == ("ACCEPTED", 1)
        # pending in STAND while the legs reach the posture (at most pi / StandSpeed), then RUN
        st = status_after(bus, db, ack, 3.0)
        assert st["State"] in ("STAND", "RUN") and (st["State"] == "RUN" or st["RunPending"])
        status_after(bus, db, ack, 3.0, State="RUN")
        t_end = time.monotonic() + 1.5
        angles: dict[int, list[float]] = {}
        state = None
        next_hb = 0.0
        while time.monotonic() < t_end:
            if time.monotonic() >= next_hb:  # feed the watchdog every 50 ms
                bus.send(heartbeat_frame(db))
                next_hb = time.monotonic() + 0.05
            m = bus.recv(0.01)
            if m is None:
                continue
            name = db.get_message_by_frame_id(m.arbitration_id).name
            values = db.decode_message(m.arbitration_id, m.data)
            if name == "MOTOR_TELEM":
                i = int(values["MotorIndex"])  # multiplexed: motor i's signals end in i
                angles.setdefault(i, []).append(float(values[f"LegAngle{i}"]))
            elif name == "STATUS":
                state = str(values["State"])
        # the same frame again is a retransmission (acknowledged, applied once); another
        # gait with the same counter is refused, as the DBC comment says
        bus.send(command(db, "GAIT_CMD", session, **gait))
        assert (
            wait_for(bus, db, "CMD_ACK", AckedMsgType="GAIT_CMD", AckedSeq=1)["Result"]
            == "ACCEPTED"
        )
        bus.send(command(db, "GAIT_CMD", session, **(gait | {"ThetaS": 1.20})))
        assert (
            wait_for(bus, db, "CMD_ACK", AckedMsgType="GAIT_CMD", AckedSeq=1)["Result"]
            == "BAD_SEQUENCE"
        )
        # STOP: the cycle finishes, then the board rests in IDLE without a fault
        bus.send(command(db, "MODE_CMD", session, RequestedState="STOP", ModeSeq=3))
        ack = wait_for(bus, db, "CMD_ACK", AckedMsgType="MODE_CMD", AckedSeq=3)
        assert ack["Result"] == "ACCEPTED"
        rest = status_after(bus, db, ack, 2 * 3.1416 / 8.0 + 0.5, State="IDLE")
        assert rest["FaultWatchdog"] == "CLEAR"
    assert state == "RUN"
    assert sorted(angles) == [0, 1, 2, 3, 4, 5]
    for series in angles.values():
        assert len(series) > 50  # ~100 Hz per motor
        assert max(series) - min(series) > 1.0  # the legs turn
