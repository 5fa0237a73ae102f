"""``adaptation_boundary.png``: the adaptive mode crossing loose-to-packed boundaries (the
figure of docs/adaptation.md), from :func:`host_tools.studies.adaptation.boundary_trace`."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402

from firmware.config import PRESETS  # noqa: E402
from host_tools.plant.terrain import parse_track  # noqa: E402
from host_tools.studies.adaptation import BoundaryTrace, boundary_trace  # noqa: E402
from host_tools.studies.sweep import ADAPT_STEP  # noqa: E402

#: the run drawn: the issue's track, from HGK, long enough for two boundaries each way
TRACK = "phi=0.58:0.5,phi=0.63:0.5"
SECONDS = 32.0
#: [s] the window of the load panel: the first loose-to-packed crossing
LOAD_WINDOW_S = (10.8, 13.4)
LEG = 0  # the leg whose load is drawn (left front: it meets each patch first)


def _shade_packed(ax: Axes, tr: BoundaryTrace) -> None:
    packed = tr.phi_under_body > 0.6
    edges = np.flatnonzero(np.diff(np.r_[0, packed.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(tr.t_s[a], tr.t_s[min(b, len(tr.t_s) - 1)], color="0.9", lw=0)


def adaptation_figure(out: Path | str) -> None:
    """Draw the figure into ``out``."""
    g = PRESETS["hgk"]
    tr = boundary_trace(parse_track(TRACK), (g.theta_s, g.theta_0, g.d_c, g.omega), SECONDS,
                        ADAPT_STEP)  # fmt: skip
    fig, axes = plt.subplots(4, 1, figsize=(8.5, 10.0), sharex=False)
    ax_g, ax_k, ax_l, ax_v = axes
    for ax in (ax_g, ax_k, ax_v):
        _shade_packed(ax, tr)
        ax.set_xlim(0.0, SECONDS)
    for j, (name, style) in enumerate((("theta_s [rad]", "-"), ("theta_0 [rad]", "--"),
                                       ("d_c", ":"))):  # fmt: skip
        ax_g.plot(tr.t_s, tr.gait[:, j], style, color="k", label=name)
    ax_g.set_ylabel("gait the board runs")
    ax_g.legend(loc="center right", fontsize=8)
    ax_g.set_title(f"adaptive mode from HGK over {TRACK} (grey: packed phi 0.63 under the body)",
                   fontsize=9)  # fmt: skip
    for leg in range(6):
        ax_k.plot(tr.t_s, tr.leg_k_n_m[:, leg], lw=0.8, label=f"leg {leg}")
    ax_k.axhline(55.0, color="0.5", lw=0.6, ls=":")
    ax_k.axhline(76.9, color="0.5", lw=0.6, ls=":")
    ax_k.set_ylim(45, 85)
    ax_k.set_ylabel("measured resistance [N/m]")
    ax_k.legend(ncol=6, fontsize=7, loc="upper left")
    w = (tr.t_s >= LOAD_WINDOW_S[0]) & (tr.t_s <= LOAD_WINDOW_S[1])
    ax_l.plot(tr.t_s[w], tr.load_true_nm[w, LEG], color="0.6", lw=1.5, label="plant (true)")
    ax_l.plot(tr.t_s[w], tr.load_est_nm[w, LEG], color="k", lw=0.8, label="firmware estimate")
    ax_l.set_xlim(*LOAD_WINDOW_S)
    ax_l.set_ylabel(f"leg {LEG} load [N m]")
    ax_l.legend(fontsize=8, loc="lower left")
    # body speed over one clock cycle
    period = 2.0 * np.pi / g.omega
    n = max(1, int(round(period / (tr.t_s[1] - tr.t_s[0]))))
    v = (tr.position_m[n:] - tr.position_m[:-n]) / (tr.t_s[n:] - tr.t_s[:-n])
    ax_v.plot(tr.t_s[n:] - period / 2, 100 * v, color="k")
    ax_v.set_ylabel("body speed [cm/s]\n(over one cycle)")
    ax_v.set_xlabel("time in RUN [s]")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
