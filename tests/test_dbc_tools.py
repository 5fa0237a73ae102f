"""The DBC as other tools read it: unique signal names, multiplexed motor telemetry, the
attributes canmatrix's exporters need, and a round trip through canmatrix to ARXML and KCD
that cantools loads back."""

from __future__ import annotations

import collections
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import cantools
import pytest

import firmware
from firmware import dbc

DB = dbc.database()
ROOT = Path(__file__).resolve().parents[1]


def test_every_signal_name_is_unique_across_the_dbc() -> None:
    names = collections.Counter(s.name for m in DB.messages for s in m.signals)
    assert [n for n, k in names.items() if k > 1] == []


def test_motor_telemetry_is_multiplexed_on_the_motor_index() -> None:
    mt = DB.get_message_by_name("MOTOR_TELEM")
    assert mt.is_multiplexed()
    for i in range(6):
        data = mt.encode(
            {"MotorIndex": i, f"LegAngle{i}": 1.0, f"Pwm{i}": 0.5}
            | {f"{n}{i}": 0 for n in ("LegVelocity", "TickLo", "TrackingError")}
        )
        decoded = mt.decode(data, decode_choices=False)
        assert set(decoded) == {"MotorIndex"} | {
            f"{n}{i}" for n in ("Pwm", "LegVelocity", "TickLo", "LegAngle", "TrackingError")
        }  # a tool shows motor i's row and plots LegAngle{i} apart from the other legs


def test_versions_are_one_source() -> None:
    assert DB.version == "sandbot-4" and dbc.dbc_version() == 4
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert ".".join(map(str, firmware.FIRMWARE_VERSION)) == project["version"]


def test_the_dbc_defines_the_attributes_exporters_need() -> None:
    text = dbc.DBC_PATH.read_text()
    for attr in ("GenMsgCycleTime", "GenMsgSendType", "GenMsgDelayTime",
                 "GenMsgStartDelayTime", "GenMsgNrOfRepetition", "GenSigStartValue"):  # fmt: skip
        assert re.search(rf'BA_DEF_ (BO_|SG_) +"{attr}"', text), attr
        assert re.search(rf'BA_DEF_DEF_ +"{attr}"', text), attr


def _canconvert(tmp_path: Path, suffix: str, *options: str) -> Path:
    pytest.importorskip("canmatrix")
    out = tmp_path / f"sandbot{suffix}"
    exe = shutil.which("canconvert") or ""
    cmd = [exe] if exe else [sys.executable, "-m", "canmatrix.cli.convert"]
    subprocess.run([*cmd, *options, str(dbc.DBC_PATH), str(out)], check=True, capture_output=True)
    return out


def _same_layout(other: cantools.database.can.Database, strict_mux: bool) -> None:
    for m in DB.messages:
        o = other.get_message_by_frame_id(m.frame_id)
        assert o.length == m.length
        mine = {s.name: (s.start, s.length, s.is_signed) for s in m.signals}
        theirs = {s.name: (s.start, s.length, s.is_signed) for s in o.signals}
        assert theirs == mine, m.name
        for s in m.signals:  # canmatrix writes scales with 6 significant digits
            if not strict_mux:
                break  # canmatrix's ARXML compu methods do not keep every scale
            assert o.get_signal_by_name(s.name).scale == pytest.approx(s.scale, rel=1e-5)
        if strict_mux:
            assert o.is_multiplexed() == m.is_multiplexed(), m.name


def test_canmatrix_kcd_export_loads_back_in_cantools(tmp_path: Path) -> None:
    kcd = cantools.database.load_file(str(_canconvert(tmp_path, ".kcd")), strict=True)
    _same_layout(kcd, strict_mux=True)


def test_canmatrix_arxml_export_loads_back_in_cantools(tmp_path: Path) -> None:
    """canmatrix 1.3 writes AUTOSAR 4 base types without BASE-TYPE-ENCODING, which cantools
    requires, flattens multiplexed frames (MOTOR_TELEM's six motors overlap) and does not
    keep every signal's scale in its compu methods (which ones varies from run to run): the
    first is filled in here as AUTOSAR's NONE / 2C, and the ARXML is loaded non-strict.
    Both are gaps between the two tools, not in the DBC (KCD keeps everything)."""
    path = _canconvert(tmp_path, ".arxml")
    text = path.read_text()
    pattern = r"<SHORT-NAME>(\w+)</SHORT-NAME>\s*<CATEGORY>FIXED_LENGTH</CATEGORY>\s*<BASE-TYPE-SIZE>\d+</BASE-TYPE-SIZE>(?!\s*<BASE-TYPE-ENCODING)"

    def encoding(m: re.Match[str]) -> str:
        kind = "2C" if m.group(1).startswith("sint") else "NONE"
        return m.group(0) + f"<BASE-TYPE-ENCODING>{kind}</BASE-TYPE-ENCODING>"

    path.write_text(re.sub(pattern, encoding, text))
    arxml = cantools.database.load_file(str(path), strict=False)
    _same_layout(arxml, strict_mux=False)  # ids, lengths, names, bit positions, signedness


def test_canmatrix_fibex_export_succeeds(tmp_path: Path) -> None:
    assert _canconvert(tmp_path, ".xml").stat().st_size > 0  # GenMsgDelayTime and friends
