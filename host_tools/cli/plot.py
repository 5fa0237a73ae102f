"""``sandbot plot LOG --out PNG``: leg angles with targets, tracking error, PWM, state and
body distance of a telemetry log, one panel each (``host_tools.logs.plot``); a log with
LOAD_TELEM adds the estimated load per leg with the strokes' ground classes, and the gait in
use over time when its GAIT_STATUS has the gait changes (``--json``: ``panels``,
``load_samples_per_leg``, ``strokes``, ``gait_samples``).

Exit codes: 0 written, 1 the log cannot be read or holds no telemetry of the node, 2 usage
error.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import click

from host_tools.cli.law_options import law_from_options, law_options
from host_tools.errors import TelemetryError


@click.command("plot")
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="PNG to write.")  # fmt: skip
@click.option(
    "--node", type=click.IntRange(1, 15), default=1, show_default=True, help="Board node id."
)
@click.option(
    "--dpi", type=click.IntRange(30, 600), default=100, show_default=True, help="PNG resolution."
)
@law_options
@click.option("--json", "as_json", is_flag=True, help="Print what was drawn as JSON.")
def cli(log: Path, out: Path, node: int, dpi: int, law_name: str, settings: tuple[str, ...],
        as_json: bool) -> None:  # fmt: skip
    """Plot a telemetry LOG (.log, .asc, .blf, .csv) to a PNG."""
    from host_tools.logs.plot import plot_log

    if out.suffix.lower() != ".png":
        raise click.BadParameter(f"expected a .png file (got {out.name!r})", param_hint="--out")
    try:
        info = plot_log(log, out, node, law_from_options(law_name, settings), dpi)
    except TelemetryError as exc:
        raise click.ClickException(str(exc)) from None
    except OSError as exc:
        raise click.ClickException(f"cannot write {out}: {exc.strerror or exc}") from None
    if as_json:
        click.echo(json.dumps(asdict(info)))
    else:
        load = (
            f", {sum(info.load_samples_per_leg)} load samples" if info.load_samples_per_leg else ""
        )
        click.echo(f"sandbot plot: {out} ({sum(info.samples_per_leg)} leg samples{load})")
