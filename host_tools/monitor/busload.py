"""Worst-case CAN bus load from the DBC's cycle times and the configured rates.

Every frame is counted at its worst-case length with bit stuffing (classic standard frame:
47 + 8*DLC bits + floor((34 + 8*DLC - 1) / 4) stuff bits). Rates:

- cyclic messages at ``1000 / GenMsgCycleTime`` per second, except the telemetry, which
  follows the configured telemetry rate (default: the firmware's default
  ``FirmwareConfig().telemetry_hz``): CLOCK_TELEM once, MOTOR_TELEM once per motor
  (MotorIndex 0..5) and LOAD_TELEM once per leg page (the LoadPage values that carry
  LoadTorque signals: 2) per telemetry period, and HOST_HEARTBEAT, which follows the host's
  heartbeat period (default: the client's, ``DEFAULT_HEARTBEAT_PERIOD_S``);
- LOAD_TELEM's stroke page, an event: one frame per leg per gait cycle (a stroke's end), at
  the fastest gait the firmware accepts (``stroke_omega_rad_s``, default
  ``firmware.config.OMEGA_MAX``): legs x omega / 2 pi per second;
- board messages (and the host's heartbeat to each board) once per node;
- an allowance for event messages: ``events_per_s`` 8-byte commands per node and their
  CMD_ACKs.

The test bench's frames (DBC node BENCH: BENCH_BODY and BENCH_GROUND, 29-bit ids) are not
on a robot's bus and are left out, unless ``bench=True``: the load of the emulator's bus with
``sandbot emulate``'s bench publishing beside the boards (one of each per node per cycle time,
at the extended frame's worst-case length).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import cantools

from firmware.board.can_bits import frame_bits_worst, frame_bits_worst_ext
from firmware.config import OMEGA_MAX, FirmwareConfig
from host_tools.client.frames import DB
from host_tools.client.sandbot_client import DEFAULT_HEARTBEAT_PERIOD_S

TELEMETRY_MESSAGES = ("CLOCK_TELEM", "MOTOR_TELEM", "LOAD_TELEM")
LOAD_MESSAGE = "LOAD_TELEM"  # leg pages at the telemetry rate, and a stroke page per stroke
DEFAULT_LIMIT = 0.40  # the default configuration stays at or below 40 % of the bit rate
DEFAULT_TELEMETRY_HZ: int = FirmwareConfig().telemetry_hz  # [Hz] the firmware's default
HEARTBEAT_MESSAGE = "HOST_HEARTBEAT"
BENCH_NODE = "BENCH"  # the HIL rig's node in the DBC (BENCH_BODY, BENCH_GROUND): left out
#: of the load unless asked for


@dataclass(frozen=True)
class MessageLoad:
    name: str
    frame_id: int  # node 1's id
    dlc: int
    frames_per_s: float  # all nodes
    bits_per_frame: int  # worst case, stuffed
    bits_per_s: float
    #: "cycle time", "telemetry rate", "heartbeat period", "stroke events", "event
    #: allowance" or "bench"
    source: str


@dataclass(frozen=True)
class BusLoad:
    bitrate: int  # [bit/s]
    nodes: int
    telemetry_hz: int
    events_per_s: float
    messages: list[MessageLoad] = field(default_factory=list)

    @property
    def bits_per_s(self) -> float:
        return sum(m.bits_per_s for m in self.messages)

    @property
    def load(self) -> float:
        """Fraction of the bit rate used, worst case."""
        return self.bits_per_s / self.bitrate

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["bits_per_s"] = self.bits_per_s
        d["load"] = self.load
        d["load_percent"] = 100.0 * self.load
        return d


def _motor_count(db: cantools.database.can.Database) -> int:
    sig = db.get_message_by_name("MOTOR_TELEM").get_signal_by_name("MotorIndex")
    if sig.maximum is None:
        raise ValueError("MOTOR_TELEM.MotorIndex has no maximum in the DBC")
    return int(sig.maximum) + 1


def _load_pages(db: cantools.database.can.Database) -> int:
    """LOAD_TELEM's cyclic pages: the LoadPage values whose signals carry a leg's load."""
    msg = db.get_message_by_name(LOAD_MESSAGE)
    return len(
        {i for s in msg.signals if s.name.startswith("LoadTorque") for i in s.multiplexer_ids or ()}
    )


def stroke_events_per_s(legs: int = 6, omega_rad_s: float = OMEGA_MAX) -> float:
    """[frames/s] LOAD_TELEM stroke pages of one board: each leg ends one stroke per cycle."""
    return legs * omega_rad_s / (2 * math.pi)


def compute_busload(
    bitrate: int = 1_000_000,
    telemetry_hz: int = DEFAULT_TELEMETRY_HZ,
    nodes: int = 1,
    events_per_s: float = 10.0,
    db: cantools.database.can.Database = DB,
    heartbeat_period_s: float = DEFAULT_HEARTBEAT_PERIOD_S,
    bench: bool = False,
    stroke_omega_rad_s: float = OMEGA_MAX,
) -> BusLoad:
    """Worst-case load of ``nodes`` boards at ``telemetry_hz`` [Hz] on a ``bitrate`` [bit/s]
    bus, the host sending each board a heartbeat every ``heartbeat_period_s`` [s], the legs'
    strokes at ``stroke_omega_rad_s`` [rad/s]; with ``bench``, the test bench's frames for
    each board too (module doc)."""
    if not 10_000 <= bitrate <= 1_000_000:
        raise ValueError(f"bitrate must be in [10000, 1000000] bit/s (got {bitrate})")
    if not 0 <= telemetry_hz <= 1000:
        raise ValueError(f"telemetry_hz must be in [0, 1000] Hz (got {telemetry_hz})")
    if not 1 <= nodes <= 15:
        raise ValueError(f"nodes must be in [1, 15] (got {nodes})")
    if not 0 <= events_per_s <= 1000:
        raise ValueError(f"events_per_s must be in [0, 1000] (got {events_per_s})")
    if not 0.001 <= heartbeat_period_s <= 10.0:
        raise ValueError(f"heartbeat_period_s must be in [0.001, 10] s (got {heartbeat_period_s})")
    if not 0 <= stroke_omega_rad_s <= OMEGA_MAX:
        raise ValueError(
            f"stroke_omega_rad_s must be in [0, {OMEGA_MAX:g}] rad/s (got {stroke_omega_rad_s})"
        )
    motors = _motor_count(db)
    per_period = {"CLOCK_TELEM": 1, "MOTOR_TELEM": motors, LOAD_MESSAGE: _load_pages(db)}
    rows: list[MessageLoad] = []
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        on_bench = BENCH_NODE in msg.senders  # a test-bench instrument, not the robot's
        if on_bench and not bench:
            continue
        worst = frame_bits_worst_ext if msg.is_extended_frame else frame_bits_worst
        bits = worst(msg.length)
        per_node: float  # [frames/s] from one node
        if on_bench:
            if not msg.cycle_time:
                continue
            per_node = 1000.0 / msg.cycle_time
            source = "bench"
        elif msg.name in TELEMETRY_MESSAGES:
            per_node = telemetry_hz * per_period[msg.name]
            source = "telemetry rate"
        elif msg.name == HEARTBEAT_MESSAGE:
            per_node = 1.0 / heartbeat_period_s
            source = "heartbeat period"
        elif msg.cycle_time:
            per_node = 1000.0 / msg.cycle_time
            source = "cycle time"
        else:
            continue
        fps = per_node * nodes
        rows.append(MessageLoad(msg.name, msg.frame_id, msg.length, fps, bits, fps * bits, source))
        if msg.name == LOAD_MESSAGE and telemetry_hz:  # the stroke page, an event per stroke
            fps = stroke_events_per_s(motors, stroke_omega_rad_s) * nodes
            rows.append(
                MessageLoad(
                    msg.name, msg.frame_id, msg.length, fps, bits, fps * bits, "stroke events"
                )
            )
    if events_per_s:
        for name in ("GAIT_CMD", "CMD_ACK"):  # a worst-case 8-byte command, and its answer
            msg = db.get_message_by_name(name)
            bits = frame_bits_worst(msg.length)
            fps = events_per_s * nodes
            rows.append(
                MessageLoad(
                    name, msg.frame_id, msg.length, fps, bits, fps * bits, "event allowance"
                )
            )
    return BusLoad(bitrate, nodes, telemetry_hz, events_per_s, rows)


def format_table(load: BusLoad) -> str:
    """Human-readable table of ``load``."""
    lines = [
        f"{'message':<16} {'id':>5} {'dlc':>3} {'frames/s':>9} {'bits':>5} {'bit/s':>9}  source",
    ]
    for m in load.messages:
        lines.append(
            f"{m.name:<16} 0x{m.frame_id:03X} {m.dlc:>3} {m.frames_per_s:>9.1f} {m.bits_per_frame:>5} "
            f"{m.bits_per_s:>9.0f}  {m.source}"
        )
    lines.append(
        f"total {load.bits_per_s:.0f} bit/s of {load.bitrate} bit/s = {100 * load.load:.1f} % "
        f"(worst-case stuffing; {load.nodes} node(s), telemetry {load.telemetry_hz} Hz per motor)"
    )
    return "\n".join(lines)
