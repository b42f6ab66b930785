"""The planning figure: force-closure regions over (theta, delta) and the tilt path.

Owns the drawing in the style of panel (b) of the paper's ``fig:tilt_planning``: for each
palm friction mu_C the shaded set of configurations in force closure, delimited by its
coloured boundary (red, blue, ... in the order given), and the straight tilt path from the
initial configuration (delta axis) to the target (theta axis). The legend and the title say
that the shaded regions are force closure; axes in degrees and millimetres. Uses matplotlib's
object-oriented API with the Agg canvas (no pyplot state, safe off the main thread).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tiltd.mechanics.maps import FcMap
from tiltd.mechanics.planning import TiltPlan

_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")


def plot_planning(maps: Mapping[str, FcMap], plan: TiltPlan | None, path: str | Path,
                  title: str = "") -> None:
    """Write the figure to ``path`` (PNG, or any format matplotlib infers from the name).

    Args:
        maps: force-closure maps keyed by mu_C (as a string), all on the same grid.
        plan: the tilt path to overlay, or None.
    """
    fig = Figure(figsize=(6.4, 4.2), dpi=150)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    items = list(maps.items())
    # Larger regions first, so the smaller ones stay visible on top.
    order = sorted(range(len(items)), key=lambda k: -int(items[k][1].closed.sum()))
    handles = []
    for k in order:
        key, m = items[k]
        colour = _COLOURS[k % len(_COLOURS)]
        th = np.degrees(m.theta_rad)
        de = 1e3 * m.delta_m
        z = m.closed.T.astype(float)
        if z.any():
            ax.contourf(th, de, z, levels=[0.5, 1.5], colors=[colour], alpha=0.18)
            ax.contour(th, de, z, levels=[0.5], colors=[colour], linewidths=1.6)
        handles.append((colour, f"force closure, $\\mu_C={key}$ (shaded)"))
    if plan is not None:
        p = plan.path
        ax.plot(np.degrees(p[:, 0]), 1e3 * p[:, 1], "k-", lw=1.8)
        ax.plot([0.0], [1e3 * plan.delta0_m], "ko", ms=6)
        ax.plot([np.degrees(plan.theta1_rad)], [0.0], "ks", ms=6)
        ax.annotate("initial configuration", (0.0, 1e3 * plan.delta0_m), xytext=(8, -12),
                    textcoords="offset points", fontsize=8)
        ax.annotate("target configuration", (np.degrees(plan.theta1_rad), 0.0),
                    xytext=(-40, 10), textcoords="offset points", fontsize=8)
    for colour, label in handles:
        ax.fill([], [], facecolor=colour, alpha=0.18, edgecolor=colour, lw=1.6, label=label)
    if plan is not None:
        ax.plot([], [], "k-", label=f"path (min margin {plan.min_margin:.3f})")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    first = items[0][1] if items else None
    if first is not None:
        ax.set_xlim(0.0, float(np.degrees(first.theta_rad[-1])))
        ax.set_ylim(0.0, float(1e3 * first.delta_m[-1]))
    ax.set_xlabel(r"tilt $\theta$ (deg)")
    ax.set_ylabel(r"palm contact $\delta$ (mm)")
    quantity = "shaded: configurations in force closure"
    ax.set_title(f"{title}\n{quantity}" if title else quantity, fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(str(path))
