"""What the site-scale benchmarks share: their arguments, and a generated site with the JIT
caches warmed (so compile time is not counted)."""

from __future__ import annotations

import argparse

import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from mission import sitegen as gen_site
from mission.config import load_site
from mission.plan import plan_site


def site_parser(description: str, robots: int, long_runs: int) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--width-m", type=float, default=300.0)
    ap.add_argument("--height-m", type=float, default=200.0)
    ap.add_argument("--resolution", type=float, default=0.05)
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--robots", type=int, default=robots)
    ap.add_argument("--long-runs", type=int, default=long_runs, help="long OR-Tools runs to compare the order with")
    ap.add_argument("--long-seconds", type=float, default=60.0)
    ap.add_argument("--clutter", type=float, default=0.0, metavar="SPACING_M", help="a cluttered yard: pillars every SPACING_M m")
    ap.add_argument("--speeds", default="", help="the robots' vmax, comma-separated, in turn")
    return ap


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


def generated_site(folder, args) -> Path:
    """Generate the benchmark site into ``folder`` and warm the JIT caches on a tiny one."""
    extra = (["--clutter", str(args.clutter)] if args.clutter else []) + (["--speeds", args.speeds] if args.speeds else [])
    gen_site.main([str(folder), "--width-m", str(args.width_m), "--height-m", str(args.height_m), "--resolution",
                   str(args.resolution), "--points", str(args.points), "--robots", str(args.robots), "--name", "bench", *extra])
    with tempfile.TemporaryDirectory() as warm:
        gen_site.main([warm, "--width-m", "60", "--height-m", "40", "--points", "3", "--robots", "2"])
        plan_site(load_site(Path(warm) / "site.yaml"))
    return Path(folder) / "site.yaml"
