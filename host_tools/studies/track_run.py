"""``sandbot track``: one robot, a fixed gait or the adaptive mode from it, over a track of
ground patches, over CAN.

What runs: the demo's board (:class:`host_tools.studies.demo.LockstepBoard`: an
:class:`~emulator.emulator.Emulator` and a :class:`~host_tools.hil.rig.TerrainRig` stepped
in lockstep with the host's :class:`~host_tools.client.sandbot_client.SandbotClient` on one
in-process virtual bus, paced and leashed to the host), its rig laid over the track. The
host does what an operator does: CONFIG_COMM (the demo's long watchdog, heartbeats on all
along), the gait, RUN (through STAND), with ``adaptive`` the adaptive gait mode (ADAPT_CMD
while the board stands: the mode starts with RUN, before the clock's first step), S emulated seconds of RUN,
then STOP (the cycle finished, IDLE; the stop ends the mode): no run ends with the robot in
motion. In the mode the host records every gait GAIT_STATUS reports.

What is measured (:func:`measure_track`, the one measurement of a run over a track): the
bench's body position (the rig's) from the tick the board entered RUN to S seconds later,
sampled every tick. ``distance_m`` is the body's advance over that window, ``speed_m_s`` the
distance over the window's S seconds; the stand-up before RUN and the stopping cycle after
the window are not measured, and no cycle is skipped after RUN (the start from standing is
part of the run). The host learns the RUN tick from the first CLOCK_TELEM whose master phase
has left the posture's 0: that tick less the phase's ticks (the clock starts at phase 0 on
the RUN tick and advances a fixed increment per tick).
"""

from __future__ import annotations

import gc
import math
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from emulator.compiles import compile_progress
from firmware.config import FirmwareConfig, Gait, validate_gait
from firmware.states import ResultCode, State
from host_tools.client.frames import ClockSample, MotorSample
from host_tools.errors import DemoError
from host_tools.plant.forces import ANISOTROPIC
from host_tools.plant.terrain import Track
from host_tools.studies.demo import LockstepBoard, warm_up_kernels
from host_tools.studies.demo_report import WATCHDOG_MS
from host_tools.studies.sweep import ADAPT_STEP, track_model_speed

#: [s] longest run: emulated seconds of RUN a track run may ask for
MAX_SECONDS = 600.0
#: [Hz] MOTOR_TELEM and CLOCK_TELEM rate the run sets over CAN (the demo's)
TELEMETRY_HZ = 200
#: [rad/s] a leg slower than this at the end is at rest
REST_LEG_SPEED_RAD_S = 0.05
#: [s] emulated, longest the host waits in IDLE for the legs to come to rest
REST_WAIT_S = 5.0


def check_seconds(seconds: float) -> float:
    """``seconds`` as a float, or ValueError naming the allowed range (0, MAX_SECONDS]."""
    s = float(seconds)
    if not (math.isfinite(s) and 0.0 < s <= MAX_SECONDS):
        raise ValueError(f"seconds must be in (0, {MAX_SECONDS:g}] s (got {seconds!r})")
    return s


def check_gait(gait: Gait, cfg: FirmwareConfig | None = None) -> None:
    """ValueError naming the firmware's reason (and its ranges) if ``cfg``'s firmware
    (default: the board's default configuration) would refuse ``gait``."""
    code = validate_gait(gait, cfg if cfg is not None else FirmwareConfig())
    if code != ResultCode.ACCEPTED:
        raise ValueError(
            f"the firmware refuses the gait {gait_dict(gait)}: {code.name} (allowed theta_s "
            "[0, 2] rad, theta_0 [-2, 2] rad, d_c [0.05, 0.95], omega (0, 20] rad/s, and "
            "both phases' leg speed within the board's max_leg_speed)"
        )


def gait_dict(g: Gait) -> dict[str, float]:
    return {"theta_s": g.theta_s, "theta_0": g.theta_0, "d_c": g.d_c, "omega": g.omega}


# ---- the measurement ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PatchVisit:
    """One stay of the body on one patch (in the order met)."""

    patch: int  # index into the track's patches
    phi: float
    entered_s: float  # [s] since the window's start
    time_s: float  # [s] spent on the patch (within the window)
    distance_m: float  # [m] advanced on it


@dataclass(frozen=True)
class TrackMeasurement:
    """Distance and speed over a measured window of a run over a track."""

    distance_m: float
    measured_s: float
    speed_m_s: float
    #: boundaries between patches crossed forward, less those crossed back (from the
    #: window's ends; 0 on a one-patch track, whose boundary leads onto the same ground)
    patches_crossed: int
    #: each stay on a patch, in order (empty when the samples were only the window's ends)
    visits: tuple[PatchVisit, ...]
    time_by_phi_s: dict[float, float]  # [s] time on ground of each phi

    def to_dict(self) -> dict[str, Any]:
        return {
            "distance_m": self.distance_m,
            "measured_s": self.measured_s,
            "speed_m_s": self.speed_m_s,
            "patches_crossed": self.patches_crossed,
            "time_by_phi_s": {f"{phi:g}": t for phi, t in self.time_by_phi_s.items()},
            "patch_visits": [vars(v) for v in self.visits],
        }


def _global_patch(track: Track, x_m: np.ndarray) -> np.ndarray:
    """Each position's patch counted along the whole track (repetition * patches + index):
    the index is the one :meth:`Track.patch_at` gives."""
    rep, index = track.locate(x_m)
    return rep * len(track.patches) + index


def measure_track(positions_m: ArrayLike, sample_s: float, track: Track) -> TrackMeasurement:
    """THE measurement of a run over ``track``: ``positions_m`` [m] is the body's position
    sampled every ``sample_s`` [s], the first at the window's start (the RUN tick), the last
    at its end; distance = last - first, speed = distance / window length.

    The time per patch comes from the samples (each interval counted on the patch its first
    sample is on), so it needs fine samples (every tick); a batch lane's meter that holds only
    the window's ends passes ``[x0, x1]`` with ``sample_s`` = the window's length and gets the
    same distance, speed and crossings (no visits)."""
    x = np.asarray(positions_m, dtype=np.float64).ravel()
    if x.size < 2 or not sample_s > 0:
        raise ValueError("a measurement needs at least two samples and a positive spacing")
    measured_s = (x.size - 1) * float(sample_s)
    distance = float(x[-1] - x[0])
    g = _global_patch(track, x)
    n = len(track.patches)
    visits: list[PatchVisit] = []
    by_phi: dict[float, float] = {}
    if x.size > 2:
        index = g % n
        starts = np.flatnonzero(np.r_[True, index[1:-1] != index[:-2]])  # over intervals
        bounds = np.r_[starts, x.size - 1]
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            i = int(index[a])
            phi = track.patches[i].phi
            dt = (b - a) * float(sample_s)
            visits.append(PatchVisit(i, phi, a * float(sample_s), dt, float(x[b] - x[a])))
            by_phi[phi] = by_phi.get(phi, 0.0) + dt
    return TrackMeasurement(
        distance_m=distance,
        measured_s=measured_s,
        speed_m_s=distance / measured_s,
        patches_crossed=int(g[-1] - g[0]) if n > 1 else 0,
        visits=tuple(visits),
        time_by_phi_s=by_phi,
    )


# ---- the run ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrackRun:
    """What :func:`run_track` measured, with what it ran."""

    track: Track
    gait_name: str | None
    gait: Gait  # as the board holds it (GAIT_CMD's steps)
    seconds: float
    measurement: TrackMeasurement
    model_speed_m_s: float  # the closed-form model's time-weighted speed over the track
    run_tick: int  # the firmware tick RUN was entered
    final_state: str  # the board's state at the end (IDLE)
    final_leg_speed_rad_s: float  # fastest leg in the last MOTOR_TELEM after the rest
    emulated_s: float
    wall_s: float
    run_wall_s: float
    compile_s: float
    log_path: str | None
    adaptive: bool = False
    #: with ``adaptive``: each gait GAIT_STATUS reported in the mode, in order, the first
    #: the gait it started from (theta_s, theta_0, d_c, table_bin, changes: the board's
    #: count mod 256, tick: the host's last STATUS tick when it was seen). GAIT_STATUS comes
    #: every 100 ms and the mode changes at most once a cycle (>= 314 ms), so none is missed
    gaits_seen: tuple[dict[str, float], ...] = ()

    @property
    def adapt_changes(self) -> int:
        """Gait changes the mode made, by the board's count in GAIT_STATUS."""
        if not self.gaits_seen:
            return 0
        first, last = self.gaits_seen[0]["changes"], self.gaits_seen[-1]["changes"]
        return (int(last) - int(first)) % 256

    def to_dict(self) -> dict[str, Any]:
        m = self.measurement
        return {
            "distance_m": m.distance_m,
            "speed_m_s": m.speed_m_s,
            "measured_s": m.measured_s,
            "measured": "from the RUN tick, every tick, for --seconds",
            "seconds": self.seconds,
            "track": self.track.to_dict(),
            "gait": {"name": self.gait_name, **gait_dict(self.gait)},
            "adaptive": self.adaptive,
            "gait_changes": self.adapt_changes if self.adaptive else 0,
            "gaits_seen": [dict(g) for g in self.gaits_seen],
            "model_speed_m_s": self.model_speed_m_s,
            "patches_crossed": m.patches_crossed,
            "time_by_phi_s": m.to_dict()["time_by_phi_s"],
            "patch_visits": m.to_dict()["patch_visits"],
            "run_tick": self.run_tick,
            "final_state": self.final_state,
            "final_leg_speed_rad_s": self.final_leg_speed_rad_s,
            "at_rest": self.final_state == "IDLE"
            and self.final_leg_speed_rad_s < REST_LEG_SPEED_RAD_S,
            "emulated_s": self.emulated_s,
            "wall_s": self.wall_s,
            "run_wall_s": self.run_wall_s,
            "realtime_ratio": self.emulated_s / self.run_wall_s if self.run_wall_s > 0 else None,
            "compile_s": self.compile_s,
            "log_path": self.log_path,
        }


class _TrackBoard(LockstepBoard):
    """The demo's board with its rig laid over ``track``: the same lockstep, pacing and
    leash, and the body's position every tick."""

    def __init__(self, log_path: Path, telemetry_hz: int, track: Track) -> None:
        super().__init__(log_path, telemetry_hz, ANISOTROPIC, track)
        self.tick_us = int(self.emulator.board.tick_us)
        self.first_tick: int | None = None
        self.positions: list[float] = []

    def take_history(self) -> None:
        """Move the rig's recorded rows into :attr:`positions` (one per tick from
        :attr:`first_tick`), so a long run keeps one float per tick. The board's thread
        appends while this takes from the front: each list operation is atomic."""
        history = self.rig.history
        if history is None:
            return
        n = len(history)
        rows = history[:n]
        del history[:n]
        for t_us, _, pos in rows:
            tick = int(t_us) // self.tick_us
            if self.first_tick is None:
                self.first_tick = tick
            elif tick != self.first_tick + len(self.positions):
                raise DemoError(f"the rig's trace skipped to tick {tick}")
            self.positions.append(float(pos[0]))


def run_track(
    track: Track,
    gait: Gait,
    seconds: float,
    *,
    gait_name: str | None = None,
    log_path: Path | str | None = None,
    telemetry_hz: int = TELEMETRY_HZ,
    say: Callable[[str], object] | None = None,
    clock: Callable[[], float] = time.perf_counter,
    adaptive: bool = False,
) -> TrackRun:
    """Run ``gait`` (``adaptive``: the adaptive mode from it) for ``seconds`` emulated
    seconds of RUN over ``track`` (module doc) and measure it. ``log_path``: keep the
    candump log of every frame there (None: a temporary file, removed). ValueError for a
    gait the firmware refuses or seconds out of range."""
    seconds = check_seconds(seconds)
    check_gait(gait)
    if say is None:
        say = _say_on_stderr
    wall0 = clock()
    with compile_progress(say, lines=True, clock=clock) as compiles:
        warm_up_kernels(telemetry_hz)
        compile_s = compiles.seconds
        with tempfile.TemporaryDirectory(prefix="sandbot-track-") as tmp:
            log = Path(log_path) if log_path is not None else Path(tmp) / "track.log"
            board = _TrackBoard(log, telemetry_hz, track)
            gc.freeze()  # as the demo: what exists now lives until the run ends
            run_start = clock()
            try:
                board.thread.start()
                held, run_tick, final, seen = _drive(board, gait, seconds, telemetry_hz, adaptive)
            finally:
                board.halt()
                run_wall = clock() - run_start - (compiles.seconds - compile_s)
                _, emulated_s = board.close()
                gc.unfreeze()
            board.check()
            board.take_history()
    measurement = _measure(board, run_tick, seconds, track)
    model = track_model_speed(
        np.array(held.theta_s), np.array(held.theta_0), np.array(held.d_c),
        np.array(held.omega), ANISOTROPIC, track, False,
    )  # fmt: skip
    state, leg_speed = final
    return TrackRun(
        track=track,
        gait_name=gait_name,
        gait=held,
        seconds=seconds,
        measurement=measurement,
        model_speed_m_s=float(model),
        run_tick=run_tick,
        final_state=state,
        final_leg_speed_rad_s=leg_speed,
        emulated_s=emulated_s,
        wall_s=clock() - wall0,
        run_wall_s=run_wall,
        compile_s=compiles.seconds,
        log_path=None if log_path is None else str(log_path),
        adaptive=adaptive,
        gaits_seen=seen,
    )


def _say_on_stderr(message: str) -> None:
    print(f"sandbot track: {message}", file=sys.stderr, flush=True)


def _window_ticks(seconds: float, tick_us: int) -> int:
    return round(seconds * 1e6 / tick_us)


def _measure(board: _TrackBoard, run_tick: int, seconds: float, track: Track) -> TrackMeasurement:
    """:func:`measure_track` over the board's trace from ``run_tick`` for ``seconds``."""
    n = _window_ticks(seconds, board.tick_us)
    first = board.first_tick
    if first is None or run_tick < first or run_tick + n >= first + len(board.positions):
        raise DemoError("the rig's trace does not cover the measured window")
    i0 = run_tick - first
    window = board.positions[i0 : i0 + n + 1]
    return measure_track(window, board.tick_us * 1e-6, track)


def _drive(
    board: _TrackBoard, gait: Gait, seconds: float, telemetry_hz: int, adaptive: bool
) -> tuple[Gait, int, tuple[str, float], tuple[dict[str, float], ...]]:
    """The host's side: CONFIG_COMM, the gait, RUN (and the adaptive mode), ``seconds`` of
    RUN (the rig's trace taken meanwhile), STOP to IDLE. Returns the gait the board holds,
    the RUN tick, (the final state, the fastest leg's speed after the rest) and the gaits
    GAIT_STATUS showed in the mode."""
    client = board.client
    bound = 120.0 + 10.0 * seconds  # [s] wall: the board runs at most 25x real time
    client.wait_state(State.IDLE, timeout=60.0)
    client.configure_comm(telemetry_hz=telemetry_hz, watchdog_timeout_ms=WATCHDOG_MS)
    v = client.set_gait(gait).values
    held = Gait(v["theta_s"], v["theta_0"], v["d_c"], v["omega"])
    client.telemetry.drain()
    seen: list[dict[str, float]] = []
    try:
        client.start()
        if adaptive:  # the board stands (RUN pending) or has just begun RUN
            client.set_adaptive(True, max_step=ADAPT_STEP)
        run_tick = _run_tick(board, held, deadline=time.monotonic() + 60.0)
        end_tick = run_tick + _window_ticks(seconds, board.tick_us)
        deadline = time.monotonic() + bound
        while (client.last_tick or 0) < end_tick:
            board.check()
            board.take_history()
            client.telemetry.drain()
            st = client.status
            if st is not None and st.state not in (State.RUN, State.STAND):
                raise DemoError(f"the board left RUN: {st.state.name} (faults {st.faults})")
            if adaptive:
                _note_gait(client.gait_status, client.last_tick, seen)
            if time.monotonic() > deadline:
                raise DemoError(f"the board did not run {seconds:g} s within {bound:.0f} s")
            time.sleep(0.01)
    finally:
        rest = client.rest()  # STOP: the cycle finished, IDLE (or a latched FAULT, PWM 0)
    return held, run_tick, (rest.state.name, _leg_speed_after(board, rest.tick)), tuple(seen)


def _note_gait(status: Any, tick: int | None, seen: list[dict[str, float]]) -> None:
    """Append GAIT_STATUS's gait to ``seen`` if the mode runs and the board's change count
    moved since the last one noted."""
    if status is None or not status.adaptive or status.changes is None:
        return
    if seen and seen[-1]["changes"] == status.changes:
        return
    seen.append({
        "theta_s": status.theta_s, "theta_0": status.theta_0, "d_c": status.d_c,
        "table_bin": status.table_bin, "changes": status.changes, "tick": tick or 0,
    })  # fmt: skip


def _run_tick(board: _TrackBoard, held: Gait, deadline: float) -> int:
    """The tick the board entered RUN, from the first CLOCK_TELEM after it (see module doc)."""
    client = board.client
    period_ticks = 2.0 * math.pi / held.omega * 1e6 / board.tick_us
    while time.monotonic() < deadline:
        board.check()
        board.take_history()
        sample = client.telemetry.get(timeout=0.2)
        if sample is None or not isinstance(sample.record, ClockSample):
            continue
        if sample.record.phase > 0.0:
            return int(sample.tick) - round(sample.record.phase * period_ticks)
    raise DemoError("the board did not enter RUN within 60 s")


def _leg_speed_after(board: _TrackBoard, tick: int) -> float:
    """[rad/s] the fastest leg once at rest: MOTOR_TELEM from ``tick`` on is read until
    every leg's latest speed is below REST_LEG_SPEED_RAD_S (at most REST_WAIT_S emulated
    seconds; then the fastest leg's speed as it was)."""
    client = board.client
    latest: dict[int, float] = {}
    last_tick = tick + round(REST_WAIT_S * 1e6 / board.tick_us)
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        sample = client.telemetry.get(timeout=0.2)
        if sample is None or sample.tick < tick or not isinstance(sample.record, MotorSample):
            continue
        latest[sample.record.motor_index] = abs(sample.record.leg_velocity)
        at_rest = len(latest) == 6 and max(latest.values()) < REST_LEG_SPEED_RAD_S
        if at_rest or (len(latest) == 6 and sample.tick >= last_tick):
            return max(latest.values())
    raise DemoError("no MOTOR_TELEM of every leg after the rest")
