"""``sandbot start [--hold S]``: stand, run the uploaded gait, and (with --hold) end cleanly.

- No gait accepted (GAIT_STATUS all zero): refused before anything is sent (exit 1, run
  ``sandbot gait set``); in FAULT: refused (run ``sandbot clear``).
- RUN is reported as running only once STATUS says RUN.
- Without ``--hold`` the command returns at once and its heartbeats end: the board's
  watchdog then stops the robot (controlled stop, FAULT WATCHDOG). The message says so.
- With ``--hold S`` heartbeats continue for S seconds; every state change seen meanwhile
  (a stop or e-stop from another host, a fault, the watchdog) is printed as it happens. At
  the end, or on Ctrl-C or SIGTERM, STOP is sent and the command waits for STOPPING -> STAND, then
  requests IDLE (legs unpowered): the watchdog guards STAND too, so a board left standing
  would fault as soon as the heartbeats end. Exit 0 only if the robot ran the whole hold
  and came to rest without a fault.
- A lost bus or a board that stops sending STATUS (frozen) ends the command (exit 1).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from typing import Any

import can
import click

from firmware.config import FirmwareConfig
from firmware.states import Fault, State
from host_tools.cli.buslink import bus_options, connect, latest_status, lost_message
from host_tools.cli.hints import state_text
from host_tools.cli.ops import ack_dict, no_gait
from host_tools.cli.params import Real
from host_tools.cli.signals import interruptible
from host_tools.client import CommandRejected, CommandTimeout, SandbotClient
from host_tools.protocol import Status

#: [s] slice of the hold loop: how quickly a lost bus or Ctrl-C is noticed
POLL_S = 0.1
#: [s] the board's default watchdog timeout (the board may be configured otherwise)
WATCHDOG_S = FirmwareConfig().watchdog_timeout_ms / 1000


class _Run:
    """What happened during one ``start``: printed as it happens, or kept for --json."""

    def __init__(self, node: int, as_json: bool) -> None:
        self.node, self.as_json = node, as_json
        self.t0 = time.monotonic()
        self.hold_t0 = self.t0  # set when RUN is confirmed
        self.events: list[dict[str, Any]] = []
        self.last: tuple[State, int] | None = None

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def say(self, text: str) -> None:
        if not self.as_json:
            click.echo(f"node {self.node}: {text}")

    def seen(self, st: Status, why: str = "") -> bool:
        """Record ``st``; True (and printed) if the state or the faults changed."""
        key = (st.state, int(st.faults))
        if key == self.last:
            return False
        first = self.last is None
        self.last = key
        t = self.elapsed()
        self.events.append({"t_s": round(t, 3), "state": st.state.name, "text": state_text(st)})
        if not first:
            self.say(f"at {t:.2f} s: {state_text(st)}{why}")
        return True


def _watch(
    client: SandbotClient,
    run: _Run,
    until: float,
    stale_s: float,
    done: Callable[[Status], bool],
    explain: bool = False,
) -> tuple[Status | None, str]:
    """Follow STATUS until ``until`` (monotonic) or ``done(status)``, printing changes
    (with their likely cause if ``explain``: only during the hold, where we send nothing).

    Returns (last status, "") or (last status, why it ended early: "lost", "stale").
    """
    last_heard = time.monotonic()
    st = client.status
    while (now := time.monotonic()) < until:
        if lost_message(client.bus, run.node):
            return st, "lost"
        try:
            st = client.wait_status(timeout=min(until - now, POLL_S))
        except CommandTimeout:
            if time.monotonic() - last_heard > stale_s:
                return st, "stale"
            continue
        last_heard = time.monotonic()
        run.seen(st, _cause(st) if explain else "")
        if done(st):
            return st, ""
    return st, ""


_FAULT_CAUSES = {
    Fault.ESTOP: "an ESTOP, from this or another host",
    Fault.WATCHDOG: (
        "heartbeats too rare for the board's clock: a stalled host, or an emulator "
        "running faster than real time (emulate --lockstep)"
    ),
    Fault.STALL: "a leg could not follow its trajectory",
    Fault.ENCODER_JUMP: "an encoder reading jumped",
}


def _label(seq: int) -> str:
    return f"seq {seq}" if seq else "it already was"


def _cause(st: Status) -> str:
    """The likely reason for a state the hold did not ask for, as `` (...)``."""
    if st.state == State.STOPPING:
        return " (a STOP from another host, or the watchdog)"
    if st.state == State.STAND:
        return " (stopped from elsewhere)"
    if st.state == State.FAULT:
        causes = [text for bit, text in _FAULT_CAUSES.items() if bit in st.faults]
        return f" ({'; '.join(causes)})" if causes else ""
    return ""


def _end_early(
    run: _Run, client: SandbotClient, why: str, hold: float, stale_s: float, ran: float
) -> str:
    if why == "lost":
        return f"{lost_message(client.bus, run.node)} after {ran:.2f} s of the {hold:g} s hold; the board's watchdog stops the robot"
    if why == "stale":
        return f"node {run.node}: no STATUS for {stale_s:g} s after {ran:.2f} s of the {hold:g} s hold (board frozen or bus down)"
    st = run.events[-1]["text"] if run.events else "unknown"
    clear = ": run `sandbot clear`" if st.startswith("FAULT") else ""
    return f"node {run.node}: the robot did not run the whole hold ({ran:.2f} of {hold:g} s); board is {st}{clear}"


def _stop_normally(client: SandbotClient, run: _Run, stale_s: float) -> tuple[bool, str]:
    """Send STOP, follow STOPPING -> STAND, then rest in IDLE. (ok, message).

    IDLE because the watchdog guards STAND too: a board left standing faults (WATCHDOG)
    as soon as this command's heartbeats end.
    """
    try:
        client.stop()
    except CommandRejected as exc:
        st = latest_status(client)
        return False, f"STOP refused ({exc.reason.name}); board is {state_text(st)}"
    except (CommandTimeout, can.CanError) as exc:
        return False, lost_message(client.bus, run.node) or f"STOP: {exc}"
    omega = client.gait_status.omega if client.gait_status is not None else 0.0
    cycle = 2 * math.pi / omega if omega > 0 else 0.0
    until = time.monotonic() + cycle + max(stale_s, 1.0)
    st, why = _watch(
        client, run, until, stale_s, lambda s: s.state not in (State.RUN, State.STOPPING)
    )
    if why:
        return False, lost_message(client.bus, run.node) or "no STATUS while stopping"
    if st is None or st.state != State.STAND:
        return False, f"did not reach STAND after STOP; board is {state_text(st)}"
    took = time.monotonic() - run.hold_t0
    try:
        client.clear()
    except CommandRejected as exc:
        return (
            False,
            f"stood, but IDLE was refused ({exc.reason.name}); board is {state_text(latest_status(client))}",
        )
    except (CommandTimeout, can.CanError) as exc:
        return False, lost_message(client.bus, run.node) or f"IDLE after STAND: {exc}"
    st, why = _watch(
        client, run, time.monotonic() + stale_s + 0.5, stale_s, lambda s: s.state != State.STAND
    )
    if why or st is None or st.state != State.IDLE:
        return False, f"stood, but did not rest in IDLE; board is {state_text(st)}"
    return True, f"stopped normally (STAND) after {took:.2f} s, then IDLE (at rest, no watchdog)"


@click.command("start")
@click.option(
    "--hold",
    type=Real(0, 1e6, "s"),
    default=None,
    help=(
        "Keep the robot running this long [s], then stop it normally (STOP; STOPPING to "
        "STAND at the end of the cycle; then IDLE, so the watchdog has nothing to guard); "
        "Ctrl-C (or SIGTERM) stops it early. Without --hold the command returns at once and the "
        "board's watchdog stops the robot once the heartbeats end."
    ),
)
@bus_options
def cli(
    hold: float | None,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    node: int,
    timeout: float,
    as_json: bool,
) -> None:
    """Stand, then run the uploaded gait (see --hold for how the run ends).

    Exit codes: 0 running (no --hold), or ran the whole hold and stood without a fault;
    1 refused (no gait, FAULT), the robot stopped during the hold, or the bus was lost;
    2 usage error.
    """
    stale_s = max(timeout, 3 * POLL_S)
    with connect(interface, channel, bitrate, node, timeout, "start") as client:
        run = _Run(node, as_json)
        st = latest_status(client, max(timeout, 0.3))
        if st is None:
            raise click.ClickException(f"node {node}: no STATUS within {max(timeout, 0.3):g} s")
        deadline = time.monotonic() + max(timeout, 0.3)
        while client.gait_status is None and time.monotonic() < deadline:
            time.sleep(0.01)
        g = client.gait_status
        if g is not None and no_gait({"seq": g.seq, "omega": g.omega}):
            raise click.ClickException(
                f"node {node}: no gait accepted yet: run `sandbot gait set` (e.g. --preset sgk) first"
            )
        if st.state == State.FAULT:
            raise click.ClickException(
                f"node {node}: board is {state_text(st)}: run `sandbot clear` first"
            )
        if st.state == State.STOPPING:
            raise click.ClickException(
                f"node {node}: board is STOPPING: wait for STAND, then retry"
            )
        run.seen(st)
        if st.state == State.RUN:  # already (another host's run): join it, do not restand
            seq, data = 0, {"command": "MODE_CMD", "node": node, "seq": None}
            data["result"] = "ALREADY_RUNNING"
        else:
            ack = client.start(timeout=max(5.0, timeout))
            seq, data = ack.seq, ack_dict(ack, "MODE_CMD")
            st, why = _watch(
                client,
                run,
                time.monotonic() + max(timeout, 0.5),
                stale_s,
                lambda s: s.state != State.STAND,
            )
        if st is None or st.state != State.RUN:
            raise click.ClickException(
                lost_message(client.bus, node)
                or f"node {node}: RUN accepted but the board reports {state_text(st)}"
                + (_cause(st) if st is not None else "")
            )
        data |= {"requested": "RUN", "hold_s": hold}
        if hold is None:
            data["note"] = "watchdog stops the robot"
            if as_json:
                click.echo(json.dumps(data))
            else:
                click.echo(
                    f"node {node}: running ({_label(seq)}). This command's heartbeats end now, so "
                    f"the board's watchdog stops the robot within about {WATCHDOG_S:g} s "
                    "(controlled stop, then FAULT WATCHDOG). To keep it running use "
                    "`sandbot start --hold SECONDS` (stops normally at the end, or on Ctrl-C)."
                )
            return
        ok, end, ran, interrupted = _hold(client, run, hold, stale_s, seq)
        data |= {"ran_s": round(ran, 3), "interrupted": interrupted, "ok": ok, "end": end}
        data |= {"events": run.events, "final_state": run.events[-1]["state"]}
        if as_json:
            click.echo(json.dumps(data))
        else:
            click.echo(end if end.startswith("node ") else f"node {node}: {end}", err=not ok)
        if not ok:
            raise click.exceptions.Exit(1)


def _hold(
    client: SandbotClient, run: _Run, hold: float, stale_s: float, seq: int
) -> tuple[bool, str, float, bool]:
    """Keep running ``hold`` s, then stop normally. (ok, last line, seconds run, interrupted)."""
    with interruptible():
        interrupted = False
        run.hold_t0 = time.monotonic()
        try:
            run.say(f"running ({_label(seq)}); holding {hold:g} s (Ctrl-C stops it normally)")
            st, why = _watch(
                client, run, run.hold_t0 + hold, stale_s, lambda s: s.state != State.RUN, True
            )
        except KeyboardInterrupt:
            interrupted, st, why = True, client.status, ""
        ran = time.monotonic() - run.hold_t0
        if not why and st is not None and st.state != State.RUN and not interrupted:
            why = "stopped"
        try:
            if why in ("lost", "stale"):
                return False, _end_early(run, client, why, hold, stale_s, ran), ran, interrupted
            if why == "stopped":  # by someone else: follow it to its end, then say so
                if st is not None and st.state == State.STOPPING:
                    st, _ = _watch(
                        client,
                        run,
                        time.monotonic() + 5.0,
                        stale_s,
                        lambda s: s.state not in (State.RUN, State.STOPPING),
                    )
                return False, _end_early(run, client, why, hold, stale_s, ran), ran, interrupted
            ok, end = _stop_normally(client, run, stale_s)
        except KeyboardInterrupt:
            return (
                False,
                "interrupted again while stopping: the watchdog stops the robot",
                ran,
                True,
            )
    if interrupted:
        return False, f"interrupted after {ran:.2f} of {hold:g} s; {end}", ran, True
    return ok, end, ran, False
