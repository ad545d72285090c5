"""From a cell path to a smooth, collision-free route: shortcutting and corner rounding.

Clearance of a point p (metres), a lower bound on its distance to any obstacle, from the map's
clearance at the centre c of the cell containing p (triangle inequality):

    clear(p) = clearance_m[cell(p)] - |p - c|

The route keeps clear(p) >= radius everywhere:
- plan on ``planning_grid``: the map inflated by radius + half a cell diagonal, then coarsened,
  so every straight move between the centres of planning cells keeps the radius;
- a shortcut is a straight line every map cell of which (exact traversal; a line through a cell
  corner needs both side cells) is free in that inflated map: every point of it keeps the radius;
- a corner is rounded by the cubic Bezier (A, C, C, B), A and B on the two legs at distance d from
  the corner C. Its curvature is 0 at A and B, so lines and curves join with continuous heading
  and curvature (G2). It is accepted only if every sample p satisfies clear(p) - ds/2 >= radius,
  ds the largest gap between samples; otherwise shorter d are tried, and where none fits the
  corner is kept: the robot stops there and turns in place.

The result is a tuple of rest-to-rest ``Leg``s (split at kept corners), each sampled densely in
arc length s with x, y, heading, curvature kappa and clearance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from planner.errors import PlanningError
from planner.grid import HALF_CELL_DIAGONAL, Grid

_COLLINEAR_RAD = 1e-6
_D_FRACTIONS = (1.0, 0.7, 0.5, 0.35, 0.25, 0.15, 0.1)


def safety_margin_m(grid: Grid) -> float:
    """What planning adds to the robot radius: half a map cell's diagonal."""
    return grid.resolution * HALF_CELL_DIAGONAL


def planning_grid(grid: Grid, radius_m: float, planning_resolution: float | None = None) -> Grid:
    """The grid to search for a robot of ``radius_m``: ``grid`` inflated by the radius plus
    ``safety_margin_m``, then coarsened (conservatively) to ``planning_resolution``."""
    inflated = grid.inflate(radius_m + safety_margin_m(grid))
    return inflated.coarsen(planning_resolution) if planning_resolution else inflated


@dataclass(frozen=True, eq=False)
class Leg:
    """One rest-to-rest piece of route, sampled in arc length.

    s: Shape (M,), metres from the leg's start, strictly increasing, s[0] = 0.
    x, y: Shape (M,), world metres. heading: Shape (M,), radians, unwrapped (continuous).
    kappa: Shape (M,), signed curvature 1/m (positive = turning left).
    clearance: Shape (M,), metres, the bound clear(p) at each sample.
    knots: s of the joints between lines and curves, including 0 and the length.
    """

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    kappa: np.ndarray
    clearance: np.ndarray
    knots: np.ndarray

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    def at(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) at arc lengths ``s`` (linear between the dense samples)."""
        return np.interp(s, self.s, self.x), np.interp(s, self.s, self.y), np.interp(s, self.s, self.heading)


@dataclass(frozen=True, eq=False)
class SmoothRoute:
    """A route from a cell path: legs between rest points (start, kept corners, goal).

    waypoints: Shape (K, 2) world metres after shortcutting (start, turning points, goal).
    turns_before: turning points of the cell path; turns_after: turning points after
    shortcutting (K - 2), the paper's "node number"; rounded + kept = turns_after.
    """

    legs: tuple[Leg, ...]
    waypoints: np.ndarray
    turns_before: int
    turns_after: int
    rounded: int
    kept: int

    @property
    def length_m(self) -> float:
        return float(sum(leg.length_m for leg in self.legs))


# --- exact traversal of a segment over the map cells ---------------------------------------------
@njit(cache=True)
def _axis_steps(cell, start, delta):
    """Along one axis of a traversal: the segment parameter t of the first cell boundary
    crossed, and the increment of t between boundaries (inf if the segment does not move)."""
    if delta == 0.0:
        return 1e300, 1e300
    boundary = cell + 1.0 if delta > 0 else float(cell)
    return (boundary - start) / delta, abs(1.0 / delta)


@njit(cache=True)
def _segment_free(free, u0, v0, u1, v1):
    """True if every cell the segment (u0, v0)-(u1, v1) passes through is free.

    free: Shape (rows, cols) uint8, 1 = free. Coordinates are in cells: u = column + fraction,
    v = row + fraction (rows counted from the top). Passing exactly through a cell corner needs
    both cells beside the corner free (Amanatides & Woo traversal, conservative at corners).
    """
    rows, cols = free.shape
    c = int(math.floor(u0))
    r = int(math.floor(v0))
    c_end = int(math.floor(u1))
    r_end = int(math.floor(v1))
    if c < 0 or r < 0 or c >= cols or r >= rows or free[r, c] == 0:
        return False
    du = u1 - u0
    dv = v1 - v0
    step_c = 1 if du > 0 else -1
    step_r = 1 if dv > 0 else -1
    t_max_u, t_delta_u = _axis_steps(c, u0, du)
    t_max_v, t_delta_v = _axis_steps(r, v0, dv)
    n = abs(c_end - c) + abs(r_end - r) + 2
    for _ in range(n):
        if (c == c_end and r == r_end) or (t_max_u > 1.0 and t_max_v > 1.0):
            return True
        if abs(t_max_u - t_max_v) < 1e-12:
            # through a corner: both side cells, then the diagonal one
            if not (0 <= c + step_c < cols and 0 <= r + step_r < rows):
                return False
            if free[r, c + step_c] == 0 or free[r + step_r, c] == 0:
                return False
            c += step_c
            r += step_r
            t_max_u += t_delta_u
            t_max_v += t_delta_v
        elif t_max_u < t_max_v:
            c += step_c
            t_max_u += t_delta_u
        else:
            r += step_r
            t_max_v += t_delta_v
        if c < 0 or r < 0 or c >= cols or r >= rows or free[r, c] == 0:
            return False
    return True


class _Frame:
    """Map-local frame helpers: world <-> continuous cell coordinates and the clear(p) bound."""

    def __init__(self, grid: Grid, radius_m: float):
        self.grid = grid
        self.radius = radius_m
        self.safe = (~grid.inflate(radius_m + safety_margin_m(grid)).occ).astype(np.uint8)
        ox, oy, yaw = grid.origin
        self.ox, self.oy, self.cos, self.sin = ox, oy, math.cos(yaw), math.sin(yaw)

    def to_uv(self, x, y):
        dx, dy = np.asarray(x) - self.ox, np.asarray(y) - self.oy
        lx, ly = self.cos * dx + self.sin * dy, -self.sin * dx + self.cos * dy
        return lx / self.grid.resolution, self.grid.rows - ly / self.grid.resolution

    def segment_free(self, p, q) -> bool:
        (u0, u1), (v0, v1) = self.to_uv([p[0], q[0]], [p[1], q[1]])
        return bool(_segment_free(self.safe, float(u0), float(v0), float(u1), float(v1)))

    def clearance(self, x, y) -> np.ndarray:
        """clear(p) for points (metres); outside the map it is -inf."""
        u, v = self.to_uv(x, y)
        col, row = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        inside = (col >= 0) & (row >= 0) & (col < self.grid.cols) & (row < self.grid.rows)
        out = np.full(np.shape(u), -np.inf)
        ci, ri = col[inside], row[inside]
        off = np.hypot(u[inside] - (ci + 0.5), v[inside] - (ri + 0.5)) * self.grid.resolution
        out[inside] = self.grid.clearance_m[ri, ci] - off
        return out


def joins_its_cell(plan_grid: Grid, grid: Grid, radius_m: float, x: float, y: float) -> bool:
    """Whether a robot of ``radius_m`` at the exact point (x, y) can move to the centre of its
    cell on ``plan_grid`` (``grid``: the map at full resolution): what ``smooth_path`` asks of a
    route's start and goal."""
    col, row = plan_grid.world_to_cell(x, y)
    cx, cy = plan_grid.cell_to_world(col, row)
    return _frame_for(grid, radius_m).segment_free((float(x), float(y)), (float(cx), float(cy)))


def _frame_for(grid: Grid, radius_m: float) -> _Frame:
    """The frame for (grid, radius), kept with the grid: every segment of a mission shares it."""
    return grid.derived(("smoothing frame", float(radius_m)), lambda: _Frame(grid, radius_m))


def hand_over_frame(old: Grid, new: Grid, radius_m: float, windows) -> None:
    """Give ``new`` its smoothing frame for ``radius_m`` made from ``old``'s, where ``old`` has
    one: ``new`` is ``old`` with cells blocked and its clearance lowered only inside ``windows``
    ((r0, r1, c0, c1), rows from the top, ends excluded; a blockage drawn in), so its free cells
    are ``old``'s but there, where they are made again: the same as made afresh, without the
    whole map's inflation."""
    key = ("smoothing frame", float(radius_m))
    known = old._derived.get(key)
    if known is None or new is old or new.occ.shape != old.occ.shape:
        return
    frame = _Frame.__new__(_Frame)
    frame.__dict__.update(known.__dict__, grid=new, safe=known.safe.copy())
    for r0, r1, c0, c1 in windows:
        part = Grid(new.occ[r0:r1, c0:c1], new.resolution, new.origin, new.source).with_clearance(new.clearance_m[r0:r1, c0:c1])
        frame.safe[r0:r1, c0:c1] = ~part.inflate(radius_m + safety_margin_m(new)).occ
    new.derived(key, lambda: frame)


# --- shortcutting --------------------------------------------------------------------------------
def shortcut(points: np.ndarray, frame: _Frame) -> np.ndarray:
    """Greedy line-of-sight shortcutting of a polyline (Shape (N, 2), metres): from each kept
    point, the farthest later point found by doubling then bisection that is in sight."""
    n = len(points)
    if n <= 2:
        return points.copy()
    out = [0]
    i = 0
    while i < n - 1:
        good, step = i + 1, 1
        bad = None
        while True:
            j = min(i + step * 2, n - 1)
            if j == good:
                break
            if frame.segment_free(points[i], points[j]):
                good = j
                step *= 2
                if j == n - 1:
                    break
            else:
                bad = j
                break
        if bad is not None:
            lo, hi = good, bad
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if frame.segment_free(points[i], points[mid]):
                    lo = mid
                else:
                    hi = mid
            good = lo
        out.append(good)
        i = good
    pts = points[out]
    return _drop_collinear(pts)


def _drop_collinear(pts: np.ndarray) -> np.ndarray:
    keep = [0]
    for k in range(1, len(pts) - 1):
        a, b, c = pts[keep[-1]], pts[k], pts[k + 1]
        u, w = b - a, c - b
        if np.hypot(*u) < 1e-12:
            continue
        cross = u[0] * w[1] - u[1] * w[0]
        if abs(cross) > _COLLINEAR_RAD * np.hypot(*u) * np.hypot(*w) or np.dot(u, w) < 0:
            keep.append(k)
    keep.append(len(pts) - 1)
    return pts[keep]


# --- corner curves -------------------------------------------------------------------------------
def _bezier(a, c, b, n: int):
    """Samples of the cubic Bezier (a, c, c, b): points (n, 2), heading, signed curvature, and
    the arc length of each sample from a."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = (1 - t) ** 3 * a + 3 * (1 - t) * t * c + t**3 * b
    d1 = -3 * (1 - t) ** 2 * a + 3 * (1 - 2 * t) * c + 3 * t**2 * b
    d2 = 6 * (1 - t) * a - 6 * c + 6 * t * b
    speed = np.hypot(d1[:, 0], d1[:, 1])
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return pts, np.arctan2(d1[:, 1], d1[:, 0]), kappa, s


def _fit_corner(prev_pt, corner, next_pt, d_max: float, frame: _Frame, ds: float):
    """The largest corner curve that fits, as (A, B, samples) or None."""
    u_in = (corner - prev_pt) / np.hypot(*(corner - prev_pt))
    u_out = (next_pt - corner) / np.hypot(*(next_pt - corner))
    if np.dot(u_in, u_out) < -1.0 + 1e-9:  # a U-turn: no curve
        return None
    for frac in _D_FRACTIONS:
        d = d_max * frac
        if d < 2.0 * frame.grid.resolution:
            break
        a, b = corner - d * u_in, corner + d * u_out
        n = max(16, int(math.ceil(2.0 * d / ds)) + 1)
        pts, heading, kappa, s = _bezier(a, corner, b, n)
        gap = float(np.max(np.diff(s)))
        if np.all(frame.clearance(pts[:, 0], pts[:, 1]) - gap / 2.0 >= frame.radius):
            return a, b, (pts, heading, kappa, s)
    return None


def smooth_path(
    cells: np.ndarray,
    plan_grid: Grid,
    grid: Grid,
    radius_m: float,
    start_xy=None,
    goal_xy=None,
    ds: float | None = None,
) -> SmoothRoute:
    """Shortcut and round a cell path found on ``plan_grid`` (from ``planning_grid(grid, ...)``).

    cells: Shape (N, 2) (col, row) on plan_grid. grid: the map at full resolution, whose
    clearance the route is checked against. start_xy / goal_xy: the exact world points (metres)
    inside the first and last cells, used instead of the cell centres. ds: sample spacing in
    metres (default: the map resolution). Raises PlanningError if an exact point is not in
    sight of its cell centre, or if a sample of the final route would come closer than
    ``radius_m`` to an obstacle (not expected for cells found on ``plan_grid``).
    """
    from planner.search import count_turns

    frame = _frame_for(grid, radius_m)
    ds = float(ds or grid.resolution)
    xs, ys = plan_grid.cell_to_world(cells[:, 0], cells[:, 1])
    points = np.stack([np.atleast_1d(xs), np.atleast_1d(ys)], axis=1)
    turns_before = count_turns(cells)
    for name, xy, k in (("start", start_xy, 0), ("goal", goal_xy, -1)):
        if xy is None:
            continue
        xy = np.asarray(xy, dtype=float)
        if not frame.segment_free(xy, points[k]):
            raise PlanningError(f"{name} ({xy[0]:.2f}, {xy[1]:.2f}) is closer than {radius_m} m (+ margin) to an obstacle")
        if np.hypot(*(xy - points[k])) > 1e-9:
            points = np.vstack([xy, points]) if k == 0 else np.vstack([points, xy])
    wp = shortcut(points, frame) if len(points) > 1 else points
    keep = np.concatenate([[True], np.hypot(*np.diff(wp, axis=0).T) > 1e-9]) if len(wp) > 1 else np.array([True])
    wp = wp[keep]
    if len(wp) == 1:  # start and goal coincide: a route of one point
        x, y = wp[:1, 0].copy(), wp[:1, 1].copy()
        leg = Leg(s=np.zeros(1), x=x, y=y, heading=np.zeros(1), kappa=np.zeros(1), clearance=frame.clearance(x, y), knots=np.zeros(1))
        return SmoothRoute((leg,), wp, turns_before, 0, 0, 0)
    seg_len = np.hypot(*np.diff(wp, axis=0).T)

    # choose a curve (or none) per interior waypoint
    curves: dict[int, tuple] = {}
    for k in range(1, len(wp) - 1):
        d_max = 0.5 * min(seg_len[k - 1], seg_len[k])
        fit = _fit_corner(wp[k - 1], wp[k], wp[k + 1], d_max, frame, ds)
        if fit is not None:
            curves[k] = fit

    # assemble legs: lines between curve ends, split at kept corners
    legs, pieces = [], []
    cursor = wp[0]
    for k in range(1, len(wp)):
        end = curves[k][0] if k in curves else wp[k]
        pieces.append(("line", cursor, end))
        if k in curves:
            pieces.append(("curve", curves[k][2]))
            cursor = curves[k][1]
        else:
            legs.append(_make_leg(pieces, frame, ds))
            pieces = []
            cursor = wp[k]
    route = SmoothRoute(tuple(legs), wp, turns_before, len(wp) - 2, len(curves), len(wp) - 2 - len(curves))
    for i, leg in enumerate(route.legs):
        worst = float(leg.clearance.min())
        if worst < radius_m - 1e-9:
            j = int(np.argmin(leg.clearance))
            raise PlanningError(
                f"smoothed route leg {i} comes {worst:.3f} m from an obstacle at ({leg.x[j]:.2f}, {leg.y[j]:.2f}), "
                f"less than the robot radius {radius_m} m"
            )
    return route


def _make_leg(pieces, frame: _Frame, ds: float) -> Leg:
    xs, ys, hs, ks, ss, knots = [], [], [], [], [], [0.0]
    s0 = 0.0
    for piece in pieces:
        if piece[0] == "line":
            _, p, q = piece
            length = float(np.hypot(*(q - p)))
            if length < 1e-9:
                continue
            n = max(2, int(math.ceil(length / ds)) + 1)
            t = np.linspace(0.0, 1.0, n)
            pts = p + t[:, None] * (q - p)
            heading = np.full(n, math.atan2(q[1] - p[1], q[0] - p[0]))
            kappa = np.zeros(n)
            s = t * length
        else:
            pts, heading, kappa, s = piece[1]
        if ss:  # drop the joint sample, already present as the end of the previous piece
            pts, heading, kappa, s = pts[1:], heading[1:], kappa[1:], s[1:]
        xs.append(pts[:, 0])
        ys.append(pts[:, 1])
        hs.append(heading)
        ks.append(kappa)
        ss.append(s + s0)
        s0 = float(ss[-1][-1])
        knots.append(s0)
    x, y = np.concatenate(xs), np.concatenate(ys)
    return Leg(
        s=np.concatenate(ss),
        x=x,
        y=y,
        heading=np.unwrap(np.concatenate(hs)),
        kappa=np.concatenate(ks),
        clearance=frame.clearance(x, y),
        knots=np.unique(np.asarray(knots)),
    )


def _cut_leg(leg: Leg, u: float) -> tuple[Leg, Leg]:
    """A leg cut at ``u`` metres (0 < u < its length): the piece before and the piece after."""
    names = ("x", "y", "heading", "kappa", "clearance")
    at = {k: float(np.interp(u, leg.s, getattr(leg, k))) for k in names}
    before, after = leg.s < u - 1e-9, leg.s > u + 1e-9
    a = {k: np.concatenate([getattr(leg, k)[before], [at[k]]]) for k in names}
    b = {k: np.concatenate([[at[k]], getattr(leg, k)[after]]) for k in names}
    knots_a = np.concatenate([leg.knots[leg.knots < u - 1e-9], [u]])
    knots_b = np.concatenate([[0.0], leg.knots[leg.knots > u + 1e-9] - u])
    first = Leg(np.concatenate([leg.s[before], [u]]), knots=knots_a, **a)
    second = Leg(np.concatenate([[0.0], leg.s[after] - u]), knots=knots_b, **b)
    return first, second


def split_route(route: SmoothRoute, u: float) -> tuple[SmoothRoute, SmoothRoute]:
    """``route`` cut at ``u`` metres from its start (0 < u < its length) into the route to the
    cut, which ends at rest there, and the route on from it. The counts (turns, rounded and
    kept corners) stay with the first; the waypoints are split at the cut."""
    offset = 0.0
    legs = route.legs
    for k, leg in enumerate(legs):
        if u <= offset + leg.length_m + 1e-9:
            break
        offset += leg.length_m
    local = u - offset
    if local <= 1e-3:
        first, second = legs[:k], legs[k:]
    elif local >= leg.length_m - 1e-3:
        first, second = legs[: k + 1], legs[k + 1:]
    else:
        a, b = _cut_leg(leg, local)
        first, second = (*legs[:k], a), (b, *legs[k + 1:])
    if not first or not second:
        raise PlanningError(f"cannot cut a {route.length_m:.2f} m route at {u:.2f} m: the cut must lie inside it")
    cut = np.array([[first[-1].x[-1], first[-1].y[-1]]])
    wp = np.asarray(route.waypoints)
    # waypoints by their distance along the route: those the first part reaches stay with it
    reached = np.cumsum(np.concatenate([[0.0], np.hypot(*np.diff(wp, axis=0).T)])) < u - 1e-9
    head = np.concatenate([wp[reached], cut])
    tail = np.concatenate([cut, wp[~reached]])
    return (SmoothRoute(tuple(first), head, route.turns_before, route.turns_after, route.rounded, route.kept),
            SmoothRoute(tuple(second), tail, 0, 0, 0, 0))
