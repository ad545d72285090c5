"""A blockage drawn into a loaded site around itself (``mission.site.loading.blocked``): the
robots' planning grids and the points' reach made again only in windows about the blockage,
each the same as made over the whole map.

A blockage only blocks cells: a planning grid changes only where its map's clearance did, and a
point a robot reached before is cut off from it only if the blockage separates the two. Within a
window W about the blockage, with a margin of unchanged cells, the free cells are labelled before
and after (4-connected, as ``loading._components``). Where every two cells of W's border that
were joined inside W before still are, every path of the map that crossed W still has a way
through it, so whatever lies outside W stays joined as it was; a cell inside W is joined to the
outside if its component in W reaches W's border, else only to its component in W. Where that
does not hold (the blockage cuts a corridor), None: the caller labels the whole grid.
"""

from __future__ import annotations

import math

import numpy as np


def block_aligned(window, rows: int, cols: int, k: int) -> tuple[int, int, int, int]:
    """A window of map cells (r0, r1, c0, c1: rows counted from the top, ends excluded) grown to
    whole cells of a planning grid ``k`` times coarser: rows from the bottom and columns from
    the left to multiples of ``k`` (``planner.grid.Grid.coarsen`` keeps the lower-left corner
    and pads at the top and the right), or to the map's edge."""
    r0, r1, c0, c1 = window
    lo, hi = (rows - r1) // k * k, min(-(-(rows - r0) // k) * k, rows)  # (rows from the bottom)
    return rows - hi, rows - lo, c0 // k * k, min(-(-c1 // k) * k, cols)


def coarse_window(window, rows: int, k: int) -> tuple[int, int, int, int]:
    """The cells of the planning grid ``k`` times coarser that a ``block_aligned`` window of a
    map of ``rows`` rows covers (rows from the top, ends excluded)."""
    r0, r1, c0, c1 = window
    rows_c = -(-rows // k)
    return rows_c - -(-(rows - r0) // k), rows_c - (rows - r1) // k, c0 // k, -(-c1 // k)


def planning_patched(old, new_map, windows, radius_m: float, planning_resolution: float | None):
    """``planner.smooth.planning_grid(new_map, radius_m, planning_resolution)`` made from ``old``
    (the same of the map before) and ``new_map``, which differ only in ``windows`` of map cells
    (occupancy and clearance): each made again alone, as the whole map's would be there."""
    from dataclasses import replace

    from planner.grid import Grid
    from planner.smooth import planning_grid

    k = int(round(old.resolution / new_map.resolution))
    occ = np.array(old.occ)
    for window in windows:
        r0, r1, c0, c1 = fine = block_aligned(window, new_map.rows, new_map.cols, k)
        part = Grid(new_map.occ[r0:r1, c0:c1], new_map.resolution, new_map.origin, new_map.source)
        part.with_clearance(new_map.clearance_m[r0:r1, c0:c1])
        q0, q1, d0, d1 = coarse_window(fine, new_map.rows, k)
        occ[q0:q1, d0:d1] = planning_grid(part, radius_m, planning_resolution).occ
    return replace(old, occ=occ)


def grown(windows, rows: int, cols: int, margin: int) -> list[tuple[int, int, int, int]]:
    """``windows`` (r0, r1, c0, c1) grown by ``margin`` cells within the grid, those that then
    overlap or touch merged into their bounding box, until none do."""
    out = [(max(r0 - margin, 0), min(r1 + margin, rows), max(c0 - margin, 0), min(c1 + margin, cols)) for r0, r1, c0, c1 in windows]
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if a[0] <= b[1] and b[0] <= a[1] and a[2] <= b[3] and b[2] <= a[3]:
                    out[i] = (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return sorted(out)


def joined_within(old_occ: np.ndarray, new_occ: np.ndarray, windows) -> list | None:
    """Per window (disjoint, r0, r1, c0, c1 on the grid, cells outside every window the same in
    ``old_occ`` and ``new_occ``): its free cells' labels on ``new_occ`` and the set of those
    that reach its border (the map's edge is no border: nothing lies beyond it); None where a
    window parts border cells it joined before (see the module docstring)."""
    from scipy import ndimage

    rows, cols = new_occ.shape
    out = []
    for r0, r1, c0, c1 in windows:
        before = ndimage.label(~old_occ[r0:r1, c0:c1])[0]
        after = ndimage.label(~new_occ[r0:r1, c0:c1])[0]
        edge = np.zeros(after.shape, dtype=bool)
        edge[0, :], edge[-1, :], edge[:, 0], edge[:, -1] = r0 > 0, r1 < rows, c0 > 0, c1 < cols
        pairs = np.unique(np.stack([before[edge], after[edge]], axis=1), axis=0)
        pairs = pairs[pairs[:, 0] > 0]
        if (pairs[:, 1] == 0).any() or len(np.unique(pairs[:, 0])) != len(pairs):
            return None  # (a border cell blocked, or two joined before now apart)
        out.append((after, frozenset(pairs[:, 1].tolist())))
    return out


def place_of(row: int, col: int, windows, labels) -> tuple:
    """Where a free cell is joined on the grid after: ``("outside",)`` to what lay outside the
    windows (joined as before), else ``(window, label)`` to its component in its window alone."""
    for w, ((r0, r1, c0, c1), (after, border)) in enumerate(zip(windows, labels)):
        if r0 <= row < r1 and c0 <= col < c1:
            label = int(after[row - r0, col - c0])
            return ("outside",) if label in border else (w, label)
    return ("outside",)


def reach_patched(cfg, site, planning: dict, maps: dict, windows) -> dict | None:
    """Point id -> the robots that reach it (``loading._reach``) on the blocked ``planning``
    grids and ``maps`` (robot id -> each), made from the site's own reach: a robot that did not
    reach a point before does not now; one that did, if the blockage does not part them (on
    its planning grid, ``joined_within`` about ``windows`` of map cells) and the point still
    joins its cell (asked again only near a window). None where a window parts the grid."""
    from planner.smooth import joins_its_cell

    places: dict = {}  # id of a planning grid -> (its windows, their labels)
    for r in cfg.robots:
        g, old = planning[r.id], site.planning[r.id]
        if id(g) not in places:
            k = int(round(g.resolution / site.grid.resolution))
            coarse = [coarse_window(block_aligned(w, site.grid.rows, site.grid.cols, k), site.grid.rows, k) for w in windows]
            mine = grown(coarse, g.rows, g.cols, 1)
            labels = joined_within(old.occ, g.occ, mine)
            if labels is None:
                return None
            places[id(g)] = (mine, labels)
    near_m = max(g.resolution for g in planning.values()) + 2 * site.grid.resolution
    res, (x0, y0, _yaw), rows = site.grid.resolution, site.grid.origin, site.grid.rows

    def near(x: float, y: float) -> bool:  # (within a window of map cells, and a cell or two)
        col, row = (x - x0) / res, rows - (y - y0) / res
        return any(r0 - near_m / res <= row <= r1 + near_m / res and c0 - near_m / res <= col <= c1 + near_m / res
                   for r0, r1, c0, c1 in windows)

    home = {}
    for r in cfg.robots:
        g = planning[r.id]
        c, row = g.world_to_cell(r.start[0], r.start[1])
        home[r.id] = None if not g.in_bounds(c, row) or g.occ[row, c] else place_of(row, c, *places[id(g)])
    out = {}
    for p in cfg.inspection:
        ok = []
        for rid in site.reach[p.id]:
            g = planning[rid]
            c, row = g.world_to_cell(p.pose[0], p.pose[1])
            if home[rid] is None or g.occ[row, c] or place_of(row, c, *places[id(g)]) != home[rid]:
                continue
            if near(p.pose[0], p.pose[1]) and not joins_its_cell(g, maps[rid], site.robot(rid).radius, *p.pose[:2]):
                continue
            ok.append(rid)
        out[p.id] = tuple(r.id for r in cfg.robots if r.id in ok)
    return out
