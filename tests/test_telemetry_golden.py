"""The log decoder gives the same values, bit for bit, as the per-frame cantools decoder it
replaced (golden decodes recorded from it: tests/telemetry_golden.py)."""

from __future__ import annotations

import numpy as np
import pytest
import telemetry_golden as tg

GOLDEN = tg.load()


@pytest.mark.parametrize("case", sorted(GOLDEN))
def test_decode_is_bit_identical_to_the_recorded_one(case: str) -> None:
    name, node = case.rsplit(":", 1)
    arrays, scalars = tg.snapshot(tg.read_log(tg.DATA / name, int(node)))
    want_arrays, want_scalars = GOLDEN[case]
    assert scalars == want_scalars
    assert sorted(arrays) == sorted(want_arrays)
    for key, want in want_arrays.items():
        got = arrays[key]
        assert got.dtype == want.dtype and got.shape == want.shape, key
        assert np.array_equal(got, want), key
        assert got.tobytes() == want.tobytes(), key  # -0.0 and NaN payloads too
