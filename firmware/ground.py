"""Ground state from the load: per leg, per stroke, what the leg met and how hard it pushed.

(Skeleton: the state layout the CAN stack publishes; the classifier follows.)
"""

from __future__ import annotations

import numpy as np

from firmware.clock import N_LEGS
from firmware.memory import Field

#: ground classes of a stroke (LOAD_TELEM GroundClass)
NO_CONTACT, SOLID, FLUID, UNKNOWN = 0, 1, 2, 3
#: the phase a leg's load belongs to (LOAD_TELEM LoadPhase)
PHASE_AIR, PHASE_SLOW, PHASE_FAST = 0, 1, 2

#: The classifier's part of the firmware state record (``firmware.core.FIRMWARE_STATE_FIELDS``).
GROUND_STATE_FIELDS: tuple[Field, ...] = (
    ("load_phase", np.int64, (N_LEGS,)),  # PHASE_AIR / PHASE_SLOW / PHASE_FAST this tick
    ("stroke_class", np.int64, (N_LEGS,)),  # class of the last finished stroke (UNKNOWN: none)
    ("stroke_k_q16", np.int64, (N_LEGS,)),  # [N/m Q16] resistance of the last stroke (0: none)
    ("stroke_score_q24", np.int64, (N_LEGS,)),  # [TORQUE Q24] mean load, slow phase, theta > 0
    ("stroke_count", np.int64, (N_LEGS,)),  # strokes finished since boot
    ("stroke_tick", np.int64, (N_LEGS,)),  # tick count at the last stroke's end
)
