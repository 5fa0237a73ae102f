"""``sandbot plot``: one figure of a telemetry log, a panel per quantity, legs by tripod.

Panels, over firmware time: leg angles unwrapped (multi-turn) with their clock targets
(angle + tracking error), tracking error, PWM, the board's state, and the body distance the
plant computes from the legs (as ``sandbot speed`` does). A log with LOAD_TELEM adds a panel
of each leg's estimated load torque, with every finished stroke marked by its ground class
(at its solid score), and, when its GAIT_STATUS carries the gait changes (sandbot-4), one of
the gait in use (theta_s, theta_0, d_c) with the adaptive mode's time shaded. Tripod A (legs
0, 3, 4) is drawn in solid lines, tripod B (1, 2, 5) dashed. Any log
``host_tools.logs.telemetry`` reads.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from firmware.states import State
from host_tools.errors import TelemetryError
from host_tools.logs.messages import PWM_NOTE, GroundClass
from host_tools.logs.speed import segments_from_log
from host_tools.logs.telemetry import TelemetryLog, read_log
from host_tools.plant.forces import ANISOTROPIC, ForceLaw

if TYPE_CHECKING:
    from matplotlib.axes import Axes

TRIPOD_A = (0, 3, 4)
TRIPOD_B = (1, 2, 5)
PANELS = ("angle", "error", "pwm", "state", "distance")
#: the panels a log with LOAD_TELEM adds (``gait``: when its GAIT_STATUS has the changes)
LOAD_PANELS = ("load", "gait")
_HEIGHTS = {"angle": 3, "error": 1.5, "pwm": 1.5, "state": 1, "distance": 1.5, "load": 2, "gait": 1.5}  # fmt: skip
#: how each ground class's strokes are marked on the load panel
STROKE_MARKERS = {
    GroundClass.SOLID: "o",
    GroundClass.FLUID: "v",
    GroundClass.NO_CONTACT: "x",
    GroundClass.UNKNOWN: ".",
}
_COLOURS = {0: "tab:red", 3: "tab:orange", 4: "tab:brown", 1: "tab:blue", 2: "tab:cyan", 5: "tab:purple"}  # fmt: skip


@dataclass(frozen=True)
class PlotInfo:
    path: str
    samples_per_leg: list[int]  # MOTOR_TELEM samples drawn per leg
    states: int  # STATUS samples drawn
    distance_samples: int  # body-distance points drawn
    width_px: int
    height_px: int
    panels: list[str] = field(default_factory=lambda: list(PANELS))  # drawn, top to bottom
    load_samples_per_leg: list[int] = field(default_factory=list)  # LOAD_TELEM samples per leg
    strokes: dict[str, int] = field(default_factory=dict)  # stroke markers per class name
    gait_samples: int = 0  # GAIT_STATUS points of the gait panel


def plot_log(
    log_path: Path | str,
    out: Path | str,
    node: int = 1,
    law: ForceLaw = ANISOTROPIC,
    dpi: int = 100,
) -> PlotInfo:
    """Write the figure of ``log_path`` (node ``node``) to ``out`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = read_log(log_path, node)
    if all(leg.tick.size == 0 for leg in log.legs):
        raise TelemetryError(f"no MOTOR_TELEM frames of node {node} in {log_path}")
    panels = list(PANELS)
    if log.has_load:
        panels.append("load")
        if log.gait_trace.has_changes:
            panels.append("gait")
    width_in = 11.0
    height_in = 11.0 * sum(_HEIGHTS[p] for p in panels) / sum(_HEIGHTS[p] for p in PANELS)
    fig, axes = plt.subplots(
        len(panels), 1, figsize=(width_in, height_in), sharex=True,
        gridspec_kw={"height_ratios": [_HEIGHTS[p] for p in panels]},
    )  # fmt: skip
    ax_a, ax_e, ax_p, ax_s, ax_d = axes[: len(PANELS)]
    for legs, style, tripod in ((TRIPOD_A, "-", "A"), (TRIPOD_B, "--", "B")):
        for i in legs:
            leg = log.legs[i]
            c = _COLOURS[i]
            lab = f"leg {i} ({tripod})"
            ax_a.plot(leg.t_s, leg.angle_rad, style, color=c, lw=1, label=lab)
            ax_a.plot(leg.t_s, leg.angle_rad + leg.error_rad, ":", color=c, lw=0.8)
            ax_e.plot(leg.t_s, 1000 * leg.error_rad, style, color=c, lw=0.8, label=lab)
            ax_p.plot(leg.t_s, leg.pwm, style, color=c, lw=0.8, label=lab)
    ax_a.plot([], [], ":", color="0.3", label="clock target (dotted)")
    ax_a.set_ylabel("leg angle,\nunwrapped [rad]")
    ax_a.legend(fontsize=7, ncol=4, loc="upper left")
    ax_e.set_ylabel("tracking error\n[mrad]")
    ax_p.set_ylabel("PWM [duty, motor]")
    ax_p.set_title(PWM_NOTE, fontsize=7, loc="left")
    ax_p.set_ylim(-1.05, 1.05)
    st = log.states
    if st.size:
        ax_s.step(st[:, 0] * log.tick_period_us * 1e-6, st[:, 1], where="post", color="k", lw=1)
    ax_s.set_yticks([s.value for s in State], [s.name for s in State], fontsize=7)
    ax_s.set_ylabel("state")
    n_dist = _distance_panel(ax_d, log, law)
    strokes = _load_panel(axes[panels.index("load")], log) if "load" in panels else {}
    n_gait = _gait_panel(axes[panels.index("gait")], log) if "gait" in panels else 0
    axes[-1].set_xlabel("firmware time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{Path(log_path).name}: node {node}")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return PlotInfo(
        str(out),
        [int(leg.tick.size) for leg in log.legs],
        int(st.shape[0]),
        n_dist,
        int(round(width_in * dpi)),
        int(round(height_in * dpi)),
        panels,
        [int(leg.tick.size) for leg in log.load] if log.has_load else [],
        strokes,
        n_gait,
    )


def _distance_panel(ax: Axes, log: TelemetryLog, law: ForceLaw) -> int:
    """The body distance the plant computes from the legs, segment after segment; the
    points drawn."""
    n_dist = 0
    try:
        segments = segments_from_log(log, law)
    except TelemetryError:
        segments = []
    offset = 0.0
    for seg in segments:
        ax.plot(seg.t_s, 100 * (offset + seg.position_m), color="k", lw=1)
        offset += seg.segment_distance_m  # the whole segment's travel, not its window's
        n_dist += int(seg.t_s.size)
    ax.set_ylabel(f"body distance\n[cm] ({law.kind})")
    return n_dist


def _load_panel(ax: Axes, log: TelemetryLog) -> dict[str, int]:
    """Each leg's estimated load torque, and each finished stroke marked by its ground
    class at its solid score; the markers drawn per class name."""
    for legs, style in ((TRIPOD_A, "-"), (TRIPOD_B, "--")):
        for i in legs:
            leg = log.load[i]
            ax.plot(leg.t_s, leg.torque_n_m, style, color=_COLOURS[i], lw=0.8, label=f"leg {i}")
    s = log.strokes
    drawn: dict[str, int] = {}
    for cls, marker in STROKE_MARKERS.items():
        sel = s.ground_class == int(cls)
        if not sel.any():
            continue
        colours = [_COLOURS.get(int(leg), "k") for leg in s.leg[sel]]
        ax.scatter(s.t_s[sel], s.solid_score_n_m[sel], c=colours, marker=marker, s=18,
                   zorder=3, label=f"stroke: {cls.name}")  # fmt: skip
        drawn[cls.name] = int(sel.sum())
    ax.axhline(0.0, color="0.5", lw=0.5)
    ax.set_ylabel("estimated load\n[N m] (leg)")
    ax.legend(fontsize=7, ncol=5, loc="upper left")
    return drawn


def _gait_panel(ax: Axes, log: TelemetryLog) -> int:
    """The gait in use over time (theta_s, theta_0 [rad]; d_c on the right axis), the
    adaptive mode's time shaded; the GAIT_STATUS points drawn."""
    g = log.gait_trace
    ax.step(g.t_s, g.theta_s, where="post", color="tab:green", lw=1, label="theta_s")
    ax.step(g.t_s, g.theta_0, where="post", color="tab:olive", lw=1, label="theta_0")
    ax.set_ylabel("gait [rad]")
    right = ax.twinx()
    right.step(g.t_s, g.duty, where="post", color="tab:gray", lw=1, label="d_c")
    right.set_ylabel("d_c")
    right.set_ylim(0.0, 1.0)
    if g.adaptive.any():
        ax.fill_between(g.t_s, 0, 1, where=g.adaptive, step="post", color="tab:green",
                        alpha=0.08, transform=ax.get_xaxis_transform(), label="adaptive mode")  # fmt: skip
    lines, labels = ax.get_legend_handles_labels()
    more, more_labels = right.get_legend_handles_labels()
    ax.legend(lines + more, labels + more_labels, fontsize=7, ncol=4, loc="upper left")
    return int(g.t_s.size)
