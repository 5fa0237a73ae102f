"""The current code reproduces the golden traces recorded from the numpy tick (tests/golden.py).

Integers (PWM, encoder counts, state, faults) and the CAN frames must be bit-identical; the
float truth (body position, leg angles and speeds) equal to a tight tolerance.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from golden import (
    BATCH3_LANES,
    FLOATS,
    PER_TICK,
    SCENARIOS,
    check_expectations,
    first_can_mismatch,
    first_mismatch,
    load,
    run_scenario,
)

from firmware.dbc import node_of

RTOL, ATOL = 1e-12, 1e-15
NAMES = list(SCENARIOS)


@functools.cache
def fresh(name: str) -> dict[str, np.ndarray]:
    """One run per scenario and session (the lane test reuses the golden tests' runs)."""
    return run_scenario(name)


@pytest.mark.parametrize("name", NAMES)
def test_matches_golden_trace(name: str) -> None:
    want, script = load(name)
    assert script == SCENARIOS[name].describe(), (
        f"the script of {name!r} changed since it was recorded; golden traces are re-recorded "
        "only from the pre-rewrite code"
    )
    got = fresh(name)
    exact = [f for f in PER_TICK if f not in FLOATS]
    problems = [m for f in exact if (m := first_mismatch(f, want[f], got[f])) is not None]
    if (m := first_can_mismatch(want, got)) is not None:
        problems.append(m)
    for f in FLOATS:
        if want[f].shape != got[f].shape:
            problems.append(f"{f}: shape {got[f].shape}, golden {want[f].shape}")
            continue
        close = np.isclose(got[f], want[f], rtol=RTOL, atol=ATOL)
        if not close.all():
            tick = int(np.argmax(~close.reshape(len(close), -1).all(axis=1)))
            problems.append(f"{f}: first differs at tick {tick}")
    assert not problems, f"{name}: " + "; ".join(problems)
    for f in FLOATS:
        np.testing.assert_allclose(got[f], want[f], rtol=RTOL, atol=ATOL, err_msg=f"{name} {f}")


@pytest.mark.parametrize("name", NAMES)
def test_golden_trace_shows_its_scenario(name: str) -> None:
    """The stored trace holds what the scenario is for (RUN, ESTOP, STALL, WATCHDOG, ...)."""
    want, _ = load(name)
    assert len(want["state"]) == SCENARIOS[name].n_ticks
    check_expectations(name, want)


def _lane_problems(batch: dict[str, np.ndarray], lane: int, single: dict) -> list[str]:
    n = len(batch["state"])
    problems = []
    for f in PER_TICK:  # bit-identical, floats included: lanes never interact
        if (m := first_mismatch(f, single[f][:n], batch[f][:, lane])) is not None:
            problems.append(m)
    # CAN: the lane's frames of each identifier carry the same bytes in the same order;
    # sharing the bus with the other lanes can only delay them, and a delayed frame may be
    # overtaken by a lower identifier queued after it (node id = low nibble of the id)
    mine = node_of(batch["can_id"]) == lane + 1
    k = int(mine.sum())
    ids = batch["can_id"][mine] - lane
    for can_id in np.unique(ids):
        b, s = ids == can_id, single["can_id"] == can_id
        n_b = int(b.sum())
        for f in ("can_dlc", "can_data"):
            if not np.array_equal(batch[f][mine][b], single[f][s][:n_b]):
                problems.append(f"{f} of node {lane + 1} id 0x{can_id:03X} differs")
        if n_b > int(s.sum()):
            problems.append(f"can_id of node {lane + 1}: more 0x{can_id:03X} frames")
        elif (batch["can_tick"][mine][b] < single["can_tick"][s][:n_b]).any():
            problems.append(f"a frame of node {lane + 1} left earlier in the batch")
    if k < int((single["can_tick"] < n - 1).sum()):
        problems.append(f"node {lane + 1} sent too few frames in the batch")
    return problems


@pytest.mark.parametrize("lane", range(len(BATCH3_LANES)))
def test_batch3_lane_equals_single_robot_run(lane: int) -> None:
    """Lane i of batch3 is its single-robot scenario (same script, same ticks), fresh runs."""
    name = BATCH3_LANES[lane]
    assert SCENARIOS["batch3"].gaits[lane] == SCENARIOS[name].gaits[0]
    problems = _lane_problems(fresh("batch3"), lane, fresh(name))
    assert not problems, f"batch3 lane {lane} vs {name}: " + "; ".join(problems)


def test_stored_batch3_lanes_equal_stored_single_traces() -> None:
    batch, _ = load("batch3")
    for lane, name in enumerate(BATCH3_LANES):
        problems = _lane_problems(batch, lane, load(name)[0])
        assert not problems, f"stored batch3 lane {lane} vs {name}: " + "; ".join(problems)
