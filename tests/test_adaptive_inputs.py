"""The classifier's and the adaptive mode's decisions depend only on the firmware's inputs
(issue 23, "Done when": the same encoder sequence with a different plant state behind it
gives the same gait).

One robot runs the mode over the alternating track on the batch rig, from HGK, for
SECONDS; every tick's encoder registers as the firmware read them (``counts_in``) and the
ticks its commands were staged on are recorded. They are replayed into (a) a board-less
firmware, and (b) the firmware of rigs whose plants differ (uniform packed grains; the
terrain off), their own motors driven by the firmware's PWM, the registers the firmware
reads overwritten with the recorded ones before each tick (the board recomputes its own
from its motors every step, so nothing else changes). Every decision is the same, tick for
tick. That no firmware module imports the plant is tests/test_layering.py's rule.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import cache

import numpy as np
import pytest
from adaptive_helpers import TRACK

from firmware.config import PRESETS, FirmwareConfig
from firmware.core import Firmware
from firmware.ground import FLUID, SOLID
from firmware.states import ModeRequest, ResultCode, State
from host_tools.hil.rig import BatchRig
from host_tools.plant.forces import ANISOTROPIC
from host_tools.plant.terrain import parse_track

CFG = FirmwareConfig(watchdog_timeout_ms=0)
SECONDS = 20
#: the mode's largest change per cycle (theta_s, theta_0 [rad], d_c)
STEP = (1.2, 0.6, 0.2)
#: the firmware state compared tick for tick: the decisions and what they rest on
FIELDS = (
    "gait_raws", "adapt_on", "adapt_bin", "gait_gen", "stroke_class", "stroke_k_q16",
    "stroke_count", "load_q24", "pwm_q15", "theta_ref_q24",
)  # fmt: skip

Command = tuple[str, object]


@dataclasses.dataclass
class Run:
    counts: np.ndarray  # (T, 6) the registers the firmware read, tick by tick
    commands: dict[int, list[Command]]  # staged before tick t
    codes: list[ResultCode]  # the commands' results, in order
    out: dict[str, np.ndarray]  # FIELDS, (T, ...) after each tick
    own: np.ndarray  # (T, 6) a rig's own registers before they were replaced (else empty)


def stage(fw: Firmware, cmd: Command) -> ResultCode:
    name, arg = cmd
    if name == "gait":
        return fw.stage_gait(0, PRESETS[str(arg)], 1)
    if name == "mode":
        return fw.stage_mode(0, ModeRequest(arg))
    return fw.stage_adapt(0, bool(arg), STEP)


def drive(
    fw: Firmware, tick: Callable[[int], None], ticks: int, commands: dict[int, list[Command]]
) -> tuple[dict[int, list[Command]], list[ResultCode], dict[str, np.ndarray]]:
    """``ticks`` ticks (``tick(t)``), the commands staged before their ticks; with no
    commands given, the recording's: HGK, STAND, RUN, and the mode on at the first tick in
    RUN. Returns the commands, their codes and FIELDS after every tick."""
    record = not commands
    staged: dict[int, list[Command]] = {}
    codes: list[ResultCode] = []
    rows: dict[str, list[np.ndarray]] = {f: [] for f in FIELDS}
    startup: dict[int, list[Command]] = {
        0: [("gait", "hgk")],
        1: [("mode", ModeRequest.STAND)],
        2: [("mode", ModeRequest.RUN)],
    }
    enabled = False
    for t in range(ticks):
        if record:
            todo = list(startup.get(t, []))
            if not enabled and fw.state[0] == State.RUN:
                todo.append(("adapt", True))
                enabled = True
        else:
            todo = commands.get(t, [])
        for cmd in todo:
            codes.append(stage(fw, cmd))
            staged.setdefault(t, []).append(cmd)
        tick(t)
        for f in FIELDS:
            rows[f].append(getattr(fw, f)[0].copy())
    return staged, codes, {f: np.array(v) for f, v in rows.items()}


def ticks_of(seconds: float) -> int:
    return int(seconds * CFG.consts.tick_hz)


@cache
def recording() -> Run:
    """The mode on the track, on the rig."""
    rig = BatchRig(1, CFG, track=parse_track(TRACK))
    counts: list[np.ndarray] = []

    def tick(t: int) -> None:
        rig.run(1, threads=1)
        counts.append(rig.firmware.fw.counts_in[0].copy())

    commands, codes, out = drive(rig.firmware, tick, ticks_of(SECONDS), {})
    return Run(np.array(counts), commands, codes, out, np.zeros((0, 6)))


def replay_boardless() -> Run:
    rec = recording()
    fw = Firmware(CFG)
    commands, codes, out = drive(
        fw, lambda t: fw.tick(rec.counts[t : t + 1]), len(rec.counts), rec.commands
    )
    return Run(rec.counts, commands, codes, out, np.zeros((0, 6)))


def replay_on(rig: BatchRig, replace: bool = True) -> Run:
    """The recording's commands on ``rig``; with ``replace`` its firmware reads the
    recorded registers."""
    rec = recording()
    register = rig.board.state.counter
    own: list[np.ndarray] = []
    read: list[np.ndarray] = []

    def tick(t: int) -> None:
        own.append(register[0].astype(np.int64))
        if replace:
            register[0] = rec.counts[t]
        rig.run(1, threads=1)
        read.append(rig.firmware.fw.counts_in[0].copy())

    commands, codes, out = drive(rig.firmware, tick, len(rec.counts), rec.commands)
    return Run(np.array(read), commands, codes, out, np.array(own))


PLANTS: dict[str, Callable[[], BatchRig]] = {
    "uniform packed": lambda: BatchRig(1, CFG, law=ANISOTROPIC.at_phi(0.63)),
    "terrain off": lambda: BatchRig(1, CFG, terrain=False, track=parse_track(TRACK)),
}


def assert_same_decisions(a: Run, b: Run) -> None:
    assert a.commands == b.commands and a.codes == b.codes
    for f in FIELDS:
        same = (a.out[f] == b.out[f]).reshape(len(a.out[f]), -1).all(axis=1)
        assert same.all(), f"{f} differs first at tick {int(np.argmin(same))}"


def test_the_recording_exercises_the_mode():
    rec = recording()
    assert all(c == ResultCode.ACCEPTED for c in rec.codes) and len(rec.codes) == 4
    on = rec.out["adapt_on"] == 1
    assert on[-1] and on.mean() > 0.9
    raws = rec.out["gait_raws"]
    assert (raws[1:] != raws[:-1]).any(axis=1).sum() >= 2  # the mode changed the gait
    assert len(set(rec.out["adapt_bin"][on].tolist()) - {-1}) >= 2  # and the row
    classes = set(rec.out["stroke_class"][on].ravel().tolist())
    assert {SOLID, FLUID} <= classes


def test_a_boardless_replay_decides_the_same():
    assert_same_decisions(recording(), replay_boardless())


@pytest.mark.parametrize("plant", PLANTS)
def test_another_plant_behind_the_same_encoders_decides_the_same(plant):
    rec = recording()
    run = replay_on(PLANTS[plant]())
    assert np.array_equal(run.counts, rec.counts)  # the firmware read the recorded registers
    differs = (run.own != rec.counts).any(axis=1)
    assert differs.mean() > 0.5, "the other plant's own encoders barely differ"
    assert_same_decisions(rec, run)


def test_the_other_plant_with_its_own_encoders_decides_otherwise():
    """The replay's seam matters: the packed plant read through its own encoders makes the
    classifier and the mode decide differently."""
    rec = recording()
    run = replay_on(PLANTS["uniform packed"](), replace=False)
    assert not np.array_equal(run.out["stroke_class"], rec.out["stroke_class"])
    assert not np.array_equal(run.out["gait_raws"], rec.out["gait_raws"])
