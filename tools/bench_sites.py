#!/usr/bin/env python3
"""Plan site files whole, one after the other, with whatever code is on the path: for before /
after comparisons side by side in one session (an older commit checked out as a worktree and
put first on PYTHONPATH). Uses only ``load_site`` and ``plan_site``, which every version has.

Prints one markdown row per site: validation and planning seconds, the makespan (the last robot
back) and each robot's estimated / timed seconds; ``--alone`` also plans the first robot alone
on every point (for the makespan / one robot ratio).

    PYTHONPATH=/path/to/worktree python tools/bench_sites.py SITE.yaml [SITE.yaml ...] [--alone] [--warm SITE.yaml]
"""

from __future__ import annotations

import argparse
import sys
import time

from mission.site.loading import load_site
from mission.planning.plan import plan_site


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sites", nargs="+")
    ap.add_argument("--alone", action="store_true", help="also plan the first robot alone on every point")
    ap.add_argument("--warm", help="a small site planned first (compiles the kernels, fills the caches)")
    args = ap.parse_args(argv)
    if args.warm:
        plan_site(load_site(args.warm))
    print("| site | validation s | plan s | total s | makespan s | robots: estimated / timed s | one robot alone s |")
    print("|---|---|---|---|---|---|---|")
    for path in args.sites:
        t0 = time.perf_counter()
        site = load_site(path)
        t1 = time.perf_counter()
        plan = plan_site(site)
        t2 = time.perf_counter()
        robots = ", ".join(f"{rp.robot.id} {rp.order.cost_s:.1f} / {rp.duration_s:.1f}" for rp in plan.robots)
        alone = f"{plan_site(site, robots=[site.config.robots[0].id]).robots[0].duration_s:.1f}" if args.alone else ""
        print(f"| {path} | {t1 - t0:.2f} | {t2 - t1:.2f} | {t2 - t0:.2f} | {max(rp.duration_s for rp in plan.robots):.1f} | {robots} | {alone} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
