"""The operator commands against ``sandbot emulate`` in another process, when it misbehaves:
frozen (SIGSTOP), killed mid-hold, and Ctrl-C during a hold (issue 9, observations 5, 7, 10).

Bounded time is checked with generous pytest-side timeouts on the child processes.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


def sandbot(*args: str) -> list[str]:
    return [sys.executable, "-m", "host_tools.cli.main", *args]


def run(url: str, *args: str, bound_s: float = 15) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        sandbot(*args, "--interface", "remote", "--channel", url),
        capture_output=True,
        text=True,
        timeout=bound_s,
    )


def start_hold(url: str, hold: str) -> subprocess.Popen[str]:
    """``start --hold`` in a child, returned once it says it is holding."""
    p = subprocess.Popen(
        sandbot("start", "--hold", hold, "--interface", "remote", "--channel", url),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout is not None
    seen = []
    for line in p.stdout:
        seen.append(line)
        if "holding" in line:
            return p
    p.kill()
    raise AssertionError(f"start --hold never held: {seen} {p.stderr.read() if p.stderr else ''}")


def clean(text: str) -> None:
    assert "Traceback" not in text, text
    assert "not properly shut down" not in text, text
    assert "WebsocketClosed" not in text and "ValueError" not in text, text


@contextmanager
def frozen(emu: Any) -> Iterator[None]:
    emu.proc.send_signal(signal.SIGSTOP)
    try:
        yield
    finally:
        emu.proc.send_signal(signal.SIGCONT)


def test_a_frozen_emulator_gives_exit_1_within_the_timeout(emulator_process: Any) -> None:
    emu = emulator_process
    assert run(emu.url, "status").returncode == 0
    with frozen(emu):
        for command in (["status"], ["estop"]):
            p = run(emu.url, *command, "--timeout", "1", bound_s=6)
            assert p.returncode == 1, (command, p.stdout, p.stderr)
            assert "no answer within the timeout" in p.stderr
            clean(p.stderr)
    assert run(emu.url, "status").returncode == 0  # and it still works once thawed


def test_the_emulator_killed_during_a_hold_is_one_line_and_exit_1(emulator_process: Any) -> None:
    emu = emulator_process
    assert run(emu.url, "gait", "set", "--preset", "sgk").returncode == 0
    p = start_hold(emu.url, "10")
    emu.proc.kill()
    emu.proc.wait(5)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 1, (out, err)
    assert "lost the CAN bus" in err + out and "watchdog" in err + out
    clean(out + err)
    assert len(err.strip().splitlines()) <= 1


def test_ctrl_c_during_the_hold_stops_normally(emulator_process: Any) -> None:
    emu = emulator_process
    assert run(emu.url, "gait", "set", "--preset", "hgk").returncode == 0
    p = start_hold(emu.url, "30")
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=10)
    clean(out + err)
    assert p.returncode == 1 and "interrupted after" in err, (out, err)
    assert "STOPPING" in out and "stopped normally (STAND)" in err and "then IDLE" in err
    st = json.loads(run(emu.url, "status", "--json").stdout)
    assert st["state"] == "IDLE" and st["faults"] == []


def test_an_emulator_frozen_during_a_hold_ends_it_within_the_timeout(
    emulator_process: Any,
) -> None:
    emu = emulator_process
    assert run(emu.url, "gait", "set", "--preset", "sgk").returncode == 0
    p = start_hold(emu.url, "30")
    with frozen(emu):
        out, err = p.communicate(timeout=12)  # 1 s without STATUS, then a bounded close
    clean(out + err)
    assert p.returncode == 1 and "no STATUS for 1 s" in err, (out, err)
