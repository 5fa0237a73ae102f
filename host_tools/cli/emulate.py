"""``sandbot emulate``: run the emulator and serve its CAN bus to other processes.

The emulator joins a python-can bus chosen as python-can would: ``--interface``/``--channel``/
``--bitrate``, then python-can's configuration (``CAN_INTERFACE``, ``CAN_CHANNEL``,
``CAN_BITRATE``, ``CAN_CONFIG``, ``~/.canrc``); only when nothing names an interface is it
``virtual`` channel ``sandbot`` (e.g. ``--interface socketcan --channel vcan0`` for vcan).
A configured ``remote`` bus is refused while serving (the emulator would serve its own
client); pass ``--interface virtual`` or ``--no-serve``. With ``--serve`` (the default) a
python-can-remote server on ``ws://127.0.0.1:54701/`` shares that bus, so the ``sandbot``
CLI, ``can_logger -i remote -c ws://127.0.0.1:54701/`` and ``cantools monitor`` join it.
The server binds loopback only. Ctrl-C or SIGTERM stops cleanly (exit 0).
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import math
import os
import platform
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import can
import click

from firmware.board.scheduler import LatenessHistogram
from firmware.config import PRESETS
from firmware.jit import announce_first_compile
from firmware.states import ModeRequest
from firmware.ticks import run_ticks
from host_tools import protocol as hp
from host_tools.transports import (
    DEFAULT_CHANNEL,
    DEFAULT_REMOTE_URL,
    RemoteBusServer,
    TransportError,
    parse_serve_url,
    resolve_config,
)

CHUNK_S = 3600.0  # a run "until stopped" is a sequence of runs this long
DEFAULT_BITRATE = 1_000_000  # [bit/s] when neither options nor python-can's config give one
#: the emulator's own bus when nothing is configured (the remote fallback is its server)
EMULATOR_FALLBACK = ("virtual", DEFAULT_CHANNEL)


class FiniteFloatRange(click.FloatRange):
    """click's FloatRange, also refusing NaN (which compares false with both bounds)."""

    name = "finite float range"

    def convert(
        self, value: object, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        rv = float(super().convert(value, param, ctx))
        if math.isnan(rv):
            self.fail(
                f"{value!r} is not a number; give a value in the range {self._describe_range()}.",
                param,
                ctx,
            )
        return rv


LOCKSTEP_HOSTS_WARNING = (
    "sandbot emulate: warning: --lockstep runs emulated time many times faster than the wall "
    "clock, while host tools (the sandbot CLI, SandbotClient) pace their heartbeats in wall "
    "time: between two heartbeats the board's watchdog ({watchdog_ms} ms of emulated time) "
    "trips and stops a running robot. Use --realtime (the default) to drive it with operator "
    "commands."
)


#: [s] GIL switch interval while the real-time loop runs (Python's default: 5 ms)
REALTIME_SWITCH_INTERVAL_S = 0.0005
#: [ns] scheduler slice the tick thread asks Linux for (EEVDF default: ~3 ms)
REALTIME_SLICE_NS = 100_000
#: (sched_setattr, sched_getattr) system call numbers
_SCHED_ATTR_SYSCALLS = {"x86_64": (314, 315), "aarch64": (274, 275)}


class _SchedAttr(ctypes.Structure):
    """Linux ``struct sched_attr`` (include/uapi/linux/sched/types.h)."""

    _fields_ = [
        ("size", ctypes.c_uint32),
        ("sched_policy", ctypes.c_uint32),
        ("sched_flags", ctypes.c_uint64),
        ("sched_nice", ctypes.c_int32),
        ("sched_priority", ctypes.c_uint32),
        ("sched_runtime", ctypes.c_uint64),  # [ns] for a normal task: its slice (Linux >= 6.12)
        ("sched_deadline", ctypes.c_uint64),
        ("sched_period", ctypes.c_uint64),
        ("sched_util_min", ctypes.c_uint32),
        ("sched_util_max", ctypes.c_uint32),
    ]


def set_thread_slice(slice_ns: int) -> int | None:
    """Ask Linux for a scheduler slice of ``slice_ns`` for the calling thread; return the
    previous one [ns] (to restore), or None where this is not available (no error).

    Under EEVDF (Linux >= 6.12) a normal, unprivileged task may request a shorter slice: it
    then gets an earlier deadline when it wakes, so it preempts CPU-bound tasks sooner
    instead of waiting for their slice to end. Older kernels ignore the request.
    """
    calls = _SCHED_ATTR_SYSCALLS.get(platform.machine())
    if sys.platform != "linux" or calls is None:
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        attr = _SchedAttr()
        size = ctypes.sizeof(attr)
        if libc.syscall(calls[1], 0, ctypes.byref(attr), size, 0) != 0:
            return None
        if attr.sched_policy != 0:  # not SCHED_OTHER (e.g. already real-time): leave it
            return None
        previous = int(attr.sched_runtime)
        attr.size, attr.sched_runtime = size, slice_ns
        if libc.syscall(calls[0], 0, ctypes.byref(attr), 0) != 0:
            return None
        return previous
    except (OSError, AttributeError):
        return None


@contextmanager
def realtime_settings() -> Iterator[None]:
    """What the real-time loop asks of the interpreter and the OS while it runs (all undone
    after); the figures are in benchmarks/bench_realtime.py.

    - GIL switch interval 0.5 ms: the tick thread gives the GIL up at every sleep and every
      kernel call (nogil); when a remote-server thread is busy with a burst of frames, the
      tick thread waits up to the switch interval to get it back. Measured beside a CPU
      hog, 0.3 % of its wake-ups waited > 0.5 ms for the GIL with 5 ms; 2-6x fewer with 0.5 ms.
    - ``gc.freeze()`` after a collection: the ~140k objects of the imports move to the
      permanent generation, so a full collection (measured 50-100 ms holding the GIL, as
      many late ticks) only scans what the run allocates.
    - a short scheduler slice for the tick thread (:func:`set_thread_slice`).
    """
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
    gc.collect()
    gc.freeze()
    old_slice = set_thread_slice(REALTIME_SLICE_NS)
    try:
        yield
    finally:
        if old_slice is not None:
            set_thread_slice(old_slice)
        gc.unfreeze()
        sys.setswitchinterval(old_interval)


def warm_up_kernels() -> None:
    """Call every kernel the ticks and the first host commands use, on a throwaway emulator.

    numba loads a kernel's machine code from its disk cache on the first call, holding the
    GIL for tens of milliseconds; inside the real-time loop that is a stall of as many ticks
    (measured: ~45 ms at the first tick, ~10-30 ms at the first command).
    """
    from firmware.emulator import Emulator

    channel = f"sandbot-warm-up-{os.getpid()}"
    host = can.Bus(interface="virtual", channel=channel)
    try:
        with Emulator(channel=channel) as emu:
            host.send(hp.build_heartbeat(1))
            g = PRESETS["sgk"]
            host.send(hp.build_gait(g.theta_s, g.theta_0, g.d_c, g.omega, seq=1))
            host.send(hp.build_mode(ModeRequest.RUN, seq=1))  # refused (IDLE): a rejection
            host.send(hp.build_mode(ModeRequest.STAND, seq=2))
            emu.step(20)
    finally:
        host.shutdown()


@click.command("emulate")
@click.option(
    "--interface",
    default=None,
    help="python-can interface of the emulator's bus (default: config/env, else virtual).",
)
@click.option(
    "--channel",
    default=None,
    help="python-can channel of the emulator's bus (default: config/env, else sandbot).",
)
@click.option(
    "--bitrate",
    type=click.IntRange(10_000, 1_000_000),
    default=None,
    help=f"Bus bit rate [bit/s] (limits the board's TX; default: config/env, else {DEFAULT_BITRATE}).",
)
@click.option(
    "--serve",
    "serve_url",
    default=DEFAULT_REMOTE_URL,
    show_default=True,
    help="Serve the bus on this loopback ws:// URL (port 0: any free port).",
)
@click.option("--no-serve", is_flag=True, help="Do not start the remote server.")
@click.option(
    "--nodes",
    type=click.IntRange(1, 15),
    default=1,
    show_default=True,
    help="Boards on the bus (node ids 1..N).",
)
@click.option(
    "--duration",
    type=FiniteFloatRange(0, 1e6, min_open=True),
    default=None,
    help="Stop after this many seconds of emulated time (default: run until stopped).",
)
@click.option(
    "--realtime/--lockstep",
    default=True,
    show_default=True,
    help="Pace ticks to the wall clock, or run as fast as possible.",
)
@click.option(
    "--json", "as_json", is_flag=True, help="Print the start and end reports as JSON lines."
)
def cli(
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    serve_url: str,
    no_serve: bool,
    nodes: int,
    duration: float | None,
    realtime: bool,
    as_json: bool,
) -> None:
    """Run the SandBot emulator (real time by default) and serve its CAN bus."""
    from firmware.emulator import Emulator

    try:
        if not no_serve:
            parse_serve_url(serve_url)
        cfg = resolve_config(interface, channel, bitrate, fallback=EMULATOR_FALLBACK)
    except TransportError as exc:
        raise click.UsageError(str(exc)) from None
    if cfg["interface"] == "remote" and not no_serve:
        raise click.UsageError(
            f"the emulator's bus resolves to remote {cfg.get('channel')} (python-can "
            "configuration or options); it cannot serve a bus it joins as a client: give "
            "--interface virtual (or socketcan), or --no-serve"
        )
    bus_bitrate = int(cfg.get("bitrate") or DEFAULT_BITRATE)
    try:
        bus = can.Bus(**cfg)
    except (can.CanError, OSError, ValueError) as exc:
        raise click.ClickException(
            f"cannot open {cfg['interface']} {cfg.get('channel')}: {exc}"
        ) from None
    server: RemoteBusServer | None = None
    emu = Emulator(n_robots=nodes, bus=bus, bitrate=bus_bitrate)
    stop = threading.Event()
    announce_first_compile(run_ticks, lambda m: click.echo(f"sandbot emulate: {m}", err=True))
    if realtime:
        warm_up_kernels()  # before the clock starts, not as a stall of the first ticks
    elif not no_serve or cfg["interface"] != "virtual":  # other processes can join the bus
        watchdog_ms = emu.firmware.config(0).watchdog_timeout_ms
        if watchdog_ms > 0:
            click.echo(LOCKSTEP_HOSTS_WARNING.format(watchdog_ms=watchdog_ms), err=True)

    def _late(late_us: int) -> None:  # once per episode, the moment it happens
        click.echo(
            f"sandbot emulate: warning: {late_us / 1000:.1f} ms behind the wall clock "
            "(the machine is too busy for real time)",
            err=True,
        )

    def _stop(signum: int, frame: object) -> None:
        stop.set()

    old_int = signal.signal(signal.SIGINT, _stop)
    old_term = signal.signal(signal.SIGTERM, _stop)
    try:
        if not no_serve:
            try:
                server = RemoteBusServer(
                    serve_url, interface=cfg["interface"], channel=cfg["channel"]
                )
            except OSError as exc:
                raise click.ClickException(f"cannot serve on {serve_url}: {exc}") from None
        info = {
            "event": "ready",
            "nodes": emu.node_ids,
            "interface": cfg["interface"],
            "channel": str(cfg["channel"]),
            "serve": server.url if server else None,
            "bitrate": bus_bitrate,
            "tick_us": emu.tick_us,
            "mode": "realtime" if realtime else "lockstep",
        }
        if as_json:
            click.echo(json.dumps(info))
        else:
            where = f"; serving {server.url}" if server else ""
            click.echo(
                f"sandbot emulate: node(s) {emu.node_ids} on {cfg['interface']} {cfg['channel']}{where} "
                f"({info['mode']}, tick {emu.tick_us} us). Ctrl-C stops."
            )
        sys.stdout.flush()
        t0 = time.perf_counter()
        ticks = caught_up = max_late = resyncs = final_drift = 0
        lateness = LatenessHistogram()  # every tick of every chunk (real time only)
        remaining = duration
        with realtime_settings() if realtime else contextlib.nullcontext():
            while not stop.is_set() and (remaining is None or remaining > 0):
                chunk = CHUNK_S if remaining is None else min(CHUNK_S, remaining)
                if realtime:
                    rep = emu.run_realtime(chunk, stop_event=stop, on_late=_late)
                else:
                    emu.stop_event = stop
                    rep = emu.run_lockstep(max(1, round(chunk * 1e6 / emu.tick_us)))
                ticks += rep.ticks_run
                caught_up += rep.ticks_caught_up
                max_late = max(max_late, rep.max_lateness_us)
                resyncs += rep.resyncs
                final_drift = rep.final_drift_us
                if rep.lateness is not None:
                    lateness.merge(rep.lateness)
                if remaining is not None:
                    remaining -= chunk
        wall = time.perf_counter() - t0
        end = {
            "event": "stopped",
            "ticks": ticks,
            "emulated_s": ticks * emu.tick_us / 1e6,
            "wall_s": round(wall, 3),
            "ticks_caught_up": caught_up,
            "max_lateness_us": max_late,
            "lateness_p50_us": lateness.percentile(50),
            "lateness_p99_us": lateness.percentile(99),
            "final_drift_us": final_drift,
            "resyncs": resyncs,
            "frames_sent": emu.bridge.tx_frames,
            "frames_received": emu.bridge.rx_frames,
        }
        if as_json:
            click.echo(json.dumps(end))
        else:
            click.echo(
                f"sandbot emulate: stopped after {end['emulated_s']:.3f} s emulated in {wall:.3f} s; "
                f"{end['frames_sent']} frames sent, {end['frames_received']} received; "
                f"tick lateness p50 {end['lateness_p50_us']} us, p99 {end['lateness_p99_us']} us, "
                f"max {max_late} us; final drift {final_drift} us, "
                f"{resyncs} resync(s)"
            )
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
        if server is not None:
            server.close()
        emu.close()
        bus.shutdown()
