#!/usr/bin/env python3
"""Search benchmark: our presets against the libraries a user would pick instead.

In one process and on the same start/goal pairs (the longest bucket of each map) it runs
traditional / improved / optimal and the peers pyastar2d, tcod's A*, python-pathfinding
(AStarFinder, diagonal only when no obstacle), scikit-image's MCP_Geometric and networkx's
astar_path (small maps only). Methods alternate problem by problem (each fast one runs a problem
--repeats times, its median kept), so a noisy machine slows all of them alike; compare the
ratios. Then: `improved` at other weights with and without re-opening (expansions relative to
`traditional`, length excess), a 6000 x 4000 site searched corner to corner (time and peak
memory, in a subprocess), and the JIT's cold and cached start of `patrol route`.

    python tools/bench_search.py [--problems 10] [--slow-problems 3] [--repeats 3] [--json out.json]
                                 [--skip-weights] [--skip-big] [--skip-jit]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from planner import Grid, load_map, plan_path
from planner.scenarios import load_scen
from planner.search import path_cost

MAPS = {  # map file -> (scenario file, kind)
    "random512-10-0.map": ("random512-10-0.map.scen", "random"),
    "maze512-1-0.map": ("maze512-1-0.map.scen", "maze"),
    "Berlin_0_256.map": ("Berlin_0_256.map.scen", "city"),
    "den312d.map": ("den312d.map.scen", "game"),
    "8room_000.map": ("8room_000.map.scen", "rooms"),
}
OURS = ("traditional", "improved", "optimal")


def data_dir() -> Path:
    return Path(os.environ.get("PATROL_DATA", ROOT.parent / "shared" / "data")) / "movingai"


# --- peers: each is (name, prepare(grid) -> solve(start, goal) -> cells (N, 2) as (col, row)) ----
def peer_pyastar2d(grid: Grid):
    import pyastar2d

    weights = np.where(grid.occ, np.inf, 1.0).astype(np.float32)

    def solve(s, g):
        path = pyastar2d.astar_path(weights, (s[1], s[0]), (g[1], g[0]), allow_diagonal=True)
        return None if path is None else np.asarray(path)[:, ::-1]

    return solve


def peer_tcod(grid: Grid):
    import tcod.path

    cost = (~grid.occ).astype(np.int8)  # 0 = blocked; indexed [row, col]
    astar = tcod.path.AStar(cost, diagonal=math.sqrt(2.0))

    def solve(s, g):
        path = astar.get_path(s[1], s[0], g[1], g[0])
        return np.asarray([(s[1], s[0]), *path])[:, ::-1] if path else None

    return solve


def peer_pathfinding(grid: Grid):
    from pathfinding.core.diagonal_movement import DiagonalMovement
    from pathfinding.core.grid import Grid as PFGrid
    from pathfinding.finder.a_star import AStarFinder

    pf = PFGrid(matrix=(~grid.occ).astype(int).tolist())
    finder = AStarFinder(diagonal_movement=DiagonalMovement.only_when_no_obstacle)

    def solve(s, g):
        pf.cleanup()
        path, _ = finder.find_path(pf.node(*s), pf.node(*g), pf)
        return np.asarray([(n.x, n.y) for n in path]) if path else None

    return solve


def peer_skimage(grid: Grid):
    from skimage.graph import MCP_Geometric

    costs = np.where(grid.occ, np.inf, 1.0)

    def solve(s, g):
        mcp = MCP_Geometric(costs, fully_connected=True)
        mcp.find_costs([(s[1], s[0])], [(g[1], g[0])])
        return np.asarray(mcp.traceback((g[1], g[0])))[:, ::-1]

    return solve


def peer_networkx(grid: Grid):
    import networkx as nx

    graph = nx.Graph()
    rows, cols = grid.occ.shape
    for r in range(rows):
        for c in range(cols):
            if grid.occ[r, c]:
                continue
            for dc, dr in ((1, 0), (0, 1), (1, 1), (-1, 1)):
                c2, r2 = c + dc, r + dr
                if 0 <= c2 < cols and 0 <= r2 < rows and not grid.occ[r2, c2]:
                    if dc and dr and (grid.occ[r, c2] or grid.occ[r2, c]):
                        continue
                    graph.add_edge((c, r), (c2, r2), weight=math.sqrt(2.0) if dc and dr else 1.0)

    def octile(a, b):
        dx, dy = abs(a[0] - b[0]), abs(a[1] - b[1])
        return max(dx, dy) + (math.sqrt(2.0) - 1.0) * min(dx, dy)

    def solve(s, g):
        return np.asarray(nx.astar_path(graph, tuple(s), tuple(g), heuristic=octile, weight="weight"))

    return solve


PEERS = {
    "pyastar2d": (peer_pyastar2d, False),
    "tcod": (peer_tcod, False),
    "python-pathfinding": (peer_pathfinding, True),  # slow: fewer problems
    "skimage MCP": (peer_skimage, False),
    "networkx": (peer_networkx, True),
}


def longest_bucket(map_name: str, n_problems: int):
    """The map's grid, the number of its longest bucket and that bucket's first problems."""
    scen, _ = MAPS[map_name]
    grid = load_map(data_dir() / map_name)
    problems = load_scen(data_dir() / scen)
    top = max(p.bucket for p in problems)
    return grid, top, [p for p in problems if p.bucket == top][:n_problems]


def bench_map(map_name: str, n_problems: int, n_slow: int, repeats: int) -> dict:
    kind = MAPS[map_name][1]
    grid, top, chosen = longest_bucket(map_name, n_problems)
    rows: dict[str, dict] = {}
    solvers = {}
    for name in OURS:
        plan_path(grid, chosen[0].start, chosen[0].goal, algorithm=name)  # JIT warm-up
        solvers[name] = None
    for name, (make, slow) in PEERS.items():
        if name == "networkx" and grid.occ.size > 100_000:
            continue
        try:
            t0 = time.perf_counter()
            solvers[name] = make(grid)
            setup = time.perf_counter() - t0
        except ImportError as exc:
            print(f"  {name}: not installed ({exc}); `make bench` installs the peers", file=sys.stderr)
            continue
        rows[name] = {"setup_s": setup}
    times = {name: [] for name in solvers}
    excess = {name: [] for name in solvers}
    expanded = {name: [] for name in OURS}
    for i, p in enumerate(chosen):
        runs = {name: [] for name in solvers}
        for rep in range(repeats):  # methods alternate within each repeat
            for name, solve in solvers.items():
                slow = name in PEERS and PEERS[name][1]
                if slow and (i >= n_slow or rep > 0):
                    continue
                t0 = time.perf_counter()
                if solve is None:
                    r = plan_path(grid, p.start, p.goal, algorithm=name)
                    elapsed = time.perf_counter() - t0
                    cells = r.cells
                else:
                    cells = solve(p.start, p.goal)
                    elapsed = time.perf_counter() - t0
                runs[name].append(elapsed)
                if rep == 0:
                    if solve is None:
                        expanded[name].append(r.expanded)
                    excess[name].append(path_cost(cells) / p.optimal - 1.0 if cells is not None else float("nan"))
        for name, elapsed in runs.items():
            if elapsed:
                times[name].append(statistics.median(elapsed))
        print(f"  {map_name}: problem {i + 1}/{len(chosen)} done", file=sys.stderr)
    for name in solvers:
        if not times[name]:  # a slow peer given no problems (--slow-problems 0)
            rows.pop(name, None)
            continue
        row = rows.setdefault(name, {})
        row.update(
            {
                "problems": len(times[name]),
                "median_s": statistics.median(times[name]),
                "median_excess": statistics.median(excess[name]),
            }
        )
        if name in OURS:
            total_exp, total_s = sum(expanded[name]), sum(times[name])
            row["median_expanded"] = statistics.median(expanded[name])
            row["expansions_per_s"] = total_exp / total_s
    ours = rows["improved"]["median_s"]
    for name, row in rows.items():
        row["time_ratio_to_improved"] = row["median_s"] / ours
    return {
        "map": map_name,
        "kind": kind,
        "bucket": top,
        "problems": len(chosen),
        "methods": rows,
        "improved_vs_traditional_expanded": rows["improved"]["median_expanded"] / rows["traditional"]["median_expanded"],
    }


SWEEP_WEIGHTS = (1.25, 1.5, 2.0, 3.0)


def bench_weights(map_name: str, n_problems: int) -> dict:
    """improved at other weights, with and without re-opening, on the same problems: median
    expansions over traditional's median (as in the main table) and median length excess."""
    grid, top, chosen = longest_bucket(map_name, n_problems)
    base = statistics.median(plan_path(grid, p.start, p.goal, algorithm="traditional").expanded for p in chosen)
    rows = []
    for w in SWEEP_WEIGHTS:
        for reopen in (True, False):
            rs = [plan_path(grid, p.start, p.goal, algorithm="improved", weight_max=w, reopen=reopen) for p in chosen]
            rows.append(
                {
                    "weight_max": w,
                    "reopen": reopen,
                    "expanded_vs_traditional": statistics.median(r.expanded for r in rs) / base,
                    "median_excess": statistics.median(r.cost / p.optimal - 1.0 for r, p in zip(rs, chosen)),
                }
            )
    print(f"  {map_name}: weight sweep done", file=sys.stderr)
    return {"map": map_name, "kind": MAPS[map_name][1], "bucket": top, "problems": len(chosen), "rows": rows}


BIG_CHILD = r"""
import json, resource, sys, time

from mission.site.sitegen import substation
from planner import plan_path
grid = substation(300.0, 200.0, 0.05)
inflated = grid.inflate(0.4)
start, goal = inflated.world_to_cell(3.0, 3.0), inflated.world_to_cell(296.0, 196.0)
out = {"cells": [grid.cols, grid.rows]}
for alg in ("improved", "optimal"):
    t0 = time.perf_counter()
    r = plan_path(inflated, start, goal, algorithm=alg)
    out[alg] = {"seconds": time.perf_counter() - t0, "kernel_s": r.seconds, "expanded": r.expanded, "length_m": r.length_m}
out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print(json.dumps(out))
"""


def bench_big() -> dict:
    done = subprocess.run([sys.executable, "-c", BIG_CHILD, str(ROOT)], capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def bench_jit() -> dict:
    demo = ROOT / "configs" / "sites" / "demo" / "map.yaml"
    cmd = [sys.executable, "-m", "mission.cli", "route", str(demo), "--from", "4,4", "--to", "112,74", "--radius", "0.4"]
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(ROOT / "src")}
        for label in ("cold_s", "warm_s"):
            t0 = time.perf_counter()
            subprocess.run(cmd, env=env, check=True, capture_output=True)
            out[label] = time.perf_counter() - t0
    return out


def print_report(report: dict) -> None:
    print(f"# bench_search — {report['date']}\n")
    for m in report["maps"]:
        print(f"## {m['map']} ({m['kind']}, bucket {m['bucket']}, {m['problems']} problems)\n")
        print("| method | problems | median ms | ratio to improved | median excess | median expanded | M exp/s |")
        print("|---|---|---|---|---|---|---|")
        for name, r in m["methods"].items():
            exp = f"{r['median_expanded']:.0f}" if "median_expanded" in r else "–"
            rate = f"{r['expansions_per_s'] / 1e6:.2f}" if "expansions_per_s" in r else "–"
            print(
                f"| {name} | {r['problems']} | {r['median_s'] * 1e3:.3f} | {r['time_ratio_to_improved']:.2f} | "
                f"{r['median_excess'] * 100:+.2f}% | {exp} | {rate} |"
            )
        print(f"\nimproved / traditional median expansions: {m['improved_vs_traditional_expanded']:.2f}\n")
    if "weights" in report:
        print("## improved at other weights (expansions relative to traditional / length excess, medians)\n")
        cols = [f"W {w:g}" + ("" if r else ", no re-open") for w in SWEEP_WEIGHTS for r in (True, False)]
        print("| map | " + " | ".join(cols) + " |")
        print("|---|" + "---|" * len(cols))
        for m in report["weights"]:
            cells = [f"{r['expanded_vs_traditional']:.2f} / {r['median_excess'] * 100:+.1f}%" for r in m["rows"]]
            print(f"| {m['map']} ({m['kind']}) | " + " | ".join(cells) + " |")
        print()
    if "big" in report:
        b = report["big"]
        print(f"## {b['cells'][0]} x {b['cells'][1]} site, corner to corner\n")
        for alg in ("improved", "optimal"):
            r = b[alg]
            print(f"- {alg}: {r['seconds']:.2f} s ({r['kernel_s']:.2f} s in the kernel), {r['expanded']} expanded, {r['length_m']:.1f} m")
        print(f"- peak RSS {b['peak_rss_mb']:.0f} MB\n")
    if "jit" in report:
        j = report["jit"]
        print(f"## JIT\n\n- `patrol route` on the demo map, cold (empty cache): {j['cold_s']:.2f} s; warm (cached): {j['warm_s']:.2f} s\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", type=int, default=10, help="problems per map from the longest bucket")
    ap.add_argument("--slow-problems", type=int, default=3, help="problems for the pure-Python peers")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each problem by the fast methods (median kept)")
    ap.add_argument("--skip-weights", action="store_true", help="leave out the weight / re-opening sweep")
    ap.add_argument("--maps", nargs="*", default=list(MAPS))
    ap.add_argument("--json", type=Path, help="also write the report as JSON")
    ap.add_argument("--skip-big", action="store_true")
    ap.add_argument("--skip-jit", action="store_true")
    args = ap.parse_args(argv)
    if not (data_dir() / "arena.map").is_file():
        print(f"MovingAI data not found in {data_dir()}; set PATROL_DATA", file=sys.stderr)
        return 2
    report = {"date": time.strftime("%Y-%m-%d"), "maps": [bench_map(m, args.problems, args.slow_problems, args.repeats) for m in args.maps]}
    if not args.skip_weights:
        report["weights"] = [bench_weights(m, args.problems) for m in args.maps]
    if not args.skip_big:
        report["big"] = bench_big()
    if not args.skip_jit:
        report["jit"] = bench_jit()
    print_report(report)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
