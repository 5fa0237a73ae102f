"""The pytest plugin and context manager users test their own host code with."""

from __future__ import annotations

import can
import pytest

from firmware.states import State
from host_tools import protocol as hp
from host_tools.testing import SandbotBench, sandbot_bench

README_EXAMPLE = """
import pytest
from firmware.states import State


@pytest.mark.sandbot(pace="unpaced", terrain="aniso")
def test_my_host_code_walks_sgk(sandbot_emulator, sandbot_client):
    sandbot_client.set_gait(1.1, -0.5, 0.45, 8.0)  # your scheduler here
    sandbot_client.start()
    sandbot_emulator.wait_cycles(2)
    assert sandbot_emulator.state() == State.RUN
    assert sandbot_emulator.body_position_m() > 0.05  # it walked on the grains
"""


def test_the_readme_example_passes_through_the_plugin(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(README_EXAMPLE)
    # installed, the plugin loads by its pytest11 entry point (naming it again with -p would
    # register it twice); a plain checkout without the entry point names it
    from importlib.metadata import entry_points

    installed = any(ep.name == "sandbot" for ep in entry_points(group="pytest11"))
    load = [] if installed else ["-p", "host_tools.testing"]
    result = pytester.runpytest_subprocess(*load, "--strict-markers", "-q")
    result.assert_outcomes(passed=1)


def test_manual_pace_is_lockstep_with_sans_io_frames() -> None:
    with sandbot_bench(pace="manual") as bench, bench.bus() as bus:
        bench.advance(0.01)  # BOOT -> IDLE
        assert bench.state() == State.IDLE and bench.time_s == pytest.approx(0.01)
        bus.send(hp.build_gait(1.1, -0.5, 0.45, 8.0, seq=1))
        bench.advance(0.005)
        acks = [hp.parse(m) for m in iter(lambda: bus.recv(0), None)]
        ack = next(a for a in acks if isinstance(a, hp.Ack))
        assert ack.result.name == "ACCEPTED" and ack.has_gait
        with pytest.raises(RuntimeError, match="pace='manual'"):
            SandbotBench.advance(_realtime_stub(), 1.0)


def _realtime_stub() -> SandbotBench:
    stub = SandbotBench.__new__(SandbotBench)
    stub.pace = "realtime"
    return stub


def test_two_nodes_and_bad_settings() -> None:
    with sandbot_bench(nodes=2) as bench, bench.client(node=2) as c:
        assert c.read_device_info().node_id == 2
        bench.wait_state(State.IDLE, node=2)
    with pytest.raises(ValueError, match="pace must be one of realtime, unpaced, manual"):
        SandbotBench(pace="fast")
    with pytest.raises(ValueError, match="terrain must be one of none, aniso, iso"):
        SandbotBench(terrain="mud")
    assert can.Bus  # python-can stays the user's bus library
