"""Record tests/data/gait_acceptance_golden.npz: the gait acceptance's results (result codes and
quantised gaits, the placeholders of rejected gaits included) of the numpy implementation,
before it became a kernel (h8: recorded with this script in a checkout of feb6221). ``python tests/record_gait_golden.py``; tests/test_gait_golden.py
checks the current code against it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from firmware.clock import GAITQ_FIELDS
from firmware.config import check_gait_arrays

GOLDEN = Path(__file__).with_name("data") / "gait_acceptance_golden.npz"
N = 4000


def inputs() -> dict[str, np.ndarray]:
    """Random gaits around and beyond every range, with the edges, NaN and infinities."""
    rng = np.random.default_rng(20261216)
    ts = rng.uniform(-0.2, 2.2, N)
    t0 = rng.uniform(-2.1, 2.1, N)
    dc = rng.uniform(-0.05, 1.05, N)
    om = rng.uniform(-1.0, 21.0, N)
    ts[:6] = [0.0, 2.0, np.nextafter(2.0, 3.0), -0.0, np.nan, np.inf]
    om[6:12] = [np.nextafter(0.0, 1.0), 20.0, np.nextafter(20.0, 21.0), 0.0, np.nan, -np.inf]
    dc[12:16] = [np.nan, 0.0, 1.0, 0.5]
    t0[16:22] = [np.nan, np.inf, -2.0, 2.0, np.nextafter(2.0, 3.0), np.nextafter(-2.0, -3.0)]
    hz = rng.choice([250, 500, 1000, 2000, 10000], N).astype(np.int64)
    ms = rng.integers(1, 1 << 22, N).astype(np.int64)
    return {"theta_s": ts, "theta_0": t0, "d_c": dc, "omega": om, "tick_hz": hz,
            "max_step_q24": ms}  # fmt: skip


def main() -> None:
    given = inputs()
    codes, q = check_gait_arrays(*given.values())
    print(f"accepted {int((codes == 0).sum())} of {N}; codes {np.unique(codes)}")
    np.savez_compressed(GOLDEN, **given, codes=codes, **{f: getattr(q, f) for f in GAITQ_FIELDS})


if __name__ == "__main__":
    main()
