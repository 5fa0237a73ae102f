"""The CAN fuzz harness shared by tests/test_fuzz_machine.py and benchmarks/fuzz_can.py.

Not a test module. :class:`FuzzRig` is one emulated board (watchdog on, 1 Mbit/s) and a host
on an in-process virtual bus, stepped in lockstep. ``batch(frames)`` sends frames and runs
the ticks their answers need; ``wait(ticks, heartbeat)`` lets time pass. After every call the
invariants of issue 10 are checked and violations recorded (``violations``; the test fails
on the first one, the benchmark counts them):

- the state changes only on an accepted command (MODE_CMD / ESTOP acknowledged ACCEPTED
  since the last change), a fault (a fault bit is set) or the end of a stop (STOPPING ->
  STAND, or IDLE after a STOP; STAND -> RUN once RUN was accepted); BOOT -> IDLE at boot; the active gait only on
  an accepted GAIT_CMD;
- PWM is exactly 0 in BOOT, IDLE and FAULT, and on the tick after an accepted e-stop;
- every frame that is a command for this board is acknowledged exactly once, crafted frames
  with the reason they were built to provoke (BAD_CRC, BAD_DLC, UNKNOWN_COMMAND, ACCEPTED for
  an e-stop);
- counters never go backwards (tick, RxFrames, CmdRejected, RxOverflows, TxDropped).
"""

from __future__ import annotations

import collections
import itertools
import random
from dataclasses import dataclass

import can

from emulator.emulator import Emulator
from firmware.config import PRESETS, FirmwareConfig
from firmware.dbc import make_id, msg_type_of, split_id
from firmware.states import ModeRequest, ResultCode, State
from host_tools.client import frames as hp

NODE = 1
_channels = itertools.count()
DRIVEN = {State.STAND, State.RUN, State.STOPPING}
QUIET = {State.BOOT, State.IDLE, State.FAULT}
MT = hp.MSG_TYPE
BOARD_TYPES = set(range(8, 15)) | {16}  # LOAD_TELEM (sandbot-4) is the board's


@dataclass(frozen=True)
class Sent:
    """A frame and the result it must be answered with (None: not checked)."""

    msg: can.Message
    expect: ResultCode | None = None


def expected_acks(msg: can.Message) -> int:
    """How many CMD_ACKs node 1 owes for ``msg`` (docs/protocol.md)."""
    if msg.is_error_frame or msg.is_fd or msg.is_remote_frame or msg.is_extended_id:
        return 0
    msg_type, node = split_id(msg.arbitration_id)
    if node == 0:
        return int(msg_type == 0)
    if node != NODE or msg_type in BOARD_TYPES:
        return 0
    if msg_type == MT["HOST_HEARTBEAT"]:
        return int(msg.dlc != 1)
    if msg_type == MT["BOARD_QUERY"]:
        b = msg.data[0] if msg.dlc else 0
        return int(msg.dlc != 1 or b == 0 or b & ~0x7F != 0)
    return 1


def _msg(can_id: int, data: bytes, **kw: bool) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False, **kw)


# ---- frame generators (rng: random.Random) -------------------------------------------------
def random_frame(rng: random.Random) -> Sent:
    """Anything: random standard/extended ids, RTR, error and FD frames, DLCs, payloads."""
    roll = rng.random()
    if roll < 0.02:
        return Sent(can.Message(is_error_frame=True, arbitration_id=rng.randrange(0x800)))
    if roll < 0.04:
        return Sent(
            can.Message(
                arbitration_id=rng.randrange(0x800),
                data=rng.randbytes(12),
                is_fd=True,
                is_extended_id=False,
            )
        )
    if roll < 0.14:
        return Sent(can.Message(arbitration_id=rng.randrange(1 << 29), data=rng.randbytes(8)))
    n = rng.randrange(9)
    can_id = rng.randrange(0x800) if rng.random() < 0.5 else make_id(rng.randrange(128), NODE)
    return Sent(_msg(can_id, rng.randbytes(n), is_remote_frame=rng.random() < 0.05))


def _command(rng: random.Random, seq: int) -> can.Message:
    kind = rng.randrange(5)
    if kind == 0:
        g = PRESETS[rng.choice(sorted(PRESETS))]
        return hp.build_gait(g.theta_s, g.theta_0, g.d_c, rng.choice((4.0, 8.0)), seq, NODE)
    if kind == 1:
        return hp.build_mode(rng.choice(list(ModeRequest)), seq, NODE)
    if kind == 2:
        return hp.build_config_pd(rng.uniform(0, 20), rng.uniform(0, 0.2), 0.9, seq, NODE)
    if kind == 3:
        return hp.build_config_limits(25.0, 0.4, 0.3, 1.5, seq, NODE)
    return hp.build_config_comm(100, rng.choice((250, 500)), seq, NODE)


def malformed_frame(rng: random.Random) -> Sent:
    """DBC-aware invalid commands: bad CRC, bad DLC, unknown types."""
    seq = rng.randrange(256)
    kind = rng.randrange(3)
    if kind == 0:
        m = _command(rng, seq)
        data = bytearray(m.data)
        data[7] ^= rng.randrange(1, 256)
        return Sent(_msg(m.arbitration_id, bytes(data)), ResultCode.BAD_CRC)
    if kind == 1:
        m = _command(rng, seq)
        n = rng.choice([d for d in range(9) if d != 8])
        return Sent(_msg(m.arbitration_id, bytes(m.data[:n])), ResultCode.BAD_DLC)
    msg_type = rng.randrange(17, 128)  # 15 ADAPT_CMD, 16 LOAD_TELEM (sandbot-4)
    return Sent(_msg(make_id(msg_type, NODE), rng.randbytes(8)), ResultCode.UNKNOWN_COMMAND)


def valid_frame(rng: random.Random, seq: int) -> Sent:
    """Well-formed traffic: commands (the board decides), heartbeats, queries, e-stops."""
    roll = rng.random()
    if roll < 0.05:
        return Sent(hp.build_estop(seq & 0xFF, rng.choice((NODE, 0))), ResultCode.ACCEPTED)
    if roll < 0.25:
        return Sent(hp.build_heartbeat(seq & 0xFF, NODE))
    if roll < 0.35:
        return Sent(hp.build_query("SEQUENCES", node_id=NODE))
    return Sent(_command(rng, seq & 0xFF))


class FuzzRig:
    """One board and a host, in lockstep; checks the invariants after every call."""

    def __init__(self, config: FirmwareConfig | None = None) -> None:
        ch = f"fuzz-{next(_channels)}"
        self.emu = Emulator(channel=ch, firmware_config=config or FirmwareConfig())
        self.channel = ch
        self.host = can.Bus(interface="virtual", channel=ch)
        self.violations: list[str] = []
        self.results: collections.Counter[str] = collections.Counter()
        self.frames = 0
        self.acks_owed = 0
        self.acks_seen = 0
        self.mode_accepted = False  # a MODE_CMD/ESTOP ACCEPTED since the last state change
        self._state = State(int(self.emu.firmware.state[0]))
        self._gait_seq = int(self.emu.firmware.active_gait_seq[0])
        self._counters = self._snapshot()

    def close(self) -> None:
        self.host.shutdown()
        self.emu.close()

    def _snapshot(self) -> tuple[int, ...]:
        c = self.emu.stack.counters(0)
        return (
            int(self.emu.firmware.tick_count[0]),
            c["RxFrames"],
            c["CmdRejected"],
            c["RxOverflows"],
            c["TxDropped"],
        )

    def _fail(self, what: str) -> None:
        self.violations.append(what)

    def _drain(self) -> list[hp.Ack]:
        """The acks the board sent since the last drain (its STATUS and telemetry frames, ~700
        a second, are not decoded: only acks are checked here)."""
        acks = []
        ack_type = MT["CMD_ACK"]
        while (m := self.host.recv(0)) is not None:
            if msg_type_of(m.arbitration_id) != ack_type:
                continue
            rec = hp.parse(m)
            if isinstance(rec, hp.Ack):
                acks.append(rec)
        return acks

    def batch(self, sent: list[Sent], ticks: int = 5) -> list[hp.Ack]:
        """Send ``sent`` (a few frames), run ``ticks`` ticks, check the invariants."""
        session = self.emu.session()
        for i, s in enumerate(sent):  # a host that joined the session (errors kept as built)
            msg = hp.seal(s.msg, session)
            if s.expect == ResultCode.BAD_CRC and msg.data[7] in (
                hp.command_crc(session, msg.data),
                hp.command_crc(0, msg.data),
                hp.crc8(msg.data[:7]),
            ):  # a damaged CRC that happens to be right, or a never-joined host's: damage it more
                data = bytearray(msg.data)
                data[7] = next(
                    c
                    for c in range(256)
                    if c
                    not in (
                        hp.command_crc(session, data),
                        hp.command_crc(0, data),
                        hp.crc8(data[:7]),
                    )
                )
                msg = can.Message(
                    arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=False
                )
            sent[i] = Sent(msg, s.expect)
            self.host.send(msg)
            self.acks_owed += expected_acks(msg)
        self.frames += len(sent)
        self.emu.step(ticks)
        acks = self._drain()
        self.acks_seen += len(acks)
        got = collections.Counter((a.msg_type, a.seq, a.result) for a in acks)
        for a in acks:
            self.results[a.result.name] += 1
            if a.accepted and a.msg_type in (MT["MODE_CMD"], MT["ESTOP"]):
                self.mode_accepted = True
        for s in sent:
            if s.expect is None or not expected_acks(s.msg):
                continue
            d = s.msg.data
            seq = (
                d[0]
                if msg_type_of(s.msg.arbitration_id) == 0 and d
                else (d[6] if len(d) > 6 else 0)
            )
            key = (msg_type_of(s.msg.arbitration_id), seq, s.expect)
            if got[key] <= 0:
                self._fail(f"no {s.expect.name} ack for {s.msg}")
            got[key] -= 1
        if self.acks_seen != self.acks_owed:
            self._fail(f"acks: {self.acks_seen} received, {self.acks_owed} owed")
            self.acks_seen = self.acks_owed  # report each mismatch once
        estop = any(a.msg_type == 0 and a.accepted for a in acks)
        cleared = any(a.msg_type == MT["MODE_CMD"] and a.accepted and a.state == State.FAULT
                      for a in acks)  # fmt: skip
        if estop and not cleared and self.emu.firmware.state[0] != State.FAULT:
            self._fail("accepted e-stop but not in FAULT")
        gait_ok = any(a.msg_type == MT["GAIT_CMD"] and a.accepted for a in acks)
        self._check(gait_ok)
        return acks

    def estop_now(self) -> None:
        """An e-stop alone: FAULT with PWM 0 after one tick."""
        self.host.send(hp.build_estop(0, NODE))
        self.acks_owed += 1
        self.frames += 1
        self.emu.step(1)
        fw = self.emu.firmware
        if fw.state[0] != State.FAULT or fw.pwm_q15.any():
            self._fail("PWM not 0 / not FAULT on the tick after an e-stop")
        self.mode_accepted = True
        self.emu.step(2)
        acks = self._drain()
        self.acks_seen += len(acks)
        for a in acks:
            self.results[a.result.name] += 1
        self._check(False)

    def wait(self, ticks: int, heartbeat: bool) -> None:
        """Let ``ticks`` ticks pass, with the host's heartbeat every 50 ms or without."""
        done = 0
        while done < ticks:
            n = min(50, ticks - done)
            if heartbeat:
                self.host.send(hp.build_heartbeat(done & 0xFF, NODE))
                self.frames += 1
            self.emu.step(n)
            done += n
            acks = self._drain()
            self.acks_seen += len(acks)
            self._check(False)

    def _check(self, gait_accepted: bool) -> None:
        fw = self.emu.firmware
        new = State(int(fw.state[0]))
        faults = int(fw.faults[0])
        if new in QUIET and fw.pwm_q15.any():
            self._fail(f"PWM not 0 in {new.name}")
        old = self._state
        if new != old:
            auto = (
                (old, new) == (State.BOOT, State.IDLE)
                or (old, new) == (State.STOPPING, State.STAND)
                or (old, new) == (State.STOPPING, State.IDLE)  # the end of a STOP
                or (new == State.FAULT and faults)
                or ((old, new) == (State.RUN, State.STOPPING) and faults)
            )
            if not (auto or self.mode_accepted):
                self._fail(f"unsafe transition {old.name} -> {new.name} (faults {faults})")
            if new == State.RUN and old != State.STAND:
                self._fail(f"unsafe transition {old.name} -> RUN")
            if old == State.FAULT and new != State.IDLE:
                self._fail(f"left FAULT for {new.name}")
            self._state = new
            self.mode_accepted = False  # STAND -> RUN needs a RUN accepted after this change
        seq = int(fw.active_gait_seq[0])
        if seq != self._gait_seq and not gait_accepted:
            self._fail(f"gait changed ({self._gait_seq} -> {seq}) without an accepted GAIT_CMD")
        self._gait_seq = seq
        snap = self._snapshot()
        if any(b < a for a, b in zip(self._counters, snap, strict=True)):
            self._fail(f"a counter went backwards: {self._counters} -> {snap}")
        self._counters = snap
