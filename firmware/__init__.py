"""SandBot motor-controller firmware, as it runs on the (emulated) board.

This package is the device under test. It never imports ``host_tools``.
"""

from pathlib import Path

#: the CAN protocol, package data (``dbc/sandbot.dbc`` links to it); defined here, not in
#: :mod:`firmware.dbc`, so that importing any firmware module does not load cantools
DBC_PATH = Path(__file__).resolve().parent / "data" / "sandbot.dbc"

#: Firmware version (major, minor, patch), reported in BOARD_INFO page DEVICE_INFO; the
#: package version in pyproject.toml is the same (a test checks it).
FIRMWARE_VERSION = (0, 4, 0)

__all__ = ["DBC_PATH", "FIRMWARE_VERSION"]
