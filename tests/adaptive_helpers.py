"""Helpers shared by the stroke-classifier and adaptive-mode tests (issue 23).

Not a test module (pytest collects only ``test_*.py``); the tests import it by name. Two
benches: the batch rig (the firmware on the plant, started by
:func:`host_tools.studies.adaptation.start_lanes`) and the board-less
firmware on ideal motors (``core_rig.Rig``, the encoders follow the reference), where the
classifier's output the mode reads (``leg_k_q16``) is written by the test
(:func:`set_resistance`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from core_rig import Rig

from firmware.clock import GAITQ_FIELDS
from firmware.config import FirmwareConfig, Gait, check_gait_arrays, gaits_to_protocol
from firmware.fixedpoint import ANGLE_ONE
from firmware.states import ModeRequest, ResultCode, State

#: the gaits of the classifier's study: hard-ground kinematics and the adaptive table's
#: loose-ground (G_l) and packed-ground (G_p) rows
GAITS: dict[str, Gait] = {
    "HGK": Gait(0.85, 0.13, 0.56, 8.0),
    "G_l": Gait(0.90, -0.80, 0.625, 8.0),
    "G_p": Gait(1.95, -0.25, 0.50, 8.0),
}
#: the alternating track of the issue
TRACK = "phi=0.58:0.5,phi=0.63:0.5"
#: Board-less benches: no host feeds the watchdog, a fast STAND approach, and a contact
#: threshold no ideal motor reaches, so every stroke is NO_CONTACT and the classifier never
#: writes ``leg_k_q16``: the resistances the mode reads are the test's alone.
IDEAL_CFG = FirmwareConfig(watchdog_timeout_ms=0, stand_speed=8.0, contact_threshold_nm=10.0)


def start_ideal(rig: Rig, gaits: Sequence[Gait], feed: bool = False, limit: int = 20_000) -> None:
    """Every lane of a board-less bench from IDLE to RUN on its gait (fed every tick if
    ``feed``)."""
    fw = rig.fw
    for r, g in enumerate(gaits):
        assert fw.stage_gait(r, g, 1) == ResultCode.ACCEPTED
        assert fw.stage_mode(r, ModeRequest.STAND) == ResultCode.ACCEPTED
    rig.tick()
    for r in range(fw.n_robots):
        assert fw.stage_mode(r, ModeRequest.RUN) == ResultCode.ACCEPTED
    for _ in range(limit):
        if (fw.state == State.RUN).all():
            return
        if feed:
            for r in range(fw.n_robots):
                fw.feed_watchdog(r)
        rig.tick()
    raise AssertionError("a lane never reached RUN")


def ideal_counts_of(cfg: FirmwareConfig) -> Callable[[np.ndarray], np.ndarray]:
    """``core_rig.ideal_counts`` for lanes that share ``cfg``, vectorised: the encoder
    registers of perfect motors at the commanded angles ``theta_ref_q24`` (N, 6)."""
    c = cfg.consts
    sign, offset = np.array(c.direction_sign), np.array(c.zero_offset_q24)
    cpl = c.counts_per_leg_turn

    def counts(theta_ref_q24: np.ndarray) -> np.ndarray:
        motor = sign * (theta_ref_q24 - offset)
        return np.floor_divide(motor * cpl + ANGLE_ONE // 2, ANGLE_ONE) % 65536

    return counts


def set_resistance(rig: Rig, robot: int, k_n_m: Sequence[float] | float) -> None:
    """Write the legs' last measured resistances [N/m] (0: none) that the mode reads."""
    k = np.broadcast_to(np.asarray(k_n_m, dtype=np.float64), (6,))
    rig.fw.fw.leg_k_q16[robot] = np.floor(k * 65536 + 0.5).astype(np.int64)


def clock_gait(rig: Rig, robot: int) -> tuple[int, ...]:
    """The quantised gait robot ``robot``'s clock runs (``GaitQ``'s fields, in order)."""
    c = rig.fw.clock.state
    return tuple(int(getattr(c, f)[robot]) for f in GAITQ_FIELDS)


def quantised(g: Gait, cfg: FirmwareConfig) -> tuple[int, ...]:
    """``g`` quantised as the staging API installs it (``GaitQ``'s fields, in order)."""
    codes, q = check_gait_arrays(
        g.theta_s, g.theta_0, g.d_c, g.omega, cfg.consts.tick_hz, cfg.consts.max_step_q24
    )
    assert int(codes) == ResultCode.ACCEPTED
    return tuple(int(getattr(q, f)) for f in GAITQ_FIELDS)


def raws_of(g: Gait) -> np.ndarray:
    """``g``'s GAIT_CMD raws (theta_s, theta_0 [mrad], d_c [1/1000], omega [0.01 rad/s])."""
    return gaits_to_protocol([g.theta_s, g.theta_0, g.d_c, g.omega])
