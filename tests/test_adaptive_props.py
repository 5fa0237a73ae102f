"""The adaptive gait mode's bounds, by hypothesis (issue 23, point 3; firmware.adapt).

Board-less firmware on ideal motors (the encoders follow the commanded angle: no stall, no
load), lanes of one ``Firmware``; the classifier's output the mode reads, each leg's last
measured resistance (``leg_k_q16``), is written by the test before every tick from a drawn
sequence, one set of six per clock cycle (adaptive_helpers.IDEAL_CFG keeps the classifier
from writing it). Drawn: the table (1 to ADAPT_TABLE_MAX rows, some outside the box, some too fast for the
leg-speed limit at the host's omega), the hysteresis, the tick rate, and per lane the host's
gait, the box around it and the largest change per cycle.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from adaptive_helpers import (
    IDEAL_CFG,
    clock_gait,
    ideal_counts_of,
    quantised,
    raws_of,
    start_ideal,
)
from core_rig import HGK, Rig
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from test_clock import check_motion

from firmware.adapt import FULL_BOX_RAWS, QUANTILE_ONE
from firmware.config import (
    ADAPT_TABLE_MAX,
    D_C_MILLI_RANGE,
    DEFAULT_ADAPT_TABLE,
    THETA_0_MRAD_RANGE,
    THETA_S_MRAD_RANGE,
    FirmwareConfig,
    Gait,
    validate_gait,
    validate_gait_protocol,
)
from firmware.states import ResultCode, State

RANGES = (THETA_S_MRAD_RANGE, THETA_0_MRAD_RANGE, D_C_MILLI_RANGE)
#: clock cycles the mode runs in a scenario
CYCLES = 8


@dataclasses.dataclass(frozen=True)
class Lane:
    host: Gait  # SI
    box: tuple[int, ...]  # GAIT_CMD units, FULL_BOX_RAWS's layout
    step: tuple[int, int, int]  # GAIT_CMD units
    k_cycles: tuple[tuple[float, ...], ...]  # [N/m] the six legs' resistances, per cycle


@dataclasses.dataclass(frozen=True)
class Scenario:
    cfg: FirmwareConfig
    lanes: tuple[Lane, ...]


@dataclasses.dataclass
class Record:
    """Per lane, every tick from the enable's on (row 0: the state before it)."""

    raws: np.ndarray  # (T, N, 4) gait_raws
    on: np.ndarray  # (T, N) adapt_on
    bin: np.ndarray  # (T, N) adapt_bin
    gen: np.ndarray  # (T, N) gait_gen
    cycle: np.ndarray  # (T, N) cycle_count
    decided: np.ndarray  # (T, N) adapt_cycle: the cycle count of the mode's last decision
    theta_ref: np.ndarray  # (T, N, 6)
    omega_ref: np.ndarray  # (T, N, 6)
    inc: np.ndarray  # (T, N) the clock's per-tick advance
    k_in: np.ndarray  # (T, N, 6) [N/m Q16] the legs' resistances the tick read
    left: np.ndarray  # (N, 7) the clock's gait after the mode was left
    leave_codes: list[ResultCode]


def _gait_raw(draw, i: int, lo: int, hi: int) -> int:
    return draw(st.integers(max(lo, RANGES[i][0]), min(hi, RANGES[i][1])))


@st.composite
def table_gaits(draw, omega: float) -> tuple[float, float, float]:
    """A row's gait: anywhere in the ranges, or one too fast for 30 rad/s at ``omega``."""
    if draw(st.booleans()):
        ts, t0, dc = (_gait_raw(draw, i, *RANGES[i]) for i in range(3))
    else:  # a short fast phase: (2 pi - theta_s) omega / (2 pi (1 - d_c)) well over 30 rad/s
        ts, t0, dc = _gait_raw(draw, 0, 0, 600), _gait_raw(draw, 1, -2000, 2000), 950
        assert validate_gait(Gait(ts / 1000, t0 / 1000, dc / 1000, omega), IDEAL_CFG) != 0
    return (ts / 1000, t0 / 1000, dc / 1000)


quantile = st.sampled_from([0.0, 0.5, 0.6, 0.8, 1.0]) | st.floats(0.0, 1.0)


@st.composite
def configs(draw, omega: float) -> FirmwareConfig:
    n = draw(st.integers(1, ADAPT_TABLE_MAX))
    edges = sorted(draw(st.lists(st.integers(1, 300), min_size=n - 1, max_size=n - 1, unique=True)))
    table = tuple((float(k), *draw(table_gaits(omega))) for k in [0, *edges])
    return IDEAL_CFG.replace(
        tick_hz=draw(st.sampled_from([250, 500])),
        adapt_table=table,
        adapt_hysteresis=draw(st.sampled_from([0.0, 0.02, 0.1]) | st.floats(0.0, 0.5)),
        adapt_quantiles=tuple(sorted((draw(quantile), draw(quantile)))),  # up <= down
    )


@st.composite
def k_cycles(draw, edges: list[float]) -> tuple[tuple[float, ...], ...]:
    """Per cycle six resistances around a level (near a table edge or anywhere), some
    legs without one (0)."""
    out = []
    for _ in range(draw(st.integers(1, 6))):
        level = draw(
            st.sampled_from(edges).flatmap(lambda e: st.floats(0.8 * e, 1.2 * e))
            | st.floats(1.0, 350.0)
        )
        legs = draw(st.lists(st.floats(0.9, 1.1) | st.just(0.0), min_size=6, max_size=6))
        out.append(tuple(level * f for f in legs))
    return tuple(out)


@st.composite
def lanes(draw, cfg: FirmwareConfig, omega: float) -> Lane:
    raws = (
        _gait_raw(draw, 0, 200, 1950),
        _gait_raw(draw, 1, -1000, 1000),
        _gait_raw(draw, 2, 300, 700),
    )
    host = Gait(*(v / 1000 for v in raws), omega)  # on the GAIT_CMD grid, as from the bus
    assume(validate_gait(host, cfg) == ResultCode.ACCEPTED)
    box: list[int] = []
    for i, v in enumerate(raws):
        lo, hi = RANGES[i]
        box += [draw(st.just(v) | st.integers(lo, v)), draw(st.just(v) | st.integers(v, hi))]
    step = tuple(draw(st.integers(1, 100) | st.integers(1, hi - lo)) for lo, hi in RANGES)
    edges = [row[0] for row in cfg.adapt_table[1:]] or [50.0]
    return Lane(host, tuple(box), step, draw(k_cycles(edges)))


@st.composite
def scenarios(draw) -> Scenario:
    omega = draw(st.integers(500, 1200)) / 100
    cfg = draw(configs(omega))
    return Scenario(cfg, tuple(draw(st.lists(lanes(cfg, omega), min_size=1, max_size=3))))


def run(sc: Scenario, order: list[int] | None = None) -> Record:
    """The scenario on a fresh bench, its lanes in ``order`` (the record in the scenario's)."""
    lanes_ = [sc.lanes[i] for i in order] if order else list(sc.lanes)
    n = len(lanes_)
    rig = Rig(sc.cfg, n)
    fw = rig.fw
    start_ideal(rig, [ln.host for ln in lanes_])
    for r, ln in enumerate(lanes_):
        b = np.array(ln.box) / 1000
        assert fw.stage_adapt_box(r, tuple(b[0:2]), tuple(b[2:4]), tuple(b[4:6])) == 0
        assert fw.stage_adapt(r, True, tuple(np.array(ln.step) / 1000)) == ResultCode.ACCEPTED
    c0 = fw.cycle_count.copy()
    # the drawn resistances in Q16, per lane and cycle
    k_q16 = [np.floor(np.array(ln.k_cycles) * 65536 + 0.5).astype(np.int64) for ln in lanes_]
    leg_k = fw.fw.leg_k_q16
    cycle, theta_ref, state = fw.cycle_count, fw.theta_ref_q24, fw.state
    counts = ideal_counts_of(sc.cfg)
    written = np.full(n, -1)
    rows = []

    def grab() -> None:
        rows.append((fw.gait_raws.copy(), fw.adapt_on.copy(), fw.adapt_bin.copy(),
                     fw.gait_gen.copy(), cycle.copy(), fw.fw.adapt_cycle.copy(),
                     theta_ref.copy(), fw.omega_ref_q16.copy(),
                     fw.clock.state.inc_q32.copy(), leg_k.copy()))  # fmt: skip

    grab()
    while (cycle - c0).min() < CYCLES:
        for r in range(n):
            if cycle[r] != written[r]:  # the classifier never writes it: once per cycle
                i = (cycle[r] - c0[r]) % len(k_q16[r])
                leg_k[r] = k_q16[r][i]
                written[r] = cycle[r]
        fw.tick(counts(theta_ref))
        grab()
        assert (state == State.RUN).all()
    codes = [fw.stage_adapt(r, False) for r in range(n)]
    fw.tick(counts(theta_ref))
    grab()
    assert (state == State.RUN).all()
    left = np.array([clock_gait(rig, r) for r in range(n)])
    arrays = [np.array(x) for x in zip(*rows, strict=True)]
    rec = Record(*arrays, left=left, leave_codes=codes)
    if order:  # back to the scenario's lane order
        inv = np.argsort(order)
        for f in dataclasses.fields(rec):
            v = getattr(rec, f.name)
            if isinstance(v, np.ndarray):
                setattr(rec, f.name, v[:, inv] if v.ndim > 1 and f.name != "left" else v[inv])
    return rec


def mode_changes(rec: Record, r: int) -> list[int]:
    """Rows (ticks) after which lane ``r``'s gait differs from the row before, the mode on."""
    moved = (rec.raws[1:, r] != rec.raws[:-1, r]).any(axis=1) & (rec.on[1:, r] == 1)
    return list(np.flatnonzero(moved) + 1)


@settings(max_examples=25, deadline=None)
@given(sc=scenarios())
def test_every_gait_the_mode_applies_is_in_the_box_valid_bounded_and_continuous(sc):
    rec = run(sc)
    cfg = sc.cfg
    for r, ln in enumerate(sc.lanes):
        host = raws_of(ln.host)
        assert (rec.raws[:, r, 3] == host[3]).all()  # omega is always the host's
        assert (rec.inc[:, r] == rec.inc[0, r]).all()
        assert (rec.on[1:-1, r] == 1).all() and rec.on[-1, r] == 0
        changes = mode_changes(rec, r)
        gen = np.diff(rec.gen[:-1, r])
        assert gen.sum() == len(changes) and set(np.flatnonzero(gen) + 1) == set(changes)
        box = np.array(ln.box)
        cycles = [int(rec.cycle[t - 1, r]) for t in changes]
        assert len(set(cycles)) == len(cycles), "two changes in one clock cycle"
        for t in changes:
            old, new = rec.raws[t - 1, r, :3], rec.raws[t, r, :3]
            assert (box[0::2] <= new).all() and (new <= box[1::2]).all(), (new, box)
            assert (np.abs(new - old) <= np.array(ln.step)).all(), (old, new, ln.step)
            code = validate_gait_protocol(*(int(v) for v in new), int(host[3]), cfg)
            assert code == ResultCode.ACCEPTED, (new, code)
            # toward the clipped target of the row the mode steers to, never past it
            row = cfg.adapt_table[rec.bin[t, r]]
            target = np.clip(raws_of(Gait(*row[1:], 1.0))[:3], box[0::2], box[1::2])
            assert (np.sign(new - old) * np.sign(target - old) >= 0).all()
            assert (np.abs(new - old) <= np.abs(target - old)).all()
        # the commanded angle never steps by more than max_step (+1 LSB), across every switch
        check_motion(rec.theta_ref[:, r], rec.omega_ref[1:, r], cfg)
        # leaving: the host's raws and the host's own quantised gait back in the clock
        assert rec.leave_codes[r] == ResultCode.ACCEPTED
        assert (rec.raws[-1, r] == host).all()
        assert tuple(rec.left[r]) == quantised(ln.host, cfg)


@settings(max_examples=10, deadline=None)
@given(sc=scenarios())
def test_identical_inputs_give_identical_gaits_whatever_the_lane(sc):
    a = run(sc)
    b = run(sc, order=list(range(len(sc.lanes)))[::-1])
    for name in ("raws", "bin", "gen", "theta_ref"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def quantile_q16(k_q16: np.ndarray, q: float) -> int:
    """The ``q`` quantile of the positive resistances, as the mode takes it: linear between
    the two nearest, rounded down, ``q`` in 1/QUANTILE_ONE (firmware.adapt, rule 1)."""
    v = np.sort(k_q16[k_q16 > 0])
    lo, frac = divmod(round(q * QUANTILE_ONE) * (len(v) - 1), QUANTILE_ONE)
    return int(v[lo] if frac == 0 else v[lo] + (v[lo + 1] - v[lo]) * frac // QUANTILE_ONE)


def documented_row(cfg: FirmwareConfig, k_in: np.ndarray, current: int) -> int:
    """The row the module doc's rule 2 steers to from ``current`` (-1: the first decision,
    which takes the up-quantile's row as it is)."""
    edges = [math.floor(row[0] * 65536 + 0.5) for row in cfg.adapt_table]
    h = math.floor(cfg.adapt_hysteresis * 65536 + 0.5)
    k_up, k_down = (quantile_q16(k_in, q) for q in cfg.adapt_quantiles)

    def row_of(k: int) -> int:
        return max(i for i, e in enumerate(edges) if k >= e)

    if current < 0:
        return row_of(k_up)
    # up: to the last row whose edge the up-quantile has passed by the hysteresis
    passed = [i for i, e in enumerate(edges) if i > 0 and k_up * 65536 >= e * (65536 + h)]
    if passed and passed[-1] > current:
        return passed[-1]
    # else down: below the current row's edge by it, and on past every lower edge it is
    # below by it
    row = current
    while row > 0 and k_down * 65536 < edges[row] * (65536 - h):
        row -= 1
    return row


@settings(max_examples=25, deadline=None)
@example(  # the default table, from row 0 to legs past row 1's edge by 19 %, row 2's by 0.5 %
    sc=Scenario(
        IDEAL_CFG.replace(tick_hz=250),
        (Lane(HGK, FULL_BOX_RAWS, (200, 200, 50), ((40.0,) * 6, (71.0,) * 6)),),
    )
)
@given(sc=scenarios())
def test_the_row_follows_the_documented_rule(sc):
    """At each decision (a cycle wrap, and the first as soon as a leg has measured the
    ground) the mode steers to the row of firmware.adapt's rule 2, from the quantiles of the
    resistances it read."""
    rec = run(sc)
    for r in range(len(sc.lanes)):
        current = -1
        at_wrap = np.diff(rec.decided[:-1, r]) != 0  # the decisions at a cycle wrap
        first = (rec.bin[:-2, r] < 0) & (rec.bin[1:-1, r] >= 0)  # the first, on any tick
        for t in np.flatnonzero(at_wrap | first) + 1:
            k_in = rec.k_in[t, r]
            if not (k_in > 0).any():  # no reading: the mode waits
                assert rec.bin[t, r] == current
                continue
            want = documented_row(sc.cfg, k_in, current)
            ks = np.round(k_in / 65536, 2)
            assert rec.bin[t, r] == want, (f"tick {t}: row {current} -> {rec.bin[t, r]}, the rule "
                                           f"gives {want} (legs' k {ks})")  # fmt: skip
            current = want


def test_the_default_table_is_in_the_ranges():
    assert FirmwareConfig().adapt_table == DEFAULT_ADAPT_TABLE
    for row in DEFAULT_ADAPT_TABLE:
        raws = raws_of(Gait(*row[1:], 8.0))
        assert validate_gait_protocol(*(int(v) for v in raws), IDEAL_CFG) == 0
