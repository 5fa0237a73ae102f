"""Firmware staging API: config and gait staging, vectorised staging, argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from core_rig import CFG, HGK, OPT, SGK, TAU, Rig, rig_in
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware.clock import TRIPOD_A, TRIPOD_B
from firmware.config import Gait, validate_gait
from firmware.states import ModeRequest, ResultCode, State


# ----- configuration and gait staging --------------------------------------------------------------
def test_config_is_staged_only_in_idle_and_applied_at_the_tick():
    rig = rig_in(State.STAND)
    fw = rig.fw
    new = CFG.replace(kp=5.0)
    assert fw.stage_config(0, new) == ResultCode.WRONG_STATE
    fw.stage_mode(0, ModeRequest.IDLE)
    rig.tick()
    assert fw.stage_config(0, new) == ResultCode.ACCEPTED
    assert fw.config(0) is CFG
    rig.tick()
    assert fw.config(0) is new
    assert fw.stage_config(0, CFG.replace(tick_hz=500)) == ResultCode.CONFIG_OUT_OF_RANGE
    assert fw.stage_config(0, "kp=5") == ResultCode.CONFIG_OUT_OF_RANGE  # type: ignore[arg-type]
    # the lane's gait (SGK, omega_f 12 rad/s) must stay valid under the new limits
    slow = CFG.replace(max_leg_speed=10.0)
    assert fw.stage_config(0, slow) == ResultCode.LEG_SPEED_TOO_HIGH


def test_gains_take_effect_only_after_the_config_is_applied():
    outs = []
    for kp in (10.0, 20.0):
        rig = rig_in(State.IDLE)
        rig.fw.stage_config(0, CFG.replace(kp=kp, kd=0.0))
        rig.tick()
        rig.fw.stage_mode(0, ModeRequest.STAND)
        rig.tick()
        outs.append(rig.tick((rig.counts.astype(np.int64) + 100).astype(np.uint16)))
    assert np.all(outs[1] != 0)
    assert np.allclose(outs[1], 2 * outs[0], atol=1)


@settings(max_examples=40, deadline=None)
@given(
    ts=st.floats(-5, 5, allow_nan=False),
    t0=st.floats(-5, 5),
    dc=st.floats(-1, 2),
    om=st.floats(-5, 60),
    ticks=st.integers(0, 200),
)
def test_rejected_gait_leaves_the_running_gait_untouched(ts, t0, dc, om, ticks):
    """Lane 1 is the twin that never sees the candidate gait."""
    g = Gait(ts, t0, dc, om)
    code = validate_gait(g, CFG)
    rig = Rig(CFG, n=2)
    fw = rig.fw
    for r in (0, 1):
        fw.stage_gait(r, SGK, 1)
        fw.stage_mode(r, ModeRequest.STAND)
    rig.tick()
    for r in (0, 1):
        fw.stage_mode(r, ModeRequest.RUN)
    rig.until(State.RUN)
    rig.ticks(ticks)
    assert fw.stage_gait(0, g, 77) == code
    rig.ticks(5)
    if code != ResultCode.ACCEPTED:
        assert fw.active_gait(0) == SGK and fw.active_gait_seq[0] == 1
        for f in ("theta_ref_q24", "omega_ref_q16", "phase_q32", "state"):
            a = getattr(fw, f)
            assert np.array_equal(a[0], a[1]), f
    else:
        assert fw.active_gait(0) == g and fw.active_gait_seq[0] == 77


def test_vectorised_staging_returns_a_code_per_robot():
    rig = Rig(CFG, n=4)
    fw = rig.fw
    codes = fw.stage_gait_arrays(
        np.arange(4),
        [1.1, 2.5, 1.0, 0.0],
        [-0.5, 0.0, 3.0, 0.0],
        [0.45, 0.5, 0.5, 0.95],
        [8, 8, 8, 20],
        np.arange(4),
    )
    assert codes.tolist() == [
        ResultCode.ACCEPTED,
        ResultCode.THETA_S_OUT_OF_RANGE,
        ResultCode.THETA_0_OUT_OF_RANGE,
        ResultCode.LEG_SPEED_TOO_HIGH,
    ]
    rig.tick()
    assert fw.active_gait(0) == SGK and fw.active_gait(1) is None
    assert fw.active_gait_seq.tolist() == [0, -1, -1, -1]


@settings(max_examples=8, deadline=None)
@given(
    switches=st.lists(
        st.tuples(
            st.integers(1, 400),
            st.sampled_from([SGK, HGK, OPT, Gait(0.0, 0.5, 0.3, 4.0), Gait(2.0, -1.0, 0.6, 14.0)]),
        ),
        min_size=1,
        max_size=3,
    ),
)
def test_gait_switches_through_the_staging_api_are_continuous(switches):
    rig = rig_in(State.RUN)
    fw = rig.fw
    chunks = []
    for n, g in switches:
        chunks.append(rig.ticks(n)[:, 0])
        assert fw.stage_gait(0, g, 5) == ResultCode.ACCEPTED
    chunks.append(rig.ticks(2 * math.ceil(TAU / switches[-1][1].omega * 1000))[:, 0])
    refs = np.concatenate([c[1:] if i else c for i, c in enumerate(chunks)])
    d = np.diff(refs, axis=0)
    assert d.min() >= 0 and d.max() <= CFG.consts.max_step_q24 + 1
    assert np.abs(fw.omega_ref_q16).max() <= CFG.consts.max_speed_q16 + 1
    ph = fw.clock.leg_phase_q32[0]
    assert (int(ph[TRIPOD_B[0]]) - int(ph[TRIPOD_A[0]])) % (1 << 32) == 1 << 31


# ----- argument checks -----------------------------------------------------------------------------
@pytest.mark.parametrize("bad", ["abc", 2**70, 256, -1, 1.0, True, None])
def test_stage_gait_rejects_a_bad_sequence_number_with_its_range(bad):
    fw = rig_in(State.IDLE).fw
    with pytest.raises(ValueError, match=r"seq must be an integer in \[0, 255\]"):
        fw.stage_gait(0, SGK, bad)
    with pytest.raises(ValueError, match=r"\[0, 255\]"):
        fw.stage_gait_arrays([0], 1.1, -0.5, 0.45, 8.0, [bad])
    assert fw.active_gait(0) is None


@pytest.mark.parametrize("robots", [[0.7], [True], [1], [-1], ["0"], 0.0])
def test_stage_gait_arrays_rejects_bad_robot_indices(robots):
    fw = rig_in(State.IDLE).fw
    with pytest.raises(IndexError, match=r"\[0, 0\]"):
        fw.stage_gait_arrays(robots, 1.1, -0.5, 0.45, 8.0, 1)
    rig_fw = fw
    rig_fw.tick(np.zeros((1, 6), np.uint16))
    assert rig_fw.active_gait(0) is None


def test_seq_at_the_range_edges_is_accepted():
    fw = rig_in(State.IDLE).fw
    assert fw.stage_gait(0, SGK, 255) == ResultCode.ACCEPTED
    assert fw.stage_gait_arrays(np.array([0], np.uint8), 1.1, -0.5, 0.45, 8.0, np.uint8(0))[0] == 0
    fw.tick(np.zeros((1, 6), np.uint16))
    assert fw.active_gait_seq[0] == 0
