"""Pictures people would rather look at than read: maps with routes, search footprints, stops.

Everything here writes PNG files with matplotlib's Agg backend (no display needed). Inputs are
values (grids, cell paths); nothing here plans.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from planner.grid import Grid  # noqa: E402


def _map_axes(grid: Grid, title: str, inflated: Grid | None = None):
    w_m, h_m = grid.size_m
    aspect = h_m / w_m if w_m else 1.0
    width_in = 10.0
    fig, ax = plt.subplots(figsize=(width_in, max(3.0, min(14.0, width_in * aspect + 0.8))), dpi=120)
    ox, oy, _ = grid.origin
    extent = (ox, ox + w_m, oy, oy + h_m)
    rgb = np.ones((*grid.occ.shape, 3))
    if inflated is not None:
        rgb[inflated.occ] = (0.85, 0.85, 0.85)  # inflation band: blocked for the robot's centre
    rgb[grid.occ] = (0.15, 0.15, 0.15)
    ax.imshow(rgb, extent=extent, origin="upper", interpolation="nearest")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    return fig, ax, extent


def draw_route(
    path,
    grid: Grid,
    cells: np.ndarray,
    title: str,
    visited: np.ndarray | None = None,
    inflated: Grid | None = None,
) -> Path:
    """Map, expanded/generated cells (if ``visited`` is given), the cell path, start and goal.

    cells: Shape (N, 2) (col, row) on ``grid``. visited: Shape (rows, cols), 1 generated,
    2 expanded. Written to ``path`` atomically.
    """
    fig, ax, extent = _map_axes(grid, title, inflated)
    if visited is not None:
        overlay = np.zeros((*visited.shape, 4))
        overlay[visited == 1] = (0.55, 0.75, 1.0, 0.35)
        overlay[visited == 2] = (0.2, 0.45, 0.95, 0.45)
        ax.imshow(overlay, extent=extent, origin="upper", interpolation="nearest")
    x, y = grid.cell_to_world(cells[:, 0], cells[:, 1])
    ax.plot(x, y, color="#d62728", lw=1.8, label=f"path ({len(cells)} cells)")
    ax.plot(x[0], y[0], "o", color="#2ca02c", ms=8, label="start")
    ax.plot(x[-1], y[-1], "*", color="#ff7f0e", ms=13, label="goal")
    if visited is not None:
        ax.plot([], [], "s", color=(0.2, 0.45, 0.95), alpha=0.6, label=f"expanded ({int((visited == 2).sum())})")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.85)
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    try:
        fig.savefig(tmp, bbox_inches="tight")
        tmp.replace(path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path
