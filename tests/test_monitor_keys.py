"""`sandbot monitor`'s q key: the key reader on a pipe, and the whole command in a
pseudo-terminal against a board served on 127.0.0.1 (q leaves with exit 0, Ctrl-C too, and
the terminal's settings are put back either way)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import termios
import threading
import time

import pytest

from host_tools.cli.monitor import watch_keys
from host_tools.testing import SandbotBench

#: [s] failure guard only: how long a step may take before the test calls it hung
GUARD_S = 30.0


def _watch(data: bytes) -> bool:
    """Feed ``data`` then EOF through a pipe to watch_keys; whether it set stop."""
    r, w = os.pipe()
    stop = threading.Event()
    reader = threading.Thread(target=watch_keys, args=(r, stop, 0.01))
    reader.start()
    try:
        os.write(w, data)
        os.close(w)
        reader.join(GUARD_S)
        assert not reader.is_alive(), "watch_keys neither stopped nor saw EOF"
    finally:
        os.close(r)
    return stop.is_set()


@pytest.mark.parametrize("keys", [b"q", b"Q", b"abq", b"q\n"])
def test_q_stops_the_monitor(keys: bytes) -> None:
    # "abq" in one read: a q typed right after other keys is not swallowed by a buffer
    assert _watch(keys)


@pytest.mark.parametrize("keys", [b"", b"a", b"x\n \x1b[A"])
def test_other_keys_do_not(keys: bytes) -> None:
    assert not _watch(keys)  # watch_keys returned at EOF, stop still clear


def _until(what: str, done: object) -> None:
    deadline = time.monotonic() + GUARD_S
    while not done():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"gave up waiting for {what}"
        time.sleep(0.02)


@pytest.mark.sandbot(serve="ws://127.0.0.1:0/")
@pytest.mark.parametrize("leave", ["q", "ctrl-c"])
def test_monitor_in_a_terminal_leaves_and_restores_it(
    sandbot_emulator: SandbotBench, leave: str
) -> None:
    assert sandbot_emulator.url is not None
    master, slave = os.openpty()
    before = termios.tcgetattr(slave)
    assert before[3] & termios.ICANON and before[3] & termios.ECHO  # a line-mode terminal
    env = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "120", "LINES": "40"}
    cmd = [sys.executable, "-m", "host_tools.cli.main", "monitor",
           "--interface", "remote", "--channel", sandbot_emulator.url]  # fmt: skip
    proc = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, env=env)
    screen = bytearray()

    def drain() -> None:  # the live view's output: read it all, or the child blocks
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:  # EIO: every slave end closed
                return
            if not chunk:
                return
            screen.extend(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        # the monitor took the terminal (cbreak: no line buffering, no echo) and shows the board
        _until("cbreak mode", lambda: not termios.tcgetattr(slave)[3] & termios.ICANON)
        _until("the board on screen", lambda: b"IDLE" in screen)
        if leave == "q":
            os.write(master, b"q")
        else:
            proc.send_signal(signal.SIGINT)
        assert proc.wait(GUARD_S) == 0, bytes(screen).decode(errors="replace")[-2000:]
        assert termios.tcgetattr(slave) == before  # the terminal as the monitor found it
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(slave)
        reader.join(GUARD_S)
        os.close(master)
