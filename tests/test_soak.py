"""Soak in the suite (issue 10): benchmarks/soak.py's random operator in lockstep, a minute of
emulated time by default and ten minutes in the slow set; no invariant may break."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "soak", Path(__file__).resolve().parents[1] / "benchmarks" / "soak.py"
)
assert _SPEC is not None and _SPEC.loader is not None
soak_mod = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(soak_mod)


def _check(seconds: float, seed: int) -> dict:
    r = soak_mod.soak(seconds, seed)
    assert r["violations"] == [] and r["bad_sequence"] == 0
    assert r["emulated_s"] >= seconds
    assert sum(r["actions"].values()) == r["operator_steps"] > 5
    return r


def test_soak_one_emulated_minute() -> None:
    r = _check(60, seed=3)
    assert r["results"].get("ACCEPTED", 0) > 0


@pytest.mark.slow
def test_soak_ten_emulated_minutes() -> None:
    r = _check(600, seed=4)
    assert r["rss_end_kb"] - r["rss_start_kb"] < 50_000  # flat: no growth with time
