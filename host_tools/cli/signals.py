"""How long-running ``sandbot`` commands (a hold, the live monitor) are stopped: Ctrl-C and
SIGTERM both raise KeyboardInterrupt, so the command ends as it would on a key, its cleanup
included (a normal stop of the robot, the terminal put back)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM (kill, a service manager): stop as for Ctrl-C


@contextmanager
def interruptible() -> Iterator[None]:
    """Ctrl-C (even if the shell started us ignoring SIGINT, as one without job control does
    for a background job) and SIGTERM raise KeyboardInterrupt inside; the previous handlers
    come back after. Off the main thread (where Python allows no handler) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = (
        signal.signal(signal.SIGINT, signal.default_int_handler),
        signal.signal(signal.SIGTERM, _terminate),
    )
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])
