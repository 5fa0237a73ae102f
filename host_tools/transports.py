"""Bus creation for the host tools, and the loopback remote server of ``sandbot emulate``.

:func:`open_bus` follows python-can's conventions: options given explicitly win, then
python-can's configuration sources (``can.rc``, the ``CAN_INTERFACE`` / ``CAN_CHANNEL`` /
``CAN_BITRATE`` environment variables, ``~/.canrc`` and friends). When none of them names
an interface, the bus is the emulator's remote server, ``remote`` on
``ws://127.0.0.1:54701/``; an interface that any of them names but python-can does not know
is an error (never silently replaced).

Transports:
- ``virtual``: in-process (tests, the rig); every bus on the same channel sees the others.
- ``remote`` (python-can-remote): other processes join the emulator's bus over a websocket
  served by :class:`RemoteBusServer`, bound to loopback only. Any process of any user on
  this machine can join (python-can-remote has no authentication). The server bounds its
  clients: websocket messages of at most ``MAX_MESSAGE_BYTES``, periodic tasks of at least
  ``MIN_PERIOD_S`` and at most ``MAX_PERIODIC_BIT_S`` per client, and a client that stops
  reading is dropped and counted (docs/reliability.md).
- ``socketcan``: ``--interface socketcan --channel vcan0`` on Linux with a vcan device.

python-can-remote 0.3 quirks handled here: the server would bind 0.0.0.0 by default (we
always pass a loopback host); a client's ``set_filters`` is ignored, so filters are passed
as ``can_filters`` when the bus is created (the server applies them); remote periodic
tasks' ``modify_data`` fails (the client sends its heartbeat from its own thread instead).
A remote channel URL is parsed and checked here (scheme, host, port 1..65535) before any
connection, and the client bus is :class:`host_tools.remote_bus.SandbotRemoteBus`, whose
connect, sends and shutdown are bounded by ``open_bus(timeout=...)`` and which reports a
lost connection instead of raising from its receive thread.
"""

from __future__ import annotations

import math
import socket
import struct
import sys
import threading
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlparse

import can
import can_remote.server as _remote_server
import can_remote.websocket as _remote_websocket
from can_remote import RemoteServer
from can_remote.websocket import WebsocketClosed

from host_tools.errors import SandbotError

DEFAULT_REMOTE_URL = "ws://127.0.0.1:54701/"
DEFAULT_CHANNEL = "sandbot"
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost"})


class TransportError(SandbotError, ValueError):
    """Invalid bus options (the message says what is allowed)."""


def node_filters(node_id: int) -> list[dict[str, Any]]:
    """python-can filters passing every standard frame of ``node_id`` (id & 0x00F)."""
    return [{"can_id": node_id, "can_mask": 0x00F, "extended": False}]


def acceptance_filters(node_ids: Any) -> list[dict[str, Any]]:
    """python-can filters passing what the boards with ``node_ids`` accept: standard frames
    of those nodes and of node 0 (broadcast); their own filter still drops remote frames."""
    nodes = sorted({0, *(int(n) for n in node_ids)})
    return [{"can_id": n, "can_mask": 0x00F, "extended": False} for n in nodes]


#: frames the served emulator takes from its connection per tick (its bus carries <= ~21)
SERVED_RX_PER_TICK = 128

BITRATE_RANGE = (10_000, 1_000_000)  # [bit/s]

#: where python-can looks for bus options, in its order of precedence (``can.util.load_config``)
_SOURCES = ("the arguments", "can.rc", "CAN_INTERFACE / CAN_CONFIG", "the python-can config file")


def _source_configs(given: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    return [
        (_SOURCES[0], given),
        (_SOURCES[1], dict(can.rc)),
        (_SOURCES[2], dict(can.util.load_environment_config())),
        (_SOURCES[3], dict(can.util.load_file_config())),
    ]


def configured_interface(given: dict[str, Any] | None = None) -> tuple[Any, str | None]:
    """``(interface, source)`` as python-can would pick it, or ``(None, None)`` if unnamed.

    Mirrors ``can.util.load_config``: the first source that has an ``interface`` (or the
    legacy ``bustype``) key decides, whatever its value.
    """
    for source, cfg in _source_configs(dict(given or {})):
        if "bustype" in cfg and not cfg.get("interface"):
            cfg["interface"] = cfg["bustype"]
        if "interface" in cfg:
            value = cfg["interface"]
            return (None, None) if value is None else (value, source)
    return None, None


def _check_bitrate(value: Any) -> int:
    lo, hi = BITRATE_RANGE
    ok = isinstance(value, int) and not isinstance(value, bool)
    if isinstance(value, float) and value.is_integer():
        value, ok = int(value), True
    if not ok or not lo <= value <= hi:
        raise TransportError(f"bitrate must be an integer in [{lo}, {hi}] bit/s (got {value!r})")
    return int(value)


def resolve_config(
    interface: str | None = None,
    channel: Any = None,
    bitrate: int | None = None,
    *,
    fallback: tuple[str, Any] = ("remote", DEFAULT_REMOTE_URL),
) -> dict[str, Any]:
    """The bus configuration python-can would use, with ``fallback`` when nothing names one.

    Explicit arguments win, then python-can's sources (``can.rc``, ``CAN_INTERFACE``,
    ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG``, ``~/.canrc`` ...). Only when *no*
    source names an interface is ``fallback`` ``(interface, default channel)`` used (the
    emulator's remote server for the operator tools). An interface named anywhere that
    python-can does not know, or a bitrate that is not an integer in [10000, 1000000]
    bit/s, is a :class:`TransportError`.
    """
    given: dict[str, Any] = {}
    if interface is not None:
        given["interface"] = interface
    if channel is not None:
        given["channel"] = channel
    if bitrate is not None:
        given["bitrate"] = bitrate
    try:
        named, source = configured_interface(given)
        if named is None:
            given["interface"] = fallback[0]
        cfg = dict(can.util.load_config(config=given))
    except can.CanInterfaceNotImplementedError:
        raise TransportError(
            f"unknown CAN interface {named!r} (from {source}); choose one of: "
            f"{', '.join(sorted(can.VALID_INTERFACES))}"
        ) from None
    except (ValueError, TypeError) as exc:  # e.g. malformed CAN_CONFIG JSON or bit timing
        raise TransportError(f"invalid python-can configuration: {exc}") from None
    if named is None and cfg.get("channel") is None:
        cfg["channel"] = fallback[1]
    if cfg["interface"] == "remote" and not cfg.get("channel"):
        cfg["channel"] = DEFAULT_REMOTE_URL
    if cfg["interface"] == "virtual" and cfg.get("channel") is None:
        cfg["channel"] = DEFAULT_CHANNEL
    if cfg.get("bitrate") is not None:
        cfg["bitrate"] = _check_bitrate(cfg["bitrate"])
    return cfg


PORT_RANGE = (1, 65535)  # a client's port (0 means "any" only to a server)
#: [s] connect/send bound of a remote bus when the caller gives none
DEFAULT_CONNECT_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class RemoteURL:
    """A checked ``ws://host:port/path`` (or ``wss://``) URL of a python-can-remote server."""

    url: str  # as given (with ``ws://`` prepended when it had no scheme)
    host: str
    port: int
    path: str
    secure: bool


def parse_remote_url(url: Any) -> RemoteURL:
    """Parse and check a remote channel: scheme ws/wss, a host, a port in 1..65535.

    Without a scheme ``ws://`` is assumed (as python-can-remote does); without a port, the
    scheme's (80, 443). Raises :class:`TransportError` naming what is wrong.
    """
    example = "ws://127.0.0.1:54701/"
    if not isinstance(url, str) or not url.strip():
        raise TransportError(f"remote channel must be a URL like {example} (got {url!r})")
    text = url.strip()
    if "://" not in text:
        text = "ws://" + text
    parsed = urlparse(text)
    if parsed.scheme not in ("ws", "wss"):
        raise TransportError(
            f"remote channel must be a ws:// or wss:// URL like {example} (got {url!r})"
        )
    if not parsed.hostname:
        raise TransportError(f"remote channel has no host: use a URL like {example} (got {url!r})")
    lo, hi = PORT_RANGE
    try:
        port = parsed.port
    except ValueError:
        raw = parsed.netloc.rsplit("]", 1)[-1].rpartition(":")[2]
        shown = raw if raw.isdigit() else repr(raw)
        raise TransportError(
            f"port must be an integer in {lo}..{hi} (got {shown} in {url!r})"
        ) from None
    if port is None:
        port = 443 if parsed.scheme == "wss" else 80
    if not lo <= port <= hi:
        raise TransportError(f"port must be an integer in {lo}..{hi} (got {port} in {url!r})")
    path = parsed.path or "/"
    if parsed.query:
        path += "?" + parsed.query
    return RemoteURL(text, parsed.hostname, port, path, parsed.scheme == "wss")


def open_bus(
    interface: str | None = None,
    channel: str | None = None,
    bitrate: int | None = None,
    *,
    node_id: int | None = None,
    timeout: float | None = None,
    **kwargs: Any,
) -> can.BusABC:
    """Open a python-can bus; with ``node_id``, only that node's frames are received.

    Filters are given at creation (``can_filters``), which is the only way python-can-remote
    0.3 honours them. A ``remote`` bus's URL is checked first (:class:`TransportError`);
    connecting to it and each send are bounded by ``timeout`` [s] (default 5 s). A bus that
    cannot be opened is a :class:`ConnectionError` with a one-line message.
    """
    cfg = resolve_config(interface, channel, bitrate)
    cfg.update(kwargs)
    if node_id is not None and "can_filters" not in cfg:
        cfg["can_filters"] = node_filters(node_id)
    where = f"{cfg.get('interface')} {cfg.get('channel')}"
    if cfg["interface"] == "remote":
        from host_tools.remote_bus import SandbotRemoteBus

        target = parse_remote_url(cfg.pop("channel"))
        cfg.pop("interface")
        bound = DEFAULT_CONNECT_TIMEOUT_S if timeout is None else timeout
        if not (math.isfinite(bound) and bound > 0):
            raise TransportError(f"timeout must be a finite number > 0 s (got {timeout!r})")
        try:
            return SandbotRemoteBus(
                target.url,
                target.host,
                target.port,
                target.path,
                target.secure,
                timeout=bound,
                **cfg,
            )
        except ConnectionError as exc:
            raise ConnectionError(f"cannot open CAN bus remote: {exc}") from None
    try:
        return can.Bus(**cfg)
    except (can.CanError, OSError, ValueError, WebsocketClosed) as exc:
        raise ConnectionError(f"cannot open CAN bus {where}: {exc}") from exc


def bus_lost(bus: can.BusABC) -> str | None:
    """Why ``bus`` was lost (a remote server that went away), or None while it is up."""
    lost = getattr(bus, "lost", None)
    if isinstance(lost, threading.Event) and lost.is_set():
        return str(getattr(bus, "lost_reason", "") or "connection lost")
    return None


def parse_serve_url(url: str) -> tuple[str, int]:
    """``(host, port)`` of a ``ws://host:port/`` URL, loopback hosts only (port 0 = any free)."""
    parsed = urlparse(url)
    if parsed.scheme != "ws" or parsed.hostname is None:
        raise TransportError(f"serve URL must look like ws://127.0.0.1:54701/ (got {url!r})")
    if parsed.hostname not in LOOPBACK_HOSTS:
        raise TransportError(
            f"the remote server binds loopback only: host must be one of {sorted(LOOPBACK_HOSTS)} (got {parsed.hostname!r})"
        )
    try:
        port = parsed.port if parsed.port is not None else 54701
    except ValueError:
        raise TransportError(f"port must be in [0, 65535] (got {url!r})") from None
    return parsed.hostname, port


#: [bytes] largest websocket message a client may send (a CAN frame event is < 300 bytes)
MAX_MESSAGE_BYTES = 64 * 1024
#: frames waiting for one client before it counts as not reading and is dropped
MAX_CLIENT_BACKLOG = 50_000
#: [s] longest a send to one client may block (its socket buffer full) before it is dropped
CLIENT_SEND_TIMEOUT_S = 2.0
#: [bytes] kernel send buffer per client (fixed: the kernel's autotuning grows it to MBs)
CLIENT_SEND_BUFFER = 128 * 1024
#: [s] shortest period of a periodic task a client asks the server for
MIN_PERIOD_S = 0.001
#: [bit/s] periodic traffic one client may ask for in all (worst-case stuffed frame lengths)
MAX_PERIODIC_BIT_S = 100_000
_WS_OPCODE_MASK = 0b1111  # low nibble of a websocket frame's first byte
#: clients the server dropped for not reading, in this process (each also said on stderr)
DROPPED_CLIENTS = [0]


def _read_frame(self: Any) -> tuple[int, bytearray]:
    """python-can-remote's websocket frame reader, refusing a frame longer than
    MAX_MESSAGE_BYTES *before* allocating it (upstream allocates whatever the header claims:
    256 MiB on a forged header). Closes with 1009 (message too big)."""
    b1, b2 = self._read_exactly(2)
    opcode = b1 & _WS_OPCODE_MASK
    mask_used = b2 & 0x80
    length = b2 & 0x7F
    if length == 126:
        (length,) = struct.unpack(">H", self._read_exactly(2))
    elif length == 127:
        (length,) = struct.unpack(">Q", self._read_exactly(8))
    if length > MAX_MESSAGE_BYTES:
        raise WebsocketClosed(1009, f"message of {length} bytes > {MAX_MESSAGE_BYTES}")
    mask = self._read_exactly(4) if mask_used else b""
    data = self._read_exactly(length)
    if mask_used:
        data = bytearray(b ^ mask[i % 4] for i, b in enumerate(data))
    return opcode, data


def _set_send_timeout(sock: Any, seconds: float) -> None:
    """SO_SNDTIMEO: a send blocked that long fails (the receive side keeps blocking); and a
    fixed send buffer of CLIENT_SEND_BUFFER bytes."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, CLIENT_SEND_BUFFER)
        sec = int(seconds)
        usec = int((seconds - sec) * 1e6)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, struct.pack("ll", sec, usec))
    except (OSError, AttributeError):
        pass


def _send_to_client(self: Any) -> None:
    """python-can-remote 0.3's per-client forwarder, bounded and made to survive a client
    that vanishes.

    Upstream, the thread that forwards bus frames to a client dies with a printed traceback
    (ConnectionResetError / BrokenPipeError) when the client's process is killed, skips the
    shutdown of that client's bus, and buffers without limit for a client that stops
    reading. This one stops quietly, always shuts the bus down, and drops (and counts) a
    client whose backlog passes MAX_CLIENT_BACKLOG frames or whose socket accepts nothing
    for CLIENT_SEND_TIMEOUT_S.
    """
    _set_send_timeout(self._ws.socket, CLIENT_SEND_TIMEOUT_S)
    queue = getattr(self.bus, "queue", None)
    try:
        while self.running:
            if queue is not None and queue.qsize() > MAX_CLIENT_BACKLOG:
                raise BlockingIOError(f"{queue.qsize()} frames waiting")
            msg = self.bus.recv(0.5)
            if msg is not None:
                self.send_msg(msg)
    except (BlockingIOError, TimeoutError) as exc:
        DROPPED_CLIENTS[0] += 1
        print(f"remote server: dropped a client that stopped reading ({exc})", file=sys.stderr)
        self.running = False
        try:
            self._ws.socket.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
    except (OSError, WebsocketClosed):
        self.running = False  # the client went away; the receive side ends too
    finally:
        self.bus.shutdown()


def _periodic_bits_per_s(msg: can.Message, period: float) -> float:
    dlc = min(len(msg.data), 8)
    bits = (
        67 + 8 * dlc + (54 + 8 * dlc - 1) // 4
        if msg.is_extended_id
        else (47 + 8 * dlc + (34 + 8 * dlc - 1) // 4)
    )
    return bits / period


def _receive_from_client(self: Any) -> None:
    """python-can-remote's per-client receive loop, with periodic tasks bounded: a period of
    at least MIN_PERIOD_S, and at most MAX_PERIODIC_BIT_S of periodic traffic per client (a
    refused request is answered with an error event naming the bound)."""
    load = getattr(self, "_periodic_load", None)
    if load is None:
        load = self._periodic_load = {}
    while self.running:
        try:
            event = self.recv()
        except WebsocketClosed:
            break
        if event is None:
            continue
        if isinstance(event, can.Message):
            self.bus.send(event)
        elif event["type"] == "periodic_start":
            payload = event["payload"]
            msg = can.Message(**payload["msg"])
            arb_id = msg.arbitration_id
            try:
                period = float(payload["period"])
            except (TypeError, ValueError):
                period = 0.0
            if not (math.isfinite(period) and period >= MIN_PERIOD_S):
                self.send_error(
                    ValueError(f"periodic period must be >= {MIN_PERIOD_S} s (got {period!r})")
                )
                continue
            bits = _periodic_bits_per_s(msg, period)
            others = sum(v for k, v in load.items() if k != arb_id)
            if others + bits > MAX_PERIODIC_BIT_S:
                self.send_error(
                    ValueError(
                        f"periodic traffic of a client is limited to {MAX_PERIODIC_BIT_S} bit/s "
                        f"(asked for {others + bits:.0f})"
                    )
                )
                continue
            old = self._send_tasks.pop(arb_id, None)
            if old is not None:
                old.stop()
            self._send_tasks[arb_id] = self.bus.send_periodic(msg, period, payload.get("duration"))
            load[arb_id] = bits
        elif event["type"] == "periodic_stop":
            task = self._send_tasks.pop(event["payload"], None)
            load.pop(event["payload"], None)
            if task is not None:
                task.stop()


def _run(self: Any) -> None:
    """The per-client receive loop; a client that vanished is not told about it (it can't be)."""
    self._send_thread.start()
    try:
        self._receive_from_client()
    except (OSError, WebsocketClosed):
        pass  # connection reset or closed mid-frame: nobody left to answer
    except Exception as exc:
        try:
            self.terminate(exc)
        except (OSError, WebsocketClosed):
            pass
    finally:
        self.running = False
        if self._send_thread.is_alive():
            self._send_thread.join(3)


def _handle_error(request: Any, client_address: Any) -> None:
    """One line on stderr for a connection that failed, instead of socketserver's traceback."""
    exc = sys.exc_info()[1]
    print(f"remote server: connection from {client_address} failed: {exc!r}", file=sys.stderr)


_remote_server.RemoteServerProtocol._send_to_client = _send_to_client
_remote_server.RemoteServerProtocol._receive_from_client = _receive_from_client
_remote_server.RemoteServerProtocol.run = _run
_remote_websocket.WebSocket.read_frame = _read_frame


class RemoteBusServer:
    """python-can-remote server sharing ``interface``/``channel`` with other processes.

    Bound to a loopback address only; ``url`` is the address clients connect to (with the
    real port when port 0 was asked). Serves from a background thread until :meth:`close`.
    """

    def __init__(
        self,
        url: str = DEFAULT_REMOTE_URL,
        interface: str = "virtual",
        channel: Any = DEFAULT_CHANNEL,
        **bus_config: Any,
    ) -> None:
        host, port = parse_serve_url(url)
        bind = "127.0.0.1" if host == "localhost" else host
        self.server = RemoteServer(
            host=bind, port=port, interface=interface, channel=channel, **bus_config
        )
        self.server.handle_error = _handle_error
        real_port = self.server.server_address[1]
        self.url = f"ws://{bind}:{real_port}/"
        self._thread = threading.Thread(
            target=self.server.serve_forever,
            kwargs={"poll_interval": 0.1},
            name="sandbot-remote-server",
            daemon=True,
        )
        self._thread.start()
        self._closed = False

    def close(self) -> None:
        """Stop serving, close client connections and the listening socket (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.server.shutdown()
        for client in list(self.server.clients):
            try:
                client.close()
            except OSError:
                pass
        self.server.server_close()
        self._thread.join(2.0)

    def __enter__(self) -> RemoteBusServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
