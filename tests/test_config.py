"""FirmwareConfig validation: ConfigError naming the field, per-rate default gains, replace(),
derived constants."""

from __future__ import annotations

import math

import pytest

from firmware.config import DEFAULT_GAINS, ConfigError, FirmwareConfig


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("direction_sign", 5),
        ("direction_sign", "-1"),
        ("direction_sign", None),
        ("zero_offset_rad", None),
        ("zero_offset_rad", 0.0),
        ("watchdog_stop_s", -0.1),
        ("watchdog_stop_s", 60.5),
        ("watchdog_stop_s", math.nan),
        ("watchdog_stop_s", "2"),
        ("kp", 10**400),
    ],
)
def test_bad_config_values_raise_config_error_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"FirmwareConfig\.{field} = .*allowed"):
        FirmwareConfig(**{field: value})


def test_default_gains_follow_the_tick_rate():
    for hz, (kp, kd) in DEFAULT_GAINS.items():
        cfg = FirmwareConfig(tick_hz=hz)
        assert (cfg.kp, cfg.kd) == (kp, kd)
    assert (FirmwareConfig(tick_hz=400).kp, FirmwareConfig(tick_hz=8000).kp) == (
        DEFAULT_GAINS[250][0],
        DEFAULT_GAINS[5000][0],
    )
    explicit = FirmwareConfig(tick_hz=250, kp=7.0)
    assert (explicit.kp, explicit.kd) == (7.0, DEFAULT_GAINS[250][1])
    # replace() looks defaulted gains up again for a new rate, keeps explicit ones
    moved = explicit.replace(tick_hz=2000)
    assert (moved.kp, moved.kd) == (7.0, DEFAULT_GAINS[2000][1])
    assert FirmwareConfig().replace(tick_hz=500).kp == DEFAULT_GAINS[500][0]
    assert FirmwareConfig().replace(kd=0.1).kp == DEFAULT_GAINS[1000][0]
    assert FirmwareConfig() == FirmwareConfig(kp=DEFAULT_GAINS[1000][0], kd=DEFAULT_GAINS[1000][1])


def test_watchdog_stop_bound_is_whole_ticks_rounded_up():
    assert FirmwareConfig(tick_hz=250, watchdog_stop_s=0.01).consts.watchdog_stop_ticks == 3
    assert FirmwareConfig(watchdog_stop_s=2.0).consts.watchdog_stop_ticks == 2000
    assert FirmwareConfig(watchdog_stop_s=0.0).consts.watchdog_stop_ticks == 0
