#!/usr/bin/env python3
"""How the cost grows: a whole ``patrol plan --out`` over 50 to 800 points with 3, 5 and 10
robots, on generated sites whose area grows with the points (300 m x 200 m at 200 points, the
same density at every size).

Each case runs in a process of its own (so its peak memory is its own): validation, every
stage of the plan, the outputs and the pictures, timed; the peak resident memory; the
makespan (the last robot back) against a lower bound stated and computed here:

    LB = max( (HK + dwell) / R,  max over points p of min over robots r (t(r -> p) + dwell p + t(p -> r)) )

with t the robots' rest-to-rest travel times on the planning cost grid (``travel_matrices``,
the matrices the order is made on), HK the Held-Karp bound (the best 1-tree under node
penalties, ``held_karp``) of the shortest closed tour through the points and the robots'
starts taken as one depot (R patrols from the starts, joined at the depot and shortcut, are
such a tour, so together they are at least HK long), dwell the time spent inspecting, R the
number of robots (each of the same speed here); the second term: the farthest point must be
reached and left by someone. Where the makespan goes beyond the first term is split exactly
into the robots' imbalance, what the timing adds (turns, waits, driving beyond rest to rest)
and the tours' travel beyond HK (``lower_bound``). A second bound adds each point's least
turn (``least_turns``: the robot faces the point's yaw while it dwells, and must come and go
along directions the planning grid leaves free) to the work term, so what the makespan exceeds
it by is not a turn that the points' places force. It plots ``bench_scale.png`` (each stage's
wall time against the points, per fleet size, log-log) and fits the order of growth of each
stage. Peak memory is the planning process's, and its worker processes' beside it.

    python tools/bench_scale.py [--points 50,100,200,400,800] [--robots 3,5,10] [--resolution 0.1] [--out docs/img/bench_scale.png]
        [--peers 60,300] [--pyvrp-s 300]

``--peers`` and ``--pyvrp-s`` hand the same time matrices the order was made on to OR-Tools
routing (a makespan objective, guided local search, for each budget) and to PyVRP's plain
solve, and print each one's makespan on those matrices and its time beside ours.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def lower_bound(site, plan) -> tuple[float, str, dict]:
    """A lower bound of the makespan (see the module docstring), which term gave it, and where
    the plan's makespan goes beyond the work term (``gap``, seconds):
      imbalance: the last robot back after the robots' mean time;
      timing: turns in place, waits for other robots, and driving beyond rest-to-rest on the
        cost grid (smoothing, narrow passages), per robot on average;
      travel: the plan's tours, rest to rest on the cost grid, beyond the Held-Karp bound, per robot.
    makespan = (HK + dwell) / R + imbalance + timing + travel, exactly."""
    import numpy as np

    from mission.planning.ordering import held_karp, tour_cost
    from mission.planning.plan import travel_matrices

    points = [site.point(p) for p in plan.request.points]
    robots = [rp.robot for rp in plan.robots]
    mats = travel_matrices(site, robots, points, nearest=None)  # per robot: node 0 its start, 1..n the points (dwell at j included; every pair exact)
    dwell = np.array([p.dwell for p in points])
    travel = [m - np.concatenate([[0.0], dwell])[None, :] for m in mats]  # without the dwell at the arrival
    n = len(points)
    d = np.zeros((n + 1, n + 1))  # node 0: every start as one depot (the nearest start to each point)
    d[1:, 1:] = np.minimum.reduce([t[1:, 1:] for t in travel])
    d[0, 1:] = np.min(np.stack([t[0, 1:] for t in travel]), axis=0)
    d[1:, 0] = np.min(np.stack([t[1:, 0] for t in travel]), axis=0)
    d = np.minimum(d, d.T)
    reachable = np.isfinite(d).all(axis=0)
    d = d[np.ix_(reachable, reachable)]
    upper = sum(rp.duration_s for rp in plan.robots) - float(dwell.sum())  # (the patrols' travel: a tour's length, the steps' scale)
    tours = held_karp(d, max(upper, 1.0))
    work = (tours + dwell.sum()) / len(robots)
    reach = np.min(np.stack([t[0, 1:] + dwell + t[1:, 0] for t in travel]), axis=0)
    far = float(np.max(reach[np.isfinite(reach)])) if np.isfinite(reach).any() else 0.0

    durations = [rp.duration_s for rp in plan.robots]
    driven = sum(tour_cost(t, rp.order.sequence, rp.robot.return_to_start) for t, rp in zip(travel, plan.robots))
    r = len(robots)
    mean = sum(durations) / r
    gap = {"imbalance": max(durations) - mean, "timing": mean - (driven + dwell.sum()) / r, "travel": (driven - tours) / r,
           "travel_over_hk": driven / tours - 1.0 if tours > 0 else 0.0}
    turns = least_turns(site, plan)
    gap["turns"] = sum(turning_s((rp.drive or rp.timed).trajectory) for rp in plan.robots) / r
    gap["least_turns"] = float(turns.sum()) / r
    gap["work_with_turns"] = work + gap["least_turns"]
    return ((work, "work") if work >= far else (far, "farthest point")) + (gap,)


def turning_s(traj) -> float:
    """Seconds the robot turns in place in its timed patrol: standing (v = 0) while its yaw changes."""
    import numpy as np

    still = (np.abs(traj.v[:-1]) < 1e-9) & (np.abs(traj.v[1:]) < 1e-9)
    turning = still & (np.abs((np.diff(traj.yaw) + np.pi) % (2 * np.pi) - np.pi) > 1e-9)
    return float(np.diff(traj.t)[turning].sum())


TURN_RING_CELLS = 1.5  # how far along a direction the planning grid must be free for the robot to leave (or come) that way


def least_turns(site, plan, directions: int = 720):
    """Each point's least turn, seconds: the robot must face the point's yaw while it dwells, and
    it arrives along some direction and leaves along some direction in which the planning grid
    (inflated by its radius) is free at ``TURN_RING_CELLS`` cells from the point. The least turn
    is the smallest rotation from a free arriving direction to the yaw plus the smallest from
    the yaw to a free leaving direction, at the yaw rate of the quickest robot that reaches the
    point. Zero where the robot can drive straight through along its yaw; a lower bound of the
    turns any patrol makes there (the plan's legs start and end in those free directions)."""
    import numpy as np

    angles = np.linspace(-np.pi, np.pi, directions, endpoint=False)
    out = []
    for pid in plan.request.points:
        p = site.point(pid)
        best = np.inf
        for rp in plan.robots:
            if rp.robot.id not in site.reach[p.id]:
                continue
            grid = site.planning[rp.robot.id]
            ring = TURN_RING_CELLS * grid.resolution
            free = []
            for a in angles:
                col, row = grid.world_to_cell(p.pose[0] + ring * np.cos(a), p.pose[1] + ring * np.sin(a))
                free.append(bool(grid.in_bounds(col, row) and not grid.occ[row, col]))
            free = np.array(free)
            if not free.any():
                continue
            off = np.abs((angles[free] - p.pose[2] + np.pi) % (2 * np.pi) - np.pi)  # leaving along a: |a - yaw|
            back = np.abs((angles[free] + np.pi - p.pose[2] + np.pi) % (2 * np.pi) - np.pi)  # arriving from a: heading a + pi
            best = min(best, (float(off.min()) + float(back.min())) / rp.robot.yaw_rate_max)
        out.append(0.0 if not np.isfinite(best) else best)
    return np.array(out)


def _descendants_peak_mb() -> float:
    """The peak resident memory of this process's live descendants (the worker processes and
    their fork server), summed, MB."""
    import os

    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    mine, total = {os.getpid()}, 0.0
    for _ in range(4):
        mine |= {p for p, pp in parent.items() if pp in mine}
    for p in mine - {os.getpid()}:
        try:
            hwm = next(line for line in Path(f"/proc/{p}/status").read_text().splitlines() if line.startswith("VmHWM:"))
            total += int(hwm.split()[1]) / 1024
        except (OSError, StopIteration, ValueError):
            pass
    return total


def peers(plan, budgets: list[float], pyvrp_s: float) -> dict:
    """The same time matrices the order was made on (``plan.costs``) handed to OR-Tools routing
    with a makespan objective (span cost 100 x the sum, guided local search, for each of
    ``budgets`` seconds) and to PyVRP's plain solve (its least total time, ``pyvrp_s`` seconds):
    each one's makespan and its seconds, beside our order's. A makespan is each tour's legs
    timed as the plan times them (``Legs.leg_s``: turns, TOPP-RA's driving, dwell; the matrices
    hold guesses for the legs our order did not use, which a peer's tours may take), without
    the waits the precedence adds."""
    from mission.planning.legs import Legs
    from mission.planning.ordering import ortools_routes
    from mission.planning.vrp import pyvrp_plain

    mats = list(plan.costs)
    robots = [rp.robot for rp in plan.robots]
    closed = [r.return_to_start for r in robots]
    points = [plan.site.point(p) for p in plan.request.points]
    legs = Legs(plan.site, robots, points, mats)

    def span(sequences) -> float:
        return max(sum(legs.leg_s(v, i, j) for i, j in zip(nodes[:-1], nodes[1:]))
                   for v, seq in enumerate(sequences) for nodes in [[0, *(p + 1 for p in seq), *([0] if closed[v] and seq else [])]])

    out = {"ours": {"makespan": span([rp.order.sequence for rp in plan.robots]), "seconds": plan.stages_s.order_s}}
    for b in budgets:
        t = time.perf_counter()
        r = ortools_routes(mats, closed, search="guided", time_limit_s=b, span_weight=100.0)
        out[f"OR-Tools GLS {b:g} s"] = {"makespan": span([o.sequence for o in r.orders]), "seconds": time.perf_counter() - t, "unserved": len(r.unserved)}
    if pyvrp_s:
        t = time.perf_counter()
        r = pyvrp_plain(mats, closed, [p.dwell for p in points], pyvrp_s)
        out[f"PyVRP plain {pyvrp_s:g} s"] = {"makespan": span([o.sequence for o in r.orders]), "seconds": time.perf_counter() - t, "unserved": len(r.unserved)}
    return out


def one_case(args) -> int:
    """In its own process: plan the site, write the outputs, print the figures as JSON."""
    import resource

    from mission.site.loading import load_site
    from mission.views.outputs import write_plan_outputs
    from mission.planning.plan import plan_site

    t0 = time.perf_counter()
    site = load_site(args.case)
    t1 = time.perf_counter()
    plan = plan_site(site)
    t2 = time.perf_counter()
    outputs: dict = {}
    with tempfile.TemporaryDirectory() as out:
        write_plan_outputs(plan, Path(out), times=outputs)
    t3 = time.perf_counter()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # MB
    workers = _descendants_peak_mb()
    stages = {"validation": t1 - t0, **{k.removesuffix("_s"): v for k, v in plan.stages_s.items()}, "outputs": outputs.get("plan.json", 0.0),
              "pictures": outputs.get("pictures", 0.0)}
    stages["planning, other"] = max(0.0, (t2 - t1) - sum(v for k, v in plan.stages_s.items()))
    makespan = max(rp.duration_s for rp in plan.robots)
    lb, term, gap = lower_bound(site, plan)
    against = peers(plan, [float(b) for b in args.peers.split(",")] if args.peers else [], args.pyvrp_s) if args.peers or args.pyvrp_s else {}
    print(json.dumps({"stages": stages, "total": t3 - t0, "peak_mb": peak, "makespan": makespan, "lb": lb, "lb_term": term,
                      "unserved": len(plan.limits.unserved), "gap": gap, "workers_mb": workers, "peers": against}))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", default="50,100,200,400,800")
    ap.add_argument("--robots", default="3,5,10")
    ap.add_argument("--resolution", type=float, default=0.1, help="the map's cell size in m (default 0.1)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "bench_scale.png"))
    ap.add_argument("--peers", metavar="S,S", help="also hand the order's matrices to OR-Tools (makespan, guided local search) for these budgets")
    ap.add_argument("--pyvrp-s", type=float, default=0.0, help="also to PyVRP's plain solve for this many seconds")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--plot-only", metavar="ROWS.json", help="draw --out again from the rows an earlier run wrote beside it")
    args = ap.parse_args()
    if args.case:
        return one_case(args)
    if args.plot_only:
        rows = json.loads(Path(args.plot_only).read_text())
        plot(rows, sorted({x["robots"] for x in rows}), args.out)
        return 0
    from mission.site import sitegen

    points = [int(v) for v in args.points.split(",")]
    fleets = [int(v) for v in args.robots.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        warm = Path(tmp) / "warm"
        sitegen.main([str(warm), "--width-m", "60", "--height-m", "40", "--points", "3", "--robots", "2"])
        subprocess.run([sys.executable, __file__, "--case", str(warm / "site.yaml")], capture_output=True, check=True)  # (JIT caches)
        for r in fleets:
            for n in points:
                scale = math.sqrt(n / 200)
                folder = Path(tmp) / f"s{n}-{r}"
                sitegen.main([str(folder), "--width-m", f"{300 * scale:.0f}", "--height-m", f"{200 * scale:.0f}", "--resolution",
                              str(args.resolution), "--points", str(n), "--robots", str(r), "--name", f"scale-{n}-{r}"])
                t = time.perf_counter()
                extra = [*(["--peers", args.peers] if args.peers else []), *(["--pyvrp-s", str(args.pyvrp_s)] if args.pyvrp_s else [])]
                done = subprocess.run([sys.executable, __file__, "--case", str(folder / "site.yaml"), *extra], capture_output=True, text=True)
                if done.returncode != 0:
                    print(f"{n} points, {r} robots: failed: {done.stderr[-400:]}", file=sys.stderr)
                    continue
                res = json.loads(done.stdout.strip().splitlines()[-1]) | {"points": n, "robots": r, "wall": time.perf_counter() - t}
                rows.append(res)
                print(f"{n:>4} points, {r:>2} robots: {res['total']:.1f} s, peak {res['peak_mb']:.0f} MB (+{res.get('workers_mb', 0):.0f} MB workers), makespan {res['makespan']:.0f} s, "
                      f"LB {res['lb']:.0f} s ({res['lb_term']}; +{(res['makespan'] / res['lb'] - 1) * 100:.1f} %)", file=sys.stderr)
    stages = list(rows[0]["stages"]) if rows else []
    print("| points | robots | site | " + " | ".join(stages) + " | total s | peak MB | workers MB | makespan s | LB s | over LB |")
    print("|" + "---|" * (len(stages) + 9))
    for x in rows:
        scale = math.sqrt(x["points"] / 200)
        print(f"| {x['points']} | {x['robots']} | {300 * scale:.0f} x {200 * scale:.0f} m | " + " | ".join(f"{x['stages'][k]:.2f}" for k in stages)
              + f" | {x['total']:.1f} | {x['peak_mb']:.0f} | {x.get('workers_mb', 0):.0f} | {x['makespan']:.0f} | {x['lb']:.0f} | {(x['makespan'] / x['lb'] - 1) * 100:.1f} % |")
    print("\n| points | robots | makespan s | work bound s | imbalance s | turns, waits, timing s | of which turns s | of which least turns s | travel over HK s "
          "| tours over HK | bound with least turns s | over it |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for x in rows:
        g = x.get("gap")
        if g:
            work = x["makespan"] - g["imbalance"] - g["timing"] - g["travel"]
            turns = g.get("least_turns", 0.0)
            bound = max(g.get("work_with_turns", work), x["lb"])
            print(f"| {x['points']} | {x['robots']} | {x['makespan']:.0f} | {work:.0f} | {g['imbalance']:.0f} | {g['timing']:.0f} | {g.get('turns', 0.0):.0f} | {turns:.1f} | "
                  f"{g['travel']:.0f} | {g['travel_over_hk'] * 100:.1f} % | {bound:.0f} | {(x['makespan'] / bound - 1) * 100:.1f} % |")
    peers_table(rows)
    # order of growth: the slope of log(time) against log(points), per stage and fleet
    import numpy as np

    print("\n| stage | " + " | ".join(f"{r} robots: exponent" for r in fleets) + " |")
    print("|---|" + "---|" * len(fleets))
    for k in [*stages, "total"]:
        cells = []
        for r in fleets:
            pts = [(x["points"], x["stages"][k] if k != "total" else x["total"]) for x in rows if x["robots"] == r]
            pts = [(a, b) for a, b in pts if b > 1e-3]
            cells.append(f"{np.polyfit(np.log([a for a, _ in pts]), np.log([b for _, b in pts]), 1)[0]:.2f}" if len(pts) >= 2 else "-")
        print(f"| {k} | " + " | ".join(cells) + " |")
    Path(args.out).with_suffix(".json").write_text(json.dumps(rows, indent=1))
    plot(rows, fleets, args.out)
    print(f"\nwrote {args.out} and {Path(args.out).with_suffix('.json')}", file=sys.stderr)
    return 0


def peers_table(rows: list) -> None:
    """Our makespan on the order's matrices against the peers', and our order's time against theirs."""
    rows = [x for x in rows if x.get("peers")]
    if not rows:
        return
    print("\n| points | robots | ours: makespan s (order s) | " + " | ".join(k for k in rows[0]["peers"] if k != "ours")
          + " | ours against the best |")
    print("|---|---|---|" + "---|" * (len(rows[0]["peers"]) - 1) + "---|")
    for x in rows:
        p = x["peers"]
        others = {k: v for k, v in p.items() if k != "ours"}
        best = min(others.values(), key=lambda v: v["makespan"])
        print(f"| {x['points']} | {x['robots']} | {p['ours']['makespan']:.0f} ({p['ours']['seconds']:.1f}) | "
              + " | ".join(f"{v['makespan']:.0f} ({v['seconds']:.0f} s)" for v in others.values())
              + f" | {(p['ours']['makespan'] / best['makespan'] - 1) * 100:+.1f} % in {p['ours']['seconds'] / best['seconds'] * 100:.0f} % of its time |")


def plot(rows: list, fleets: list, out: str) -> None:
    """Each stage's wall time against the points, one panel per fleet size (log-log), each
    stage in the same colour in every panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages = [*rows[0]["stages"], "total"]
    colours = dict(zip(stages, plt.get_cmap("tab10").colors))
    colours["total"] = "k"
    shown = [k for k in stages if max((x["stages"].get(k, x["total"]) if k != "total" else x["total"]) for x in rows) >= 0.05]
    fig, axes = plt.subplots(1, len(fleets), figsize=(5 * len(fleets), 4.2), dpi=110, sharey=True, squeeze=False)
    for ax, r in zip(axes[0], fleets):
        mine = sorted((x for x in rows if x["robots"] == r), key=lambda x: x["points"])
        for k in shown:
            ys = [x["stages"][k] if k != "total" else x["total"] for x in mine]
            ax.plot([x["points"] for x in mine], ys, marker="o", lw=2.2 if k == "total" else 1.2, label=k, color=colours[k])
        ax.set_xscale("log")
        ax.set_yscale("log")
        ticks = sorted({x["points"] for x in mine})
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.minorticks_off()
        ax.set_title(f"{r} robots")
        ax.set_xlabel("inspection points")
        ax.grid(True, which="major", alpha=0.3)
    axes[0][0].set_ylabel("wall time [s]")
    axes[0][-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle("patrol plan --out: each stage against the points (log-log)")
    fig.tight_layout()
    fig.savefig(out, bbox_inches="tight")


if __name__ == "__main__":
    raise SystemExit(main())
