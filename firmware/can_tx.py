"""The firmware's CAN transmit path as kernels: the bounded TX queue, its TX-complete handler,
and the cyclic STATUS and telemetry frames, packed from the DBC's integer layout tables.

Per robot (the emulated board's CAN stack and controller), after every control tick:

``can_after_tick``: queue STATUS, STATUS_COUNTERS and GAIT_STATUS every 100 ms of firmware
ticks, CLOCK_TELEM and MOTOR_TELEM at the configured telemetry rate (each motor staggered
by a sixth of the period), LOAD_TELEM's two leg pages at the same rate (a quarter and three
quarters into the period) and its stroke page once for every leg whose stroke count
changed since the last one it published (``stroke_seen``).

Whenever a mailbox of the controller is empty, ``tx_refill`` (the TX-complete handler) loads
the queued frame with the lowest identifier into it (FIFO within an identifier); the wire's
arbitration among the mailboxes is the peripheral's (``firmware.board.can_controller``), and
the harness calls the two in turn (``emulator.ticks.bus_transmit``).

The state is records (``firmware.memory``): :func:`tx_state_fields` (one per robot: the
queue, the schedule and the controller's mailbox registers) and the layout tables
(:data:`TX_LAYOUT_FIELDS`, :data:`INT_MAP_FIELDS`, one record per message / map).

Queue rules (``firmware.tx_queue.TxQueue``'s): ``depth`` slots; telemetry is evicted, oldest first, to
make room for an acknowledgement or a status frame and counted in ``dropped``; a status
frame replaces a queued one of the same id; ``room_for_ack`` keeps ``reserve`` slots that
acknowledgements cannot take, so status always fits.
"""

from __future__ import annotations

import numpy as np

from firmware import codec as P
from firmware.board.can_controller import MAILBOX_FIELDS, N_MAILBOXES
from firmware.clock import N_LEGS
from firmware.core import FirmwareConsts, FirmwareState
from firmware.jit import inlined, kernel
from firmware.memory import Field, Records, allocate

KIND_OTHER, KIND_STATUS, KIND_TELEMETRY = 0, 1, 2
US_PER_S = 1_000_000

# message rows of the layout table: (message, the multiplexer value whose layout the row holds)
M_STATUS, M_COUNTERS, M_GAIT, M_CLOCK, M_MOTOR, M_LOAD, M_STROKE = range(7)
_ROWS = (
    (P.STATUS, 0),
    (P.STATUS_COUNTERS, 0),
    (P.GAIT_STATUS, 0),
    (P.CLOCK_TELEM, 0),
    (P.MOTOR_TELEM, 0),  # every MotorIndex has this layout
    (P.LOAD_TELEM, 0),  # LoadPage 0 and 1 (legs 0-2, 3-5) have this layout
    (P.LOAD_TELEM, 2),  # LoadPage 2: a stroke's result
)
#: signals of the widest message the kernels pack (STATUS)
MAX_SIGNALS = max(len(m.variant(mux)) for m, mux in _ROWS)
# integer maps (firmware fixed point -> signal raw) in this order
X_PWM, X_VEL, X_ANGLE, X_ERR, X_PHASE, X_TORQUE, X_RESIST, X_SCORE = range(8)
#: LOAD_TELEM's leg pages, and the legs each carries
LOAD_PAGES = 2
LEGS_PER_PAGE = N_LEGS // LOAD_PAGES
LOAD_STROKE_PAGE = 2


#: The DBC's layouts of the frames the kernels build: one record per message, in M_* order
#: (``TxLayout``).
TX_LAYOUT_FIELDS: tuple[Field, ...] = (
    ("msg_type", np.int64, ()),  # the message type (identifier bits above the node bits)
    ("dlc", np.int64, ()),  # [bytes] data length
    ("start", np.int64, (MAX_SIGNALS,)),  # [bit] each signal's start bit (DBC order)
    ("length", np.int64, (MAX_SIGNALS,)),  # [bits] each signal's length (0: no such signal)
)
TxLayout = Records  # TX_LAYOUT_FIELDS records

#: The integer maps from the firmware's fixed point to signal raws, one record per map in
#: X_* order (``IntMaps``; firmware.codec.int_map says what each field does).
INT_MAP_FIELDS: tuple[Field, ...] = (
    ("mul", np.int64, ()),  # multiplier
    ("shift", np.int64, ()),  # right shift after the multiplication
    ("rnd", np.int64, ()),  # rounding constant added before the shift
    ("lo", np.int64, ()),  # smallest raw (saturation), unless wrapping
    ("hi", np.int64, ()),  # largest raw (saturation), unless wrapping
    ("wrap", np.bool_, ()),  # wrap to the signal's width instead of saturating
)
IntMaps = Records  # INT_MAP_FIELDS records


def make_layout(maps: tuple[P.IntMap, ...]) -> tuple[np.recarray, np.recarray]:
    """The TX layout table of the DBC (firmware.codec's tables) and the integer maps
    ``maps`` (in X_* order) as a table."""
    lay = allocate(
        TX_LAYOUT_FIELDS,
        len(_ROWS),
        msg_type=[m.msg_type for m, _ in _ROWS],
        dlc=[m.dlc for m, _ in _ROWS],
    )
    for i, (m, mux) in enumerate(_ROWS):
        # a multiplexed message (MOTOR_TELEM on its motor index) has one layout for the
        # values of its multiplexer that share it: the row holds that variant's, the kernel
        # sets the multiplexer
        for j, sig in enumerate(m.variant(mux)):
            lay.start[i, j], lay.length[i, j] = sig.start, sig.length
    table = allocate(
        INT_MAP_FIELDS,
        len(maps),
        **{f: [getattr(x, f) for x in maps] for f, _, _ in INT_MAP_FIELDS},
    )
    return lay, table


def tx_state_fields(depth: int) -> tuple[Field, ...]:
    """The transmit side of one robot, one record per robot (``TxState``): the software TX
    queue of ``depth`` frames, the controller's mailboxes and the telemetry schedule."""
    return (
        # the queue: slot i holds a frame while i < q_len (order in q_order, not in i)
        ("q_id", np.int64, (depth,)),  # frame identifiers
        ("q_order", np.int64, (depth,)),  # push order (the order counter when pushed)
        # telemetry (evicted first when room is needed); a bool held as uint8 (numba reads
        # no arrays of bool inside a record)
        ("q_tel", np.uint8, (depth,)),
        ("q_dlc", np.int64, (depth,)),  # [bytes] data lengths
        ("q_data", np.int64, (depth, 8)),  # payload bytes
        ("q_len", np.int64, ()),  # frames queued
        ("order", np.int64, ()),  # push counter
        ("non_tel", np.int64, ()),  # non-telemetry frames queued
        ("dropped", np.int64, ()),  # telemetry frames dropped (STATUS_COUNTERS.TxDropped)
        ("depth", np.int64, ()),  # [frames] queue depth
        ("reserve", np.int64, ()),  # [frames] slots acknowledgements cannot take (status's)
        # the controller's mailbox registers (the peripheral's fields)
        *MAILBOX_FIELDS,
        # the telemetry schedule
        ("node_id", np.int64, ()),  # the robot's node id (identifier's low bits)
        ("clock_acc", np.int64, ()),  # CLOCK_TELEM rate accumulator [ticks x Hz]
        ("motor_acc", np.int64, (N_LEGS,)),  # MOTOR_TELEM rate accumulators, one per motor
        ("load_acc", np.int64, (LOAD_PAGES,)),  # LOAD_TELEM leg pages' rate accumulators
        ("stroke_seen", np.int64, (N_LEGS,)),  # each leg's stroke_count last published
        ("config_seen", np.int64, ()),  # the firmware's config_gen last scheduled for
        # GAIT_STATUS
        ("gait_key", np.int64, ()),  # the active sequence gait_raws belong to
        ("gait_gen_key", np.int64, ()),  # and the firmware's gait_gen they belong to
        ("gait_raws", np.int64, (4,)),  # GAIT_CMD raws of that gait
        # counters the RX side keeps (STATUS_COUNTERS, BOARD_INFO)
        ("rx_frames", np.int64, ()),  # frames taken from the RX FIFOs
        ("cmd_rejected", np.int64, ()),  # commands not ACCEPTED
        ("rx_overflows", np.int64, ()),  # frames lost to a full RX FIFO
        ("id_conflicts", np.int64, ()),  # frames received with the robot's own outgoing ids
        ("conflict_mark", np.int64, ()),  # id_conflicts at the last STATUS (IdConflict bit)
        # the frame being built
        ("build_raws", np.int64, (MAX_SIGNALS,)),  # signal raws
        ("build_data", np.int64, (8,)),  # payload bytes
    )


TxState = Records  # tx_state_fields(depth) records


def new_tx_state(node_ids: list[int], depth: int, reserve: int = 3) -> np.recarray:
    """TX state of one robot per node id, queues of ``depth`` frames."""
    return allocate(
        tx_state_fields(depth),
        len(node_ids),
        depth=depth,
        reserve=reserve,
        mb_id=-1,
        node_id=node_ids,
        config_seen=-1,
        gait_key=-2,
        gait_gen_key=-1,
    )


# ----- queue ---------------------------------------------------------------------------------
@kernel
def _evict_telemetry(q: TxState, r: int) -> bool:
    oldest = -1
    for i in range(q.q_len[r]):
        if q.q_tel[r, i] and (oldest < 0 or q.q_order[r, i] < q.q_order[r, oldest]):
            oldest = i
    if oldest < 0:
        return False
    _remove(q, r, oldest)
    q.dropped[r] += 1
    return True


@kernel
def _remove(q: TxState, r: int, i: int) -> None:
    last = q.q_len[r] - 1  # the last slot moves into the hole (order lives in q_order)
    q.q_id[r, i] = q.q_id[r, last]
    q.q_order[r, i] = q.q_order[r, last]
    q.q_tel[r, i] = q.q_tel[r, last]
    q.q_dlc[r, i] = q.q_dlc[r, last]
    for b in range(8):
        q.q_data[r, i, b] = q.q_data[r, last, b]
    q.q_len[r] = last


@kernel
def tx_push(q: TxState, r: int, can_id: int, dlc: int, data: np.ndarray, kind: int) -> bool:
    """Queue a frame (``data`` (8,) bytes as ints); False if it (telemetry only) was dropped.
    A non-telemetry frame that finds the queue full of non-telemetry is refused (False); the
    stack never lets that happen (``tx_room_for_ack``)."""
    q.order[r] += 1
    if kind == KIND_STATUS:
        for i in range(q.q_len[r]):  # coalesce with an older status of the same id
            if q.q_id[r, i] == can_id:
                q.q_dlc[r, i] = dlc
                for b in range(8):
                    q.q_data[r, i, b] = data[b]
                return True
    if q.q_len[r] >= q.depth[r] and not _evict_telemetry(q, r):
        if kind == KIND_TELEMETRY:
            q.dropped[r] += 1
        return False
    i = q.q_len[r]
    q.q_id[r, i] = can_id
    q.q_order[r, i] = q.order[r]
    q.q_tel[r, i] = kind == KIND_TELEMETRY
    q.q_dlc[r, i] = dlc
    for b in range(8):
        q.q_data[r, i, b] = data[b]
    q.q_len[r] = i + 1
    if kind != KIND_TELEMETRY:
        q.non_tel[r] += 1
    return True


@kernel
def tx_room_for_ack(q: TxState, r: int) -> bool:
    """One more acknowledgement may be queued without risking a status frame."""
    return q.non_tel[r] < q.depth[r] - q.reserve[r]


@kernel
def tx_take(q: TxState, r: int, data: np.ndarray) -> tuple[int, int]:
    """Remove the queued frame with the lowest id (oldest first): its payload into ``data``
    (8,), returns ``(can_id, dlc)``; ``(-1, 0)`` when the queue is empty."""
    n = q.q_len[r]
    if n == 0:
        return -1, 0
    best = 0
    for i in range(1, n):
        if q.q_id[r, i] < q.q_id[r, best] or (
            q.q_id[r, i] == q.q_id[r, best] and q.q_order[r, i] < q.q_order[r, best]
        ):
            best = i
    can_id, dlc = q.q_id[r, best], q.q_dlc[r, best]
    for b in range(8):
        data[b] = q.q_data[r, best, b]
    if not q.q_tel[r, best]:
        q.non_tel[r] -= 1
    _remove(q, r, best)
    return can_id, dlc


@kernel
def tx_pop_into_mailbox(q: TxState, r: int, box: int) -> bool:
    """The TX-complete handler: load the next queued frame into mailbox ``box``."""
    can_id, dlc = tx_take(q, r, q.mb_data[r, box])
    if can_id < 0:
        return False
    q.mb_id[r, box] = can_id
    q.mb_dlc[r, box] = dlc
    return True


# ----- the TX-complete handler -------------------------------------------------------------
@kernel
def tx_refill(q: TxState, r: int) -> None:
    """Robot ``r``'s TX-complete handler: every empty mailbox takes the next queued frame
    (lowest identifier first), as long as frames are queued."""
    for box in range(N_MAILBOXES):
        if q.mb_id[r, box] < 0 and not tx_pop_into_mailbox(q, r, box):
            return


# ----- frames ------------------------------------------------------------------------------
@inlined
def int_map(maps: IntMaps, m: int, x: int) -> int:
    """Firmware fixed point -> signal raw through integer map ``m`` (codec.IntMap)."""
    return P.apply_int_map(
        x, maps.mul[m], maps.shift[m], maps.rnd[m], maps.lo[m], maps.hi[m], maps.wrap[m]
    )


@inlined
def pack(lay: TxLayout, m: int, raws: np.ndarray, data: np.ndarray) -> None:
    """Payload of message row ``m`` from its signals' raws into ``data`` (8,)."""
    P.pack_payload(lay.start[m], lay.length[m], raws, lay.dlc[m], data)


@inlined
def _push_message(
    q: TxState, lay: TxLayout, r: int, m: int, raws: np.ndarray, data: np.ndarray, kind: int
) -> None:
    pack(lay, m, raws, data)
    tx_push(q, r, (lay.msg_type[m] << P.NODE_BITS) | q.node_id[r], lay.dlc[m], data, kind)


@kernel
def schedule_telemetry(q: TxState, k: FirmwareConsts, r: int) -> None:
    """Restart robot ``r``'s telemetry schedule for its configuration (motor i first fires
    i/6 of a period after the clock frame, LOAD_TELEM's page p (2p + 1)/4 of a period after)."""
    hz = k.tick_hz[r]
    for i in range(N_LEGS):
        q.motor_acc[r, i] = hz - 1 - (i * hz) // N_LEGS
    for p in range(LOAD_PAGES):
        q.load_acc[r, p] = hz - 1 - ((2 * p + 1) * hz) // (2 * LOAD_PAGES)
    q.clock_acc[r] = hz - 1


@kernel
def can_after_tick(
    q: TxState,
    lay: TxLayout,
    maps: IntMaps,
    f: FirmwareState,
    k: FirmwareConsts,
    phase_q32: np.ndarray,
    cycle_count: np.ndarray,
    r: int,
) -> None:
    """Queue robot ``r``'s cyclic status and telemetry frames due after this tick."""
    raws = q.build_raws[r]
    data = q.build_data[r]
    if q.config_seen[r] != f.config_gen[r]:
        q.config_seen[r] = f.config_gen[r]
        schedule_telemetry(q, k, r)
    tick = f.tick_count[r]
    hz = k.tick_hz[r]
    seq = max(0, f.active_seq[r]) & 0xFF
    if tick % k.status_ticks[r] == 0:
        raws[0], raws[1] = f.state[r], US_PER_S // hz
        for j in range(4):  # FaultStall, FaultEncoderJump, FaultEstop, FaultWatchdog
            raws[2 + j] = (f.faults[r] >> j) & 1
        raws[6] = 1 if f.run_pending[r] else 0  # RunPending
        raws[7] = 1 if q.id_conflicts[r] != q.conflict_mark[r] else 0  # IdConflict
        q.conflict_mark[r] = q.id_conflicts[r]
        raws[8], raws[9] = seq, tick & 0xFFFFFFFF
        _push_message(q, lay, r, M_STATUS, raws, data, KIND_STATUS)
        raws[0], raws[1] = q.rx_frames[r] & 0xFFFF, q.cmd_rejected[r] & 0xFFFF
        raws[2], raws[3] = q.rx_overflows[r] & 0xFFFF, q.dropped[r] & 0xFFFF
        _push_message(q, lay, r, M_COUNTERS, raws, data, KIND_STATUS)
        _gait_status(q, lay, f, r, seq, raws, data)
    rate = k.telemetry_hz[r]
    if rate <= 0:
        return
    tick_lo = tick & 0xFFFF
    q.clock_acc[r] += rate
    if q.clock_acc[r] >= hz:
        q.clock_acc[r] -= hz
        raws[0], raws[1] = tick_lo, int_map(maps, X_PHASE, phase_q32[r])
        raws[2], raws[3] = cycle_count[r] & 0xFFFF, seq
        _push_message(q, lay, r, M_CLOCK, raws, data, KIND_TELEMETRY)
    for i in range(N_LEGS):
        q.motor_acc[r, i] += rate
        if q.motor_acc[r, i] >= hz:
            q.motor_acc[r, i] -= hz
            raws[0] = i
            raws[1] = int_map(maps, X_PWM, f.pwm_q15[r, i])
            raws[2] = int_map(maps, X_VEL, f.omega_est_q16[r, i])
            raws[3] = tick_lo
            raws[4] = int_map(maps, X_ANGLE, f.theta_q24[r, i])
            raws[5] = int_map(maps, X_ERR, f.error_q24[r, i])
            _push_message(q, lay, r, M_MOTOR, raws, data, KIND_TELEMETRY)
    _load_telemetry(q, lay, maps, f, r, rate, hz, tick_lo, raws, data)


@inlined
def _table_bin(f: FirmwareState, r: int) -> int:
    """The adaptive mode's table entry for the 3-bit fields: 0..7 (-1, none chosen yet: 0)."""
    return max(0, min(7, f.adapt_bin[r]))


@inlined
def _gait_status(
    q: TxState,
    lay: TxLayout,
    f: FirmwareState,
    r: int,
    seq: int,
    raws: np.ndarray,
    data: np.ndarray,
) -> None:
    """GAIT_STATUS: the gait in use (its raws refreshed whenever the firmware's gait_gen or
    active sequence changes: a host gait or the adaptive mode's own change, same sequence),
    the mode's flag, table entry and the change count; all zero before a gait is accepted."""
    held = f.active_seq[r] >= 0
    if q.gait_key[r] != f.active_seq[r] or q.gait_gen_key[r] != f.gait_gen[r]:
        q.gait_key[r] = f.active_seq[r]
        q.gait_gen_key[r] = f.gait_gen[r]
        for j in range(4):
            q.gait_raws[r, j] = f.gait_raws[r, j] if held else 0
    for j in range(4):
        raws[j] = q.gait_raws[r, j]
    raws[4] = 1 if held and f.adapt_on[r] != 0 else 0  # GaitAdaptive
    raws[5] = _table_bin(f, r) if held else 0  # GaitTableBin
    raws[6] = seq  # ActiveGaitSeq
    raws[7] = (f.gait_gen[r] & 0xFF) if held else 0  # GaitChanges
    _push_message(q, lay, r, M_GAIT, raws, data, KIND_STATUS)


@inlined
def _load_telemetry(
    q: TxState,
    lay: TxLayout,
    maps: IntMaps,
    f: FirmwareState,
    r: int,
    rate: int,
    hz: int,
    tick_lo: int,
    raws: np.ndarray,
    data: np.ndarray,
) -> None:
    """LOAD_TELEM: the leg pages due at the telemetry rate, then one stroke page per leg
    whose stroke count changed since the last one published."""
    for p in range(LOAD_PAGES):
        q.load_acc[r, p] += rate
        if q.load_acc[r, p] >= hz:
            q.load_acc[r, p] -= hz
            raws[0], raws[1] = p, tick_lo
            for j in range(LEGS_PER_PAGE):
                leg = p * LEGS_PER_PAGE + j
                raws[2 + 2 * j] = int_map(maps, X_TORQUE, f.load_q24[r, leg])
                raws[3 + 2 * j] = f.load_phase[r, leg] & 3
            _push_message(q, lay, r, M_LOAD, raws, data, KIND_TELEMETRY)
    for leg in range(N_LEGS):
        count = f.stroke_count[r, leg]
        if count == q.stroke_seen[r, leg]:
            continue
        q.stroke_seen[r, leg] = count
        raws[0], raws[1], raws[2] = LOAD_STROKE_PAGE, leg, f.stroke_class[r, leg] & 3
        raws[3] = int_map(maps, X_RESIST, f.stroke_k_q16[r, leg])
        raws[4] = int_map(maps, X_SCORE, f.stroke_score_q24[r, leg])
        raws[5] = f.stroke_tick[r, leg] & 0xFFFF
        raws[6] = count & 0xFF
        raws[7] = _table_bin(f, r)
        _push_message(q, lay, r, M_STROKE, raws, data, KIND_TELEMETRY)
