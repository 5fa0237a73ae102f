"""Studies of the firmware's ground sensing and adaptive gait mode, closed loop.

* :func:`stroke_confusion`: every stroke of a set of gaits on a set of grounds, the class the
  firmware gave it (``firmware.ground``) against what the plant did under that leg;
* :func:`boundary_trace`: one adaptive run across a loose-to-packed boundary, sampled for
  the figure of docs/adaptation.md (gait, estimated and true load, speed, ground).

The truth of a stroke comes from the plant (``host_tools.plant.body``: the solid fraction
under each leg, each tick), never from the firmware: NO_CONTACT with the terrain off; SOLID
if the ground held the leg (solid fraction at least 1/2) for at least ``SOLID_SHARE`` of the
stroke's ticks; FLUID otherwise. The firmware decides from its own load estimate only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from firmware.config import FirmwareConfig
from firmware.fixedpoint import TORQUE
from firmware.ground import FLUID, NO_CONTACT, SOLID
from firmware.states import ModeRequest, ResultCode, State
from host_tools.hil.rig import BatchRig
from host_tools.plant.forces import ANISOTROPIC
from host_tools.plant.terrain import Track

#: share of a stroke's ticks the ground must hold the leg for the stroke to be solid
SOLID_SHARE = 0.2
#: class names, in the firmware's numbering
CLASS_NAMES = ("NO_CONTACT", "SOLID", "FLUID", "UNKNOWN")


@dataclass(frozen=True)
class Confusion:
    """Stroke counts: ``matrix[truth, firmware]`` (truth NO_CONTACT / SOLID / FLUID, the
    firmware's class NO_CONTACT / SOLID / FLUID / UNKNOWN), and per ground."""

    matrix: NDArray[np.int64]  # (3, 4)
    by_ground: dict[str, NDArray[np.int64]]
    strokes: int

    def agreement(self) -> float:
        """The share of strokes the firmware classed as the plant had them."""
        m = self.matrix
        return float(np.trace(m[:, :3]) / max(1, m.sum()))

    def to_dict(self) -> dict[str, object]:
        return {
            "truth_rows": list(CLASS_NAMES[:3]),
            "firmware_columns": list(CLASS_NAMES),
            "matrix": self.matrix.tolist(),
            "agreement": self.agreement(),
            "strokes": self.strokes,
            "by_ground": {g: m.tolist() for g, m in self.by_ground.items()},
        }


def start_lanes(
    rig: BatchRig, gaits: NDArray[np.float64], adaptive: bool = False,
    step: tuple[float, float, float] | None = None,
) -> None:  # fmt: skip
    """Stage each lane's gait (n, 4), STAND and RUN (and the adaptive mode, armed with RUN),
    and run until every lane is in RUN; ValueError if the firmware refuses a gait or a
    request."""
    fw = rig.firmware
    n = len(gaits)
    lanes = np.arange(n)
    codes = fw.stage_gait_arrays(lanes, gaits[:, 0], gaits[:, 1], gaits[:, 2], gaits[:, 3], 1)
    if (codes != int(ResultCode.ACCEPTED)).any():
        bad = int(np.flatnonzero(codes != int(ResultCode.ACCEPTED))[0])
        raise ValueError(f"the firmware refuses {gaits[bad]}: {ResultCode(int(codes[bad])).name}")
    rig.run(1)
    for request in (ModeRequest.STAND, ModeRequest.RUN):
        for r in range(n):
            code = fw.stage_mode(r, request)
            if code == ResultCode.ACCEPTED and adaptive and request == ModeRequest.RUN:
                code = fw.stage_adapt(r, True, step)
            if code != ResultCode.ACCEPTED:
                raise ValueError(f"lane {r}: {request.name} refused: {code.name}")
        rig.run(1)
    for _ in range(10_000):
        if (fw.state == int(State.RUN)).all():
            return
        rig.run(1)
    raise RuntimeError("a lane did not reach RUN")


def _truth_run(
    gaits: NDArray[np.float64], phi: float | None, seconds: float, cfg: FirmwareConfig
) -> NDArray[np.int64]:
    """Strokes of ``gaits`` on one ground: a (3, 4) count matrix."""
    terrain = phi is not None
    law = ANISOTROPIC if phi is None else ANISOTROPIC.at_phi(phi)
    rig = BatchRig(len(gaits), cfg, law=law, terrain=terrain)
    start_lanes(rig, gaits)
    fw = rig.firmware
    f = fw.fw
    n = len(gaits)
    held = np.zeros((n, 6))
    ticks = np.zeros((n, 6))
    last = fw.stroke_count.copy()
    out = np.zeros((3, 4), np.int64)
    for _ in range(int(seconds * fw.tick_hz)):
        rig.run(1)
        on = f.st_on == 1
        solid = rig.body.solid >= 0.5
        done = fw.stroke_count != last
        if done.any():
            share = held[done] / np.maximum(ticks[done], 1)
            if not terrain:
                truth = np.full(share.shape, NO_CONTACT)
            else:
                truth = np.where(share >= SOLID_SHARE, SOLID, FLUID)
            np.add.at(out, (truth, fw.stroke_class[done]), 1)
            held[done] = 0.0
            ticks[done] = 0.0
            last = fw.stroke_count.copy()
        held += on & solid
        ticks += on
    return out


def stroke_confusion(
    gaits: NDArray[np.float64],
    phis: tuple[float, ...] = (0.58, 0.605, 0.63),
    seconds: float = 8.0,
    terrain_off: bool = True,
    cfg: FirmwareConfig | None = None,
) -> Confusion:
    """Run ``gaits`` (n, 4) on uniform ground of each phi (and with the terrain off) for
    ``seconds`` and count every finished stroke by (truth, firmware class)."""
    cfg = cfg if cfg is not None else FirmwareConfig(watchdog_timeout_ms=0)
    gaits = np.asarray(gaits, dtype=np.float64).reshape(-1, 4)
    grounds: list[tuple[str, float | None]] = [(f"phi={p:g}", p) for p in phis]
    if terrain_off:
        grounds.append(("terrain off", None))
    by_ground = {name: _truth_run(gaits, p, seconds, cfg) for name, p in grounds}
    total = np.sum(list(by_ground.values()), axis=0)
    return Confusion(matrix=total, by_ground=by_ground, strokes=int(total.sum()))


@dataclass(frozen=True)
class BoundaryTrace:
    """One adaptive run sampled every ``sample_ticks`` ticks (arrays over samples)."""

    t_s: NDArray[np.float64]
    position_m: NDArray[np.float64]
    phi_under_body: NDArray[np.float64]
    gait: NDArray[np.float64]  # (m, 3) theta_s, theta_0, d_c [rad, rad, -] the board runs
    load_est_nm: NDArray[np.float64]  # (m, 6) the firmware's estimate
    load_true_nm: NDArray[np.float64]  # (m, 6) the plant's
    leg_k_n_m: NDArray[np.float64]  # (m, 6) each leg's last measured resistance [N/m]
    adapt_row: NDArray[np.int64]


def boundary_trace(
    track: Track,
    start_gait: tuple[float, float, float, float],
    seconds: float,
    step: tuple[float, float, float],
    cfg: FirmwareConfig | None = None,
    sample_ticks: int = 5,
) -> BoundaryTrace:
    """The adaptive mode from ``start_gait`` over ``track`` for ``seconds`` (one lane)."""
    cfg = cfg if cfg is not None else FirmwareConfig(watchdog_timeout_ms=0)
    rig = BatchRig(1, cfg, law=ANISOTROPIC, track=track)
    start_lanes(rig, np.array([start_gait], dtype=np.float64), adaptive=True, step=step)
    fw = rig.firmware
    b = rig.board.state
    m = int(seconds * fw.tick_hz) // sample_ticks
    t = np.empty(m)
    x = np.empty(m)
    gait = np.empty((m, 3))
    est = np.empty((m, 6))
    true = np.empty((m, 6))
    kk = np.empty((m, 6))
    row = np.empty(m, np.int64)
    for i in range(m):
        rig.run(sample_ticks)
        t[i] = (i + 1) * sample_ticks / fw.tick_hz
        x[i] = rig.body.position_m[0]
        gait[i] = fw.gait_raws[0, :3] / 1000.0
        est[i] = fw.load_q24[0] / TORQUE.scale
        true[i] = b.load_leg_nm[0]
        kk[i] = fw.fw.leg_k_q16[0] / 65536.0
        row[i] = fw.adapt_bin[0]
    phi_of = np.array([p.phi for p in track.patches])
    return BoundaryTrace(
        t_s=t, position_m=x, phi_under_body=phi_of[track.locate(x)[1]], gait=gait, load_est_nm=est,
        load_true_nm=true, leg_k_n_m=kk, adapt_row=row,
    )  # fmt: skip
