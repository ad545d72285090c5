"""Polygons in the map frame (metres): inside tests, distances, simple-polygon checks, and
blocking a polygon in a grid. Keep-out and speed zones are made of them."""

from __future__ import annotations

import numpy as np

from planner.grid import Grid


def as_array(polygon) -> np.ndarray:
    """The vertices as an (N, 2) float array (not closed: the last vertex joins the first)."""
    return np.asarray(polygon, dtype=float).reshape(-1, 2)


def inside(polygon, x, y) -> np.ndarray:
    """Whether each point (x, y) lies inside the polygon (even-odd rule)."""
    p = as_array(polygon)
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    out = np.zeros(np.broadcast(x, y).shape, dtype=bool)
    for (x0, y0), (x1, y1) in zip(p, np.roll(p, -1, axis=0)):
        crosses = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        out ^= crosses & (x < at)
    return out


def distance(polygon, x, y) -> np.ndarray:
    """Distance in metres from each point to the polygon (0 inside)."""
    p = as_array(polygon)
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    best = np.full(np.broadcast(x, y).shape, np.inf)
    for (x0, y0), (x1, y1) in zip(p, np.roll(p, -1, axis=0)):
        dx, dy = x1 - x0, y1 - y0
        t = np.clip(((x - x0) * dx + (y - y0) * dy) / max(dx * dx + dy * dy, 1e-18), 0.0, 1.0)
        best = np.minimum(best, np.hypot(x - (x0 + t * dx), y - (y0 + t * dy)))
    return np.where(inside(p, x, y), 0.0, best)


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _segments_cross(a, b, c, d) -> bool:
    d1, d2, d3, d4 = _cross(c, d, a), _cross(c, d, b), _cross(a, b, c), _cross(a, b, d)
    return (d1 > 0) != (d2 > 0) and (d3 > 0) != (d4 > 0) and min(abs(d1), abs(d2), abs(d3), abs(d4)) > 1e-12


def problem(polygon) -> str:
    """Why the polygon is no simple polygon of positive area, or "" when it is one."""
    p = as_array(polygon)
    if len(p) < 3:
        return f"needs at least 3 points, got {len(p)}"
    if not np.isfinite(p).all():
        return "has a coordinate that is not a finite number"
    area = 0.5 * abs(float(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1))))
    if area < 1e-9:
        return "has no area (its points are on one line)"
    n = len(p)
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbouring edges share a vertex
            if _segments_cross(p[i], p[(i + 1) % n], p[j], p[(j + 1) % n]):
                return f"is not simple: edge {i} crosses edge {j}"
    return ""


def block(grid: Grid, polygons) -> Grid:
    """The grid with every cell that any of the polygons touches blocked (a cell whose centre
    is within half a cell diagonal of a polygon), so nothing planned on it enters them."""
    if not polygons:
        return grid
    occ = grid.occ.copy()
    res = grid.resolution
    x0, y0, _ = grid.origin
    half = res * np.sqrt(0.5)
    for poly in polygons:
        p = as_array(poly)
        c0 = max(int(np.floor((p[:, 0].min() - x0) / res)) - 1, 0)
        c1 = min(int(np.ceil((p[:, 0].max() - x0) / res)) + 1, grid.cols)
        r_lo = max(int(np.floor((p[:, 1].min() - y0) / res)) - 1, 0)  # rows counted from the bottom
        r_hi = min(int(np.ceil((p[:, 1].max() - y0) / res)) + 1, grid.rows)
        if c1 <= c0 or r_hi <= r_lo:
            continue
        cols, rows_up = np.meshgrid(np.arange(c0, c1), np.arange(r_lo, r_hi))
        xs, ys = x0 + (cols + 0.5) * res, y0 + (rows_up + 0.5) * res
        hit = distance(p, xs, ys) <= half
        occ[grid.rows - 1 - rows_up[hit], cols[hit]] = True
    return Grid(occ, res, grid.origin, grid.source)


def around(points, radius_m: float, sides: int = 12) -> list[tuple[float, float]]:
    """The convex polygon around ``points`` ((x, y) metres) and a disc of ``radius_m`` about
    each: the convex hull of ``sides``-gons circumscribing those discs, counter-clockwise."""
    from scipy.spatial import ConvexHull

    p = as_array(points)
    r = radius_m / np.cos(np.pi / sides)  # (the polygon's edges touch the circle, so it covers the disc)
    a = np.arange(sides) * 2.0 * np.pi / sides
    ring = np.stack([np.cos(a), np.sin(a)], axis=1) * r
    cloud = (p[:, None, :] + ring[None, :, :]).reshape(-1, 2)
    hull = ConvexHull(cloud)
    return [(float(round(x, 4)), float(round(y, 4))) for x, y in cloud[hull.vertices]]
