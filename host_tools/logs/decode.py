# over ~450 lines: the layout tables, the frame and array decoders and the record bindings are the one decoder the module doc describes
"""The host's one decoder of SandBot frames, built from the DBC's layout tables.

Every signal of every message (``firmware.dbc``, read with cantools) becomes one row of a
table: its place (start bit, length, signedness), its scaling and its multiplexer values.
The same rows decode one frame (:func:`parse`, the entry point: a frame into its record of
:mod:`host_tools.logs.messages`, for the client, the monitor and ``status``) and many frames
at once (:meth:`ArrayDecoder.decode`: numpy columns, for the log reader
:mod:`host_tools.logs.telemetry`). Both give exactly what cantools'
``Message.decode(data, decode_choices=False, scaling=True)`` gives (tests/test_frame_arrays.py
checks it on random payloads of every message):

* a frame shorter than its message is not decoded, bytes past the message's length are
  ignored; a multiplexer value the DBC does not list is not decoded;
* raw values are sign-extended where the signal is signed; identity and integer scaling stay
  integers, any other scaling is ``raw * scale + offset`` in float64, in that order.

The payload bit layout (little-endian "Intel" signals, the only kind in our DBC)::

    payload = data[0] | data[1] << 8 | ... | data[7] << 56        (bytes past 8: none)
    raw     = (payload >> start) & (2**length - 1)                 (start: the signal's LSB)

Big-endian and floating-point signals, and multiplexers inside multiplexed parts, raise
:class:`NotImplementedError` when a decoder is built, never a wrong value.

A board's message decodes into its record: each signal under its field name by the one rule
(:func:`host_tools.logs.messages.field_name`: ``LegAngle3`` -> ``leg_angle``) and converted
to the field's type (an enumeration's value outside it: no record); a field made of several
signals is folded here (``Status.faults`` from the Fault* flags, ...). The bindings are built
at import, and fail there unless every record's fields are exactly its message's signals: a
signal added to the DBC without its field is an error, never a value silently dropped.
Frames the host sends decode into :class:`~host_tools.logs.messages.Command`, by DBC name.
"""

from __future__ import annotations

import dataclasses
import enum
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import can
import cantools
import numpy as np
from cantools.database.conversion import (
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)
from numpy.typing import NDArray

from firmware.dbc import database, msg_type_of, node_of
from firmware.states import Fault
from host_tools.logs.messages import (
    BOARD_RECORDS,
    COMM_LABELS,
    LIMITS_LABELS,
    PAGES,
    PD_LABELS,
    Ack,
    AdaptSequences,
    Command,
    ConfigPage,
    DeviceInfo,
    GaitStatus,
    LoadSample,
    Record,
    Sequences,
    Status,
    fault_flag,
    field_name,
    field_names,
    page_values,
    snake_case,
)

DB = database()
#: message type of every message (ESTOP_ALL shares type 0 with ESTOP)
MSG_TYPE: dict[str, int] = {m.name: msg_type_of(m.frame_id) for m in DB.messages}
#: node-addressed standard-id messages by type (ESTOP_ALL is id 0, BENCH_BODY a 29-bit id)
BY_TYPE: dict[int, cantools.database.can.Message] = {
    msg_type_of(m.frame_id): m
    for m in DB.messages
    if m.name != "ESTOP_ALL" and not m.is_extended_frame
}


# ---------------------------------------------------------------------------------------------
# Layout tables and decoding
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Field:
    name: str  # the output name (the DBC's signal name, or as renamed)
    start: int  # LSB position in the little-endian payload
    length: int  # [bits]
    signed: bool
    integer: bool  # scaled values stay integers (identity or integer scaling)
    scale: int | float
    offset: int | float
    mux_ids: tuple[int, ...] | None  # multiplexer values that select it (None: always)


def _field(signal: cantools.database.can.Signal, name: str) -> _Field:
    if signal.byte_order != "little_endian" or signal.is_float:
        raise NotImplementedError(
            f"signal {signal.name!r}: only little-endian integer signals are decoded "
            f"(got {signal.byte_order}{', float' if signal.is_float else ''})"
        )
    if signal.length > 63:
        raise NotImplementedError(f"signal {signal.name!r}: {signal.length} bits (at most 63)")
    conv = signal.conversion
    if isinstance(conv, NamedSignalConversion):  # decode_choices=False: its numeric conversion
        conv = conv._conversion
    scale: int | float
    offset: int | float
    if isinstance(conv, IdentityConversion):
        integer, scale, offset = True, 1, 0
    elif isinstance(conv, LinearIntegerConversion):
        integer, scale, offset = True, conv.scale, conv.offset
    elif isinstance(conv, LinearConversion):
        integer, scale, offset = False, conv.scale, conv.offset
    else:
        raise NotImplementedError(f"signal {signal.name!r}: conversion {type(conv).__name__}")
    mux = tuple(signal.multiplexer_ids) if signal.multiplexer_ids else None
    return _Field(name, signal.start, signal.length, signal.is_signed, integer, scale, offset, mux)


@dataclass(frozen=True)
class Decoded:
    """Signals of N frames of one message type (rows as given to :meth:`ArrayDecoder.decode`)."""

    ok: NDArray[np.bool_]  # (N,) the frame decodes (cantools would not raise)
    #: output name -> (N,) values (int64 or float64, as cantools scales the signal); 0 where
    #: the row does not hold the signal
    values: dict[str, NDArray[Any]]
    #: output name -> (N,) the row holds the signal (ok, and its multiplexer value selects it)
    present: dict[str, NDArray[np.bool_]]


class ArrayDecoder:
    """Decodes one message type's frames as cantools decodes them (module doc): one frame
    (:meth:`decode_frame`) or arrays of them (:meth:`decode`).

    ``rename`` maps DBC signal names to output names (several multiplexed signals may share
    one, e.g. ``LegAngle0`` .. ``LegAngle5`` -> ``leg_angle``); others keep their DBC name.
    ``min_length`` [bytes] (default: the message's length) lets a shorter frame of a message
    that grew decode as cantools' ``allow_truncated=True`` does: the signals it holds whole,
    the others absent (GAIT_STATUS: 7 bytes before sandbot-4).
    """

    def __init__(
        self,
        message: cantools.database.can.Message,
        rename: Mapping[str, str] | None = None,
        min_length: int | None = None,
    ) -> None:
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length if min_length is None else min_length  # [bytes]
        self.full_length = message.length  # [bytes]
        rename = rename or {}
        self._fields = [_field(s, rename.get(s.name, s.name)) for s in message.signals]
        muxers = [s for s in message.signals if s.is_multiplexer]
        if len(muxers) > 1 or any(s.is_multiplexer and s.multiplexer_ids for s in muxers):
            raise NotImplementedError(f"message {message.name!r}: nested multiplexing")
        self.multiplexer = self._fields[message.signals.index(muxers[0])] if muxers else None
        ids = sorted({i for f in self._fields if f.mux_ids for i in f.mux_ids})
        self._mux_ids = np.asarray(ids, dtype=np.int64)
        #: the fields each multiplexer value selects (None: a message without multiplexer)
        self._variants = {
            i: [f for f in self._fields if f.mux_ids is None or i in f.mux_ids] for i in ids
        }

    @staticmethod
    def _raw(payload: NDArray[np.uint64], f: _Field) -> NDArray[np.int64]:
        raw = ((payload >> np.uint64(f.start)) & np.uint64((1 << f.length) - 1)).astype(np.int64)
        if f.signed:
            raw = np.where(raw >= 1 << (f.length - 1), raw - (1 << f.length), raw)
        return raw

    def decode_frame(self, data: bytes | bytearray) -> dict[str, int | float] | None:
        """The signals of one frame's ``data`` by output name, None if it does not decode."""
        if len(data) < self.length:
            return None
        have = 8 * min(len(data), self.full_length)  # [bits] of the message the frame holds
        word = int.from_bytes(data[: self.full_length], "little")
        fields = self._fields
        if self.multiplexer is not None:
            m = self.multiplexer
            selected = self._variants.get((word >> m.start) & ((1 << m.length) - 1))
            if selected is None:
                return None
            fields = selected
        out: dict[str, int | float] = {}
        for f in fields:
            if f.start + f.length > have:
                continue  # a short frame of a message that grew: not in it
            raw = (word >> f.start) & ((1 << f.length) - 1)
            if f.signed and raw >> (f.length - 1):
                raw -= 1 << f.length
            if f.integer:
                out[f.name] = raw * f.scale + f.offset if (f.scale, f.offset) != (1, 0) else raw
            else:
                out[f.name] = raw * f.scale + f.offset
        return out

    def decode(self, payload: NDArray[np.uint64], length: NDArray[np.int64]) -> Decoded:
        """Every signal of the frames with ``payload`` and ``length`` (arrays (N,))."""
        ok = length >= self.length
        mux = None
        if self.multiplexer is not None:
            mux = self._raw(payload, self.multiplexer)
            ok &= np.isin(mux, self._mux_ids)
        values: dict[str, NDArray[Any]] = {}
        present: dict[str, NDArray[np.bool_]] = {}
        for f in self._fields:
            raw = self._raw(payload, f)
            v: NDArray[Any]
            if f.integer:
                v = raw * f.scale + f.offset if (f.scale, f.offset) != (1, 0) else raw
            else:
                v = raw.astype(np.float64) * f.scale + f.offset
            here = ok if f.mux_ids is None or mux is None else ok & np.isin(mux, f.mux_ids)
            if f.start + f.length > 8 * self.length:  # absent from a frame that short
                here = here & (8 * np.minimum(length, self.full_length) >= f.start + f.length)
            if f.name in values:  # another multiplexed signal under the same name
                kind = np.result_type(values[f.name], v)
                values[f.name] = np.where(here, v, values[f.name]).astype(kind)
                present[f.name] = present[f.name] | here
            else:
                values[f.name] = np.where(here, v, 0).astype(v.dtype)
                present[f.name] = here
        return Decoded(ok, values, present)


# ---------------------------------------------------------------------------------------------
# Records: every field of a record is its message's signal by the rule, or made of several
# (a fold); checked when the bindings are built, at import
# ---------------------------------------------------------------------------------------------
Values = dict[str, Any]


def _signal_at(msg_type: int, start: int) -> str | None:
    """The DBC name of the signal of message type ``msg_type`` that starts at bit ``start``."""
    message = BY_TYPE.get(msg_type)
    if message is None:
        return None
    return next((s.name for s in message.signals if s.start == start), None)


def _fold_ack(v: Values, page: str | None) -> Values:
    start, valid = v.pop("signal_start"), v.pop("signal_valid")
    v["signal"] = _signal_at(int(v["msg_type"]), int(start)) if valid else None
    return v


#: STATUS's Fault* flags: (field, its bit), in DBC order
_FAULT_FIELDS = tuple(
    (f, int(fault_flag(f))) for f in field_names(DB.get_message_by_name("STATUS")).values()
    if f.startswith("fault_")
)  # fmt: skip


def _fold_status(v: Values, page: str | None) -> Values:
    bits = 0
    for name, flag in _FAULT_FIELDS:
        if v.pop(name):
            bits |= flag
    v["faults"] = Fault(bits)
    return v


def _fold_device(v: Values, page: str | None) -> Values:
    parts = [k for k in v if k.startswith("firmware_")]  # major, minor, patch: DBC order
    v["firmware_version"] = tuple(int(v.pop(k)) for k in parts)
    return v


def _sequenced(page: str) -> tuple[tuple[str, int], ...]:
    """(x, msg_type) of every counter BOARD_INFO ``page`` reports as SeqX and SeqValidX: the
    command whose counter signal is XSeq."""
    counters = {
        s.name.removesuffix("Seq"): MSG_TYPE[m.name]
        for m in DB.messages
        if m.senders == ["HOST"]
        for s in m.signals
        if s.name.endswith("Seq")
    }
    info = DB.get_message_by_name("BOARD_INFO")
    ids = [PAGES[page]]
    xs = [s.name.removeprefix("Seq") for s in info.signals if s.multiplexer_ids == ids
          and s.name.startswith("Seq") and not s.name.startswith("SeqValid")]  # fmt: skip
    return tuple((snake_case(x), counters[x]) for x in xs)


#: BOARD_INFO page -> the counters it reports ((x, msg_type): SeqX, SeqValidX)
_SEQUENCED = {page: _sequenced(page) for page in ("SEQUENCES", "ADAPT")}
#: the BOARD_INFO page that reports each sequenced command type's counter
COUNTER_PAGE: dict[int, str] = {t: page for page, xs in _SEQUENCED.items() for _, t in xs}


def _fold_sequences(v: Values, page: str | None) -> Values:
    last: dict[int, int | None] = {}
    for x, msg_type in _SEQUENCED[str(page)]:
        seq, valid = v.pop(f"seq_{x}"), v.pop(f"seq_valid_{x}")
        last[msg_type] = int(seq) if valid else None
    v["last"] = last
    return v


def _fold_gait(v: Values, page: str | None) -> Values:
    v.setdefault("changes", None)  # a sandbot-3 frame (7 bytes): no GaitChanges
    return v


#: LOAD_TELEM's per-leg fields: torque_<k>, phase_<k> (k the leg)
_PER_LEG = ("torque", "phase")


def _fold_load(v: Values, page: str | None) -> Values:
    legs = sorted(int(k.removeprefix("torque_")) for k in v if k.startswith("torque_"))
    out: Values = {"tick_lo": v["tick_lo"], "legs": tuple(legs)}
    for name in _PER_LEG:
        kind = float if name == "torque" else int
        out[name] = tuple(kind(v[f"{name}_{k}"]) for k in legs)
    return out


#: the record field of each CONFIG command signal -> its host name: page CONFIG_X's CfgY
#: echoes CONFIG_X's Y (CfgStallError: stall_error -> stall_error_rad)
_ECHOED = {
    field_name(s): labels[s.name]
    for name, labels in (("CONFIG_PD", PD_LABELS), ("CONFIG_LIMITS", LIMITS_LABELS),
                         ("CONFIG_COMM", COMM_LABELS))
    for s in DB.get_message_by_name(name).signals
    if s.name in labels
}  # fmt: skip


def _fold_config(v: Values, page: str | None) -> Values:
    return {"page": page, "values": {_ECHOED[k]: x for k, x in v.items()}}


_FOLDS: dict[type, Callable[[Values, str | None], Values]] = {
    Ack: _fold_ack,
    Status: _fold_status,
    GaitStatus: _fold_gait,
    LoadSample: _fold_load,
    DeviceInfo: _fold_device,
    Sequences: _fold_sequences,
    AdaptSequences: _fold_sequences,
    ConfigPage: _fold_config,
}


def _same(x: Any) -> Any:
    return x


def _int_or_none(x: Any) -> int | None:
    return None if x is None else int(x)


def _converter(hint: Any) -> Callable[[Any], Any]:
    """How a decoded number becomes a field of type ``hint`` (an enumeration raises
    ValueError for a value it does not have: the frame is not decoded)."""
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return hint
    if hint in (bool, int, float):
        return typing.cast(Callable[[Any], Any], hint)
    if hint == int | None:
        return _int_or_none
    raise TypeError(f"no conversion of a signal to {hint}")


@dataclass(frozen=True)
class _Binding:
    """How the decoded signals of one message (one page of a multiplexed one) become ``cls``."""

    cls: Callable[..., Record]
    convert: tuple[tuple[str, Callable[[Any], Any]], ...]  # field -> from its value
    fold: Callable[[Values, str | None], Values] | None
    page: str | None  # BOARD_INFO's page (its multiplexer, then dropped)
    drop: str | None

    def build(self, node: int, v: Values) -> Record | None:
        if self.drop is not None:
            del v[self.drop]
        if self.fold is not None:
            v = self.fold(v, self.page)
        try:
            return self.cls(node, **{name: conv(v[name]) for name, conv in self.convert})
        except ValueError:  # a State or ResultCode the firmware does not have
            return None


def _bind(cls: type[Any]) -> dict[int | None, _Binding]:
    """The bindings of record ``cls`` (by multiplexer value for a page record): TypeError
    unless its fields are exactly its message's signals by the rule and its fold."""
    message = DB.get_message_by_name(cls.MESSAGE)
    names = field_names(message)
    hints = typing.get_type_hints(cls)
    host = getattr(cls, "HOST_FIELDS", ())
    bus = [f.name for f in dataclasses.fields(cls) if f.name != "node_id" and f.name not in host]
    fold = _FOLDS.get(cls)
    muxer = next((names[s.name] for s in message.signals if s.is_multiplexer), None)
    out: dict[int | None, _Binding] = {}
    pages = page_values(message.name) if getattr(cls, "PAGES", ()) else {}
    for page in getattr(cls, "PAGES", ()) or (None,):
        mux = None if page is None else pages[page]
        signals = {names[s.name] for s in message.signals
                   if mux is None or mux in (s.multiplexer_ids or ())}  # fmt: skip
        zeros = dict.fromkeys(signals, 0)
        made = set(zeros if fold is None else fold(zeros, page))
        if made != set(bus):
            raise TypeError(
                f"{cls.__name__}'s fields {sorted(bus)} are not {message.name}'s signals by "
                f"the rule and its fold: {sorted(made)}"
            )
        convert = tuple((n, _converter(hints[n]) if n in signals else _same) for n in bus)
        out[mux] = _Binding(cls, convert, fold, page, None if page is None else muxer)
    return out


@dataclass(frozen=True)
class _Target:
    """One message: its decoder, and the bindings of its record(s) (none: a Command)."""

    message: cantools.database.can.Message
    decoder: ArrayDecoder
    bindings: dict[int | None, _Binding]
    muxer: str | None  # the field whose value picks the binding (BOARD_INFO's page)

    def record(self, node: int, data: bytes | bytearray) -> Record | None:
        v = self.decoder.decode_frame(data)
        if v is None:
            return None
        if not self.bindings:
            return Command(node, self.message.name, v)
        page = None if self.muxer is None else int(v[self.muxer])
        return self.bindings[page].build(node, v)


def min_length(message: str) -> int | None:
    """[bytes] the shortest frame of ``message`` its record decodes (None: its length):
    a message that grew keeps reading the frames of logs recorded before."""
    for cls in BOARD_RECORDS:
        if cls.MESSAGE == message and hasattr(cls, "MIN_LENGTH"):
            return int(cls.MIN_LENGTH)
    return None


def _targets() -> dict[str, _Target]:
    bindings: dict[str, dict[int | None, _Binding]] = {}
    for cls in BOARD_RECORDS:
        bindings.setdefault(cls.MESSAGE, {}).update(_bind(cls))
    out = {}
    for m in DB.messages:
        bound = bindings.get(m.name, {})
        decoder = ArrayDecoder(m, field_names(m) if bound else None, min_length(m.name))
        paged = bool(bound) and None not in bound
        muxer = decoder.multiplexer.name if paged and decoder.multiplexer is not None else None
        out[m.name] = _Target(m, decoder, bound, muxer)
    return out


_TARGETS = _targets()
_ESTOP_ALL = _TARGETS["ESTOP_ALL"]
_STANDARD = {t: _TARGETS[m.name] for t, m in BY_TYPE.items()}
_EXTENDED = {msg_type_of(m.frame_id): _TARGETS[m.name] for m in DB.messages if m.is_extended_frame}


def parse(msg: can.Message) -> Record | None:
    """The record of ``msg`` (:mod:`host_tools.logs.messages`); None if it is not a
    well-formed SandBot frame (an error, remote or FD frame, an id the DBC does not define,
    a short frame, a multiplexer or enumeration value outside the DBC's)."""
    if msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
        return None
    can_id = msg.arbitration_id
    if msg.is_extended_id:
        target = _EXTENDED.get(msg_type_of(can_id))
    else:
        target = _ESTOP_ALL if can_id == 0 else _STANDARD.get(msg_type_of(can_id))
    return None if target is None else target.record(node_of(can_id), msg.data)
