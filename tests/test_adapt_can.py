"""Issue 23's CAN side of the board: ADAPT_CMD (the adaptive mode's box, steps, enter and
leave), LOAD_TELEM (the load pages and the stroke events) and GAIT_STATUS's new signals.

ADAPT_CMD goes over the virtual bus to the emulator, with frames built from the DBC
(``firmware.codec``) and sealed for the board's session, and the stack's calls of the
staging API recorded as they pass. LOAD_TELEM and GAIT_STATUS are checked on the TX
kernel itself (``firmware.can_tx.can_after_tick`` on a firmware record whose fields the test
sets: the kernels that fill them are the coordinator's) and decoded with cantools, and end to
end through the emulator's compiled loop.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from fractions import Fraction
from typing import Any

import can
import cantools
import pytest

from emulator.emulator import Emulator
from firmware import can_tx as cantx
from firmware import codec as P
from firmware.adapt import ADAPT_ENABLE
from firmware.board.can_controller import Frame
from firmware.canstack import TX_LAYOUT, TX_MAPS
from firmware.config import FirmwareConfig
from firmware.core import Firmware
from firmware.fixedpoint import TORQUE
from firmware.memory import kernel_view
from firmware.states import ModeRequest, ResultCode, State
from firmware.tx_queue import TxQueue, frame_kind

RC = ResultCode
DB = cantools.database.load_file(str(P.DBC_PATH), strict=True)
_channels = itertools.count()
NODE = 1
ADAPT_ID = P.ADAPT_CMD.frame_id_for(NODE)
LOAD_ID = P.LOAD_TELEM.frame_id_for(NODE)
GAIT = {"ThetaS": 1100, "Theta0": -500, "DutyCycle": 450, "Omega": 800}  # SGK, GAIT_CMD raws
#: a page 1 that enters the mode around SGK: d_c [0.3, 0.7], steps 0.2 rad, 0.1 rad, 0.05
ENTER = {"AdaptDutyLo": 300, "AdaptDutyHi": 700, "AdaptStepThetaS": 40, "AdaptStepTheta0": 20,
         "AdaptStepDuty": 10, "AdaptEnable": 1}  # fmt: skip
LEAVE = ENTER | {"AdaptEnable": 0}
THETA_BOX = {"AdaptThetaSLo": 600, "AdaptThetaSHi": 1400, "AdaptTheta0Lo": -800,
             "AdaptTheta0Hi": 300}  # fmt: skip
FULL_BOX = [0, 2000, -2000, 2000, 50, 950]


class Board:
    """The emulator's board 1 and a host on its virtual bus, in lockstep; the stack's calls of
    ``stage_adapt_box`` / ``stage_adapt`` are recorded (``calls``) and passed on."""

    def __init__(self) -> None:
        ch = f"adapt-can-{next(_channels)}"
        self.emu = Emulator(channel=ch, firmware_config=FirmwareConfig(watchdog_timeout_ms=0))
        self.host = can.Bus(interface="virtual", channel=ch)
        self.emu.step(1)  # BOOT -> IDLE
        self.fw = self.emu.firmware
        self.calls: list[tuple[str, tuple[Any, ...], ResultCode]] = []
        for name in ("stage_adapt_box", "stage_adapt"):
            self._spy(name)
        self.seqs = itertools.count(1)

    def _spy(self, name: str) -> None:
        real = getattr(self.fw, name)

        def call(*args: Any) -> ResultCode:
            code = ResultCode(real(*args))
            self.calls.append((name, args, code))
            return code

        setattr(self.fw, name, call)

    @property
    def session(self) -> int:
        return self.emu.session(0)

    def frames(self) -> list[can.Message]:
        out = []
        while (m := self.host.recv(0)) is not None:
            out.append(m)
        return out

    def send(self, can_id: int, data: bytes, ticks: int = 2) -> list[dict[str, int]]:
        """Send one frame, run ``ticks`` ticks; the CMD_ACKs that came back (raws)."""
        self.frames()
        self.host.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        self.emu.step(ticks)
        ack_id = P.CMD_ACK.frame_id_for(NODE)
        return [
            P.unpack_named(P.CMD_ACK, m.data) for m in self.frames() if m.arbitration_id == ack_id
        ]

    def one(self, can_id: int, data: bytes) -> dict[str, int]:
        acks = self.send(can_id, data)
        assert len(acks) == 1, acks
        return acks[0]

    def sealed(self, data: bytes | bytearray, session: int | None = None) -> bytes:
        out = bytearray(data)
        out[P.CRC_BYTE] = P.command_crc(self.session if session is None else session, out)
        return bytes(out)

    def adapt_frame(self, raws: dict[str, int], seq: int, page: int | None = None) -> bytes:
        data = bytearray(P.pack_named(P.ADAPT_CMD, raws | {"AdaptSeq": seq, "AdaptCrc": 0}))
        if page is not None:  # a multiplexer value the DBC has no page for
            data[0] = (data[0] & ~3) | page
        return self.sealed(data)

    def adapt(self, raws: dict[str, int], seq: int | None = None) -> dict[str, int]:
        return self.one(ADAPT_ID, self.adapt_frame(raws, next(self.seqs) if seq is None else seq))

    def gait(self, seq: int, **raws: int) -> dict[str, int]:
        values = GAIT | raws
        data = P.pack_command(P.GAIT_CMD, [*values.values(), seq, 0], self.session)
        return self.one(P.GAIT_CMD.frame_id_for(NODE), data)

    def mode(self, request: ModeRequest, seq: int) -> dict[str, int]:
        data = P.pack_command(P.MODE_CMD, [int(request), self.session, seq, 0], self.session)
        return self.one(P.MODE_CMD.frame_id_for(NODE), data)

    @property
    def state(self) -> State:
        return State(int(self.fw.state[0]))

    def run(self) -> None:
        """A gait, STAND, RUN and the approach to the posture: the board in RUN."""
        assert self.gait(1)["Result"] == RC.ACCEPTED
        assert self.mode(ModeRequest.STAND, 1)["Result"] == RC.ACCEPTED
        assert self.mode(ModeRequest.RUN, 2)["Result"] == RC.ACCEPTED
        for _ in range(40):
            if self.state == State.RUN:
                return
            self.emu.step(100)
        raise AssertionError("RUN not reached")

    def nothing_staged(self) -> bool:
        st = self.fw.staged
        return not st.adapt_box[0] and st.adapt_req[0] == 0

    def close(self) -> None:
        self.host.shutdown()
        self.emu.close()


@pytest.fixture
def board() -> Iterator[Board]:
    b = Board()
    yield b
    b.close()


def _refused(ack: dict[str, int], code: ResultCode, signal: str | None) -> bool:
    start = None if signal is None else P.ADAPT_CMD.signal(signal).start
    got = ack["AckSignalStart"] if ack["AckSignalValid"] else None
    return (ack["AckedMsgType"], ack["Result"], got) == (15, code, start)


# ---- ADAPT_CMD ---------------------------------------------------------------------------------
def test_page_0_sets_the_theta_bounds_with_the_duty_bounds_in_force(board: Board) -> None:
    ack = board.adapt(THETA_BOX, seq=3)
    assert (ack["AckedMsgType"], ack["AckedSeq"], ack["Result"]) == (15, 3, RC.ACCEPTED)
    assert (ack["LastAcceptedSeq"], ack["AckSeqValid"], ack["AckState"]) == (3, 1, State.IDLE)
    (name, args, code), = board.calls  # fmt: skip
    assert name == "stage_adapt_box" and code == RC.ACCEPTED
    assert args == (0, (0.6, 1.4), (-0.8, 0.3), (0.05, 0.95))  # d_c: the bounds in force
    assert list(board.fw.adapt_box(0)) == [600, 1400, -800, 300, 50, 950]


@pytest.mark.parametrize("page", [2, 3])
def test_a_page_the_dbc_has_not_is_value_out_of_range(board: Board, page: int) -> None:
    ack = board.one(ADAPT_ID, board.adapt_frame(THETA_BOX, 1, page=page))
    assert _refused(ack, RC.VALUE_OUT_OF_RANGE, "AdaptPage")
    assert board.calls == [] and board.nothing_staged()


@pytest.mark.parametrize(
    ("raws", "code", "signal"),
    [
        (THETA_BOX | {"AdaptThetaSLo": 1500}, RC.THETA_S_OUT_OF_RANGE, "AdaptThetaSLo"),  # lo > hi
        (THETA_BOX | {"AdaptThetaSHi": 2001}, RC.THETA_S_OUT_OF_RANGE, "AdaptThetaSHi"),
        (THETA_BOX | {"AdaptTheta0Lo": -2001}, RC.THETA_0_OUT_OF_RANGE, "AdaptTheta0Lo"),
        (THETA_BOX | {"AdaptTheta0Lo": 400}, RC.THETA_0_OUT_OF_RANGE, "AdaptTheta0Lo"),
        (ENTER | {"AdaptDutyHi": 951}, RC.DUTY_OUT_OF_RANGE, "AdaptDutyHi"),
        (ENTER | {"AdaptDutyLo": 800}, RC.DUTY_OUT_OF_RANGE, "AdaptDutyLo"),
        (ENTER | {"AdaptStepThetaS": 0}, RC.THETA_S_OUT_OF_RANGE, "AdaptStepThetaS"),
        (ENTER | {"AdaptStepTheta0": 0}, RC.THETA_0_OUT_OF_RANGE, "AdaptStepTheta0"),
        (ENTER | {"AdaptStepDuty": 0}, RC.DUTY_OUT_OF_RANGE, "AdaptStepDuty"),
        # leaving checks the page's ranges too (the values are otherwise ignored)
        (LEAVE | {"AdaptDutyLo": 49}, RC.DUTY_OUT_OF_RANGE, "AdaptDutyLo"),
        (LEAVE | {"AdaptStepDuty": 0}, RC.DUTY_OUT_OF_RANGE, "AdaptStepDuty"),
    ],
)
def test_values_out_of_range_are_refused_and_nothing_is_applied(
    board: Board, raws: dict[str, int], code: ResultCode, signal: str
) -> None:
    board.run()  # the state would allow everything: the values are what is refused
    ack = board.adapt(raws)
    assert _refused(ack, code, signal) and ack["AckState"] == State.RUN
    assert board.calls == [] and board.nothing_staged()
    assert list(board.fw.adapt_box(0)) == FULL_BOX
    assert ack["AckSeqValid"] == 0  # a rejection takes no counter


def test_enter_in_run_stages_the_duty_bounds_steps_and_enable(board: Board) -> None:
    board.run()
    assert board.adapt(THETA_BOX)["Result"] == RC.ACCEPTED  # theta bounds first (page 0)
    board.calls.clear()
    ack = board.adapt(ENTER)
    assert ack["Result"] == RC.ACCEPTED and ack["AckState"] == State.RUN
    (box, box_args, box_code), (enable, enable_args, code) = board.calls
    assert (box, box_code, enable, code) == (
        "stage_adapt_box",
        RC.ACCEPTED,
        "stage_adapt",
        RC.ACCEPTED,
    )
    assert box_args == (0, (0.6, 1.4), (-0.8, 0.3), (0.3, 0.7))  # theta: the bounds in force
    assert enable_args[:2] == (0, True)
    assert enable_args[2] == pytest.approx((0.2, 0.1, 0.05), abs=0)
    assert list(board.fw.adapt_box(0)) == [600, 1400, -800, 300, 300, 700]
    st = board.fw.staged  # parked for the mode, or already taken by it
    assert board.fw.adapt_on[0] == 1 or st.adapt_req[0] == ADAPT_ENABLE
    steps = board.fw.fw.adapt_step_raws[0] if board.fw.adapt_on[0] else st.adapt_step_raws[0]
    assert list(steps) == [200, 100, 50]  # GAIT_CMD units: mrad, mrad, 1/1000


def test_enter_in_stand_arms_the_mode(board: Board) -> None:
    """An enable while the board stands is taken (the mode starts with RUN)."""
    assert board.gait(1)["Result"] == RC.ACCEPTED
    assert board.mode(ModeRequest.STAND, 1)["Result"] == RC.ACCEPTED
    assert board.state == State.STAND
    ack = board.adapt(ENTER)
    assert ack["Result"] == RC.ACCEPTED and ack["AckState"] == State.STAND
    assert board.fw.staged.adapt_req[0] == ADAPT_ENABLE or board.fw.fw.adapt_armed[0] == 1


@pytest.mark.parametrize("state", [State.IDLE, State.FAULT])
def test_enter_outside_run_and_stand_is_wrong_state_and_stages_no_box(
    board: Board, state: State
) -> None:
    assert board.gait(1)["Result"] == RC.ACCEPTED
    if state == State.FAULT:
        board.send(P.ESTOP.frame_id_for(NODE), bytes([9]))
    assert board.state == state
    ack = board.adapt(ENTER)
    assert _refused(ack, RC.WRONG_STATE, None) and ack["AckState"] == state
    # the d_c bounds were valid, yet no box is staged: box and enable go together or not at all
    assert board.calls == [] and board.nothing_staged()
    assert list(board.fw.adapt_box(0)) == FULL_BOX


def test_enter_with_the_gait_outside_the_box_is_value_out_of_range(board: Board) -> None:
    board.run()
    ack = board.adapt(ENTER | {"AdaptDutyLo": 500})  # the gait's d_c 0.45 is below it
    assert _refused(ack, RC.VALUE_OUT_OF_RANGE, "AdaptDutyLo")
    assert board.adapt(THETA_BOX | {"AdaptThetaSLo": 1200})["Result"] == RC.ACCEPTED
    board.calls.clear()
    ack = board.adapt(ENTER)  # theta_s 1.1 is outside the box in force (page 0's): no signal
    assert _refused(ack, RC.VALUE_OUT_OF_RANGE, None)
    assert board.calls == [] and board.fw.staged.adapt_req[0] == 0
    assert list(board.fw.adapt_box(0)) == [1200, 1400, -800, 300, 50, 950]


def test_the_box_is_fixed_while_the_mode_runs(board: Board) -> None:
    board.run()
    board.fw.fw.adapt_on[0] = 1  # the mode runs (its kernel is the coordinator's)
    for raws in (THETA_BOX, ENTER):
        assert _refused(board.adapt(raws), RC.WRONG_STATE, None)
    assert board.nothing_staged()
    assert board.adapt(LEAVE)["Result"] == RC.ACCEPTED  # leaving is always possible


def test_a_refused_enable_after_a_staged_box_unstages_it(board: Board) -> None:
    board.run()
    real = board.fw.stage_adapt
    board.fw.stage_adapt = lambda *a: ResultCode.WRONG_STATE  # type: ignore[method-assign]
    ack = board.adapt(ENTER)
    board.fw.stage_adapt = real  # type: ignore[method-assign]
    assert _refused(ack, RC.WRONG_STATE, None) and ack["AckSeqValid"] == 0
    assert board.nothing_staged() and list(board.fw.adapt_box(0)) == FULL_BOX


@pytest.mark.parametrize("state", [State.IDLE, State.RUN, State.FAULT])
def test_leave_is_accepted_in_every_state(board: Board, state: State) -> None:
    if state == State.RUN:
        board.run()
    if state == State.FAULT:
        board.send(P.ESTOP.frame_id_for(NODE), bytes([1]))
    assert board.state == state
    ack = board.adapt(LEAVE | {"AdaptDutyLo": 900, "AdaptDutyHi": 100})  # lo > hi: ignored
    assert ack["Result"] == RC.ACCEPTED and ack["AckState"] == state
    assert board.calls == [("stage_adapt", (0, False), RC.ACCEPTED)]


def test_session_crc_dlc_and_the_retransmission_rule(board: Board) -> None:
    board.run()
    data = board.adapt_frame(ENTER, 10)
    assert board.one(ADAPT_ID, board.sealed(data, session=0))["Result"] == RC.BAD_SESSION
    assert board.one(ADAPT_ID, data[:7])["Result"] == RC.BAD_DLC
    bad = bytearray(data)
    bad[P.CRC_BYTE] ^= 0x5A
    assert board.one(ADAPT_ID, bytes(bad))["Result"] == RC.BAD_CRC
    assert board.calls == []
    first = board.one(ADAPT_ID, data)
    assert (first["Result"], first["LastAcceptedSeq"], first["AckSeqValid"]) == (RC.ACCEPTED, 10, 1)
    assert first["AckedCrc"] == data[P.CRC_BYTE]
    again = board.one(ADAPT_ID, data)  # a retransmission: answered, not applied twice
    assert again["Result"] == RC.ACCEPTED and len(board.calls) == 2
    other = board.adapt_frame(LEAVE, 10)  # the same counter, another frame
    assert board.one(ADAPT_ID, other)["Result"] == RC.BAD_SEQUENCE and len(board.calls) == 2
    stale = board.adapt_frame(LEAVE, 10 - 1)
    assert board.one(ADAPT_ID, stale)["Result"] == RC.BAD_SEQUENCE
    assert board.one(ADAPT_ID, board.adapt_frame(LEAVE, 11))["Result"] == RC.ACCEPTED
    # the counter is ADAPT_CMD's own: GAIT_CMD's is untouched, and page ADAPT publishes it
    board.frames()
    board.host.send(can.Message(arbitration_id=P.BOARD_QUERY.frame_id_for(NODE),
                                data=bytes([0b0100_0010]), is_extended_id=False))  # fmt: skip
    board.emu.step(2)
    pages = [DB.decode_message(m.arbitration_id, m.data, decode_choices=False)
             for m in board.frames() if m.arbitration_id == P.BOARD_INFO.frame_id_for(NODE)]  # fmt: skip
    seqs, adapt = pages
    assert (seqs["InfoPage"], seqs["SeqGait"], seqs["SeqValidGait"]) == (1, 1, 1)
    assert adapt == {"InfoPage": 6, "SeqAdapt": 11, "SeqValidAdapt": 1}


# ---- LOAD_TELEM and GAIT_STATUS on the TX kernel -------------------------------------------------
class TxKernel:
    """``can_after_tick`` on one robot's records, the firmware fields set by the test."""

    def __init__(self, config: FirmwareConfig | None = None, depth: int = 64) -> None:
        self.fw = Firmware(config)
        self.f = self.fw.fw  # the firmware state record (the kernels' ``f``)
        self.tx = cantx.new_tx_state([NODE], depth)
        self.queue = TxQueue.of(self.tx, 0)
        self._args = (kernel_view(self.tx), kernel_view(TX_LAYOUT), kernel_view(TX_MAPS))
        self._fw = self.fw.records()

    def queue_after(self, tick: int) -> None:
        """Queue what is due after firmware tick ``tick`` (nothing is sent)."""
        f, k, _, _, _ = self._fw
        self.f.tick_count[0] = tick
        clock = self.fw.clock.state
        cantx.can_after_tick(*self._args, f, k, clock.phase_q32, clock.cycle_count, 0)

    def tick(self, tick: int) -> list[can.Message]:
        """The frames queued after firmware tick ``tick``, taken from the queue."""
        self.queue_after(tick)
        out = []
        while (fr := self.queue.pop()) is not None:
            out.append(can.Message(arbitration_id=fr.can_id, data=fr.data, is_extended_id=False))
        return out

    def run(self, ticks: range) -> list[tuple[int, can.Message]]:
        return [(t, m) for t in ticks for m in self.tick(t)]


def _load(
    frames: list[tuple[int, can.Message]], page: int, scaling: bool = False, choices: bool = False
) -> list[tuple[int, dict[str, Any]]]:
    """(tick, cantools' decode) of the LOAD_TELEM frames of ``page`` (raws by default)."""
    out = []
    for t, m in frames:
        if m.arbitration_id == LOAD_ID and m.data[0] & 7 == page:
            out.append(
                (t, DB.decode_message(LOAD_ID, m.data, decode_choices=choices, scaling=scaling))
            )
    return out


def _mnm(q24: int) -> int:
    """The torque field's raw, apart from the firmware: mN m rounded half up, saturated."""
    raw = math.floor(Fraction(q24 * 1000, 1 << 24) + Fraction(1, 2))
    return max(-4096, min(4095, raw))


HALF = (1 << 24) // 2000  # 8388: just under half a mN m in TORQUE Q24 (8388.608)
LOADS = [
    [HALF, HALF + 1, -HALF, -(HALF + 1), 0, TORQUE.from_real(1.234)],
    [TORQUE.from_real(4.095), TORQUE.from_real(4.096), TORQUE.from_real(-4.096),
     TORQUE.from_real(-4.0975), TORQUE.from_real(9.0), TORQUE.from_real(-9.0)],
]  # fmt: skip


@pytest.mark.parametrize("loads", LOADS, ids=["rounding", "saturation"])
def test_load_pages_decode_to_the_firmware_values(loads: list[int]) -> None:
    k = TxKernel()
    k.f.load_q24[0] = loads
    k.f.load_phase[0] = [0, 1, 2, 2, 1, 0]
    frames = k.run(range(1, 21))  # two telemetry periods at 100 Hz of a 1 kHz tick
    for page in (0, 1):
        got = _load(frames, page)
        assert len(got) == 2
        for t, v in got:
            assert v[f"LoadTickLo{page}"] == t
            for leg in range(3 * page, 3 * page + 3):
                assert v[f"LoadTorque{leg}"] == _mnm(loads[leg]), leg
                assert v[f"LoadPhase{leg}"] == k.f.load_phase[0, leg]
        for _, v in _load(frames, page, scaling=True):  # cantools' own scaling: N m
            for leg in range(3 * page, 3 * page + 3):
                assert v[f"LoadTorque{leg}"] == pytest.approx(_mnm(loads[leg]) / 1000, abs=1e-12)
    if loads is LOADS[1]:
        assert [_mnm(x) for x in loads] == [4095, 4095, -4096, -4096, 4095, -4096]
    else:
        assert [_mnm(x) for x in loads] == [0, 1, 0, -1, 0, 1234]


def test_load_pages_follow_the_telemetry_rate_staggered() -> None:
    k = TxKernel()
    frames = k.run(range(1, 1001))  # one second
    ticks = {p: [t for t, _ in _load(frames, p)] for p in (0, 1)}
    assert len(ticks[0]) == len(ticks[1]) == 100  # the telemetry rate, default 100 Hz
    assert all(b - a == 10 for p in (0, 1) for a, b in itertools.pairwise(ticks[p]))
    assert (ticks[1][0] - ticks[0][0]) % 10 == 5  # half a period apart
    motor = {t for t, m in frames if m.arbitration_id == P.MOTOR_TELEM.frame_id_for(NODE)}
    assert not motor & set(ticks[0] + ticks[1])  # not on the ticks of the motor frames either
    slow = TxKernel(FirmwareConfig(telemetry_hz=10))
    assert len(_load(slow.run(range(1, 1001)), 0)) == 10


def test_a_stroke_page_once_per_stroke_count_change() -> None:
    k = TxKernel()
    f = k.f
    assert _load(k.run(range(1, 30)), 2) == []  # no stroke finished: no event
    f.stroke_count[0, 2], f.stroke_class[0, 2] = 1, 1
    f.stroke_k_q16[0, 2] = int(10.25 * 65536)  # 20.5 half-steps: rounds up to 21
    f.stroke_score_q24[0, 2] = TORQUE.from_real(-0.5)
    f.stroke_tick[0, 2] = 70_000
    f.adapt_bin[0] = 5
    frames = k.run(range(30, 60))
    (t, v), = _load(frames, 2)  # fmt: skip
    assert t == 30
    assert v == {"LoadPage": 2, "StrokeLeg": 2, "GroundClass": 1, "Resistance": 21,
                 "SolidScore": -500, "StrokeTickLo": 70_000 % 65536, "StrokeCount": 1,
                 "TableBin": 5}  # fmt: skip
    ((_, decoded),) = _load(frames, 2, scaling=True, choices=True)
    assert (decoded["LoadPage"], decoded["GroundClass"]) == ("STROKE", "SOLID")
    assert (decoded["Resistance"], decoded["SolidScore"]) == (10.5, -0.5)
    # two legs at once, a count past 255, a resistance and score beyond the fields' ends
    f.stroke_count[0, 2], f.stroke_count[0, 4] = 2, 300
    f.stroke_class[0, 4], f.stroke_k_q16[0, 4] = 2, 200 * 65536
    f.stroke_score_q24[0, 4] = TORQUE.from_real(5.0)
    got = _load(k.run(range(60, 90)), 2)
    assert [(t, v["StrokeLeg"], v["StrokeCount"]) for t, v in got] == [(60, 2, 2), (60, 4, 44)]
    assert (got[1][1]["Resistance"], got[1][1]["SolidScore"], got[1][1]["GroundClass"]) == (
        255, 2047, 2,
    )  # fmt: skip
    f.stroke_score_q24[0, 4] = TORQUE.from_real(-5.0)
    f.stroke_count[0, 4] = 301
    ((_, v),) = _load(k.run(range(90, 91)), 2)
    assert v["SolidScore"] == -2048


def test_stroke_pages_are_telemetry_dropped_first_and_counted() -> None:
    assert frame_kind(LOAD_ID) == cantx.KIND_TELEMETRY
    k = TxKernel(depth=32)
    q = k.queue
    for t in range(1, 4):  # every leg ends a stroke on each of three ticks, nothing is sent
        k.f.stroke_count[0] += 1
        k.queue_after(t)
    queued = len(q)
    assert queued > 18 and int(k.tx.dropped[0]) == 0 and q.non_telemetry == 0
    acks = 0
    while q.room_for_ack():  # acknowledgements evict the telemetry, the oldest first
        q.push(Frame(P.CMD_ACK.frame_id_for(NODE), bytes(8)))
        acks += 1
    assert len(q) == q.depth and int(k.tx.dropped[0]) == queued + acks - q.depth
    left = [fr for fr in iter(q.pop, None) if fr.can_id != P.CMD_ACK.frame_id_for(NODE)]
    # what is left of the telemetry is the newest: the last tick's stroke pages
    assert left and all(fr.can_id == LOAD_ID and fr.data[0] & 7 == 2 for fr in left)
    assert {P.unpack_named(P.LOAD_TELEM, fr.data)["StrokeCount"] for fr in left} == {3}


def _gait_status(frames: list[can.Message]) -> list[dict[str, int]]:
    gid = P.GAIT_STATUS.frame_id_for(NODE)
    return [DB.decode_message(gid, m.data, decode_choices=False, scaling=False)
            for m in frames if m.arbitration_id == gid]  # fmt: skip


def test_gait_status_shows_the_modes_changes_with_the_same_seq() -> None:
    k = TxKernel()
    f = k.f
    f.adapt_bin[0], f.adapt_on[0] = 3, 1  # no gait yet: everything zero
    (before,) = _gait_status(k.tick(100))
    assert set(before.values()) == {0} and len(before) == 8
    f.active_seq[0], f.gait_raws[0], f.gait_gen[0] = 7, [1100, -500, 450, 800], 1
    f.adapt_on[0], f.adapt_bin[0] = 1, -1  # entered, no entry chosen yet
    (entered,) = _gait_status(k.tick(200))
    assert (entered["GaitAdaptive"], entered["GaitTableBin"]) == (1, 0)
    f.adapt_on[0], f.adapt_bin[0] = 0, 3
    (host,) = _gait_status(k.tick(300))
    assert host == {"ActiveThetaS": 1100, "ActiveTheta0": -500, "ActiveDutyCycle": 450,
                    "ActiveOmega": 800, "GaitAdaptive": 0, "GaitTableBin": 3,
                    "ActiveGaitSeq": 7, "GaitChanges": 1}  # fmt: skip
    # the mode's own change: same seq, a new gait_gen
    f.gait_raws[0], f.gait_gen[0], f.adapt_on[0], f.adapt_bin[0] = [1000, -400, 500, 800], 258, 1, 5
    (mode,) = _gait_status(k.tick(400))
    assert mode == host | {"ActiveThetaS": 1000, "ActiveTheta0": -400, "ActiveDutyCycle": 500,
                           "GaitAdaptive": 1, "GaitTableBin": 5, "GaitChanges": 2}  # fmt: skip
    assert _gait_status(k.tick(401)) == []  # 10 Hz, not every tick


# ---- end to end: the emulator's compiled loop ---------------------------------------------------
def test_the_emulator_sends_load_telem_and_stroke_events(board: Board) -> None:
    board.frames()
    board.emu.step(100)
    frames = [(0, m) for m in board.frames()]
    assert len(_load(frames, 0)) == len(_load(frames, 1)) == 10 and _load(frames, 2) == []
    for _, v in _load(frames, 0) + _load(frames, 1):  # decoded with cantools, in range
        assert all(-4096 <= x <= 4095 for n, x in v.items() if n.startswith("LoadTorque"))
    assert all(len(s) == 8 for s in _gait_status([m for _, m in frames]))
    f = board.fw.fw
    f.stroke_count[0, 3], f.stroke_class[0, 3] = 7, 2  # a stroke's end (no classifier yet)
    board.emu.step(50)
    strokes = _load([(0, m) for m in board.frames()], 2)
    assert [(v["StrokeLeg"], v["StrokeCount"], v["GroundClass"]) for _, v in strokes] == [(3, 7, 2)]


def test_gait_status_shows_the_mode_entered_and_left_over_the_bus(board: Board) -> None:
    board.run()

    def status_after(ticks: int) -> dict[str, int]:
        board.frames()
        board.emu.step(ticks)
        return _gait_status(board.frames())[-1]

    before = status_after(100)
    assert (before["GaitAdaptive"], before["ActiveGaitSeq"]) == (0, 1)
    assert board.adapt(ENTER)["Result"] == RC.ACCEPTED
    inside = status_after(100)
    assert inside["GaitAdaptive"] == 1 and inside["ActiveGaitSeq"] == 1
    assert board.adapt(LEAVE)["Result"] == RC.ACCEPTED
    left = status_after(100)
    assert left["GaitAdaptive"] == 0 and left["ActiveGaitSeq"] == 1
    # the gait shown is the host's again, and every change in between was counted
    assert [left[n] for n in ("ActiveThetaS", "ActiveTheta0", "ActiveDutyCycle")] == [
        GAIT["ThetaS"], GAIT["Theta0"], GAIT["DutyCycle"],
    ]  # fmt: skip
    assert (left["GaitChanges"] - before["GaitChanges"]) % 256 == int(board.fw.gait_gen[0]) - 1
