"""``sandbot sweep``: a closed-loop gait sweep on the batched HIL rig.

Examples::

    sandbot sweep --theta-s 0:2:41 --theta-0 -2:2:81 --dc 0.5 --out sweep/
    sandbot sweep --theta-s 1.1 --theta-0 -0.5 --dc 0.3:0.7:9 --terrain iso --set k_n_m=200
    sandbot sweep --theta-s 0.5:2:7 --set k_n_m=40:90:6 --set dt_s=0.3,0.4   # law axes too
    sandbot sweep ... --workers 2                      # a Dask LocalCluster on 127.0.0.1
    sandbot sweep ... --scheduler tcp://10.0.0.5:8786  # an existing Dask cluster
    sandbot sweep ... --resume                         # continue an interrupted sweep
    sandbot sweep ... --terrain none                   # legs in the air (no-load bench)
    sandbot sweep ... --phi 0.58                       # loose grains (uniform ground)
    sandbot sweep ... --set phi=0.56:0.63:8            # packing fraction as an outer axis
    sandbot sweep ... --track "phi=0.58:0.5,phi=0.63:0.5"  # 0.5 m loose, 0.5 m packed, ...

Each axis is ``START:STOP:COUNT`` (inclusive), one value, or a comma list; so is each
``--set NAME=...`` force-law parameter (more than one value makes it an outer axis). Every gait runs on
its own robot lane: staged through the firmware's validation (rejected gaits are rows with
the reason), STAND, RUN, ``--skip-cycles`` discarded, ``--cycles`` measured. Output in
``--out``: sweep.csv (columns in docs/sweep.md), sweep.json (settings, engine, wall time),
landscape_closed_loop.png, landscape_model.png, landscape_difference.png.

``--phi`` is the ground's packing fraction (the law's ``phi``, as ``--set phi=...``);
``--track`` lays ground patches along the direction of travel instead (every lane starts at
x = 0, the first patch's start; not with ``--phi``), and the model column is then the
closed-form model's time-weighted average over the track (docs/sweep.md).

Ctrl-C keeps every finished chunk; run the same command with ``--resume`` to continue.

Former names, accepted for one release and hidden from ``--help``: ``--law`` (``--terrain``),
``--no-terrain`` (``--terrain none``; with it ``--terrain`` names the model column's law),
``--settle-cycles`` (``--skip-cycles``, as in ``demo`` and ``speed``), ``--no-plots``
(``--no-plot``, as in ``demo``).

Exit codes: 0 ok, 1 failure (e.g. a Dask scheduler that cannot be reached), 2 usage error or
a bad grid (the message names the accepted form or range), 130 interrupted.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from firmware.config import D_C_RANGE, OMEGA_MAX, THETA_0_RANGE, THETA_S_RANGE
from host_tools.cli.law_options import (
    DEFAULT_TERRAIN,
    NO_TERRAIN,
    law_options,
    refuse_phi_with_track,
    track_option,
    with_phi,
)
from host_tools.cli.params import Real, hidden_alias
from host_tools.errors import SweepError

if TYPE_CHECKING:
    from host_tools.plant.terrain import Track
    from host_tools.studies.sweep_run import DaskEngine, InProcess

AXIS_HELP = "START:STOP:COUNT, a value, or V1,V2,..."
#: the firmware's gait validation (firmware.config), which refuses a gait as a row
FIRMWARE_ALLOWS = {
    "theta_s": Real(*THETA_S_RANGE, "rad").describe(),
    "theta_0": Real(*THETA_0_RANGE, "rad").describe(),
    "d_c": Real(*D_C_RANGE).describe(),
    "omega": Real(0.0, OMEGA_MAX, "rad/s", lo_open=True).describe(),
}
SKIP_CYCLES = click.IntRange(0, 1000)


def _axis(ctx: click.Context, param: click.Parameter, value: str) -> tuple[float, ...]:
    """An axis option's values (exit 2 naming the accepted forms)."""
    from host_tools.studies.sweep import parse_axis

    flag = (param.opts or [str(param.name)])[0]
    try:
        return parse_axis(flag, value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None


def _positive(lo: int, hi: int) -> click.IntRange:
    return click.IntRange(lo, hi)


def _law_axes(
    settings: tuple[str, ...],
) -> tuple[dict[str, float], tuple[tuple[str, tuple[float, ...]], ...]]:
    """The ``--set`` items: NAME=VALUE a force-law parameter, NAME=START:STOP:COUNT or
    V1,V2,... a law axis; (parameters, axes)."""
    from host_tools.studies.sweep import parse_axis

    params: dict[str, float] = {}
    law_grid: list[tuple[str, tuple[float, ...]]] = []
    for item in settings:
        key, sep, value = item.partition("=")
        if not sep:
            raise click.BadParameter(f"{item!r} is not NAME=VALUE", param_hint="--set")
        try:
            values = parse_axis(f"--set {key.strip()}", value)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--set") from None
        if len(values) == 1:
            params[key.strip()] = values[0]
        else:
            law_grid.append((key.strip(), values))
    return params, tuple(law_grid)


def _engine(
    threads: int | None, workers: int | None, scheduler: str | None, dashboard: bool
) -> InProcess | DaskEngine:
    """The engine the options name (a Dask one not installed: exit 2; unreachable: 1)."""
    from host_tools.studies import sweep_run as R

    try:
        if workers is not None or scheduler is not None:
            return R.DaskEngine(workers, scheduler, dashboard)
        return R.InProcess(threads)
    except SweepError as exc:
        if "not installed" in str(exc):
            raise click.UsageError(str(exc)) from None
        raise click.ClickException(str(exc)) from None


@click.command(name="sweep")
@click.option("--theta-s", "theta_s", default="1.1", show_default=True, callback=_axis,
              help=f"Slow-phase extent [rad] ({AXIS_HELP}); the firmware allows "
                   f"{FIRMWARE_ALLOWS['theta_s']}.")  # fmt: skip
@click.option("--theta-0", "theta_0", default="-0.5", show_default=True, callback=_axis,
              help=f"Slow-phase centre [rad] ({AXIS_HELP}); allowed {FIRMWARE_ALLOWS['theta_0']}.")  # fmt: skip
@click.option("--dc", "d_c", default="0.5", show_default=True, callback=_axis,
              help=f"Duty cycle [-] ({AXIS_HELP}); allowed {FIRMWARE_ALLOWS['d_c']}.")  # fmt: skip
@click.option("--omega", default="8.0", show_default=True, callback=_axis,
              help=f"Cycle-averaged leg frequency [rad/s] ({AXIS_HELP}); allowed "
                   f"{FIRMWARE_ALLOWS['omega']}.")  # fmt: skip
@law_options(allow_none=True, phi=True)
@track_option
@click.option("--skip-cycles", "settle_cycles", type=SKIP_CYCLES, default=2, show_default=True,
              help="Whole clock cycles after RUN that are not measured (settling).")  # fmt: skip
@hidden_alias("--settle-cycles", "--skip-cycles", "settle_cycles", type=SKIP_CYCLES)
@click.option("--cycles", "measure_cycles", type=_positive(1, 1000), default=10, show_default=True,
              help="Whole clock cycles measured per gait.")  # fmt: skip
@click.option("--seconds", type=click.FloatRange(0.0, 600.0, min_open=True), default=None,
              help="Measure each gait as `sandbot track` does: from the tick RUN begins, for "
              "this many emulated seconds (--skip-cycles and --cycles then unused).")  # fmt: skip
@click.option("--adaptive", is_flag=True,
              help="Each gait starts the firmware's adaptive gait mode (armed with RUN, the "
                   "largest steps ADAPT_CMD carries): the speed is the mode's from that gait.")  # fmt: skip
@click.option("--no-terrain", is_flag=True, hidden=True, help="Former name of --terrain none.")
@click.option("--paper", "paper_model", is_flag=True,
              help="Model column as published (every slow phase steps whole) [default: "
                   "the project's].")  # fmt: skip
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("sweep"),
              show_default=True, help="Output folder.")  # fmt: skip
@click.option("--resume", is_flag=True, help="Continue the sweep already in --out.")
@click.option("--chunk", type=_positive(1, 1_000_000), default=2048, show_default=True,
              help="Gaits per chunk (memory ~170 kB per gait of a running chunk).")  # fmt: skip
@click.option("--threads", type=_positive(1, 1024), default=None,
              help="Threads of the in-process engine [default: one per core].")  # fmt: skip
@click.option("--workers", type=_positive(1, 1024), default=None,
              help="Run on a Dask LocalCluster of this many worker processes (127.0.0.1).")  # fmt: skip
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
              help="Run on an existing Dask distributed cluster.")  # fmt: skip
@click.option("--dashboard", is_flag=True, help="With --workers: serve Dask's dashboard.")
@click.option("--no-plot", "no_plots", is_flag=True, help="Write no PNGs.")
@click.option(
    "--no-plots", "no_plots_alias", is_flag=True, hidden=True, help="Former name of --no-plot."
)
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.option("--json", "as_json", is_flag=True, help="Print a summary as JSON.")
def cli(
    theta_s: tuple[float, ...],
    theta_0: tuple[float, ...],
    d_c: tuple[float, ...],
    omega: tuple[float, ...],
    law_name: str,
    settings: tuple[str, ...],
    phi: float | None,
    track: Track | None,
    settle_cycles: int,
    measure_cycles: int,
    seconds: float | None,
    adaptive: bool,
    no_terrain: bool,
    paper_model: bool,
    out: Path,
    resume: bool,
    chunk: int,
    threads: int | None,
    workers: int | None,
    scheduler: str | None,
    dashboard: bool,
    no_plots: bool,
    no_plots_alias: bool,
    no_progress: bool,
    as_json: bool,
) -> None:
    """(Over ~80 lines: one parameter per option, then their checks in order.)"""
    from host_tools.studies import sweep_run as R
    from host_tools.studies.sweep import SweepSpec

    terrain = NO_TERRAIN if no_terrain else law_name  # the former --no-terrain
    if law_name == NO_TERRAIN:  # legs in the air: the model column still needs a law
        law_name = DEFAULT_TERRAIN
    no_plots = no_plots or no_plots_alias
    params, law_grid = _law_axes(settings)
    refuse_phi_with_track(track, phi, [*params, *(n for n, _ in law_grid)])
    if phi is not None and "phi" in dict(law_grid):
        raise click.UsageError("--phi and a --set phi=... axis disagree: give one of them")
    params = with_phi(params, phi)
    if workers is not None and scheduler is not None:
        raise click.UsageError("give --workers or --scheduler, not both")
    if scheduler is not None and not scheduler.startswith(("tcp://", "tls://", "inproc://")):
        raise click.BadParameter(
            f"expected tcp://HOST:PORT (got {scheduler!r})", param_hint="--scheduler"
        )
    try:
        spec = SweepSpec(theta_s, theta_0, d_c, omega, law_name, params, settle_cycles,
                         measure_cycles, law_grid, terrain=terrain != NO_TERRAIN,
                         paper_model=paper_model, track=track, seconds=seconds,
                         adaptive=adaptive)  # fmt: skip
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    engine = _engine(threads, workers, scheduler, dashboard)
    try:
        outcome = R.run_sweep(spec, out, engine, chunk=chunk, resume=resume,
                              progress=not no_progress, plots=not no_plots)  # fmt: skip
    except SweepError as exc:
        raise click.UsageError(str(exc)) from None
    except KeyboardInterrupt:
        kept = len(list((out / "chunks").glob("chunk_*[0-9].npz")))
        click.echo(f"sandbot sweep: interrupted; {kept} finished chunk(s) kept in {out}. "
                   "Run the same command with --resume to continue.", err=True)  # fmt: skip
        sys.exit(130)
    summary = {
        "out": str(outcome.out),
        "n_gaits": outcome.n_gaits,
        "n_chunks": outcome.n_chunks,
        "chunks_run": outcome.chunks_run,
        "wall_s": round(outcome.wall_s, 3),
        "engine": engine.name,
        "terrain": terrain,
        "phi": spec.phi,
        "track": None if track is None else track.spec(),
        "csv": str(out / "sweep.csv"),
    }
    if as_json:
        click.echo(json.dumps(summary))
    else:
        click.echo(
            f"sandbot sweep: {outcome.n_gaits} gaits in {outcome.wall_s:.1f} s on {engine.name}; "
            f"rows in {out / 'sweep.csv'}"
        )
