"""``sandbot track``: one robot over a track of ground patches, a fixed gait or the
firmware's adaptive gait mode from it, measured.

Examples::

    sandbot track --track "phi=0.58:0.5,phi=0.63:0.5" --preset sgk --seconds 60 --json
    sandbot track --track "phi=0.58:0.5,phi=0.63:0.5" --preset hgk --adaptive --seconds 60
    sandbot track --track "phi=0.605:1000" --theta-s 1.1 --theta-0 -0.5 --dc 0.45 --seconds 8

Exit codes: 0 ok; 1 the run failed (the board faulted, refused the mode or stopped
answering); 2 usage error or a value outside its range (the message names the range or the
track's grammar).
"""

from __future__ import annotations

import json
import sys

import click

from firmware.config import PRESETS, Gait
from host_tools.cli.law_options import track_option
from host_tools.cli.ops import D_C, OMEGA, THETA_0, THETA_S
from host_tools.cli.params import Real
from host_tools.plant.terrain import TRACK_FORMAT, Track
from host_tools.studies.track_run import MAX_SECONDS, TrackRun, check_gait

SECONDS = Real(0.0, MAX_SECONDS, "s", lo_open=True)


def _gait(
    preset: str | None,
    theta_s: float | None,
    theta_0: float | None,
    dc: float | None,
    omega: float | None,
) -> Gait:
    """The gait the options name (``gait set``'s rules), or a usage error."""
    given = [v is not None for v in (theta_s, theta_0, dc)]
    if preset is not None:
        if any(given):
            raise click.UsageError("give either --preset or --theta-s/--theta-0/--dc, not both")
        g = PRESETS[preset]
        return Gait(g.theta_s, g.theta_0, g.d_c, g.omega if omega is None else omega)
    if not all(given):
        raise click.UsageError("give --preset NAME, or all of --theta-s, --theta-0 and --dc")
    assert theta_s is not None and theta_0 is not None and dc is not None
    return Gait(theta_s, theta_0, dc, 8.0 if omega is None else omega)


@click.command()
@track_option
@click.option("--preset", type=click.Choice(sorted(PRESETS)), default=None,
              help="A named gait (omega 8 rad/s unless --omega).")  # fmt: skip
@click.option("--theta-s", type=THETA_S, default=None,
              help=f"Slow-phase extent, allowed {THETA_S.describe()}.")  # fmt: skip
@click.option("--theta-0", type=THETA_0, default=None,
              help=f"Slow-phase centre, allowed {THETA_0.describe()}.")  # fmt: skip
@click.option("--dc", type=D_C, default=None, help=f"Duty cycle, allowed {D_C.describe()}.")
@click.option("--omega", type=OMEGA, default=None,
              help=f"Leg frequency, allowed {OMEGA.describe()} (default 8).")  # fmt: skip
@click.option("--adaptive", is_flag=True,
              help="Start from the gait in the firmware's adaptive gait mode (ADAPT_CMD with "
                   "RUN: the box of every gait, the largest steps per cycle it carries).")  # fmt: skip
@click.option("--seconds", type=SECONDS, required=True,
              help=f"Emulated seconds of RUN measured, allowed {SECONDS.describe()}.")  # fmt: skip
@click.option("--log", "log_path", type=click.Path(dir_okay=False), default=None,
              help="Keep the candump log of every frame here (default: not kept).")  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def cli(
    track: Track | None,
    preset: str | None,
    theta_s: float | None,
    theta_0: float | None,
    dc: float | None,
    omega: float | None,
    adaptive: bool,
    seconds: float,
    log_path: str | None,
    as_json: bool,
) -> None:
    """Run one robot (firmware, CAN stack, HIL rig) over --track with a fixed gait, or the
    adaptive gait mode from it (--adaptive), and print the distance and speed the bench
    measured.

    The host sets the gait, STAND and RUN over CAN (heartbeats on; with --adaptive, ADAPT_CMD
    before RUN is reached, so the mode starts with RUN, before the clock's first step), lets the board run
    --seconds emulated seconds in RUN, then stops it (the cycle finished, IDLE; a stop ends
    the mode). Measured: the rig's
    body position from the tick the board entered RUN to --seconds later; speed = that
    distance / --seconds (no cycle skipped; the stand-up and the stopping cycle are not
    measured). JSON: distance_m, speed_m_s, the track, the gait the board held, patches
    crossed, time on each phi, each patch visit, the model's speed over the track, the final
    state and leg speed, emulated and wall seconds; with --adaptive also every gait the board
    reported (GAIT_STATUS) and how many changes it counted."""
    if track is None:
        raise click.UsageError(f"--track is required: {TRACK_FORMAT}")
    gait = _gait(preset, theta_s, theta_0, dc, omega)
    try:
        check_gait(gait)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    from host_tools.errors import SandbotError
    from host_tools.studies.track_run import run_track

    try:
        run = run_track(
            track, gait, seconds, gait_name=preset, log_path=log_path, adaptive=adaptive
        )
    except (SandbotError, OSError) as exc:
        click.echo(f"sandbot track: {exc}", err=True)
        sys.exit(1)
    if as_json:
        click.echo(json.dumps(run.to_dict(), indent=2))
    else:
        click.echo(_text(run))
    if run.final_state != "IDLE":
        sys.exit(1)


def _text(run: TrackRun) -> str:
    m, g = run.measurement, run.gait
    name = run.gait_name.upper() if run.gait_name else "gait"
    lines = [
        f"{name} {{theta_s {g.theta_s:.3f}, theta_0 {g.theta_0:.3f}, d_c {g.d_c:.3f}}} at "
        f"{g.omega:.2f} rad/s over {run.track.spec()}",
        f"distance {m.distance_m:.3f} m in {m.measured_s:g} s of RUN: {100 * m.speed_m_s:.2f} "
        f"cm/s (model over the track {100 * run.model_speed_m_s:.2f} cm/s)",
        f"patches crossed {m.patches_crossed}; time on "
        + ", ".join(f"phi {phi:g} {t:.1f} s" for phi, t in m.time_by_phi_s.items()),
        *(
            [
                f"adaptive mode: {run.adapt_changes} gait changes; the last "
                + _gait_text(run.gaits_seen[-1])
                if run.gaits_seen
                else "adaptive mode: no change"
            ]
            if run.adaptive
            else []
        ),
        f"ended {run.final_state}, fastest leg {run.final_leg_speed_rad_s:.3f} rad/s; "
        f"{run.emulated_s:.1f} s emulated in {run.wall_s:.1f} s wall",
    ]
    return "\n".join(lines)


def _gait_text(g: dict[str, float]) -> str:
    return f"{{theta_s {g['theta_s']:.3f}, theta_0 {g['theta_0']:.3f}, d_c {g['d_c']:.3f}}}"
