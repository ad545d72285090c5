"""Ordering inspection points: travel-time matrices, exact DP, OR-Tools routing for the rest.

Costs are mission time, not distance: the time to drive a shortest path of length d rest to
rest under (vmax, amax, bmax), plus the dwell at the point driven to. Up to ``EXACT_MAX`` points
per robot the order is exact (Held-Karp dynamic programming); above that, or to split points
between robots, OR-Tools routing: a path-cheapest-arc first solution improved by local search.
The default local search is greedy descent, which stops by itself at a local optimum, so the
order is the same on every run and machine (audits re-plan and compare). ``search="guided"``
runs guided local search until the time limit instead: sometimes better, never reproducible.
On the 200-point benchmark site descent took 0.3 s and matched 120 s of guided search.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from planner import PlanningError
from planner.timing import rest_to_rest_s

EXACT_MAX = 12
_MS = 1000.0  # OR-Tools works in integers: milliseconds


def time_matrix(dist_m: np.ndarray, dwell_s: np.ndarray, vmax: float, amax: float, bmax: float) -> np.ndarray:
    """T[i, j] = rest_to_rest_s(dist_m[i, j]) + dwell_s[j]; T[i, i] = 0. Shape (n, n), seconds."""
    t = rest_to_rest_s(dist_m, vmax, amax, bmax) + np.asarray(dwell_s, dtype=float)[None, :]
    np.fill_diagonal(t, 0.0)
    return t


@dataclass(frozen=True)
class Tour:
    """Visiting order of one robot: indices into its points, the cost in seconds (travel and
    dwell; the return leg included when closed), and how it was found."""

    sequence: tuple[int, ...]
    cost_s: float
    method: str  # "exact", "ortools" or "trivial"


def tour_cost(T: np.ndarray, sequence: Sequence[int], closed: bool) -> float:
    """Cost of visiting ``sequence`` (indices 1..n of T; 0 is the start) from the start."""
    nodes = [0, *[i + 1 for i in sequence]] + ([0] if closed else [])
    return float(sum(T[a, b] for a, b in zip(nodes[:-1], nodes[1:])))


@njit(cache=True)
def _held_karp(T, closed):
    """Exact order. T: Shape (n + 1, n + 1), node 0 is the start. Returns the points 1..n in
    order (as 0-based point indices) and the cost. Ties go to the smaller index (deterministic)."""
    n = T.shape[0] - 1
    full = (1 << n) - 1
    dp = np.full((1 << n, n), np.inf)
    parent = np.full((1 << n, n), -1, dtype=np.int64)
    for j in range(n):
        dp[1 << j, j] = T[0, j + 1]
    for mask in range(1, full + 1):
        for j in range(n):
            if not (mask >> j) & 1:
                continue
            cur = dp[mask, j]
            if cur == np.inf:
                continue
            for k in range(n):
                if (mask >> k) & 1:
                    continue
                nm = mask | (1 << k)
                c = cur + T[j + 1, k + 1]
                if c < dp[nm, k]:
                    dp[nm, k] = c
                    parent[nm, k] = j
    best = np.inf
    last = -1
    for j in range(n):
        c = dp[full, j] + (T[j + 1, 0] if closed else 0.0)
        if c < best:
            best = c
            last = j
    seq = np.empty(n, dtype=np.int64)
    mask = full
    j = last
    for pos in range(n - 1, -1, -1):
        seq[pos] = j
        pj = parent[mask, j]
        mask &= ~(1 << j)
        j = pj
    return seq, best


def exact_order(T: np.ndarray, closed: bool) -> Tour:
    """Held-Karp over T (node 0 = start). Raises PlanningError above EXACT_MAX points."""
    n = T.shape[0] - 1
    if n == 0:
        return Tour((), 0.0, "trivial")
    if n > EXACT_MAX:
        raise PlanningError(f"exact ordering is for at most {EXACT_MAX} points, got {n}")
    if not np.all(np.isfinite(T)):
        raise PlanningError("exact ordering: some points cannot be reached from each other")
    seq, cost = _held_karp(np.ascontiguousarray(T, dtype=np.float64), closed)
    return Tour(tuple(int(i) for i in seq), float(cost), "exact")


def brute_force_order(T: np.ndarray, closed: bool) -> Tour:
    """Every permutation (for tests and small checks only)."""
    n = T.shape[0] - 1
    best, best_seq = math.inf, ()
    for perm in itertools.permutations(range(n)):
        c = tour_cost(T, perm, closed)
        if c < best - 1e-12:
            best, best_seq = c, perm
    return Tour(tuple(best_seq), best, "brute force")


@dataclass(frozen=True)
class Routing:
    """What OR-Tools decided: one Tour per robot, and the points (indices) no robot can serve
    within the time windows and mission limits."""

    orders: tuple[Tour, ...]
    unserved: tuple[int, ...] = ()


def ortools_routes(
    matrices: Sequence[np.ndarray],
    closed: Sequence[bool],
    allowed: Sequence[Sequence[int]] | None = None,
    search: str = "descent",
    time_limit_s: float = 10.0,
    span_weight: float = 1.0,
    first_solution: str = "PATH_CHEAPEST_ARC",
    windows: Sequence[tuple[float, float] | None] | None = None,
    max_duration_s: Sequence[float | None] | None = None,
    dwell_s: Sequence[float] | None = None,
    solutions: int | None = None,
) -> Routing:
    """Split n points between V robots and order them, with OR-Tools routing.

    matrices[v]: Shape (n + 1, n + 1) seconds for robot v, node 0 its start, nodes 1..n the
    points (the same points for every robot; T[i, j] includes the dwell at j). closed[v]: return
    to the start. allowed[p]: the robots that may visit point p (default all). windows[p]:
    (from, to) seconds after the start within which the inspection at p must begin, or None; a
    robot that would arrive early waits before leaving the stop before; dwell_s[p], the dwell
    folded into T, is then needed. max_duration_s[v]: the
    longest mission robot v may drive (battery), or None. The objective is the sum of the
    robots' times plus span_weight x the longest one (makespan). With windows or limits, a point
    that fits nowhere is dropped at a penalty larger than any route and returned in
    ``unserved``; without them every point is served or PlanningError is raised. search:
    "descent" (deterministic; time_limit_s is only a safety net) or "guided" (guided local
    search: for ``solutions`` solutions when given, deterministic, time_limit_s then only a
    safety net; else for time_limit_s, not reproducible).
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    if search not in ("descent", "guided"):
        raise PlanningError(f"order search must be 'descent' or 'guided', got {search!r}")
    n_vehicles, n = len(matrices), matrices[0].shape[0] - 1
    manager, routing = _routing_model(matrices, closed, allowed, span_weight, windows, max_duration_s, dwell_s)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = getattr(routing_enums_pb2.FirstSolutionStrategy, first_solution)
    meta = "GREEDY_DESCENT" if search == "descent" else "GUIDED_LOCAL_SEARCH"
    params.local_search_metaheuristic = getattr(routing_enums_pb2.LocalSearchMetaheuristic, meta)
    params.time_limit.FromMilliseconds(int(time_limit_s * 1000))
    if search == "guided" and solutions:
        params.solution_limit = int(solutions)
    solution = routing.SolveWithParameters(params)
    if solution is None:
        raise PlanningError("the ordering solver found no solution (are all points reachable by an allowed robot?)")
    method = f"ortools-{search}" + (f"-{solutions}" if search == "guided" and solutions else "")
    status = routing.status()
    if (search == "descent" and status == routing_enums_pb2.RoutingSearchStatus.ROUTING_PARTIAL_SUCCESS_LOCAL_OPTIMUM_NOT_REACHED) or (
            search == "guided" and solutions and status == routing_enums_pb2.RoutingSearchStatus.ROUTING_FAIL_TIMEOUT):
        method += " (stopped by the time limit: not reproducible; raise planner.order_time_limit_s)"
    orders, served = [], set()
    for v in range(n_vehicles):
        i = routing.Start(v)
        seq = []
        while not routing.IsEnd(i):
            node = manager.IndexToNode(i)
            if node < n:
                seq.append(node)
            i = solution.Value(routing.NextVar(i))
        served |= set(seq)
        seq = tuple(seq)
        orders.append(Tour(seq, tour_cost(matrices[v], seq, closed[v]), method))
    return Routing(tuple(orders), tuple(p for p in range(n) if p not in served))


def _routing_model(matrices, closed, allowed, span_weight, windows, max_duration_s, dwell_s):
    """The OR-Tools routing model of ``ortools_routes``: (index manager, model)."""
    from ortools.constraint_solver import pywrapcp

    n_vehicles = len(matrices)
    n = matrices[0].shape[0] - 1
    windows = list(windows) if windows is not None else [None] * n
    max_duration_s = list(max_duration_s) if max_duration_s is not None else [None] * n_vehicles
    constrained = any(w is not None for w in windows) or any(m is not None for m in max_duration_s)
    if any(w is not None for w in windows) and dwell_s is None:
        raise PlanningError("time windows need the points' dwell times (dwell_s)")
    # nodes: 0..n-1 the points, n + v the start of robot v, then one free end per open route
    starts = [n + v for v in range(n_vehicles)]
    ends, size = [], n + n_vehicles
    for v in range(n_vehicles):
        if closed[v]:
            ends.append(starts[v])
        else:
            ends.append(size)
            size += 1
    manager = pywrapcp.RoutingIndexManager(size, n_vehicles, starts, ends)
    routing = pywrapcp.RoutingModel(manager)
    big = int(1e12)
    transits = []
    for v, T in enumerate(matrices):
        M = np.full((size, size), big, dtype=np.int64)
        finite = np.where(np.isfinite(T), np.rint(T * _MS), big).astype(np.int64)
        pts = np.arange(n)
        M[np.ix_(pts, pts)] = finite[1:, 1:]
        M[starts[v], :n] = finite[0, 1:]  # start -> point
        M[:n, starts[v]] = finite[1:, 0]  # point -> start: the return leg of a closed route
        M[:, ends[v]] = 0 if not closed[v] else M[:, ends[v]]  # anything -> a free open end
        M[starts[v], ends[v]] = 0
        transits.append(routing.RegisterTransitMatrix(M.tolist()))
        routing.SetArcCostEvaluatorOfVehicle(transits[-1], v)
    if n_vehicles > 1 or constrained:  # one robot without limits needs no dimension (it slows the search 40x)
        # cumul at a point = when its inspection ends (T includes the dwell); slack = waiting
        waiting = big if any(w is not None for w in windows) else 0
        routing.AddDimensionWithVehicleTransits(transits, waiting, big, True, "time")
        dim = routing.GetDimensionOrDie("time")
        for v in range(n_vehicles):  # every robot leaves at the dispatch: a wait for a window counts in its span
            dim.CumulVar(routing.Start(v)).SetRange(0, 0)
        if n_vehicles > 1:
            dim.SetGlobalSpanCostCoefficient(int(span_weight))
        for p, w in enumerate(windows):
            if w is not None:
                dwell = int(np.rint(dwell_s[p] * _MS))
                dim.CumulVar(manager.NodeToIndex(p)).SetRange(int(np.rint(w[0] * _MS)) + dwell, int(np.rint(w[1] * _MS)) + dwell)
        for v, m in enumerate(max_duration_s):
            if m is not None:
                dim.SetSpanUpperBoundForVehicle(int(np.floor(m * _MS)), v)
    if allowed is not None:
        for p, robots in enumerate(allowed):
            for v in set(range(n_vehicles)) - set(robots):  # (SetAllowedVehiclesForIndex's Span binding is broken in 9.15)
                routing.VehicleVar(manager.NodeToIndex(p)).RemoveValue(v)
    if constrained:
        penalty = big // 100  # larger than any sum of route times, so a point is dropped only when it must be
        for p in range(n):
            routing.AddDisjunction([manager.NodeToIndex(p)], penalty)
    return manager, routing


def _sub(T: np.ndarray, sequence: Sequence[int]) -> np.ndarray:
    """T restricted to the start and the points of ``sequence``, in that order."""
    keep = [0, *[i + 1 for i in sequence]]
    return T[np.ix_(keep, keep)]


def order_points(T: np.ndarray, closed: bool, search: str = "descent", time_limit_s: float = 10.0, solutions: int | None = None) -> Tour:
    """One robot: exact up to EXACT_MAX points, OR-Tools above."""
    n = T.shape[0] - 1
    if n <= EXACT_MAX:
        return exact_order(T, closed)
    return ortools_routes([T], [closed], search=search, time_limit_s=time_limit_s, solutions=solutions).orders[0]


def refine(T: np.ndarray, order: Tour, closed: bool, search: str = "descent", time_limit_s: float = 10.0, solutions: int | None = None) -> Tour:
    """Re-order one robot's share on its own (exact up to EXACT_MAX points, a one-robot OR-Tools
    search above, which needs no makespan dimension and so runs fast); keep the better order."""
    if len(order.sequence) < 2:
        return order
    alone = order_points(_sub(T, order.sequence), closed, search=search, time_limit_s=time_limit_s, solutions=solutions)
    if alone.cost_s < order.cost_s - 1e-9:
        return Tour(tuple(order.sequence[i] for i in alone.sequence), alone.cost_s, f"{order.method}+{alone.method.removeprefix('ortools-')}")
    return order


def held_karp(d, upper: float, rounds: int = 300) -> float:
    """The Held-Karp bound of the shortest closed tour through every node of the symmetric
    metric ``d`` (node 0 the special node of the 1-trees): max over the node weights tried
    of the cheapest 1-tree less twice their sum, by subgradient steps (Held and Karp 1971);
    ``upper``: the length of some tour (the steps' scale). How far a plan is from the best
    possible (``tools/bench_scale.py``); tested against exhaustive tours."""
    from scipy.sparse.csgraph import minimum_spanning_tree

    n = len(d)
    pi = np.zeros(n)
    best, lam = 0.0, 2.0
    since = 0
    for _ in range(rounds):
        w = d + pi[:, None] + pi[None, :]
        np.fill_diagonal(w, 0.0)
        sub = w[1:, 1:]
        # scipy takes a zero for no edge, and penalised weights may be zero or negative: every
        # spanning tree has the same number of edges, so the weights are shifted to be at least
        # 1 (the same tree is the least), and the tree is weighed on the weights themselves
        shifted = sub - float(np.min(sub + np.diag(np.full(len(sub), np.inf)))) + 1.0
        np.fill_diagonal(shifted, 0.0)
        tree = minimum_spanning_tree(shifted).tocoo()
        deg = np.zeros(n)
        np.add.at(deg, tree.row + 1, 1)
        np.add.at(deg, tree.col + 1, 1)
        two = np.argsort(w[0, 1:])[:2] + 1
        deg[0] = 2
        deg[two] += 1
        value = float(sub[tree.row, tree.col].sum() + w[0, two].sum() - 2 * pi.sum())
        if value > best + 1e-9:
            best, since = value, 0
        else:
            since += 1
            if since >= 10:
                lam, since = lam / 2, 0
        g = deg - 2
        if not g.any() or lam < 1e-4:
            break
        pi += lam * max(upper - value, 1e-9) / float(g @ g) * g
    return best
