"""The fleet split by PyVRP (iterated local search): points to robots and their order, for the least makespan.

The same model as ``mission.planning.ordering.ortools_routes`` (and the same ``Routing`` out): one
travel-time matrix per robot (a PyVRP profile each: robots differ in speed and radius), each
robot's own start depot (and return, or an open end), every robot leaving at the dispatch
(PyVRP would otherwise start a route late and so hide a wait for a window from its duration),
time windows on the inspection's begin, ``max_mission_s`` as the robot's shift duration,
point-robot restrictions (the edges into a point its robot may not serve cost more than any
mission), and optional points at a prize larger than any route when there are windows or
limits (a point left out is reported by the caller with its reason). PyVRP minimises the total
time; the makespan (the last robot back) is found by bisection on a common shift duration:
from above, the split found at a first guess, an even share of the total time and a tenth
more (over that guess or not: its own makespan bounds); from below, that share less 3 % (or,
from a split known to be close, within NEAR below it). The share is SHARE_OVER_WORK times the
work bound (``work_bound_ms``); with windows or limits (points may be left out) it is that of
the least total time, searched first (and so with fewer than QUICK_FROM robots). Each probe
starts from the best split so far; from QUICK_FROM robots it stops at its first split within
its bound, the best split gets the whole budget once more at its own makespan, and then ``shorten_longest`` moves points off the longest route while that shortens
it. Deterministic: a fixed seed and fixed iteration budgets, never a clock, so an audit
re-plans the same order on any machine.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from planner import PlanningError
from planner.parallel import threads

_MS = 1000  # PyVRP works in integers: milliseconds
# from a split known to be close (the previous round's), the least makespan is sought within
# NEAR below it, in NEAR_BISECTIONS solves (measured: as short as 5 solves from 10 %, in 80 % of
# the time; BENCHMARKS.md)
NEAR, NEAR_BISECTIONS = 0.04, 3
# an even share of the least total time over the work bound (``work_bound_ms``): measured 1.09-1.11
# on the scale bench's sites (200 points, 3 and 10 robots; 800, 10): a first guess without the
# solve for the least total time (a third of the first search's time at 800 points)
SHARE_OVER_WORK = 1.1
# from this many robots, with every point required: the first guess from the work bound, probes
# that stop at their first split within the bound, the last split polished, the longest route
# shortened by moves. Fewer robots keep the search before (measured on the 200-point bench with
# 3 robots: as fast, its makespan 0.4-1.2 % shorter; with 5 and 10, the new one shorter and
# faster; BENCHMARKS.md)
QUICK_FROM = 5


def _data(matrices, closed, allowed, windows, max_duration_s, dwell_s, bound_ms: int | None):
    import pyvrp

    n_vehicles, n = len(matrices), matrices[0].shape[0] - 1
    constrained = any(w is not None for w in windows) or any(m is not None for m in max_duration_s)
    open_ends = [v for v in range(n_vehicles) if not closed[v]]
    size = n_vehicles + n + len(open_ends)
    locations = [pyvrp.Location(0, 0) for _ in range(size)]
    depots = [pyvrp.Depot(v) for v in range(n_vehicles)] + [pyvrp.Depot(n_vehicles + n + k) for k in range(len(open_ends))]
    dwell = np.rint(np.asarray(dwell_s, dtype=float) * _MS).astype(np.int64)
    # an edge that must not be used costs more than any mission, a point left out more than any
    # route: scaled to the data (PyVRP's penalties struggle with numbers far apart)
    longest = max(float(np.max(T[np.isfinite(T)])) for T in matrices) * _MS
    prize = int(longest * (n + 2))
    big = 10 * prize
    clients = []
    for p in range(n):
        w = windows[p]
        tw = {} if w is None else {"tw_early": int(np.rint(w[0] * _MS)), "tw_late": int(np.rint(w[1] * _MS))}
        clients.append(pyvrp.Client(n_vehicles + p, service_duration=int(dwell[p]), required=not constrained,
                                    prize=prize if constrained else 0, **tw))
    durations, vehicle_types = [], []
    pts = np.arange(n_vehicles, n_vehicles + n)
    for v, T in enumerate(matrices):
        ms = np.where(np.isfinite(T), np.rint(np.asarray(T, dtype=float) * _MS), big).astype(np.int64)
        D = np.full((size, size), big, dtype=np.int64)
        np.fill_diagonal(D, 0)
        drive = np.maximum(ms[:, 1:] - dwell[None, :], 0)  # the service (dwell) is PyVRP's own
        D[np.ix_(pts, pts)] = drive[1:, :]
        D[v, pts] = drive[0, :]
        D[pts, v] = ms[1:, 0]
        if not closed[v]:
            end = n_vehicles + n + open_ends.index(v)
            D[pts, end] = 0
            D[v, end] = 0
        if allowed is not None:
            barred = [n_vehicles + p for p in range(n) if v not in allowed[p]]
            D[barred, :] = big
            D[:, barred] = big
        np.fill_diagonal(D, 0)
        durations.append(D)
        limit = [x for x in (bound_ms, None if max_duration_s[v] is None else int(np.floor(max_duration_s[v] * _MS))) if x is not None]
        end_depot = v if closed[v] else n_vehicles + open_ends.index(v)
        vehicle_types.append(pyvrp.VehicleType(1, start_depot=v, end_depot=end_depot, profile=v, unit_distance_cost=0,
                                               unit_duration_cost=1, shift_duration=min(limit) if limit else np.iinfo(np.int64).max,
                                               start_late=0))  # (every robot leaves at the dispatch: a wait for a window counts)
    zeros = [np.zeros((size, size), dtype=np.int64) for _ in matrices]
    return pyvrp.ProblemData(locations, clients, depots, vehicle_types, zeros, durations)


def _solution(data, seqs):
    """The PyVRP solution of each robot's points in order."""
    import pyvrp

    return pyvrp.Solution(data, [pyvrp.Route(data, list(s), v) for v, s in enumerate(seqs) if s])


def _routes(solution, n_vehicles: int) -> tuple[list[tuple[int, ...]], list[int]]:
    """Each robot's points (0-based) in order, and each robot's route duration (ms)."""
    seqs, spans = [()] * n_vehicles, [0] * n_vehicles
    for route in solution.routes():
        v = route.vehicle_type()
        seqs[v] = tuple(a.idx for a in route if a.is_client())
        spans[v] = route.duration()
    return list(seqs), spans


def pyvrp_plain(matrices: Sequence[np.ndarray], closed: Sequence[bool], dwell_s: Sequence[float], seconds: float, seed: int = 1):
    """PyVRP's own objective, the least total time, searched for ``seconds`` of wall time on the
    same model as ``pyvrp_routes`` (no windows or limits): a peer to measure the fleet split
    against (``tools/bench_scale.py --peers``), never used to plan (a clock is not reproducible)."""
    import pyvrp
    from pyvrp.stop import MaxRuntime

    from mission.planning.ordering import Routing, Tour, tour_cost

    n_vehicles, n = len(matrices), matrices[0].shape[0] - 1
    data = _data(matrices, closed, None, [None] * n, [None] * n_vehicles, list(dwell_s), None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        best = pyvrp.solve(data, stop=MaxRuntime(seconds), seed=seed, display=False, collect_stats=False).best
    seqs, _spans = _routes(best, n_vehicles)
    return Routing(tuple(Tour(tuple(q), tour_cost(matrices[v], q, closed[v]), f"pyvrp-plain-{seconds:g}s") for v, q in enumerate(seqs)),
                   tuple(p for p in range(n) if p not in {x for q in seqs for x in q}))


def pyvrp_routes(matrices: Sequence[np.ndarray], closed: Sequence[bool], allowed=None, windows=None, max_duration_s=None,
                 dwell_s=None, iterations: int = 200, seed: int = 1, bisections: int = 5, initial: Sequence[Sequence[int]] | None = None,
                 neighbours: int = 20):
    """Split n points between V robots and order them for the least makespan (see the module
    docstring); arguments as ``mission.planning.ordering.ortools_routes``. ``initial``: each robot's
    points of a split known to be close (the previous round's, on nearly the same matrices):
    the search starts from it (and bisects at most NEAR_BISECTIONS times, within NEAR below).
    Every solve after the first starts from the best split so far (a warm start: measured,
    BENCHMARKS.md, it reaches a better makespan in fewer iterations than solving each bound
    afresh). Without windows and max_mission_s the split is then shortened by
    ``shorten_longest``. ``neighbours``: PyVRP's granular neighbourhood (20: as good as its default 50 on
    the 200-point bench, in half the time). Returns a ``Routing``."""
    import pyvrp
    from pyvrp.stop import FirstFeasible, MaxIterations, MultipleCriteria

    n_vehicles, n = len(matrices), matrices[0].shape[0] - 1
    windows = list(windows) if windows is not None else [None] * n
    max_duration_s = list(max_duration_s) if max_duration_s is not None else [None] * n_vehicles
    dwell_s = list(dwell_s) if dwell_s is not None else [0.0] * n

    params = pyvrp.SolveParams(neighbourhood=pyvrp.search.NeighbourhoodParams(num_neighbours=neighbours))

    constrained = any(w is not None for w in windows) or any(m is not None for m in max_duration_s)
    quick = not constrained and n_vehicles >= QUICK_FROM
    unbounded = _data(matrices, closed, allowed, windows, max_duration_s, dwell_s, None)  # (built once: a bound is a copy of it, new shifts)

    def bounded(bound_ms):
        if bound_ms is None:
            return unbounded
        return unbounded.replace(vehicle_types=[vt.replace(shift_duration=min(bound_ms, vt.shift_duration)) for vt in unbounded.vehicle_types()])

    def span_ms(seqs) -> int:  # (in PyVRP's own integers, so that split is within the bound)
        return max(route.duration() for route in _solution(unbounded, seqs).routes())

    def solve(bound_ms, start, settle=False):
        """(points served, makespan ms, each robot's points) of the best split found within
        bound_ms, or None if none was. ``settle``: a split over the bound is taken too if it
        keeps every other rule (its own makespan is then a bound that holds)."""
        data = bounded(bound_ms)
        init = None if start is None else _solution(data, start)
        # a probe (its start over the bound) ends at its first split within the bound: that
        # answers the bisection's question, and the last split is polished once (measured:
        # most probes end in 1-5 iterations of 200; BENCHMARKS.md). Not with optional points:
        # a split that leaves some out may be the first within the bound
        probe = quick and init is not None and not init.is_feasible()
        stop = MultipleCriteria([MaxIterations(iterations), FirstFeasible()]) if probe else MaxIterations(iterations)
        result = pyvrp.solve(data, stop=stop, seed=seed, display=False, collect_stats=False,
                             initial_solution=init, params=params)
        best = result.best
        seqs, spans = _routes(best, n_vehicles)
        if not best.is_feasible() and not (settle and _solution(unbounded, seqs).is_feasible()):
            return None
        if any(allowed is not None and v not in allowed[p] for v, s in enumerate(seqs) for p in s):
            return None
        return sum(len(s) for s in seqs), max(spans), seqs

    shorten = None if not quick else (lambda seqs: shorten_longest(matrices, closed, seqs, allowed))
    pool = threads()
    ahead: dict = {}  # (bound, start) -> the solve started ahead, on another core

    def solve_at(bound_ms, start, settle=False):
        """solve(bound_ms, start, settle), or its answer if it was started ahead."""
        key = (bound_ms, None if start is None else tuple(map(tuple, start)))
        job = ahead.pop(key, None) if not settle else None
        return job.result() if job is not None else solve(bound_ms, start, settle)

    def start_ahead(bound_ms, start):
        key = (bound_ms, None if start is None else tuple(map(tuple, start)))
        if pool is not None and key not in ahead:
            ahead[key] = pool.submit(solve, bound_ms, start)

    with warnings.catch_warnings():  # a bound too tight makes its penalties grow: that answer is "infeasible", not a problem
        warnings.simplefilter("ignore")  # (here, not in the solves: the filters are the process's, and solves run in threads)
        try:
            return _bisect(solve_at, start_ahead, span_ms, matrices, closed, initial, bisections, iterations,
                           work_bound_ms(matrices, closed, allowed), shorten, quick)
        finally:
            for job in ahead.values():  # (a guess not taken: started with the step it guessed wrong about, so it ends about as soon)
                job.cancel() or job.exception()


def work_bound_ms(matrices: Sequence[np.ndarray], closed: Sequence[bool], allowed=None) -> int:
    """A lower bound of the makespan (ms) of any split that serves every point:

        max( sum_p min_{v, i != p} T_v[i, p] / V,  max_p min_v (T_v[0, p] + closed_v T_v[p, 0]) )

    every point is entered once, by some robot from somewhere (the cheapest way in, its dwell
    included, T_v[i, p] with node 0 the robot's start), and the robots share that work at best
    evenly; and the point whose visit alone takes longest is visited by someone. ``allowed``:
    the robots that may serve each point (default all)."""
    n_vehicles, n = len(matrices), matrices[0].shape[0] - 1
    if n == 0:
        return 0
    into, alone = np.full(n, np.inf), np.full(n, np.inf)
    for v, T in enumerate(matrices):
        T = np.asarray(T, dtype=float)
        ok = np.array([allowed is None or v in allowed[p] for p in range(n)])
        entry = np.where(np.eye(n + 1, dtype=bool), np.inf, T)[:, 1:].min(axis=0)
        visit = T[0, 1:] + (T[1:, 0] if closed[v] else 0.0)
        into = np.where(ok, np.minimum(into, entry), into)
        alone = np.where(ok, np.minimum(alone, visit), alone)
    if not (np.isfinite(into).all() and np.isfinite(alone).all()):
        return 0
    return max(0, int(np.floor(max(into.sum() / n_vehicles, alone.max()) * _MS)) - n)  # (less the rounding of n edges to ms)


def _bisect(solve_at, start_ahead, span_ms, matrices, closed, initial, bisections: int, iterations: int, floor_ms: int = 0,
            shorten=None, quick: bool = False):
    """The search of the module docstring on ``solve_at(bound_ms, start)``. On two cores each
    step also starts the next one it would take if this one finds the bound too tight (same
    bound rule, same start): half of the steps are taken in the time of one, and every answer
    is the one the steps one after another give."""
    from mission.planning.ordering import Routing, Tour, tour_cost

    n_vehicles, n = len(matrices), matrices[0].shape[0] - 1
    if initial is not None:  # bounded by the split known, searched from it
        initial = [tuple(s) for s in initial]
        best = solve_at(span_ms(initial), initial)
        lo = int(best[1] * (1.0 - NEAR)) if best is not None else 0
        bisections = min(bisections, NEAR_BISECTIONS)
    elif quick:  # every point served: a first guess from the work bound, no solve for the least total time
        share = floor_ms * SHARE_OVER_WORK
        lo = int(share * 0.97)
        best = solve_at(int(share * 1.1), None, True)
    else:  # the least total time, and from it a first guess: an even share of it
        free = solve_at(None, None)
        if free is None:
            raise PlanningError("the fleet search (PyVRP) found no feasible split (are all points reachable by an allowed robot?)")
        share = sum(tour_cost(matrices[v], s, closed[v]) for v, s in enumerate(free[2])) * _MS / n_vehicles
        lo = max(int(share * 0.97), floor_ms)
        # a first guess above the share: a split found there, even one over it, bounds the
        # makespan far below the least total time's (measured: 1624 s against 5559 s, 200
        # points and 10 robots)
        best = solve_at(int(share * 1.1), None, True) if n_vehicles > 1 else free
        if best is None or (best[0], -best[1]) < (free[0], -free[1]):
            best = free
    if best is None:
        best = solve_at(None, initial)
        lo = 0
    if best is None:
        raise PlanningError("the fleet search (PyVRP) found no feasible split (are all points reachable by an allowed robot?)")
    hi = best[1]
    for step in range(bisections):  # the least common shift that still serves as many points
        mid = (lo + hi) // 2
        if mid <= lo:
            break
        if step + 1 < bisections and (mid + hi) // 2 > mid:
            start_ahead((mid + hi) // 2, best[2])  # (the next step if this bound is too tight)
        found = solve_at(mid, best[2])
        if found is not None and found[0] >= best[0] and found[1] <= best[1]:
            best, hi = found, min(found[1], mid)
        else:
            lo = mid
    if quick:  # the whole budget once at the bound found (polishing only a probe's split: 0.3 % longer at 800 points, measured)
        polished = solve_at(hi, best[2])
        if polished is not None and polished[0] >= best[0] and polished[1] <= best[1]:
            best = polished
    if shorten is not None:
        best = (best[0], best[1], shorten(best[2]))
    method = f"pyvrp-{iterations}x{bisections}"
    orders = tuple(Tour(tuple(s), tour_cost(matrices[v], s, closed[v]), method) for v, s in enumerate(best[2]))
    served = {p for s in best[2] for p in s}
    return Routing(orders, tuple(p for p in range(n) if p not in served))


def shorten_longest(matrices: Sequence[np.ndarray], closed: Sequence[bool], seqs: Sequence[Sequence[int]], allowed=None,
                    moves: int | None = None) -> list[tuple[int, ...]]:
    """Move points off the longest route while that shortens it: each move takes one point p
    from the longest route L to the place in another robot's route r where

        max( c(L) - (T_L[a, p] + T_L[p, b] - T_L[a, b]),  c(r) + T_r[x, p] + T_r[p, y] - T_r[x, y] )

    is least (a, b: p's neighbours on L; x, y: the neighbours it lands between; an open route's
    end costs nothing to leave), taken if that is below c(L). The makespan never grows (each
    move lowers the longest route and lands below it); PyVRP minimises the total time under a
    common bound, which leaves the longest route above where a move can take it. Only for
    routes without windows or max_mission_s (a move is checked against neither). ``moves``:
    at most this many (default 4 n). Deterministic: ties go to the lower robot, point, place."""
    n_vehicles, n = len(matrices), matrices[0].shape[0] - 1
    seqs = [list(s) for s in seqs]
    Ts = [np.asarray(T, dtype=float) for T in matrices]

    def cost(v):
        nodes = np.array([0, *[p + 1 for p in seqs[v]]] + ([0] if closed[v] else []))
        return float(Ts[v][nodes[:-1], nodes[1:]].sum())

    costs = [cost(v) for v in range(n_vehicles)]
    for _ in range(4 * n if moves is None else moves):
        L = int(np.argmax(costs))
        if not seqs[L]:
            break
        T = Ts[L]
        nodes = np.array([0, *[p + 1 for p in seqs[L]]] + ([0] if closed[L] else [-1]))
        a, p, b = nodes[:-2], nodes[1:-1], nodes[2:]
        saving = T[a, p] + np.where(b >= 0, T[p, np.maximum(b, 0)] - T[a, np.maximum(b, 0)], 0.0)
        move, best = None, costs[L] - 1e-6
        for r in range(n_vehicles):
            if r == L:
                continue
            R = Ts[r]
            x = np.array([0, *[q + 1 for q in seqs[r]]])
            y = np.array([*[q + 1 for q in seqs[r]]] + ([0] if closed[r] else [-1]))
            # extra[k, j]: the cost of p_k between x_j and y_j on r (y_j < 0: at an open end)
            extra = R[x[None, :], p[:, None]] + np.where(y[None, :] >= 0, R[p[:, None], np.maximum(y, 0)[None, :]]
                                                         - R[x, np.maximum(y, 0)][None, :], 0.0)
            worst = np.maximum((costs[L] - saving)[:, None], costs[r] + extra)
            worst[np.isnan(worst)] = np.inf  # (an unreachable pair: never a move)
            if allowed is not None:
                barred = np.array([r not in allowed[q - 1] for q in p])
                worst[barred, :] = np.inf
            k, j = np.unravel_index(int(np.argmin(worst)), worst.shape)
            if worst[k, j] < best:
                move, best = (r, int(k), int(j)), float(worst[k, j])
        if move is None:
            break
        r, k, j = move
        seqs[r].insert(j, seqs[L].pop(k))
        costs[L], costs[r] = cost(L), cost(r)
    return [tuple(s) for s in seqs]
