"""The firmware's CAN stack on the virtual bus, stepped in lockstep (no threads, no wall clock).

Every command accepted; every rejection reason; nothing applied on rejection; node
filtering; the watchdog end to end; TX priorities under a full queue; RX overflow.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import can
import pytest

from emulator.bus import BusSegment
from emulator.emulator import Emulator
from firmware import codec as P
from firmware.board.can_bits import frame_bits_worst
from firmware.board.can_controller import CanController, Frame
from firmware.canstack import TxQueue, seq_is_fresh
from firmware.config import FirmwareConfig
from firmware.dbc import msg_type_of
from firmware.states import Fault, ModeRequest, ResultCode, State
from host_tools.client import frames as hp

_channels = itertools.count()
RC = ResultCode


class Rig:
    def __init__(self, emu: Emulator, host: can.BusABC) -> None:
        self.emu, self.host = emu, host
        self.frames: list[can.Message] = []

    def drain(self) -> list[can.Message]:
        out = []
        while (m := self.host.recv(0)) is not None:
            out.append(m)
        self.frames += out
        return out

    def seal(self, msg: can.Message) -> can.Message:
        """``msg`` with the CRC (and MODE_CMD's nonce) of its board's session: the rig is a
        host that joined; a frame built wrong stays exactly as wrong."""
        node = msg.arbitration_id & P.NODE_MASK
        if node not in self.emu.node_ids:
            return msg
        return hp.seal(msg, self.emu.session(self.emu.node_ids.index(node)))

    def send(self, *msgs: can.Message, ticks: int = 2) -> list[hp.Ack]:
        self.drain()
        for m in msgs:
            self.host.send(self.seal(m))
        self.emu.step(ticks)
        return [r for r in map(hp.parse, self.drain()) if isinstance(r, hp.Ack)]

    def one(self, msg: can.Message) -> hp.Ack:
        acks = self.send(msg)
        assert len(acks) == 1, acks
        return acks[0]

    def raw(self, can_id: int, data: bytes) -> list[hp.Ack]:
        return self.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    @property
    def state(self) -> State:
        return State(int(self.emu.firmware.state[0]))

    def run_until(self, pred, max_ticks: int, heartbeat: bool = True) -> int:
        for t in range(max_ticks):
            if pred():
                return t
            if heartbeat and t % 50 == 0:
                self.host.send(hp.build_heartbeat(t))
            self.emu.step(1)
            self.drain()
        raise AssertionError("condition not reached")


@pytest.fixture
def rig() -> Iterator[Rig]:
    ch = f"canstack-{next(_channels)}"
    emu = Emulator(channel=ch)
    host = can.Bus(interface="virtual", channel=ch)
    try:
        emu.step(1)  # BOOT -> IDLE
        yield Rig(emu, host)
    finally:
        host.shutdown()
        emu.close()


def bad_crc(msg: can.Message) -> can.Message:
    data = bytearray(msg.data)
    data[7] ^= 0x5A
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=False)


# ---- acceptance ---------------------------------------------------------------------------------
def test_every_command_accepted_and_applied(rig: Rig) -> None:
    fw = rig.emu.firmware
    a = rig.one(hp.build_config_pd(8.0, 0.2, 0.9, seq=1))
    assert (a.msg_type, a.seq, a.result) == (3, 1, RC.ACCEPTED)
    assert rig.one(hp.build_config_limits(25.0, 0.4, 0.3, 1.5, seq=1)).accepted
    assert rig.one(hp.build_config_comm(50, 500, seq=1, watchdog_stop_s=0.75)).accepted
    cfg = fw.config(0)
    assert (cfg.kp, cfg.kd, cfg.max_duty) == (8.0, 0.2, 0.9)
    assert (cfg.max_leg_speed, cfg.stall_error_rad, cfg.stall_time_s, cfg.stand_speed) == (
        25.0,
        0.4,
        0.3,
        1.5,
    )
    assert (cfg.telemetry_hz, cfg.watchdog_timeout_ms, cfg.watchdog_stop_s) == (50, 500, 0.75)
    a = rig.one(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=7))
    assert (a.msg_type, a.seq, a.result, a.last_accepted_seq) == (2, 7, RC.ACCEPTED, 7)
    assert int(fw.active_gait_seq[0]) == 7 and fw.active_gait(0).theta_0 == -0.5
    assert rig.one(hp.build_mode(ModeRequest.STAND, seq=1)).accepted
    assert rig.state == State.STAND
    assert rig.one(hp.build_mode(ModeRequest.RUN, seq=2)).accepted
    rig.run_until(lambda: rig.state == State.RUN, 4000)
    rig.run_until(lambda: rig.emu.firmware.phase_q32[0] >= 1 << 30, 400)
    assert rig.one(hp.build_mode(ModeRequest.STOP, seq=3)).accepted
    assert rig.state == State.STOPPING
    a = rig.one(hp.build_estop(seq=9))
    assert (a.msg_type, a.seq, a.result) == (0, 9, RC.ACCEPTED)
    assert rig.state == State.FAULT and int(fw.faults[0]) & Fault.ESTOP
    assert not fw.pwm_q15.any()
    assert rig.one(hp.build_mode(ModeRequest.IDLE, seq=4)).accepted
    assert rig.state == State.IDLE and int(fw.faults[0]) == 0


def test_status_counters_and_gait_status_are_sent_at_10_hz(rig: Rig) -> None:
    rig.one(hp.build_gait(0.85, 0.13, 0.56, 8.0, seq=3))
    rig.emu.step(1000)
    recs = [hp.parse(m) for m in rig.drain()]
    statuses = [r for r in recs if isinstance(r, hp.Status)]
    assert len(statuses) == 10 and all(s.tick % 100 == 0 for s in statuses)
    assert statuses[-1].state == State.IDLE and statuses[-1].tick_period_us == 1000
    assert len([r for r in recs if isinstance(r, hp.Counters)]) == 10
    gs = [r for r in recs if isinstance(r, hp.GaitStatus)][-1]
    assert (gs.theta_s, gs.theta_0, gs.d_c, gs.omega, gs.seq) == (0.85, 0.13, 0.56, 8.0, 3)
    motors = [r for r in recs if isinstance(r, hp.MotorSample)]
    assert sorted({m.motor for m in motors}) == list(range(6))
    assert all(90 <= sum(m.motor == i for m in motors) <= 101 for i in range(6))  # 100 Hz each
    assert 90 <= sum(isinstance(r, hp.ClockSample) for r in recs) <= 101


# ---- rejections ---------------------------------------------------------------------------------
def test_bad_crc_dlc_and_sequence(rig: Rig) -> None:
    fw = rig.emu.firmware
    assert rig.one(bad_crc(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1))).result == RC.BAD_CRC
    short = hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1)
    a = rig.raw(short.arbitration_id, bytes(short.data[:7]))[0]
    assert (a.result, a.seq) == (RC.BAD_DLC, 1)  # byte 6 still carries the counter
    assert fw.active_gait(0) is None  # nothing applied
    assert rig.one(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=200)).accepted
    assert (
        rig.one(hp.build_gait(1.0, -0.5, 0.45, 8.0, seq=200)).result == RC.BAD_SEQUENCE
    )  # repeated
    stale = rig.one(hp.build_gait(1.0, -0.5, 0.45, 8.0, seq=100))  # 156 behind: stale
    assert (stale.result, stale.last_accepted_seq) == (RC.BAD_SEQUENCE, 200)
    assert fw.active_gait(0).theta_s == 1.1 and int(fw.active_gait_seq[0]) == 200
    assert rig.one(
        hp.build_gait(1.0, -0.5, 0.45, 8.0, seq=(200 + 127) % 256)
    ).accepted  # window edge
    assert rig.one(
        hp.build_mode(ModeRequest.STAND, seq=(71 + 128) % 256)
    ).accepted  # other type: own counter
    # heartbeats with the wrong DLC are answered, valid ones are not
    assert rig.raw(0x061, b"\x01\x02")[0].result == RC.BAD_DLC
    assert rig.raw(0x061, b"\x01") == []


@pytest.mark.parametrize(
    ("gait", "code"),
    [
        ((2.001, 0.0, 0.5, 8.0), RC.THETA_S_OUT_OF_RANGE),
        ((1.0, 2.001, 0.5, 8.0), RC.THETA_0_OUT_OF_RANGE),
        ((1.0, -2.001, 0.5, 8.0), RC.THETA_0_OUT_OF_RANGE),
        ((1.0, 0.0, 0.049, 8.0), RC.DUTY_OUT_OF_RANGE),
        ((1.0, 0.0, 0.951, 8.0), RC.DUTY_OUT_OF_RANGE),
        ((1.0, 0.0, 0.5, 0.0), RC.OMEGA_OUT_OF_RANGE),
        ((1.0, 0.0, 0.5, 20.01), RC.OMEGA_OUT_OF_RANGE),
        ((0.0, 0.0, 0.95, 20.0), RC.LEG_SPEED_TOO_HIGH),  # fast phase 400 rad/s
    ],
)
def test_gait_rejections_keep_the_running_gait(rig: Rig, gait: tuple[float, ...], code: RC) -> None:
    fw = rig.emu.firmware
    assert rig.one(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1)).accepted
    a = rig.one(hp.build_gait(*gait, seq=2, strict=False))
    assert (a.result, a.seq, a.last_accepted_seq) == (code, 2, 1)
    assert fw.active_gait(0).theta_s == 1.1 and int(fw.active_gait_seq[0]) == 1
    assert rig.emu.stack.counters(0)["CmdRejected"] == 1


def test_edges_of_the_gait_ranges_are_accepted(rig: Rig) -> None:
    assert rig.one(hp.build_gait(2.0, -2.0, 0.5, 8.0, seq=1)).accepted
    assert rig.one(hp.build_gait(2.0, 2.0, 0.95, 1.0, seq=2)).accepted


def test_state_rules_and_value_range(rig: Rig) -> None:
    fw = rig.emu.firmware
    assert rig.one(hp.build_mode(ModeRequest.RUN, seq=1)).result == RC.WRONG_STATE  # RUN from IDLE
    assert rig.one(hp.build_mode(9, seq=2, strict=False)).result == RC.VALUE_OUT_OF_RANGE
    assert (
        rig.one(hp.build_config_pd(1.0, 0.0, 0.0, seq=1, strict=False)).result
        == RC.CONFIG_OUT_OF_RANGE
    )
    assert (
        rig.one(hp.build_config_limits(10.0, 0.5, 0.5, 12.0, seq=1)).result
        == RC.CONFIG_OUT_OF_RANGE
    )  # stand > max
    assert (
        rig.one(hp.build_config_comm(0, 250, seq=1, strict=False)).result == RC.CONFIG_OUT_OF_RANGE
    )
    kp = fw.config(0).kp
    rig.one(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1))
    rig.one(hp.build_mode(ModeRequest.STAND, seq=3))
    rig.one(hp.build_mode(ModeRequest.RUN, seq=4))
    rig.run_until(lambda: rig.state == State.RUN, 4000)
    rig.run_until(lambda: rig.emu.firmware.phase_q32[0] >= 1 << 30, 400)
    a = rig.one(hp.build_config_pd(kp + 1, 0.1, 1.0, seq=2))  # CONFIG in RUN
    assert a.result == RC.WRONG_STATE and fw.config(0).kp == kp
    assert rig.one(hp.build_mode(ModeRequest.STAND, seq=5)).accepted  # RUN -> STOPPING
    assert rig.state == State.STOPPING


def test_unknown_command_and_board_frames(rig: Rig) -> None:
    for unknown in (17, 127):  # the unassigned types (15 is ADAPT_CMD, 16 LOAD_TELEM)
        a = rig.raw(P.make_id(unknown, 1), bytes([0, 0, 0, 0, 0, 0, 33, 0]))
        assert [(x.msg_type, x.seq, x.result) for x in a] == [(unknown, 33, RC.UNKNOWN_COMMAND)]
    conflicts = rig.emu.stack.counters(0)["IdConflicts"]
    board_types = (9, P.BOARD_INFO.msg_type, P.LOAD_TELEM.msg_type)
    for board_type in board_types:  # board-to-host frames are not commands
        assert rig.raw(P.make_id(board_type, 1), bytes(8)) == []
    assert rig.emu.stack.counters(0)["IdConflicts"] == conflicts + len(board_types)


def _info(rig: Rig, *pages: str) -> list[hp.Record]:
    rig.drain()
    rig.host.send(hp.build_query(*pages))
    rig.emu.step(2)
    recs = [hp.parse(m) for m in rig.drain()]
    return [r for r in recs if isinstance(r, hp.DeviceInfo | hp.Sequences | hp.ConfigPage | hp.Ack)]


def test_board_query_answers_device_info_sequences_and_config(rig: Rig) -> None:
    import firmware

    dev, seqs = _info(rig, "DEVICE_INFO", "SEQUENCES")
    assert isinstance(dev, hp.DeviceInfo) and dev.firmware_version == firmware.FIRMWARE_VERSION
    assert (dev.dbc_version, dev.tick_hz) == (4, 1000)
    assert isinstance(seqs, hp.Sequences) and not seqs.has_gait
    assert set(seqs.last.values()) == {None}  # nothing accepted since boot
    assert rig.one(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=42)).accepted
    assert rig.one(hp.build_config_pd(12.0, 0.05, 0.9, seq=7)).accepted
    (seqs,) = _info(rig, "SEQUENCES")
    assert isinstance(seqs, hp.Sequences) and seqs.has_gait
    assert seqs.last[P.GAIT_CMD.msg_type] == 42 and seqs.next_seq(P.GAIT_CMD.msg_type) == 43
    assert seqs.last[P.CONFIG_PD.msg_type] == 7 and seqs.last[P.MODE_CMD.msg_type] is None
    pages = _info(rig, "CONFIG_PD", "CONFIG_LIMITS", "CONFIG_COMM")
    values = {k: v for p in pages if isinstance(p, hp.ConfigPage) for k, v in p.values.items()}
    assert values == {
        "kp": 12.0, "kd": 0.05, "max_duty": 0.9, "max_leg_speed": 30.0, "stall_error_rad": 0.5,
        "stall_time_s": 0.5, "stand_speed": 2.0, "telemetry_hz": 100,
        "watchdog_timeout_ms": 250, "watchdog_stop_s": 2.0,
    }  # fmt: skip
    assert rig.emu.stack.counters(0)["CmdRejected"] == 0  # queries are never rejections
    # malformed queries are answered and counted
    (bad,) = rig.raw(P.BOARD_QUERY.frame_id, b"\x00")
    assert (bad.msg_type, bad.result) == (P.BOARD_QUERY.msg_type, RC.VALUE_OUT_OF_RANGE)
    assert rig.raw(P.BOARD_QUERY.frame_id, b"\x01\x00")[0].result == RC.BAD_DLC


def test_a_retransmitted_command_is_acknowledged_again_and_applied_once(rig: Rig) -> None:
    gait = hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=5)
    assert rig.one(gait).accepted
    again = rig.one(gait)  # the host lost the first CMD_ACK and sends the same frame
    assert (again.result, again.seq, again.last_accepted_seq) == (RC.ACCEPTED, 5, 5)
    assert rig.one(hp.build_mode(ModeRequest.STAND, seq=1)).accepted
    stand_again = rig.one(hp.build_mode(ModeRequest.STAND, seq=1))
    assert stand_again.accepted and rig.state == State.STAND  # not a second transition
    other = rig.one(hp.build_gait(1.0, -0.5, 0.45, 8.0, seq=5))  # same counter, new content
    assert other.result == RC.BAD_SEQUENCE
    assert rig.emu.stack.counters(0)["CmdRejected"] == 1


def test_acks_carry_state_sequence_memory_and_the_tick(rig: Rig) -> None:
    first = rig.one(hp.build_mode(ModeRequest.RUN, seq=9))  # RUN from IDLE, nothing accepted
    assert (first.result, first.state, first.seq_valid) == (RC.WRONG_STATE, State.IDLE, False)
    assert first.next_seq == 1 and not first.run_pending
    before = int(rig.emu.firmware.tick_count[0])
    fast = rig.one(hp.build_gait(0.0, 0.0, 0.95, 20.0, seq=1))
    # the limit is no longer on the bus (AckTickLo took its bits): the client reads it
    assert (fast.result, fast.max_leg_speed) == (RC.LEG_SPEED_TOO_HIGH, None)
    # the ack names the tick from which it took effect: after this rig's step began
    assert fast.tick_lo is not None and before < fast.tick_lo <= before + 2
    gait = rig.seal(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1))
    ok = rig.one(gait)
    assert ok.accepted and ok.seq_valid and ok.next_seq == 2
    assert ok.crc == gait.data[7]  # the ack names the frame it answers (AckedCrc)
    pd = rig.one(hp.build_config_pd(12.0, 0.05, 0.0, seq=1, strict=False))
    assert (pd.result, pd.signal) == (RC.CONFIG_OUT_OF_RANGE, "MaxDuty")
    limits = rig.one(hp.build_config_limits(5.0, 0.5, 0.5, 6.0, seq=1))  # stand > max
    assert (limits.result, limits.signal) == (RC.CONFIG_OUT_OF_RANGE, "StandSpeed")
    slow = rig.one(hp.build_config_limits(5.0, 0.5, 0.5, 2.0, seq=1))  # the gait needs more
    assert slow.result == RC.LEG_SPEED_TOO_HIGH


def test_frames_for_other_nodes_are_ignored(rig: Rig) -> None:
    fw = rig.emu.firmware
    before = rig.emu.controllers[0].rx_accepted
    assert rig.send(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1, node_id=2)) == []
    assert rig.send(hp.build_estop(1, node_id=3)) == []
    ext = can.Message(arbitration_id=0x021, data=bytes(8), is_extended_id=True)
    assert rig.send(ext) == []
    assert rig.emu.controllers[0].rx_accepted == before
    assert fw.active_gait(0) is None and rig.state == State.IDLE


def test_broadcast_estop_stops_every_node() -> None:
    ch = f"canstack-{next(_channels)}"
    with Emulator(n_robots=2, node_ids=[4, 9], channel=ch) as emu:
        host = can.Bus(interface="virtual", channel=ch)
        try:
            r = Rig(emu, host)
            emu.step(1)
            acks = r.send(hp.build_estop(seq=5, node_id=0))
            assert sorted((a.node_id, a.seq, a.result) for a in acks) == [
                (4, 5, RC.ACCEPTED),
                (9, 5, RC.ACCEPTED),
            ]
            assert list(emu.firmware.state) == [State.FAULT, State.FAULT]
            # node-addressed commands reach only their node
            acks = r.send(hp.build_mode(ModeRequest.IDLE, seq=1, node_id=9))
            assert [a.node_id for a in acks] == [9]
            assert list(emu.firmware.state) == [State.FAULT, State.IDLE]
        finally:
            host.shutdown()


# ---- watchdog -----------------------------------------------------------------------------------
def _last_heartbeat_then(rig: Rig, state: State, max_ticks: int) -> int:
    rig.host.send(hp.build_heartbeat(1))
    rig.emu.step(1)
    for t in range(1, max_ticks):
        rig.emu.step(1)
        if rig.state == state:
            return t
    raise AssertionError(f"never reached {state.name}")


def test_watchdog_in_stand_faults_after_the_timeout(rig: Rig) -> None:
    fw = rig.emu.firmware
    rig.one(hp.build_mode(ModeRequest.STAND, seq=1))
    for t in range(600):  # fed: no fault
        if t % 50 == 0:
            rig.host.send(hp.build_heartbeat(t))
        rig.emu.step(1)
    assert rig.state == State.STAND
    ticks = _last_heartbeat_then(rig, State.FAULT, 400)
    assert 248 <= ticks <= 252  # 250 ms at 1 kHz
    assert int(fw.faults[0]) == Fault.WATCHDOG and not fw.pwm_q15.any()
    rig.emu.step(100)
    assert rig.state == State.FAULT  # latched
    assert rig.one(hp.build_mode(ModeRequest.STAND, seq=2)).result == RC.WRONG_STATE
    assert rig.one(hp.build_mode(ModeRequest.IDLE, seq=3)).accepted and int(fw.faults[0]) == 0


def test_watchdog_in_run_is_a_controlled_stop(rig: Rig) -> None:
    fw = rig.emu.firmware
    rig.one(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1))
    rig.one(hp.build_mode(ModeRequest.STAND, seq=1))
    rig.one(hp.build_mode(ModeRequest.RUN, seq=2))
    rig.run_until(lambda: rig.state == State.RUN, 4000)
    ticks = _last_heartbeat_then(rig, State.STOPPING, 400)
    assert 248 <= ticks <= 252
    assert int(fw.faults[0]) & Fault.WATCHDOG and fw.pwm_q15.any()  # still driving to the posture
    period_ticks = round(2 * 3.141592653589793 / 8.0 * 1000)
    for _ in range(period_ticks + 50):
        rig.emu.step(1)
        if rig.state == State.FAULT:
            break
    assert rig.state == State.FAULT and not fw.pwm_q15.any()


def test_watchdog_can_be_disabled(rig: Rig) -> None:
    assert rig.one(hp.build_config_comm(100, 0, seq=1)).accepted
    rig.one(hp.build_mode(ModeRequest.STAND, seq=1))
    rig.emu.step(1000)
    assert rig.state == State.STAND


# ---- TX queue, bit rate, RX overflow -------------------------------------------------------------
def _frame(name: str, data: bytes = bytes(8)) -> Frame:
    return Frame(P.LAYOUTS[name].frame_id, data[: P.LAYOUTS[name].dlc])


def test_tx_queue_drops_telemetry_first_never_acks_or_status() -> None:
    q = TxQueue(depth=8, status_reserve=3)
    for i in range(8):
        assert q.push(_frame("MOTOR_TELEM", bytes([i]) * 8))
    assert q.push(_frame("CLOCK_TELEM")) and q.dropped == 1  # the oldest telemetry makes room
    dropped = q.dropped
    acks = 0
    while q.room_for_ack():
        q.push(_frame("CMD_ACK", bytes([acks]) * 4))
        acks += 1
    assert acks == 5  # depth - status_reserve
    for name in ("STATUS", "STATUS_COUNTERS", "GAIT_STATUS"):
        q.push(_frame(name))
    q.push(_frame("STATUS", bytes([1]) * 8))  # coalesces with the queued STATUS
    assert len(q) == 8 and q.dropped == dropped + 8  # every telemetry frame evicted
    order = [q.pop() for _ in range(8)]
    assert [msg_type_of(f.can_id) for f in order] == [8] * 5 + [9, 10, 11]  # lowest id first
    assert [f.data[0] for f in order[:5]] == [0, 1, 2, 3, 4]  # FIFO within an id
    assert order[5].data[0] == 1  # the newer STATUS
    assert q.pop() is None


def test_mailboxes_send_lowest_id_first_within_the_bit_budget() -> None:
    c = CanController(1)
    seg = BusSegment([c], bitrate=125_000, tick_us=1000, tx_queue_depth=16)  # 125 bits/tick
    q = seg.queue(0)
    for name in ("MOTOR_TELEM", "CLOCK_TELEM", "STATUS", "CMD_ACK"):
        q.push(_frame(name))
    sent: list[Frame] = []
    for _ in range(10):
        sent += seg.transmit_tick()
    ids = [f.can_id for f in sent]
    assert ids[0] == 0x081 and ids[1] == 0x091  # the ack and the status beat telemetry
    assert sorted(ids) == sorted({0x081, 0x091, 0x0C1, 0x0D1})
    bits = sum(frame_bits_worst(len(f.data)) for f in sent)
    assert bits <= 10 * 125  # never more than the bit rate allows
    assert frame_bits_worst(8) == 135 and frame_bits_worst(0) == 55


def test_overloaded_bus_drops_telemetry_but_acks_and_status_arrive() -> None:
    ch = f"canstack-{next(_channels)}"
    with Emulator(channel=ch, bitrate=50_000) as emu:  # 50 bits/tick: ~1 frame per 3 ticks
        host = can.Bus(interface="virtual", channel=ch)
        try:
            r = Rig(emu, host)
            emu.step(1)
            host.send(r.seal(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1)))
            emu.step(1000)
            recs = [hp.parse(m) for m in r.drain()]
            assert any(isinstance(x, hp.Ack) and x.accepted for x in recs)
            assert sum(isinstance(x, hp.Status) for x in recs) >= 9
            assert emu.stack.counters(0)["TxDropped"] > 0
            assert emu.segment.bits_sent <= 50 * 1001
        finally:
            host.shutdown()


def test_rx_overflow_is_counted_and_reported() -> None:
    """At 1 Mbit/s about 15 one-byte frames arrive per 1 ms tick: a 4-frame FIFO overflows."""
    ch = f"canstack-{next(_channels)}"
    with Emulator(channel=ch, rx_fifo_depth=4) as emu:
        host = can.Bus(interface="virtual", channel=ch)
        try:
            rig = Rig(emu, host)
            emu.step(1)
            for i in range(26):
                host.send(hp.build_heartbeat(i))
            emu.step(100)
            counters = [r for r in map(hp.parse, rig.drain()) if isinstance(r, hp.Counters)]
            c = emu.stack.counters(0)
            assert c["RxOverflows"] > 0 and c["RxFrames"] + c["RxOverflows"] == 26
            assert counters[-1].rx_overflows == c["RxOverflows"]
            assert counters[-1].rx_frames == c["RxFrames"]
        finally:
            host.shutdown()


def test_acceptance_filter() -> None:
    c = CanController(3, rx_fifo_depth=2)
    assert c.deliver(Frame(0x023, b"x")) and c.deliver(Frame(0x010, b""))  # broadcast
    assert not c.deliver(Frame(0x024, b""))
    assert not c.deliver(Frame(0x023, b"", extended=True))
    assert not c.deliver(Frame(0x023, b"", remote=True))
    assert not c.deliver(Frame(0x013, b""))  # FIFO 0 full
    assert c.deliver(Frame(0x000, b""))  # ESTOP_ALL: FIFO 1, read first
    assert (c.rx_accepted, c.rx_overflows) == (4, 1)
    assert c.read() == Frame(0x000, b"")
    assert c.read() == Frame(0x023, b"x")
    with pytest.raises(ValueError, match=r"\[1, 15\]"):
        CanController(0)


def test_sequence_window() -> None:
    assert seq_is_fresh(None, 0)
    assert seq_is_fresh(250, 3) and seq_is_fresh(5, 132)
    assert not seq_is_fresh(5, 5) and not seq_is_fresh(5, 133) and not seq_is_fresh(5, 4)


def test_config_out_of_dbc_range_and_tick_rate(rig: Rig) -> None:
    # MaxDuty 1.023 fits the 10-bit field but exceeds the DBC maximum
    assert (
        rig.one(hp.build_config_pd(1.0, 0.0, 1.023, seq=1, strict=False)).result
        == RC.CONFIG_OUT_OF_RANGE
    )
    assert FirmwareConfig().telemetry_hz == 100


def test_gait_status_uses_the_accepted_raws_without_building_a_gait(
    rig: Rig, monkeypatch: pytest.MonkeyPatch
) -> None:
    fw = rig.emu.firmware

    def no_float_gait(robot: int) -> None:
        raise AssertionError("GAIT_STATUS built a float Gait")

    monkeypatch.setattr(fw, "active_gait", no_float_gait)
    rig.emu.step(150)  # no gait yet: zeros, seq 0
    gs = [r for r in map(hp.parse, rig.drain()) if isinstance(r, hp.GaitStatus)]
    assert gs and (gs[-1].theta_s, gs[-1].omega, gs[-1].seq) == (0.0, 0.0, 0)
    # two gaits within one status period: the later (active) one is reported, exactly
    assert rig.one(hp.build_gait(0.85, 0.13, 0.56, 8.0, seq=4)).accepted
    assert rig.one(hp.build_gait(1.1, -0.5, 0.45, 7.37, seq=5)).accepted
    rig.emu.step(300)
    gs = [r for r in map(hp.parse, rig.drain()) if isinstance(r, hp.GaitStatus)]
    assert len(gs) == 3
    assert all(
        (g.theta_s, g.theta_0, g.d_c, g.omega, g.seq) == (1.1, -0.5, 0.45, 7.37, 5) for g in gs
    )
    # the raws travel with the staged gait (Staged.raws -> FirmwareState.gait_raws)
    assert rig.emu.firmware.fw.gait_raws[0].tolist() == [1100, -500, 450, 737]


def test_gait_status_of_a_gait_staged_through_the_firmware_api(rig: Rig) -> None:
    from firmware.config import Gait

    fw = rig.emu.firmware
    assert fw.stage_gait(0, Gait(1.5, -0.5, 0.55, 6.0), seq=9) == RC.ACCEPTED
    rig.emu.step(200)
    gs = [r for r in map(hp.parse, rig.drain()) if isinstance(r, hp.GaitStatus)][-1]
    assert (gs.theta_s, gs.theta_0, gs.d_c, gs.omega, gs.seq) == (1.5, -0.5, 0.55, 6.0, 9)


def test_host_default_watchdog_stop_is_the_firmwares() -> None:
    from firmware.config import FirmwareConfig

    assert hp.DEFAULT_WATCHDOG_STOP_S == FirmwareConfig().watchdog_stop_s


def test_a_damaged_mode_cmd_whose_crc_is_right_for_the_nonce_by_chance_still_joins_the_session(
    rig: Rig,
) -> None:
    """seal() must set a MODE_CMD's ModeSession even when its damaged CRC happens to be the
    right CRC for the nonce over the unjoined frame (1 in 256): else the frame went out naming
    session 0 and the board answered BAD_SESSION where the fuzz harness expected BAD_CRC."""
    session = rig.emu.session()
    built = hp.build_mode(ModeRequest.IDLE, seq=7, node_id=1)
    data = bytearray(built.data)
    data[7] = hp.command_crc(session, data)  # the chance case: "right" for the nonce
    assert data[7] != hp.command_crc(0, data)  # and wrong for a host that never joined
    damaged = can.Message(
        arbitration_id=built.arbitration_id, data=bytes(data), is_extended_id=False
    )
    sealed = hp.seal(damaged, session)
    assert int.from_bytes(sealed.data[1:5], "little") == session
    assert sealed.data[7] != hp.command_crc(session, sealed.data)  # as wrong as it was
    rig.drain()
    rig.host.send(sealed)  # as sealed (rig.send would seal it again)
    rig.emu.step(2)
    acks = [r for r in map(hp.parse, rig.drain()) if isinstance(r, hp.Ack)]
    assert [a.result for a in acks] == [ResultCode.BAD_CRC]
