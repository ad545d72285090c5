#!/usr/bin/env python3
"""Reproduce the protocol of the seed paper's three comparative experiments.

"Novel Path Planning Algorithm for the Mobile Robot in Power Transformer Substation" (2025)
compares traditional and improved A* on 30 x 30 grid maps in three experiments: (1) a simple
map, start to goal; (2) the same map with one fixed intermediate waypoint the route must pass;
(3) a changed target, with a waypoint. Its Tables 1-3 report expanded nodes, search time, path
length and turning points. We run the same protocol on 30 x 30 maps of our own design
(substation-like blocks of equipment), add the `optimal` preset as the yardstick, and write
docs/experiments.md with PNG figures.

    python tools/paper_experiments.py [--repeats 300] [--out docs]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from planner import Grid, plan_path
from planner.search import count_turns, path_cost

# 30 x 30 yard, row 0 at the top: '#' equipment / walls, '.' free.
YARD = """
..............................
..............................
..####.....######.....####....
..####.....######.....####....
..####.....######.....####....
...........######.............
..............................
.......#........#.......#.....
.......#........#.......#.....
.......#........#.......#.....
..###..#..####..#..###..#.....
..###.....####.....###........
..###.....####.....###........
..............................
#########.......#########.....
..............................
......##....##....##....##....
......##....##....##....##....
..............................
..######################......
..............................
....#.......#.......#.........
....#.......#.......#.........
....#...#...#...#...#...#.....
........#.......#.......#.....
........#.......#.......#.....
..............................
..########....########....##..
..............................
..............................
"""

EXPERIMENTS = [  # name, start, waypoints, goal as cells (col, row)
    ("1: simple map", (0, 29), [], (29, 0)),
    ("2: with a fixed waypoint", (0, 29), [(14, 15)], (29, 0)),
    ("3: changed target, with a waypoint", (0, 29), [(14, 15)], (1, 6)),
]

PAPER = {  # the paper's own reductions (Tables 1-3), improved relative to traditional
    "expanded": (-34.4, -26.6, -38.0),
    "time": (-34.1, -29.5, -21.7),
}


def yard() -> Grid:
    rows = [line for line in YARD.strip().splitlines()]
    occ = np.array([[ch == "#" for ch in line] for line in rows], dtype=bool)
    assert occ.shape == (30, 30), occ.shape
    return Grid.from_array(occ, resolution=1.0, source="paper 30x30 yard")


def run_route(grid: Grid, points, algorithm: str, repeats: int):
    """Chain segments through ``points``; returns (cells, expanded, median seconds)."""
    cells, expanded, seconds = [], 0, []
    for rep in range(repeats):
        t_total, exp_total, chain = 0.0, 0, []
        for a, b in zip(points[:-1], points[1:]):
            r = plan_path(grid, a, b, algorithm=algorithm)
            t_total += r.seconds
            exp_total += r.expanded
            chain.append(r.cells if not chain else r.cells[1:])
        seconds.append(t_total)
        if rep == 0:
            cells, expanded = np.concatenate(chain), exp_total
    return cells, expanded, statistics.median(seconds)


def figure(grid: Grid, results: dict, points, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 5.5), dpi=120)
    ax.imshow(np.where(grid.occ, 0.2, 1.0), cmap="gray", vmin=0, vmax=1, origin="upper", extent=(0, 30, 30, 0))
    colours = {"traditional": "#1f77b4", "improved": "#d62728", "optimal": "#2ca02c"}
    for name, (cells, *_rest) in results.items():
        ax.plot(cells[:, 0] + 0.5, cells[:, 1] + 0.5, color=colours[name], lw=2 if name != "optimal" else 1, ls="-" if name != "optimal" else "--", label=name)
    pts = np.array(points)
    ax.plot(pts[0, 0] + 0.5, pts[0, 1] + 0.5, "o", color="k", ms=8)
    ax.plot(pts[-1, 0] + 0.5, pts[-1, 1] + 0.5, "*", color="#ff7f0e", ms=14)
    for wx, wy in pts[1:-1]:
        ax.plot(wx + 0.5, wy + 0.5, "D", color="#9467bd", ms=8)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_xticks(range(0, 31, 5))
    ax.set_yticks(range(0, 31, 5))
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=300, help="runs per search; the median time is reported")
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)
    grid = yard()
    fig_dir = args.out / "experiments"
    fig_dir.mkdir(parents=True, exist_ok=True)
    plan_path(grid, (0, 29), (29, 0), algorithm="improved")  # JIT warm-up
    lines = [
        "# The paper's three experiments, reproduced",
        "",
        f"Generated by `python tools/paper_experiments.py --repeats {args.repeats}` on {time.strftime('%Y-%m-%d')}.",
        "Maps: our own 30 x 30 substation yard (`YARD` in the tool); cells of 1 m. Time is the median",
        f"kernel time over {args.repeats} runs (a single search takes microseconds). Path length is in cells",
        "(steps of 1 and sqrt(2)); `optimal` (no corner cutting, exact) is the yardstick for excess.",
        "`traditional` may cut corners, so it can be shorter than `optimal`, which may not.",
        "",
    ]
    for i, (name, start, waypoints, goal) in enumerate(EXPERIMENTS):
        points = [start, *waypoints, goal]
        results = {alg: run_route(grid, points, alg, args.repeats) for alg in ("traditional", "improved", "optimal")}
        (_tc, te, tt), (ic, ie, it), (oc, _oe, _ot) = results["traditional"], results["improved"], results["optimal"]
        opt_len = path_cost(oc)
        lines += [
            f"## Experiment {name}",
            "",
            f"Start {start}, waypoints {waypoints or 'none'}, goal {goal}. Figure: `experiments/exp{i + 1}.png`.",
            "",
            "| preset | expanded | time µs | length | excess over optimal | turning points |",
            "|---|---|---|---|---|---|",
        ]
        for alg, (cells, expanded, seconds) in results.items():
            length = path_cost(cells)
            lines.append(
                f"| {alg} | {expanded} | {seconds * 1e6:.1f} | {length:.2f} | {(length / opt_len - 1) * 100:+.2f}% | {count_turns(cells)} |"
            )
        d_exp = (ie / te - 1) * 100
        d_time = (it / tt - 1) * 100
        excess = path_cost(ic) / opt_len
        lines += [
            "",
            f"- improved vs traditional: expanded {d_exp:+.1f}% (paper {PAPER['expanded'][i]:+.1f}%), "
            f"time {d_time:+.1f}% (paper {PAPER['time'][i]:+.1f}%).",
            f"- improved length = {excess:.3f} x optimal (bound: weight_max = 1.5 x optimal: "
            f"{'holds' if excess <= 1.5 + 1e-9 else 'VIOLATED'}).",
            "",
            f"![experiment {i + 1}](experiments/exp{i + 1}.png)",
            "",
        ]
        figure(grid, results, points, f"Experiment {name}", fig_dir / f"exp{i + 1}.png")
    lines += [
        "## Against the paper",
        "",
        "The paper's improved A* sometimes returned much longer paths (Table 3: 56.88 against 38.27",
        "for the traditional one). Ours is bounded: the adaptive weight is Pohl's dynamic weighting",
        "with re-opening, so its cost is at most weight_max x optimal, and the tables above give the",
        "measured excess. On maps this small a search costs tens of microseconds, part of it fixed",
        "(allocating the per-cell arrays), so time falls less than the expanded-node count.",
        "",
    ]
    (args.out / "experiments.md").write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {args.out / 'experiments.md'} and {len(EXPERIMENTS)} figures in {fig_dir}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
