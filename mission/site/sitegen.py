#!/usr/bin/env python3
"""Generate a substation site: a ROS map (PGM + YAML) and a site YAML with inspection points.

The yard: a perimeter fence with a gate, a control building, a row of main transformers with
firewalls, rows of bays (breakers with disconnectors beside them, gantry posts between rows), a
switchgear house and a capacitor bank; roads are the free space between. The layout scales with
the site: more transformers and longer, more numerous bay rows on a larger site. Inspection
points stand in front of equipment (transformers front and back, breakers, capacitors), facing
it, with dwell times by equipment kind. Deterministic: the same arguments give the same bytes.

    python tools/gen_site.py OUT_DIR (or python -m mission.site.sitegen OUT_DIR) [--width-m 120] [--height-m 80] [--resolution 0.1]
        [--points 30] [--robots 2] [--planning-resolution 0.1]

Two small layouts for traffic (``--layout corridor|crossing``): two rooms joined by one corridor
too narrow for two robots to pass, each robot inspecting the other room; and a crossroads of
lanes between four blocks, three robots whose routes cross in the middle.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from planner.grid import Grid, save_ros_map

ROBOT_RADIUS = 0.4
DWELL_S = {"transformer": 30.0, "breaker": 15.0, "capacitor": 10.0}


@dataclass(frozen=True)
class Equipment:
    kind: str
    name: str
    box: tuple[float, float, float, float]  # x0, y0, x1, y1 in metres


class Yard:
    """An occupancy canvas in world metres (origin at the lower-left corner)."""

    def __init__(self, width_m: float, height_m: float, resolution: float):
        self.res = resolution
        self.rows, self.cols = int(round(height_m / resolution)), int(round(width_m / resolution))
        self.occ = np.zeros((self.rows, self.cols), dtype=bool)
        self.equipment: list[Equipment] = []

    def _slices(self, x0, y0, x1, y1):
        c0, c1 = int(np.floor(x0 / self.res)), int(np.ceil(x1 / self.res))
        r_top, r_bot = self.rows - int(np.ceil(y1 / self.res)), self.rows - int(np.floor(y0 / self.res))
        return slice(max(r_top, 0), max(r_bot, 0)), slice(max(c0, 0), max(c1, 0))

    def box(self, x0, y0, x1, y1, kind: str | None = None, name: str = "") -> None:
        """Block the rectangle [x0, x1] x [y0, y1] (metres); equipment of ``kind`` is listed."""
        self.occ[self._slices(x0, y0, x1, y1)] = True
        if kind:
            self.equipment.append(Equipment(kind, name, (x0, y0, x1, y1)))

    def clear(self, x0, y0, x1, y1) -> None:
        self.occ[self._slices(x0, y0, x1, y1)] = False


def substation(width_m: float = 120.0, height_m: float = 80.0, resolution: float = 0.1) -> Grid:
    """The yard's occupancy grid (see ``layout``)."""
    return layout(width_m, height_m, resolution)[0]


def layout(width_m: float, height_m: float, resolution: float) -> tuple[Grid, list[Equipment]]:
    w, h = width_m, height_m
    y = Yard(w, h, resolution)
    t = 0.3  # fence thickness
    y.box(0.5, 0.5, w - 0.5, 0.5 + t)
    y.box(0.5, h - 0.5 - t, w - 0.5, h - 0.5)
    y.box(0.5, 0.5, 0.5 + t, h - 0.5)
    y.box(w - 0.5 - t, 0.5, w - 0.5, h - 0.5)
    y.clear(8.0, 0.0, 14.0, 1.0)  # the gate
    y.box(3.0, h - 18.0, 18.0, h - 5.0)  # control building
    y.box(w - 22.0, h - 22.0, w - 8.0, h - 10.0)  # switchgear house
    # main transformers (tank + conservator) with firewalls between them
    ty = 0.55 * h
    n_tr = int((w - 26.0 - 6.0 - 34.0) // 20.0) + 1  # every 20 m from x = 34 m, 26 m clear of the right fence
    for i in range(max(n_tr, 1)):
        x0 = 34.0 + 20.0 * i
        y.box(x0, ty, x0 + 6.0, ty + 5.0, "transformer", f"Transformer T{i + 1}")
        y.box(x0 + 1.0, ty + 5.0, x0 + 5.0, ty + 6.0)
        if i < max(n_tr, 1) - 1:
            y.box(x0 + 12.5, ty - 2.0, x0 + 12.8, ty + 8.0)
    # bay rows: breakers (1.2 m), disconnectors (0.4 x 2 m) beside them, gantry posts between rows
    row_ys = np.arange(0.1 * h + 8.0, 0.45 * h + 1e-9, 10.0)
    for k, ry in enumerate(row_ys):
        x, bay = 30.0, 1
        while x < w - 12.0:
            y.box(x, ry, x + 1.2, ry + 1.2, "breaker", f"Bay {k + 1}.{bay} breaker")
            y.box(x + 3.0, ry - 0.4, x + 3.4, ry + 1.6)
            x += 8.0
            bay += 1
        for px in np.arange(28.0, w - 10.0, 12.0):
            y.box(px, ry + 5.0, px + 0.5, ry + 5.5)
    # capacitor bank, bottom right
    for i in range(4):
        x0 = w - 24.0 + 4.0 * i
        y.box(x0, 8.0, x0 + 1.5, 11.0, "capacitor", f"Capacitor bank C{i + 1}")
    return Grid(y.occ, resolution, (0.0, 0.0, 0.0), "gen_site"), y.equipment


def cluttered(grid: Grid, equipment: list[Equipment], spacing_m: float, pillar_m: float = 0.4) -> Grid:
    """The yard with pillars (``pillar_m`` square) every ``spacing_m`` over its free ground,
    leaving lanes of about ``spacing_m - pillar_m``: a yard of dense small equipment. None stands
    within 2.5 m of listed equipment (where the inspection points are) or by the gate."""
    occ = grid.occ.copy()
    res = grid.resolution
    w, h = grid.size_m
    boxes = [e.box for e in equipment] + [(4.0, 0.0, 28.0, 7.0)]  # the gate and the robots' starts
    for px in np.arange(2.0, w - 2.0, spacing_m):
        for py in np.arange(2.0, h - 2.0, spacing_m):
            if any(x0 - 2.5 <= px <= x1 + 2.5 and y0 - 2.5 <= py <= y1 + 2.5 for x0, y0, x1, y1 in boxes):
                continue
            c0, c1 = int(px / res), int((px + pillar_m) / res)
            r0, r1 = grid.rows - int((py + pillar_m) / res), grid.rows - int(py / res)
            occ[max(r0, 0):r1, c0:c1] = True
    return Grid(occ, res, grid.origin, "gen_site (cluttered)")


def inspection_points(grid: Grid, equipment: list[Equipment], radius: float = ROBOT_RADIUS) -> list[dict]:
    """Candidate points in front of the equipment (south side, facing north), transformers also
    from behind; a candidate is kept only if it has 0.25 m more clearance than the robot needs."""
    need = radius + grid.resolution * math.sqrt(0.5) + 0.25
    standoff = radius + 0.6
    points = []
    for e in equipment:
        x0, y0, x1, y1 = (float(v) for v in e.box)
        cx = round((x0 + x1) / 2, 2)
        sides = [("front", y0 - standoff, math.pi / 2)]
        if e.kind == "transformer":
            sides.append(("rear", y1 + 1.0 + standoff, -math.pi / 2))
        if e.kind == "capacitor":
            sides = [("front", y1 + standoff, -math.pi / 2)]
        for side, py, yaw in sides:
            col, row = grid.world_to_cell(cx, py)
            if not grid.in_bounds(col, row) or grid.clearance_m[row, col] < need:
                continue
            ident = e.name.replace("Transformer ", "").replace("Capacitor bank ", "").replace("Bay ", "B").replace(" breaker", "-CB")
            points.append(
                {
                    "id": f"{ident}-{side}" if e.kind == "transformer" else ident,
                    "name": f"{e.name}, {side}" if e.kind == "transformer" else e.name,
                    "pose": [cx, round(py, 2), round(yaw, 4)],
                    "dwell": DWELL_S[e.kind],
                }
            )
    return points


def measure_of(point: dict) -> dict:
    """What a generated point measures (``inspection[].measure``), by its equipment: a
    transformer's bushings from the front (infrared, the three transformers compared as similar
    components), its oil level from behind; a breaker's SF6 density (bays 1 and 2) or its
    position indicator (bay 3, expected closed); a capacitor bank's temperature, the banks
    compared with each other."""
    ident = point["id"]
    if ident.endswith("-front"):
        return {"kind": "temperature", "unit": "degC", "warn": 80.0, "alarm": 100.0, "group": "transformer-bushings"}
    if ident.endswith("-rear"):
        return {"kind": "level", "unit": "%", "warn": 95.0, "warn_below": 30.0, "alarm_below": 20.0}
    if ident.endswith("-CB"):
        if ident.startswith("B3."):
            return {"kind": "position", "expect": "closed"}
        return {"kind": "pressure", "unit": "bar", "warn_below": 6.0, "alarm_below": 5.6}
    return {"kind": "temperature", "unit": "degC", "warn": 55.0, "alarm": 70.0, "group": "capacitor-banks"}


def spread(items: list, n: int) -> list:
    """n items spread evenly over the list (all if n >= len)."""
    if n >= len(items):
        return list(items)
    idx = np.unique(np.round(np.linspace(0, len(items) - 1, n)).astype(int))
    return [items[i] for i in idx]


def site_yaml(name: str, points: list[dict], robots: int, width_m: float, planning_resolution: float | None, speeds=()) -> dict:
    starts = [[11.0 + 3.0 * k, 4.0, math.pi / 2] for k in range(robots)]  # inside the gate
    planner = {"algorithm": "improved", "weight_max": 1.5}
    if planning_resolution:
        planner["planning_resolution"] = planning_resolution
    return {
        "site": name,
        "map": "map.yaml",
        "planner": planner,
        "robots": [
            {
                "id": f"dog-{k + 1}",
                "start": starts[k],
                "radius": ROBOT_RADIUS,
                "vmax": speeds[k % len(speeds)] if speeds else 1.2,
                "amax": 0.5,
                "bmax": 0.8,
                "alat_max": 0.5,
                "yaw_rate_max": 0.8,
                "return_to_start": True,
            }
            for k in range(robots)
        ],
        "inspection": points,
        "schedule": [
            {"name": "morning", "at": "08:30", "days": ["mon", "tue", "wed", "thu", "fri"], "robots": [f"dog-{k + 1}" for k in range(robots)], "points": "all"},
            {"name": "night", "at": "22:00", "days": ["mon", "tue", "wed", "thu", "fri", "sat", "sun"], "robots": ["dog-1"], "points": "all"},
        ],
    }


CORRIDOR_WIDTH_M = 2.4  # two robots of radius 0.4 m with a margin of 0.5 m cannot pass in it


def corridor(resolution: float = 0.1, corridor_m: float = 8.0) -> tuple[Grid, dict]:
    """Two 12 m x 10 m rooms joined by a corridor ``CORRIDOR_WIDTH_M`` wide and ``corridor_m``
    long; dog-1 starts in the west room and inspects the east one, dog-2 the other way round."""
    w, h = 2 * 12.0 + corridor_m + 2.0, 12.0
    y = Yard(w, h, resolution)
    y.box(0.0, 0.0, w, h)
    y.clear(1.0, 1.0, 13.0, 11.0)
    y.clear(13.0 + corridor_m, 1.0, 25.0 + corridor_m, 11.0)
    y.clear(12.0, 6.0 - CORRIDOR_WIDTH_M / 2, 14.0 + corridor_m, 6.0 + CORRIDOR_WIDTH_M / 2)
    east = 13.0 + corridor_m
    points = [{"id": "E1", "pose": [east + 5.0, 9.0, math.pi / 2], "dwell": 10.0, "robots": ["dog-1"]},
              {"id": "E2", "pose": [east + 8.0, 3.0, -math.pi / 2], "dwell": 10.0, "robots": ["dog-1"]},
              {"id": "W1", "pose": [8.0, 9.0, math.pi / 2], "dwell": 10.0, "robots": ["dog-2"]},
              {"id": "W2", "pose": [5.0, 3.0, -math.pi / 2], "dwell": 10.0, "robots": ["dog-2"]}]
    starts = [[3.0, 6.0, 0.0], [east + 10.0, 6.0, math.pi]]
    return Grid(y.occ, resolution, (0.0, 0.0, 0.0), "gen_site corridor"), {"points": points, "starts": starts}


def crossing(resolution: float = 0.1, lane_m: float = 3.0) -> tuple[Grid, dict]:
    """A 30 m square yard with four blocks leaving two lanes ``lane_m`` wide that cross in the
    middle; three robots start at the ends of the lanes (west, south, east) and each inspects
    points at the far ends, so their routes cross at the crossroads."""
    size = 30.0
    y = Yard(size, size, resolution)
    y.box(0.0, 0.0, size, size)
    y.clear(1.0, 1.0, size - 1.0, size - 1.0)
    lo, hi = size / 2 - lane_m / 2, size / 2 + lane_m / 2
    for x0, y0, x1, y1 in ((4.0, 4.0, lo, lo), (hi, 4.0, size - 4.0, lo), (4.0, hi, lo, size - 4.0), (hi, hi, size - 4.0, size - 4.0)):
        y.box(x0, y0, x1, y1)
    c, far = size / 2, size - 2.5
    points = [{"id": "NE", "pose": [far, far - 1.0, 0.0], "dwell": 10.0, "robots": ["dog-1"]},
              {"id": "SE", "pose": [far, 3.5, 0.0], "dwell": 10.0, "robots": ["dog-1"]},
              {"id": "N1", "pose": [c, far, math.pi / 2], "dwell": 10.0, "robots": ["dog-2"]},
              {"id": "NW", "pose": [3.5, far, math.pi / 2], "dwell": 10.0, "robots": ["dog-2"]},
              {"id": "SW", "pose": [2.5, 3.5, math.pi], "dwell": 10.0, "robots": ["dog-3"]},
              {"id": "W1", "pose": [2.5, c + 4.0, math.pi], "dwell": 10.0, "robots": ["dog-3"]}]
    starts = [[2.5, c, 0.0], [c, 2.5, math.pi / 2], [far, c, math.pi]]
    return Grid(y.occ, resolution, (0.0, 0.0, 0.0), "gen_site crossing"), {"points": points, "starts": starts}


def traffic_yaml(name: str, spec: dict, planner: dict | None = None) -> dict:
    """The site YAML of a traffic layout (``corridor`` or ``crossing``)."""
    robots = [{"id": f"dog-{k + 1}", "start": start, "radius": ROBOT_RADIUS, "vmax": 1.0, "amax": 0.5, "bmax": 0.8,
               "alat_max": 0.5, "yaw_rate_max": 0.8, "return_to_start": True} for k, start in enumerate(spec["starts"])]
    return {"site": name, "map": "map.yaml", "planner": {"algorithm": "improved", "weight_max": 1.5, **(planner or {})},
            "robots": robots, "inspection": spec["points"]}


LAYOUTS = {"corridor": corridor, "crossing": crossing}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--width-m", type=float, default=120.0)
    ap.add_argument("--height-m", type=float, default=80.0)
    ap.add_argument("--resolution", type=float, default=0.1)
    ap.add_argument("--points", type=int, default=30, help="inspection points (spread over the candidates)")
    ap.add_argument("--robots", type=int, default=2)
    ap.add_argument("--planning-resolution", type=float, default=None)
    ap.add_argument("--name", default=None, help="site name (default: demo-substation or gen-WxH)")
    ap.add_argument("--clutter", type=float, default=0.0, metavar="SPACING_M",
                    help="a cluttered yard: pillars every SPACING_M metres on the free ground (e.g. 3)")
    ap.add_argument("--speeds", default="", help="the robots' vmax, comma-separated, in turn (default 1.2 each)")
    ap.add_argument("--measures", action="store_true", help="give each point what it measures and its limits (inspection[].measure)")
    ap.add_argument("--layout", choices=("yard", *LAYOUTS), default="yard",
                    help="yard (default): a substation; corridor, crossing: small sites for traffic (their own size, points and robots)")
    args = ap.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    if args.layout != "yard":
        grid, spec = LAYOUTS[args.layout](args.resolution)
        save_ros_map(grid, args.out_dir / "map.yaml", "map.pgm")
        doc = traffic_yaml(args.name or f"gen-{args.layout}", spec)
        tmp = args.out_dir / "site.yaml.tmp"
        tmp.write_text(f"# generated by tools/gen_site.py --layout {args.layout} --resolution {args.resolution}\n"
                       + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120), encoding="utf-8")
        tmp.replace(args.out_dir / "site.yaml")
        print(f"wrote {args.out_dir}/map.yaml and site.yaml ({args.layout}: {len(spec['points'])} points, {len(spec['starts'])} robots)",
              file=sys.stderr)
        return 0
    grid, equipment = layout(args.width_m, args.height_m, args.resolution)
    if args.clutter > 0:
        grid = cluttered(grid, equipment, args.clutter)
    points = spread(inspection_points(grid, equipment), args.points)
    if args.measures:
        points = [{**p, "measure": measure_of(p)} for p in points]
    speeds = tuple(float(v) for v in args.speeds.split(",") if v.strip())
    save_ros_map(grid, args.out_dir / "map.yaml", "map.pgm")
    name = args.name or f"gen-{int(args.width_m)}x{int(args.height_m)}"
    doc = site_yaml(name, points, args.robots, args.width_m, args.planning_resolution, speeds)
    extra = ((f" --clutter {args.clutter}" if args.clutter > 0 else "") + (f" --speeds {args.speeds}" if speeds else "")
             + (" --measures" if args.measures else ""))
    tmp = args.out_dir / "site.yaml.tmp"
    tmp.write_text(
        f"# generated by tools/gen_site.py --width-m {args.width_m} --height-m {args.height_m} "
        f"--resolution {args.resolution} --points {args.points} --robots {args.robots}{extra}\n"
        + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120),
        encoding="utf-8",
    )
    tmp.replace(args.out_dir / "site.yaml")
    print(f"wrote {args.out_dir}/map.yaml ({grid.cols} x {grid.rows} cells at {grid.resolution} m) and site.yaml "
          f"({len(points)} inspection points, {args.robots} robots)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
