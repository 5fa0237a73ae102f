"""The stroke classifier (firmware.ground) against the plant: the decision is the firmware's
alone, the truth is the plant's (issue 23, point 2).

Three gaits (adaptive_helpers.GAITS) on the batch rig over uniform loose (phi 0.58) and
close-packed (phi 0.63) grains and with the terrain off, from RUN on. Per finished stroke
(a leg's pass through the ground arc that ends with its ``stroke_count`` changing) the truth
is the plant's, over the ticks of that pass: no contact where the plant's load torque on
the leg is below the firmware's contact threshold on average, else solid where the ground's
solid fraction under the leg (``BodyIntegrator.solid``) averages over 0.5, else fluid.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache

import numpy as np
import pytest
from adaptive_helpers import GAITS

from firmware.config import FirmwareConfig
from firmware.ground import FLUID, NO_CONTACT, PHASE_AIR, SOLID, UNKNOWN
from host_tools.hil.rig import BatchRig
from host_tools.plant.forces import ANISOTROPIC
from host_tools.studies.adaptation import start_lanes

CFG = FirmwareConfig(watchdog_timeout_ms=0)
PHIS = (0.58, 0.63)
TICKS = 5000  # [ticks] recorded from RUN on (5 s at 1 kHz)
#: the class names, in the firmware's order (the confusion matrix's rows and columns)
CLASS_NAMES = ("NO_CONTACT", "SOLID", "FLUID", "UNKNOWN")
#: [N m] bound on the load estimate's error where it has settled, the filtered phase's
#: median (tests/test_load_estimator.py, FILTERED_MEDIAN: the estimator against the plant)
ESTIMATE_ERROR_NM = 0.010
#: fewest finished strokes of a lane in the recording: six legs at 8 / 2 pi cycles a second
#: give 38 in 5 s, less those begun before it
MIN_STROKES = 30
#: least agreement of the class with the plant's truth, per gait and ground
MIN_AGREEMENT = 0.9


@dataclasses.dataclass
class Strokes:
    """The finished strokes of one run, one entry each."""

    gait: np.ndarray  # the gait's name
    cls: np.ndarray  # the firmware's class
    k_n_m: np.ndarray  # [N/m] the firmware's resistance (0: none)
    truth: np.ndarray  # the plant's class (NO_CONTACT, SOLID or FLUID)


def _run(phi: float | None) -> Strokes:
    """The three gaits (one lane each) on ground ``phi`` (None: the terrain off)."""
    law = ANISOTROPIC.at_phi(0.6 if phi is None else phi)
    rig = BatchRig(len(GAITS), CFG, law=law, terrain=phi is not None)
    fw = rig.firmware
    start_lanes(rig, np.array([[g.theta_s, g.theta_0, g.d_c, g.omega] for g in GAITS.values()]))
    rows = []
    for _ in range(TICKS):
        rig.run(1, threads=1)
        rows.append((fw.load_phase.copy(), rig.body.solid.copy(),
                     np.abs(rig.board.state.load_leg_nm), fw.stroke_count.copy(),
                     fw.stroke_class.copy(), fw.stroke_k_q16.copy()))  # fmt: skip
    phase, solid, load, count, cls, kq = (np.array(x) for x in zip(*rows, strict=True))
    contact = CFG.contact_threshold_nm
    out: list[tuple[str, int, float, int]] = []
    for lane, name in enumerate(GAITS):
        for leg in range(6):
            inside = phase[:, lane, leg] != PHASE_AIR
            starts = np.flatnonzero(inside[1:] & ~inside[:-1]) + 1
            ends = np.flatnonzero(np.diff(count[:, lane, leg]) > 0) + 1
            for t in ends:
                before = starts[starts < t]
                if not len(before):  # began before the recording
                    continue
                span = slice(before[-1], t)
                if load[span, lane, leg].mean() < contact:
                    truth = NO_CONTACT
                else:
                    truth = SOLID if solid[span, lane, leg].mean() > 0.5 else FLUID
                out.append((name, int(cls[t, lane, leg]), kq[t, lane, leg] / 65536, truth))
    g, c, k, t = zip(*out, strict=True)
    return Strokes(np.array(g), np.array(c), np.array(k), np.array(t))


@cache
def strokes(phi: float | None) -> Strokes:
    return _run(phi)


def confusion(s: Strokes) -> np.ndarray:
    """Counts (4, 4): row the plant's truth, column the firmware's class."""
    m = np.zeros((4, 4), np.int64)
    np.add.at(m, (s.truth, s.cls), 1)
    return m


def format_confusion(m: np.ndarray, title: str) -> str:
    head = "truth \\ firmware".ljust(18) + "".join(n.rjust(12) for n in CLASS_NAMES)
    lines = [title, head]
    for i, name in enumerate(CLASS_NAMES):
        lines.append(name.ljust(18) + "".join(str(v).rjust(12) for v in m[i]))
    return "\n".join(lines)


def resistance_tolerance(k_n_m: float) -> float:
    """Relative bound on the measured resistance at true resistance ``k_n_m``.

    The firmware's k is -sum(load) / sum(G) over a window of the stroke, G(theta) =
    2 R^2 (cos(b (theta - beta_0)) + 1) the shape of the fluidised ground's load per N/m. An
    estimate off by at most e (ESTIMATE_ERROR_NM) moves k by at most e / mean(G) <= e / G_min,
    G_min the shape's least value over the ground arc (the configuration's geometry)."""
    b, beta_0 = CFG.resistance_shape
    arc = np.linspace(-CFG.ground_contact_rad, CFG.ground_contact_rad, 1001)
    g_min = 2 * CFG.leg_radius_m**2 * float((np.cos(b * (arc - beta_0)) + 1).min())
    return ESTIMATE_ERROR_NM / (k_n_m * g_min)


def test_the_firmware_assumes_the_plants_ground_shape():
    """The tolerance's premise: the classifier's shape is the plant's penetration law."""
    law = ANISOTROPIC
    assert CFG.leg_radius_m == law.radius_m
    assert CFG.resistance_shape == (law.b, law.beta_0_rad)
    assert math.isclose(CFG.ground_contact_rad, law.ground_limit_rad, abs_tol=1e-3)


def test_with_the_terrain_off_every_stroke_has_no_contact():
    s = strokes(None)
    for name in GAITS:
        assert (s.gait == name).sum() >= MIN_STROKES, name
    assert (s.truth == NO_CONTACT).all()
    assert (s.cls == NO_CONTACT).all(), format_confusion(confusion(s), "terrain off")
    assert (s.k_n_m == 0).all()


@pytest.mark.parametrize("phi", PHIS)
def test_the_measured_resistance_is_the_plants(phi):
    s = strokes(phi)
    k_true = ANISOTROPIC.at_phi(phi).k_phi_n_m
    tol = resistance_tolerance(k_true)
    measured = s.k_n_m[s.k_n_m > 0]
    assert len(measured) >= MIN_STROKES  # most strokes report one
    worst = float(np.abs(measured / k_true - 1).max())
    assert worst <= tol, f"k off by {worst:.1%} (bound {tol:.1%}) at phi {phi}: k {k_true:.2f}"


def test_the_resistances_of_the_two_grounds_do_not_overlap():
    loose, packed = (strokes(phi).k_n_m for phi in PHIS)
    assert loose[loose > 0].max() < packed[packed > 0].min()


@pytest.mark.parametrize("phi", PHIS)
def test_the_class_agrees_with_the_plant_stroke_by_stroke(phi):
    s = strokes(phi)
    report = format_confusion(confusion(s), f"phi {phi}, gaits {', '.join(GAITS)}")
    for name in GAITS:
        mine = s.gait == name
        assert mine.sum() >= MIN_STROKES, name
        assert (s.cls[mine] != UNKNOWN).all(), f"{name}: unclassified strokes\n{report}"
        agree = float((s.cls[mine] == s.truth[mine]).mean())
        assert agree >= MIN_AGREEMENT, f"{name}: agreement {agree:.0%}\n" + format_confusion(
            confusion(Strokes(*(getattr(s, f.name)[mine] for f in dataclasses.fields(s)))),
            f"phi {phi}, {name}",
        )
    assert (s.truth != NO_CONTACT).all(), report


def test_the_grounds_tell_the_gaits_apart():
    """The scenario has both truths: the packed ground holds G_p, the loose one lets HGK and
    G_p swim (the plant's physics; the firmware agrees by the test above)."""
    majority = {}
    for phi in PHIS:
        s = strokes(phi)
        for name in GAITS:
            mine = s.truth[s.gait == name]
            majority[phi, name] = SOLID if (mine == SOLID).mean() > 0.5 else FLUID
    assert majority[0.63, "G_p"] == SOLID
    assert majority[0.58, "HGK"] == FLUID
    assert majority[0.58, "G_p"] == FLUID
