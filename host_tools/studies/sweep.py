"""Closed-loop gait sweeps on the batched HIL rig: the engine behind ``sandbot sweep``.

Each gait of a grid runs on its own robot lane of a :class:`~host_tools.hil.rig.BatchRig`
(firmware + board motors + terrain, no bus) exactly as an operator would run it:

1. the gait is staged through the firmware's staging API (the validation a GAIT_CMD gets
   over CAN); a gait the firmware rejects becomes a row with the reason, nothing runs;
2. tick 1 boots the lane to IDLE with the gait installed; STAND is requested, then RUN;
   RUN begins once the legs have slewed to the starting posture;
3. ``settle_cycles`` whole clock cycles after RUN are discarded;
4. the next ``measure_cycles`` whole cycles are measured: body speed from the rig's body
   position, tracking error (RMS and peak over all legs and ticks), peak |PWM|, the fraction
   of leg-ticks at the PD saturation limit, and every fault raised.

With a :class:`~host_tools.plant.terrain.Track` every lane starts at x = 0, the start of the
track's first patch, and walks over the patches (the rig decides which patch each leg
meets); the model column is then :func:`track_model_speed`, the closed-form model's
time-weighted average over one repetition of the track (transitions ignored).

A lane stops where it faults (row ``fault``) or when it has used its tick budget (row
``timeout``). Lanes never interact, so a row depends only on its gait and the settings:
results are bit-identical whatever the chunking, the thread count or the machine the chunk
ran on (the engine of :mod:`host_tools.studies.sweep_run`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from firmware.clock import N_LEGS
from firmware.config import FirmwareConfig
from firmware.fixedpoint import ANGLE, DUTY_MAX
from firmware.states import ModeRequest, ResultCode, fault_names
from host_tools.hil.rig import (
    DONE,
    FAULTED,
    REJECTED,
    TIMED_OUT,
    WAITING,
    BatchRig,
)
from host_tools.plant.forces import ForceLaw, make_law
from host_tools.plant.model import predict
from host_tools.plant.terrain import Track

#: the grid's axes, in the order of the nested loops (theta_s outermost)
AXES = ("theta_s", "theta_0", "d_c", "omega")
#: most points one axis may have
MAX_AXIS_POINTS = 100_000
#: most gaits in one sweep
MAX_GAITS = 10_000_000

STATUS = {DONE: "ok", FAULTED: "fault", TIMED_OUT: "timeout", REJECTED: "rejected"}

#: ticks a lane may spend before RUN begins (STAND slew to the posture) [s]
POSTURE_ALLOWANCE_S = 5.0
_RAD_PER_LSB = 2.0 * math.pi / ANGLE.scale  # the meter's angle unit [rad/LSB]


def parse_axis(name: str, spec: str) -> tuple[float, ...]:
    """Values of one grid axis from ``START:STOP:COUNT`` (inclusive), ``V`` or ``V1,V2,...``.

    Raises ``ValueError`` naming the accepted forms; every value must be finite and COUNT an
    integer in [1, MAX_AXIS_POINTS]. Ranges are the firmware's business (rejected rows).
    """
    text = str(spec).strip()
    forms = "START:STOP:COUNT (e.g. 0:2:41), a value, or a comma list of values"
    try:
        if ":" in text:
            parts = text.split(":")
            if len(parts) != 3:
                raise ValueError
            start, stop = float(parts[0]), float(parts[1])
            count = int(parts[2])
            if not 1 <= count <= MAX_AXIS_POINTS:
                raise ValueError(
                    f"{name}: COUNT must be an integer in [1, {MAX_AXIS_POINTS}] (got {parts[2]!r})"
                )
            if count == 1 and start != stop:
                raise ValueError(f"{name}: COUNT 1 needs START == STOP (got {text!r})")
            values = tuple(float(v) for v in np.linspace(start, stop, count))
        else:
            values = tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        if str(exc).startswith(name):
            raise
        raise ValueError(f"{name}: expected {forms} (got {text!r})") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name}: every value must be a finite number (got {text!r})")
    return values


#: the adaptive mode's largest change per cycle in sweeps and ``sandbot track --adaptive``
#: (theta_s [rad], theta_0 [rad], d_c): the largest ADAPT_CMD carries, so that the mode can
#: reach any row of its table within a cycle (the clock's switch is continuous for any jump)
ADAPT_STEP = (1.275, 1.275, 0.315)
#: [s] longest window ``seconds`` may ask for (as ``sandbot track``)
MAX_SECONDS = 600.0


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs: the grid, the force law, the firmware and the cycle counts."""

    theta_s: tuple[float, ...]
    theta_0: tuple[float, ...]
    d_c: tuple[float, ...]
    omega: tuple[float, ...]
    law_name: str = "aniso"
    law_params: dict[str, float] = field(default_factory=dict)
    settle_cycles: int = 2
    measure_cycles: int = 10
    #: force-law parameters swept as outer axes: ((name, values), ...), slowest first
    law_grid: tuple[tuple[str, tuple[float, ...]], ...] = ()
    terrain: bool = True
    paper_model: bool = False  # the model column as published (host_tools.plant.model)
    firmware: FirmwareConfig = field(default_factory=lambda: FirmwareConfig(watchdog_timeout_ms=0))
    #: ground patches along the track (None: uniform ground at the law's phi)
    track: Track | None = None
    #: [s] if set, each gait is measured as ``sandbot track`` measures: from the tick RUN
    #: began, for this long (settle_cycles and measure_cycles are then not used)
    seconds: float | None = None
    #: each lane runs the firmware's adaptive gait mode from its gait (``firmware.adapt``),
    #: armed with RUN, with the largest change per cycle ``adapt_step`` (theta_s [rad],
    #: theta_0 [rad], d_c) and the box of every gait
    adaptive: bool = False
    adapt_step: tuple[float, float, float] = ADAPT_STEP

    def __post_init__(self) -> None:
        if self.track is not None and "phi" in {*self.law_params, *(n for n, _ in self.law_grid)}:
            raise ValueError(
                "a track gives each patch's phi: set the force law's phi or give a track, not both"
            )
        if not 0 <= self.settle_cycles <= 1000:
            raise ValueError(f"settle_cycles must be in [0, 1000] (got {self.settle_cycles})")
        if not 1 <= self.measure_cycles <= 1000:
            raise ValueError(f"measure_cycles must be in [1, 1000] (got {self.measure_cycles})")
        if self.seconds is not None and not (0.0 < self.seconds <= MAX_SECONDS):
            raise ValueError(f"seconds must be in (0, {MAX_SECONDS:g}] s (got {self.seconds})")
        if self.n_gaits > MAX_GAITS:
            raise ValueError(f"the grid has {self.n_gaits} gaits; at most {MAX_GAITS} per sweep")
        names = [n for n, _ in self.law_grid]
        if len(set(names)) != len(names) or set(names) & set(self.law_params):
            raise ValueError(f"each force-law parameter may be set once (got {names})")
        if not self.law_grid:
            self.law  # noqa: B018 - validates the law name and parameters now
        for c in range(len(self.law_combos) if self.law_grid else 0):
            self.sub_spec(c)  # validates every combination

    @property
    def law(self) -> ForceLaw:
        """The force law (of a spec without ``law_grid``; see :meth:`sub_spec`)."""
        if self.law_grid:
            raise ValueError("a spec with a law grid has one law per combination: use sub_spec")
        return make_law(self.law_name, **self.law_params)

    @property
    def law_combos(self) -> list[dict[str, float]]:
        """The law grid's combinations in order (one empty dict without a law grid)."""
        names = [n for n, _ in self.law_grid]
        values = [v for _, v in self.law_grid]
        return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*values)]

    def sub_spec(self, combo: int) -> SweepSpec:
        """The sweep of law combination ``combo``: the same gait grid, one force law."""
        params = {**self.law_params, **self.law_combos[combo]}
        return dataclasses.replace(self, law_params=params, law_grid=())

    @property
    def shape(self) -> tuple[int, ...]:
        """Gait grid shape (theta_s, theta_0, d_c, omega), per law combination."""
        return tuple(len(getattr(self, a)) for a in AXES)

    @property
    def n_grid(self) -> int:
        """Gaits per law combination."""
        return int(np.prod(self.shape))

    @property
    def n_gaits(self) -> int:
        """Gaits in the whole sweep (every law combination)."""
        return self.n_grid * len(self.law_combos)

    def gaits(self, start: int = 0, stop: int | None = None) -> NDArray[np.float64]:
        """Gaits ``start .. stop - 1`` of the grid as (n, 4) rows (theta_s, theta_0, d_c,
        omega), theta_s varying slowest."""
        stop = self.n_grid if stop is None else stop
        idx = np.unravel_index(np.arange(start, stop), self.shape)
        axes = [np.asarray(getattr(self, a)) for a in AXES]
        return np.stack([ax[i] for ax, i in zip(axes, idx, strict=True)], axis=-1)

    @property
    def phi(self) -> float | None:
        """The uniform ground's phi (None: a track, or phi is a law-grid axis)."""
        if self.track is not None or "phi" in {n for n, _ in self.law_grid}:
            return None
        return float(self.sub_spec(0).law.phi)

    def to_dict(self) -> dict:
        d: dict[str, object] = {a: list(getattr(self, a)) for a in AXES}
        d.update(
            phi=self.phi,
            track=None if self.track is None else self.track.to_dict(),
            law=self.sub_spec(0).law.to_dict(),
            law_name=self.law_name,
            law_params=dict(self.law_params),
            law_grid={n: list(v) for n, v in self.law_grid},
            settle_cycles=self.settle_cycles,
            measure_cycles=self.measure_cycles,
            seconds=self.seconds,
            adaptive=self.adaptive,
            adapt_step=list(self.adapt_step) if self.adaptive else None,
            terrain=self.terrain,
            model="paper" if self.paper_model else "project",
            firmware=asdict(self.firmware),
        )
        return d


class ChunkResult(NamedTuple):
    """One chunk's rows, (n,) arrays; see docs/sweep.md for the columns."""

    gaits: np.ndarray  # (n, 4)
    status: np.ndarray  # phase codes (DONE, FAULTED, TIMED_OUT, REJECTED)
    result_code: np.ndarray  # the firmware's ResultCode for the gait
    speed_m_s: np.ndarray
    model_speed_m_s: np.ndarray
    tracking_rms_rad: np.ndarray
    tracking_peak_rad: np.ndarray
    pwm_peak: np.ndarray  # fraction of full scale
    saturated_frac: np.ndarray
    faults: np.ndarray
    measured_s: np.ndarray
    ticks: np.ndarray  # ticks the lane ran (its share of the work)


def merged(results: list[ChunkResult]) -> ChunkResult:
    """All chunks' rows as one ChunkResult (grid order)."""
    return ChunkResult(
        *(np.concatenate([getattr(r, f) for r in results]) for f in ChunkResult._fields)
    )


def _budget_ticks(gaits: NDArray, spec: SweepSpec, tick_hz: int) -> NDArray[np.int64]:
    period_s = 2.0 * np.pi / np.maximum(gaits[:, 3], 1e-3)
    cycles = spec.settle_cycles + spec.measure_cycles + 1
    window_s = cycles * period_s if spec.seconds is None else np.full_like(period_s, spec.seconds)
    return np.ceil((POSTURE_ALLOWANCE_S + window_s) * tick_hz).astype(np.int64) + 3


def run_chunk(
    spec: SweepSpec,
    start: int,
    stop: int,
    threads: int | None = None,
    slice_ticks: int = 2000,
    on_progress: object = None,
) -> ChunkResult:
    """Run gaits ``start .. stop - 1`` of ``spec``'s grid closed loop and measure them.

    ``on_progress(fraction)``, if given, is called between slices of ``slice_ticks`` ticks.
    """
    return run_gaits(spec, spec.gaits(start, stop), threads, slice_ticks, on_progress)


def run_gaits(
    spec: SweepSpec,
    gaits: NDArray[np.float64],
    threads: int | None = None,
    slice_ticks: int = 2000,
    on_progress: object = None,
) -> ChunkResult:
    """Run any (n, 4) gaits (theta_s, theta_0, d_c, omega) closed loop with ``spec``'s law,
    firmware and cycle counts (its grid is not used); see the module doc."""
    gaits = np.ascontiguousarray(gaits, dtype=np.float64).reshape(-1, 4)
    n = gaits.shape[0]
    cfg = spec.firmware
    rig = BatchRig(n, cfg, law=spec.law, terrain=spec.terrain, track=spec.track)
    fw = rig.firmware
    lanes = np.arange(n)
    ts, t0, dc, om = gaits[:, 0], gaits[:, 1], gaits[:, 2], gaits[:, 3]
    codes = fw.stage_gait_arrays(lanes, ts, t0, dc, om, 1)
    m = rig.meter
    m.budget[:] = _budget_ticks(gaits, spec, cfg.consts.tick_hz)
    m.phase[codes != int(ResultCode.ACCEPTED)] = REJECTED
    tick_s = cfg.consts.tick_us * 1e-6

    window_ticks = 0 if spec.seconds is None else int(round(spec.seconds / tick_s))

    def run(n_ticks: int) -> None:
        rig.run_metered(n_ticks, spec.settle_cycles, spec.measure_cycles, threads, window_ticks)

    run(1)  # BOOT -> IDLE with the gait installed
    for request in (ModeRequest.STAND, ModeRequest.RUN):
        for r in np.flatnonzero(m.phase == WAITING):
            fw.stage_mode(int(r), request)
            if spec.adaptive and request == ModeRequest.RUN:  # armed: it starts with RUN
                fw.stage_adapt(int(r), True, spec.adapt_step)
        run(1)
    total = int(m.budget[m.phase < DONE].max(initial=0))
    done = 3
    while (m.phase < DONE).any():
        run(slice_ticks)
        done += slice_ticks
        if callable(on_progress):
            on_progress(min(1.0, done / max(total, 1)))
    ok = m.phase == DONE
    dt = np.where(ok, (m.t1 - m.t0) * tick_s, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = np.where(ok, (m.x1 - m.x0) / dt, np.nan)
        leg_ticks = N_LEGS * (m.t1 - m.t0)  # the window's ticks t0 + 1 .. t1, every leg
        rms = np.where(ok, np.sqrt(m.e2_sum / leg_ticks), np.nan)
        sat = np.where(ok, m.sat / leg_ticks, np.nan)
    if spec.track is None:
        model = predict(ts, t0, dc, om, law=spec.law, paper=spec.paper_model).speed_m_s
    else:
        model = track_model_speed(ts, t0, dc, om, spec.law, spec.track, spec.paper_model)
    return ChunkResult(
        gaits=gaits,
        status=m.phase.copy(),
        result_code=codes.astype(np.int64),
        speed_m_s=speed,
        model_speed_m_s=np.asarray(model, dtype=np.float64),
        tracking_rms_rad=rms,
        tracking_peak_rad=np.where(ok, m.e_peak * _RAD_PER_LSB, np.nan),
        pwm_peak=np.where(ok, m.pwm_peak / float(DUTY_MAX), np.nan),
        saturated_frac=sat,
        faults=m.faults.copy(),
        measured_s=dt,
        ticks=m.ticks.copy(),
    )


def track_model_speed(
    theta_s: NDArray,
    theta_0: NDArray,
    d_c: NDArray,
    omega: NDArray,
    law: ForceLaw,
    track: Track,
    paper: bool = False,
) -> NDArray[np.float64]:
    """The closed-form model's speed [m/s] over ``track``: one repetition's length over the
    time it takes, each patch crossed at the model's speed at that patch's phi,

        v = sum(L_i) / sum(L_i / v(phi_i)),

    a time-weighted (harmonic) average that ignores the transitions (a leg's stroke across
    a patch boundary, the body's lag in changing speed). A patch where the model does not
    advance (v <= 0) stops the robot there: 0; NaN where a patch's model speed is NaN."""
    length_at: dict[float, float] = {}
    for p in track.patches:  # patches of the same phi take the same time per metre
        length_at[p.phi] = length_at.get(p.phi, 0.0) + p.length_m
    time_per_period = np.zeros(np.broadcast(theta_s, theta_0, d_c, omega).shape)
    stops = np.zeros(time_per_period.shape, dtype=bool)
    unknown = np.zeros(time_per_period.shape, dtype=bool)
    for phi, length in length_at.items():
        v = predict(theta_s, theta_0, d_c, omega, law=law.at_phi(phi), paper=paper).speed_m_s
        v = np.asarray(v, dtype=np.float64)
        unknown |= np.isnan(v)
        walks = v > 0.0
        stops |= ~walks & ~np.isnan(v)
        time_per_period += length / np.where(walks, v, 1.0)
    speed = np.where(stops, 0.0, track.period_m / time_per_period)
    return np.where(unknown, np.nan, speed)


def reason(status: int, code: int, faults: int, spec: SweepSpec) -> str:
    """Why a row has no speed ('' for ok rows)."""
    if status == REJECTED:
        return f"rejected by the firmware: {ResultCode(code).name}"
    if status == FAULTED:
        return "fault: " + "|".join(fault_names(faults))
    if status == TIMED_OUT:
        return (
            f"did not complete {spec.settle_cycles + spec.measure_cycles} cycles "
            "within its tick budget"
        )
    return ""
