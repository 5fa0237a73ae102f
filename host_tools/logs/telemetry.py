# over ~450 lines: one log reader; the legs, the load, the strokes and the gait trace are built from the same decoded arrays and ticks
"""A node's telemetry from a recorded log (.log, .asc, .blf, .csv): :func:`read_log`.

The log is read with :func:`host_tools.logs.read.read_frames` (python-can's readers; a malformed
``.log`` line is skipped and counted, a cut log is read up to the cut and reported in
``warnings``) into arrays (:class:`~host_tools.logs.read.FrameArrays`), and the frames of the chosen node are decoded
all at once by the host's one decoder (:class:`host_tools.logs.decode.ArrayDecoder`: numpy
columns named as the records' fields, the same values as one frame's decode; the ids in the DBC
are node 1's; a frame belongs to message type ``msg_type_of(id)`` of node ``node_of(id)``,
``firmware.dbc``). From MOTOR_TELEM, STATUS, GAIT_STATUS and CLOCK_TELEM it reconstructs, in
numpy over all samples:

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
  ActiveGaitSeq the gait is unknown (-1) -- the plant does not need it;
* from LOAD_TELEM (when the log has it): each leg's estimated load torque and its phase
  (``TelemetryLog.load``) and every finished stroke with its ground class
  (``TelemetryLog.strokes``); from GAIT_STATUS, the gait in use over time with the adaptive
  mode's flag, table bin and change count (``TelemetryLog.gait_trace``). A log without
  them (recorded before sandbot-4, its GAIT_STATUS 7 bytes) reads as before, these empty.

Nothing here depends on the emulator: any log that follows the DBC works, a real robot's too.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import cantools
import numpy as np
from numpy.typing import NDArray

from firmware import DBC_PATH
from firmware.dbc import NODE_BITS, NODE_MASK, database, msg_type_of
from host_tools.errors import LogReadError, TelemetryError
from host_tools.logs.decode import ArrayDecoder, min_length
from host_tools.logs.messages import LOAD_PAGES, TICK_LO_BITS, field_names, tick_lo_step
from host_tools.logs.read import FrameArrays, LogHealth, read_frames

SUFFIXES = (".log", ".asc", ".blf", ".csv")
N_LEGS = 6
RUNNING_STATES = (3, 4)  # State.RUN, State.STOPPING (values from the DBC's State table)
#: Tick period assumed when no STATUS frame gives TickPeriodUs [us] (the firmware's default).
DEFAULT_TICK_PERIOD_US = 1000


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
class LoadSamples:
    """One leg's LOAD_TELEM samples, in tick order, duplicates dropped. Arrays of equal length."""

    tick: NDArray[np.int64]  # full firmware tick
    t_s: NDArray[np.float64]  # time [s]
    torque_n_m: NDArray[np.float64]  # estimated external load [N m], leg coordinates
    phase: NDArray[np.int64]  # 0 air, 1 slow phase in the ground, 2 fast (LOAD_PHASES)


def _empty(dtype: type = np.float64) -> NDArray:
    return np.zeros(0, dtype=dtype)


@dataclass
class Strokes:
    """Every LOAD_TELEM stroke event (a leg finished a stroke), in tick order. Arrays of equal
    length; ``ground_class`` holds GroundClass values (0 NO_CONTACT, 1 SOLID, 2 FLUID, 3
    UNKNOWN)."""

    tick: NDArray[np.int64] = field(default_factory=lambda: _empty(np.int64))
    t_s: NDArray[np.float64] = field(default_factory=_empty)
    leg: NDArray[np.int64] = field(default_factory=lambda: _empty(np.int64))
    ground_class: NDArray[np.int64] = field(default_factory=lambda: _empty(np.int64))
    resistance_n_m: NDArray[np.float64] = field(default_factory=_empty)  # [N/m]
    solid_score_n_m: NDArray[np.float64] = field(default_factory=_empty)  # [N m]
    count: NDArray[np.int64] = field(default_factory=lambda: _empty(np.int64))  # mod 256
    table_bin: NDArray[np.int64] = field(default_factory=lambda: _empty(np.int64))


@dataclass
class GaitTrace:
    """Every GAIT_STATUS, in tick order (each at the latest full tick known before it): the
    gait in use over time, the adaptive mode's flag and table bin, and the board's count of
    gait changes (-1 where a sandbot-3 frame has none). Arrays of equal length."""

    t_s: NDArray[np.float64] = field(default_factory=_empty)
    theta_s: NDArray[np.float64] = field(default_factory=_empty)  # [rad]
    theta_0: NDArray[np.float64] = field(default_factory=_empty)  # [rad]
    duty: NDArray[np.float64] = field(default_factory=_empty)  # [1]
    omega: NDArray[np.float64] = field(default_factory=_empty)  # [rad/s]
    adaptive: NDArray[np.bool_] = field(default_factory=lambda: _empty(np.bool_))
    table_bin: NDArray[np.int64] = field(default_factory=lambda: _empty(np.int64))
    changes: NDArray[np.int64] = field(default_factory=lambda: _empty(np.int64))

    @property
    def has_changes(self) -> bool:
        """Some GAIT_STATUS carried GaitChanges (sandbot-4 and later)."""
        return bool((self.changes >= 0).any())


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
    #: LOAD_TELEM per leg (index = leg 0..5; empty arrays: none in the log)
    load: list[LoadSamples] = field(default_factory=list)
    strokes: Strokes = field(default_factory=Strokes)  # LOAD_TELEM stroke events
    gait_trace: GaitTrace = field(default_factory=GaitTrace)  # GAIT_STATUS over time

    @property
    def has_load(self) -> bool:
        """The log holds LOAD_TELEM load samples of this node."""
        return any(leg.tick.size for leg in self.load)


def load_dbc(dbc_path: Path | str = DBC_PATH) -> cantools.database.can.Database:
    """The protocol database (cantools); the shipped DBC is parsed once per process."""
    if Path(dbc_path) == DBC_PATH:
        return database()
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


#: message kinds read_log decodes, in the code order of ``_Records.kind``
_KINDS = ("MOTOR_TELEM", "STATUS", "GAIT_STATUS", "CLOCK_TELEM", "BENCH_BODY", "LOAD_TELEM")
MOTOR, STATUS, GAIT, CLOCK, BENCH, LOAD = range(len(_KINDS))
_MASK = (1 << TICK_LO_BITS) - 1


@dataclass(frozen=True)
class _Records:
    """The decoded frames of one node, in log order: ``kind[i]`` (index into ``_KINDS``)
    and, per kind, the rows of that kind (``rows[k]``: indices into ``kind``, ascending)
    with their signals under the records' field names (``values[k][name]``, one value per
    row)."""

    kind: NDArray[np.int64]
    rows: list[NDArray[np.int64]]
    values: list[dict[str, NDArray]]


@functools.cache
def _decoders(dbc_path: str) -> tuple[ArrayDecoder, ...]:
    db = load_dbc(dbc_path)
    out = []
    for name in _KINDS:
        m = db.get_message_by_name(name)
        out.append(ArrayDecoder(m, field_names(m), min_length(name)))
    return tuple(out)


def read_log(path: Path | str, node: int = 1, dbc_path: Path | str = DBC_PATH) -> TelemetryLog:
    """Read and decode a telemetry log of ``node`` (1..15). Raises :class:`TelemetryError`."""
    path = Path(path)
    if not 1 <= node <= 15:
        raise TelemetryError(f"node {node} out of range; allowed 1..15")
    _check_path(path)
    health = LogHealth(str(path))
    try:
        frames = FrameArrays.from_messages(read_frames(path, health))
    except TelemetryError:
        raise
    except LogReadError as exc:
        raise TelemetryError(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - corrupt file: report, no traceback
        raise TelemetryError(f"cannot read {path}: {exc}") from exc
    records, undecodable = _decode(path, frames, node, _decoders(str(dbc_path)))
    log = _reconstruct(path, node, records, undecodable)
    log.damage = health.warnings()
    log.warnings[:0] = log.damage
    if undecodable:
        log.warnings.append(f"{undecodable} frame(s) of node {node} did not decode (skipped)")
    return log


def _decode(
    path: Path, frames: FrameArrays, node: int, decoders: tuple[ArrayDecoder, ...]
) -> tuple[_Records, int]:
    """The frames of ``node`` that decode as MOTOR_TELEM, STATUS, GAIT_STATUS, CLOCK_TELEM,
    LOAD_TELEM (standard ids, neither error nor remote frames) or BENCH_BODY (the bench's
    29-bit id), and how many of the board's did not decode."""
    ids = frames.can_id
    mine = (ids & NODE_MASK) == node
    bench_type = msg_type_of(decoders[BENCH].frame_id)
    is_bench = frames.extended & ((ids >> NODE_BITS) == bench_type) & mine
    plain = mine & ~(frames.error | frames.remote | frames.extended)
    kind = np.full(len(frames), -1, dtype=np.int64)
    undecodable = 0
    decoded = []
    for k, dec in enumerate(decoders):
        if k == BENCH:
            sel = np.flatnonzero(is_bench)
        else:
            sel = np.flatnonzero(plain & ((ids >> NODE_BITS) == msg_type_of(dec.frame_id)))
        d = dec.decode(frames.payload[sel], frames.length[sel])
        if k == BENCH and not d.ok.all():  # a bench frame that does not decode: unreadable
            bad = int(sel[np.flatnonzero(~d.ok)[0]])
            raise TelemetryError(
                f"cannot read {path}: BENCH_BODY frame {bad + 1} has {frames.length[bad]} "
                f"bytes instead of {dec.length}"
            )
        undecodable += int((~d.ok).sum())
        kind[sel[d.ok]] = k
        values = {name: v[d.ok] for name, v in d.values.items()}
        values |= {f"has_{name}": h[d.ok] for name, h in d.present.items() if not h[d.ok].all()}
        decoded.append((sel[d.ok], values))
    keep = np.flatnonzero(kind >= 0)  # the records, in log order
    rows = [np.searchsorted(keep, at) for at, _ in decoded]
    return _Records(kind[keep], rows, [v for _, v in decoded]), undecodable


def _full_ticks(r: _Records) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """(full tick, known) of every record: STATUS.Tick, or a TickLo extended to the value
    nearest the latest full tick before it in log order; samples before the first STATUS are
    anchored backwards from it. GAIT_STATUS carries none (known False)."""
    n = r.kind.shape[0]
    lo = np.zeros(n, dtype=np.int64)
    for k, name in ((MOTOR, "tick_lo"), (CLOCK, "tick_lo"), (BENCH, "tick_lo"), (LOAD, "tick_lo")):
        lo[r.rows[k]] = r.values[k][name]
    status_tick = np.zeros(n, dtype=np.int64)
    status_tick[r.rows[STATUS]] = r.values[STATUS]["tick"]
    lo[r.rows[STATUS]] = r.values[STATUS]["tick"] & _MASK
    has = np.flatnonzero(r.kind != GAIT)  # records that carry a tick, in log order
    is_status = r.kind[has] == STATUS
    full_has = np.zeros(has.shape[0], dtype=np.int64)
    if has.size:
        lo_h = lo[has]
        # forward: from each STATUS (or the first record), the nearest-value steps of TickLo
        step = np.zeros(has.shape[0], dtype=np.int64)
        step[1:] = tick_lo_step(lo_h[1:], lo_h[:-1])
        walked = np.cumsum(step)
        start = np.where(is_status | (np.arange(has.shape[0]) == 0), np.arange(has.shape[0]), 0)
        np.maximum.accumulate(start, out=start)
        base = np.where(is_status, status_tick[has], lo_h)  # no STATUS yet: TickLo as is
        full_has = base[start] + walked - walked[start]
        first = np.flatnonzero(is_status)
        if first.size and first[0] > 0:  # backwards from the first STATUS
            f = int(first[0])
            back = tick_lo_step(lo_h[:f], lo_h[1 : f + 1])
            full_has[:f] = full_has[f] + np.cumsum(back[::-1])[::-1]
    full = np.zeros(n, dtype=np.int64)
    full[has] = full_has
    known = np.zeros(n, dtype=bool)
    known[has] = True
    return full, known


def _gaits(gs: dict[str, NDArray]) -> dict[int, GaitValues]:
    """The gaits GAIT_STATUS reported, by sequence number."""
    gaits: dict[int, GaitValues] = {}
    for seq, ts, t0, dc, om in zip(
        gs["gait_seq"].tolist(), gs["theta_s"].tolist(), gs["theta_0"].tolist(),
        gs["duty_cycle"].tolist(), gs["omega"].tolist(), strict=True,
    ):  # fmt: skip
        if seq != 0 or om > 0.0:  # all zero: no gait accepted yet
            gaits[seq] = GaitValues(seq, ts, t0, dc, om)
    return gaits


def _timeline(
    r: _Records, full: NDArray[np.int64], known: NDArray[np.bool_], has_status: bool
) -> _Timeline:
    """The gait and state events (GAIT_STATUS, STATUS, CLOCK_TELEM) in tick order (log order
    among equal ticks); a GAIT_STATUS takes the latest full tick known before it."""
    idx = np.where(known, np.arange(known.shape[0]), -1)
    np.maximum.accumulate(idx, out=idx)
    last_tick = np.where(idx >= 0, full[np.clip(idx, 0, None)], 0)  # 0 before any
    gs, st, clock = r.values[GAIT], r.values[STATUS], r.values[CLOCK]
    ev_rows = np.concatenate([r.rows[GAIT], r.rows[STATUS], r.rows[CLOCK]])
    ev_seq = np.concatenate([gs["gait_seq"], st["gait_seq"], clock["gait_seq"]]).astype(np.int64)
    ev_state = np.concatenate(
        [np.full(r.rows[GAIT].size, -1), st["state"], np.full(r.rows[CLOCK].size, -1)]
    ).astype(np.int64)
    in_log_order = np.argsort(ev_rows, kind="stable")
    ev = np.stack([last_tick[ev_rows], ev_seq, ev_state], axis=1)[in_log_order].reshape(-1, 3)
    ev = ev[np.argsort(ev[:, 0], kind="stable")]
    return _Timeline(ev[:, 0], _forward_fill(ev[:, 1]), _forward_fill(ev[:, 2]), has_status)


def _reconstruct(path: Path, node: int, r: _Records, undecodable: int) -> TelemetryLog:
    full, known = _full_ticks(r)
    st = r.values[STATUS]
    st_tick = full[r.rows[STATUS]]
    periods = [p for p in st["tick_period_us"].tolist() if p > 0]
    warnings: list[str] = []
    if periods:
        period_us = max(set(periods), key=periods.count)
    else:
        period_us = DEFAULT_TICK_PERIOD_US
        warnings.append(
            f"no STATUS with TickPeriodUs in the log: assuming a tick period of {period_us} us"
        )
    has_status = bool(r.rows[STATUS].size)
    if not has_status:
        warnings.append("no STATUS in the log: clock state unknown, every sample is used")

    timeline = _timeline(r, full, known, has_status)

    m = r.values[MOTOR]
    m_tick = full[r.rows[MOTOR]]
    legs = []
    for leg in range(N_LEGS):
        sel = m["motor_index"] == leg
        legs.append(
            _leg_samples(
                m_tick[sel],
                m["leg_angle"][sel],
                m["leg_velocity"][sel],
                m["pwm"][sel],
                m["tracking_error"][sel],
                period_us,
                timeline,
            )  # fmt: skip
        )
    has_seq = bool(timeline.tick.size)
    if not has_seq:
        warnings.append(
            "no ActiveGaitSeq in the log (no STATUS, GAIT_STATUS, CLOCK_TELEM): one segment"
        )
    states = np.stack([st_tick, st["state"].astype(np.int64)], axis=1).reshape(-1, 2)
    states = states[np.lexsort((states[:, 1], states[:, 0]))]
    b_time = full[r.rows[BENCH]] * period_us * 1e-6
    bench = np.stack([b_time, r.values[BENCH]["position"]], axis=1).reshape(-1, 2)
    bench = bench[np.lexsort((bench[:, 1], bench[:, 0]))].astype(np.float64)
    load, strokes = _load(r.values[LOAD], full[r.rows[LOAD]], period_us)
    return TelemetryLog(
        path,
        node,
        period_us,
        legs,
        _gaits(r.values[GAIT]),
        int(r.kind.shape[0]),
        undecodable,
        has_status=has_status,
        has_gait_seq=has_seq,
        warnings=warnings,
        states=states,
        bench=bench,
        load=load,
        strokes=strokes,
        gait_trace=_gait_trace(r, full, known, period_us),
    )


def _load(
    v: dict[str, NDArray], tick: NDArray[np.int64], period_us: int
) -> tuple[list[LoadSamples], Strokes]:
    """Each leg's load samples and the stroke events of the LOAD_TELEM rows ``v`` (their
    full ``tick``), in tick order; a leg's duplicate ticks dropped."""
    per_s = period_us * 1e-6
    page = v["page"].astype(np.int64)
    times = (tick * per_s).astype(np.float64)
    legs = []
    for leg in range(N_LEGS):
        sel = page == (LOAD_PAGES["LEGS_0_2"] if leg < 3 else LOAD_PAGES["LEGS_3_5"])
        t, torque = tick[sel], v[f"torque_{leg}"][sel].astype(np.float64)
        phase = v[f"phase_{leg}"][sel].astype(np.int64)
        order = np.argsort(t, kind="stable")
        keep = order[np.concatenate([[True], np.diff(t[order]) > 0])] if t.size else order
        legs.append(LoadSamples(t[keep], times[sel][keep], torque[keep], phase[keep]))
    sel = np.flatnonzero(page == LOAD_PAGES["STROKE"])
    sel = sel[np.argsort(tick[sel], kind="stable")]
    strokes = Strokes(
        tick[sel], times[sel], v["leg"][sel].astype(np.int64),
        v["ground_class"][sel].astype(np.int64), v["resistance"][sel].astype(np.float64),
        v["solid_score"][sel].astype(np.float64), v["count"][sel].astype(np.int64),
        v["table_bin"][sel].astype(np.int64),
    )  # fmt: skip
    return legs, strokes


def _gait_trace(
    r: _Records, full: NDArray[np.int64], known: NDArray[np.bool_], period_us: int
) -> GaitTrace:
    """The GAIT_STATUS rows in tick order, each at the latest full tick known before it."""
    idx = np.where(known, np.arange(known.shape[0]), -1)
    np.maximum.accumulate(idx, out=idx)
    rows = r.rows[GAIT]
    at = idx[rows]
    tick = np.where(at >= 0, full[np.clip(at, 0, None)], 0)
    order = np.argsort(tick, kind="stable")
    g = r.values[GAIT]
    changes = g["changes"].astype(np.int64)
    if "has_changes" in g:  # sandbot-3 frames (7 bytes) among them: no count
        changes = np.where(g["has_changes"], changes, -1)
    return GaitTrace(
        (tick * (period_us * 1e-6)).astype(np.float64)[order], g["theta_s"][order].astype(np.float64),
        g["theta_0"][order].astype(np.float64), g["duty_cycle"][order].astype(np.float64),
        g["omega"][order].astype(np.float64), g["adaptive"][order].astype(bool),
        g["table_bin"][order].astype(np.int64), changes[order],
    )  # fmt: skip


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
    tick: NDArray[np.int64],
    wrapped: NDArray[np.float64],
    vel: NDArray[np.float64],
    pwm: NDArray[np.float64],
    err: NDArray[np.float64],
    period_us: int,
    timeline: _Timeline,
) -> LegSamples:
    """One leg's samples (full tick, wrapped angle [rad], velocity [rad/s], PWM duty,
    tracking error [rad], in log order) in tick order, duplicates dropped, unwrapped, with
    gait and state.

    Time is the full tick times the period: the same time base for every leg (frame
    timestamps are not used: .asc and .blf store them relative to the first frame).
    """
    tick = np.asarray(tick, dtype=np.int64)
    wrapped, vel, pwm, err = (np.asarray(a, dtype=np.float64) for a in (wrapped, vel, pwm, err))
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
