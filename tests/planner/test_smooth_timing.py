"""planner.smooth and planner.timing: clearance kept, limits respected on the sampled
trajectory, asymmetric limits, narrow passages, the analytic profile, turns and dwells."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import ConfigError, Grid, PlanningError, load_map, plan_path
from planner.smooth import Leg, planning_grid, smooth_path
from planner.timing import MotionLimits, Stop, drive_s, time_leg, time_route
from tests.checks import check_trajectory

LIMITS = MotionLimits(vmax=1.2, amax=0.5, bmax=0.8, alat_max=0.5, yaw_rate_max=0.8, radius=0.4)


def route_on(grid: Grid, a, b, radius: float):
    pg = planning_grid(grid, radius)
    r = plan_path(pg, pg.world_to_cell(*a), pg.world_to_cell(*b), algorithm="improved")
    return smooth_path(r.cells, pg, grid, radius, start_xy=a, goal_xy=b), r


def true_distance(grid: Grid, x, y) -> np.ndarray:
    """Exact distance from points to the nearest blocked cell (a square) or the map edge,
    computed independently of the clearance map."""
    rows, cols = np.nonzero(grid.occ)
    res = grid.resolution
    x0, y0, _ = grid.origin
    lo_x = x0 + cols * res
    lo_y = y0 + (grid.rows - 1 - rows) * res
    out = np.empty(len(x))
    w, h = grid.size_m
    for i, (px, py) in enumerate(zip(x, y)):
        dx = np.maximum(np.maximum(lo_x - px, px - (lo_x + res)), 0.0)
        dy = np.maximum(np.maximum(lo_y - py, py - (lo_y + res)), 0.0)
        d = np.hypot(dx, dy).min() if len(rows) else np.inf
        edge = min(px - x0, x0 + w - px, py - y0, y0 + h - py)
        out[i] = min(d, edge)
    return out


def test_demo_route_respects_every_limit(demo_map):
    grid = load_map(demo_map)
    route, cells = route_on(grid, (4.0, 4.0), (112.0, 74.0), 0.4)
    assert route.turns_before == cells.turns and route.turns_after < route.turns_before / 10
    assert route.rounded + route.kept == route.turns_after
    for leg in route.legs:
        assert leg.clearance.min() >= 0.4
        assert np.all(np.diff(leg.s) > 0)
        # G2: heading and curvature continuous along a leg (no jumps between samples)
        assert np.abs(np.diff(leg.heading)).max() < 0.2
    assert route.length_m <= cells.length_m + 1e-6
    timed = time_route([route], [Stop("goal", dwell_s=5.0, yaw=math.pi / 2)], LIMITS, start_yaw=0.0, dt=0.05)
    check_trajectory(timed, LIMITS)
    assert timed.trajectory.x[-1] == pytest.approx(112.0) and timed.trajectory.y[-1] == pytest.approx(74.0)
    st = timed.stops[0]
    assert st.depart_s == pytest.approx(st.eta_s + st.turn_s + 5.0)
    assert timed.duration_s == pytest.approx(st.depart_s)


def analytic_duration(length, v, a, b):
    if length >= v * v / (2 * a) + v * v / (2 * b):
        return length / v + v / (2 * a) + v / (2 * b)
    peak = math.sqrt(2 * length * a * b / (a + b))
    return peak / a + peak / b


def straight_leg(length: float, ds: float = 0.05, clearance: float = 10.0) -> Leg:
    n = int(round(length / ds)) + 1
    s = np.linspace(0.0, length, n)
    return Leg(s=s, x=s.copy(), y=np.zeros(n), heading=np.zeros(n), kappa=np.zeros(n), clearance=np.full(n, clearance),
               knots=np.array([0.0, length]))


@pytest.mark.parametrize("length", [0.3, 1.5, 4.0, 25.0, 200.0])
def test_straight_leg_matches_the_analytic_profile(length):
    prof = time_leg(straight_leg(length), LIMITS)
    assert prof.duration == pytest.approx(analytic_duration(length, 1.2, 0.5, 0.8), rel=0.01)


@pytest.mark.parametrize("length", [2e-4, 5e-4, 9e-4])
def test_a_leg_shorter_than_a_millimetre_is_no_motion(length):
    """(A robot standing a fraction of a millimetre from the node it is planned from: its
    leg once had one gridpoint and failed the plan.) Timed as no motion, costed as nothing,
    and a route of it and a real leg is timed as the real leg alone."""
    from planner.timing import STILL_M, leg_seconds

    tiny = straight_leg(length, ds=length / 4)
    assert length < STILL_M
    assert time_leg(tiny, LIMITS).duration == 0.0 and drive_s(tiny, LIMITS) == 0.0
    assert leg_seconds(_route_of(tiny), Stop("end"), LIMITS, start_yaw=0.0) == 0.0
    real = straight_leg(4.0)
    both = time_route([_route_of(tiny), _route_of(real)], [Stop("a"), Stop("b")], LIMITS, start_yaw=0.0)
    alone = time_route([_route_of(real)], [Stop("b")], LIMITS, start_yaw=0.0)
    assert both.duration_s == pytest.approx(alone.duration_s, abs=1e-9)
    check_trajectory(both, LIMITS)


@pytest.mark.parametrize("length", [1.2e-3, 3e-3, 0.02, 0.038, 0.05])
@pytest.mark.parametrize("ds", [None, 0.05])
def test_a_leg_of_a_few_millimetres_or_centimetres_is_timed_as_the_analytic_profile(length, ds):
    """(A robot stopped 2 cm from the node a new patrol starts it from: its leg's 40 uniform
    gridpoints were all merged into one and the plan failed with an IndexError, the service
    answering "internal error".) Legs from just over STILL_M to a few cm: TOPP-RA and the
    closed form agree, both near the analytic rest-to-rest time, and the trajectory keeps the
    limits."""
    leg = straight_leg(length, ds=length / 3 if ds is None else min(ds, length))
    analytic = analytic_duration(length, 1.2, 0.5, 0.8)
    prof = time_leg(leg, LIMITS)
    assert prof.duration == pytest.approx(analytic, rel=0.02)
    assert drive_s(leg, LIMITS) == pytest.approx(prof.duration, abs=1e-5)  # (TOPP-RA's solver tolerance)
    timed = time_route([_route_of(leg)], [Stop("b")], LIMITS, start_yaw=0.0, dt=0.01)
    assert timed.trajectory.s[-1] == pytest.approx(length, abs=1e-9)
    check_trajectory(timed, LIMITS)


def test_a_plan_from_a_robot_standing_a_few_centimetres_from_a_point_is_made(tmp_path):
    """A robot cancelled 2 cm from a point, planned again from where it stands (as a new patrol
    after a cancel is): the plan is made, its first leg takes time, and it ends where it must."""
    from mission.planning.plan import plan_site
    from mission.planning.values import Start
    from mission.site.loading import load_site
    from tests.sites import make_site

    site = load_site(make_site(tmp_path, points=4, robots=1))
    point = site.config.inspection[0]
    for off in (0.002, 0.02, 0.045):
        here = Start("dog-1:stopped", 3, (point.pose[0] + off, point.pose[1], point.pose[2]))
        plan = plan_site(site, points=[point.id], robots=["dog-1"], starts={"dog-1": here})
        timed = plan.robots[0].timed
        assert (timed.trajectory.x[0], timed.trajectory.y[0]) == pytest.approx(here.pose[:2], abs=1e-6)
        assert plan.robots[0].point_ids == (point.id,) and timed.stops[0].eta_s > 0.0
        assert (timed.stops[0].x, timed.stops[0].y) == pytest.approx(point.pose[:2], abs=1e-9)


def test_braking_is_shorter_than_speeding_up_when_bmax_exceeds_amax():
    limits = MotionLimits(vmax=1.0, amax=0.4, bmax=1.2, alat_max=0.5, yaw_rate_max=1.0)
    leg = straight_leg(20.0)
    timed = time_route([_route_of(leg)], [Stop("end")], limits, dt=0.01)
    traj = timed.trajectory
    fast = np.nonzero(traj.v >= 0.99)[0]
    accel_dist = traj.s[fast[0]]
    brake_dist = 20.0 - traj.s[fast[-1]]
    # (0.99 vmax)^2 / 2a and / 2b, within one TOPP-RA gridpoint spacing (0.25 m on straight lines)
    v2 = 0.99**2
    assert v2 / (2 * 0.4) - 0.01 <= accel_dist <= v2 / (2 * 0.4) + 0.25
    assert v2 / (2 * 1.2) - 0.01 <= brake_dist <= v2 / (2 * 1.2) + 0.25
    assert brake_dist < 0.6 * accel_dist


def _route_of(*legs):
    from planner.smooth import SmoothRoute

    return SmoothRoute(tuple(legs), np.zeros((2, 2)), 0, 0, 0, len(legs) - 1)


def test_narrow_corridor_lowers_the_speed():
    # 30 m x 6 m at 0.1 m; a wall with a 1.6 m wide, 8 m long corridor in the middle
    occ = np.zeros((60, 300), bool)
    occ[:, 110:190] = True
    occ[22:38, 110:190] = False  # corridor rows 22..37 -> 1.6 m wide
    grid = Grid.from_array(occ, resolution=0.1)
    route, _ = route_on(grid, (2.0, 3.0), (28.0, 3.0), 0.4)
    timed = time_route([route], [Stop("end")], LIMITS, dt=0.05)
    check_trajectory(timed, LIMITS)
    traj = timed.trajectory
    inside = (traj.x > 12.0) & (traj.x < 18.0)
    outside = (traj.x < 8.0) & (traj.x > 4.0)
    # clearance in the corridor is about 0.8 m - 0.07 m: the narrow limit is well below vmax
    assert traj.v[inside].max() < 0.8 * LIMITS.vmax
    assert traj.v[outside].max() == pytest.approx(LIMITS.vmax, rel=0.01)


def test_the_closed_form_drive_time_is_topp_ras(demo_map):
    """What a leg costs the ordering (``drive_s``) is TOPP-RA's duration for it, on real legs
    with corners (lateral limits), narrow passages, a speed zone and asymmetric limits."""
    grid = load_map(demo_map)
    zone = (((20.0, 0.0), (60.0, 0.0), (60.0, 80.0), (20.0, 80.0)), 0.3)
    cases = [LIMITS, MotionLimits(0.9, 0.3, 1.1, 0.3, 1.0, radius=0.35, narrow_clearance_m=1.5),
             MotionLimits(1.5, 0.8, 0.4, 0.6, 0.8, radius=0.4, speed_zones=(zone,))]
    legs = []
    for a, b in [((4.0, 4.0), (112.0, 74.0)), ((37.0, 43.0), (77.0, 51.0)), ((38.6, 15.0), (57.0, 51.0))]:
        route, _ = route_on(grid, a, b, 0.4)
        legs += list(route.legs)
    legs.append(straight_leg(0.05))
    compared = 0
    for limits in cases:
        for leg in legs:
            exact = time_leg(leg, limits).duration
            assert drive_s(leg, limits) == pytest.approx(exact, rel=1e-5)  # (TOPP-RA's solver tolerance)
            compared += 1
    assert compared >= 3 * 4
    # a different answer is told apart: the same leg under a lower bmax takes longer
    slower = MotionLimits(1.2, 0.5, 0.2, 0.5, 0.8, radius=0.4)
    assert drive_s(legs[0], slower) > time_leg(legs[0], LIMITS).duration + 1.0


def test_in_place_turns_and_dwell_in_the_timeline():
    leg = straight_leg(5.0)
    timed = time_route([_route_of(leg)], [Stop("p1", dwell_s=3.0, yaw=math.pi / 2)], LIMITS, start_yaw=math.pi, dt=0.05)
    traj = timed.trajectory
    turn_first = math.pi / LIMITS.yaw_rate_max  # start facing -x, the leg runs along +x
    first_move = traj.t[np.argmax(traj.v > 0)]
    assert first_move == pytest.approx(turn_first, abs=0.06)
    assert np.all(traj.v[traj.t < turn_first - 1e-6] == 0)
    st = timed.stops[0]
    assert st.turn_s == pytest.approx((math.pi / 2) / LIMITS.yaw_rate_max)
    assert st.depart_s - st.eta_s == pytest.approx(st.turn_s + 3.0)
    assert traj.yaw[-1] == pytest.approx(math.pi / 2)
    assert np.abs(np.diff(np.unwrap(traj.yaw))).max() <= LIMITS.yaw_rate_max * traj.dt + 1e-9


def test_kept_corner_turns_in_place():
    # a hairpin around a wall tip that touches the top edge but for a gap barely wide enough
    occ = np.zeros((40, 60), bool)
    occ[10:, 29:31] = True  # wall from the bottom up to row 10; the gap above it is 1.0 m
    grid = Grid.from_array(occ, resolution=0.1)
    route, _ = route_on(grid, (1.0, 0.5), (5.0, 0.5), 0.3)
    limits = MotionLimits(vmax=1.0, amax=0.5, bmax=0.8, alat_max=0.5, yaw_rate_max=0.8, radius=0.3)
    timed = time_route([route], [Stop("end")], limits, dt=0.05)
    check_trajectory(timed, limits)
    assert route.kept >= 1 and len(route.legs) == route.kept + 1
    # the robot is at rest while it turns at each kept corner
    for leg in route.legs[1:]:
        at_corner = np.hypot(timed.trajectory.x - leg.x[0], timed.trajectory.y - leg.y[0]) < 1e-9
        assert at_corner.sum() >= 2 and np.all(timed.trajectory.v[at_corner] == 0)
    for leg in route.legs:
        assert true_distance(grid, leg.x, leg.y).min() >= 0.3 - 1e-9


@st.composite
def yards(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    occ = np.zeros((60, 80), bool)
    for _ in range(draw(st.integers(0, 9))):
        r, c = rng.integers(0, 60), rng.integers(0, 80)
        occ[r : r + rng.integers(1, 15), c : c + rng.integers(1, 15)] = True
    return Grid.from_array(occ, resolution=0.1)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(yards(), st.floats(0.1, 0.35))
def test_smoothed_route_keeps_the_radius_on_random_yards(grid, radius):
    pg = planning_grid(grid, radius)
    free = np.argwhere(~pg.occ)
    if len(free) < 2:
        return
    a, b = free[0], free[-1]
    try:
        r = plan_path(pg, (a[1], a[0]), (b[1], b[0]))
    except PlanningError:
        return
    route = smooth_path(r.cells, pg, grid, radius)
    for leg in route.legs:
        assert true_distance(grid, leg.x, leg.y).min() >= radius - 1e-9
        assert leg.clearance.min() >= radius - 1e-9
    timed = time_route([route], [Stop("end")], MotionLimits(1.0, 0.5, 0.8, 0.5, 0.8, radius=radius), dt=0.1)
    check_trajectory(timed, MotionLimits(1.0, 0.5, 0.8, 0.5, 0.8, radius=radius))


def test_bad_limits_and_infeasible_problems():
    with pytest.raises(ConfigError, match="bmax must be a positive number"):
        MotionLimits(vmax=1.0, amax=0.5, bmax=0.0, alat_max=0.5, yaw_rate_max=0.8)
    with pytest.raises(ConfigError, match="narrow_speed_min"):
        MotionLimits(vmax=0.1, amax=0.5, bmax=0.8, alat_max=0.5, yaw_rate_max=0.8)
    leg = straight_leg(3.0, clearance=0.0)  # clearance 0 < radius: narrow floor applies, still feasible
    assert time_leg(leg, LIMITS).duration > 3.0 / 0.2 - 1
    grid = Grid.from_array(np.zeros((10, 10), bool), resolution=0.1)
    pg = planning_grid(grid, 0.2)
    r = plan_path(pg, (5, 5), (5, 6))
    with pytest.raises(PlanningError, match="start"):
        smooth_path(r.cells, pg, grid, 0.2, start_xy=(0.01, 0.01))


def test_the_route_chain_is_the_same_search_smoothing_and_timing_and_names_a_failing_segment(demo_map):
    from planner.route import Waypoint, route_chain

    grid = load_map(demo_map)
    pg = planning_grid(grid, 0.4)
    a, b, c = (4.0, 4.0), (60.0, 40.0), (112.0, 74.0)
    points = [Waypoint(name, pg.world_to_cell(*xy), xy) for name, xy in (("a", a), ("b", b), ("c", c))]
    stops = [Stop("b", dwell_s=3.0, yaw=0.0), Stop("c", dwell_s=0.0, yaw=math.pi / 2)]
    chain = route_chain(pg, grid, 0.4, points, stops, LIMITS, dt=0.05)
    first, cells = route_on(grid, a, b, 0.4)
    assert [(s.start_id, s.goal_id) for s in chain.segments] == [("a", "b"), ("b", "c")]
    assert chain.segments[0].path.cost == cells.cost and chain.segments[0].route.length_m == first.length_m
    check_trajectory(chain.timed, LIMITS)
    assert [st.id for st in chain.timed.stops] == ["b", "c"] and chain.timed.stops[0].depart_s >= chain.timed.stops[0].eta_s + 3.0
    walled = Waypoint("walled", next(zip(*np.nonzero(pg.occ.T))), None)  # a blocked cell: (col, row)
    with pytest.raises(PlanningError, match="segment b -> walled: "):
        route_chain(pg, grid, 0.4, [points[0], points[1], Waypoint(walled.id, tuple(int(v) for v in walled.cell))], stops, LIMITS)


def test_the_velocity_constraint_over_arrays_is_toppras_per_gridpoint_and_the_samples_are_its_calls(demo_map):
    """``time_leg`` hands TOPP-RA the limit at all gridpoints at once and samples s, v and a in
    one pass: the numbers are those of ``JointVelocityConstraintVarying`` called gridpoint by
    gridpoint and of the parametrized path called once per order, bit for bit."""
    import toppra
    import toppra.constraint

    from planner.timing import _evaluated, _grid_velocity, _problem

    grid = load_map(demo_map)
    route, _ = route_on(grid, (4.0, 4.0), (112.0, 74.0), 0.4)
    narrow = MotionLimits(0.9, 0.3, 1.1, 0.3, 1.0, radius=0.35, narrow_clearance_m=1.5)
    checked = 0
    for leg in route.legs:
        _, points, vlim = _problem(leg, narrow, "leg")
        assert len(np.unique(vlim)) > 1  # (a limit that varies, or the test tells nothing)
        path = toppra.SplineInterpolator([0.0, leg.length_m], [[0.0], [leg.length_m]])

        def per_point(s, points=points, vlim=vlim):
            v = vlim[min(int(np.searchsorted(points, s - 1e-9)), len(points) - 1)]
            return np.array([[-v, v]])

        theirs = toppra.constraint.JointVelocityConstraintVarying(per_point).compute_constraint_params(path, points)[-1]
        ours = _grid_velocity()(points, vlim).compute_constraint_params(path, points)[-1]
        assert np.array_equal(theirs, ours)
        traj = time_leg(leg, narrow).trajectory
        t = np.linspace(0.0, traj.duration, 997)
        for got, order in zip(_evaluated(traj, t), (0, 1, 2)):
            assert np.array_equal(got, traj(t, order)[:, 0])
        checked += 1
    assert checked >= 2
