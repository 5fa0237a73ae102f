"""Websocket frames read in chunks (RFC 6455 framing, as python-can-remote uses it).

python-can-remote reads a websocket frame with two to four ``recv`` calls of a few bytes
each and unmasks it byte by byte in Python: the cost that made a flood expensive to read.
:class:`FrameReader` reads what the socket holds (up to ``READ_CHUNK``) and cuts all the
complete frames out of it; the server's reader (:mod:`host_tools.remote_server`) and the
client bus (:mod:`host_tools.remote_bus`) both use it. :func:`read_frame` reads one frame
with blocking reads (the server's bus request, before :class:`FrameReader` takes over);
both parse the header with :func:`parse_header`. :func:`encode_frame` writes a frame and
:func:`client_handshake` opens the connection (the tests' and benchmarks' hand-written
clients).

A frame (RFC 6455 5.2)::

    byte 0      byte 1          then                       then          then
    FIN|opcode  MASK|len7       len16 (len7 = 126)         mask key (4)  payload
                                or len64 (len7 = 127)      if MASK
"""

from __future__ import annotations

import socket
import struct
from collections.abc import Callable

import numpy as np
from can_remote.websocket import WebsocketClosed

from firmware.jit import kernel

#: [bytes] largest websocket message accepted (a CAN frame event is < 300 bytes)
MAX_MESSAGE_BYTES = 64 * 1024
#: [bytes] read from a socket at once
READ_CHUNK = 64 * 1024
#: [bytes] longest frame header: 2, a 64-bit length, a mask key
MAX_HEADER = 14
OPCODE_MASK = 0b1111  # low nibble of a websocket frame's first byte
TEXT, BINARY, CLOSE, PING, PONG = 0x1, 0x2, 0x8, 0x9, 0xA


def unmask(data: bytes | bytearray, mask: bytes | bytearray) -> bytes:
    n = len(data)
    if not n:
        return b""
    key = (bytes(mask) * (n // 4 + 1))[:n]
    return (int.from_bytes(data, "big") ^ int.from_bytes(key, "big")).to_bytes(n, "big")


def header_size(b2: int) -> int:
    """[bytes] a frame's header (length fields and mask key included), from its byte 1."""
    length = b2 & 0x7F
    return 2 + (2 if length == 126 else 8 if length == 127 else 0) + (4 if b2 & 0x80 else 0)


#: what :func:`frame_header` says of a header
HEADER_INCOMPLETE, HEADER_OK, HEADER_TOO_LONG = 0, 1, 2
#: the length :func:`frame_header` reports for a header announcing 2**63 bytes or more
TOO_LONG_TO_SAY = -1


def _too_long(length: int, max_bytes: int) -> WebsocketClosed:
    said = "2**63 bytes or more" if length == TOO_LONG_TO_SAY else f"{length} bytes"
    return WebsocketClosed(1009, f"message of {said} > {max_bytes}")


@kernel
def frame_header(buf: np.ndarray, pos: int, n: int, max_bytes: int) -> tuple[int, int, int, int]:
    """The header of the frame at ``buf[pos:n]``: (HEADER_OK, opcode, offset of the payload,
    payload length [bytes]); (HEADER_INCOMPLETE, ...) while ``buf`` does not hold the whole
    header; (HEADER_TOO_LONG, 0, 0, length) for a length above ``max_bytes`` (reported
    as TOO_LONG_TO_SAY when it does not fit 63 bits). The mask key, if any, is the 4 bytes
    before the payload."""
    if n - pos < 2:
        return HEADER_INCOMPLETE, 0, 0, 0
    b1 = int(buf[pos])
    b2 = int(buf[pos + 1])
    length = b2 & 0x7F
    size = 2 + (2 if length == 126 else 8 if length == 127 else 0) + (4 if b2 & 0x80 else 0)
    if n - pos < size:
        return HEADER_INCOMPLETE, 0, 0, 0
    if length >= 126:
        extra = 2 if length == 126 else 8
        length = 0
        for i in range(extra):
            if length >= 1 << 55:  # the next shift would overflow: 2**63 bytes or more
                return HEADER_TOO_LONG, 0, 0, TOO_LONG_TO_SAY
            length = length << 8 | int(buf[pos + 2 + i])
    if length > max_bytes:
        return HEADER_TOO_LONG, 0, 0, length
    return HEADER_OK, b1 & OPCODE_MASK, pos + size, length


@kernel
def scan_frames(buf: np.ndarray, n: int, max_bytes: int, heads: np.ndarray) -> tuple[int, int, int]:
    """Cut the complete frames out of ``buf[:n]``, unmasking masked payloads in place, into
    ``heads`` (one row per frame: opcode, payload offset, payload length), at most
    ``len(heads)`` of them. Returns (frames, bytes consumed, 0), or (frames before it, its
    offset, its length) at a frame longer than ``max_bytes``."""
    pos = 0
    k = 0
    while k < heads.shape[0]:
        status, opcode, start, length = frame_header(buf, pos, n, max_bytes)
        if status == HEADER_TOO_LONG:
            return k, pos, length
        if status == HEADER_INCOMPLETE or n - start < length:
            break
        if buf[pos + 1] & 0x80:
            for i in range(length):
                buf[start + i] ^= buf[start - 4 + (i & 3)]
        heads[k, 0] = opcode
        heads[k, 1] = start
        heads[k, 2] = length
        k += 1
        pos = start + length
    return k, pos, 0


def parse_header(
    buf: bytes | bytearray, pos: int = 0, max_bytes: int = MAX_MESSAGE_BYTES
) -> tuple[int, int, int, int] | None:
    """The header of the frame at ``buf[pos:]``: (opcode, offset of the mask key or -1,
    offset of the payload, payload length [bytes]), or None while ``buf`` does not hold the
    whole header. A length above ``max_bytes`` raises WebsocketClosed (1009) before anything
    is allocated for it."""
    arr = np.frombuffer(bytes(buf), np.uint8)
    status, opcode, start, length = frame_header(arr, pos, len(arr), max_bytes)
    if status == HEADER_INCOMPLETE:
        return None
    if status == HEADER_TOO_LONG:
        raise _too_long(length, max_bytes)
    return opcode, start - 4 if buf[pos + 1] & 0x80 else -1, start, length


def read_frame(
    read_exactly: Callable[[int], bytes | bytearray], max_bytes: int = MAX_MESSAGE_BYTES
) -> tuple[int, bytearray]:
    """One frame as ``(opcode, payload)`` (unmasked) through ``read_exactly(n)``, which
    blocks until it has ``n`` bytes: python-can-remote's ``WebSocket.read_frame``, refusing
    a frame longer than ``max_bytes`` before reading or allocating it (1009)."""
    head = bytearray(read_exactly(2))
    head += read_exactly(header_size(head[1]) - 2)
    header = parse_header(head, 0, max_bytes)
    assert header is not None  # the whole header was read
    opcode, mask_at, start, length = header
    data = read_exactly(length)
    return opcode, bytearray(unmask(data, head[mask_at:start]) if mask_at >= 0 else data)


def encode_frame(opcode: int, payload: bytes, mask: bytes | None = None) -> bytes:
    """A final frame of ``opcode`` carrying ``payload``, masked with the 4-byte ``mask`` if
    given (a client must mask, a server must not)."""
    n = len(payload)
    flag = 0x80 if mask is not None else 0
    if n < 126:
        head = bytes([0x80 | opcode, flag | n])
    elif n < 1 << 16:
        head = bytes([0x80 | opcode, flag | 126]) + struct.pack(">H", n)
    else:
        head = bytes([0x80 | opcode, flag | 127]) + struct.pack(">Q", n)
    if mask is None:
        return head + payload
    return head + mask + unmask(payload, mask)


class FrameReader:
    """Websocket frames from ``sock``, read in chunks: each read is one ``recv_into`` a
    fixed buffer, and the complete frames it finished are cut out by one compiled pass
    (:func:`scan_frames`, a few ns per frame where parsing each in Python took microseconds).
    A frame header announcing more than ``max_bytes`` closes the connection (1009) before
    anything is allocated; the buffer holds at most one partial frame and one chunk.

    :meth:`read_heads` gives the frames as rows of (opcode, offset, length) into
    :attr:`buf`, valid until the next read (the server's reader takes what it needs from
    there); :meth:`read` gives them as ``(opcode, payload)``.
    """

    def __init__(self, sock: socket.socket, max_bytes: int = MAX_MESSAGE_BYTES) -> None:
        self.sock = sock
        self.max_bytes = max_bytes
        self.buf = np.zeros(max_bytes + MAX_HEADER + READ_CHUNK, np.uint8)
        self._view = memoryview(self.buf)  # type: ignore[arg-type]
        self._heads = np.zeros((READ_CHUNK // 2 + 1, 3), np.int64)  # a frame is >= 2 bytes
        self._n = 0  # bytes in buf
        self._used = 0  # of them, consumed by the last read

    def read_heads(self) -> np.ndarray:
        """One ``recv``: the rows (opcode, payload offset, payload length) of the frames it
        completed, into :attr:`buf`. WebsocketClosed when the peer closed the socket (1006)
        or announced a frame above ``max_bytes`` (1009)."""
        rest = self._n - self._used
        if self._used:
            self.buf[:rest] = self.buf[self._used : self._n]
        got = self.sock.recv_into(self._view[rest:], READ_CHUNK)
        if not got:
            raise WebsocketClosed(1006, "Socket closed unexpectedly")
        self._n = n = rest + got
        k, used, too_long = scan_frames(self.buf, n, self.max_bytes, self._heads)
        self._used = used
        if too_long:
            raise _too_long(too_long, self.max_bytes)
        return self._heads[:k]

    @property
    def partial(self) -> int:
        """[bytes] of a frame not complete yet, held for the next read."""
        return self._n - self._used

    def read(self) -> list[tuple[int, bytes]]:
        """One ``recv``: the frames it completed, as ``(opcode, payload)``."""
        buf = self.buf
        return [(int(op), buf[s : s + n].tobytes()) for op, s, n in self.read_heads().tolist()]


def client_handshake(
    url: str, subprotocol: str = "can.binary+json.v1", timeout: float = 10.0
) -> socket.socket:
    """A raw websocket connection to the served bus at ``url`` (``ws://host:port/path``),
    upgraded with ``subprotocol`` and nothing sent after: for hand-written clients (a flood
    as one ``sendall``, forged frames). ``ConnectionError`` if the server does not upgrade."""
    where, _, path = url[len("ws://") :].partition("/")
    host, _, port = where.rpartition(":")
    s = socket.create_connection((host, int(port)), timeout=timeout)
    s.sendall(
        f"GET /{path} HTTP/1.1\r\nHost: {where}\r\n".encode()
        + b"Upgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
        + f"Sec-WebSocket-Protocol: {subprotocol}\r\n\r\n".encode()
    )
    reply = b""
    while b"\r\n\r\n" not in reply:
        chunk = s.recv(4096)
        if not chunk:
            s.close()
            raise ConnectionError(f"{url}: closed during the websocket handshake")
        reply += chunk
    status = reply.split(b"\r\n", 1)[0]
    if b" 101 " not in status + b" ":
        s.close()
        raise ConnectionError(f"{url}: not upgraded ({status.decode(errors='replace')})")
    return s
