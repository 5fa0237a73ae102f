"""Recording a bus to a file with python-can's writers (format by suffix).

:func:`record` reads the bus directly (no Notifier thread) and hands every frame to the
writer; when told to stop (``stop`` set, ``duration_s`` over, or KeyboardInterrupt) it
first drains what the bus has already received, then closes the file, so no frame that
reached the host is lost and the file is complete (a ``.blf`` gets its header counts, an
``.asc`` its end marker).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can

from host_tools.errors import LogFormatError

#: formats python-can writes and reads back (``can.Logger`` / ``can.LogReader``)
SUFFIXES = (".log", ".asc", ".blf", ".csv")
#: [s] how often the progress callback is called
PROGRESS_S = 0.5


@dataclass
class RecordResult:
    path: str
    frames: int
    duration_s: float  # wall time recorded [s]
    interrupted: bool


def check_suffix(path: Path) -> None:
    if path.suffix.lower() not in SUFFIXES:
        raise LogFormatError(
            f"unknown log format {path.suffix or '(none)'!r} for {path}: use one of "
            f"{', '.join(SUFFIXES)}"
        )


#: the largest channel number a .blf object holds (python-can writes channel + 1, 16 bits)
_BLF_MAX_CHANNEL = 0xFFFE


def _blf_safe(msg: can.Message) -> can.Message:
    """``msg`` as a .blf file can hold it: a channel whose name ends in a number too large
    for the format's 16 bits (a virtual channel named ``...-123456``) written as none,
    rather than the writer failing on it."""
    number = can.util.channel2int(msg.channel)
    if number is None or 0 <= number <= _BLF_MAX_CHANNEL:
        return msg
    return can.Message(
        timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame, channel=None, dlc=msg.dlc, data=msg.data,
        is_fd=msg.is_fd, is_rx=msg.is_rx, bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
    )  # fmt: skip


def record(
    bus: can.BusABC,
    path: Path | str,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> RecordResult:
    """Write every frame of ``bus`` to ``path`` until ``stop``, ``duration_s`` or Ctrl-C."""
    path = Path(path)
    check_suffix(path)
    logger = can.Logger(str(path))
    blf = isinstance(logger, can.BLFWriter)

    def writer(msg: can.Message) -> None:
        logger(_blf_safe(msg) if blf else msg)

    frames = 0
    t0 = time.monotonic()
    next_report = t0 + PROGRESS_S
    interrupted = False
    try:
        try:
            while not (stop is not None and stop.is_set()):
                now = time.monotonic()
                if duration_s is not None and now - t0 >= duration_s:
                    break
                if progress is not None and now >= next_report:
                    progress(frames, now - t0)
                    next_report = now + PROGRESS_S
                wait = 0.1 if duration_s is None else min(0.1, max(0.0, t0 + duration_s - now))
                msg = bus.recv(timeout=wait)
                if msg is not None:
                    writer(msg)
                    frames += 1
        except KeyboardInterrupt:
            interrupted = True
        # what already reached the host goes into the file too
        while (msg := bus.recv(timeout=0.0)) is not None:
            writer(msg)
            frames += 1
    finally:
        logger.stop()
    return RecordResult(str(path), frames, time.monotonic() - t0, interrupted)
