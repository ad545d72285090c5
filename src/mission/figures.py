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


def draw_smooth_route(path, grid: Grid, route, cells: np.ndarray | None, title: str, stops=(), inflated: Grid | None = None) -> Path:
    """Map with the grid path (thin), the smoothed route coloured by leg, rounded curves, kept
    corners (the robot turns in place) and numbered stops.

    route: planner.smooth.SmoothRoute, or a sequence of them (a route through several stops).
    stops: (label, x, y) tuples drawn as numbered markers.
    """
    routes = route if isinstance(route, (list, tuple)) else [route]
    fig, ax, _ = _map_axes(grid, title, inflated)
    if cells is not None:
        cx, cy = grid.cell_to_world(cells[:, 0], cells[:, 1]) if cells.dtype.kind == "i" else (cells[:, 0], cells[:, 1])
        ax.plot(cx, cy, color="#7f7f7f", lw=0.8, label="grid path")
    first = True
    for r in routes:
        for leg in r.legs:
            curved = np.abs(leg.kappa) > 1e-9
            ax.plot(leg.x, leg.y, color="#1f77b4", lw=2.0, label="smoothed route" if first else None)
            ax.plot(np.where(curved, leg.x, np.nan), np.where(curved, leg.y, np.nan), color="#d62728", lw=2.4,
                    label="rounded corners" if first else None)
            first = False
        for leg in r.legs[1:]:
            ax.plot(leg.x[0], leg.y[0], "s", mfc="none", mec="#9467bd", ms=9, mew=2)
    if any(len(r.legs) > 1 for r in routes):
        ax.plot([], [], "s", mfc="none", mec="#9467bd", ms=9, mew=2, label="turn in place")
    start = routes[0].legs[0]
    ax.plot(start.x[0], start.y[0], "o", color="#2ca02c", ms=9, label="start")
    for i, (label, x, y) in enumerate(stops, start=1):
        ax.plot(x, y, "o", color="#ff7f0e", ms=11, mec="k")
        ax.annotate(str(i), (x, y), ha="center", va="center", fontsize=7, fontweight="bold")
        ax.annotate(label, (x, y), xytext=(6, 6), textcoords="offset points", fontsize=7)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.85)
    return _save(fig, path)


def draw_speed_profile(path, timed, limits, title: str) -> Path:
    """Two panels: v(s) against its limits (vmax, narrow passage, lateral acceleration), and
    a(t) against [-bmax, amax]. timed: planner.timing.TimedRoute; limits: MotionLimits."""
    fig, (ax_v, ax_a) = plt.subplots(2, 1, figsize=(10, 6.5), dpi=120)
    for k, (prof, off) in enumerate(zip(timed.profiles, timed.leg_offsets_s)):
        s = prof.leg.s + off
        lims = prof.limits
        lateral = np.minimum(lims["lateral"], limits.vmax * 1.5)
        ax_v.plot(s, lateral, color="#ff7f0e", lw=0.9, label="lateral limit" if k == 0 else None)
        ax_v.plot(s, lims["narrow"], color="#9467bd", lw=0.9, label="narrow-passage limit" if k == 0 else None)
        ax_v.fill_between(s, 0, lims["v_lim"], color="#2ca02c", alpha=0.12, label="allowed" if k == 0 else None)
    traj = timed.trajectory
    ax_v.axhline(limits.vmax, color="k", ls="--", lw=0.8, label="vmax")
    moving = traj.v > 1e-9
    ax_v.plot(np.where(moving, traj.s, np.nan), np.where(moving, traj.v, np.nan), color="#1f77b4", lw=1.6, label="v (TOPP-RA)")
    ax_v.set_xlabel("s [m]")
    ax_v.set_ylabel("v [m/s]")
    ax_v.set_ylim(0, limits.vmax * 1.25)
    ax_v.set_title(title)
    ax_v.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax_a.plot(traj.t, traj.a, color="#1f77b4", lw=1.0, label="a")
    ax_a.axhline(limits.amax, color="#d62728", ls="--", lw=0.8, label="amax")
    ax_a.axhline(-limits.bmax, color="#d62728", ls=":", lw=0.8, label="-bmax")
    for st in timed.stops:
        ax_a.axvspan(st.eta_s, st.depart_s, color="#ff7f0e", alpha=0.15)
    ax_a.set_xlabel("t [s]")
    ax_a.set_ylabel("a [m/s²]")
    ax_a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
