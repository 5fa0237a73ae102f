"""The demo's figure: unwrapped leg angles of both tripods and the body position over time."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from host_tools.rig import TerrainRig

#: legs drawn, one per tripod (leg 0 in tripod A, leg 1 in tripod B)
PLOTTED_LEGS = ((0, "leg 0 (tripod A)"), (1, "leg 1 (tripod B)"))


def demo_series(
    history: list[tuple[int, NDArray, NDArray]],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(t [s], multi-turn leg angles (T, 6) [rad], body position (T,) [m]) of robot 0.

    The rig records the board's true multi-turn angles; any 2 pi wrap left in them (none is
    expected) is removed along time, so a line drawn through them never jumps by a turn.
    """
    t = np.array([h[0] for h in history], dtype=np.float64) * 1e-6
    angle = np.array([h[1][0] for h in history], dtype=np.float64).reshape(-1, 6)
    x = np.array([h[2][0] for h in history], dtype=np.float64)
    return t, np.unwrap(angle, axis=0), x


def plot_demo(rig: TerrainRig, spans: dict[str, tuple[float, float]], path: Path) -> Path:
    """Write ``path`` (PNG): unwrapped leg angles of legs 0 (tripod A) and 1 (tripod B) in
    turns, and the rig's body position, with each gait's measured span shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, angle, x = demo_series(rig.history or [])
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    step = max(1, len(t) // 20000)
    for leg, label in PLOTTED_LEGS:
        ax1.plot(t[::step], angle[::step, leg] / (2 * np.pi), lw=1, label=label)
    ax1.set_ylabel("leg angle, unwrapped [turns]")
    ax1.legend(loc="upper left")
    ax2.plot(t, 100 * x, color="k", label="body (rig)")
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
