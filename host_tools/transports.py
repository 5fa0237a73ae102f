"""Bus creation for the host tools, and the loopback remote server of ``sandbot emulate``.

:func:`open_bus` follows python-can's conventions: options given explicitly win, then
python-can's configuration sources (``can.rc``, the ``CAN_INTERFACE`` / ``CAN_CHANNEL`` /
``CAN_BITRATE`` environment variables, ``~/.canrc`` and friends). When none of them names
an interface, the bus is the emulator's remote server, ``remote`` on
``ws://127.0.0.1:54701/``.

Transports:
- ``virtual``: in-process (tests, the rig); every bus on the same channel sees the others.
- ``remote`` (python-can-remote): other processes join the emulator's bus over a websocket
  served by :class:`RemoteBusServer`, bound to loopback only.
- ``socketcan``: ``--interface socketcan --channel vcan0`` on Linux with a vcan device.

python-can-remote 0.3 quirks handled here: the server would bind 0.0.0.0 by default (we
always pass a loopback host); a client's ``set_filters`` is ignored, so filters are passed
as ``can_filters`` when the bus is created (the server applies them); remote periodic
tasks' ``modify_data`` fails (the client sends its heartbeat from its own thread instead).
"""

from __future__ import annotations

import threading
from typing import Any
from urllib.parse import urlparse

import can
from can_remote import RemoteServer

DEFAULT_REMOTE_URL = "ws://127.0.0.1:54701/"
DEFAULT_CHANNEL = "sandbot"
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost"})


class TransportError(ValueError):
    """Invalid bus options (the message says what is allowed)."""


def node_filters(node_id: int) -> list[dict[str, Any]]:
    """python-can filters passing every standard frame of ``node_id`` (id & 0x00F)."""
    return [{"can_id": node_id, "can_mask": 0x00F, "extended": False}]


def resolve_config(
    interface: str | None = None, channel: str | None = None, bitrate: int | None = None
) -> dict[str, Any]:
    """The bus configuration python-can would use, with the remote default as a fallback."""
    given: dict[str, Any] = {}
    if interface is not None:
        given["interface"] = interface
    if channel is not None:
        given["channel"] = channel
    if bitrate is not None:
        given["bitrate"] = bitrate
    try:
        try:
            cfg = dict(can.util.load_config(config=given))
        except can.CanInterfaceNotImplementedError:
            if "interface" in given:
                raise
            # nothing (arguments, ~/.canrc, CAN_INTERFACE) names an interface: python-can
            # refuses "None"; fall back to the emulator's remote server
            cfg = dict(can.util.load_config(config={**given, "interface": "remote"}))
    except can.CanInterfaceNotImplementedError as exc:
        raise TransportError(
            f"{exc}; choose one of: {', '.join(sorted(can.VALID_INTERFACES))}"
        ) from None
    if not cfg.get("interface"):
        cfg["interface"] = "remote"
    if cfg["interface"] == "remote" and not cfg.get("channel"):
        cfg["channel"] = DEFAULT_REMOTE_URL
    if cfg["interface"] == "virtual" and cfg.get("channel") is None:
        cfg["channel"] = DEFAULT_CHANNEL
    if cfg.get("bitrate") is not None and not 10_000 <= int(cfg["bitrate"]) <= 1_000_000:
        raise TransportError(f"bitrate must be in [10000, 1000000] bit/s (got {cfg['bitrate']})")
    return cfg


def open_bus(
    interface: str | None = None,
    channel: str | None = None,
    bitrate: int | None = None,
    *,
    node_id: int | None = None,
    **kwargs: Any,
) -> can.BusABC:
    """Open a python-can bus; with ``node_id``, only that node's frames are received.

    Filters are given at creation (``can_filters``), which is the only way python-can-remote
    0.3 honours them.
    """
    cfg = resolve_config(interface, channel, bitrate)
    cfg.update(kwargs)
    if node_id is not None and "can_filters" not in cfg:
        cfg["can_filters"] = node_filters(node_id)
    try:
        return can.Bus(**cfg)
    except (can.CanError, OSError, ValueError) as exc:
        where = f"{cfg.get('interface')} {cfg.get('channel')}"
        raise ConnectionError(f"cannot open CAN bus {where}: {exc}") from exc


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
