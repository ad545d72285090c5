"""Geometry and time on an occupancy grid: maps, the A* family, smoothing, timing.

Knows nothing of missions, robot names or Zenoh. The grid and the search (numpy, scipy, numba)
load on first use, so ``patrol --help`` does not pay for them.
"""

from planner.errors import ConfigError, PlanningError
from planner.presets import PRESETS, SearchOptions

_LAZY = {"Grid": "planner.grid", "load_map": "planner.grid", "PathResult": "planner.search", "plan_path": "planner.search"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'planner' has no attribute {name!r}")


__all__ = ["ConfigError", "PlanningError", "Grid", "load_map", "PRESETS", "PathResult", "SearchOptions", "plan_path"]
