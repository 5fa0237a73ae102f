"""``sandbot monitor``: a live view of every node on the bus, or of a log replayed.

Refreshed a few times a second (rich): per node state, faults, gait, clock phase, each leg's
angle, target, tracking error, velocity and PWM with a bar, the bench rig's body position
and speed when a rig publishes BENCH_BODY, and rejected commands with their reason as they
happen; for the bus, each message's frame rate and the measured load. From LOAD_TELEM and
GAIT_STATUS (:class:`MonitorView`): each leg's estimated load and the class and resistance
of its last stroke, and whether the adaptive gait mode runs, with its table bin (``--json``:
each node's ``load`` and ``adaptive``). q or Ctrl-C leaves.
``--once`` collects for ``--timeout`` seconds (a replayed log: all of it) and prints one
snapshot (``--json`` for scripts). ``--replay LOG [--pace X]`` plays a log (any format
``sandbot speed`` reads) at X times its own pace instead of a bus (``--speed X``, the former
name of ``--pace``, is accepted for one release, hidden from ``--help``).

Exit codes: 0 ok, 1 no bus, an unreadable log, or no board seen (with --once: within
``--timeout``; a replay: in the whole log; live: before leaving), 2 usage error.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import click

from firmware.dbc import msg_type_of
from host_tools.cli.buslink import TIMEOUT, BusOptions, link_options, open_checked, pass_bus_options
from host_tools.cli.params import Real, hidden_alias
from host_tools.cli.signals import interruptible
from host_tools.logs.decode import MSG_TYPE, parse
from host_tools.logs.messages import LOAD_PHASES, LoadSample, StrokeEvent
from host_tools.monitor.busview import N_MOTORS, BusView, NodeView

if TYPE_CHECKING:
    from rich.console import RenderableType

REFRESH_HZ = 4
_LOAD_TYPE = MSG_TYPE["LOAD_TELEM"]


@dataclass
class NodeLoad:
    """The latest LOAD_TELEM of one node: per leg its load sample and its last stroke."""

    samples: dict[int, tuple[float, int]] = field(default_factory=dict)  # leg -> (N m, phase)
    strokes: dict[int, StrokeEvent] = field(default_factory=dict)  # leg -> last stroke

    def to_json(self) -> list[dict[str, Any]]:
        """One entry per leg: ``load_n_m`` and ``load_phase`` (None: no sample yet) and the
        last ``stroke`` (None: none yet)."""
        out = []
        for leg in range(N_MOTORS):
            torque, phase = self.samples.get(leg, (None, None))
            st = self.strokes.get(leg)
            out.append({
                "leg": leg,
                "load_n_m": torque,
                "load_phase": None if phase is None else LOAD_PHASES.get(phase, str(phase)),
                "stroke": None if st is None else {
                    "class": st.class_name,
                    "resistance_n_m": st.resistance,
                    "solid_score_n_m": st.solid_score,
                    "count": st.count,
                    "table_bin": st.table_bin,
                },
            })  # fmt: skip
        return out


class MonitorView(BusView):
    """:class:`~host_tools.monitor.busview.BusView` with each node's LOAD_TELEM (load per
    leg, last stroke per leg) and its adaptive mode (GAIT_STATUS): in :meth:`snapshot`
    every node has ``load`` (per leg, :meth:`NodeLoad.to_json`) and ``adaptive`` (``on``,
    ``table_bin``, ``changes``; None before a GAIT_STATUS)."""

    def __init__(self, bitrate: int = 1_000_000, **kwargs: Any) -> None:
        super().__init__(bitrate, **kwargs)
        self.loads: dict[int, NodeLoad] = {}

    def feed(self, msg: can.Message, t_s: float | None = None) -> None:
        super().feed(msg, t_s)
        if msg.is_extended_id or msg_type_of(msg.arbitration_id) != _LOAD_TYPE:
            return
        rec = parse(msg)
        if isinstance(rec, LoadSample):
            load = self.loads.setdefault(rec.node_id, NodeLoad())
            for leg, torque, phase in rec.per_leg():
                load.samples[leg] = (torque, phase)
        elif isinstance(rec, StrokeEvent):
            self.loads.setdefault(rec.node_id, NodeLoad()).strokes[rec.leg] = rec

    def snapshot(self) -> dict[str, Any]:
        snap = super().snapshot()
        for n in snap["nodes"]:
            node = self.nodes[n["node"]]
            n["load"] = self.loads.get(node.node, NodeLoad()).to_json()
            g = node.gait
            n["adaptive"] = None if g is None else {
                "on": g.adaptive, "table_bin": g.table_bin, "changes": g.changes,
            }  # fmt: skip
        return snap


def _load_table(n: dict[str, Any]) -> RenderableType:
    """One node's load and ground lines: the adaptive mode, then per leg its load and last
    stroke."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    a = n["adaptive"]
    mode = (
        "no GAIT_STATUS yet"
        if a is None
        else f"{'ON' if a['on'] else 'off'}, table bin {a['table_bin']}"
        + ("" if a["changes"] is None else f", gait changes {a['changes']}")
    )
    table = Table(box=None, pad_edge=False, header_style="bold")
    for col in ("leg", "load [N m]", "phase", "last stroke", "resistance [N/m]"):
        table.add_column(col, justify="left" if col in ("phase", "last stroke") else "right")
    for leg in n["load"]:
        st = leg["stroke"]
        table.add_row(
            str(leg["leg"]),
            "-" if leg["load_n_m"] is None else f"{leg['load_n_m']:+.3f}",
            leg["load_phase"] or "-",
            "-" if st is None else f"{st['class']} (#{st['count']})",
            "-" if st is None else f"{st['resistance_n_m']:.1f}",
        )
    head = Text.assemble((f"node {n['node']} load and ground", "bold"), f"  adaptive mode: {mode}")
    return Group(head, table)


def render_view(view: MonitorView, source: str = "") -> RenderableType:
    """The monitor's screen: :func:`host_tools.monitor.view.render`, then the load and
    ground of each node that sends LOAD_TELEM or a sandbot-4 GAIT_STATUS (:func:`_load_table`)."""
    from rich.console import Group

    from host_tools.monitor.view import render

    snap = view.snapshot()
    shown = [n for n in snap["nodes"] if n["node"] in view.loads
             or (n["adaptive"] is not None and n["adaptive"]["changes"] is not None)]  # fmt: skip
    return Group(render(view, source), *(_load_table(n) for n in shown))


#: the replay pace, times the log's own
PACE = Real(0, 1000, "x", lo_open=True)


def is_board(node: NodeView) -> bool:
    """Whether ``node`` sent anything a board sends (a bench's BENCH_BODY, or commands other
    hosts sent to that id, are not a board)."""
    return any(
        (node.status, node.counters, node.gait, node.clock, node.device, node.motors,
         node.config, node.rejections)
    )  # fmt: skip


def bus_name(bus: can.BusABC) -> str:
    """The bus as the user named it: its channel (a URL, vcan0), else python-can's
    description (a virtual bus's ``channel`` is its queues)."""
    channel = getattr(bus, "channel", None)
    return channel if isinstance(channel, str) and channel else str(bus.channel_info)


def _require_board(view: BusView, why_none: str) -> None:
    """Exit 1 with ``why_none`` if no node of ``view`` is a board."""
    if not any(is_board(n) for n in view.nodes.values()):
        click.echo(f"sandbot monitor: {why_none}", err=True)
        raise click.exceptions.Exit(1)


def no_board_message(bus: str | None, replay: Path | None, once: bool, timeout: float) -> str:
    """The line of a monitor that saw no board: where it looked, and for how long."""
    if replay is not None:
        return f"no board in {replay}: the log holds no frame a board sends"
    within = f"within --timeout {timeout:g} s" if once else "before the monitor was left"
    return (
        f"no board seen on bus {bus} {within} (no STATUS, telemetry or answer from any node "
        "1..15): is `sandbot emulate` running, or the board on this bus and powered?"
    )


def _replay(path: Path, pace: float | None, stop: threading.Event) -> Iterator[can.Message]:
    """The log's frames; paced at ``pace`` x its own timestamps (None: at once)."""
    from host_tools.errors import LogReadError
    from host_tools.logs.read import read_frames

    try:
        frames = read_frames(path)
        t_log0: float | None = None
        t_wall0 = time.monotonic()
        for msg in frames:
            if stop.is_set():
                return
            if pace is not None:
                if t_log0 is None:
                    t_log0 = msg.timestamp
                wait = t_wall0 + (msg.timestamp - t_log0) / pace - time.monotonic()
                if wait > 0 and stop.wait(wait):
                    return
            yield msg
    except LogReadError as exc:
        raise click.ClickException(str(exc)) from None


QUIT_KEYS = b"qQ"
#: [s] how often the key reader looks at ``stop`` while no key comes
KEY_POLL_S = 0.1


def watch_keys(fd: int, stop: threading.Event, poll_s: float = KEY_POLL_S) -> None:
    """Set ``stop`` when q (or Q) arrives on ``fd``; return once ``stop`` is set or at EOF.

    Reads the descriptor itself, byte by byte (a buffered ``sys.stdin.read`` may swallow a q
    typed just after another key, and ``select`` would not see it again).
    """
    import select

    while not stop.is_set():
        ready, _, _ = select.select([fd], [], [], poll_s)
        if not ready:
            continue
        key = os.read(fd, 1)
        if not key:  # EOF: no key can come any more
            return
        if key in QUIT_KEYS:
            stop.set()


@contextmanager
def quit_key(stop: threading.Event, fd: int) -> Iterator[None]:
    """While inside: the terminal on ``fd`` in cbreak mode (keys arrive unbuffered, unechoed)
    and q sets ``stop``. The terminal's settings are put back on the way out, however it is
    left (q, Ctrl-C, the end of a replay), before the process can exit."""
    import termios
    import tty

    old = termios.tcgetattr(fd)
    tty.setcbreak(fd)
    reader = threading.Thread(target=watch_keys, args=(fd, stop), name="monitor-keys", daemon=True)
    reader.start()
    try:
        yield
    finally:
        stop.set()
        reader.join(1.0)
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


@click.command("monitor")
@link_options("Bit rate [bit/s] (also the base of the bus load; default 1000000).")
@click.option("--timeout", type=TIMEOUT, default=1.0, show_default=True,
              help=f"Bound on connecting; with --once, how long to collect, {TIMEOUT.describe()}.")  # fmt: skip
@click.option("--once", is_flag=True, help="Print one snapshot and leave.")
@click.option("--json", "as_json", is_flag=True, help="With --once: the snapshot as JSON.")
@click.option("--replay", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Play this log instead of a bus.")  # fmt: skip
@click.option("--pace", type=PACE, default=1.0, show_default=True,
              help=f"Replay pace, times the log's own, allowed {PACE.describe()}.")  # fmt: skip
@hidden_alias("--speed", "--pace", "pace", type=PACE)
@pass_bus_options
def cli(bus_opts: BusOptions, once: bool, replay: Path | None, pace: float) -> None:
    """Live view of every node on the bus (or of a replayed log)."""
    from rich.console import Console
    from rich.live import Live

    timeout, as_json = bus_opts.timeout, bus_opts.as_json
    if as_json and not once:
        raise click.UsageError("--json needs --once (the live view is not JSON)")
    if replay is not None and not replay.is_file():
        raise click.BadParameter(f"no such log file: {replay}", param_hint="--replay")
    view = MonitorView(bus_opts.bitrate or 1_000_000)
    stop = threading.Event()
    bus: can.BusABC | None = None
    source = f"replay {replay} at {pace:g}x" if replay is not None else ""
    if replay is None:
        bus = open_checked(bus_opts)
        source = bus_name(bus)
    why_none = no_board_message(source, replay, once, timeout)

    def frames() -> Iterator[can.Message]:
        if replay is not None:
            yield from _replay(replay, None if once else pace, stop)
            return
        assert bus is not None
        t_end = time.monotonic() + timeout
        while not stop.is_set() and not (once and time.monotonic() >= t_end):
            msg = bus.recv(timeout=0.05)
            if msg is not None:
                yield msg

    try:
        if once:
            for msg in frames():
                view.feed(msg)
            if as_json:
                click.echo(json.dumps(view.snapshot()))
            else:
                Console(width=120).print(render_view(view, source))
            _require_board(view, why_none)
            return
        console = Console()
        keys = (
            quit_key(stop, sys.stdin.fileno())
            if console.is_terminal and sys.stdin.isatty()
            else nullcontext()
        )
        try:
            with (
                keys,
                interruptible(),  # Ctrl-C even if started with SIGINT ignored; SIGTERM too
                Live(
                    render_view(view, source), console=console, refresh_per_second=REFRESH_HZ
                ) as live,
            ):
                last = 0.0
                for msg in frames():
                    view.feed(msg)
                    now = time.monotonic()
                    if now - last >= 1 / REFRESH_HZ:
                        live.update(render_view(view, source))
                        last = now
                live.update(render_view(view, source))
        except KeyboardInterrupt:
            pass
        _require_board(view, why_none)
    except can.CanError as exc:
        raise click.ClickException(str(exc)) from None
    finally:
        stop.set()
        if bus is not None:
            bus.shutdown()
