"""``sandbot config get|set|save|load``: the board's configuration over CAN.

``get`` reads what the board holds (BOARD_INFO pages CONFIG_PD, CONFIG_LIMITS, CONFIG_COMM).
``set FIELD=VALUE ...`` sends each CONFIG_* frame a field belongs to, whole: the other fields
of that frame as the board holds them. ``save FILE`` writes the readback as a TOML profile;
``load FILE`` sends a profile's fields the same way as ``set``. The board takes configuration
only in IDLE: in any other state the command says so and sends nothing.

Exit codes: 0 ok; 1 not in IDLE, rejected, no answer within ``--timeout`` or no bus; 2 a value
out of range (the message names it), an unknown field or an unreadable profile.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from firmware.states import State
from host_tools import config_profile as P
from host_tools.cli.buslink import bus_options, connect
from host_tools.client import SandbotClient

FIELD_HELP = "; ".join(f"{s.name} {s.describe()}" for s in P.FIELDS.values())


def _print_config(values: dict[str, float], node: int, as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps({"node": node, "config": values}))
        return
    click.echo(f"node {node}:")
    for name, spec in P.FIELDS.items():
        if name in values:
            v = values[name]
            text = f"{int(v)}" if spec.integer else f"{v:g}"
            click.echo(f"  {name:<20} {text:>10} {spec.unit}")


def _apply(client: SandbotClient, node: int, changes: dict[str, float]) -> dict[str, Any]:
    board = client.read_sequences()
    if board.state != State.IDLE:
        hint = {
            State.FAULT: "run `sandbot clear`",
            State.RUN: "`sandbot stop`, then `sandbot clear`",
            State.STOPPING: "wait for STAND, then `sandbot clear`",
            State.STAND: "run `sandbot clear`",
        }.get(board.state, "wait for IDLE")
        raise click.ClickException(
            f"node {node}: configuration is accepted only in IDLE, and the board is in "
            f"{board.state.name}: {hint} first; nothing was sent"
        )
    values = P.merged(client.read_config(), changes)
    acks = client.configure(None, **values)
    return {
        "node": node,
        "sent": [a.values | {"seq": a.seq, "result": a.result.name} for a in acks],
        "frames": P.frames_touched(changes),
        "config": client.read_config(),
    }


@click.group("config")
def cli() -> None:
    """Read, change, save and load the board's configuration (IDLE only for changes)."""


@cli.command("get")
@bus_options
def get(interface: str | None, channel: str | None, bitrate: int | None, node: int,
        timeout: float, as_json: bool) -> None:  # fmt: skip
    """Print the configuration the board holds."""
    with connect(interface, channel, bitrate, node, timeout, "config get") as client:
        _print_config(client.read_config(), node, as_json)


@cli.command("set", help=f"Set FIELD=VALUE ... (IDLE only). Fields: {FIELD_HELP}.")
@click.argument("assignments", nargs=-1, required=True, metavar="FIELD=VALUE...")
@bus_options
def set_(assignments: tuple[str, ...], interface: str | None, channel: str | None,
         bitrate: int | None, node: int, timeout: float, as_json: bool) -> None:  # fmt: skip
    try:
        changes = P.parse_assignments(assignments)
    except P.ProfileError as exc:
        raise click.UsageError(str(exc)) from None
    with connect(interface, channel, bitrate, node, timeout, "config set") as client:
        out = _apply(client, node, changes)
    if as_json:
        click.echo(json.dumps(out))
    else:
        click.echo(f"node {node}: sent {', '.join(out['frames'])} (accepted); now:")
        _print_config(out["config"], node, False)


@cli.command("save")
@click.argument("path", type=click.Path(dir_okay=False, path_type=Path))
@bus_options
def save(path: Path, interface: str | None, channel: str | None, bitrate: int | None,
         node: int, timeout: float, as_json: bool) -> None:  # fmt: skip
    """Write the board's configuration to a TOML profile."""
    with connect(interface, channel, bitrate, node, timeout, "config save") as client:
        values = client.read_config()
        info = client.read_device_info()
    version = ".".join(str(v) for v in info.firmware_version)
    header = f"sandbot configuration of node {node} (firmware {version}); `sandbot config load`"
    try:
        path.write_text(P.dumps(values, header))
    except OSError as exc:
        raise click.ClickException(f"cannot write {path}: {exc.strerror or exc}") from None
    if as_json:
        click.echo(json.dumps({"node": node, "path": str(path), "config": values}))
    else:
        click.echo(f"node {node}: configuration saved to {path}")


@cli.command("load")
@click.argument("path", type=click.Path(dir_okay=False, path_type=Path))
@bus_options
def load(path: Path, interface: str | None, channel: str | None, bitrate: int | None,
         node: int, timeout: float, as_json: bool) -> None:  # fmt: skip
    """Send a TOML profile's fields to the board (IDLE only)."""
    try:
        changes = P.load(path)
    except P.ProfileError as exc:
        raise click.UsageError(str(exc)) from None
    with connect(interface, channel, bitrate, node, timeout, "config load") as client:
        out = _apply(client, node, changes)
    if as_json:
        click.echo(json.dumps(out | {"path": str(path)}))
    else:
        click.echo(f"node {node}: {path} loaded ({', '.join(out['frames'])})")
