#!/usr/bin/env python3
"""Route geometry and time benchmark: smoothing + TOPP-RA cost against route length.

Maps at 5 cm: the substation yard of tools/gen_site.py (corner to corner), and serpentine
corridors (4 m lanes, 180-degree turns at alternate ends) sized so the route is 50 m to 2 km.
Each run is the route chain the plan uses (planner.route.route_chain: search, smoothing =
shortcut + corner rounding + clearance check, timing = TOPP-RA per leg + sampling at 0.1 s),
reported as the search's share and the rest, each the median of --repeats runs after a warm-up
run (bench_search.py measures the search itself).

    python tools/bench_route.py [--repeats 5] [--lengths 50 100 200 500 1000 2000]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from mission.site.sitegen import substation
from planner import Grid
from planner.route import Waypoint, route_chain
from planner.smooth import planning_grid
from planner.timing import MotionLimits, Stop

RES = 0.05
RADIUS = 0.4
LIMITS = MotionLimits(vmax=1.2, amax=0.5, bmax=0.8, alat_max=0.5, yaw_rate_max=0.8, radius=RADIUS)


def serpentine(length_m: float) -> tuple[Grid, tuple, tuple]:
    lanes = max(1, math.ceil(length_m / 100.0))
    lane_len = length_m / lanes
    width, lane_w, wall = lane_len + 8.0, 4.0, 0.3
    height = lanes * (lane_w + wall) + wall
    rows, cols = int(round(height / RES)), int(round(width / RES))
    occ = np.zeros((rows, cols), bool)
    for k in range(1, lanes):
        y = k * (lane_w + wall)
        r0 = rows - int(round((y + wall) / RES))
        r1 = rows - int(round(y / RES))
        gap = slice(0, cols - int(round(4.0 / RES))) if k % 2 else slice(int(round(4.0 / RES)), cols)
        occ[r0:r1, gap] = True
    start = (2.0, lane_w / 2 + wall)
    last_y = (lanes - 1) * (lane_w + wall) + lane_w / 2 + wall
    goal = (width - 2.0, last_y) if lanes % 2 else (2.0, last_y)
    return Grid.from_array(occ, resolution=RES), start, goal


def measure(grid: Grid, start, goal, repeats: int) -> dict:
    pg = planning_grid(grid, RADIUS)
    points = [Waypoint("start", pg.world_to_cell(*start), start), Waypoint("goal", pg.world_to_cell(*goal), goal)]
    search_s, rest_s = [], []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        chain = route_chain(pg, grid, RADIUS, points, [Stop("goal")], LIMITS, algorithm="improved", start_yaw=0.0, dt=0.1)
        t1 = time.perf_counter()
        searched = chain.segments[0].path.seconds
        search_s.append(searched)
        rest_s.append(t1 - t0 - searched)
    search_s, rest_s = search_s[1:], rest_s[1:]  # drop the warm-up
    route, timed = chain.segments[0].route, chain.timed
    total = statistics.median(a + b for a, b in zip(search_s, rest_s))
    return {
        "length_m": route.length_m,
        "cells": grid.occ.size,
        "turns": f"{route.turns_before} -> {route.turns_after} ({route.rounded} rounded, {route.kept} kept)",
        "search_ms": statistics.median(search_s) * 1e3,
        "rest_ms": statistics.median(rest_s) * 1e3,
        "total_ms": total * 1e3,
        "ms_per_m": total * 1e3 / route.length_m,
        "duration_s": timed.duration_s,
        "gridpoints": int(sum(len(p.gridpoints) for p in timed.profiles)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--lengths", type=float, nargs="*", default=[50, 100, 200, 500, 1000, 2000])
    args = ap.parse_args(argv)
    rows = []
    yard = substation(120.0, 80.0, RES)
    rows.append(("yard 120 x 80 m, corner to corner", measure(yard, (4.0, 4.0), (112.0, 74.0), args.repeats)))
    for length in args.lengths:
        grid, a, b = serpentine(length)
        rows.append((f"serpentine {length:.0f} m", measure(grid, a, b, args.repeats)))
        print(f"  {length:.0f} m done", file=sys.stderr)
    print(f"# bench_route — {time.strftime('%Y-%m-%d')}, map resolution {RES} m, radius {RADIUS} m\n")
    print("| route | length m | map cells | turning points | search ms | smooth + TOPP-RA + sampling ms | chain total ms | ms per m | gridpoints | duration s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, m in rows:
        print(
            f"| {name} | {m['length_m']:.1f} | {m['cells'] / 1e6:.1f} M | {m['turns']} | {m['search_ms']:.1f} | {m['rest_ms']:.1f} | "
            f"{m['total_ms']:.1f} | {m['ms_per_m']:.3f} | {m['gridpoints']} | {m['duration_s']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
