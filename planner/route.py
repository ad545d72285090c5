"""The route chain: search → smooth → time, the one way every caller (the plan, ``patrol route
--smooth``, the benchmarks) turns waypoints into a timed route.

Each pair of consecutive waypoints is searched on the planning grid (the A* family of
``planner.search``), the cell path is shortcut and rounded against the map's clearance
(``planner.smooth``), and the whole chain is timed rest to rest between stops with TOPP-RA
(``planner.timing``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from planner.errors import PlanningError
from planner.grid import Grid
from planner.search import PathResult, plan_path
from planner.smooth import SmoothRoute, smooth_path
from planner.timing import MotionLimits, Stop, TimedRoute, time_route


@dataclass(frozen=True)
class Waypoint:
    """Where the chain passes: an id (for messages), its cell on the planning grid, and the exact
    position in metres the route starts or ends at (None: the cell's centre)."""

    id: str
    cell: tuple[int, int]
    xy: tuple[float, float] | None = None


@dataclass(frozen=True, eq=False)
class Segment:
    """One search between two consecutive waypoints, and its smoothed route."""

    start_id: str
    goal_id: str
    path: PathResult
    route: SmoothRoute


@dataclass(frozen=True, eq=False)
class Chain:
    segments: tuple[Segment, ...]
    timed: TimedRoute


def route_chain(planning: Grid, grid: Grid, radius_m: float, waypoints: Sequence[Waypoint], stops: Sequence[Stop],
                limits: MotionLimits, algorithm: str = "improved", weight_max: float | None = None, start_yaw: float = 0.0,
                dt: float = 0.1, record: bool = False) -> Chain:
    """Search, smooth and time the route through ``waypoints`` (``stops``: one per waypoint
    after the first, with its dwell and yaw). ``planning``: the grid inflated for the robot
    (``planner.smooth.planning_grid``); ``grid``: the map, for clearance. ``record`` keeps the
    searches' visited cells (for pictures). PlanningError names the segment or the timing."""
    segments = [search_segment(planning, grid, radius_m, a, b, algorithm, weight_max, record) for a, b in zip(waypoints[:-1], waypoints[1:])]
    return time_chain(segments, stops, limits, start_yaw, dt)


def search_segment(planning: Grid, grid: Grid, radius_m: float, a: Waypoint, b: Waypoint, algorithm: str = "improved",
                   weight_max: float | None = None, record: bool = False) -> Segment:
    """The first two steps of the chain for one pair of waypoints: search, then smooth."""
    options = {} if weight_max is None else {"weight_max": weight_max}
    try:
        path = plan_path(planning, a.cell, b.cell, algorithm=algorithm, record=record, **options)
        route = smooth_path(path.cells, planning, grid, radius_m, start_xy=a.xy, goal_xy=b.xy)
    except PlanningError as exc:
        raise PlanningError(f"segment {a.id} -> {b.id}: {exc}") from None
    return Segment(a.id, b.id, path, route)


def time_chain(segments: Sequence[Segment], stops: Sequence[Stop], limits: MotionLimits, start_yaw: float = 0.0, dt: float = 0.1,
               cache: dict | None = None) -> Chain:
    """The last step of the chain: time the segments' routes, rest to rest between stops
    (``cache``: legs timed before, see ``planner.timing.time_route``)."""
    try:
        timed = time_route([s.route for s in segments], stops, limits, start_yaw=start_yaw, dt=dt, cache=cache)
    except PlanningError as exc:
        raise PlanningError(f"timing: {exc}") from None
    return Chain(tuple(segments), timed)
