"""The emulator on SocketCAN (vcan0), driven by the client on a second socket.

Set up on Linux: ``sudo modprobe vcan && sudo ip link add dev vcan0 type vcan &&
sudo ip link set up vcan0``. Skipped (with the reason) where vcan0 does not exist.
"""

from __future__ import annotations

import sys
import threading
from pathlib import Path

import pytest

from firmware.config import PRESETS
from firmware.states import State

HAVE_VCAN = sys.platform.startswith("linux") and Path("/sys/class/net/vcan0").exists()
pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(
        not HAVE_VCAN, reason="no vcan0 interface (see this module's docstring to create one)"
    ),
]


def test_client_drives_the_emulator_over_vcan0() -> None:
    import can

    from firmware.emulator import Emulator
    from host_tools.client import SandbotClient
    from host_tools.transports import open_bus

    emu_bus = can.Bus(interface="socketcan", channel="vcan0")
    emu = Emulator(bus=emu_bus)
    stop = threading.Event()
    thread = threading.Thread(target=emu.run_realtime, args=(30.0, stop))
    thread.start()
    try:
        bus = open_bus("socketcan", "vcan0", node_id=1)
        try:
            with SandbotClient(bus) as c:
                assert c.set_gait(PRESETS["sgk"]).accepted
                c.start()
                assert c.wait_state(State.RUN, timeout=3.0).state == State.RUN
                assert c.telemetry.get(timeout=1.0) is not None
        finally:
            bus.shutdown()
    finally:
        stop.set()
        thread.join(5)
        emu.close()
        emu_bus.shutdown()
