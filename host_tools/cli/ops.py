"""Operator commands: ``gait set/get``, ``start``, ``stop``, ``estop``, ``clear``, ``status``.

Every command takes the bus options ``--interface --channel --bitrate`` (python-can's
configuration file and ``CAN_*`` environment variables apply to what is not given; with
nothing configured the bus is ``remote`` on ``ws://127.0.0.1:54701/``, i.e. a running
``sandbot emulate``), ``--node``, ``--timeout`` (answer timeout, 0.01..60 s) and ``--json``.

Exit codes: 0 ok; 1 the board rejected the command, no answer, or no bus; 2 usage error or
a value outside its range (the message names the range).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import click

from firmware.config import PRESETS
from host_tools.client import SandbotClient, SandbotError
from host_tools.protocol import Ack, ProtocolError
from host_tools.transports import TransportError, open_bus


def bus_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """The shared bus, node, timeout and output options."""
    options = [
        click.option(
            "--interface",
            default=None,
            help="python-can interface (default: config/env, else remote).",
        ),
        click.option(
            "--channel",
            default=None,
            help="python-can channel (remote default ws://127.0.0.1:54701/).",
        ),
        click.option(
            "--bitrate",
            type=click.IntRange(10_000, 1_000_000),
            default=None,
            help="Bit rate [bit/s].",
        ),
        click.option(
            "--node",
            type=click.IntRange(1, 15),
            default=1,
            show_default=True,
            help="Board node id.",
        ),
        click.option(
            "--timeout",
            type=click.FloatRange(0.01, 60),
            default=1.0,
            show_default=True,
            help="Answer timeout [s].",
        ),
        click.option("--json", "as_json", is_flag=True, help="Print JSON."),
    ]
    for option in reversed(options):
        f = option(f)
    return f


@contextmanager
def connect(
    interface: str | None, channel: str | None, bitrate: int | None, node: int, timeout: float
) -> Iterator[SandbotClient]:
    """A client on the chosen bus; turns every failure into a clean exit code."""
    try:
        bus = open_bus(interface, channel, bitrate, node_id=node)
    except TransportError as exc:
        raise click.UsageError(str(exc)) from None
    except ConnectionError as exc:
        raise click.ClickException(str(exc)) from None
    try:
        with SandbotClient(bus, node_id=node, ack_timeout_s=timeout) as client:
            try:
                yield client
            except ProtocolError as exc:
                raise click.UsageError(str(exc)) from None
            except SandbotError as exc:  # CommandRejected, CommandTimeout, NotReady, ...
                raise click.ClickException(str(exc)) from None
    finally:
        bus.shutdown()


def _ack_dict(ack: Ack, name: str) -> dict[str, Any]:
    return {"command": name, "node": ack.node_id, "seq": ack.seq, "result": ack.result.name}


def _report(as_json: bool, data: dict[str, Any], text: str) -> None:
    click.echo(json.dumps(data) if as_json else text)


def _simple(name: str, action: Callable[[SandbotClient], Ack], done: str) -> Callable[..., None]:
    @bus_options
    def command(
        interface: str | None,
        channel: str | None,
        bitrate: int | None,
        node: int,
        timeout: float,
        as_json: bool,
    ) -> None:
        with connect(interface, channel, bitrate, node, timeout) as client:
            ack = action(client)
            _report(as_json, _ack_dict(ack, name), f"node {node}: {done} ({ack.result.name})")

    return command


# ---- gait -------------------------------------------------------------------------------------
@click.group("gait")
def gait_cli() -> None:
    """Upload or read the gait."""


@gait_cli.command("set")
@click.option(
    "--preset",
    type=click.Choice(sorted(PRESETS)),
    default=None,
    help="A named gait (omega 8 rad/s unless --omega).",
)
@click.option("--theta-s", type=float, default=None, help="Slow-phase extent [rad], [0, 2].")
@click.option("--theta-0", type=float, default=None, help="Slow-phase centre [rad], [-2, 2].")
@click.option("--dc", type=float, default=None, help="Duty cycle, [0.05, 0.95].")
@click.option(
    "--omega", type=float, default=None, help="Limb frequency [rad/s], (0, 20] (default 8)."
)
@bus_options
def gait_set(
    preset: str | None,
    theta_s: float | None,
    theta_0: float | None,
    dc: float | None,
    omega: float | None,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    node: int,
    timeout: float,
    as_json: bool,
) -> None:
    """Upload a gait: --preset NAME, or --theta-s X --theta-0 Y --dc Z [--omega W]."""
    given = [v is not None for v in (theta_s, theta_0, dc)]
    if preset is not None:
        if any(given):
            raise click.UsageError("give either --preset or --theta-s/--theta-0/--dc, not both")
        g = PRESETS[preset]
        theta_s, theta_0, dc, om = g.theta_s, g.theta_0, g.d_c, g.omega if omega is None else omega
    elif all(given):
        om = 8.0 if omega is None else omega
    else:
        raise click.UsageError("give --preset NAME, or all of --theta-s, --theta-0 and --dc")
    assert theta_s is not None and theta_0 is not None and dc is not None
    with connect(interface, channel, bitrate, node, timeout) as client:
        ack = client.set_gait(theta_s, theta_0, dc, om)
        data = _ack_dict(ack, "GAIT_CMD") | {
            "theta_s": theta_s,
            "theta_0": theta_0,
            "d_c": dc,
            "omega": om,
        }
        _report(
            as_json,
            data,
            f"node {node}: gait {{{theta_s}, {theta_0}, {dc}}} at {om} rad/s accepted (seq {ack.seq})",
        )


def _full_status(client: SandbotClient, timeout: float) -> dict[str, Any]:
    st = client.wait_status(timeout=max(timeout, 0.3))
    deadline = time.monotonic() + 0.3
    while (client.counters is None or client.gait_status is None) and time.monotonic() < deadline:
        time.sleep(0.005)
    out: dict[str, Any] = {
        "node": st.node_id,
        "state": st.state.name,
        "faults": [f.name for f in type(st.faults) if f and f in st.faults],
        "active_gait_seq": st.active_gait_seq,
        "tick": st.tick,
        "tick_period_us": st.tick_period_us,
        "time_s": st.tick * st.tick_period_us / 1e6,
    }
    if client.counters is not None:
        c = client.counters
        out["counters"] = {
            "rx_frames": c.rx_frames,
            "cmd_rejected": c.cmd_rejected,
            "rx_overflows": c.rx_overflows,
            "tx_dropped": c.tx_dropped,
        }
    if client.gait_status is not None:
        g = client.gait_status
        out["gait"] = {
            "theta_s": g.theta_s,
            "theta_0": g.theta_0,
            "d_c": g.d_c,
            "omega": g.omega,
            "seq": g.seq,
        }
    return out


@gait_cli.command("get")
@bus_options
def gait_get(
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    node: int,
    timeout: float,
    as_json: bool,
) -> None:
    """Print the gait in use (from GAIT_STATUS)."""
    with connect(interface, channel, bitrate, node, timeout) as client:
        st = _full_status(client, timeout)
        g = st.get("gait")
        if g is None:
            raise click.ClickException(f"no GAIT_STATUS from node {node}")
        text = (
            f"node {node}: no gait accepted yet"
            if g["seq"] == 0 and g["omega"] == 0
            else f"node {node}: {{theta_s {g['theta_s']}, theta_0 {g['theta_0']}, d_c {g['d_c']}}} at {g['omega']} rad/s (seq {g['seq']})"
        )
        _report(as_json, g | {"node": node}, text)


# ---- modes ------------------------------------------------------------------------------------
@click.command("start")
@click.option(
    "--hold",
    type=click.FloatRange(0, 1e6),
    default=0.0,
    show_default=True,
    help="Keep sending the heartbeat this long [s] before exiting (the watchdog stops the robot once heartbeats end).",
)
@bus_options
def start_cli(
    hold: float,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    node: int,
    timeout: float,
    as_json: bool,
) -> None:
    """Stand, then run the uploaded gait."""
    with connect(interface, channel, bitrate, node, timeout) as client:
        ack = client.start(timeout=max(5.0, timeout))
        _report(
            as_json,
            _ack_dict(ack, "MODE_CMD") | {"requested": "RUN"},
            f"node {node}: running (seq {ack.seq})",
        )
        if hold:
            time.sleep(hold)


stop_cli = click.command("stop")(
    _simple("MODE_CMD", lambda c: c.stop(), "stopping at the end of the cycle")
)
stop_cli.help = "Finish the cycle, then stand."
clear_cli = click.command("clear")(_simple("MODE_CMD", lambda c: c.clear(), "faults cleared, IDLE"))
clear_cli.help = "Clear latched faults (to IDLE)."


@click.command("estop")
@click.option("--all", "broadcast", is_flag=True, help="Broadcast ESTOP_ALL to every node.")
@bus_options
def estop_cli(
    broadcast: bool,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    node: int,
    timeout: float,
    as_json: bool,
) -> None:
    """Emergency stop: PWM 0 on the next tick, ESTOP fault latched."""
    with connect(interface, channel, bitrate, node, timeout) as client:
        ack = client.estop(broadcast=broadcast)
        _report(
            as_json,
            _ack_dict(ack, "ESTOP_ALL" if broadcast else "ESTOP"),
            f"node {node}: emergency stop ({ack.result.name})",
        )


@click.command("status")
@bus_options
def status_cli(
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    node: int,
    timeout: float,
    as_json: bool,
) -> None:
    """Print the board's state, faults, gait and counters."""
    with connect(interface, channel, bitrate, node, timeout) as client:
        st = _full_status(client, timeout)
        if as_json:
            click.echo(json.dumps(st))
            return
        lines = [
            f"node {node}: {st['state']}, faults {', '.join(st['faults']) or 'none'}, tick {st['tick']} ({st['time_s']:.3f} s)",
        ]
        if "gait" in st:
            g = st["gait"]
            lines.append(
                f"  gait {{{g['theta_s']}, {g['theta_0']}, {g['d_c']}}} at {g['omega']} rad/s (seq {g['seq']})"
            )
        if "counters" in st:
            c = st["counters"]
            lines.append(
                f"  rx {c['rx_frames']} frames, {c['cmd_rejected']} rejected, {c['rx_overflows']} RX overflows, {c['tx_dropped']} TX dropped"
            )
        click.echo("\n".join(lines))
