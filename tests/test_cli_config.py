"""`sandbot config get|set|save|load` against a real-time emulator on a virtual bus."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

from firmware.emulator import Emulator
from host_tools.cli.main import main
from host_tools.testing import sandbot_bench


@pytest.fixture(scope="module")
def bus() -> Iterator[tuple[str, Emulator]]:
    with sandbot_bench() as bench:
        yield bench.channel, bench.emulator


def run(ch: str, *args: str) -> tuple[int, str]:
    r = CliRunner().invoke(main, [*args, "--interface", "virtual", "--channel", ch])
    return r.exit_code, r.output


def test_get_set_keeps_the_other_fields_of_the_frame(bus: tuple[str, Emulator]) -> None:
    ch, emu = bus
    code, out = run(ch, "config", "get", "--json")
    assert code == 0, out
    before = json.loads(out)["config"]
    code, out = run(ch, "config", "set", "kp=2.5", "telemetry_hz=200", "--json")
    assert code == 0, out
    sent = json.loads(out)
    assert sent["frames"] == ["CONFIG_PD", "CONFIG_COMM"]
    after = sent["config"]
    assert after["kp"] == 2.5 and after["telemetry_hz"] == 200
    for name in ("kd", "max_duty", "watchdog_timeout_ms", "watchdog_stop_s", "max_leg_speed"):
        assert after[name] == pytest.approx(before[name]), name
    assert emu.firmware.config(0).kp == 2.5  # the board holds it
    code, out = run(ch, "config", "get")
    assert code == 0 and "kp" in out and "2.5 duty/rad" in out


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        ("kp=70", "kp must be a finite number in [0, 65.535] duty/rad (got '70')"),
        ("kp=nan", "[0, 65.535] duty/rad"),
        ("telemetry_hz=2.5", "telemetry_hz must be an integer in [1, 1000] Hz"),
        ("gain=1", "unknown field 'gain'; known: kp, kd"),
        ("kp", "is not FIELD=VALUE"),
    ],
)
def test_bad_values_exit_2_naming_the_range(
    bus: tuple[str, Emulator], item: str, expected: str
) -> None:
    code, out = run(bus[0], "config", "set", item)
    assert code == 2 and expected in out, out
    assert "Traceback" not in out


def test_save_and_load_round_trip(bus: tuple[str, Emulator], tmp_path: Path) -> None:
    ch, emu = bus
    profile = tmp_path / "board.toml"
    code, out = run(ch, "config", "save", str(profile))
    assert code == 0, out
    text = profile.read_text()
    assert "kp = " in text and "[duty/rad]" in text
    import tomllib

    saved = tomllib.loads(text)
    profile.write_text(text.replace(f"kd = {saved['kd']!r}", "kd = 0.05"))
    code, out = run(ch, "config", "load", str(profile), "--json")
    assert code == 0, out
    assert json.loads(out)["config"]["kd"] == pytest.approx(0.05)
    assert emu.firmware.config(0).kd == pytest.approx(0.05)
    bad = tmp_path / "bad.toml"
    bad.write_text("kp = 99\n")
    code, out = run(ch, "config", "load", str(bad))
    assert code == 2 and "kp must be a finite number in [0, 65.535]" in out
    bad.write_text("kp = [\n")
    code, out = run(ch, "config", "load", str(bad))
    assert code == 2 and "not valid TOML" in out


def test_configuration_only_in_idle_says_so(bus: tuple[str, Emulator]) -> None:
    ch, emu = bus
    assert run(ch, "gait", "set", "--preset", "sgk")[0] == 0
    assert run(ch, "estop")[0] == 0  # FAULT
    code, out = run(ch, "config", "set", "kp=3")
    assert code == 1 and "only in IDLE" in out and "FAULT" in out and "sandbot clear" in out
    assert emu.firmware.config(0).kp != 3
    assert run(ch, "clear")[0] == 0
