"""SandBot motor-controller firmware, as it runs on the (emulated) board.

This package is the device under test. It never imports ``host_tools``.
"""

from pathlib import Path

#: The CAN protocol definition shared by firmware and host (the single source of truth).
DBC_PATH = Path(__file__).resolve().parent.parent / "dbc" / "sandbot.dbc"
