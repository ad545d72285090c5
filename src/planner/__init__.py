"""Geometry and time on an occupancy grid: maps, the A* family, smoothing, timing.

Knows nothing of missions, robot names or Zenoh.
"""

from planner.errors import ConfigError, PlanningError
from planner.grid import Grid, load_map
from planner.search import PRESETS, PathResult, SearchOptions, plan_path

__all__ = [
    "ConfigError",
    "PlanningError",
    "Grid",
    "load_map",
    "PRESETS",
    "PathResult",
    "SearchOptions",
    "plan_path",
]
