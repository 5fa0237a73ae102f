"""CAN frame layouts derived from the DBC (``firmware.dbc``), with integer-only pack and unpack.

The DBC is the one definition of the protocol. This module reads it once at import, the way
a code generator would at build time, and turns every message into an integer table (start
bit, bit length, signedness, raw range, exact scale). At run time the firmware only shifts
and masks Python ints: no float, no cantools call in the control path.

Identifiers: ``firmware.dbc`` (``make_id``, ``split_id``; node 0 is broadcast). All signals are little-endian (Intel): signal bit ``k`` of a frame is bit ``k % 8`` of data
byte ``k // 8``, so the whole payload is one little-endian integer.

CRC: CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, not reflected, xorout 0xFF) over the board's
session nonce (4 bytes, not sent) and data bytes 0..6 of the 8-byte commands, stored in
byte 7.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cantools
import numpy as np

from firmware import DBC_PATH
from firmware.dbc import (
    BROADCAST_NODE,
    MAX_NODE,
    MAX_STD_ID,
    NODE_BITS,
    NODE_MASK,
    database,
    load_database,
    make_id,
    msg_type_of,
    split_id,
)
from firmware.jit import kernel

__all__ = [
    "BROADCAST_NODE",
    "DBC_PATH",
    "MAX_NODE",
    "MAX_STD_ID",
    "NODE_BITS",
    "NODE_MASK",
    "make_id",
    "msg_type_of",
    "split_id",
]


# ---------------------------------------------------------------------------------------------
# CRC-8/SAE-J1850
# ---------------------------------------------------------------------------------------------
CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table()


def crc8(data: bytes | bytearray) -> int:
    """CRC-8/SAE-J1850 of ``data`` (check value for b"123456789" is 0x4B)."""
    crc = CRC8_INIT
    for byte in data:
        crc = _CRC8_TABLE[crc ^ byte]
    return crc ^ CRC8_XOROUT


CRC_BYTE = 7  # the CRC sits in byte 7 of every 8-byte command
SEQ_BYTE = 6  # and the sequence counter in byte 6


# ---------------------------------------------------------------------------------------------
# Layout tables
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SignalLayout:
    """One signal as integers: raw bits ``start .. start+length-1`` of the payload.

    ``scale`` is the exact size of one raw LSB in the signal's DBC unit (a decimal fraction
    read from the DBC text); ``raw_min``/``raw_max`` are the DBC's minimum and maximum in raw
    LSBs, rounded inward.
    """

    name: str
    start: int
    length: int
    signed: bool
    scale: Fraction
    raw_min: int
    raw_max: int
    unit: str

    mask: int  # (1 << length) - 1
    bits_min: int  # smallest raw value the bit field can carry
    bits_max: int  # largest raw value the bit field can carry
    mux: int | None = None  # the multiplexer value the signal is sent with (None: always)


@dataclass(frozen=True)
class MessageLayout:
    """One message: its type (``msg_type_of(id)``), DLC, signals in DBC order, cycle time
    [ms], sender (``HOST`` or ``SANDBOT``) and multiplexer signal (None if not multiplexed)."""

    name: str
    frame_id: int  # as written in the DBC (node 1, or node 0 for ESTOP_ALL)
    msg_type: int
    dlc: int
    signals: tuple[SignalLayout, ...]
    cycle_time_ms: int | None
    sender: str = ""
    multiplexer: str | None = None

    def variant(self, mux: int) -> tuple[SignalLayout, ...]:
        """The signals a frame with multiplexer value ``mux`` carries (multiplexer first)."""
        return tuple(s for s in self.signals if s.mux is None or s.mux == mux)

    def mux_values(self) -> tuple[int, ...]:
        """The multiplexer values the DBC defines (empty if not multiplexed)."""
        return tuple(sorted({s.mux for s in self.signals if s.mux is not None}))

    def index(self, signal_name: str) -> int:
        """Position of ``signal_name`` in ``signals`` (and in pack/unpack tuples)."""
        for i, sig in enumerate(self.signals):
            if sig.name == signal_name:
                return i
        raise KeyError(f"{self.name} has no signal {signal_name!r}")

    def signal(self, signal_name: str) -> SignalLayout:
        return self.signals[self.index(signal_name)]

    @property
    def has_crc(self) -> bool:
        return self.dlc == 8 and any(
            s.start == 8 * CRC_BYTE and s.length == 8 and s.unit == "crc8" for s in self.signals
        )

    def frame_id_for(self, node_id: int) -> int:
        """Arbitration id of this message for ``node_id``."""
        return make_id(self.msg_type, node_id)


def _exact(value: float) -> Fraction:
    # The DBC text is decimal; repr() of the parsed float gives the shortest decimal back.
    return Fraction(repr(float(value)))


def _raw_bound(limit: float | None, scale: Fraction, inward_up: bool, default: int) -> int:
    if limit is None:
        return default
    q = _exact(limit) / scale
    nearest = round(q)
    if abs(q - nearest) < Fraction(1, 10**6):
        return int(nearest)
    return math.ceil(q) if inward_up else math.floor(q)


def _layout_of(message: cantools.database.Message) -> MessageLayout:
    signals = []
    multiplexer = None
    for sig in message.signals:
        if sig.is_multiplexer:
            multiplexer = sig.name
        ids = sig.multiplexer_ids or []
        if len(ids) > 1 or (ids and sig.multiplexer_signal != multiplexer):
            raise ValueError(f"{message.name}.{sig.name}: one value of the message's multiplexer")
        if sig.byte_order != "little_endian" or sig.is_float:
            raise ValueError(f"{message.name}.{sig.name}: only little-endian integers are used")
        if sig.offset != 0:
            raise ValueError(f"{message.name}.{sig.name}: offsets are not used in this protocol")
        scale = _exact(sig.scale)
        bits_min = -(1 << (sig.length - 1)) if sig.is_signed else 0
        bits_max = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
        raw_min = max(bits_min, _raw_bound(sig.minimum, scale, True, bits_min))
        raw_max = min(bits_max, _raw_bound(sig.maximum, scale, False, bits_max))
        signals.append(
            SignalLayout(
                name=sig.name,
                start=sig.start,
                length=sig.length,
                signed=sig.is_signed,
                scale=scale,
                raw_min=raw_min,
                raw_max=raw_max,
                unit=sig.unit or "",
                mask=(1 << sig.length) - 1,
                bits_min=bits_min,
                bits_max=bits_max,
                mux=ids[0] if ids else None,
            )
        )
    return MessageLayout(
        name=message.name,
        frame_id=message.frame_id,
        msg_type=msg_type_of(message.frame_id),
        dlc=message.length,
        signals=tuple(signals),
        cycle_time_ms=message.cycle_time,
        sender=message.senders[0] if message.senders else "",
        multiplexer=multiplexer,
    )


def load_layouts(path: Path = DBC_PATH) -> dict[str, MessageLayout]:
    """Integer layout tables of every message in the DBC at ``path``, by message name."""
    db = database() if Path(path) == DBC_PATH else load_database(path)  # parsed once
    return {m.name: _layout_of(m) for m in db.messages}


LAYOUTS: dict[str, MessageLayout] = load_layouts()

ESTOP_ALL = LAYOUTS["ESTOP_ALL"]
ESTOP = LAYOUTS["ESTOP"]
MODE_CMD = LAYOUTS["MODE_CMD"]
GAIT_CMD = LAYOUTS["GAIT_CMD"]
CONFIG_PD = LAYOUTS["CONFIG_PD"]
CONFIG_LIMITS = LAYOUTS["CONFIG_LIMITS"]
CONFIG_COMM = LAYOUTS["CONFIG_COMM"]
HOST_HEARTBEAT = LAYOUTS["HOST_HEARTBEAT"]
CMD_ACK = LAYOUTS["CMD_ACK"]
STATUS = LAYOUTS["STATUS"]
STATUS_COUNTERS = LAYOUTS["STATUS_COUNTERS"]
GAIT_STATUS = LAYOUTS["GAIT_STATUS"]
CLOCK_TELEM = LAYOUTS["CLOCK_TELEM"]
MOTOR_TELEM = LAYOUTS["MOTOR_TELEM"]
BOARD_QUERY = LAYOUTS["BOARD_QUERY"]
BOARD_INFO = LAYOUTS["BOARD_INFO"]
ADAPT_CMD, LOAD_TELEM = LAYOUTS["ADAPT_CMD"], LAYOUTS["LOAD_TELEM"]  # sandbot-4

#: node-addressed messages by msg_type (ESTOP_ALL shares type 0 with ESTOP)
BY_TYPE: dict[int, MessageLayout] = {m.msg_type: m for m in LAYOUTS.values() if m is not ESTOP_ALL}
#: message types the host sends and the board sends (the DBC's transmitter of each message)
COMMAND_TYPES = frozenset(t for t, m in BY_TYPE.items() if m.sender == "HOST")
BOARD_TYPES = frozenset(t for t, m in BY_TYPE.items() if m.sender == "SANDBOT")
#: the commands with a sequence counter and a CRC (bytes 6 and 7)
SEQUENCED_TYPES = frozenset(t for t in COMMAND_TYPES if BY_TYPE[t].has_crc)


# ---------------------------------------------------------------------------------------------
# Integer pack / unpack
# ---------------------------------------------------------------------------------------------
@kernel
def pack_payload(
    start: np.ndarray, length: np.ndarray, raws: np.ndarray, dlc: int, out: np.ndarray
) -> None:
    """Little-endian payload into ``out`` (8,): raw ``raws[j]`` in bits ``start[j]`` ..
    ``start[j] + length[j] - 1`` (rows of length 0 carry nothing); bytes past ``dlc`` are 0.
    The one packer: :func:`pack` and the firmware's TX kernels (``firmware.can_tx``) use it."""
    word = 0
    for j in range(start.shape[0]):
        word |= (raws[j] & ((1 << length[j]) - 1)) << start[j]
    for b in range(8):
        out[b] = (word >> (8 * b)) & 0xFF if b < dlc else 0


def pack(layout: MessageLayout, raws: tuple[int, ...] | list[int]) -> bytes:
    """Payload bytes for raw signal values given in ``layout.signals`` order.

    Each raw value must fit its bit field (``bits_min..bits_max``); a value that does not is
    a programming error (``OverflowError``), never silently wrapped. Unused bits are 0.
    """
    for sig, raw in zip(layout.signals, raws, strict=True):
        if raw < sig.bits_min or raw > sig.bits_max:
            raise OverflowError(
                f"{layout.name}.{sig.name}: raw {raw} outside [{sig.bits_min}, {sig.bits_max}]"
            )
    out = np.zeros(8, np.int64)
    start, length = _field_arrays(layout)
    pack_payload(start, length, np.array(raws, np.int64), layout.dlc, out)
    return bytes(out[: layout.dlc].astype(np.uint8))


#: id(layout) -> (layout, start, length): built once per layout (the arrays cost more than
#: the packing; the board packs one CMD_ACK per command)
_FIELDS: dict[int, tuple[MessageLayout, np.ndarray, np.ndarray]] = {}


def _field_arrays(layout: MessageLayout) -> tuple[np.ndarray, np.ndarray]:
    got = _FIELDS.get(id(layout))
    if got is None or got[0] is not layout:
        got = (
            layout,
            np.array([sig.start for sig in layout.signals], np.int64),
            np.array([sig.length for sig in layout.signals], np.int64),
        )
        _FIELDS[id(layout)] = got
    return got[1], got[2]


def unpack(layout: MessageLayout, data: bytes | bytearray) -> tuple[int, ...]:
    """Raw signal values (``layout.signals`` order) of a payload of at least ``layout.dlc`` bytes."""
    word = int.from_bytes(data[: layout.dlc], "little")
    out = []
    for sig in layout.signals:
        raw = (word >> sig.start) & sig.mask
        if sig.signed and raw >> (sig.length - 1):
            raw -= 1 << sig.length
        out.append(raw)
    return tuple(out)


def _variant_of(layout: MessageLayout, names: set[str]) -> tuple[SignalLayout, ...]:
    """The signals of the one variant of ``layout`` that holds every signal in ``names``."""
    known = {sig.name for sig in layout.signals}
    if names - known:
        raise KeyError(f"{layout.name} has no signals {sorted(names - known)}")
    if layout.multiplexer is None:
        return layout.signals
    muxes = {m for m in (layout.signal(n).mux for n in names) if m is not None}
    if len(muxes) > 1:
        raise ValueError(f"{layout.name}: signals of several multiplexer values {sorted(muxes)}")
    return layout.variant(muxes.pop() if muxes else 0)


def pack_named(layout: MessageLayout, raws: dict[str, int]) -> bytes:
    """Like :func:`pack`, with raw values by signal name (signals not named are 0). For a
    multiplexed message the named signals pick the variant, and the multiplexer is set."""
    key = (id(layout), frozenset(raws))
    got = _VARIANTS.get(key)
    if got is None or got[0] is not layout:
        signals = _variant_of(layout, set(raws))
        mux = None
        if layout.multiplexer is not None:
            mux = next((s.mux for s in signals if s.mux is not None), 0)
        got = (layout, dataclasses.replace(layout, signals=signals), mux)
        _VARIANTS[key] = got
    _, sub, mux = got
    values = dict(raws)
    if mux is not None:
        assert layout.multiplexer is not None
        values[layout.multiplexer] = mux
    return pack(sub, [values.get(sig.name, 0) for sig in sub.signals])


#: (id(layout), signal names) -> (layout, the variant's layout, multiplexer value): the
#: variant and its layout are the same every time for the same names
_VARIANTS: dict[tuple[int, frozenset[str]], tuple[MessageLayout, MessageLayout, int | None]] = {}


def unpack_named(layout: MessageLayout, data: bytes | bytearray) -> dict[str, int]:
    """Raw values by signal name of a payload; for a multiplexed message only the signals of
    the frame's multiplexer value (the multiplexer included)."""
    values = dict(zip((s.name for s in layout.signals), unpack(layout, data), strict=True))
    if layout.multiplexer is None:
        return values
    mux = values[layout.multiplexer]
    return {s.name: values[s.name] for s in layout.variant(mux)}


def command_crc(session: int, data: bytes | bytearray) -> int:
    """A command's CRC: CRC-8/SAE-J1850 over the session nonce (4 bytes, little-endian, not
    sent: AUTOSAR E2E's way with a Data ID) followed by data bytes 0..6."""
    return crc8(session.to_bytes(4, "little") + bytes(data[:CRC_BYTE]))


def pack_command(
    layout: MessageLayout, raws: tuple[int, ...] | list[int], session: int = 0
) -> bytes:
    """Like :func:`pack`, then write the command CRC for ``session`` into byte 7 (the CRC raw
    is ignored)."""
    data = bytearray(pack(layout, raws))
    data[CRC_BYTE] = command_crc(session, data)
    return bytes(data)


def out_of_range(layout: MessageLayout, raws: tuple[int, ...]) -> str | None:
    """Name of the first signal whose raw value is outside the DBC's [minimum, maximum]."""
    for sig, raw in zip(layout.signals, raws, strict=True):
        if raw < sig.raw_min or raw > sig.raw_max:
            return sig.name
    return None


# ---------------------------------------------------------------------------------------------
# Fixed-point <-> raw conversion, derived from the DBC scales
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IntMap:
    """``raw = fit((x * mul + rnd) >> shift)``: an integer map from a firmware fixed-point
    value to a signal's raw LSBs. ``rnd`` is half an output LSB (round half up) or 0 (floor);
    ``fit`` saturates to the signal's DBC range, or wraps to its bit field when ``wrap``.

    Built once (at import or configuration time) from the exact ratio of the source LSB to
    the signal's LSB; applying it is integer only.
    """

    mul: int
    shift: int
    rnd: int
    lo: int
    hi: int
    wrap: bool

    def __call__(self, x: int) -> int:
        return int(apply_int_map(x, self.mul, self.shift, self.rnd, self.lo, self.hi, self.wrap))


@kernel
def apply_int_map(x: int, mul: int, shift: int, rnd: int, lo: int, hi: int, wrap: bool) -> int:
    """``IntMap``'s map on an int64 ``x`` (the kernels call it with the map's fields)."""
    raw = (x * mul + rnd) >> shift
    if wrap:
        return (raw - lo) % (hi - lo + 1) + lo
    return lo if raw < lo else hi if raw > hi else raw


def int_map(
    sig: SignalLayout,
    src_lsb: float | Fraction,
    *,
    wrap: bool = False,
    floor: bool = False,
    shift: int = 24,
) -> IntMap:
    """:class:`IntMap` from a source LSB (in ``sig``'s unit) to ``sig``'s raw LSB.

    Exact integer or power-of-two ratios stay exact; any other ratio is approximated by a
    ``shift``-bit multiplier. ``wrap`` wraps into the whole bit field (angles, phases);
    otherwise the result saturates to the DBC's [minimum, maximum].
    """
    ratio = Fraction(src_lsb) / sig.scale
    lo, hi = (sig.bits_min, sig.bits_max) if wrap else (sig.raw_min, sig.raw_max)
    if ratio.denominator == 1 and ratio.numerator > 0:
        return IntMap(int(ratio), 0, 0, lo, hi, wrap)
    if ratio.numerator == 1 and ratio.denominator & (ratio.denominator - 1) == 0:
        mul, sh = 1, ratio.denominator.bit_length() - 1
    else:
        mul, sh = round(ratio * (1 << shift)), shift
    return IntMap(mul, sh, 0 if floor else 1 << (sh - 1), lo, hi, wrap)


def exact_lsb(sig: SignalLayout, expected: Fraction) -> None:
    """Raise at import if the DBC's scale of ``sig`` is not ``expected`` (a codegen-time check)."""
    if sig.scale != expected:
        raise ValueError(f"DBC: {sig.name} scale {sig.scale} but the firmware expects {expected}")
