"""The demo's figure: leg angles of both tripods and the body position over time."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from host_tools.rig import TerrainRig


def plot_demo(rig: TerrainRig, spans: dict[str, tuple[float, float]], path: Path) -> Path:
    """Write ``path`` (PNG): wrapped leg angles of legs 0 (tripod A) and 1 (tripod B), and the
    rig's body position, with each gait's measured span shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hist = rig.history or []
    t = np.array([h[0] for h in hist], dtype=np.float64) * 1e-6
    angle = np.array([h[1][0] for h in hist], dtype=np.float64)  # (T, 6), robot 0
    x = np.array([h[2][0] for h in hist], dtype=np.float64)
    wrapped = (angle + np.pi) % (2 * np.pi) - np.pi
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    step = max(1, len(t) // 20000)
    ax1.plot(t[::step], wrapped[::step, 0], ".", ms=1, label="leg 0 (tripod A)")
    ax1.plot(t[::step], wrapped[::step, 1], ".", ms=1, label="leg 1 (tripod B)")
    ax1.set_ylabel("leg angle [rad]")
    ax1.set_ylim(-np.pi, np.pi)
    ax1.legend(loc="upper right", markerscale=8)
    ax2.plot(t, 100 * x, color="k")
    ax2.set_ylabel("body position [cm]")
    ax2.set_xlabel("firmware time [s]")
    colours = ("tab:red", "tab:blue", "tab:green")
    for (name, (a, b)), c in zip(spans.items(), colours, strict=False):
        for ax in (ax1, ax2):
            ax.axvspan(a, b, color=c, alpha=0.12)
        ax2.text((a + b) / 2, ax2.get_ylim()[1] * 0.9, name.upper(), ha="center", color=c)
    fig.suptitle("sandbot demo: closed loop on granular media (anisotropic law)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
