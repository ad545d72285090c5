#!/usr/bin/env python3
"""Mission planning at scale: a generated 300 m x 200 m site at 5 cm with 200 inspection points
and one robot, planned whole (validation, cost matrix, order, segments + smoothing + timing).

Reports each stage's time and share, the process's peak memory, and the order's quality on the
travel times it was made on (one robot without limits orders on the rest-to-rest matrix): its
cost against the best of several long runs of the other solver, PyVRP (different seeds,
``--long-iterations`` each), since the exact optimum of 200 points is not known.

    python tools/bench_plan.py [--width-m 300] [--height-m 200] [--resolution 0.05] [--points 200]
        [--long-runs 3] [--long-iterations 5000]
"""

from __future__ import annotations

import resource
import sys
import tempfile
import time

from bench_common import estimate_table, generated_site, leg_errors, load_and_plan, site_parser

from mission.planning.ordering import tour_cost
from mission.planning.plan import travel_matrices
from mission.planning.vrp import pyvrp_routes


def main(argv=None) -> int:
    ap = site_parser(__doc__.splitlines()[0], robots=1, long_runs=3, long_iterations=5000)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        site_path = generated_site(tmp, args)
        site, plan, validation_s, plan_s = load_and_plan(site_path)
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        rp = plan.robots[0]
        stages = {"validation (map, inflation, site checks)": validation_s, **dict(plan.stages_s.items())}
        total = validation_s + plan_s
        print(f"# bench_plan — {time.strftime('%Y-%m-%d')}\n")
        print(f"site {args.width_m:.0f} m x {args.height_m:.0f} m at {args.resolution} m ({site.grid.cols} x {site.grid.rows} cells), "
              f"{len(site.config.inspection)} points, 1 robot\n")
        print("| stage | seconds | share |")
        print("|---|---|---|")
        for name, sec in stages.items():
            print(f"| {name} | {sec:.2f} | {sec / total * 100:.0f}% |")
        print(f"| **total** | **{total:.2f}** | |\n")
        print(f"peak RSS {peak_mb:.0f} MB; patrol {rp.length_m:.0f} m, {rp.duration_s / 60:.1f} min, order by {rp.order.method}, "
              f"estimated {rp.order.cost_s:.1f} s\n")
        print(estimate_table(plan))
        print(leg_errors(site, plan))
        if args.long_runs < 1:
            return 0
        # order quality against the other solver's long runs on the matrix the order was made on
        (T,) = travel_matrices(site, [rp.robot], list(site.config.inspection))
        closed = rp.robot.return_to_start
        ours = tour_cost(T, rp.order.sequence, closed)
        best = None
        print(f"order on the rest-to-rest matrix: {ours:.1f} s\n")
        print("| long run | seed | iterations | seconds | cost s | ours vs it |")
        print("|---|---|---|---|---|---|")
        for seed in range(1, args.long_runs + 1):
            t = time.perf_counter()
            (o,) = pyvrp_routes([T], [closed], iterations=args.long_iterations, seed=seed, bisections=0).orders
            dt = time.perf_counter() - t
            best = o.cost_s if best is None else min(best, o.cost_s)
            print(f"| {seed} | {seed} | {args.long_iterations} | {dt:.0f} | {o.cost_s:.1f} | {(ours / o.cost_s - 1) * 100:+.2f}% |")
        print(f"\nours {ours:.1f} s vs best of long runs {best:.1f} s: gap {(ours / best - 1) * 100:+.2f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
