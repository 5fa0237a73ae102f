"""SandbotClient against a real-time emulator on the virtual bus (in-process, two threads)."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator

import can
import pytest

from firmware.config import PRESETS
from firmware.states import Fault, ModeRequest, ResultCode, State
from host_tools.client import frames as hp
from host_tools.client.sandbot_client import (
    CommandRejected,
    CommandTimeout,
    NotReady,
    SandbotClient,
    SandbotError,
)
from host_tools.testing import SandbotBench, sandbot_bench


class Running:
    """The plugin's bench (a real-time board on its own virtual channel), and the buses a
    test opens on it, shut down with it."""

    def __init__(self, bench: SandbotBench) -> None:
        self.bench = bench
        self.emu = bench.emulator
        self.channel = bench.channel
        self.buses: list[can.BusABC] = []

    def bus(self) -> can.BusABC:
        b = self.bench.bus()
        self.buses.append(b)
        return b


@pytest.fixture
def running() -> Iterator[Running]:
    with sandbot_bench() as bench:
        r = Running(bench)
        try:
            yield r
        finally:
            for b in r.buses:
                b.shutdown()


def test_commands_return_the_matching_ack(running: Running) -> None:
    with SandbotClient(running.bus()) as c:
        a = c.set_gait(PRESETS["sgk"])
        assert (a.node_id, a.msg_type, a.seq, a.result) == (
            1,
            hp.MSG_TYPE["GAIT_CMD"],
            1,
            ResultCode.ACCEPTED,
        )
        b = c.set_gait(0.85, 0.13, 0.56, 8.0)
        assert (b.msg_type, b.seq) == (hp.MSG_TYPE["GAIT_CMD"], 2)
        m = c.set_mode(ModeRequest.STAND)
        assert (m.msg_type, m.seq) == (hp.MSG_TYPE["MODE_CMD"], 1)
        assert c.wait_state(State.STAND).active_gait_seq == 2
        gs = c.wait_status() and c.gait_status
        assert gs is not None and (gs.theta_s, gs.seq) == (0.85, 2)


def test_rejections_raise_with_the_reason(running: Running) -> None:
    with SandbotClient(running.bus()) as c:
        with pytest.raises(CommandRejected, match="WRONG_STATE") as info:
            c.set_mode(ModeRequest.RUN)  # RUN from IDLE
        assert info.value.reason == ResultCode.WRONG_STATE and info.value.ack.seq == 1
        with pytest.raises(CommandRejected, match="LEG_SPEED_TOO_HIGH"):
            c.set_gait(0.0, 0.0, 0.95, 20.0)
        with pytest.raises(hp.ProtocolError, match=r"\[0, 2\] rad"):
            c.set_gait(2.5, 0.0, 0.5, 8.0)  # refused before sending
        assert c.set_gait(PRESETS["hgk"]).accepted  # the counter moved on after rejections


def test_a_second_host_session_resyncs_its_counters(running: Running) -> None:
    with SandbotClient(running.bus()) as c1:
        c1.set_gait(PRESETS["sgk"])
        c1.set_gait(PRESETS["hgk"])
    with SandbotClient(running.bus()) as c2:
        a = c2.set_gait(PRESETS["opt"])  # read from the board before sending: 3
        assert a.seq == 3 and a.accepted and c2.last_attempts == 1
        assert c2.set_gait(PRESETS["sgk"]).seq == 4
    with SandbotClient(running.bus(), resync=False) as c3:
        with pytest.raises(CommandRejected, match="BAD_SEQUENCE"):
            c3.set_gait(PRESETS["sgk"])


def test_timeout_when_no_board_answers(running: Running) -> None:
    with SandbotClient(running.bus(), node_id=5, ack_timeout_s=0.1, heartbeat=False) as c:
        with pytest.raises(CommandTimeout, match=r"node 5 within 0.1 s"):
            c.set_gait(PRESETS["sgk"])
        assert c.acks_received == 0 and c.status is None  # node 1's frames are not node 5's


def test_start_stop_estop_clear_and_heartbeat(running: Running) -> None:
    with SandbotClient(running.bus()) as c:
        c.set_gait(PRESETS["sgk"])
        c.start()
        t_run = c.wait_state(State.RUN, timeout=3.0).tick
        # 600 firmware ticks (well past the 250 ms watchdog): the heartbeat keeps it fed
        st = c.wait_status(lambda s: s.tick >= t_run + 600, timeout=5.0)
        assert st.state == State.RUN and st.faults == Fault.NONE
        c.set_mode(ModeRequest.STAND)  # stop, then stand
        c.wait_state(State.STAND, timeout=3.0)
        a = c.estop()
        assert a.msg_type == 0 and a.accepted
        assert c.wait_state(State.FAULT).faults & Fault.ESTOP
        c.clear()
        assert c.wait_state(State.IDLE).faults == Fault.NONE


def test_start_from_a_fresh_client_on_a_standing_board(running: Running) -> None:
    with SandbotClient(running.bus()) as c1:
        c1.set_gait(PRESETS["sgk"])
        c1.set_mode(ModeRequest.STAND)
        c1.wait_state(State.STAND)
        with SandbotClient(running.bus()) as c2:  # a new session: has heard nothing yet
            assert c2.status is None
            a = c2.start()
            assert a.accepted and a.msg_type == hp.MSG_TYPE["MODE_CMD"]
            assert c2.wait_state(State.RUN, timeout=3.0).state == State.RUN


def test_start_on_a_standing_board_sends_run_only(running: Running) -> None:
    with SandbotClient(running.bus()) as c1:
        c1.set_gait(PRESETS["sgk"])
        c1.set_mode(ModeRequest.STAND)
        with SandbotClient(running.bus()) as c2:
            assert c2.start().accepted
            assert c2.wait_state(State.RUN, timeout=3.0).state == State.RUN
    assert running.emu.stack.counters(0)["CmdRejected"] == 0  # no moot STAND was sent


def _rejected(running: Running) -> int:
    return running.emu.stack.counters(0)["CmdRejected"]


def test_start_without_a_gait_refuses_before_sending_anything(running: Running) -> None:
    with SandbotClient(running.bus()) as c:
        with pytest.raises(NotReady, match="sandbot gait set") as info:
            c.start()
        assert isinstance(info.value, SandbotError) and isinstance(info.value, RuntimeError)
        c.wait_status()
        assert c.status is not None and c.status.state == State.IDLE
    assert _rejected(running) == 0


def test_new_sessions_never_learn_counters_from_a_rejection(running: Running) -> None:
    for _ in range(4):  # four CLI processes, one after another
        with SandbotClient(running.bus()) as c:
            assert c.set_gait(PRESETS["sgk"]).accepted and c.last_attempts == 1
            assert c.configure_comm(100, 250).accepted and c.last_attempts == 1
    assert _rejected(running) == 0


def test_a_long_run_of_rejections_never_wedges_the_client(running: Running) -> None:
    with SandbotClient(running.bus()) as c:
        for _ in range(300):  # more than the 127-counter window
            with pytest.raises(CommandRejected, match="LEG_SPEED_TOO_HIGH"):
                c.set_gait(0.0, 0.0, 0.95, 20.0)
        assert c.set_gait(PRESETS["hgk"]).accepted and c.last_attempts == 1
    assert _rejected(running) == 300  # the real rejections, nothing else


def test_rejections_carry_the_state_the_limit_and_the_next_step(running: Running) -> None:
    with SandbotClient(running.bus()) as c:
        with pytest.raises(CommandRejected) as fast:
            c.set_gait(0.0, 0.0, 0.95, 20.0)
        assert fast.value.limit == 30.0 and "max_leg_speed 30 rad/s" in str(fast.value)
        assert fast.value.state == State.IDLE and "in IDLE" in str(fast.value)
        c.estop()
        c.wait_state(State.FAULT)
        with pytest.raises(CommandRejected, match="run `sandbot clear` first") as fault:
            c.set_gait(PRESETS["sgk"])
        assert (fault.value.reason, fault.value.state) == (ResultCode.WRONG_STATE, State.FAULT)
        assert isinstance(fault.value, SandbotError) and isinstance(fault.value, RuntimeError)
        c.clear()
        with pytest.raises(CommandRejected, match="no gait accepted yet"):
            c.set_mode(ModeRequest.STAND)
            c.set_mode(ModeRequest.RUN)
        with pytest.raises(CommandRejected, match=r"max_duty must be in \[0.001, 1\]"):
            c._command(  # a value the builder would refuse, sent anyway
                "CONFIG_PD",
                lambda seq, ses: hp.build_config_pd(1.0, 0.0, 0.0, seq, strict=False, session=ses),
            )


def test_acks_return_the_quantised_values_the_board_holds(running: Running) -> None:
    with SandbotClient(running.bus()) as c:
        ack = c.set_gait(1.23456, -0.4321, 0.45049, 8.0049)
        assert ack.values == {"theta_s": 1.235, "theta_0": -0.432, "d_c": 0.45, "omega": 8.0}
        assert c.configure_pd(12.3456, 0.05, 0.9).values["kp"] == 12.346


def test_device_info_and_configuration_readback(running: Running) -> None:
    import firmware

    with SandbotClient(running.bus()) as c:
        info = c.read_device_info()
        assert (info.firmware_version, info.dbc_version, info.tick_hz) == (
            firmware.FIRMWARE_VERSION, 4, 1000,  # sandbot-4: ADAPT_CMD, LOAD_TELEM
        )  # fmt: skip
        c.configure_limits(25.0, 0.4, 0.3, 1.5)
        c.wait_status()
        cfg = c.read_config()
        assert (cfg["max_leg_speed"], cfg["stall_error_rad"], cfg["stand_speed"]) == (
            25.0,
            0.4,
            1.5,
        )
        assert cfg["watchdog_timeout_ms"] == 250 and cfg["kp"] == 10.0


def test_without_heartbeat_the_watchdog_stops_the_robot(running: Running) -> None:
    with SandbotClient(running.bus(), heartbeat=False) as c:
        c.set_gait(PRESETS["sgk"])
        c.set_mode(ModeRequest.STAND)
        st = c.wait_state(State.FAULT, timeout=3.0)
        assert st.faults == Fault.WATCHDOG


def test_telemetry_stream_has_firmware_timestamps(running: Running) -> None:
    with SandbotClient(running.bus()) as c:
        c.set_gait(PRESETS["sgk"])
        c.start()
        c.telemetry.drain()
        samples = list(itertools.islice(c.telemetry.iter(timeout=2.0), 300))
        motors = [s for s in samples if isinstance(s.record, hp.MotorSample)]
        assert {s.record.motor for s in motors} == set(range(6))
        ticks = [s.tick for s in samples]
        assert ticks == sorted(ticks) and ticks[-1] - ticks[0] >= 300
        assert all(s.time_s == pytest.approx(s.tick / 1000) for s in samples)
        st = c.status
        assert st is not None and abs(ticks[-1] - st.tick) < 1000
        assert any(abs(s.record.velocity_rad_s) > 1.0 for s in motors)


def test_configure_groups(running: Running) -> None:
    with SandbotClient(running.bus()) as c:
        with pytest.raises(TypeError, match="kd, max_duty"):
            c.configure(kp=5.0)
        with pytest.raises(TypeError, match="unknown"):
            c.configure(kq=5.0)
        acks = c.configure(kp=5.0, kd=0.1, max_duty=0.8, telemetry_hz=50, watchdog_timeout_ms=400)
        assert [a.msg_type for a in acks] == [hp.MSG_TYPE["CONFIG_PD"], hp.MSG_TYPE["CONFIG_COMM"]]
        c.wait_status()  # sent after a tick that began after the acks: the config is in
        cfg = running.emu.firmware.config(0)
        assert (cfg.kp, cfg.kd, cfg.max_duty, cfg.telemetry_hz, cfg.watchdog_timeout_ms) == (
            5.0,
            0.1,
            0.8,
            50,
            400,
        )
        assert len(c.configure(running.emu.firmware.config(0))) == 3


def test_close_is_clean_and_idempotent(running: Running) -> None:
    c = SandbotClient(running.bus())
    c.close()
    c.close()
    with pytest.raises(RuntimeError, match="closed"):
        c.set_mode(ModeRequest.STAND)


def test_the_leak_fixture_fails_tests_that_leak(pytester: pytest.Pytester) -> None:
    from pathlib import Path

    pytester.makeconftest(Path(__file__).with_name("conftest.py").read_text())
    pytester.makepyfile(
        """
        import threading, can

        def test_leaks_a_bus():
            can.Bus(interface="virtual", channel="leak-test")

        def test_leaks_a_thread():
            threading.Thread(target=threading.Event().wait, args=(3,), daemon=True).start()

        def test_clean():
            with can.Bus(interface="virtual", channel="ok") as bus:
                bus.send(can.Message(arbitration_id=1))
        """
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=3, errors=2)  # the fixture fails the two leaky tests
    result.stdout.fnmatch_lines(["*leaked open buses*", "*leaked threads*"])


def test_rejected_commands_consume_no_board_counter_and_never_share_one(
    running: Running,
) -> None:
    with SandbotClient(running.bus()) as c:
        assert c.set_gait(PRESETS["sgk"]).seq == 1
        seqs = []
        for _ in range(2):
            with pytest.raises(CommandRejected) as info:
                c.set_gait(0.0, 0.0, 0.95, 20.0)
            assert info.value.ack.last_accepted_seq == 1  # the board's counter stays
            seqs.append(info.value.ack.seq)
        ok = c.set_gait(PRESETS["hgk"])
        # each rejected command had its own counter, so a late CMD_ACK of one cannot be
        # taken for the answer to the next
        assert seqs == [2, 3] and ok.seq == 4 and ok.accepted and c.last_attempts == 1


class _HeldBus(can.BusABC):
    """A virtual bus whose frames this client reads only once :attr:`release` is set: a
    receive thread behind (under load), with frames already queued for it."""

    def __init__(self, channel: str) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel)
        self.release = threading.Event()
        self.release.set()
        self.read = 0
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self.release.wait(timeout):
            return None, False
        msg = self._inner.recv(timeout)
        self.read += msg is not None
        return msg, False

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


MT = hp.MSG_TYPE


def _sequences_frame(last_mode_seq: int) -> can.Message:
    from firmware.board_info import PAGE_SEQUENCES, page_frame
    from firmware.config import FirmwareConfig

    data = page_frame(PAGE_SEQUENCES, FirmwareConfig(), {MT["MODE_CMD"]: last_mode_seq}, False, 2)
    return can.Message(arbitration_id=hp.frame_id("BOARD_INFO", 1), data=data, is_extended_id=False)


def _session_frame(nonce: int = 0x5EED) -> can.Message:
    from firmware.board_info import PAGE_SESSION, Session, page_frame
    from firmware.config import FirmwareConfig

    data = page_frame(PAGE_SESSION, FirmwareConfig(), {}, False, 2, Session(nonce, 0))
    return can.Message(arbitration_id=hp.frame_id("BOARD_INFO", 1), data=data, is_extended_id=False)


def test_a_board_info_already_on_the_bus_does_not_answer_a_later_query() -> None:
    """Another host's answer (or one to this client's earlier try) still in this client's
    receive queue when it asks again is older than the question: the counters come from
    the answer the board sends after the query (before: the stale one, whose counter gave
    BAD_SEQUENCE or a 'retransmission' the board did not apply)."""
    channel = f"stale-info-{id(object())}"
    board = can.Bus(interface="virtual", channel=channel)
    held = _HeldBus(channel)
    client = SandbotClient(held, heartbeat=False, ack_timeout_s=5.0)
    try:
        # frames read as they come: the client learns the bus's clock (a bus of no known
        # kind: from the delays of what it read in the last second)
        deadline = time.monotonic() + 5
        while client._bus_clock.offset() is None and time.monotonic() < deadline:
            board.send(can.Message(arbitration_id=hp.frame_id("STATUS", 2), data=bytes(8)))
            time.sleep(0.002)
        assert client._bus_clock.offset() is not None
        held.release.clear()  # now its receive thread falls behind
        time.sleep(0.1)  # (its current wait for a frame ends)
        board.send(_sequences_frame(2))  # answered someone else: MODE's last counter was 2
        time.sleep(0.01)
        got: list[int] = []
        asker = threading.Thread(
            target=lambda: got.append(client.read_sequences().next_seq(MT["MODE_CMD"]))
        )
        asker.start()
        query = board.recv(timeout=5)
        assert query is not None and hp.msg_type_of(query.arbitration_id) == MT["BOARD_QUERY"]
        board.send(_sequences_frame(3))  # the answer to this query: MODE 3 accepted since
        board.send(_session_frame())  # (read_sequences also asks for the session)
        held.release.set()  # the receive thread catches up: the stale frame first
        asker.join(10)
        assert got == [4]
    finally:
        client.close()
        held.shutdown()
        board.shutdown()


class _OtherBus(can.BusABC):
    """A bus of no known kind (e.g. a hardware interface): its stamps say nothing by class."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def test_frames_are_compared_with_a_query_only_where_the_bus_stamps_the_host_clock() -> None:
    from host_tools.client.exchange import _BusClock, _Waiter

    def frame(ts: float) -> can.Message:
        return can.Message(arbitration_id=0x0E1, data=bytes(8), timestamp=ts)

    now = time.time()
    asked = _Waiter(now, time.monotonic())
    virtual = can.Bus(interface="virtual", channel=f"clock-{id(object())}")
    try:
        host = _BusClock(virtual)  # stamped on this machine's clock by construction
        exact = host.offset()
        assert exact == (0.0, 0.0)
        assert _BusClock.sent_before(frame(now - 0.005), exact, asked)  # 5 ms before: stale
        assert _BusClock.sent_before(frame(now - 0.0002), exact, asked)  # 0.2 ms: stale too
        assert not _BusClock.sent_before(frame(now + 0.0001), exact, asked)  # after: an answer
    finally:
        virtual.shutdown()
    # another bus: a clock set to this machine's, 3 ms behind: moved by its least delay
    unknown = _OtherBus(channel="other")
    unknown.shutdown()  # only its class is looked at
    behind = _BusClock(unknown)
    assert behind.offset() is None  # nothing read yet: nothing can be told
    for _ in range(10):
        behind.read(frame(time.time() - 0.003))
    offset = behind.offset()
    assert offset is not None and 0.003 <= offset[0] < 0.005 and offset[1] > 0
    assert not _BusClock.sent_before(frame(now - 0.0029), offset, asked)  # just after it
    assert _BusClock.sent_before(frame(now - 0.008), offset, asked)  # 5 ms before it
    # a clock counting from the interface's start, or 2 s off either way: never compared
    for ts in (12.5, now - 2.0, now + 2.0):
        other = _BusClock(unknown)
        for _ in range(10):
            other.read(frame(ts))
        assert other.offset() is None
    assert not _BusClock.sent_before(frame(0.0), exact, asked)  # an unstamped frame
    # the wall clock stepped since the query (wall and monotonic disagree): no comparison
    stepped = _Waiter(now - 10.0, time.monotonic())
    assert not _BusClock.sent_before(frame(now - 20.0), exact, stepped)
    # a bus wrapping a virtual one says that it stamps this machine's clock
    unknown.stamps_host_clock = True  # type: ignore[attr-defined]
    assert _BusClock(unknown).offset() == (0.0, 0.0)
