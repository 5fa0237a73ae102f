"""The board's BOARD_INFO pages (answers to BOARD_QUERY) and its sequence memory.

Pages, multiplexed on ``InfoPage`` (the DBC's table): DEVICE_INFO (firmware and DBC
version, tick rate), SEQUENCES (the last accepted counter of each sequenced command type,
whether one was accepted since boot, whether a gait is held), CONFIG_PD, CONFIG_LIMITS and
CONFIG_COMM (the configuration the board holds, in the CONFIG_* commands' scales; a value
configured locally beyond a field's span reads as the span's end), SESSION (the session
nonce of this boot and the frames seen with the board's own identifiers) and ADAPT (the
ADAPT_CMD counter: SEQUENCES has no room for a sixth). They are built in the RX path, when a
query is handled, never in the control tick.
"""

from __future__ import annotations

from fractions import Fraction
from typing import NamedTuple

from firmware import FIRMWARE_VERSION
from firmware import codec as P
from firmware.config import FirmwareConfig
from firmware.dbc import dbc_version

PAGE_DEVICE_INFO, PAGE_SEQUENCES, PAGE_CONFIG_PD, PAGE_CONFIG_LIMITS, PAGE_CONFIG_COMM = range(5)
PAGE_SESSION, PAGE_ADAPT = 5, 6
#: BOARD_QUERY flag signal -> the page it asks for
QUERY_FLAGS: tuple[tuple[str, int], ...] = (
    ("QueryDeviceInfo", PAGE_DEVICE_INFO),
    ("QuerySequences", PAGE_SEQUENCES),
    ("QueryConfigPd", PAGE_CONFIG_PD),
    ("QueryConfigLimits", PAGE_CONFIG_LIMITS),
    ("QueryConfigComm", PAGE_CONFIG_COMM),
    ("QuerySession", PAGE_SESSION),
    ("QueryAdapt", PAGE_ADAPT),
)
QUERY_MASK = sum(1 << P.BOARD_QUERY.signal(n).start for n, _ in QUERY_FLAGS)
#: page -> (sequenced command, signal suffix: Seq<suffix>, SeqValid<suffix>) on that page
SEQ_PAGES: dict[int, tuple[tuple[int, str], ...]] = {
    PAGE_SEQUENCES: (
        (P.MODE_CMD.msg_type, "Mode"),
        (P.GAIT_CMD.msg_type, "Gait"),
        (P.CONFIG_PD.msg_type, "Pd"),
        (P.CONFIG_LIMITS.msg_type, "Limits"),
        (P.CONFIG_COMM.msg_type, "Comm"),
    ),
    PAGE_ADAPT: ((P.ADAPT_CMD.msg_type, "Adapt"),),
}
#: the signal suffix of each sequenced command (on whichever page it is)
SEQ_SUFFIX = {t: suffix for pairs in SEQ_PAGES.values() for t, suffix in pairs}
assert set(SEQ_SUFFIX) == set(P.SEQUENCED_TYPES)
#: CONFIG page -> (BOARD_INFO signal, FirmwareConfig field) in page order
CONFIG_PAGES: dict[int, tuple[tuple[str, str], ...]] = {
    PAGE_CONFIG_PD: (("CfgKp", "kp"), ("CfgKd", "kd"), ("CfgMaxDuty", "max_duty")),
    PAGE_CONFIG_LIMITS: (
        ("CfgMaxLegSpeed", "max_leg_speed"),
        ("CfgStallError", "stall_error_rad"),
        ("CfgStallTime", "stall_time_s"),
        ("CfgStandSpeed", "stand_speed"),
    ),
    PAGE_CONFIG_COMM: (
        ("CfgTelemetryRate", "telemetry_hz"),
        ("CfgWatchdogTimeout", "watchdog_timeout_ms"),
        ("CfgWatchdogStop", "watchdog_stop_s"),
    ),
}
DBC_VERSION = dbc_version()


class Session(NamedTuple):
    """What page SESSION says: the nonce commands must carry, frames seen as this node."""

    nonce: int
    id_conflicts: int


def query_pages(raw: int) -> list[int] | None:
    """The pages a BOARD_QUERY byte asks for, in page order; None if it asks for none or
    sets a reserved bit."""
    if raw == 0 or raw & ~QUERY_MASK:
        return None
    return [page for name, page in QUERY_FLAGS if raw >> P.BOARD_QUERY.signal(name).start & 1]


def _raw(sig: P.SignalLayout, value: float) -> int:
    """``value`` in ``sig``'s unit as a raw LSB count, rounded half up, saturated."""
    q = Fraction(value) / sig.scale
    raw = int((q + Fraction(1, 2)).__floor__())
    return max(sig.raw_min, min(sig.raw_max, raw))


def page_frame(
    page: int,
    config: FirmwareConfig,
    last_seq: dict[int, int | None],
    has_gait: bool,
    state: int,
    session: Session | None = None,
) -> bytes:
    """Payload of BOARD_INFO page ``page`` for a board with ``config`` and sequence memory."""
    info = P.BOARD_INFO
    if page == PAGE_DEVICE_INFO:
        major, minor, patch = FIRMWARE_VERSION
        raws = {
            "FirmwareMajor": major,
            "FirmwareMinor": minor,
            "FirmwarePatch": patch,
            "DbcVersion": DBC_VERSION,
            "BoardTickRate": config.consts.tick_hz,
        }
    elif page in SEQ_PAGES:
        raws = (
            {"BoardHasGait": int(has_gait), "BoardState": state} if page == PAGE_SEQUENCES else {}
        )
        for msg_type, suffix in SEQ_PAGES[page]:
            last = last_seq.get(msg_type)
            raws[f"Seq{suffix}"] = 0 if last is None else last
            raws[f"SeqValid{suffix}"] = int(last is not None)
    elif page == PAGE_SESSION:
        if session is None:
            raise ValueError("page SESSION needs the board's session")
        raws = {"SessionNonce": session.nonce, "IdConflicts": session.id_conflicts & 0xFFFF}
    else:
        raws = {
            name: _raw(info.signal(name), getattr(config, field))
            for name, field in CONFIG_PAGES[page]
        }
    return P.pack_named(info, raws)  # the signals pick the page: InfoPage is set to it
