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


MAX_POINTS = 1000  # vertices a polygon (a zone, a blockage) may have
BOUNDS_MARGIN_M = 10.0  # a polygon may reach this far beyond the map (a zone drawn over its edge)
MAX_COORD_M = 1e7  # no coordinate of any map is larger (10 000 km): a larger one is a mistake or an attack


def outside(p: np.ndarray, bounds, margin_m: float = BOUNDS_MARGIN_M) -> int | None:
    """The index of the first vertex of ``p`` (N, 2) outside ``bounds`` (x_min, y_min, x_max,
    y_max) widened by ``margin_m``, or None."""
    x0, y0, x1, y1 = bounds
    bad = (p[:, 0] < x0 - margin_m) | (p[:, 0] > x1 + margin_m) | (p[:, 1] < y0 - margin_m) | (p[:, 1] > y1 + margin_m)
    hit = np.nonzero(bad)[0]
    return int(hit[0]) if len(hit) else None


def problem(polygon, bounds=None, margin_m: float = BOUNDS_MARGIN_M) -> str:
    """Why the polygon is no simple polygon of positive area (within ``bounds``, the map's
    (x_min, y_min, x_max, y_max) widened by ``margin_m``, when given), or "" when it is one.
    Simplicity is GEOS's (shapely), n log n in the vertices."""
    import shapely

    try:
        p = as_array(polygon)
    except (TypeError, ValueError):
        return "must be a list of [x, y] points"
    if len(p) < 3:
        return f"needs at least 3 points, got {len(p)}"
    if len(p) > MAX_POINTS:
        return f"has {len(p)} points, more than the {MAX_POINTS} a polygon may have"
    if not np.isfinite(p).all():
        return "has a coordinate that is not a finite number"
    if bounds is not None:
        k = outside(p, bounds, margin_m)
        if k is not None:
            x0, y0, x1, y1 = bounds
            return (f"point {k} ({p[k, 0]:g}, {p[k, 1]:g}) lies outside the map (x {x0:g} to {x1:g}, y {y0:g} to {y1:g} m, "
                    f"with {margin_m:g} m to spare)")
    if np.abs(p).max() > MAX_COORD_M:
        return f"has a coordinate beyond ±{MAX_COORD_M:g} m"
    centred = p - p.mean(axis=0)
    spread = np.linalg.svd(centred, compute_uv=False)
    if spread[0] == 0.0 or spread[1] <= 1e-12 * spread[0]:
        return "has no area (its points are on one line)"
    ring = shapely.LinearRing(p)
    if not shapely.is_simple(ring):
        reason = shapely.is_valid_reason(shapely.Polygon(p))
        where = ""
        if "[" in reason:
            try:
                x, y = (float(v) for v in reason[reason.index("[") + 1:reason.index("]")].split()[:2])
                where = f" near ({x:.2f}, {y:.2f})"
            except ValueError:
                pass
        return f"is not simple: it crosses itself{where}"
    if shapely.area(shapely.Polygon(p)) < 1e-9:
        return "has no area (its points are on one line)"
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
