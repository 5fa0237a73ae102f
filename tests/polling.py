"""Waiting in tests for something another thread or process makes true."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(pred: Callable[[], object], seconds: float, poll_s: float = 0.01) -> bool:
    """Poll ``pred`` until it is true (True) or ``seconds`` have passed (False)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return False
