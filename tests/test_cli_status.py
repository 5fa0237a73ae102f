"""`sandbot status` (labelled, the legs, the configuration), `status --all` and `sandbot scan`."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest
from click.testing import CliRunner

from firmware.dbc import dbc_version
from host_tools.cli.main import main
from host_tools.testing import sandbot_bench


@pytest.fixture(scope="module")
def two_nodes() -> Iterator[str]:
    with sandbot_bench(nodes=2) as bench:
        yield bench.channel


def run(ch: str, *args: str) -> tuple[int, str]:
    r = CliRunner().invoke(main, [*args, "--interface", "virtual", "--channel", ch])
    return r.exit_code, r.output


def test_status_before_any_gait_says_so_and_shows_config_and_legs(two_nodes: str) -> None:
    code, out = run(two_nodes, "status", "--node", "2")
    assert code == 0, out
    assert out.startswith("node 2: state IDLE, faults none, time ")
    assert "gait:     no gait yet (run `sandbot gait set`)" in out
    assert "{0.0, 0.0, 0.0}" not in out
    assert "telemetry_hz 100" in out and "watchdog_timeout_ms 250" in out and "kp " in out
    rows = [line.split() for line in out.splitlines() if line.strip()[:1].isdigit()]
    assert [r[0] for r in rows] == ["0", "1", "2", "3", "4", "5"]
    code, out = run(two_nodes, "status", "--node", "2", "--json")
    st = json.loads(out)
    assert st["gait"] is None and st["has_gait"] is False
    assert st["config"]["telemetry_hz"] == 100 and st["config"]["watchdog_timeout_ms"] == 250
    assert [leg["leg"] for leg in st["legs"]] == list(range(6))
    assert {"angle_rad", "target_rad", "tracking_error_rad", "velocity_rad_s", "pwm"} <= set(
        st["legs"][0]
    )
    assert 0.0 <= st["clock"]["phase"] < 1.0


def test_status_shows_the_gait_once_accepted(two_nodes: str) -> None:
    code, _ = run(two_nodes, "gait", "set", "--preset", "sgk")
    assert code == 0
    code, out = run(two_nodes, "status")
    assert code == 0, out
    assert "gait:     theta_s 1.100 rad, theta_0 -0.500 rad, d_c 0.450" in out, out


def test_scan_and_status_all_find_both_nodes(two_nodes: str) -> None:
    code, out = run(two_nodes, "scan", "--json")
    assert code == 0, out
    nodes = json.loads(out)["nodes"]
    assert [n["node"] for n in nodes] == [1, 2]
    assert all(n["dbc_version"] == dbc_version() and n["dbc_matches_host"] for n in nodes)
    assert all(n["tick_hz"] == 1000 for n in nodes)
    code, out = run(two_nodes, "scan")
    assert code == 0 and out.count("node ") == 2 and "tick 1000 Hz" in out
    code, out = run(two_nodes, "status", "--all", "--json")
    assert code == 0, out
    rows = json.loads(out)["nodes"]
    assert [r["node"] for r in rows] == [1, 2] and all(r["state"] == "IDLE" for r in rows)
    code, out = run(two_nodes, "status", "--all")
    assert code == 0 and "node 1: state IDLE" in out and "node 2: state IDLE" in out


def test_scan_of_an_empty_bus_exits_1() -> None:
    code, out = run("status-empty", "scan", "--timeout", "0.05")
    assert code == 1 and "no node answered within 0.05 s" in out
