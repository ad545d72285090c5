"""``patrol route`` and ``patrol scen``: one path on a map, a MovingAI scenario file."""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

from mission.cli.common import EXIT_PLANNING, _point, _say
from mission.errors import PlanningError, UsageError
from planner.presets import PRESETS


def _cmd_route(args) -> int:
    import numpy as np

    from mission.views.figures import draw_route, draw_smooth_route, draw_speed_profile
    from planner import load_map, plan_path
    from planner.route import Waypoint, route_chain
    from planner.smooth import planning_grid
    from planner.timing import MotionLimits, Stop

    if args.speed_png and not args.smooth:
        raise UsageError("--speed-png needs --smooth (the speed profile comes from the timed, smoothed route)")
    grid = load_map(args.map)
    # --smooth: the robot's planning grid (radius + half a cell diagonal), so the smoothed route
    # keeps the radius; otherwise a plain search on the map inflated by the radius.
    planning = planning_grid(grid, args.radius) if args.smooth else grid.inflate(args.radius)
    options = {"weight_max": args.weight_max} if args.weight_max is not None else {}

    def to_cell(pt, name):
        if args.cells:
            if pt[0] != int(pt[0]) or pt[1] != int(pt[1]):
                raise PlanningError(f"--{name} {pt} must be integer cells with --cells")
            return int(pt[0]), int(pt[1])
        return planning.world_to_cell(*pt)

    start, goal = to_cell(args.from_, "from"), to_cell(args.to, "to")
    if args.smooth:  # the route chain: search, smooth, time
        limits = MotionLimits(
            vmax=args.vmax, amax=args.amax, bmax=args.bmax, alat_max=args.alat_max, yaw_rate_max=args.yaw_rate_max, radius=args.radius
        )
        exact = (None, None) if args.cells else (args.from_, args.to)
        chain = route_chain(planning, grid, args.radius, [Waypoint("start", start, exact[0]), Waypoint("goal", goal, exact[1])],
                            [Stop("goal")], limits, algorithm=args.algorithm, weight_max=args.weight_max, dt=args.dt,
                            record=args.png is not None)
        result, route, timed = chain.segments[0].path, chain.segments[0].route, chain.timed
    else:
        result = plan_path(planning, start, goal, algorithm=args.algorithm, record=args.png is not None, **options)
    xs, ys = planning.cell_to_world(result.cells[:, 0], result.cells[:, 1])
    _say(
        f"{args.algorithm}: {result.length_m:.2f} m ({result.cost:.3f} cells) from {start} to {goal}, "
        f"{result.expanded} expanded in {result.seconds * 1e3:.2f} ms, {result.turns} turns"
    )
    doc = {
        "map": str(args.map),
        "start_cell": list(start),
        "goal_cell": list(goal),
        **result.summary(),
        "cells": result.cells.tolist(),
        "path_m": [[float(x), float(y)] for x, y in zip(xs, ys)],
    }
    title = f"{Path(args.map).name}: {args.algorithm}, {result.length_m:.1f} m, {result.expanded} expanded"
    inflated = planning if (args.radius or args.smooth) else None
    if args.smooth:
        traj = timed.trajectory
        _say(
            f"smoothed: {route.length_m:.2f} m, turning points {route.turns_before} -> {route.turns_after} "
            f"({route.rounded} rounded, {route.kept} turned in place), {timed.duration_s:.1f} s at up to {traj.v.max():.2f} m/s"
        )
        doc["smooth"] = {
            "length_m": route.length_m,
            "turns_before": route.turns_before,
            "turns_after": route.turns_after,
            "rounded": route.rounded,
            "kept": route.kept,
            "duration_s": timed.duration_s,
            "trajectory": {k: getattr(traj, k).tolist() for k in ("t", "x", "y", "yaw", "v", "a", "s")},
        }
        if args.png:
            draw_smooth_route(args.png, grid, route, result.cells if planning is grid else np.stack([xs, ys], axis=1), title,
                              stops=[("goal", route.legs[-1].x[-1], route.legs[-1].y[-1])], inflated=inflated)
            _say(f"picture: {args.png}")
        if args.speed_png:
            draw_speed_profile(args.speed_png, timed, limits, f"{Path(args.map).name}: speed profile, {timed.duration_s:.1f} s")
            _say(f"speed profile: {args.speed_png}")
    elif args.png:
        draw_route(args.png, grid if planning.resolution == grid.resolution else planning, result.cells, title,
                   visited=result.visited, inflated=inflated)
        _say(f"picture: {args.png}")
    if args.json:
        print(json.dumps(doc))
    return 0


def _cmd_scen(args) -> int:
    from tqdm import tqdm

    from planner import load_map
    from planner.scenarios import check_fits, default_map_for, load_scen, run_problems

    problems = load_scen(args.scen)
    map_path = Path(args.map) if args.map else default_map_for(args.scen, problems)
    grid = load_map(map_path)
    check_fits(grid, problems, args.scen)
    with tqdm(total=len(problems), desc=f"{Path(args.scen).name} [{args.algorithm}]", unit="problem", file=sys.stderr, disable=None) as bar:
        outcomes = run_problems(grid, problems, algorithm=args.algorithm, on_done=lambda _o: bar.update())
    mismatches = [o for o in outcomes if not o.matches]
    total_s = sum(o.seconds for o in outcomes)
    total_exp = sum(o.expanded for o in outcomes)
    summary = {
        "scenario": str(args.scen),
        "map": str(map_path),
        "algorithm": args.algorithm,
        "problems": len(outcomes),
        "matching_optimal": len(outcomes) - len(mismatches),
        "median_seconds": statistics.median(o.seconds for o in outcomes) if outcomes else 0.0,
        "total_seconds": total_s,
        "expanded": total_exp,
        "expansions_per_second": total_exp / total_s if total_s > 0 else 0.0,
        "median_excess": statistics.median(o.excess for o in outcomes) if outcomes else 0.0,
        "max_excess": max((o.excess for o in outcomes), default=0.0),
    }
    failed = args.algorithm == "optimal" and bool(mismatches)
    if args.json:
        doc = {
            "summary": summary,
            "problems": [
                {
                    "line": o.problem.line,
                    "bucket": o.problem.bucket,
                    "start": list(o.problem.start),
                    "goal": list(o.problem.goal),
                    "cost": o.cost,
                    "optimal": o.problem.optimal,
                    "expanded": o.expanded,
                    "seconds": o.seconds,
                }
                for o in outcomes
            ],
        }
        print(json.dumps(doc))
    else:
        print("line\tbucket\tcost\toptimal\texpanded\tseconds")
        for o in outcomes:
            p = o.problem
            print(f"{p.line}\t{p.bucket}\t{o.cost:.5f}\t{p.optimal}\t{o.expanded}\t{o.seconds:.6f}")
    _say(
        f"{summary['problems']} problems, {summary['matching_optimal']} at the optimal length, "
        f"median {summary['median_seconds'] * 1e3:.3f} ms, {summary['expansions_per_second'] / 1e6:.2f} M expansions/s, "
        f"median excess {summary['median_excess'] * 100:.2f}%"
    )
    for o in mismatches[:10] if args.algorithm == "optimal" else []:
        _say(f"  line {o.problem.line}: found {o.cost:.6f}, optimal {o.problem.optimal}")
    return EXIT_PLANNING if failed else 0


def add(sub) -> None:
    """Register these commands' parsers on ``sub``."""
    algorithms = sorted(PRESETS)
    route = sub.add_parser("route", help="plan one path on a map", description="Plan one path on a map (ROS YAML or MovingAI .map).")
    route.add_argument("map", help="map file: ROS map_server YAML or MovingAI .map")
    route.add_argument("--from", dest="from_", type=_point, required=True, metavar="X,Y", help="start, world metres (cells with --cells)")
    route.add_argument("--to", type=_point, required=True, metavar="X,Y", help="goal, world metres (cells with --cells)")
    route.add_argument("--cells", action="store_true", help="--from/--to are cells (col,row), MovingAI's (x,y)")
    route.add_argument("--algorithm", choices=algorithms, default="improved", help="search preset (default improved)")
    route.add_argument("--weight-max", type=float, default=None, help="override the preset's weight_max W >= 1")
    route.add_argument("--radius", type=float, default=0.0, help="inflate obstacles by this robot radius in metres (default 0)")
    route.add_argument("--smooth", action="store_true", help="shortcut, round corners and time the route with TOPP-RA")
    for flag, default, what in (
        ("--vmax", 1.2, "top speed, m/s"),
        ("--amax", 0.5, "acceleration limit, m/s^2"),
        ("--bmax", 0.8, "braking limit, m/s^2"),
        ("--alat-max", 0.5, "lateral acceleration limit, m/s^2"),
        ("--yaw-rate-max", 0.8, "in-place turn rate, rad/s"),
        ("--dt", 0.1, "trajectory sample period, s"),
    ):
        route.add_argument(flag, type=float, default=default, help=f"with --smooth: {what} (default {default})")
    route.add_argument("--json", action="store_true", help="print the result as one JSON document on stdout")
    route.add_argument("--png", metavar="FILE", help="draw the map, the path (smoothed with --smooth) and the expanded cells to FILE")
    route.add_argument("--speed-png", metavar="FILE", help="with --smooth: draw v(s) against its limits and a(t) to FILE")
    route.set_defaults(func=_cmd_route)

    scen = sub.add_parser("scen", help="run a MovingAI scenario file", description="Run every problem of a MovingAI .scen file.")
    scen.add_argument("scen", help="MovingAI .scen file")
    scen.add_argument("--map", help="map file (default: the scenario's map, beside the .scen file)")
    scen.add_argument("--algorithm", choices=algorithms, default="optimal", help="search preset (default optimal)")
    scen.add_argument("--json", action="store_true", help="print per-problem results and the summary as JSON on stdout")
    scen.set_defaults(func=_cmd_scen)
