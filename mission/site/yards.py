"""Yards of other layouts than ``sitegen``'s, for fuzzing the planner: a dividing wall with
gates, staggered bays of equipment on both sides, points beside the equipment (some closer to
it than a robot may stand), robots of unequal size and speed starting from one or more docks.

``random_yard(rng, resolution)`` draws a ``YardSpec``; ``write_yard(spec, folder)`` writes its
ROS map and site YAML. Pure but for the writing; the same spec gives the same bytes.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from pathlib import Path

import yaml

from mission.site.sitegen import Yard
from planner.grid import Grid, save_ros_map


@dataclass(frozen=True)
class RobotSpec:
    radius: float
    vmax: float
    amax: float
    bmax: float


@dataclass(frozen=True)
class YardSpec:
    """A yard: ``width`` x ``height`` m at ``resolution``; a wall at ``wall_x`` m with gates
    (``gates``: (y0, y1) openings); bays (``bays``: x0, y0, x1, y1 boxes of equipment); points
    (id, x, y, yaw); robots and their starts (x, y, yaw) at the docks."""

    width: float
    height: float
    resolution: float
    wall_x: float
    gates: tuple[tuple[float, float], ...]
    bays: tuple[tuple[float, float, float, float], ...]
    points: tuple[tuple[str, float, float, float], ...]
    robots: tuple[RobotSpec, ...]
    starts: tuple[tuple[float, float, float], ...]


def random_yard(rng: random.Random, resolution: float, max_points: int = 12) -> YardSpec:
    """A yard drawn from ``rng``: 30-70 m x 20-45 m, a wall with 1-3 gates (0.9-3.5 m wide:
    some too narrow for the larger robots), 2-4 rows of bays a side staggered by half a bay,
    up to ``max_points`` points, 1-4 robots from 1-3 docks."""
    w, h = round(rng.uniform(30.0, 70.0), 1), round(rng.uniform(20.0, 45.0), 1)
    wall_x = round(w * rng.uniform(0.35, 0.65), 2)
    gates = []
    for _ in range(rng.randint(1, 3)):
        y0 = round(rng.uniform(2.0, h - 6.0), 2)
        gates.append((y0, round(y0 + rng.uniform(0.9, 3.5), 2)))
    bays = []
    for x_lo, x_hi in ((2.5, wall_x - 2.0), (wall_x + 2.0, w - 2.5)):
        rows = rng.randint(2, 4)
        bay_w, bay_h = rng.uniform(1.2, 3.0), rng.uniform(0.8, 2.0)
        road = rng.uniform(2.2, 5.0)  # between rows and between bays of a row
        pitch_y = (h - 8.0) / rows
        for r in range(rows):
            y0 = 5.0 + r * pitch_y
            x = x_lo + (bay_w + road) / 2 * (r % 2)  # (staggered)
            while x + bay_w <= x_hi:
                bays.append((round(x, 2), round(y0, 2), round(x + bay_w, 2), round(y0 + bay_h, 2)))
                x += bay_w + road
    robots = tuple(RobotSpec(round(rng.uniform(0.25, 0.5), 2), round(rng.uniform(0.5, 1.6), 2), round(rng.uniform(0.3, 0.9), 2),
                             round(rng.uniform(0.5, 1.3), 2)) for _ in range(rng.randint(1, 4)))
    docks = [(3.0, 2.5), (w - 3.0, h - 2.5), (w - 3.0, 2.5)][:rng.randint(1, 3)]
    starts = tuple((round(docks[k % len(docks)][0] + (1.4 * (k // len(docks))) * (1 if docks[k % len(docks)][0] < w / 2 else -1), 2),
                    docks[k % len(docks)][1], 0.0) for k in range(len(robots)))
    points = []
    for k, (x0, y0, x1, y1) in enumerate(rng.sample(bays, min(len(bays), max_points))):
        side = rng.choice(("south", "north", "west", "east"))
        off = rng.uniform(0.2, 0.5) if rng.random() < 0.02 else rng.uniform(0.75, 1.6)  # (now and then closer than a robot may stand)
        x, y, yaw = {"south": ((x0 + x1) / 2, y0 - off, math.pi / 2), "north": ((x0 + x1) / 2, y1 + off, -math.pi / 2),
                     "west": (x0 - off, (y0 + y1) / 2, 0.0), "east": (x1 + off, (y0 + y1) / 2, math.pi)}[side]
        points.append((f"P{k + 1}", round(x, 3), round(y, 3), round(yaw, 4)))
    return YardSpec(w, h, resolution, wall_x, tuple(gates), tuple(bays), tuple(points), robots, starts)


def yard_grid(spec: YardSpec) -> Grid:
    y = Yard(spec.width, spec.height, spec.resolution)
    w, h, t = spec.width, spec.height, 0.3
    for box in ((0.0, 0.0, w, t), (0.0, h - t, w, h), (0.0, 0.0, t, h), (w - t, 0.0, w, h), (spec.wall_x, 0.0, spec.wall_x + t, h)):
        y.box(*box)
    for g0, g1 in spec.gates:
        y.clear(spec.wall_x - 0.01, g0, spec.wall_x + t + 0.01, g1)
    for box in spec.bays:
        y.box(*box)
    return Grid(y.occ, spec.resolution, (0.0, 0.0, 0.0), "yards")


def site_doc(spec: YardSpec, name: str = "yard") -> dict:
    robots = [{"id": f"r{k + 1}", "start": list(start), "radius": r.radius, "vmax": r.vmax, "amax": r.amax, "bmax": r.bmax,
               "alat_max": 0.5, "yaw_rate_max": 0.8, "return_to_start": True} for k, (r, start) in enumerate(zip(spec.robots, spec.starts))]
    return {"site": name, "map": "map.yaml", "planner": {"algorithm": "improved", "weight_max": 1.5}, "robots": robots,
            "inspection": [{"id": i, "name": f"equipment beside {i}", "pose": [x, y, yaw], "dwell": 5.0} for i, x, y, yaw in spec.points]}


def write_yard(spec: YardSpec, folder: Path, name: str = "yard") -> Path:
    """The yard's map (map.yaml, map.pgm) and site.yaml in ``folder``; returns the site's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    save_ros_map(yard_grid(spec), folder / "map.yaml")
    path = folder / "site.yaml"
    path.write_text(yaml.safe_dump(site_doc(spec, name), sort_keys=False))
    return path
