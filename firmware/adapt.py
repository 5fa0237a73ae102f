"""The adaptive gait mode: the firmware moves its gait cycle by cycle toward the gait of the
ground it measures (skeleton: the state layout; the policy follows)."""

from __future__ import annotations

import numpy as np

from firmware.config import D_C_MILLI_RANGE, THETA_0_MRAD_RANGE, THETA_S_MRAD_RANGE
from firmware.memory import Field

#: the host's box of gaits, GAIT_CMD units: theta_s lo, hi [mrad], theta_0 lo, hi [mrad],
#: d_c lo, hi [1/1000]; the default box is every gait the firmware accepts
FULL_BOX_RAWS = (*THETA_S_MRAD_RANGE, *THETA_0_MRAD_RANGE, *D_C_MILLI_RANGE)
#: largest change per cycle (theta_s [mrad], theta_0 [mrad], d_c [1/1000]) by default
DEFAULT_STEP_RAWS = (200, 200, 50)
#: the number of GAIT fields a stored gait keeps (firmware.clock.GAIT_FIELDS)
N_GAIT_FIELDS = 7

#: The mode's part of the firmware state record (``firmware.core.FIRMWARE_STATE_FIELDS``).
ADAPT_STATE_FIELDS: tuple[Field, ...] = (
    ("adapt_on", np.int64, ()),  # 1 while the adaptive mode runs
    ("adapt_bin", np.int64, ()),  # the table entry the mode steers to (0..7)
    ("adapt_cycle", np.int64, ()),  # the clock's cycle count at the mode's last decision
    ("adapt_changes", np.int64, ()),  # gait changes the mode made since boot
    ("adapt_box_raws", np.int64, (6,)),  # the host's box (FULL_BOX_RAWS's layout)
    ("adapt_step_raws", np.int64, (3,)),  # the host's largest change per cycle
    ("host_raws", np.int64, (4,)),  # GAIT_CMD raws of the host's gait (restored on leaving)
    ("host_gait", np.int64, (N_GAIT_FIELDS,)),  # the host's quantised gait (GAIT_FIELDS order)
    ("gait_gen", np.int64, ()),  # gait changes applied since boot (host or mode): GAIT_STATUS
)
#: initial values of the mode's state (firmware.core.new_firmware_state)
ADAPT_INITIAL = {
    "adapt_box_raws": np.array(FULL_BOX_RAWS),
    "adapt_step_raws": np.array(DEFAULT_STEP_RAWS),
}

#: The mode's commands parked for the next tick (``firmware.staging.STAGED_FIELDS``).
ADAPT_STAGED_FIELDS: tuple[Field, ...] = (
    ("adapt_box", np.bool_, ()),  # a new box is parked in adapt_box_raws
    ("adapt_box_raws", np.int64, (6,)),
    ("adapt_req", np.int64, ()),  # 0 none, ADAPT_ENABLE or ADAPT_DISABLE
    ("adapt_step_raws", np.int64, (3,)),  # the enable's largest change per cycle
)
ADAPT_ENABLE, ADAPT_DISABLE = 1, 2
