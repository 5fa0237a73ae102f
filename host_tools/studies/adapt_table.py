"""The adaptive mode's table, learnt offline from the closed-loop sweep: the best fixed gait
on a few grounds, one row each, keyed by the ground resistance the firmware measures.

How (``sandbot``-free, a study): the project's closed-form model proposes candidates (the
fastest few gaits at each phi of a grid, among those the firmware accepts at the host's
omega: :func:`model_candidates`); the batched HIL rig measures every candidate on uniform
ground of every phi (:func:`closed_loop_speeds`, as ``sandbot sweep`` measures); and
:func:`table_at` keeps, for each chosen ground, the fastest candidate there, with the row's
lower edge halfway (geometrically) between its ground's resistance and the one below.

Why few rows: the onset of walking near phi 0.58 is steep (the best speed doubles between
phi 0.5775 and 0.5825, k 54.1 to 55.9 N/m), so rows that follow it have edges closer than the
firmware's reading error (its resistance differs by ~1 % between gaits on one ground), and the
mode hops between them. docs/adaptation.md, "The table", has the figures of both.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from firmware.config import FirmwareConfig, check_gait_arrays
from firmware.states import ResultCode
from host_tools.plant.forces import ANISOTROPIC, ForceLaw
from host_tools.plant.model import speed
from host_tools.plant.terrain import PHI_RANGE

#: the gait grid searched per phi: theta_s, theta_0 [rad], d_c
GRID = (np.linspace(0.0, 2.0, 41), np.linspace(-1.6, 0.6, 45), np.linspace(0.30, 0.90, 25))


def accepted_grid(omega: float, cfg: FirmwareConfig | None = None) -> NDArray[np.float64]:
    """The (n, 3) gaits of :data:`GRID` the firmware accepts at ``omega``."""
    cfg = cfg if cfg is not None else FirmwareConfig()
    ts, t0, dc = (a.ravel() for a in np.meshgrid(*GRID, indexing="ij"))
    c = cfg.consts
    codes, _ = check_gait_arrays(ts, t0, dc, omega, c.tick_hz, c.max_step_q24)
    ok = codes == int(ResultCode.ACCEPTED)
    return np.stack([ts[ok], t0[ok], dc[ok]], axis=1)


def default_phis() -> NDArray[np.float64]:
    """PHI_RANGE in steps of 0.001."""
    lo, hi = PHI_RANGE
    return np.round(np.arange(lo, hi + 1e-9, 0.001), 4)


def model_candidates(
    omega: float, phis: NDArray[np.float64], top: int = 4, law: ForceLaw = ANISOTROPIC
) -> NDArray[np.float64]:
    """The (n, 3) gaits that are among the model's ``top`` fastest at some phi of ``phis``
    (the candidates a closed-loop table search runs)."""
    grid = accepted_grid(omega)
    keep: set[int] = set()
    for p in phis:
        v = speed(grid[:, 0], grid[:, 1], grid[:, 2], omega, law.at_phi(float(p)))
        keep.update(int(i) for i in np.argsort(-v)[:top])
    return grid[sorted(keep)]


def closed_loop_speeds(
    gaits: NDArray[np.float64],
    phis: NDArray[np.float64],
    omega: float,
    settle_cycles: int = 2,
    measure_cycles: int = 10,
    threads: int | None = None,
) -> NDArray[np.float64]:
    """(len(phis), n) closed-loop speeds [m/s] of ``gaits`` (n, 3) at ``omega`` on uniform
    ground of each phi: the batched HIL rig, measured as ``sandbot sweep`` measures (NaN
    where the firmware refused the gait or the lane faulted)."""
    from host_tools.studies.sweep import SweepSpec, run_gaits

    g4 = np.column_stack([gaits, np.full(len(gaits), omega)])
    out = np.empty((len(phis), len(gaits)))
    for i, p in enumerate(phis):
        spec = SweepSpec((0.0,), (0.0,), (0.5,), (omega,), law_params={"phi": float(p)},
                         settle_cycles=settle_cycles, measure_cycles=measure_cycles)  # fmt: skip
        out[i] = run_gaits(spec, g4, threads).speed_m_s
    return out


def table_at(
    v: NDArray[np.float64],
    grid: NDArray[np.float64],
    phis: NDArray[np.float64],
    at_phis: tuple[float, ...],
    law: ForceLaw = ANISOTROPIC,
) -> tuple[tuple[float, float, float, float], ...]:
    """A coarse table: one row per ground of ``at_phis`` (ascending), its gait the fastest
    of ``grid`` there by the speeds ``v`` (len(phis), n); each row's lower edge the
    resistance halfway (geometrically) between its ground's and the one below. Few rows far
    apart keep every reading away from an edge (the module doc)."""
    v = np.nan_to_num(np.asarray(v, dtype=np.float64), nan=0.0)
    rows: list[tuple[float, float, float, float]] = []
    k_prev = 0.0
    for j, p in enumerate(at_phis):
        i = int(np.argmin(np.abs(phis - p)))
        g = grid[int(np.argmax(v[i]))]
        k = law.at_phi(float(phis[i])).k_phi_n_m
        k_lo = 0.0 if j == 0 else round(math.sqrt(k_prev * k), 2)
        ts, t0, dc = (round(float(x), 3) for x in g)
        rows.append((k_lo, ts, t0, dc))
        k_prev = k
    return tuple(rows)
