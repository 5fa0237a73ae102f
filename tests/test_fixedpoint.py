"""Fixed-point formats and operations against exact references (Python ints, Fraction, apytypes)."""

from __future__ import annotations

import math
from fractions import Fraction

import apytypes as apy
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware import fixedpoint as fx

I64 = st.integers(-(2**63), 2**63 - 1)
I32 = st.integers(-(2**31), 2**31 - 1)
SETTINGS = settings(max_examples=300, deadline=None)


def arr(values: list[int]) -> np.ndarray:
    return np.array(values, dtype=np.int64)


def apy_from_raw(raw: int, bits: int, frac_bits: int) -> apy.APyFixed:
    """The apytypes number whose two's-complement raw value is ``raw``."""
    return apy.APyFixed(raw & ((1 << bits) - 1), bits=bits, int_bits=bits - frac_bits)


def apy_to_raw(a: apy.APyFixed) -> int:
    b, n = int(a.to_bits()), a.bits
    return b - (1 << n) if b >= 1 << (n - 1) else b


@SETTINGS
@given(st.lists(I64, min_size=1, max_size=20), st.sampled_from([16, 32]), st.booleans())
def test_wrap_matches_twos_complement(values, bits, signed):
    got = fx.wrap(arr(values), bits, signed)
    for v, g in zip(values, got, strict=True):
        ref = apy_from_raw(v, 64, 0).cast(
            int_bits=bits, frac_bits=0, overflow=apy.OverflowMode.WRAP
        )
        expected = apy_to_raw(ref) if signed else v % (1 << bits)
        assert int(g) == expected
        if signed:
            assert -(2 ** (bits - 1)) <= int(g) < 2 ** (bits - 1)
            assert (int(g) - v) % (1 << bits) == 0


@SETTINGS
@given(st.lists(st.integers(0, 65535), min_size=2, max_size=30))
def test_wrap_i16_difference_recovers_small_steps(readings):
    """Differences of 16-bit readings, wrapped to int16, equal the true step when |step| < 2**15."""
    true = np.cumsum(
        [0]
        + [
            ((b - a + 32768) % 65536) - 32768
            for a, b in zip(readings[:-1], readings[1:], strict=True)
        ]
    )
    regs = arr(readings)
    d = fx.wrap_i16(regs[1:] - regs[:-1])
    assert np.array_equal(np.concatenate([[0], np.cumsum(d)]), true)
    assert np.array_equal((regs[0] + true) % 65536, regs)


@SETTINGS
@given(st.lists(I64, min_size=1, max_size=20))
def test_sat_i32_matches_apytypes_saturation(values):
    got = fx.sat_i32(arr(values))
    for v, g in zip(values, got, strict=True):
        ref = apy_from_raw(v, 64, 0).cast(int_bits=32, frac_bits=0, overflow=apy.OverflowMode.SAT)
        assert int(g) == apy_to_raw(ref) == min(max(v, -(2**31)), 2**31 - 1)


@SETTINGS
@given(st.lists(st.integers(-(2**62), 2**62), min_size=1, max_size=20), st.integers(0, 40))
def test_asr_is_floor_division(values, n):
    got = fx.asr(arr(values), n)
    for v, g in zip(values, got, strict=True):
        assert int(g) == math.floor(Fraction(v, 2**n))
        if n:
            ref = apy_from_raw(v, 64, n).cast(
                int_bits=64, frac_bits=0, quantization=apy.QuantizationMode.TRN
            )
            assert int(g) == apy_to_raw(ref)


@SETTINGS
@given(st.lists(st.integers(-(2**62), 2**62), min_size=1, max_size=20), st.integers(0, 40))
def test_shift_round_is_round_half_up(values, n):
    got = fx.shift_round(arr(values), n)
    for v, g in zip(values, got, strict=True):
        assert int(g) == math.floor(Fraction(v, 2**n) + Fraction(1, 2))
        if n:
            ref = apy_from_raw(v, 64, n).cast(
                int_bits=65, frac_bits=0, quantization=apy.QuantizationMode.RND
            )
            assert int(g) == apy_to_raw(ref)


def test_shift_round_ties_go_up():
    assert fx.shift_round(arr([5, -5, 3, -3, 7, -7]), 1).tolist() == [3, -2, 2, -1, 4, -3]


@SETTINGS
@given(st.lists(st.tuples(I32, I32), min_size=1, max_size=20), st.integers(0, 31))
def test_mul_shift_round_matches_exact_product(pairs, n):
    a = arr([p[0] for p in pairs])
    b = arr([p[1] for p in pairs])
    got = fx.mul_shift_round(a, b, n)
    for (x, y), g in zip(pairs, got, strict=True):
        assert int(g) == math.floor(Fraction(x * y, 2**n) + Fraction(1, 2))
        prod = apy_from_raw(x, 32, n) * apy_from_raw(y, 32, 0)
        assert int(g) == apy_to_raw(
            prod.cast(int_bits=70, frac_bits=0, quantization=apy.QuantizationMode.RND)
        )


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 2**56), st.integers(1, 2**32)), min_size=1, max_size=20))
def test_udiv_matches_c_division_of_non_negatives(pairs):
    got = fx.udiv(arr([p[0] for p in pairs]), arr([p[1] for p in pairs]))
    for (a, b), g in zip(pairs, got, strict=True):
        assert int(g) == a // b == int(Fraction(a, b))  # floor == trunc for a >= 0


def test_operations_write_in_place():
    x = arr([7, -7, 1 << 40])
    out = np.zeros_like(x)
    assert fx.shift_round(x, 2, out=out) is out
    assert fx.wrap_i32(x, out=out) is out
    assert out.tolist() == [7, -7, 0]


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


@SETTINGS
@given(
    st.lists(st.tuples(st.integers(-(2**55), 2**55), st.integers(0, 8)), min_size=1, max_size=20)
)
def test_shift_round_var_is_round_half_up_per_element(pairs):
    x = arr([p[0] for p in pairs])
    n = arr([p[1] for p in pairs])
    half = (1 << n) >> 1
    got = fx.shift_round_var(x, n, half)
    for (v, k), g in zip(pairs, got, strict=True):
        assert int(g) == math.floor(Fraction(v, 2**k) + Fraction(1, 2))
        assert int(g) == int(fx.shift_round(arr([v]), k)[0])


def test_phase_extension_sits_below_the_phase_lsb():
    """PHASE word + PHASE_EXT word = the phase in Q56; the widths are stated once."""
    assert fx.PHASE_EXT.frac_bits == fx.PHASE.frac_bits + fx.PHASE_EXT.word_bits
    assert fx.PHASE_EXT_BITS == fx.PHASE_EXT.word_bits
    assert fx.PHASE_EXT_MASK == fx.PHASE_EXT.max_raw
    assert fx.PHASE_EXT.resolution == 2.0**-56
    assert fx.ANGLE_TO_SPEED_SHIFT == fx.ANGLE.frac_bits - fx.SPEED.frac_bits
