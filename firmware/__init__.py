"""SandBot motor-controller firmware, as it runs on the (emulated) board.

This package is the device under test. It never imports ``host_tools``.
"""

from firmware.dbc import DBC_PATH

#: Firmware version (major, minor, patch), reported in BOARD_INFO page DEVICE_INFO; the
#: package version in pyproject.toml is the same (a test checks it).
FIRMWARE_VERSION = (0, 3, 0)

__all__ = ["DBC_PATH", "FIRMWARE_VERSION"]
