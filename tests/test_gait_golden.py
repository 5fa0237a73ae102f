"""The gait acceptance (range checks, quantisation, leg-speed check) gives the same bits as
the numpy implementation it replaced, recorded by tests/record_gait_golden.py: 4,000 gaits
around and beyond every range, with edges, NaN and infinities, at five tick rates. Every
result code and every quantised field (the placeholders of rejected gaits included) must
be equal, for the batch and for one gait at a time."""

from __future__ import annotations

import numpy as np
from record_gait_golden import GOLDEN

from firmware.clock import GAITQ_FIELDS
from firmware.config import check_gait_arrays

INPUTS = ("theta_s", "theta_0", "d_c", "omega", "tick_hz", "max_step_q24")


def test_the_acceptance_reproduces_the_recorded_bits() -> None:
    want = np.load(GOLDEN)
    codes, q = check_gait_arrays(*(want[k] for k in INPUTS))
    assert np.array_equal(codes, want["codes"])
    for f in GAITQ_FIELDS:
        assert getattr(q, f).dtype == np.int64
        assert np.array_equal(getattr(q, f), want[f]), f
    for i in range(0, len(codes), 97):  # one gait at a time, as the CAN stack stages them
        one, q1 = check_gait_arrays(*(float(want[k][i]) for k in INPUTS[:4]),
                                    int(want["tick_hz"][i]), int(want["max_step_q24"][i]))  # fmt: skip
        assert one.shape == () and int(one) == want["codes"][i]
        assert all(int(getattr(q1, f)) == want[f][i] for f in GAITQ_FIELDS)
