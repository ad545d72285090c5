"""mission.planning.ordering: exact DP against brute force, OR-Tools against the exact optimum,
travel-time costs, determinism, robots restricted to the points they can reach."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission.planning.ordering import (
    EXACT_MAX,
    brute_force_order,
    exact_order,
    order_points,
    ortools_routes,
    time_matrix,
    tour_cost,
)
from planner import PlanningError
from planner.timing import rest_to_rest_s


def random_matrix(rng, n, symmetric=True):
    pts = rng.random((n + 1, 2)) * 100
    T = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    if not symmetric:
        T = T + rng.random(T.shape) * 20
        np.fill_diagonal(T, 0.0)
    return T


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 7), st.booleans(), st.booleans(), st.integers(0, 2**32 - 1))
def test_exact_equals_brute_force(n, closed, symmetric, seed):
    T = random_matrix(np.random.default_rng(seed), n, symmetric)
    exact, brute = exact_order(T, closed), brute_force_order(T, closed)
    assert exact.cost_s == pytest.approx(brute.cost_s, abs=1e-9)
    assert sorted(exact.sequence) == list(range(n))
    assert tour_cost(T, exact.sequence, closed) == pytest.approx(exact.cost_s, abs=1e-9)


def test_exact_is_used_up_to_twelve_points_and_is_deterministic():
    T = random_matrix(np.random.default_rng(4), EXACT_MAX)
    a, b = order_points(T, closed=True), order_points(T, closed=True)
    assert a.method == "exact" and a == b
    with pytest.raises(PlanningError, match="at most 12"):
        exact_order(random_matrix(np.random.default_rng(4), 13), True)


@pytest.mark.parametrize("closed", [True, False])
def test_ortools_reaches_the_exact_optimum_on_small_problems(closed):
    gaps = []
    for seed in range(5):
        T = random_matrix(np.random.default_rng(seed), 10)
        exact = exact_order(T, closed)
        found = ortools_routes([T], [closed]).orders[0]
        assert sorted(found.sequence) == list(range(10))
        assert found.cost_s >= exact.cost_s - 1e-6
        gaps.append(found.cost_s / exact.cost_s - 1)
    assert max(gaps) <= 0.02, gaps


def test_ortools_is_deterministic_and_covers_every_point():
    T = random_matrix(np.random.default_rng(9), 40)
    a = order_points(T, closed=False)
    b = order_points(T, closed=False)
    assert a.method == "ortools-descent" and a.sequence == b.sequence and sorted(a.sequence) == list(range(40))


def test_two_robots_respect_who_may_visit_what():
    rng = np.random.default_rng(2)
    T1, T2 = random_matrix(rng, 12), random_matrix(rng, 12)
    allowed = [[0] if p < 3 else [1] if p < 6 else [0, 1] for p in range(12)]
    o1, o2 = ortools_routes([T1, T2], [True, False], allowed).orders
    assert sorted(o1.sequence + o2.sequence) == list(range(12))
    assert {0, 1, 2} <= set(o1.sequence) and {3, 4, 5} <= set(o2.sequence)


def test_travel_time_counts_limits_and_dwell():
    v, a, b = 1.2, 0.5, 0.8
    long = 100.0
    assert rest_to_rest_s(long, v, a, b) == pytest.approx(long / v + v / (2 * a) + v / (2 * b))
    short = 0.5  # too short to reach vmax: a triangle
    peak = math.sqrt(2 * short * a * b / (a + b))
    assert peak < v and rest_to_rest_s(short, v, a, b) == pytest.approx(peak / a + peak / b)
    D = np.array([[0.0, 10.0, np.inf], [10.0, 0.0, 5.0], [np.inf, 5.0, 0.0]])
    T = time_matrix(D, np.array([0.0, 20.0, 30.0]), v, a, b)
    assert T[0, 1] == pytest.approx(rest_to_rest_s(10.0, v, a, b) + 20.0)
    assert T[1, 0] == pytest.approx(rest_to_rest_s(10.0, v, a, b))
    assert np.isinf(T[0, 2]) and np.all(np.diag(T) == 0)
    # time, not distance: two rest-to-rest hops of 1 m cost more than one of 2 m
    assert 2 * rest_to_rest_s(1.0, v, a, b) > 1.3 * rest_to_rest_s(2.0, v, a, b)


def arrivals(T, sequence, dwell, windows):
    """Inspection start times along ``sequence`` when the robot waits for windows to open."""
    t, node, out = 0.0, 0, []
    for p in sequence:
        t = max(t + T[node, p + 1] - dwell[p], windows[p][0] if windows[p] else 0.0)
        out.append(t)
        t += dwell[p]
        node = p + 1
    return out


def fits(T, sequence, dwell, windows):
    return all(w is None or a <= w[1] + 1e-6 for a, w in zip(arrivals(T, sequence, dwell, windows), [windows[p] for p in sequence]))


@pytest.mark.parametrize("seed", range(4))
def test_time_windows_are_met_and_the_order_is_the_best_that_meets_them(seed):
    rng = np.random.default_rng(seed)
    n = 6
    dwell = rng.integers(5, 20, n).astype(float)
    T = random_matrix(rng, n) + np.r_[0.0, dwell][None, :]
    np.fill_diagonal(T, 0.0)
    free = exact_order(T, closed=False)
    # the point visited last without windows must now be inspected early, the first one late
    windows = [None] * n
    windows[free.sequence[-1]] = (0.0, T[0, free.sequence[-1] + 1] + 30.0)
    windows[free.sequence[0]] = (250.0, 400.0)
    routing = ortools_routes([T], [False], windows=windows, dwell_s=dwell)
    (o,) = routing.orders
    assert routing.unserved == () and sorted(o.sequence) == list(range(n))
    assert fits(T, o.sequence, dwell, windows)
    assert arrivals(T, o.sequence, dwell, windows)[o.sequence.index(free.sequence[0])] >= 250.0
    best = min(tour_cost(T, perm, False) for perm in __import__("itertools").permutations(range(n)) if fits(T, perm, dwell, windows))
    assert o.cost_s == pytest.approx(best, rel=0.02)  # travel cost, the waiting aside


def test_a_window_no_robot_can_meet_is_reported_not_dropped_silently():
    rng = np.random.default_rng(7)
    T = random_matrix(rng, 8)
    windows = [None] * 8
    windows[3] = (0.0, T[0, 4] / 2)  # closes before anyone can get there
    routing = ortools_routes([T, T], [True, True], windows=windows, dwell_s=np.zeros(8))
    assert routing.unserved == (3,)
    assert sorted(routing.orders[0].sequence + routing.orders[1].sequence) == [0, 1, 2, 4, 5, 6, 7]


def test_max_mission_duration_splits_or_drops_points():
    rng = np.random.default_rng(11)
    T = random_matrix(rng, 20)
    one = order_points(T, closed=True)
    limit = 0.75 * one.cost_s
    # one robot cannot do it all within the limit: it drops points, its route stays inside it
    (o,), unserved = (r := ortools_routes([T], [True], max_duration_s=[limit])).orders, r.unserved
    assert unserved and o.cost_s <= limit + 1e-3 and sorted(o.sequence + unserved) == list(range(20))
    # two robots share the points, each inside the limit, nothing dropped
    two = ortools_routes([T, T], [True, True], max_duration_s=[limit, limit])
    assert two.unserved == () and all(x.cost_s <= limit + 1e-3 for x in two.orders)
    assert sorted(two.orders[0].sequence + two.orders[1].sequence) == list(range(20))
