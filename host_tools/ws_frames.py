"""Websocket frames read in chunks (RFC 6455 framing, as python-can-remote uses it).

python-can-remote reads a websocket frame with two to four ``recv`` calls of a few bytes
each and unmasks it byte by byte in Python: the cost that made a flood expensive to read.
:class:`FrameReader` reads what the socket holds (up to ``READ_CHUNK``) and cuts all the
complete frames out of it; the server's reader (:mod:`host_tools.remote_server`) and the
client bus (:mod:`host_tools.remote_bus`) both use it.
"""

from __future__ import annotations

import socket
import struct

from can_remote.websocket import WebsocketClosed

#: [bytes] largest websocket message accepted (a CAN frame event is < 300 bytes)
MAX_MESSAGE_BYTES = 64 * 1024
#: [bytes] read from a socket at once
READ_CHUNK = 64 * 1024
OPCODE_MASK = 0b1111  # low nibble of a websocket frame's first byte
TEXT, BINARY, CLOSE, PING, PONG = 0x1, 0x2, 0x8, 0x9, 0xA


def unmask(data: bytes | bytearray, mask: bytes | bytearray) -> bytes:
    n = len(data)
    if not n:
        return b""
    key = (bytes(mask) * (n // 4 + 1))[:n]
    return (int.from_bytes(data, "big") ^ int.from_bytes(key, "big")).to_bytes(n, "big")


class FrameReader:
    """Websocket frames from ``sock``, read in chunks: each :meth:`read` is one ``recv`` and
    returns the complete frames it finished, as ``(opcode, payload)`` (unmasked). A frame
    header announcing more than ``max_bytes`` closes the connection (1009) before anything
    is allocated; the partial-frame buffer never holds more than one frame."""

    def __init__(self, sock: socket.socket, max_bytes: int = MAX_MESSAGE_BYTES) -> None:
        self.sock = sock
        self.max_bytes = max_bytes
        self.buf = bytearray()

    def read(self) -> list[tuple[int, bytes]]:
        chunk = self.sock.recv(READ_CHUNK)
        if not chunk:
            raise WebsocketClosed(1006, "Socket closed unexpectedly")
        buf = self.buf
        buf += chunk
        out = []
        pos, n = 0, len(buf)
        while n - pos >= 2:
            b1, b2 = buf[pos], buf[pos + 1]
            length, head = b2 & 0x7F, pos + 2
            if length == 126:
                if n - head < 2:
                    break
                (length,) = struct.unpack_from(">H", buf, head)
                head += 2
            elif length == 127:
                if n - head < 8:
                    break
                (length,) = struct.unpack_from(">Q", buf, head)
                head += 8
            if length > self.max_bytes:
                raise WebsocketClosed(1009, f"message of {length} bytes > {self.max_bytes}")
            start = head + 4 if b2 & 0x80 else head
            end = start + length
            if end > n:
                break
            payload = (
                unmask(buf[start:end], buf[head:start]) if b2 & 0x80 else bytes(buf[start:end])
            )
            out.append((b1 & OPCODE_MASK, payload))
            pos = end
        del buf[:pos]
        return out
