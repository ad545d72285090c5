"""mission.planning.vrp, the fleet split by PyVRP: on small instances the makespan equals the exhaustive
optimum (every split of the points between two robots, every order), with unequal robots,
time windows, who may visit what, max_mission_s, unserved points reported, open routes, and
the same answer on every run."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mission.planning.ordering import tour_cost
from mission.planning.vrp import pyvrp_routes
from tests.instances import matrices


def best_makespan(Ts, closed, allowed=None, fits=lambda v, perm: True):
    """The exhaustive optimum: every assignment of points to robots, every order per robot."""
    n = Ts[0].shape[0] - 1
    best = np.inf
    for owners in itertools.product(range(len(Ts)), repeat=n):
        if allowed is not None and any(v not in allowed[p] for p, v in enumerate(owners)):
            continue
        span = 0.0
        for v, T in enumerate(Ts):
            mine = [p for p in range(n) if owners[p] == v]
            costs = [tour_cost(T, perm, closed[v]) for perm in itertools.permutations(mine) if fits(v, perm)]
            if not costs:
                span = np.inf
                break
            span = max(span, min(costs))
        best = min(best, span)
    return best


def makespan(routing):
    return max(o.cost_s for o in routing.orders)


@pytest.mark.parametrize("seed", range(3))
def test_the_makespan_is_the_exhaustive_optimum_with_unequal_robots(seed):
    rng = np.random.default_rng(seed)
    Ts = matrices(rng, 6)
    r = pyvrp_routes(Ts, [True, True], iterations=200)
    assert sorted(r.orders[0].sequence + r.orders[1].sequence) == list(range(6)) and r.unserved == ()
    assert makespan(r) == pytest.approx(best_makespan(Ts, [True, True]), rel=1e-3)


def test_who_may_visit_what_and_open_routes():
    rng = np.random.default_rng(5)
    Ts = matrices(rng, 6)
    allowed = [[0], [0], [1], [0, 1], [0, 1], [1]]
    r = pyvrp_routes(Ts, [True, False], allowed=allowed, iterations=200)
    for v, o in enumerate(r.orders):
        assert all(v in allowed[p] for p in o.sequence)
    assert makespan(r) == pytest.approx(best_makespan(Ts, [True, False], allowed), rel=1e-3)


def test_time_windows_are_met():
    rng = np.random.default_rng(9)
    dwell = np.full(6, 10.0)
    Ts = matrices(rng, 6, dwell=dwell)
    windows = [None] * 6
    windows[2] = (200.0, 400.0)  # not before 200 s
    windows[4] = (0.0, Ts[0][0, 5] + 5.0)  # robot 0 must go there first (robot 1 is slower)
    r = pyvrp_routes(Ts, [True, True], windows=windows, dwell_s=dwell, iterations=300)
    assert r.unserved == () and 4 in r.orders[0].sequence and r.orders[0].sequence[0] == 4
    for v, o in enumerate(r.orders):  # the inspection at each windowed point begins inside its window
        t, node = 0.0, 0
        for p in o.sequence:
            t = max(t + Ts[v][node, p + 1] - dwell[p], windows[p][0] if windows[p] else 0.0)
            assert windows[p] is None or windows[p][0] - 1e-3 <= t <= windows[p][1] + 1e-3
            t, node = t + dwell[p], p + 1


def test_a_point_out_of_range_is_unserved_and_the_limit_holds():
    rng = np.random.default_rng(3)
    Ts = matrices(rng, 5)
    far = 0
    for T in Ts:  # point 0 far away for both
        T[1, :] += 1000.0
        T[:, 1] += 1000.0
        T[1, 1] = 0.0
    limit = 600.0
    r = pyvrp_routes(Ts, [True, True], max_duration_s=[limit, limit], iterations=200)
    assert r.unserved == (far,)
    assert all(o.cost_s <= limit + 1e-3 for o in r.orders)
    assert sorted(r.orders[0].sequence + r.orders[1].sequence) == [1, 2, 3, 4]


def test_the_same_answer_on_every_run():
    rng = np.random.default_rng(1)
    Ts = matrices(rng, 15)
    a, b = (pyvrp_routes(Ts, [True, True], iterations=100) for _ in range(2))
    assert [o.sequence for o in a.orders] == [o.sequence for o in b.orders]


def test_a_warm_start_is_never_worse_than_the_split_it_starts_from():
    """A later round starts from the previous round's split: the answer is at most as long."""
    rng = np.random.default_rng(4)
    Ts = matrices(rng, 40)
    initial = [tuple(range(0, 40, 2)), tuple(range(1, 40, 2))]  # a poor split, every other point
    start = max(tour_cost(T, seq, True) for T, seq in zip(Ts, initial))
    r = pyvrp_routes(Ts, [True, True], iterations=30, bisections=2, initial=initial)
    assert sorted(r.orders[0].sequence + r.orders[1].sequence) == list(range(40)) and r.unserved == ()
    assert makespan(r) < start
    # from a split already found, it keeps one as short
    again = pyvrp_routes(Ts, [True, True], iterations=30, bisections=2, initial=[o.sequence for o in r.orders])
    assert makespan(again) <= makespan(r) + 1e-3


def _with_waits(T, seq, closed, windows, dwell):
    """A robot's mission time with its waits for windows to open (inf if one closes first)."""
    t, node = 0.0, 0
    for p in seq:
        begin = t + T[node, p + 1] - dwell[p]
        if windows[p] is not None:
            if begin > windows[p][1]:
                return np.inf
            begin = max(begin, windows[p][0])
        t, node = begin + dwell[p], p + 1
    return t + (T[node, 0] if closed and seq else 0.0)


@pytest.mark.parametrize("seed", [11, 12])
def test_with_time_windows_the_makespan_is_the_exhaustive_optimum(seed):
    """Windows that make a robot wait or forbid an order: the makespan, waits included, is the
    best of every split and every order that meets them."""
    rng = np.random.default_rng(seed)
    dwell = np.full(6, 8.0)
    Ts = matrices(rng, 6, dwell=dwell)
    windows = [None] * 6
    windows[1] = (150.0, 260.0)  # not before 150 s: a wait unless visited late
    windows[3] = (0.0, Ts[1][0, 4] + 30.0)  # early, for either robot
    closed = [True, True]
    n = 6
    best = np.inf
    for owners in itertools.product(range(2), repeat=n):
        span = 0.0
        for v, T in enumerate(Ts):
            mine = [p for p in range(n) if owners[p] == v]
            span = max(span, min(_with_waits(T, perm, closed[v], windows, dwell) for perm in itertools.permutations(mine)))
        best = min(best, span)
    r = pyvrp_routes(Ts, closed, windows=windows, dwell_s=dwell, iterations=300)
    assert r.unserved == () and sorted(r.orders[0].sequence + r.orders[1].sequence) == list(range(n))
    ours = max(_with_waits(T, o.sequence, c, windows, dwell) for T, o, c in zip(Ts, r.orders, closed))
    assert np.isfinite(best) and ours == pytest.approx(best, rel=1e-3)
