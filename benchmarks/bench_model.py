"""Speed figures of the plant: the 401 x 801 model landscape and the time-domain integrator.

Run: ``python benchmarks/bench_model.py``. Prints figures; asserts nothing.
"""

from __future__ import annotations

import time

import numpy as np

from host_tools.plant import body, ideal, model
from host_tools.plant.forces import ANISOTROPIC, ISOTROPIC


def best_of(fn, repeat: int = 7) -> float:
    """Best wall time of ``repeat`` calls [s]."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    for law in (ANISOTROPIC, ISOTROPIC):
        dt = best_of(lambda law=law: model.landscape(0.5, 8.0, law))
        print(
            f"landscape 401 x 801 ({law.kind:5s}): {dt * 1e3:7.2f} ms "
            f"({401 * 801 / dt / 1e6:.1f} M gaits/s)"
        )
    ts, t0, dc = model.GAITS["sgk"]
    t = np.arange(0.0, 10.0, 1e-3)
    ang = ideal.ideal_leg_angles(t, ts, t0, dc, 8.0)
    dt = best_of(lambda: body.integrate_body(t, ang, max_step_s=None), 3)
    print(
        f"integrate_body, 10 s at 1 kHz, 1 robot:   {dt * 1e3:7.2f} ms "
        f"(real-time factor {10.0 / dt:.0f})"
    )
    n = 64
    batch = np.broadcast_to(ang, (n, *ang.shape))
    dt = best_of(lambda: body.integrate_body(t, batch, max_step_s=None), 3)
    print(f"integrate_body, 10 s at 1 kHz, {n} robots: {dt * 1e3:7.2f} ms")
    for robots in (1, n):
        integ = body.BodyIntegrator(robots)
        steps = 2000
        a = np.broadcast_to(ang[:steps, None, :], (steps, robots, 6))
        start = time.perf_counter()
        for k in range(steps):
            integ.update(t[k], a[k])
        per = (time.perf_counter() - start) / steps
        print(f"BodyIntegrator.update, {robots:2d} robot(s):        {per * 1e6:7.1f} us per tick")


if __name__ == "__main__":
    main()
