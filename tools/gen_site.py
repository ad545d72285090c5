#!/usr/bin/env python3
"""Generate a substation yard as a ROS map (PGM + YAML).

The yard: a perimeter fence with a gate, a control building, a row of main transformers with
firewalls, bays of breakers, disconnectors and gantry posts in rows, and the roads between them
left free. Deterministic: the same arguments give the same bytes.

    python tools/gen_site.py OUT_DIR [--width-m 120] [--height-m 80] [--resolution 0.1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planner.grid import Grid, save_ros_map  # noqa: E402


class Yard:
    """An occupancy canvas in world metres (origin at the lower-left corner)."""

    def __init__(self, width_m: float, height_m: float, resolution: float):
        self.res = resolution
        self.rows, self.cols = int(round(height_m / resolution)), int(round(width_m / resolution))
        self.occ = np.zeros((self.rows, self.cols), dtype=bool)

    def box(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """Block the rectangle [x0, x1] x [y0, y1] (metres)."""
        c0, c1 = int(np.floor(x0 / self.res)), int(np.ceil(x1 / self.res))
        r_top, r_bot = self.rows - int(np.ceil(y1 / self.res)), self.rows - int(np.floor(y0 / self.res))
        self.occ[max(r_top, 0) : max(r_bot, 0), max(c0, 0) : max(c1, 0)] = True

    def clear(self, x0: float, y0: float, x1: float, y1: float) -> None:
        c0, c1 = int(np.floor(x0 / self.res)), int(np.ceil(x1 / self.res))
        r_top, r_bot = self.rows - int(np.ceil(y1 / self.res)), self.rows - int(np.floor(y0 / self.res))
        self.occ[max(r_top, 0) : max(r_bot, 0), max(c0, 0) : max(c1, 0)] = False


def substation(width_m: float = 120.0, height_m: float = 80.0, resolution: float = 0.1) -> Grid:
    """A yard scaled to the given size; the reference layout is 120 m x 80 m."""
    y = Yard(width_m, height_m, resolution)
    sx, sy = width_m / 120.0, height_m / 80.0
    t = 0.3  # fence thickness
    # perimeter fence with a 6 m gate in the bottom side
    y.box(0.5, 0.5, width_m - 0.5, 0.5 + t)
    y.box(0.5, height_m - 0.5 - t, width_m - 0.5, height_m - 0.5)
    y.box(0.5, 0.5, 0.5 + t, height_m - 0.5)
    y.box(width_m - 0.5 - t, 0.5, width_m - 0.5, height_m - 0.5)
    y.clear(8.0 * sx, 0.0, 8.0 * sx + 6.0, 1.0)
    # control building, top left
    y.box(3.0 * sx, 62.0 * sy, 18.0 * sx, 75.0 * sy)
    # main transformers with firewalls between them
    for i in range(3):
        x0 = (34.0 + 20.0 * i) * sx
        y.box(x0, 44.0 * sy, x0 + 6.0, 49.0 * sy)  # tank
        y.box(x0 + 1.0, 49.0 * sy, x0 + 5.0, 50.0 * sy)  # conservator / bushings base
        if i < 2:
            y.box(x0 + 12.5, 42.0 * sy, x0 + 12.8, 52.0 * sy)  # firewall
    # HV bays: breakers (1.2 m squares), disconnectors (0.4 x 2 m), gantry posts (0.5 m)
    for row_y in (22.0 * sy, 32.0 * sy):
        x = 30.0 * sx
        while x < width_m - 10.0:
            y.box(x, row_y, x + 1.2, row_y + 1.2)  # breaker
            y.box(x + 3.0, row_y - 0.4, x + 3.4, row_y + 1.6)  # disconnector
            x += 8.0
    for x in np.arange(28.0 * sx, width_m - 8.0, 12.0):
        for post_y in (18.0 * sy, 36.5 * sy):
            y.box(x, post_y, x + 0.5, post_y + 0.5)  # gantry post
    # MV switchgear house and capacitor bank, right side
    y.box(width_m - 22.0 * sx, 58.0 * sy, width_m - 8.0 * sx, 70.0 * sy)
    for i in range(4):
        y.box(width_m - 24.0 * sx + 4.0 * i, 8.0 * sy, width_m - 22.5 * sx + 4.0 * i, 11.0 * sy)
    # cable trench covers are drivable; the oil pit walls around transformer T1 are not
    return Grid(y.occ, resolution, (0.0, 0.0, 0.0), "gen_site")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--width-m", type=float, default=120.0)
    ap.add_argument("--height-m", type=float, default=80.0)
    ap.add_argument("--resolution", type=float, default=0.1)
    args = ap.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    grid = substation(args.width_m, args.height_m, args.resolution)
    path = save_ros_map(grid, args.out_dir / "map.yaml", "map.pgm")
    print(f"wrote {path} ({grid.cols} x {grid.rows} cells at {grid.resolution} m)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
