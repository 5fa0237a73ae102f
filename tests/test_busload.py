"""Worst-case bus load from the DBC: the default configuration stays at or below 40 %."""

from __future__ import annotations

import json
import math

import cantools
import pytest
from click.testing import CliRunner

from firmware import codec as P
from firmware.config import OMEGA_MAX
from host_tools.cli.busload import cli
from host_tools.monitor.busload import DEFAULT_LIMIT, compute_busload

DB = cantools.database.load_file(str(P.DBC_PATH), strict=True)


def _stuffed_bits(dlc: int) -> int:
    # an independent count: 1 SOF + 11 id + RTR + IDE + r0 + 4 DLC + data + 15 CRC (34 + 8 DLC
    # bits that can be stuffed, one stuff bit per 4 after the first) + 10 bits of delimiters,
    # ACK, EOF and 3 interframe
    stuffable = 1 + 11 + 3 + 4 + 8 * dlc + 15
    return stuffable + (stuffable - 1) // 4 + 1 + 1 + 1 + 7 + 3


def test_default_configuration_within_40_percent_of_1_mbit() -> None:
    load = compute_busload()
    assert load.load <= DEFAULT_LIMIT
    print(f"default worst-case bus load: {100 * load.load:.1f} % of 1 Mbit/s")


def test_total_is_the_sum_of_rates_times_stuffed_lengths() -> None:
    load = compute_busload(telemetry_hz=100, events_per_s=0)
    expected = 0.0
    for m in DB.messages:
        if m.senders == ["BENCH"]:  # the test bench's, not on a robot's bus
            continue
        if m.name == "MOTOR_TELEM":
            rate = 100 * 6
        elif m.name == "CLOCK_TELEM":
            rate = 100
        elif m.name == "LOAD_TELEM":  # two leg pages per period, a stroke page per stroke
            rate = 100 * 2 + 6 * OMEGA_MAX / (2 * math.pi)
        elif m.cycle_time:
            rate = 1000 / m.cycle_time
        else:
            continue
        expected += rate * _stuffed_bits(m.length)
    assert load.bits_per_s == pytest.approx(expected, rel=1e-12)
    assert {r.name for r in load.messages} == {
        m.name for m in DB.messages if m.cycle_time and m.senders != ["BENCH"]
    }


def test_load_telem_counts_two_pages_per_period_and_the_worst_case_strokes() -> None:
    rows = [m for m in compute_busload(telemetry_hz=50, nodes=2).messages if m.name == "LOAD_TELEM"]
    pages, strokes = sorted(rows, key=lambda m: m.source != "telemetry rate")
    assert (pages.source, pages.frames_per_s, pages.bits_per_frame) == ("telemetry rate", 200, 135)
    # 6 legs, one stroke per cycle each, at the fastest gait the firmware takes (20 rad/s)
    assert strokes.source == "stroke events"
    assert strokes.frames_per_s == pytest.approx(2 * 6 * 20 / (2 * math.pi))
    slow = compute_busload(stroke_omega_rad_s=8.0).messages
    assert [m.frames_per_s for m in slow if m.source == "stroke events"] == [
        pytest.approx(6 * 8 / (2 * math.pi))
    ]
    # telemetry off: the firmware sends no LOAD_TELEM at all
    off = [m for m in compute_busload(telemetry_hz=0).messages if m.name == "LOAD_TELEM"]
    assert [(m.source, m.frames_per_s) for m in off] == [("telemetry rate", 0)]
    gait = next(m for m in compute_busload().messages if m.name == "GAIT_STATUS")
    assert (gait.dlc, gait.bits_per_frame) == (8, 135)  # sandbot-4: 8 bytes
    with pytest.raises(ValueError, match="stroke_omega_rad_s"):
        compute_busload(stroke_omega_rad_s=21.0)


def test_load_scales_with_nodes_rate_and_bitrate() -> None:
    base = compute_busload()
    assert compute_busload(nodes=2).bits_per_s == 2 * base.bits_per_s
    assert compute_busload(telemetry_hz=500).load > 4 * base.load
    assert compute_busload(bitrate=500_000).load == 2 * base.load


def test_cli_json_and_range_errors() -> None:
    runner = CliRunner()
    r = runner.invoke(cli, ["--json"])
    assert r.exit_code == 0
    d = json.loads(r.output)
    assert d["load_percent"] <= 40 and d["bitrate"] == 1_000_000
    r = runner.invoke(cli, ["--bitrate", "2000000"])
    assert r.exit_code == 2 and "10000<=x<=1000000" in r.output
    r = runner.invoke(cli, [])
    assert r.exit_code == 0 and "MOTOR_TELEM" in r.output and "%" in r.output


def test_defaults_are_tied_to_the_firmware_and_the_client() -> None:
    import inspect

    from firmware.config import FirmwareConfig
    from host_tools.client.sandbot_client import SandbotClient
    from host_tools.monitor import busload

    client_period = inspect.signature(SandbotClient).parameters["heartbeat_period_s"].default
    assert busload.DEFAULT_TELEMETRY_HZ == FirmwareConfig().telemetry_hz
    load = compute_busload()
    assert load.telemetry_hz == FirmwareConfig().telemetry_hz
    hb = next(m for m in load.messages if m.name == "HOST_HEARTBEAT")
    assert (hb.frames_per_s, hb.source) == (1.0 / client_period, "heartbeat period")
    d = json.loads(CliRunner().invoke(cli, ["--json"]).output)
    assert d["telemetry_hz"] == FirmwareConfig().telemetry_hz


def test_heartbeat_period_sets_the_heartbeat_row() -> None:
    rows = {m.name: m for m in compute_busload(heartbeat_period_s=0.2, nodes=3).messages}
    assert rows["HOST_HEARTBEAT"].frames_per_s == 3 * 5.0
    base = {m.name: m for m in compute_busload(nodes=3).messages}
    assert all(rows[n] == base[n] for n in rows if n != "HOST_HEARTBEAT")


def test_above_100_percent_cannot_work_and_exits_1() -> None:
    r = CliRunner().invoke(cli, ["--telemetry-hz", "1000", "--nodes", "3"])
    assert r.exit_code == 1
    load = compute_busload(telemetry_hz=1000, nodes=3)
    assert load.load > 1 and "cannot work" in r.stderr and f"{100 * load.load:.1f} %" in r.stderr
    j = CliRunner().invoke(cli, ["--telemetry-hz", "1000", "--nodes", "3", "--json"])
    assert j.exit_code == 1 and json.loads(j.stdout)["fits"] is False


def test_above_the_design_limit_warns_but_fits() -> None:
    r = CliRunner().invoke(cli, ["--telemetry-hz", "500"])
    assert r.exit_code == 0 and "warning" in r.stderr and "40 % design limit" in r.stderr
    assert "warning" not in CliRunner().invoke(cli, []).stderr
