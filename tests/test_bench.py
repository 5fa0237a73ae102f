"""The test bench in the emulator: terrain under the legs, BENCH_BODY on the bus beside the
robot's frames (never taken by the board), and `sandbot speed` comparing the two."""

from __future__ import annotations

import threading

import can
import pytest
from click.testing import CliRunner

from firmware.emulator import Emulator
from firmware.states import State
from host_tools.bench import start_bench
from host_tools.bench_frame import build_bench_body, decode_bench_body, is_bench_frame
from host_tools.busview import BusView
from host_tools.cli.main import main
from host_tools.client import SandbotClient
from host_tools.protocol import ClockSample


def test_bench_frame_round_trip_and_saturation() -> None:
    msg = build_bench_body(1.2345, 0.0832, 70_001, node=3)
    assert msg.is_extended_id and msg.arbitration_id == 0x1BE0003 and is_bench_frame(msg)
    v = decode_bench_body(msg)
    assert v["position_m"] == pytest.approx(1.2345) and v["speed_m_s"] == pytest.approx(0.0832)
    assert v["tick_lo"] == 70_001 % 65536
    assert decode_bench_body(build_bench_body(0, 99.0, 0))["speed_m_s"] == pytest.approx(3.2767)


def test_sgk_walks_on_the_bench_and_the_board_never_takes_its_frames() -> None:
    ch = "bench-walk"
    emu = Emulator(channel=ch)
    bench = start_bench(emu, "aniso", None)  # frames built here, sent by the test
    stop = threading.Event()

    def board() -> None:
        while not stop.is_set():
            emu.step(20)

    t = threading.Thread(target=board)
    view = BusView()
    with (
        can.Bus(interface="virtual", channel=ch) as host,
        can.Bus(interface="virtual", channel=ch) as bench_bus,
    ):
        t.start()
        try:
            with SandbotClient(host, ack_timeout_s=5.0) as client:
                client.wait_state(State.IDLE, timeout=10)
                client.configure_comm(telemetry_hz=100, watchdog_timeout_ms=0)  # unpaced
                client.set_gait(1.1, -0.5, 0.45, 8.0)
                client.start()
                first: int | None = None
                while True:  # two whole gait cycles (CLOCK_TELEM's cycle counter)
                    s = client.telemetry.get(timeout=5)
                    assert s is not None
                    if isinstance(s.record, ClockSample):
                        first = s.record.cycle_count if first is None else first
                        if s.record.cycle_count - first >= 2:
                            break
                for msg in bench.messages():
                    bench_bus.send(msg)
                    view.feed(msg)
                rx_before = client.counters.rx_frames if client.counters else 0
                for _ in range(20):
                    for msg in bench.messages():
                        bench_bus.send(msg)
                client.wait_status(timeout=2)
                client.wait_status(timeout=2)
                assert client.counters is not None
                # 20 bench frames went by: the board took none of them (only heartbeats)
                assert client.counters.cmd_rejected == 0
                assert client.counters.rx_frames - rx_before < 20
        finally:
            stop.set()
            t.join(5)
            bench.close()
            emu.close()
    body = view.snapshot()["nodes"][0]["body"]
    assert body["position_m"] > 0.05  # walked forward on the grains


def test_emulate_rejects_an_unknown_terrain() -> None:
    r = CliRunner().invoke(main, ["emulate", "--terrain", "mud"])
    assert r.exit_code == 2 and "'aniso', 'iso', 'none'" in r.output
