#!/usr/bin/env python3
"""Fleet planning at scale: a generated 300 m x 200 m site at 5 cm with 200 inspection points
and 3 robots, planned whole (validation, cost matrices, split and order, segments, smoothing,
timing, conflict resolution).

Reports the fleet plan's time and stages; its makespan (the last robot back) against the ideal,
one robot's patrol of all the points divided by the number of robots (that plan is made in the
same run); the estimated makespan against the best of several long runs of the other solver on
the travel times the final order was made on (OR-Tools guided local search from different first
solutions when PyVRP made the order, PyVRP with different seeds and ``--long-iterations`` when
OR-Tools did); and the waits added to keep the robots apart.

    python tools/bench_fleet.py [--width-m 300] [--height-m 200] [--resolution 0.05] [--points 200]
        [--robots 3] [--long-runs 2] [--long-seconds 60] [--long-iterations 2000] [--clutter SPACING_M]
        [--speeds V1,V2,...]
"""

from __future__ import annotations

import sys
import tempfile
import time

from bench_common import estimate_table, generated_site, leg_errors, load_and_plan, site_parser

from mission.planning.ordering import ortools_routes
from mission.planning.plan import plan_site
from mission.planning.vrp import pyvrp_routes


def main(argv=None) -> int:
    ap = site_parser(__doc__.splitlines()[0], robots=3, long_runs=2)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        site_path = generated_site(tmp, args)
        site, plan, validation_s, plan_s = load_and_plan(site_path)
        t2 = time.perf_counter()
        single = plan_site(site, robots=[site.config.robots[0].id])
        t3 = time.perf_counter()
        n_robots = len(plan.robots)
        makespan = max(rp.duration_s for rp in plan.robots)
        ideal = single.robots[0].duration_s / n_robots
        print(f"# bench_fleet — {time.strftime('%Y-%m-%d')}\n")
        print(f"site {args.width_m:.0f} m x {args.height_m:.0f} m at {args.resolution} m ({site.grid.cols} x {site.grid.rows} cells), "
              f"{len(site.config.inspection)} points, {n_robots} robots\n")
        stages = {"validation": validation_s, **dict(plan.stages_s.items())}
        print("| stage | seconds |")
        print("|---|---|")
        for name, sec in stages.items():
            print(f"| {name} | {sec:.2f} |")
        print(f"| **fleet plan total** | **{validation_s + plan_s:.2f}** |\n")
        print("| robot | points | length m | duration s | waits s |")
        print("|---|---|---|---|---|")
        for rp in plan.robots:
            waits = sum(st.wait_s for st in rp.timed.stops)
            print(f"| {rp.robot.id} | {len(rp.order.sequence)} | {rp.length_m:.0f} | {rp.duration_s:.0f} | {waits:.1f} |")
        print("\n" + estimate_table(plan))
        print(leg_errors(site, plan))
        print(f"makespan {makespan:.0f} s; one robot alone {single.robots[0].duration_s:.0f} s (planned in {t3 - t2:.1f} s), "
              f"/ {n_robots} = {ideal:.0f} s: makespan / ideal = {makespan / ideal:.3f}")
        fleet = plan.fleet
        print(f"conflicts: {len(fleet.waits) if fleet else 0} waits adding {fleet.delay_s if fleet else 0.0:.1f} s, "
              f"{len(fleet.unresolved) if fleet else 0} unresolved")
        total = validation_s + plan_s
        print(f"precedence: {len(fleet.spaces) if fleet else 0} shared spaces, {sum(len(rp.vias) for rp in plan.robots)} vias, "
              f"{sum(len(rp.gates) for rp in plan.robots)} gates with needs; the reference schedule {plan.stages_s.reference_s:.2f} s, "
              f"the precedence {plan.stages_s.precedence_s:.2f} s = {100 * plan.stages_s.precedence_s / total:.1f} % of the fleet plan\n")
        # estimated makespan against the other solver's long runs on the same matrices: the
        # travel times the final order was made on (the legs learnt from the route chain)
        robots = list(site.config.robots)
        points = list(site.config.inspection)
        matrices = list(plan.costs)
        closed = [r.return_to_start for r in robots]
        allowed = [[v for v, r in enumerate(robots) if r.id in site.reach[p.id]] for p in points]
        ours = max(rp.order.cost_s for rp in plan.robots)
        pyvrp_chosen = plan.robots[0].order.method.startswith("pyvrp")
        print(f"our order by {plan.robots[0].order.method}; long runs of {'OR-Tools (guided local search)' if pyvrp_chosen else 'PyVRP'}:\n")
        print("| long run | start | seconds | estimated makespan s | ours vs it |")
        print("|---|---|---|---|---|")
        best = None
        for k in range(args.long_runs):
            t = time.perf_counter()
            if pyvrp_chosen:
                start = ["PATH_CHEAPEST_ARC", "SAVINGS", "PARALLEL_CHEAPEST_INSERTION"][k % 3]
                routing = ortools_routes(matrices, closed, allowed, search="guided", time_limit_s=args.long_seconds, span_weight=10.0,
                                         first_solution=start)
            else:
                start = f"seed {k + 1}"
                routing = pyvrp_routes(matrices, closed, allowed, iterations=args.long_iterations, seed=k + 1, bisections=8)
            dt = time.perf_counter() - t
            theirs = max(o.cost_s for o in routing.orders)
            best = theirs if best is None else min(best, theirs)
            print(f"| {k + 1} | {start} | {dt:.0f} | {theirs:.1f} | {(ours / theirs - 1) * 100:+.2f}% |")
        if best is not None:
            print(f"\nestimated makespan: ours {ours:.1f} s vs best long run {best:.1f} s: gap {(ours / best - 1) * 100:+.2f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
