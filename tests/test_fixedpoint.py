"""Fixed-point formats and operations against exact references (Python ints, Fraction, apytypes).

The operations are scalar numba kernels; the tests call them element by element with Python
ints. Every strategy stays inside int64, the kernels' argument type.
"""

from __future__ import annotations

import math
from fractions import Fraction
from itertools import accumulate

import apytypes as apy
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware import fixedpoint as fx

I64 = st.integers(-(2**63), 2**63 - 1)
I32 = st.integers(-(2**31), 2**31 - 1)
SETTINGS = settings(max_examples=300, deadline=None)

#: the dedicated kernel for each (bits, signed) of ``wrap``
NAMED_WRAPS = {
    (16, False): fx.wrap_u16,
    (16, True): fx.wrap_i16,
    (32, False): fx.wrap_u32,
    (32, True): fx.wrap_i32,
}


def apy_from_raw(raw: int, bits: int, frac_bits: int) -> apy.APyFixed:
    """The apytypes number whose two's-complement raw value is ``raw``."""
    return apy.APyFixed(raw & ((1 << bits) - 1), bits=bits, int_bits=bits - frac_bits)


def apy_to_raw(a: apy.APyFixed) -> int:
    b, n = int(a.to_bits()), a.bits
    return b - (1 << n) if b >= 1 << (n - 1) else b


@SETTINGS
@given(st.lists(I64, min_size=1, max_size=20), st.sampled_from([16, 32]), st.booleans())
def test_wrap_matches_twos_complement(values, bits, signed):
    got = [fx.wrap(v, bits, signed) for v in values]
    named = [NAMED_WRAPS[bits, signed](v) for v in values]
    for v, g, n in zip(values, got, named, strict=True):
        ref = apy_from_raw(v, 64, 0).cast(
            int_bits=bits, frac_bits=0, overflow=apy.OverflowMode.WRAP
        )
        expected = apy_to_raw(ref) if signed else v % (1 << bits)
        assert g == expected
        assert n == expected  # wrap_u16 / wrap_i16 / wrap_u32 / wrap_i32 are their own kernels
        if signed:
            assert -(2 ** (bits - 1)) <= g < 2 ** (bits - 1)
            assert (g - v) % (1 << bits) == 0


@SETTINGS
@given(st.lists(st.integers(0, 65535), min_size=2, max_size=30))
def test_wrap_i16_difference_recovers_small_steps(readings):
    """Differences of 16-bit readings, wrapped to int16, equal the true step when |step| < 2**15."""
    true = list(
        accumulate(
            [0]
            + [
                ((b - a + 32768) % 65536) - 32768
                for a, b in zip(readings[:-1], readings[1:], strict=True)
            ]
        )
    )
    d = [fx.wrap_i16(b - a) for a, b in zip(readings[:-1], readings[1:], strict=True)]
    assert list(accumulate([0, *d])) == true
    assert [(readings[0] + t) % 65536 for t in true] == readings


@SETTINGS
@given(st.lists(I64, min_size=1, max_size=20))
def test_sat_i32_matches_apytypes_saturation(values):
    got = [fx.sat_i32(v) for v in values]
    for v, g in zip(values, got, strict=True):
        ref = apy_from_raw(v, 64, 0).cast(int_bits=32, frac_bits=0, overflow=apy.OverflowMode.SAT)
        assert g == apy_to_raw(ref) == min(max(v, -(2**31)), 2**31 - 1)


@SETTINGS
@given(st.lists(I64, min_size=1, max_size=20), I64, I64)
def test_saturate_clamps_to_the_given_bounds(values, a, b):
    lo, hi = min(a, b), max(a, b)
    for v in values:
        assert fx.saturate(v, lo, hi) == min(max(v, lo), hi)


@SETTINGS
@given(st.lists(st.integers(-(2**62), 2**62), min_size=1, max_size=20), st.integers(0, 40))
def test_asr_is_floor_division(values, n):
    got = [fx.asr(v, n) for v in values]
    for v, g in zip(values, got, strict=True):
        assert g == math.floor(Fraction(v, 2**n))
        if n:
            ref = apy_from_raw(v, 64, n).cast(
                int_bits=64, frac_bits=0, quantization=apy.QuantizationMode.TRN
            )
            assert g == apy_to_raw(ref)


@SETTINGS
@given(st.lists(st.integers(-(2**62), 2**62), min_size=1, max_size=20), st.integers(0, 40))
def test_shift_round_is_round_half_up(values, n):
    got = [fx.shift_round(v, n) for v in values]
    for v, g in zip(values, got, strict=True):
        assert g == math.floor(Fraction(v, 2**n) + Fraction(1, 2))
        if n:
            ref = apy_from_raw(v, 64, n).cast(
                int_bits=65, frac_bits=0, quantization=apy.QuantizationMode.RND
            )
            assert g == apy_to_raw(ref)


def test_shift_round_ties_go_up():
    assert [fx.shift_round(v, 1) for v in (5, -5, 3, -3, 7, -7)] == [3, -2, 2, -1, 4, -3]
    assert [fx.shift_round(v, 2) for v in (6, -6, 2, -2)] == [2, -1, 1, 0]


@SETTINGS
@given(
    st.lists(st.tuples(st.integers(-(2**62), 2**62), st.integers(0, 40)), min_size=1, max_size=20)
)
def test_shift_round_takes_a_different_shift_per_element(pairs):
    """One call per element with its own shift (as the per-robot filter shift), n = 0 included."""
    got = [fx.shift_round(v, k) for v, k in pairs]
    for (v, k), g in zip(pairs, got, strict=True):
        assert g == math.floor(Fraction(v, 2**k) + Fraction(1, 2))
        assert g == fx.asr(v + ((1 << k) >> 1), k)  # add half an LSB (0 for k = 0), floor shift
        if k == 0:
            assert g == v


@SETTINGS
@given(st.lists(st.tuples(I32, I32), min_size=1, max_size=20), st.integers(0, 31))
def test_mul_shift_round_matches_exact_product(pairs, n):
    got = [fx.mul_shift_round(x, y, n) for x, y in pairs]
    for (x, y), g in zip(pairs, got, strict=True):
        assert g == math.floor(Fraction(x * y, 2**n) + Fraction(1, 2))
        prod = apy_from_raw(x, 32, n) * apy_from_raw(y, 32, 0)
        assert g == apy_to_raw(
            prod.cast(int_bits=70, frac_bits=0, quantization=apy.QuantizationMode.RND)
        )


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 2**56), st.integers(1, 2**32)), min_size=1, max_size=20))
def test_udiv_matches_c_division_of_non_negatives(pairs):
    got = [fx.udiv(a, b) for a, b in pairs]
    for (a, b), g in zip(pairs, got, strict=True):
        assert g == a // b == int(Fraction(a, b))  # floor == trunc for a >= 0


# ----- numpy integer scalars ---------------------------------------------------------------
#: numpy scalar types a kernel may be handed (elements of firmware or register arrays).
#: np.uint64 is left out: the firmware holds no uint64, and numba mixes uint64 with int64
#: into float64, so it is outside the operations' int64 domain.
NUMPY_INTS = (np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32)


def int_arg(lo: int, hi: int):
    """An integer argument in [lo, hi], limited to the numpy type's range (None: cannot hold)."""

    def strategy(t: type) -> st.SearchStrategy[int] | None:
        a, b = max(lo, int(np.iinfo(t).min)), min(hi, int(np.iinfo(t).max))
        return st.integers(a, b) if a <= b else None

    return strategy


def bool_arg(t: type) -> st.SearchStrategy[bool]:
    return st.booleans()


# each kernel with its arguments' valid ranges (the domains the tests above use)
KERNEL_ARGS = {
    "wrap": (fx.wrap, (int_arg(-(2**63), 2**63 - 1), int_arg(1, 63), bool_arg)),
    "wrap_u16": (fx.wrap_u16, (int_arg(-(2**63), 2**63 - 1),)),
    "wrap_i16": (fx.wrap_i16, (int_arg(-(2**63), 2**63 - 1),)),
    "wrap_u32": (fx.wrap_u32, (int_arg(-(2**63), 2**63 - 1),)),
    "wrap_i32": (fx.wrap_i32, (int_arg(-(2**63), 2**63 - 1),)),
    "saturate": (fx.saturate, (int_arg(-(2**63), 2**63 - 1),) * 3),
    "sat_i32": (fx.sat_i32, (int_arg(-(2**63), 2**63 - 1),)),
    "asr": (fx.asr, (int_arg(-(2**62), 2**62), int_arg(0, 40))),
    "shift_round": (fx.shift_round, (int_arg(-(2**62), 2**62), int_arg(0, 40))),
    "mul_shift_round": (
        fx.mul_shift_round,
        (int_arg(-(2**31), 2**31 - 1), int_arg(-(2**31), 2**31 - 1), int_arg(0, 31)),
    ),
    "udiv": (fx.udiv, (int_arg(0, 2**56), int_arg(1, 2**32))),
}


@settings(max_examples=60, deadline=None)
@pytest.mark.parametrize("name", sorted(KERNEL_ARGS))
@given(data=st.data())
def test_kernels_accept_numpy_scalars_like_python_ints(name, data):
    """The same values as numpy scalars (any integer type that holds them) or as Python ints
    give the same Python int; narrow numpy types are not computed in their own width."""
    kernel, arg_strategies = KERNEL_ARGS[name]
    fitting = [t for t in NUMPY_INTS if all(s(t) is not None for s in arg_strategies)]
    t = data.draw(st.sampled_from(fitting), label="numpy type")
    args = [data.draw(s(t)) for s in arg_strategies]
    if name == "saturate":
        args[1:] = sorted(args[1:])  # lo <= hi
    as_numpy = [np.bool_(a) if isinstance(a, bool) else t(a) for a in args]
    expected = kernel(*args)
    got = kernel(*as_numpy)
    assert type(expected) is int
    assert type(got) is int
    assert got == expected


def test_narrow_numpy_scalars_do_not_overflow_in_their_own_width():
    """int8 * int8 and int16 sums are formed in the kernels' int64, like the Python ints."""
    assert fx.mul_shift_round(np.int8(100), np.int8(100), np.int8(0)) == 10000
    assert fx.mul_shift_round(np.int16(-32768), np.int16(-32768), np.int16(1)) == 1 << 29
    assert fx.wrap_i32(np.int16(-32768)) == -32768
    assert fx.wrap_u16(np.int8(-1)) == 65535
    assert fx.wrap_u32(np.int32(-1)) == 2**32 - 1
    assert fx.shift_round(np.uint8(255), np.uint8(1)) == 128


@pytest.mark.parametrize(
    ("fmt", "lo", "hi", "lsb"),
    [
        (fx.ANGLE, -(2**63), 2**63 - 1, 2**-24),
        (fx.PHASE, 0, 2**32 - 1, 2**-32),
        (fx.SPEED, -(2**31), 2**31 - 1, 2**-16),
        (fx.DUTY, -32767, 32767, 2**-15),
        (fx.GAIN_KP, -(2**31), 2**31 - 1, 2**-24),
        (fx.GAIN_KD, -(2**31), 2**31 - 1, 2**-16),
    ],
)
def test_formats_state_their_range_and_resolution(fmt, lo, hi, lsb):
    assert (fmt.min_raw, fmt.max_raw, fmt.resolution) == (lo, hi, lsb)


def test_from_real_rounds_half_up_and_rejects_out_of_range():
    assert fx.DUTY.from_real(0.5) == 16384
    assert fx.DUTY.from_real(1.5 / 32768) == 2  # tie -> up
    assert fx.DUTY.from_real(-1.5 / 32768) == -1  # tie -> up (toward +inf)
    with pytest.raises(ValueError, match=r"DUTY_Q15.*outside"):
        fx.DUTY.from_real(1.0)  # 32768 is not a register value
    with pytest.raises(ValueError, match="finite"):
        fx.SPEED.from_real(float("nan"))
    assert fx.ANGLE.to_real(3 << 23) == 1.5


def test_phase_extension_sits_below_the_phase_lsb():
    """PHASE word + PHASE_EXT word = the phase in Q56; the widths are stated once."""
    assert fx.PHASE_EXT.frac_bits == fx.PHASE.frac_bits + fx.PHASE_EXT.word_bits
    assert fx.PHASE_EXT_BITS == fx.PHASE_EXT.word_bits
    assert fx.PHASE_EXT_MASK == fx.PHASE_EXT.max_raw
    assert fx.PHASE_EXT.resolution == 2.0**-56
    assert fx.ANGLE_TO_SPEED_SHIFT == fx.ANGLE.frac_bits - fx.SPEED.frac_bits
