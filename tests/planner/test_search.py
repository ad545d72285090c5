"""planner.search: exact MovingAI lengths, properties against an independent Dijkstra, errors,
determinism, the no-JIT path."""

from __future__ import annotations

import heapq
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from planner import ConfigError, Grid, PlanningError, load_map, plan_path
from planner.scenarios import load_scen, run_problems, spread_sample
from planner.distances import distance_matrix
from planner.search import _key_layout, resolve_options

SMALL = ["arena.map", "den312d.map", "lak303d.map", "maze-32-32-2.map", "room-32-32-4.map", "Berlin_0_256.map"]
SCEN = {
    "arena.map": "arena.map.scen",
    "den312d.map": "den312d.map.scen",
    "lak303d.map": "lak303d.map.scen",
    "maze-32-32-2.map": "maze-32-32-2-random-1.scen",
    "room-32-32-4.map": "room-32-32-4-random-1.scen",
    "Berlin_0_256.map": "Berlin_0_256.map.scen",
}
LARGE = {"maze512-1-0.map": "maze512-1-0.map.scen", "random512-10-0.map": "random512-10-0.map.scen", "8room_000.map": "8room_000.map.scen"}


# --- exact optimal lengths on the MovingAI benchmark ---------------------------------------------
@pytest.mark.parametrize("map_name", SMALL)
def test_optimal_matches_every_problem_of_small_maps(movingai, map_name):
    grid = load_map(movingai / map_name)
    problems = load_scen(movingai / SCEN[map_name])
    outcomes = run_problems(grid, problems, "optimal")
    wrong = [(o.problem.line, o.cost, o.problem.optimal) for o in outcomes if not o.matches]
    assert len(outcomes) == len(problems) > 100
    assert wrong == []


@pytest.mark.parametrize("map_name", sorted(LARGE))
def test_optimal_matches_a_spread_sample_of_large_maps(movingai, map_name):
    grid = load_map(movingai / map_name)
    problems = load_scen(movingai / LARGE[map_name])
    sample = spread_sample(problems, 220)
    assert len(sample) >= 200
    assert {p.bucket for p in sample} == {p.bucket for p in problems}
    wrong = [(o.problem.line, o.cost, o.problem.optimal) for o in run_problems(grid, sample, "optimal") if not o.matches]
    assert wrong == []


# --- properties against an independent reference -------------------------------------------------
# The kernel's direction order (E, S, W, N, then SE, SW, NW, NE; y grows downwards) numbers
# the records, so it decides ties by insertion order.
STEPS = ((1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (-1, -1), (1, -1))


def moves(occ, c, r, corner_cutting: bool):
    """The steps out of cell (c, r), in that order: (col, row, length) of each free neighbour,
    a diagonal only past two free cardinal cells unless corners may be cut."""
    rows, cols = occ.shape
    for dc, dr in STEPS:
        c2, r2 = c + dc, r + dr
        if not (0 <= c2 < cols and 0 <= r2 < rows) or occ[r2, c2]:
            continue
        if dc and dr and not corner_cutting and (occ[r, c2] or occ[r2, c]):
            continue
        yield c2, r2, (math.sqrt(2.0) if dc and dr else 1.0)


def reference_costs(occ: np.ndarray, start, corner_cutting: bool) -> np.ndarray:
    """Plain Dijkstra (scipy.sparse.csgraph) over the 8-connected grid graph; returns (rows, cols)."""
    rows, cols = occ.shape
    src, dst, w = [], [], []
    for r in range(rows):
        for c in range(cols):
            if occ[r, c]:
                continue
            for c2, r2, step in moves(occ, c, r, corner_cutting):
                src.append(r * cols + c)
                dst.append(r2 * cols + c2)
                w.append(step)
    graph = coo_matrix((w, (src, dst)), shape=(rows * cols, rows * cols)).tocsr()
    return dijkstra(graph, indices=start[1] * cols + start[0]).reshape(rows, cols)


def check_path(result, occ, start, goal, corner_cutting: bool):
    cells = result.cells
    assert tuple(cells[0]) == tuple(start) and tuple(cells[-1]) == tuple(goal)
    assert not occ[cells[:, 1], cells[:, 0]].any(), "path enters a blocked cell"
    steps = np.diff(cells, axis=0)
    assert np.all(np.abs(steps).max(axis=1) == 1), "path is not 8-connected"
    diag = np.all(np.abs(steps) == 1, axis=1)
    if not corner_cutting:
        for (c, r), (dc, dr) in zip(cells[:-1][diag], steps[diag]):
            assert not occ[r, c + dc] and not occ[r + dr, c], f"corner cut at {(c, r)}"
    expected = (len(steps) - diag.sum()) + diag.sum() * math.sqrt(2.0)
    assert result.cost == pytest.approx(expected, abs=1e-12)
    assert result.length_m == pytest.approx(result.cost * 1.0)


@st.composite
def grid_problems(draw):
    rows = draw(st.integers(2, 18))
    cols = draw(st.integers(2, 18))
    density = draw(st.floats(0.0, 0.45))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    occ = rng.random((rows, cols)) < density
    free = np.argwhere(~occ)
    if len(free) == 0:
        occ[0, 0] = False
        free = np.argwhere(~occ)
    i = draw(st.integers(0, len(free) - 1))
    j = draw(st.integers(0, len(free) - 1))
    start = (int(free[i][1]), int(free[i][0]))
    goal = (int(free[j][1]), int(free[j][0]))
    return occ, start, goal


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(grid_problems())
def test_presets_against_dijkstra(problem):
    occ, start, goal = problem
    grid = Grid.from_array(occ)
    ref = reference_costs(occ, start, corner_cutting=False)[goal[1], goal[0]]
    ref_cut = reference_costs(occ, start, corner_cutting=True)[goal[1], goal[0]]
    if not np.isfinite(ref):
        with pytest.raises(PlanningError, match="no path"):
            plan_path(grid, start, goal, algorithm="optimal")
        if np.isfinite(ref_cut):  # reachable only by squeezing between diagonal obstacles
            check_path(plan_path(grid, start, goal, algorithm="traditional"), occ, start, goal, corner_cutting=True)
        return
    optimal = plan_path(grid, start, goal, algorithm="optimal")
    assert optimal.cost == pytest.approx(ref, abs=1e-9)
    check_path(optimal, occ, start, goal, corner_cutting=False)

    improved = plan_path(grid, start, goal, algorithm="improved")
    check_path(improved, occ, start, goal, corner_cutting=False)
    assert improved.cost <= 1.5 * ref + 1e-6
    heavy = plan_path(grid, start, goal, algorithm="improved", weight_max=3.0)
    assert heavy.cost <= 3.0 * ref + 1e-6

    traditional = plan_path(grid, start, goal, algorithm="traditional")
    check_path(traditional, occ, start, goal, corner_cutting=True)
    assert traditional.cost == pytest.approx(ref_cut, abs=1e-9)  # Euclidean h is consistent here

    for name, first in (("optimal", optimal), ("improved", improved), ("traditional", traditional)):
        again = plan_path(grid, start, goal, algorithm=name)
        assert np.array_equal(again.cells, first.cells) and again.expanded == first.expanded


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 0.4))
def test_the_distance_matrix_is_every_pairs_shortest_path(seed, density):
    """Each row's search stops once every other cell is settled: every entry is still the plain
    Dijkstra's, unreachable pairs inf, a cell given twice at 0 from itself."""
    rng = np.random.default_rng(seed)
    occ = rng.random((14, 17)) < density
    free = np.argwhere(~occ)
    if len(free) < 2:
        return
    pick = free[rng.integers(0, len(free), 7)]
    cells = np.array([(c, r) for r, c in pick] + [(pick[0][1], pick[0][0])])  # (and the first again)
    D = distance_matrix(Grid.from_array(occ), cells)
    for i, (c, r) in enumerate(cells):
        ref = reference_costs(occ, (c, r), corner_cutting=False)
        for j, (c2, r2) in enumerate(cells):
            assert D[i, j] == pytest.approx(ref[r2, c2], abs=1e-9) or (np.isinf(D[i, j]) and np.isinf(ref[r2, c2]))
    assert D[0, -1] == 0.0 == D[-1, 0] and np.allclose(D, D.T, rtol=1e-12, atol=0.0)  # (the moves are symmetric)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 0.35), st.integers(1, 5))
def test_the_near_distance_matrix_is_exact_to_the_nearest_and_never_shorter_than_the_way(seed, density, nearest):
    """With ``nearest``: each cell's nearest that many (by way, ties as the search settles them)
    are exact, no entry is shorter than the true way, the matrix is symmetric, and a pair is inf
    exactly where the map does not connect it (walled-off pieces whose cells' nearest all lie
    inside them are joined by a full search)."""
    rng = np.random.default_rng(seed)
    occ = rng.random((24, 31)) < density
    occ[:, 15] = True  # a wall with one gap: cells on either side see their nearest on their own
    occ[rng.integers(0, 24), 15] = False
    free = np.argwhere(~occ)
    n = 2 * nearest + 1 + int(rng.integers(0, 12))
    if len(free) < n:
        return
    pick = free[rng.choice(len(free), n, replace=False)]
    cells = np.array([(c, r) for r, c in pick])
    grid = Grid.from_array(occ)
    full, near = distance_matrix(grid, cells), distance_matrix(grid, cells, nearest=nearest)
    assert np.array_equal(np.isinf(near), np.isinf(full)) and np.array_equal(near, near.T)
    finite = np.isfinite(full)
    assert np.all(near[finite] >= full[finite] - 1e-9)
    for i in range(n):
        ways = np.sort(full[i][np.isfinite(full[i])])
        k = min(nearest + 1, len(ways))  # (itself first)
        close = np.isfinite(full[i]) & (full[i] < ways[k - 1] - 1e-9)  # (strictly nearer than the k-th: settled whatever the ties)
        assert np.allclose(near[i][close], full[i][close], rtol=0.0, atol=1e-9)


def test_the_near_distance_matrix_of_a_plan_is_within_a_few_per_cent():
    """On a yard's cost grid, 120 points with their 32 nearest (the plan's NEAREST): most pairs
    exact, on average a quarter of a per cent over, none more than 20 % (measured: 85.7 %
    exact, mean 1.0025, max 1.122; with 16 nearest the max is 1.435, with 8 2.86)."""
    from mission.site.sitegen import substation

    grid = substation(80.0, 50.0, 0.2)
    free = np.argwhere(~grid.inflate(0.4).occ)
    rng = np.random.default_rng(3)
    cells = np.array([(c, r) for r, c in free[rng.choice(len(free), 120, replace=False)]])
    grid = grid.inflate(0.4)
    full, near = distance_matrix(grid, cells), distance_matrix(grid, cells, nearest=32)
    ok = np.isfinite(full) & (full > 0)
    over = near[ok] / full[ok]
    assert np.mean(over < 1 + 1e-12) > 0.8 and over.mean() < 1.01 and over.max() < 1.2 and np.all(over >= 1 - 1e-12)


@settings(max_examples=60, deadline=None)
@given(grid_problems(), st.sampled_from(["euclidean", "octile", "chebyshev", "manhattan"]), st.booleans())
def test_option_combinations_give_valid_paths(problem, heuristic, reopen):
    occ, start, goal = problem
    grid = Grid.from_array(occ)
    ref = reference_costs(occ, start, corner_cutting=False)[goal[1], goal[0]]
    if not np.isfinite(ref):
        return
    r = plan_path(grid, start, goal, algorithm="optimal", heuristic=heuristic, reopen=reopen, tie_break="fifo")
    check_path(r, occ, start, goal, corner_cutting=False)
    if heuristic in ("octile", "euclidean", "chebyshev"):  # admissible: still optimal
        assert r.cost == pytest.approx(ref, abs=1e-9)


def reference_search(occ, start, goal, heuristic, weight_max, corner_cutting, tie_h, reopen):
    """The search of DESIGN.md §2 written plainly with heapq and skipped outdated entries:
    records ordered by (f, h, insertion number), f rounded to 2^-20 and h to 2^-10 cells; a
    record is made when a cell is opened or re-opened or its key falls, and a better g that
    rounds to the same key keeps the older record. Returns (cells, expanded)."""

    def h_of(c, r):
        dx, dy = float(abs(c - goal[0])), float(abs(r - goal[1]))
        if heuristic == "euclidean":
            return math.sqrt(dx * dx + dy * dy)
        if heuristic == "octile":
            return dx + (math.sqrt(2.0) - 1.0) * dy if dx > dy else dy + (math.sqrt(2.0) - 1.0) * dx
        return dx + dy if heuristic == "manhattan" else max(dx, dy)

    h0 = h_of(*start)
    weighted = weight_max > 1.0 and h0 > 0.0
    inv_h0 = 1.0 / h0 if weighted else 0.0

    def key(f, h):
        return (int(f * 2.0**20 + 0.5), int(h * 1024.0 + 0.5) if tie_h else 0)

    g, came, current, closed = {start: 0.0}, {}, {}, set()
    current[start] = (key(h0 * (weight_max if weighted else 1.0), h0), 0)
    heap, seq, expanded = [(*current[start], start)], 1, 0
    while heap:
        k, n, node = heapq.heappop(heap)
        if current.get(node) != (k, n):
            continue  # outdated: the cell got a newer record, or was expanded since
        del current[node]
        closed.add(node)
        expanded += 1
        if node == goal:
            path = [node]
            while path[-1] != start:
                path.append(came[path[-1]])
            return path[::-1], expanded
        for c2, r2, step in moves(occ, *node, corner_cutting):
            nb = (c2, r2)
            if nb in closed and not reopen:
                continue
            ng = g[node] + step
            if ng >= g.get(nb, math.inf) - 1e-9:
                continue
            g[nb], came[nb] = ng, node
            h = h_of(c2, r2)
            f = ng + (1.0 + (weight_max - 1.0) * min(h * inv_h0, 1.0)) * h if weighted else ng + h
            nk = key(f, h)
            closed.discard(nb)
            if nb in current and current[nb][0] <= nk:
                seq += 1
                continue  # the same key: the older record stands
            current[nb] = (nk, seq)
            heapq.heappush(heap, (nk, seq, nb))
            seq += 1
    return None, expanded


RING = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 0]], bool)  # two equal ways round: the order decides


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(grid_problems(), st.sampled_from(["traditional", "improved", "optimal"]), st.sampled_from([None, 1.2, 3.0]))
@example((RING, (0, 0), (2, 2)), "traditional", None)
def test_expansion_order_matches_a_plain_reference(problem, algorithm, weight):
    """Decrease-key, the packed keys and the successor kept in registers change nothing: the
    same cells and the same number of expansions as the plain search."""
    occ, start, goal = problem
    options = {} if weight is None else {"weight_max": weight}
    opts = resolve_options(algorithm, **options)
    cells, expanded = reference_search(occ, start, goal, opts.heuristic, opts.weight_max, opts.corner_cutting,
                                       opts.tie_break == "h", opts.reopen)
    grid = Grid.from_array(occ)
    if cells is None:
        with pytest.raises(PlanningError):
            plan_path(grid, start, goal, algorithm=algorithm, **options)
        return
    r = plan_path(grid, start, goal, algorithm=algorithm, **options)
    assert r.cells.tolist() == [list(c) for c in cells]
    assert r.expanded == expanded


# --- behaviour of the tie-breaking and the result fields -----------------------------------------
def test_tie_break_on_h_walks_straight_to_the_goal():
    grid = Grid.from_array(np.zeros((40, 40), bool))
    # every cell of the parallelogram between the two optimal extremes has the same f
    r = plan_path(grid, (0, 0), (39, 12), algorithm="optimal")
    assert r.expanded == 40  # one per column: every tie goes to the smaller h
    assert r.cost == pytest.approx(27 + 12 * math.sqrt(2))
    fifo = plan_path(grid, (0, 0), (39, 12), algorithm="optimal", tie_break="fifo")
    # insertion order expands the whole plateau: 13 rows of 28 cells on some optimal path
    assert fifo.expanded == 13 * 28
    assert fifo.cost == pytest.approx(r.cost)


def test_turns_and_resolution():
    occ = np.ones((5, 5), bool)
    occ[0, :] = False
    occ[:, 4] = False
    grid = Grid.from_array(occ, resolution=0.25)
    r = plan_path(grid, (0, 0), (4, 4), algorithm="optimal", record=True)
    assert r.turns == 1 and r.cost == 8.0 and r.length_m == 2.0
    assert r.visited.shape == (5, 5) and r.visited[4, 4] == 2 and r.visited[2, 2] == 0


def test_large_grid_keys_stay_exact():
    """On a 4000 x 3000 grid f needs 45 of the heap key's 63 bits and h is tie-broken at 1/32
    cell: lengths stay exact, the straight walk is kept, and a detour through the one gap of a
    wall (whose far side the heuristic cannot see) is found at its exact length."""
    assert _key_layout(4000, 3000, 1.0) == (18, 32.0)  # h keeps 18 bits, at 1/32 cell
    occ = np.zeros((3000, 4000), bool)
    occ[:2990, 2000] = True  # a wall with a 10-cell gap at the bottom
    grid = Grid.from_array(occ)
    straight = plan_path(grid, (0, 0), (1999, 2999), algorithm="optimal")
    assert straight.cost == pytest.approx(1000 + 1999 * math.sqrt(2), abs=1e-9)
    assert straight.expanded == 3000  # one per row: every f tie went to the smaller h
    detour = plan_path(grid, (1990, 0), (2010, 0), algorithm="optimal")
    down = plan_path(grid, (1990, 0), (1999, 2990), algorithm="optimal").cost
    assert detour.cost == pytest.approx(2 * down + 2, abs=1e-6)  # down to the gap, across, up
    improved = plan_path(grid, (1990, 0), (2010, 0), algorithm="improved")
    assert detour.cost <= improved.cost <= 1.5 * detour.cost + 1e-9


def test_improved_expands_less_than_traditional_on_open_map(movingai):
    grid = load_map(movingai / "random512-10-0.map")
    problems = load_scen(movingai / "random512-10-0.map.scen")[-10:]
    for p in problems:
        imp = plan_path(grid, p.start, p.goal, algorithm="improved")
        trad = plan_path(grid, p.start, p.goal, algorithm="traditional")
        assert imp.expanded < 0.4 * trad.expanded
        assert imp.cost <= 1.5 * p.optimal


# --- errors --------------------------------------------------------------------------------------
def test_bad_requests_raise_planning_error():
    occ = np.zeros((4, 6), bool)
    occ[:, 3] = True
    grid = Grid.from_array(occ)
    with pytest.raises(PlanningError, match=r"start \(6, 0\) is outside the 6 x 4 grid"):
        plan_path(grid, (6, 0), (0, 0))
    with pytest.raises(PlanningError, match=r"goal \(3, 1\) is on a blocked cell"):
        plan_path(grid, (0, 0), (3, 1))
    with pytest.raises(PlanningError, match=r"no path from start \(0, 0\) to goal \(5, 3\)"):
        plan_path(grid, (0, 0), (5, 3))
    with pytest.raises(PlanningError, match="start must be a cell"):
        plan_path(grid, "here", (0, 0))
    with pytest.raises(ConfigError, match="algorithm must be one of"):
        plan_path(grid, (0, 0), (1, 1), algorithm="fastest")
    with pytest.raises(ConfigError, match="unknown search option"):
        plan_path(grid, (0, 0), (1, 1), speed=3)
    with pytest.raises(ConfigError, match="weight_max"):
        plan_path(grid, (0, 0), (1, 1), weight_max=0.5)
    with pytest.raises(ConfigError, match="weight_max must be a number from 1 to 100"):
        plan_path(grid, (0, 0), (1, 1), weight_max=1e9)
    assert plan_path(grid, (1, 1), (1, 1)).cells.tolist() == [[1, 1]]


# --- the same source without the JIT -------------------------------------------------------------
NOJIT = """
import json, numpy as np
from planner import Grid, plan_path
rng = np.random.default_rng(5)
occ = rng.random((24, 30)) < 0.25
occ[0, 0] = occ[23, 29] = False
out = {}
for alg in ("traditional", "improved", "optimal"):
    try:
        r = plan_path(Grid.from_array(occ), (0, 0), (29, 23), algorithm=alg)
        out[alg] = [r.cells.tolist(), r.cost, r.expanded]
    except Exception as exc:
        out[alg] = str(exc)
import numba
print(json.dumps({"jit": not numba.config.DISABLE_JIT, "out": out}))
"""


def test_kernel_runs_without_jit_and_agrees():
    def run(disable: bool):
        env = {**os.environ, "NUMBA_DISABLE_JIT": "1" if disable else "0"}
        done = subprocess.run([sys.executable, "-c", NOJIT], env=env, capture_output=True, text=True, check=True, timeout=300)
        return json.loads(done.stdout)

    plain, jitted = run(True), run(False)
    assert plain["jit"] is False and jitted["jit"] is True
    assert plain["out"] == jitted["out"]
    assert isinstance(plain["out"]["optimal"], list)


def test_workspaces_handed_over_to_a_blocked_grid_search_as_fresh_ones():
    """``hand_over``: the workspaces of a grid moved to the same map with a wall drawn across
    its path (and a blocked cell freed) find what a search on a grid of their own finds, and
    the first grid keeps none."""
    from planner.search import hand_over

    rng = np.random.default_rng(7)
    occ = rng.random((60, 80)) < 0.15
    occ[30, 5] = occ[30, 75] = False
    old = Grid.from_array(occ)
    before = plan_path(old, (5, 30), (75, 30), "optimal")
    wall = occ.copy()
    wall[10:55, 40] = True
    wall[np.nonzero(occ)[0][0], np.nonzero(occ)[1][0]] = False
    new = Grid.from_array(wall)
    pooled = list(old.derived("search workspaces", list))
    assert pooled
    hand_over(old, new)
    assert old.derived("search workspaces", list) == [] and new.derived("search workspaces", list) == pooled
    fresh = Grid.from_array(wall.copy())
    for algorithm in ("optimal", "improved", "traditional"):
        got, want = plan_path(new, (5, 30), (75, 30), algorithm), plan_path(fresh, (5, 30), (75, 30), algorithm)
        assert np.array_equal(got.cells, want.cells) and got.expanded == want.expanded and got.cost == want.cost
    assert not np.array_equal(plan_path(new, (5, 30), (75, 30), "optimal").cells, before.cells)  # (round the wall)
    assert np.array_equal(new.derived("padded free", lambda: None), np.pad(~wall, 1).astype(np.uint8).ravel())
