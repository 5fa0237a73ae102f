"""The paper-reproduction figures (matplotlib, Agg backend), written as PNG.

``sandbot figures --out docs`` regenerates all of them. Every figure marks the speeds the
paper measured where its text gives them (open diamonds, "measured (Li et al. 2010)") and
hatches the gaits the firmware rejects instead of plotting a speed there
(:mod:`host_tools.studies.figures_ground`):

* ``landscape_aniso.png`` / ``landscape_iso.png`` -- speed over (theta_s, theta_0) at d_c = 0.5
  with HGK, SGK, OPT and the peak marked (Fig. 5c / 3b), beside their model speeds at their
  own d_c against the measured ones;
* ``speed_vs_duty.png`` -- v(d_c) at {1.5, -0.5}, with and without the tripod-overlap
  correction, the model as published, and the time-domain plant with ideal legs (Fig. 6b);
* ``speed_vs_theta_s.png`` -- v(theta_s) at theta_0 = -0.5, d_c = 0.5 (Fig. 6a);
* ``body_ideal.png`` -- body position of the time-domain plant for HGK, SGK and OPT with
  ideal clock-following legs, beside the closed-form model's slope and the measured one;
* ``closed_loop_landscape.png`` -- the closed-loop landscape on the batched HIL rig (41 x 81
  at d_c = 0.5) beside the model's;
* ``closed_loop_cuts.png`` -- v(d_c) and v(theta_s) closed loop against the model as
  published and the project's model;
* ``speed_vs_omega.png`` -- speed against omega 2-16 rad/s for HGK, SGK, OPT: the model, the
  model as published and the closed loop;
* ``speed_vs_phi.png`` -- speed against the packing fraction 0.55-0.64 at omega 8, the
  paper's phi = 0.605 marked;
* ``adaptation_boundary.png`` -- the firmware's adaptive mode across loose-to-packed
  boundaries: the gait it runs, the resistance each leg measured, one leg's estimated and
  true load, the body speed (:mod:`host_tools.studies.figures_adapt`).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from firmware.states import ResultCode  # noqa: E402
from host_tools.plant import body, ideal, model  # noqa: E402
from host_tools.plant.forces import ANISOTROPIC, ISOTROPIC, ForceLaw  # noqa: E402
from host_tools.studies.figures_adapt import adaptation_figure  # noqa: E402
from host_tools.studies.figures_ground import (  # noqa: E402
    MARKS,
    MEASURED,
    MEASURED_LABEL,
    closed_loop,
    draw_measured,
    firmware_accepts,
    firmware_codes,
    omega_figure,
    phi_figure,
    shade_rejected,
)


def landscape_figure(
    out: Path | str,
    law: ForceLaw = ANISOTROPIC,
    duty: float = 0.5,
    omega: float = model.OMEGA_RAD_S,
    overlap: bool = True,
    paper: bool = False,
) -> model.Landscape:
    """Draw the speed landscape (401 x 801) to ``out`` with the named gaits, beside a panel of
    their model speeds at their own d_c against the measured ones; returns the landscape."""
    land = model.landscape(duty, omega, law, overlap, paper=paper)
    ts_pk, t0_pk, v_pk = land.peak()
    fig, (ax, side) = plt.subplots(
        1, 2, figsize=(10.0, 4.4), dpi=120, gridspec_kw={"width_ratios": [2.6, 1.0]}
    )
    mesh = ax.pcolormesh(
        land.theta_0_rad, land.theta_s_rad, land.speed_m_s * 100.0, shading="auto", cmap="viridis"
    )
    fig.colorbar(mesh, ax=ax, label="model speed [cm/s]")
    names = [*MARKS, "peak"]
    for k, name in enumerate(MARKS):
        label, color, marker = MARKS[name]
        ts, t0, dc = model.GAITS[name]
        v_here = float(model.speed(ts, t0, duty, omega, law, overlap, paper)) * 100.0
        v_own = float(model.speed(ts, t0, dc, omega, law, overlap, paper)) * 100.0
        open_ = name == "opt"  # drawn open and larger: visible around the peak star
        ax.plot(t0, ts, marker=marker, color=color, mfc="none" if open_ else color,
                mec=color if open_ else "white", mew=2 if open_ else 1, ms=13 if open_ else 8,
                ls="none", zorder=4,
                label=f"{label} {{{ts}, {t0}}}: {v_here:.1f} at $d_c$ {duty:g}, {v_own:.2f} at its "
                f"$d_c$ {dc:g}")  # fmt: skip
        side.plot(k, v_own, marker=marker, color=color, ms=8, ls="none")
        draw_measured(side, k, MEASURED[name], label=MEASURED_LABEL if k == 0 else None)
    ax.plot(t0_pk, ts_pk, marker="*", color="white", mec="black", ms=10, ls="none", zorder=5,
            label=f"peak {{{ts_pk:.3f}, {t0_pk:.3f}}}: {v_pk * 100:.1f} cm/s")  # fmt: skip
    pk = MEASURED["peak"]
    ax.plot(pk.theta_0, pk.theta_s, "D", mfc="none", mec="black", ms=6, ls="none", zorder=6,
            label=f"{MEASURED_LABEL}: peak ~{pk.speed_m_s * 100:g} cm/s")  # fmt: skip
    side.plot(3, v_pk * 100.0, "*", color="white", mec="black", ms=12, ls="none",
              label=f"model (at each gait's own $d_c$; peak at {duty:g})")  # fmt: skip
    draw_measured(side, 3, pk, label=None)
    side.set_xticks(range(len(names)), [MARKS[n][0] if n in MARKS else "peak" for n in names])
    side.set_xlim(-0.6, 3.6)
    side.set_ylim(0, max(v_pk * 100.0, 10.0) * 1.25)
    side.set_ylabel("speed [cm/s]")
    side.set_title(r"model vs measured ($\omega$ = 8, $\phi$ = 0.605)", fontsize=8)
    side.legend(fontsize=6, loc="upper left")
    ax.set_xlabel(r"$\theta_0$ [rad]")
    ax.set_ylabel(r"$\theta_s$ [rad]")
    name = "anisotropic" if law.kind == "aniso" else "isotropic"
    ax.set_title(
        f"{name} law, $d_c$ = {duty:g}, $\\omega$ = {omega:g} rad/s"
        + ("" if overlap else " (no overlap correction)")
        + f"\n{model.VARIANT_LABEL[paper]}",
        fontsize=8,
    )
    ax.legend(loc="lower left", fontsize=6, framealpha=0.85)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return land


def ideal_speed(
    theta_s: float,
    theta_0: float,
    duty: float,
    omega: float = model.OMEGA_RAD_S,
    law: ForceLaw = ANISOTROPIC,
    cycles: int = 3,
    step_s: float = 5e-4,
) -> tuple[body.BodyTrajectory, float]:
    """Time-domain plant with ideal clock-following legs: trajectory and speed [m/s]."""
    t = ideal.ideal_time_grid(duty, omega, cycles, step_s)
    ang = ideal.ideal_leg_angles(t, theta_s, theta_0, duty, omega)
    traj = body.integrate_body(t, ang, law=law)
    figs = body.whole_cycle_speed(traj.t_s, traj.position_m, traj.leg_angle_rad[:, 0])
    return traj, figs.average_speed_m_s


#: {theta_s, theta_0} of the d_c cuts (Fig. 6b): the measured peak's and OPT's
DUTY_CUT = (1.5, -0.5)


def duty_cut(dc: NDArray, law: ForceLaw = ANISOTROPIC) -> dict[str, NDArray]:
    """v(d_c) [cm/s] at ``DUTY_CUT``, omega 8, NaN where the firmware rejects the gait:
    ``overlap`` (project's model), ``no_overlap``, ``paper`` (as published); ``codes``."""
    ts, t0 = DUTY_CUT
    codes = firmware_codes(ts, t0, dc, model.OMEGA_RAD_S)
    ok = codes == int(ResultCode.ACCEPTED)
    out = {
        key: np.where(ok, model.speed(ts, t0, dc, law=law, overlap=ov, paper=pp) * 100.0, np.nan)
        for key, ov, pp in (("overlap", True, False), ("no_overlap", False, False),
                            ("paper", True, True))
    }  # fmt: skip
    return {**out, "codes": codes}


def _measured_on_duty_cut(ax: Axes) -> None:
    """The measured points Fig. 6b's cut holds: swimming over region I, the peak, OPT."""
    draw_measured(ax, 0.05, MEASURED["swim"])
    draw_measured(ax, 0.5, MEASURED["peak"], label=None)
    draw_measured(ax, MEASURED["opt"].duty, MEASURED["opt"], color="tab:green", label=None)
    lo, hi = MEASURED["swim"].duty_span or (0.0, 0.1)
    ax.axvspan(lo, hi, color="tab:cyan", alpha=0.12, lw=0, zorder=0)
    ax.text(hi, 2.2, " region I (Fig. 6b):\n swimming, measured ~1", fontsize=6, va="bottom")


def duty_figure(out: Path | str, law: ForceLaw = ANISOTROPIC) -> None:
    """v(d_c) at {theta_s, theta_0} = {1.5, -0.5} (Fig. 6b), the measured points beside."""
    dc = np.linspace(0.0025, 1.0, 400)
    cut = duty_cut(dc, law)
    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=120)
    ax.plot(dc, cut["no_overlap"], color="tab:blue", label="model, no tripod overlap")
    ax.plot(
        dc, cut["overlap"], "--", color="tab:blue", label="model (project's): overlap from contact"
    )
    ax.plot(dc, cut["paper"], "-.", color="tab:purple",
            label="model as published (linear overlap, no swimming)")  # fmt: skip
    pts = np.array([0.05, 0.08, 0.1, 0.2, 0.3, 0.36, 0.4, 0.45, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95])
    pts = pts[firmware_accepts(*DUTY_CUT, pts, model.OMEGA_RAD_S)]
    td = [ideal_speed(*DUTY_CUT, d, law=law)[1] * 100 for d in pts]
    ax.plot(pts, td, "o", color="tab:orange", label="time-domain plant, ideal legs")
    _measured_on_duty_cut(ax)
    shade_rejected(ax, (0.0, 1.0), lambda x: (*DUTY_CUT, x, model.OMEGA_RAD_S), "$d_c$")
    ax.set_xlabel("$d_c$")
    ax.set_ylabel("speed [cm/s]")
    ax.set_title(r"$\{\theta_s, \theta_0\}$ = {1.5, -0.5}, $\omega$ = 8 rad/s, $\phi$ = "
                 f"{law.phi:g}", fontsize=9)  # fmt: skip
    ax.set_xlim(0, 1)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.27, 0.0))
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def theta_s_figure(out: Path | str) -> None:
    """v(theta_s) at theta_0 = -0.5, d_c = 0.5, both laws (Fig. 6a), the measured points
    beside (the peak; SGK, whose speed the paper finds matches the d_c 0.5 data)."""
    ts = np.linspace(0.0, 2.0, 401)
    ok = firmware_accepts(ts, -0.5, 0.5, model.OMEGA_RAD_S)
    fig, ax = plt.subplots(figsize=(6.4, 3.9), dpi=120)
    for law, style in ((ANISOTROPIC, "-"), (ISOTROPIC, ":")):
        v = np.where(ok, model.speed(ts, -0.5, 0.5, law=law) * 100, np.nan)
        ax.plot(ts, v, style, label=f"{'anisotropic' if law.kind == 'aniso' else 'isotropic'} law")
    ax.axvline(1.5, color="0.6", lw=0.8, label=r"OPT's $\theta_s$ = 1.5")
    draw_measured(ax, 1.5, MEASURED["peak"])
    sgk = MEASURED["sgk"]
    draw_measured(ax, sgk.theta_s, sgk, color="tab:blue", label=f"{MEASURED_LABEL}: SGK "
                  f"(its $d_c$ {sgk.duty:g}, matches the 0.5 data)")  # fmt: skip
    shade_rejected(ax, (0.0, 2.0), lambda x: (x, -0.5, 0.5, model.OMEGA_RAD_S), r"$\theta_s$")
    ax.set_xlabel(r"$\theta_s$ [rad]")
    ax.set_ylabel("speed [cm/s]")
    bound = float(model.theta_s_bound(0.5, 8.0))
    note = (
        rf"aniso walking stops at $\theta_s$ = {bound:.2f}"
        if bound <= 2.0
        else r"aniso walks over the whole controller range $\theta_s \leq$ 2"
    )
    ax.set_title(rf"$\theta_0$ = -0.5, $d_c$ = 0.5 ({note})", fontsize=9)
    ax.set_xlim(0, 2)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def body_figure(out: Path | str, law: ForceLaw = ANISOTROPIC) -> None:
    """Body position with ideal legs for HGK, SGK, OPT vs the closed-form slope (dotted) and
    the measured speed (dashed)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.9), dpi=120)
    for name, (label, color, _) in MARKS.items():
        ts, t0, dc = model.GAITS[name]
        traj, v = ideal_speed(ts, t0, dc, law=law)
        v_cf = float(model.speed(ts, t0, dc, law=law))
        v_me = MEASURED[name].speed_m_s
        ax.plot(
            traj.t_s,
            traj.position_m * 100,
            color=color,
            label=f"{label}: plant {v * 100:.2f}, model {v_cf * 100:.2f}, "
            f"measured ~{v_me * 100:g} cm/s",
        )
        ax.plot(traj.t_s, v_cf * traj.t_s * 100, ":", color=color, lw=0.8)
        ax.plot(traj.t_s, v_me * traj.t_s * 100, "--", color=color, lw=1.0, alpha=0.7)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("body position [cm]")
    ax.set_title("time-domain plant, ideal clock-following legs\n"
                 f"(dotted: model; dashed: {MEASURED_LABEL})", fontsize=9)  # fmt: skip
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


#: (theta_s, theta_0) points of the closed-loop landscape (the paper's Fig. 3 grid)
CLOSED_LOOP_GRID = (41, 81)


def closed_loop_landscape_figure(out: Path | str, law: ForceLaw = ANISOTROPIC) -> None:
    """The closed-loop landscape (``CLOSED_LOOP_GRID``, d_c = 0.5) beside the model's."""
    n_s, n_0 = CLOSED_LOOP_GRID
    ts, t0 = np.linspace(0.0, 2.0, n_s), np.linspace(-2.0, 2.0, n_0)
    g = np.stack(np.meshgrid(ts, t0, indexing="ij"), axis=-1).reshape(-1, 2)
    gaits = np.column_stack([g, np.full(len(g), 0.5), np.full(len(g), model.OMEGA_RAD_S)])
    closed = closed_loop(gaits, law).reshape(n_s, n_0)
    ok = firmware_accepts(ts[:, None], t0[None, :], 0.5, model.OMEGA_RAD_S)
    modelled = np.where(ok, model.speed(ts[:, None], t0[None, :], 0.5, law=law) * 100.0, np.nan)
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.2), dpi=110, sharey=True)
    top = float(np.nanmax([np.nanmax(closed), np.nanmax(modelled)]))
    pk = MEASURED["peak"]
    for ax, data, title in (
        (axes[0], closed, "closed loop: firmware PD + motors + terrain (2 + 4 cycles)"),
        (axes[1], modelled, "closed-form model (project's)"),
    ):
        mesh = ax.pcolormesh(t0, ts, data, shading="nearest", cmap="viridis", vmin=0, vmax=top)
        for name, (label, color, marker) in MARKS.items():
            gts, gt0, _ = model.GAITS[name]
            me = MEASURED[name].speed_m_s * 100
            ax.plot(gt0, gts, marker=marker, color=color, mec="white", ms=8, ls="none",
                    label=f"{label} ({MEASURED_LABEL}: ~{me:g} cm/s)")  # fmt: skip
        ax.plot(pk.theta_0, pk.theta_s, "D", mfc="none", mec="black", ms=12, mew=1.5, ls="none",
                label=f"{MEASURED_LABEL}: peak ~{pk.speed_m_s * 100:g} cm/s")  # fmt: skip
        ax.set_xlabel(r"$\theta_0$ [rad]")
        ax.set_title(title, fontsize=9)
    axes[0].set_ylabel(r"$\theta_s$ [rad]")
    axes[0].legend(loc="lower left", fontsize=6)
    fig.colorbar(mesh, ax=axes, label="speed [cm/s] (blank: rejected by the firmware)")
    fig.suptitle(f"{law.kind} law, $d_c$ = 0.5, $\\omega$ = 8 rad/s", fontsize=10)
    fig.savefig(out)
    plt.close(fig)


def broken_at_jumps(y: NDArray, max_jump: float) -> NDArray:
    """``y`` with NaN put between neighbours that differ by more than ``max_jump``, so that a
    line drawn through it stops there instead of ramping across the step (a copy, one
    longer per break; pair it with :func:`broken_x`)."""
    cut = np.flatnonzero(np.abs(np.diff(y)) > max_jump) + 1
    return np.insert(np.asarray(y, dtype=np.float64), cut, np.nan)


def broken_x(x: NDArray, y: NDArray, max_jump: float) -> NDArray:
    """The abscissae matching :func:`broken_at_jumps` (midpoints at the breaks)."""
    cut = np.flatnonzero(np.abs(np.diff(y)) > max_jump) + 1
    return np.insert(np.asarray(x, dtype=np.float64), cut, 0.5 * (x[cut - 1] + x[cut]))


def _cut_gaits(x: NDArray, axis: str) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """The gaits of a cut: d_c at ``DUTY_CUT`` or theta_s at theta_0 -0.5, d_c 0.5, omega 8."""
    f = np.ones_like(np.asarray(x, dtype=np.float64))
    om = model.OMEGA_RAD_S * f
    if axis == "d_c":
        return DUTY_CUT[0] * f, DUTY_CUT[1] * f, x * f, om
    return x * f, -0.5 * f, 0.5 * f, om


def closed_loop_cuts_figure(out: Path | str, law: ForceLaw = ANISOTROPIC) -> None:
    """v(d_c) at {1.5, -0.5} and v(theta_s) at theta_0 = -0.5, d_c = 0.5: closed loop
    against the model as published and the project's model. The closed loop's line stops
    where the firmware rejects the gaits (hatched, with the bound) and at any step between
    neighbours larger than twice the project's model's largest one on the same grid."""
    cuts = (
        ("d_c", "$d_c$", np.linspace(0.05, 0.95, 73), (0.0, 1.0),
         r"$\{\theta_s, \theta_0\}$ = {1.5, -0.5}, $\omega$ = 8 rad/s"),
        ("theta_s", r"$\theta_s$", np.linspace(0.05, 2.0, 40), (0.0, 2.0),
         r"$\theta_0$ = -0.5, $d_c$ = 0.5, $\omega$ = 8 rad/s"),
    )  # fmt: skip
    gaits = [np.column_stack(_cut_gaits(x, axis)) for axis, _, x, _, _ in cuts]
    closed = closed_loop(np.vstack(gaits), law)
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.2), dpi=110)
    start = 0
    for ax, (axis, sym, x, x_range, title), g in zip(axes, cuts, gaits, strict=True):
        c = closed[start : start + x.size]
        start += x.size
        a = (g[:, 0], g[:, 1], g[:, 2], g[:, 3])
        ok = firmware_accepts(*a)
        mine = np.where(ok, model.speed(*a, law=law) * 100, np.nan)
        ax.plot(x, mine, "--", color="tab:blue", label="model (project's)")
        ax.plot(x, np.where(ok, model.speed(*a, law=law, paper=True) * 100, np.nan), "-.",
                color="tab:purple", label="model as published")  # fmt: skip
        jump = 2.0 * float(np.nanmax(np.abs(np.diff(mine)), initial=0.0))
        n_breaks = int(np.count_nonzero(np.abs(np.diff(c)) > jump))
        ax.plot(broken_x(x, c, jump), broken_at_jumps(c, jump), "o-", color="tab:orange", ms=3,
                lw=0.8, label="closed loop (HIL rig)")  # fmt: skip
        spans = shade_rejected(ax, x_range, partial(_cut_gaits, axis=axis), sym)
        stops = ", ".join(f"{sym} {lo:.3g}-{hi:.3g}" for lo, hi, _ in spans) or "nowhere"
        ax.set_title(f"{title}\nclosed loop not run where the firmware rejects the gait ({stops});"
                     f"\nits line breaks at steps > {jump:.2g} cm/s (2x the model's largest "
                     f"between neighbours): {n_breaks} here",
                     fontsize=7)  # fmt: skip
        ax.set_xlabel(sym + (" [rad]" if axis == "theta_s" else ""))
        ax.set_ylabel("speed [cm/s]")
        ax.set_xlim(*x_range)
        ax.set_ylim(bottom=0)
    _measured_on_duty_cut(axes[0])
    draw_measured(axes[1], 1.5, MEASURED["peak"])
    sgk = MEASURED["sgk"]
    draw_measured(axes[1], sgk.theta_s, sgk, color="tab:blue", label=None)
    axes[0].legend(fontsize=6, loc="lower right", bbox_to_anchor=(0.79, 0.02))
    axes[1].legend(fontsize=6, loc="lower right", bbox_to_anchor=(1.0, 0.08))
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


#: make_all's files, in order, and what draws each
FIGURES = (
    ("landscape_aniso.png", lambda p: landscape_figure(p, ANISOTROPIC)),
    ("landscape_iso.png", lambda p: landscape_figure(p, ISOTROPIC)),
    ("speed_vs_duty.png", duty_figure),
    ("speed_vs_theta_s.png", theta_s_figure),
    ("body_ideal.png", body_figure),
    ("closed_loop_landscape.png", closed_loop_landscape_figure),
    ("closed_loop_cuts.png", closed_loop_cuts_figure),
    ("speed_vs_omega.png", omega_figure),
    ("speed_vs_phi.png", phi_figure),
    ("adaptation_boundary.png", adaptation_figure),
)


def make_all(out_dir: Path | str = "docs") -> list[Path]:
    """Write every figure into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, draw in FIGURES:
        draw(out / name)
        paths.append(out / name)
    return paths
