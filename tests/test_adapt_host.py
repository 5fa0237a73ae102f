"""The host's side of issue 23: LOAD_TELEM and the new GAIT_STATUS fields decoded (one frame
and whole logs), shown by ``monitor``, kept by ``record``, drawn by ``plot``; and
``SandbotClient.set_adaptive`` refused and accepted by an emulated board as GAIT_CMD is.

Logs are written from cantools-encoded frames (no stroke of a real classifier is needed)."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import matplotlib.image as mpimg
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from rich.console import Console
from test_speed_log import DB, PAPER, telemetry_frames, write_log

from firmware.adapt import FULL_BOX_RAWS
from firmware.config import PRESETS
from firmware.states import ResultCode, State
from host_tools.cli.main import main
from host_tools.cli.monitor import MonitorView, render_view
from host_tools.client import frames as hp
from host_tools.client.rejection import rejected
from host_tools.client.sandbot_client import CommandRejected, SandbotClient
from host_tools.logs.messages import GroundClass, LoadSample, StrokeEvent
from host_tools.logs.plot import PANELS
from host_tools.logs.recorder import record
from host_tools.logs.telemetry import read_log
from host_tools.testing import SandbotBench, sandbot_bench

LOAD = DB.get_message_by_name("LOAD_TELEM")
GAIT_STATUS = DB.get_message_by_name("GAIT_STATUS")
CLOCK_ID = DB.get_message_by_name("CLOCK_TELEM").frame_id
ADAPT_TYPE = hp.MSG_TYPE["ADAPT_CMD"]
#: the stroke classes the synthetic log cycles through
CLASSES = (GroundClass.SOLID, GroundClass.FLUID, GroundClass.NO_CONTACT)
STROKE_EVERY = 25  # a stroke event after every this many CLOCK_TELEM, legs in turn


def _msg(message, data: bytes, node: int = 1, stamp: float = 0.0) -> can.Message:
    return can.Message(
        arbitration_id=message.frame_id - 1 + node, data=data, is_extended_id=False,
        timestamp=stamp,
    )  # fmt: skip


def torque_at(leg: int, tick: int) -> float:
    """[N m] the synthetic load of ``leg`` at ``tick``, on the DBC's 0.001 N m grid."""
    return round(0.4 * (leg + 1) * math.sin(2 * math.pi * tick / 785), 3)


def phase_at(leg: int, tick: int) -> int:
    return (tick // 100 + leg) % 3


def with_load(base: list[can.Message], node: int = 1) -> list[can.Message]:
    """``base`` with LOAD_TELEM after every CLOCK_TELEM (pages LEGS_0_2 and LEGS_3_5), a
    stroke event with every STROKE_EVERY-th (legs in turn, CLASSES in turn) and every
    GAIT_STATUS made sandbot-4's: the adaptive mode on in the second half (table bin 5),
    theta_s 0.01 rad lower at each frame of it, GaitChanges counting each change."""
    n_gait = sum(1 for m in base if m.arbitration_id == GAIT_STATUS.frame_id - 1 + node)
    out: list[can.Message] = []
    k_gait, k_clock, changes, strokes = 0, 0, 1, 0
    for m in base:
        if m.arbitration_id == GAIT_STATUS.frame_id - 1 + node:
            v = GAIT_STATUS.decode(m.data, decode_choices=False)
            on = k_gait >= n_gait // 2
            if on:
                v["ActiveThetaS"] = round(v["ActiveThetaS"] - 0.01 * (k_gait - n_gait // 2), 3)
                changes += 1
            v |= {"GaitAdaptive": int(on), "GaitTableBin": 5 if on else 0, "GaitChanges": changes}
            out.append(_msg(GAIT_STATUS, GAIT_STATUS.encode(v), node, m.timestamp))
            k_gait += 1
            continue
        out.append(m)
        if m.arbitration_id != CLOCK_ID - 1 + node:
            continue
        tick = int.from_bytes(m.data[:2], "little")
        for page, legs in ((0, (0, 1, 2)), (1, (3, 4, 5))):
            v = {"LoadPage": page, f"LoadTickLo{page}": tick}
            for leg in legs:
                v[f"LoadTorque{leg}"] = torque_at(leg, tick)
                v[f"LoadPhase{leg}"] = phase_at(leg, tick)
            out.append(_msg(LOAD, LOAD.encode(v), node, m.timestamp + 1e-5))
        k_clock += 1
        if k_clock % STROKE_EVERY == 1:
            leg, cls = strokes % 6, CLASSES[strokes % len(CLASSES)]
            v = {"LoadPage": 2, "StrokeLeg": leg, "GroundClass": int(cls),
                 "Resistance": 40.0 + leg, "SolidScore": 0.25, "StrokeTickLo": tick,
                 "StrokeCount": strokes // 6 + 1, "TableBin": 5}  # fmt: skip
            out.append(_msg(LOAD, LOAD.encode(v), node, m.timestamp + 2e-5))
            strokes += 1
    return out


@pytest.fixture(scope="module")
def base() -> list[can.Message]:
    return telemetry_frames(PAPER[:1], cycles=2.0)  # HGK, 2 cycles at 100 Hz


@pytest.fixture(scope="module")
def load_log(tmp_path_factory: pytest.TempPathFactory, base: list[can.Message]) -> Path:
    return write_log(tmp_path_factory.mktemp("load") / "load.log", with_load(base))


# -- decoding: one frame ----------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    page=st.sampled_from([0, 1]),
    tick=st.integers(0, 65535),
    raws=st.lists(st.tuples(st.integers(-4096, 4095), st.integers(0, 2)), min_size=3, max_size=3),
)
def test_a_load_page_round_trips(page: int, tick: int, raws: list[tuple[int, int]]) -> None:
    legs = (0, 1, 2) if page == 0 else (3, 4, 5)
    v: dict[str, float] = {"LoadPage": page, f"LoadTickLo{page}": tick}
    for leg, (raw, phase) in zip(legs, raws, strict=True):
        v[f"LoadTorque{leg}"], v[f"LoadPhase{leg}"] = raw / 1000, phase
    rec = hp.parse(_msg(LOAD, LOAD.encode(v), node=3))
    assert isinstance(rec, LoadSample) and rec.node_id == 3 and rec.tick_lo == tick
    assert rec.legs == legs
    assert rec.torque == pytest.approx([r / 1000 for r, _ in raws], abs=1e-12)
    assert rec.phase == tuple(p for _, p in raws)
    assert [leg for leg, _, _ in rec.per_leg()] == list(legs)


@pytest.mark.parametrize("cls", list(GroundClass))
def test_a_stroke_event_round_trips(cls: GroundClass) -> None:
    v = {"LoadPage": 2, "StrokeLeg": 4, "GroundClass": int(cls), "Resistance": 63.5,
         "SolidScore": -0.125, "StrokeTickLo": 65535, "StrokeCount": 255, "TableBin": 7}  # fmt: skip
    rec = hp.parse(_msg(LOAD, LOAD.encode(v)))
    assert rec == StrokeEvent(1, 4, cls, 63.5, -0.125, 65535, 255, 7)
    assert rec.class_name == cls.name


def test_gait_status_carries_the_adaptive_mode_and_a_sandbot_3_frame_still_decodes() -> None:
    v = {"ActiveThetaS": 0.85, "ActiveTheta0": -0.13, "ActiveDutyCycle": 0.56,
         "ActiveOmega": 8.0, "GaitAdaptive": 1, "GaitTableBin": 6, "ActiveGaitSeq": 9,
         "GaitChanges": 200}  # fmt: skip
    data = GAIT_STATUS.encode(v)
    rec = hp.parse(_msg(GAIT_STATUS, data))
    assert isinstance(rec, hp.GaitStatus)
    assert (rec.adaptive, rec.table_bin, rec.changes, rec.gait_seq) == (True, 6, 200, 9)
    old = GAIT_STATUS.encode(v | {"GaitAdaptive": 0, "GaitTableBin": 0})[:7]  # sandbot-3
    rec = hp.parse(_msg(GAIT_STATUS, old))
    assert isinstance(rec, hp.GaitStatus) and rec.changes is None and not rec.adaptive
    assert (rec.theta_s, rec.theta_0, rec.d_c, rec.seq) == (0.85, -0.13, 0.56, 9)
    assert hp.parse(_msg(GAIT_STATUS, old[:6])) is None  # shorter than it ever was


def test_the_adapt_counter_page_decodes() -> None:
    info = DB.get_message_by_name("BOARD_INFO")
    data = info.encode({"InfoPage": hp.PAGES["ADAPT"], "SeqAdapt": 17, "SeqValidAdapt": 1})
    rec = hp.parse(_msg(info, data))
    assert rec == hp.AdaptSequences(1, {ADAPT_TYPE: 17})
    assert (
        hp.COUNTER_PAGE[ADAPT_TYPE] == "ADAPT"
        and hp.COUNTER_PAGE[hp.MSG_TYPE["GAIT_CMD"]] == "SEQUENCES"
    )


# -- decoding: a log --------------------------------------------------------------------------
def test_a_log_with_load_telem_reads_per_leg_load_strokes_and_the_gait_trace(
    load_log: Path, base: list[can.Message]
) -> None:
    log = read_log(load_log)
    frames = list(can.LogReader(str(load_log)))
    clock_ticks = [
        int.from_bytes(m.data[:2], "little") for m in frames if m.arbitration_id == CLOCK_ID
    ]
    assert log.has_load and log.undecodable == 0
    for leg in range(6):
        samples = log.load[leg]
        assert samples.tick.size == len(clock_ticks)
        lo = (samples.tick % 65536).tolist()
        assert lo == clock_ticks  # one sample per CLOCK_TELEM, in tick order
        want = [torque_at(leg, t) for t in clock_ticks]
        np.testing.assert_allclose(samples.torque_n_m, want, atol=1e-9)
        assert samples.phase.tolist() == [phase_at(leg, t) for t in clock_ticks]
        np.testing.assert_allclose(samples.t_s, samples.tick * 1e-3)
    s = log.strokes
    n_strokes = len(clock_ticks[::STROKE_EVERY])
    assert s.tick.size == n_strokes > 6
    assert s.leg.tolist() == [k % 6 for k in range(n_strokes)]
    assert s.ground_class.tolist() == [int(CLASSES[k % 3]) for k in range(n_strokes)]
    assert s.resistance_n_m.tolist() == [40.0 + k % 6 for k in range(n_strokes)]
    assert (s.tick % 65536).tolist() == clock_ticks[::STROKE_EVERY] and (s.table_bin == 5).all()
    g = log.gait_trace
    assert g.has_changes and g.t_s.size == sum(1 for m in frames if m.arbitration_id == 0x0B1)
    assert np.all(np.diff(g.t_s) >= 0) and np.all(np.diff(g.changes) >= 0)
    half = g.t_s.size // 2
    assert not g.adaptive[:half].any() and g.adaptive[half:].all()
    assert g.theta_s[-1] < g.theta_s[0] and set(g.table_bin[half:].tolist()) == {5}
    # the legs' telemetry is what the same log without LOAD_TELEM gives
    plain = read_log(write_log(load_log.with_name("plain.log"), base))
    for a, b in zip(log.legs, plain.legs, strict=True):
        np.testing.assert_array_equal(a.angle_rad, b.angle_rad)
    assert log.gaits.keys() == plain.gaits.keys()


def test_a_log_of_sandbot_3_frames_reads_as_before(tmp_path: Path, base: list[can.Message]) -> None:
    old = sandbot_3(base)
    assert all(len(m.data) == 7 for m in old if m.arbitration_id == GAIT_STATUS.frame_id)
    then, now = (
        read_log(write_log(tmp_path / "old.log", old)),
        read_log(write_log(tmp_path / "new.log", base)),
    )
    assert then.undecodable == 0 and then.gaits == now.gaits and then.warnings == now.warnings
    for a, b in zip(then.legs, now.legs, strict=True):
        np.testing.assert_array_equal(a.angle_rad, b.angle_rad)
        np.testing.assert_array_equal(a.gait_seq, b.gait_seq)
    assert not then.has_load and then.strokes.tick.size == 0
    assert not then.gait_trace.has_changes and (then.gait_trace.changes == -1).all()
    np.testing.assert_array_equal(then.gait_trace.theta_s, now.gait_trace.theta_s)


def sandbot_3(frames: list[can.Message]) -> list[can.Message]:
    """``frames`` as a sandbot-3 board sent them: GAIT_STATUS 7 bytes (no GaitChanges)."""
    return [
        can.Message(arbitration_id=m.arbitration_id, data=m.data[:7], is_extended_id=False,
                    timestamp=m.timestamp)
        if m.arbitration_id == GAIT_STATUS.frame_id else m
        for m in frames
    ]  # fmt: skip


# -- record, monitor, plot --------------------------------------------------------------------
def test_record_keeps_load_telem_and_the_file_decodes_it(
    tmp_path: Path, base: list[can.Message]
) -> None:
    frames = with_load(base)[:3000]
    out = tmp_path / "rec.blf"
    with (
        can.Bus(interface="virtual", channel="adapt-record") as rx,
        can.Bus(interface="virtual", channel="adapt-record") as tx,
    ):
        for m in frames:
            tx.send(m)
        stop = threading.Event()
        stop.set()
        result = record(rx, out, stop=stop)
    assert result.frames == len(frames)
    log = read_log(out)
    n_load = sum(1 for m in frames if m.arbitration_id == LOAD.frame_id and m.data[0] & 7 == 0)
    assert log.has_load and log.load[0].tick.size == n_load > 0
    assert log.strokes.tick.size == sum(
        1 for m in frames if m.arbitration_id == LOAD.frame_id and m.data[0] & 7 == 2
    )


def test_monitor_shows_load_strokes_and_the_adaptive_mode(load_log: Path) -> None:
    r = CliRunner().invoke(main, ["monitor", "--replay", str(load_log), "--once", "--json"])
    assert r.exit_code == 0, r.output
    (node,) = json.loads(r.stdout)["nodes"]
    assert node["state"] == "RUN" and node["gait"] is not None  # the existing keys stay
    frames = list(can.LogReader(str(load_log)))
    last_tick = [
        int.from_bytes(m.data[:2], "little") for m in frames if m.arbitration_id == CLOCK_ID
    ][-1]
    for leg, entry in enumerate(node["load"]):
        assert entry["leg"] == leg
        assert entry["load_n_m"] == pytest.approx(torque_at(leg, last_tick), abs=1e-9)
        assert entry["load_phase"] == ("AIR", "SLOW", "FAST")[phase_at(leg, last_tick)]
    log = read_log(load_log)
    for leg, entry in enumerate(node["load"]):
        k = np.flatnonzero(log.strokes.leg == leg)[-1]  # the leg's last stroke
        assert entry["stroke"]["class"] == GroundClass(int(log.strokes.ground_class[k])).name
        assert entry["stroke"]["resistance_n_m"] == 40.0 + leg
    assert node["adaptive"] == {
        "on": True,
        "table_bin": 5,
        "changes": int(log.gait_trace.changes[-1]),
    }

    view = MonitorView()
    for msg in frames:
        view.feed(msg)
    console = Console(record=True, width=120)
    console.print(render_view(view, "test"))
    text = console.export_text()
    assert "node 1 RUN" in text  # the existing screen first
    assert "node 1 load and ground  adaptive mode: ON, table bin 5" in text
    assert "SOLID" in text and "FLUID" in text and "resistance [N/m]" in text


def test_monitor_of_an_old_log_adds_empty_keys(tmp_path: Path, base: list[can.Message]) -> None:
    log = write_log(tmp_path / "old.log", sandbot_3(base))
    r = CliRunner().invoke(main, ["monitor", "--replay", str(log), "--once", "--json"])
    assert r.exit_code == 0, r.output
    (node,) = json.loads(r.stdout)["nodes"]
    assert all(e["load_n_m"] is None and e["stroke"] is None for e in node["load"])
    assert node["adaptive"] == {"on": False, "table_bin": 0, "changes": None}
    r = CliRunner().invoke(main, ["monitor", "--replay", str(log), "--once"])
    assert r.exit_code == 0 and "load and ground" not in r.output


def test_plot_adds_the_load_and_gait_panels(load_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "load.png"
    r = CliRunner().invoke(
        main, ["plot", str(load_log), "--out", str(out), "--dpi", "50", "--json"]
    )
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    log = read_log(load_log)
    assert info["panels"] == [*PANELS, "load", "gait"]
    assert info["load_samples_per_leg"] == [int(leg.tick.size) for leg in log.load]
    assert info["strokes"] == {
        c.name: int((log.strokes.ground_class == int(c)).sum()) for c in CLASSES
    }
    assert info["gait_samples"] == log.gait_trace.t_s.size
    assert info["samples_per_leg"] == [int(leg.tick.size) for leg in log.legs]  # kept
    img = mpimg.imread(out)
    assert img.shape[:2] == (info["height_px"], info["width_px"])
    assert info["height_px"] > 550  # taller than the five panels' 550 px at 50 dpi


def test_plot_of_a_log_without_load_is_unchanged(tmp_path: Path, base: list[can.Message]) -> None:
    out = tmp_path / "plain.png"
    log = write_log(tmp_path / "plain.log", base)
    r = CliRunner().invoke(main, ["plot", str(log), "--out", str(out), "--dpi", "50", "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["panels"] == list(PANELS) and (info["width_px"], info["height_px"]) == (550, 550)
    assert info["load_samples_per_leg"] == [] and info["strokes"] == {}


# -- set_adaptive: the frames, the words, and an emulated board --------------------------------
def test_set_adaptive_checks_every_value_before_sending_anything() -> None:
    with (
        can.Bus(interface="virtual", channel="adapt-nobody") as bus,
        SandbotClient(bus, ack_timeout_s=0.05, heartbeat=False, retries=0) as c,
    ):
        # a board would be asked first: ProtocolError (not CommandTimeout) says nothing was sent
        with pytest.raises(hp.ProtocolError, match=r"theta_s_hi must be in \[0, 2\] rad"):
            c.set_adaptive(True, theta_s=(0.5, 2.5))
        with pytest.raises(hp.ProtocolError, match=r"max_step_d_c must be in \[0.005, 0.315\]"):
            c.set_adaptive(True, theta_s=(0.5, 1.5), max_step=(0.1, 0.1, 0.5))
        with pytest.raises(hp.ProtocolError, match=r"d_c must be a \(lo, hi\) pair"):
            c.set_adaptive(True, d_c=0.5)  # type: ignore[arg-type]
        with pytest.raises(TypeError, match="takes no bounds"):
            c.set_adaptive(False, theta_s=(0.5, 1.5))
        with pytest.raises(TypeError, match="True or False"):
            c.set_adaptive(1)  # type: ignore[arg-type]
        assert c.last_attempts == 0 and c.acks_received == 0


def test_the_defaults_are_the_full_gait_box_and_the_firmwares_steps() -> None:
    assert hp.ADAPT_FULL_BOX == {"theta_s": (0.0, 2.0), "theta_0": (-2.0, 2.0), "d_c": (0.05, 0.95)}
    assert hp.ADAPT_DEFAULT_STEP == (0.2, 0.2, 0.05)
    msg = hp.build_adapt_steps(True, hp.ADAPT_FULL_BOX["d_c"], hp.ADAPT_DEFAULT_STEP, 7)
    sent = hp.sent_values(msg)
    assert sent == {"d_c_lo": 0.05, "d_c_hi": 0.95, "max_step_theta_s": 0.2,
                    "max_step_theta_0": 0.2, "max_step_d_c": 0.05, "enable": 1.0}  # fmt: skip
    assert msg.arbitration_id == 0x0F1 and msg.data[6] == 7


def _ack(result: ResultCode, values: dict[str, float], state: State = State.RUN) -> hp.Ack:
    return hp.Ack(1, ADAPT_TYPE, 3, result, 2, state, True, values=values)


@pytest.mark.parametrize(
    ("result", "values", "words"),
    [
        (ResultCode.THETA_S_OUT_OF_RANGE, {"theta_s_lo": 1.2, "theta_s_hi": 0.8},
         "theta_s_lo and theta_s_hi must be in [0, 2] rad with theta_s_lo <= theta_s_hi (got 1.2 > 0.8)"),
        (ResultCode.THETA_0_OUT_OF_RANGE, {"theta_s_lo": 0.0, "theta_s_hi": 2.0, "theta_0_lo": 1.0, "theta_0_hi": -1.0},
         "theta_0_lo and theta_0_hi must be in [-2, 2] rad with theta_0_lo <= theta_0_hi (got 1 > -1)"),
        (ResultCode.DUTY_OUT_OF_RANGE, {"d_c_lo": 0.7, "d_c_hi": 0.3, "enable": 1.0},
         "d_c_lo and d_c_hi must be in [0.05, 0.95] with d_c_lo <= d_c_hi (got 0.7 > 0.3)"),
        (ResultCode.THETA_S_OUT_OF_RANGE, {"d_c_lo": 0.3, "d_c_hi": 0.7, "enable": 1.0},
         "max_step_theta_s must be in [0.005, 1.275] rad"),
        (ResultCode.VALUE_OUT_OF_RANGE, {"d_c_lo": 0.3, "d_c_hi": 0.4, "enable": 1.0},
         "the gait in use must lie inside the box"),
    ],
)  # fmt: skip
def test_a_refusal_names_the_bound_or_step_and_its_range(
    result: ResultCode, values: dict[str, float], words: str
) -> None:
    text = str(rejected("ADAPT_CMD", _ack(result, values)))
    assert text.startswith(f"ADAPT_CMD (seq 3) rejected by node 1 in RUN: {result.name}: ")
    assert words in text


#: [s] failure guard only: how long a wait may take before the test calls it hung
GUARD_S = 10.0


def _until(what: str, done: Callable[[], object]) -> None:
    deadline = time.monotonic() + GUARD_S
    while not done():
        assert time.monotonic() < deadline, f"gave up waiting for {what}"
        time.sleep(0.02)


class Board:
    """The plugin's bench (a real-time board on its own virtual channel) and a client."""

    def __init__(self, bench: SandbotBench) -> None:
        self.bench = bench
        self.fw = bench.emulator.firmware
        self.bus = bench.bus()


@pytest.fixture
def board() -> Iterator[Board]:
    with sandbot_bench() as bench:
        b = Board(bench)
        try:
            yield b
        finally:
            b.bus.shutdown()


def test_enable_is_refused_outside_run_accepted_in_run_and_disable_accepted_in_idle(
    board: Board,
) -> None:
    with SandbotClient(board.bus) as c:
        c.set_gait(PRESETS["hgk"])
        with pytest.raises(CommandRejected, match="WRONG_STATE") as info:
            c.set_adaptive(True)
        assert info.value.reason == ResultCode.WRONG_STATE and info.value.state == State.IDLE
        assert info.value.message_name == "ADAPT_CMD" and "in RUN or STAND" in info.value.detail
        assert info.value.ack.msg_type == ADAPT_TYPE and not board.fw.adapt_on[0]
        c.run()
        ack = c.set_adaptive(True, theta_s=(0.5, 1.5), theta_0=(-0.5, 0.5), d_c=(0.2, 0.8),
                             max_step=(0.1, 0.05, 0.02))  # fmt: skip
        assert ack.accepted and ack.msg_type == ADAPT_TYPE and ack.state == State.RUN
        assert ack.values == {
            "theta_s_lo": 0.5, "theta_s_hi": 1.5, "theta_0_lo": -0.5, "theta_0_hi": 0.5,
            "d_c_lo": 0.2, "d_c_hi": 0.8, "max_step_theta_s": 0.1, "max_step_theta_0": 0.05,
            "max_step_d_c": 0.02, "enable": 1.0,
        }  # fmt: skip
        c.wait_after(ack)
        assert board.fw.adapt_on[0] == 1
        assert board.fw.adapt_box(0).tolist() == [500, 1500, -500, 500, 200, 800]
        _until("a GAIT_STATUS showing the mode", lambda: c.gait_status and c.gait_status.adaptive)
        # the monitor on the same bus sees the mode and the board's load telemetry
        args = ["monitor", "--once", "--json", "--timeout", "0.5", "--interface", "virtual",
                "--channel", board.bench.channel]  # fmt: skip
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 0, r.output
        (node,) = json.loads(r.stdout)["nodes"]
        assert node["adaptive"]["on"] is True and node["state"] == "RUN"
        assert all(isinstance(e["load_n_m"], float) for e in node["load"])
        # both pages took a counter of ADAPT_CMD's own, one after the other
        assert c.read_sequences(ADAPT_TYPE).last[ADAPT_TYPE] == ack.seq
        off = c.set_adaptive(False)
        assert off.accepted and off.seq == (ack.seq + 1) & 0xFF and off.values["enable"] == 0.0
        c.wait_after(off)
        assert not board.fw.adapt_on[0]
        assert c.rest().state == State.IDLE
        idle = c.set_adaptive(False)  # leaving is accepted in every state
        assert idle.accepted and idle.state == State.IDLE


def test_a_bad_box_is_refused_with_the_variables_code_and_changes_nothing(board: Board) -> None:
    with SandbotClient(board.bus) as c:
        c.set_gait(PRESETS["hgk"])
        c.run()
        with pytest.raises(CommandRejected, match="THETA_S_OUT_OF_RANGE") as info:
            c.set_adaptive(True, theta_s=(1.2, 0.8))
        assert info.value.reason == ResultCode.THETA_S_OUT_OF_RANGE
        assert "theta_s_lo and theta_s_hi must be in [0, 2] rad" in str(info.value)
        with pytest.raises(CommandRejected, match="DUTY_OUT_OF_RANGE") as info:
            c.set_adaptive(True, d_c=(0.8, 0.2))
        assert "d_c_lo and d_c_hi must be in [0.05, 0.95]" in str(info.value)
        c.wait_status()
        assert board.fw.adapt_box(0).tolist() == list(FULL_BOX_RAWS) and not board.fw.adapt_on[0]
        assert c.read_sequences(ADAPT_TYPE).last[ADAPT_TYPE] is None  # no counter consumed
        assert c.read_sequences().state == State.RUN
        c.rest()
