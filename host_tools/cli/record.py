"""``sandbot record OUT``: the bus to a log file (.log, .asc, .blf or .csv, by suffix).

A live frame count on stderr; Ctrl-C (SIGINT), SIGTERM or ``--duration`` ends the recording
cleanly: the frames already received are written and the file is closed complete. Every
frame is kept as received, whatever its message (LOAD_TELEM's load pages and stroke events
too). Read it back with ``sandbot speed``, ``sandbot plot``, ``sandbot monitor --replay``
(all three decode LOAD_TELEM and GAIT_STATUS's adaptive fields) or python-can.

Exit codes: 0 recorded (also when interrupted), 1 no bus or a write error, 2 usage error.
"""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path
from types import FrameType

import click

from host_tools.cli.buslink import TIMEOUT, BusOptions, link_options, open_checked, pass_bus_options
from host_tools.cli.params import Real
from host_tools.logs.recorder import check_suffix, record

DURATION = Real(0, 1e6, "s", lo_open=True)


@click.command("record")
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--duration", type=DURATION, default=None,
              help=f"Stop after this long, {DURATION.describe()} (default: until Ctrl-C).")  # fmt: skip
@link_options()
@click.option("--timeout", type=TIMEOUT, default=1.0, show_default=True,
              help=f"Bound on connecting, {TIMEOUT.describe()}.")  # fmt: skip
@click.option("--quiet", is_flag=True, help="No live count.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@pass_bus_options
def cli(out: Path, duration: float | None, bus_opts: BusOptions, quiet: bool) -> None:
    """Record every frame on the bus to OUT (.log, .asc, .blf or .csv)."""
    try:
        check_suffix(out)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="OUT") from None
    stop = threading.Event()

    def _term(signum: int, frame: FrameType | None) -> None:
        stop.set()

    # a shell that starts us in the background may have SIGINT ignored: Ctrl-C must work
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    old_term = signal.signal(signal.SIGTERM, _term)
    bus = open_checked(bus_opts)

    def _progress(frames: int, t: float) -> None:
        if not quiet:
            click.echo(f"\rsandbot record: {frames} frames in {t:.1f} s", err=True, nl=False)

    try:
        result = record(bus, out, duration, stop, _progress)
    except OSError as exc:
        raise click.ClickException(f"cannot write {out}: {exc.strerror or exc}") from None
    finally:
        bus.shutdown()
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
    if not quiet:
        click.echo("", err=True)
    if bus_opts.as_json:
        click.echo(json.dumps(result.__dict__))
    else:
        how = " (interrupted)" if result.interrupted else ""
        click.echo(
            f"sandbot record: {result.frames} frames in {result.duration_s:.1f} s to {out}{how}"
        )
