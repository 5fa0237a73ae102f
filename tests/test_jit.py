"""The kernel decorator's typing rule: one compiled version of a callee per argument type."""

from __future__ import annotations

import numba
import pytest
from numba.core import types

from firmware.jit import JIT_DISABLED, _one_version_per_type

pytestmark = pytest.mark.skipif(JIT_DISABLED, reason="NUMBA_DISABLE_JIT: nothing is compiled")

BITS_A, BITS_B, BITS_C = 1, 2, 4


def test_constants_passed_between_kernels_share_one_compiled_callee() -> None:
    """numba alone compiles a callee once per constant it is called with (Literal[int]);
    through the decorator it is compiled once, for int64, and gives the same results."""

    @numba.njit
    def raw_callee(x: int, bits: int) -> int:
        return x | bits

    callee = _one_version_per_type(numba.njit(raw_callee.py_func))

    @numba.njit
    def raw_caller(x: int) -> int:
        return raw_callee(x, BITS_A) + raw_callee(x, BITS_B) + raw_callee(x, BITS_C)

    @numba.njit
    def caller(x: int) -> int:
        return callee(x, BITS_A) + callee(x, BITS_B) + callee(x, BITS_C)

    assert caller(8) == raw_caller(8) == (8 | 1) + (8 | 2) + (8 | 4)
    assert len(raw_callee.signatures) == 3  # what the decorator avoids (fails if numba stops)
    assert callee.signatures == [(types.int64, types.int64)]
