"""Bus configuration follows python-can's conventions, with the emulator's server as default."""

from __future__ import annotations

import pytest

from host_tools.transports import DEFAULT_REMOTE_URL, TransportError, resolve_config


@pytest.fixture
def clean_can_env(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc
    monkeypatch.chdir(tmp_path)  # no ./can.ini
    import can

    monkeypatch.setattr(can, "rc", {})


def test_nothing_configured_falls_back_to_the_remote_server(clean_can_env: None) -> None:
    cfg = resolve_config()
    assert cfg["interface"] == "remote"
    assert cfg["channel"] == DEFAULT_REMOTE_URL


def test_environment_names_the_interface(
    clean_can_env: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bench")
    cfg = resolve_config()
    assert (cfg["interface"], cfg["channel"]) == ("virtual", "bench")


def test_unknown_interface_is_a_clear_error(clean_can_env: None) -> None:
    with pytest.raises(TransportError, match="choose one of"):
        resolve_config(interface="no-such-bus")


def test_bitrate_out_of_range_names_the_range(clean_can_env: None) -> None:
    with pytest.raises(TransportError, match=r"\[10000, 1000000\]"):
        resolve_config(interface="virtual", bitrate=5)
