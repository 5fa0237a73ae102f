"""`sandbot record`: every frame that reaches the host ends up in the file, in every format."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest
from click.testing import CliRunner

from host_tools.cli.main import main
from host_tools.logs.recorder import record
from host_tools.testing import SandbotBench


def _frames(n: int) -> list[can.Message]:
    return [
        can.Message(arbitration_id=0x0D1, data=i.to_bytes(8, "little"), is_extended_id=False)
        for i in range(n)
    ]


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv"])
def test_record_writes_every_frame(tmp_path: Path, suffix: str) -> None:
    ch = f"record-{suffix}"
    out = tmp_path / f"bus{suffix}"
    with (
        can.Bus(interface="virtual", channel=ch) as rx,
        can.Bus(interface="virtual", channel=ch) as tx,
    ):
        for m in _frames(300):  # queued on the recorder's bus before it looks: drained on stop
            tx.send(m)
        stop = threading.Event()
        stop.set()
        result = record(rx, out, stop=stop)
    assert result.frames == 300
    back = list(can.LogReader(str(out)))
    assert len(back) == 300
    assert [int.from_bytes(m.data, "little") for m in back] == list(range(300))


@pytest.mark.parametrize("suffix", [".blf", ".log"])
def test_a_channel_named_with_a_large_number_records(tmp_path: Path, suffix: str) -> None:
    # a virtual channel's name ending in 123456: more than a .blf channel's 16 bits
    ch, out = "record-123456", tmp_path / f"bus{suffix}"
    with (
        can.Bus(interface="virtual", channel=ch) as rx,
        can.Bus(interface="virtual", channel=ch) as tx,
    ):
        for m in _frames(20):
            tx.send(m)
        stop = threading.Event()
        stop.set()
        result = record(rx, out, stop=stop)
    back = list(can.LogReader(str(out)))
    assert result.frames == len(back) == 20
    assert [int.from_bytes(m.data, "little") for m in back] == list(range(20))


def test_record_cli_duration_and_bad_suffix(tmp_path: Path) -> None:
    out = tmp_path / "x.log"
    r = CliRunner().invoke(
        main,
        ["record", str(out), "--duration", "0.05", "--interface", "virtual", "--channel", "rec-cli",
         "--json", "--quiet"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["frames"] == 0 and out.exists()
    r = CliRunner().invoke(main, ["record", str(tmp_path / "x.mf4"), "--interface", "virtual"])
    assert r.exit_code == 2 and ".log, .asc, .blf, .csv" in r.output
    r = CliRunner().invoke(main, ["record", str(out), "--duration", "nan"])
    assert r.exit_code == 2 and "(0, 1e+06] s" in r.output


@pytest.mark.sandbot(serve="ws://127.0.0.1:0/")
def test_sigint_mid_stream_loses_no_frame(sandbot_emulator: SandbotBench, tmp_path: Path) -> None:
    """The emulator streams telemetry (served on 127.0.0.1 from this process); SIGINT the
    recorder, a child process; the file has what it counted."""
    out = tmp_path / "live.log"
    cmd = [sys.executable, "-m", "host_tools.cli.main", "record", str(out), "--interface",
           "remote", "--channel", str(sandbot_emulator.url), "--json", "--quiet"]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 20_000):
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=20)
    assert p.returncode == 0, stderr
    summary = json.loads(stdout)
    assert summary["interrupted"] is True and summary["frames"] > 300
    assert len(list(can.LogReader(str(out)))) == summary["frames"]
