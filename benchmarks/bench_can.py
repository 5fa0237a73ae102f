"""CAN figures, printed (no asserts): command -> CMD_ACK round trip through the remote
interface, and decode rates of the firmware's DBC-derived codec against a plain cantools loop.

    python benchmarks/bench_can.py [--n 300]
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

import cantools

from firmware import protocol as P
from firmware.config import PRESETS
from firmware.emulator import Emulator
from host_tools import protocol as hp
from host_tools.client import SandbotClient
from host_tools.transports import RemoteBusServer, open_bus


def ack_round_trip(n: int) -> list[float]:
    channel = "bench-can"
    emu = Emulator(channel=channel)
    stop = threading.Event()
    thread = threading.Thread(target=emu.run_realtime, args=(600.0, stop))
    thread.start()
    server = RemoteBusServer("ws://127.0.0.1:0/", interface="virtual", channel=channel)
    bus = open_bus("remote", server.url, node_id=1)
    rtts = []
    try:
        with SandbotClient(bus) as client:
            for _ in range(n):
                t0 = time.perf_counter()
                client.set_gait(PRESETS["sgk"])
                rtts.append(time.perf_counter() - t0)
    finally:
        bus.shutdown()
        server.close()
        stop.set()
        thread.join(5)
        emu.close()
    return rtts


def decode_rates(n: int) -> dict[str, float]:
    db = cantools.database.load_file(str(P.DBC_PATH), strict=True)
    layout = P.MOTOR_TELEM
    payload = P.pack(layout, (3, -120, 300, 4242, -12345, 17))
    msg = db.get_message_by_name("MOTOR_TELEM")
    rates = {}
    t0 = time.perf_counter()
    for _ in range(n):
        msg.decode(payload, scaling=False, decode_choices=False)
    rates["cantools decode (raw)"] = n / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(n):
        msg.decode(payload)
    rates["cantools decode (scaled)"] = n / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(n):
        P.unpack(layout, payload)
    rates["firmware unpack (raw ints)"] = n / (time.perf_counter() - t0)
    raws = P.unpack(layout, payload)
    t0 = time.perf_counter()
    for _ in range(n):
        P.pack(layout, raws)
    rates["firmware pack (raw ints)"] = n / (time.perf_counter() - t0)
    import can

    m = can.Message(arbitration_id=0x0D1, data=payload, is_extended_id=False)
    t0 = time.perf_counter()
    for _ in range(n):
        hp.parse(m)
    rates["host parse -> MotorSample"] = n / (time.perf_counter() - t0)
    return rates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=300, help="round trips to time")
    args = ap.parse_args()
    rtts = sorted(ack_round_trip(args.n))
    ms = [1e3 * r for r in rtts]
    print(
        f"GAIT_CMD -> CMD_ACK through remote (1 kHz tick, n={len(ms)}): median {statistics.median(ms):.2f} ms, "
        f"p90 {ms[int(0.9 * len(ms))]:.2f} ms, p99 {ms[int(0.99 * len(ms)) - 1]:.2f} ms, max {ms[-1]:.2f} ms"
    )
    rates = decode_rates(100_000)
    base = rates["cantools decode (raw)"]
    for name, rate in rates.items():
        print(f"{name:<28} {rate / 1e3:8.0f} k/s  ({rate / base:.2f}x cantools raw decode)")


if __name__ == "__main__":
    main()
