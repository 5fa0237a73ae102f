"""``sandbot emulate`` picks its bus the way python-can would (options, then config/env).

In-process through click's runner, lockstep, a few ticks, no remote server (``--no-serve``)
except where the refusal of a remote bus is tested.
"""

from __future__ import annotations

import json

import can
import pytest
from click.testing import CliRunner

from host_tools.cli.emulate import cli


@pytest.fixture
def clean_can_env(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(can, "rc", {})


def emulate(*args: str) -> tuple[int, str, dict | None]:
    r = CliRunner().invoke(
        cli, ["--lockstep", "--duration", "0.005", "--no-serve", "--json", *args]
    )
    ready = json.loads(r.output.splitlines()[0]) if r.exit_code == 0 else None
    return r.exit_code, r.output, ready


def test_nothing_configured_is_the_virtual_sandbot_channel(clean_can_env: None) -> None:
    code, out, ready = emulate()
    assert code == 0, out
    assert ready is not None and (ready["interface"], ready["channel"], ready["bitrate"]) == (
        "virtual",
        "sandbot",
        1_000_000,
    )


def test_environment_reaches_the_emulator(
    clean_can_env: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    code, out, ready = emulate()
    assert code == 0, out
    assert ready is not None and (ready["channel"], ready["bitrate"]) == ("from-env", 500_000)
    code, out, ready = emulate("--channel", "from-option", "--bitrate", "250000")
    assert code == 0 and ready is not None
    assert (ready["channel"], ready["bitrate"]) == ("from-option", 250_000)


def test_canrc_reaches_the_emulator(clean_can_env: None, tmp_path) -> None:
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-rc\n")
    code, out, ready = emulate()
    assert code == 0 and ready is not None and ready["channel"] == "from-rc", out


def test_bad_configuration_exits_2_naming_what_is_allowed(
    clean_can_env: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "nope")
    code, out, _ = emulate()
    assert code == 2 and "'nope'" in out and "choose one of" in out
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_BITRATE", "fast")
    code, out, _ = emulate()
    assert code == 2 and "[10000, 1000000] bit/s" in out


def test_a_configured_remote_bus_is_refused_while_serving(
    clean_can_env: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "remote")
    r = CliRunner().invoke(cli, ["--lockstep", "--duration", "0.005", "--json"])
    assert r.exit_code == 2 and "--interface virtual" in r.output
