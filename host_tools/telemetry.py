"""Reading recorded telemetry logs (.log, .asc, .blf) and decoding them with the DBC.

The log is read with :func:`host_tools.logread.read_frames` (python-can's readers; a malformed
``.log`` line is skipped and counted, a cut log is read up to the cut and reported in
``warnings``) and every frame of the chosen node is
decoded with cantools from ``dbc/sandbot.dbc`` (the ids in the DBC are node 1's; a frame
belongs to message type ``msg_type_of(id)`` of node ``node_of(id)``, ``firmware.dbc``). From MOTOR_TELEM, STATUS,
GAIT_STATUS and CLOCK_TELEM it reconstructs:

* the full firmware tick of every sample: ``TickLo`` (tick mod 65536) is extended to the
  nearest value around the latest full tick known in log order (STATUS.Tick, or the previous
  sample's); samples before the first STATUS are anchored backwards from it;
* time [s] = tick x STATUS.TickPeriodUs, one time base for every leg; a log without STATUS
  (e.g. MOTOR_TELEM only) uses the default period of 1000 us and says so in ``warnings``;
* each leg's multi-turn angle: ``LegAngle`` is wrapped to [-pi, pi), and between two samples
  the 2 pi branch is the one closest to the mean measured velocity times the time step;
* the active gait and state at each sample (latest ActiveGaitSeq and State before it in tick
  order; the gait values of a sequence number come from GAIT_STATUS). Without STATUS the
  state is unknown and every sample counts as running (a warning says so); without any
  ActiveGaitSeq the gait is unknown (-1) -- the plant does not need it.

Nothing here depends on the emulator: any log that follows the DBC works, a real robot's too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cantools
import numpy as np
from numpy.typing import NDArray

from firmware import DBC_PATH
from firmware.dbc import msg_type_of, node_of
from host_tools.bench_frame import decode_bench_body, is_bench_frame
from host_tools.errors import SandbotError
from host_tools.logread import LogHealth, LogReadError, read_frames
from host_tools.protocol import generic_names, unwrap_tick

SUFFIXES = (".log", ".asc", ".blf", ".csv")
N_LEGS = 6
RUNNING_STATES = (3, 4)  # State.RUN, State.STOPPING (values from the DBC's State table)
#: records whose TickLo is extended to a full tick (BENCH_BODY: the test bench's body)
_TICKLO_KINDS = ("MOTOR_TELEM", "CLOCK_TELEM", "BENCH_BODY")
#: Tick period assumed when no STATUS frame gives TickPeriodUs [us] (the firmware's default).
DEFAULT_TICK_PERIOD_US = 1000


class TelemetryError(SandbotError, ValueError):
    """A log that cannot be read or holds no usable telemetry (message says why)."""


@dataclass(frozen=True)
class GaitValues:
    """A gait as reported by GAIT_STATUS."""

    seq: int  # ActiveGaitSeq
    theta_s: float  # [rad]
    theta_0: float  # [rad]
    duty: float  # [1]
    omega: float  # [rad/s]

    def to_dict(self) -> dict[str, float | int]:
        return {
            "seq": self.seq,
            "theta_s": self.theta_s,
            "theta_0": self.theta_0,
            "duty": self.duty,
            "omega": self.omega,
        }


@dataclass
class LegSamples:
    """One leg's telemetry, in tick order. Arrays of equal length."""

    tick: NDArray[np.int64]  # full firmware tick
    t_s: NDArray[np.float64]  # time [s]
    angle_rad: NDArray[np.float64]  # multi-turn leg angle [rad]
    velocity_rad_s: NDArray[np.float64]  # measured leg velocity [rad/s]
    gait_seq: NDArray[np.int64]  # active gait sequence number at the sample (-1: unknown)
    running: NDArray[np.bool_]  # clock running (RUN or STOPPING; all True without STATUS)
    pwm: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))  # duty, -1..1
    error_rad: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))  # target - angle


@dataclass
class TelemetryLog:
    """Decoded telemetry of one node."""

    path: Path
    node: int
    tick_period_us: int  # from STATUS, else DEFAULT_TICK_PERIOD_US
    legs: list[LegSamples]  # index = MotorIndex 0..5 (a leg with no sample has empty arrays)
    gaits: dict[int, GaitValues] = field(default_factory=dict)  # seq -> values
    frames: int = 0  # frames of this node decoded
    undecodable: int = 0  # frames of this node that did not decode (bad DLC, ...)
    has_status: bool = True  # STATUS frames present (state and tick period known)
    has_gait_seq: bool = True  # some frame carried an ActiveGaitSeq
    warnings: list[str] = field(default_factory=list)  # one line each, for stderr
    damage: list[str] = field(default_factory=list)  # truncation, malformed lines (in warnings too)
    #: (K, 2) (full tick, State value) of every STATUS, in tick order
    states: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    #: (K, 2) (time [s], body position [m]) of the test bench's BENCH_BODY, in tick order
    bench: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))


def load_dbc(dbc_path: Path | str = DBC_PATH) -> cantools.database.can.Database:
    """The protocol database (cantools)."""
    db = cantools.database.load_file(str(dbc_path))
    if not isinstance(db, cantools.database.can.Database):
        raise TelemetryError(f"{dbc_path} is not a CAN database")
    return db


def _check_path(path: Path) -> None:
    if not path.is_file():
        raise TelemetryError(f"no such log file: {path}")
    name = path.name.lower()
    if name.endswith(".gz"):
        name = name[:-3]
    if not name.endswith(SUFFIXES):
        raise TelemetryError(
            f"unknown log format {path.suffix!r}: use one of {', '.join(SUFFIXES)} (optionally .gz)"
        )


def read_log(path: Path | str, node: int = 1, dbc_path: Path | str = DBC_PATH) -> TelemetryLog:
    """Read and decode a telemetry log of ``node`` (1..15). Raises :class:`TelemetryError`."""
    path = Path(path)
    if not 1 <= node <= 15:
        raise TelemetryError(f"node {node} out of range; allowed 1..15")
    _check_path(path)
    db = load_dbc(dbc_path)
    by_type = {msg_type_of(m.frame_id): m for m in db.messages}
    wanted = {"MOTOR_TELEM", "STATUS", "GAIT_STATUS", "CLOCK_TELEM"}
    types = {t: m for t, m in by_type.items() if m.name in wanted}

    # one record per decoded frame, in log order: (kind, ticklo|tick|None, timestamp, values)
    records: list[tuple[str, dict, float]] = []
    undecodable = 0
    health = LogHealth(str(path))
    try:
        for msg in read_frames(path, health):
            if is_bench_frame(msg) and node_of(msg.arbitration_id) == node:
                b = decode_bench_body(msg)
                records.append(("BENCH_BODY", {"TickLo": b["tick_lo"]} | b, float(msg.timestamp)))
                continue
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                continue
            msg_type = msg_type_of(msg.arbitration_id)
            if node_of(msg.arbitration_id) != node or msg_type not in types:
                continue
            dbmsg = types[msg_type]
            try:
                values = dbmsg.decode(bytes(msg.data), decode_choices=False, scaling=True)
            except Exception:  # noqa: BLE001 - a malformed frame of a real log is skipped
                undecodable += 1
                continue
            records.append((dbmsg.name, generic_names(values), float(msg.timestamp)))
    except TelemetryError:
        raise
    except LogReadError as exc:
        raise TelemetryError(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - corrupt file: report, no traceback
        raise TelemetryError(f"cannot read {path}: {exc}") from exc
    log = _reconstruct(path, node, records, undecodable)
    log.damage = health.warnings()
    log.warnings[:0] = log.damage
    if undecodable:
        log.warnings.append(f"{undecodable} frame(s) of node {node} did not decode (skipped)")
    return log


def _full_ticks(records: list[tuple[str, dict, float]]) -> list[int | None]:
    """Full tick of every record (None for GAIT_STATUS, which carries none)."""
    full: list[int | None] = [None] * len(records)
    ref: int | None = None
    first_status: int | None = None
    for i, (kind, v, _) in enumerate(records):
        if kind == "STATUS":
            ref = int(v["Tick"])
            full[i] = ref
            if first_status is None:
                first_status = i
        elif kind in _TICKLO_KINDS:
            lo = int(v["TickLo"])
            ref = unwrap_tick(lo, ref)
            full[i] = ref
    if first_status is not None:  # anchor the samples before the first STATUS backwards
        ref = full[first_status]
        assert ref is not None
        for i in range(first_status - 1, -1, -1):
            kind, v, _ = records[i]
            if kind in _TICKLO_KINDS:
                ref = unwrap_tick(int(v["TickLo"]), ref)
                full[i] = ref
    return full


def _reconstruct(
    path: Path, node: int, records: list[tuple[str, dict, float]], undecodable: int
) -> TelemetryLog:
    full = _full_ticks(records)
    statuses = [(full[i], v) for i, (k, v, _) in enumerate(records) if k == "STATUS"]
    periods = [int(v["TickPeriodUs"]) for _, v in statuses if int(v["TickPeriodUs"]) > 0]
    warnings: list[str] = []
    if periods:
        period_us = max(set(periods), key=periods.count)
    else:
        period_us = DEFAULT_TICK_PERIOD_US
        warnings.append(
            f"no STATUS with TickPeriodUs in the log: assuming a tick period of {period_us} us"
        )
    if not statuses:
        warnings.append("no STATUS in the log: clock state unknown, every sample is used")

    # events (tick, gait seq or -1, state or -1) in tick order; GAIT_STATUS takes the last tick
    gaits: dict[int, GaitValues] = {}
    events: list[tuple[int, int, int]] = []
    last_tick = 0
    for i, (kind, v, _) in enumerate(records):
        known = full[i]
        if known is not None:
            last_tick = known
        if kind == "GAIT_STATUS":
            seq = int(v["ActiveGaitSeq"])
            if seq != 0 or float(v["ActiveOmega"]) > 0.0:  # all zero: no gait accepted yet
                gaits[seq] = GaitValues(
                    seq,
                    float(v["ActiveThetaS"]),
                    float(v["ActiveTheta0"]),
                    float(v["ActiveDutyCycle"]),
                    float(v["ActiveOmega"]),
                )
            events.append((last_tick, seq, -1))
        elif kind == "STATUS":
            events.append((last_tick, int(v["ActiveGaitSeq"]), int(v["State"])))
        elif kind == "CLOCK_TELEM":
            events.append((last_tick, int(v["ActiveGaitSeq"]), -1))
    ev = np.asarray(events, dtype=np.int64).reshape(-1, 3)
    ev = ev[np.argsort(ev[:, 0], kind="stable")]
    timeline = _Timeline(ev[:, 0], _forward_fill(ev[:, 1]), _forward_fill(ev[:, 2]), bool(statuses))

    motor = [(full[i], v, ts) for i, (k, v, ts) in enumerate(records) if k == "MOTOR_TELEM"]
    legs = [
        _leg_samples([r for r in motor if int(r[1]["MotorIndex"]) == leg], period_us, timeline)
        for leg in range(N_LEGS)
    ]
    has_seq = bool(events)
    if not has_seq:
        warnings.append(
            "no ActiveGaitSeq in the log (no STATUS, GAIT_STATUS, CLOCK_TELEM): one segment"
        )
    states = np.asarray(
        sorted((int(t), int(v["State"])) for t, v in statuses if t is not None), dtype=np.int64
    ).reshape(-1, 2)
    bench = np.asarray(
        sorted(
            (full[i] * period_us * 1e-6, v["position_m"])  # type: ignore[operator]
            for i, (k, v, _) in enumerate(records)
            if k == "BENCH_BODY" and full[i] is not None
        ),
        dtype=np.float64,
    ).reshape(-1, 2)
    return TelemetryLog(
        path,
        node,
        period_us,
        legs,
        gaits,
        len(records),
        undecodable,
        has_status=bool(statuses),
        has_gait_seq=has_seq,
        warnings=warnings,
        states=states,
        bench=bench,
    )


@dataclass(frozen=True)
class _Timeline:
    """Gait seq and state events sorted by tick, forward-filled (-1: not known yet)."""

    tick: NDArray[np.int64]
    seq: NDArray[np.int64]
    state: NDArray[np.int64]
    has_status: bool

    def at(self, ticks: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Gait seq (-1 unknown) and running flag at each tick."""
        idx = np.searchsorted(self.tick, ticks, side="right") - 1
        valid = idx >= 0
        safe = np.clip(idx, 0, None)
        if self.tick.size == 0:
            return np.full(ticks.shape, -1, dtype=np.int64), np.full(ticks.shape, True)
        seq = np.where(valid, self.seq[safe], -1)
        if not self.has_status:
            return seq, np.ones(ticks.shape, dtype=bool)
        return seq, np.isin(np.where(valid, self.state[safe], -1), RUNNING_STATES)


def _leg_samples(
    rows: list[tuple[int | None, dict, float]], period_us: int, timeline: _Timeline
) -> LegSamples:
    """One leg's samples in tick order (duplicates dropped), unwrapped, with gait and state.

    Time is the full tick times the period: the same time base for every leg (frame
    timestamps are not used: .asc and .blf store them relative to the first frame).
    """
    tick = np.asarray([r[0] for r in rows], dtype=np.int64)
    wrapped = np.asarray([r[1]["LegAngle"] for r in rows], dtype=np.float64)
    vel = np.asarray([r[1]["LegVelocity"] for r in rows], dtype=np.float64)
    pwm = np.asarray([r[1]["Pwm"] for r in rows], dtype=np.float64)
    err = np.asarray([r[1]["TrackingError"] for r in rows], dtype=np.float64)
    order = np.argsort(tick, kind="stable")
    keep = order[np.concatenate([[True], np.diff(tick[order]) > 0])] if tick.size else order
    tick, wrapped, vel, pwm, err = tick[keep], wrapped[keep], vel[keep], pwm[keep], err[keep]
    t_s = (tick * (period_us * 1e-6)).astype(np.float64)
    seq, running = timeline.at(tick)
    angle = unwrap_with_velocity(t_s, wrapped, vel)
    return LegSamples(tick, t_s, angle, vel, seq, running, pwm, err)


def _forward_fill(a: NDArray[np.int64]) -> NDArray[np.int64]:
    """Replace -1 entries by the last value that was not -1 (leading -1 stay)."""
    if a.size == 0:
        return a
    idx = np.where(a >= 0, np.arange(a.size), -1)
    np.maximum.accumulate(idx, out=idx)
    return np.where(idx >= 0, a[np.clip(idx, 0, None)], -1)


def unwrap_with_velocity(
    t_s: NDArray[np.float64], wrapped_rad: NDArray[np.float64], velocity_rad_s: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Multi-turn angle [rad] from wrapped samples, the branch picked by the measured velocity.

    Between samples k and k+1 the change is ``raw + 2 pi n`` with n chosen so that it is closest
    to ``(v_k + v_{k+1}) / 2 * (t_{k+1} - t_k)``.
    """
    if wrapped_rad.size == 0:
        return wrapped_rad.astype(np.float64)
    raw = np.diff(wrapped_rad)
    expected = 0.5 * (velocity_rad_s[1:] + velocity_rad_s[:-1]) * np.diff(t_s)
    n = np.round((expected - raw) / (2.0 * np.pi))
    return wrapped_rad[0] + np.concatenate([[0.0], np.cumsum(raw + 2.0 * np.pi * n)])
