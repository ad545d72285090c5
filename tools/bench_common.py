"""What the site-scale benchmarks share: their arguments, and a generated site with the JIT
caches warmed (so compile time is not counted)."""

from __future__ import annotations

import argparse

import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from mission.site import sitegen as gen_site
from mission.site.loading import load_site
from mission.planning.plan import plan_site


def site_parser(description: str, robots: int, long_runs: int, long_iterations: int = 2000) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--width-m", type=float, default=300.0)
    ap.add_argument("--height-m", type=float, default=200.0)
    ap.add_argument("--resolution", type=float, default=0.05)
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--robots", type=int, default=robots)
    ap.add_argument("--long-runs", type=int, default=long_runs, help="long runs of the other solver to compare the order with")
    ap.add_argument("--long-seconds", type=float, default=60.0, help="seconds of each long OR-Tools run")
    ap.add_argument("--long-iterations", type=int, default=long_iterations, help="PyVRP iterations per solve of each long PyVRP run")
    ap.add_argument("--clutter", type=float, default=0.0, metavar="SPACING_M", help="a cluttered yard: pillars every SPACING_M m")
    ap.add_argument("--speeds", default="", help="the robots' vmax, comma-separated, in turn")
    return ap


def leg_errors(site, plan) -> str:
    """Per robot: how far the rest-to-rest model, and that model scaled by the robot's timed /
    rest-to-rest ratio at ``mission.planning.legs.GUESS_QUANTILE`` (the guess for legs not timed yet),
    are from each timed leg of the plan (|error| median, p90, max; markdown)."""
    import numpy as np

    from mission.planning.legs import GUESS_QUANTILE
    from mission.planning.plan import travel_matrices

    points = list(site.config.inspection)
    index = {p.id: i + 1 for i, p in enumerate(points)}
    lines = ["| robot | legs | rest-to-rest: median / p90 / max error | scaled by the ratio's percentile: median / p90 / max |",
             "|---|---|---|---|"]
    for rp in plan.robots:
        (T,) = travel_matrices(site, [rp.robot], points)
        dwell = np.array([0.0] + [p.dwell for p in points])
        nodes = [0, *(index.get(s, 0) for s in rp.stop_ids)]
        left = np.array([0.0, *(st.depart_s for st in rp.timed.stops[:-1])])  # when it left the stop before
        timed = np.array([st.depart_s - st.wait_s for st in rp.timed.stops]) - left  # (a wait to let another pass aside)
        base = np.array([T[i, j] for i, j in zip(nodes[:-1], nodes[1:])])
        dw = dwell[nodes[1:]]
        ratio = np.percentile((timed - dw) / np.maximum(base - dw, 1e-9), GUESS_QUANTILE)
        guess = (base - dw) * ratio + dw

        def stats(est):
            err = np.abs(est - timed) / timed * 100
            return f"{np.median(err):.1f} / {np.percentile(err, 90):.1f} / {err.max():.1f} %"

        lines.append(f"| {rp.robot.id} | {len(timed)} | {stats(base)} | {stats(guess)} (ratio {ratio:.2f}) |")
    return "\n".join(lines) + "\n"


def estimate_table(plan) -> str:
    """Per robot: the order's estimated duration against the timed patrol (markdown)."""
    lines = ["| robot | points | estimated s | timed s | timed / estimated |", "|---|---|---|---|---|"]
    for rp in plan.robots:
        lines.append(f"| {rp.robot.id} | {len(rp.order.sequence)} | {rp.order.cost_s:.1f} | {rp.duration_s:.1f} | "
                     f"{rp.duration_s / rp.order.cost_s:.3f} |")
    return "\n".join(lines) + "\n"


def load_and_plan(site_path):
    """Load the site and plan it whole: (site, plan, validation seconds, planning seconds)."""
    t0 = time.perf_counter()
    site = load_site(site_path)
    t1 = time.perf_counter()
    plan = plan_site(site)
    return site, plan, t1 - t0, time.perf_counter() - t1


def patrol_site_args(ap: argparse.ArgumentParser) -> None:
    """The options of a benchmark that runs a patrol on a site: an existing ``--site``, or one
    generated at 300 m x 200 m, 0.1 m, 200 points, 3 robots (``given_site``)."""
    ap.add_argument("--site", help="an existing site.yaml (default: one generated as below)")
    ap.add_argument("--width-m", type=float, default=300.0)
    ap.add_argument("--height-m", type=float, default=200.0)
    ap.add_argument("--resolution", type=float, default=0.1)
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--robots", type=int, default=3)
    ap.set_defaults(clutter=0.0, speeds="")


def given_site(args, folder, say) -> Path:
    """The site file ``--site`` names, or one generated into ``folder`` (``generated_site``)."""
    if args.site:
        return Path(args.site)
    say(f"generating the site: {args.width_m:g} x {args.height_m:g} m at {args.resolution:g} m, {args.points} points, {args.robots} robots")
    return generated_site(Path(folder) / "site", args)


def generated_site(folder, args) -> Path:
    """Generate the benchmark site into ``folder`` and warm the JIT caches on a tiny one."""
    extra = (["--clutter", str(args.clutter)] if args.clutter else []) + (["--speeds", args.speeds] if args.speeds else [])
    gen_site.main([str(folder), "--width-m", str(args.width_m), "--height-m", str(args.height_m), "--resolution",
                   str(args.resolution), "--points", str(args.points), "--robots", str(args.robots), "--name", "bench", *extra])
    with tempfile.TemporaryDirectory() as warm:
        gen_site.main([warm, "--width-m", "60", "--height-m", "40", "--points", "3", "--robots", "2"])
        plan_site(load_site(Path(warm) / "site.yaml"))
    return Path(folder) / "site.yaml"
