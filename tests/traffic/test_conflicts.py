"""mission.traffic.conflicts: space-time conflicts between robots found and resolved by waiting."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.traffic.conflicts import find_conflicts, resolve
from planner import Grid, plan_path
from planner.smooth import planning_grid, smooth_path
from planner.timing import MotionLimits, Stop, time_route, with_wait

GRID = Grid.from_array(np.zeros((200, 200), bool), resolution=0.1)  # an open 20 m x 20 m yard
PLAN = planning_grid(GRID, 0.4)
LIMITS = MotionLimits(1.0, 0.5, 0.8, 0.5, 0.8, radius=0.4)


def timed_route(points, dwell=3.0):
    routes, stops = [], []
    for k, (a, b) in enumerate(zip(points[:-1], points[1:])):
        r = plan_path(PLAN, PLAN.world_to_cell(*a), PLAN.world_to_cell(*b))
        routes.append(smooth_path(r.cells, PLAN, GRID, 0.4, start_xy=a, goal_xy=b))
        stops.append(Stop(f"p{k}", dwell))
    return time_route(routes, stops, LIMITS, dt=0.1)


def sampled_min_distance(a, b):
    ts = np.arange(0.0, max(a.trajectory.t[-1], b.trajectory.t[-1]) + 0.1, 0.1)
    ax, ay = np.interp(ts, a.trajectory.t, a.trajectory.x), np.interp(ts, a.trajectory.t, a.trajectory.y)
    bx, by = np.interp(ts, b.trajectory.t, b.trajectory.x), np.interp(ts, b.trajectory.t, b.trajectory.y)
    return float(np.hypot(ax - bx, ay - by).min())


def test_crossing_robots_conflict_and_one_waits():
    a = timed_route([(2.0, 10.0), (18.0, 10.0)])
    b = timed_route([(10.0, 2.0), (10.0, 18.0)])
    (c,) = find_conflicts([a, b], [0.4, 0.4], 0.5, 0.1)
    assert c.min_distance_m < 0.1 and c.limit_m == pytest.approx(1.3)
    res = resolve([a, b], [0.4, 0.4], 0.5, 0.1)
    assert res.unresolved == () and res.delay_s > 0
    assert [w[0] for w in res.waits] == [1]  # the lower priority robot waits
    assert res.timed[0] is a
    assert sampled_min_distance(*res.timed) >= 1.3 - 1e-9


def test_a_wait_moves_everything_after_it():
    a = timed_route([(2.0, 2.0), (8.0, 2.0), (8.0, 8.0)])
    w = with_wait(a, 0, 4.0)
    s0, s1 = a.stops, w.stops
    assert s1[0].wait_s == pytest.approx(4.0) and s1[0].depart_s == pytest.approx(s0[0].depart_s + 4.0)
    assert s1[0].depart_s == pytest.approx(s1[0].eta_s + s1[0].turn_s + s1[0].dwell_s + s1[0].wait_s)
    assert s1[1].eta_s == pytest.approx(s0[1].eta_s + 4.0) and w.duration_s == pytest.approx(a.duration_s + 4.0)
    t = w.trajectory
    assert np.all(np.diff(t.t) > 0) and len(t.t) == len(a.trajectory.t) + 40
    waiting = (t.t > s0[0].depart_s) & (t.t < s1[0].depart_s)
    assert np.all(t.v[waiting] == 0) and np.ptp(t.x[waiting]) == 0


points = st.tuples(st.floats(2.0, 18.0), st.floats(2.0, 18.0))


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(points, points), min_size=2, max_size=3))
def test_after_resolution_no_sampled_positions_conflict(pairs):
    starts = [p[0] for p in pairs]
    for i in range(len(starts)):  # robots do not start on top of each other
        for j in range(i):
            if np.hypot(starts[i][0] - starts[j][0], starts[i][1] - starts[j][1]) < 1.4:
                return
    routes = [timed_route([a, b]) for a, b in pairs]
    radii = [0.4] * len(routes)
    res = resolve(routes, radii, 0.5, 0.1)
    left = {(c.a, c.b) for c in res.unresolved}
    for i in range(len(routes)):
        for j in range(i + 1, len(routes)):
            if (i, j) in left:
                continue
            assert sampled_min_distance(res.timed[i], res.timed[j]) >= 0.8 + 0.5 - 1e-9
    for c in res.unresolved:  # only what waiting cannot cure, each with its reason
        assert c.reason in ("standing", "parked", "deadlock"), c
        ends = [res.timed[k].trajectory.t[-1] for k in (c.a, c.b)]
        if c.reason == "parked":
            assert c.t1_s >= min(ends) - 1e-9, c
    assert len(res.waits) <= 2 * 6 * len(routes) ** 2  # a deadlock stops the waiting early


def test_a_deadlock_is_reported_not_waited_out():
    # each must pass where the other stands: A goes to a spot beside B's start, B passes A's start
    a = timed_route([(2.0, 2.0), (2.0, 3.0)])
    b = timed_route([(2.0, 4.0), (3.0, 2.0)])
    res = resolve([a, b], [0.4, 0.4], 0.5, 0.1)
    assert res.unresolved and {c.reason for c in res.unresolved} <= {"deadlock", "parked", "standing"}
    assert res.delay_s < 120.0  # it gave up early instead of waiting for ever
