"""``plan_mission`` and ``plan_site``: from a site file to one timed patrol per robot (the
values they return are in ``mission.planning.values``).

Pipeline (values in, values out): site -> cost matrices (one multi-target Dijkstra per point on
each robot's cost grid) -> travel-time matrices -> order (exact / OR-Tools) -> improved-A*
segments on the planning grid -> smoothing -> TOPP-RA timing. Everything is deterministic: the
same site file and request give the same Plan, and the same JSON, bit for bit.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from mission.site.loading import blocked, load_site, standing_free, usable_blockages
from mission.site.models import RobotConfig, Site
from mission.site.nodes import start_node
from mission.planning.ordering import (
    EXACT_MAX,
    Routing,
    Tour,
    order_points,
    ortools_routes,
    refine,
    time_matrix,
    tour_cost,
)
from planner import ConfigError, PlanningError
from mission.planning.legs import LEG_ROUNDS, Legs
from planner.route import Segment
from planner.distances import distance_matrix
from planner.timing import Stop, TimedRoute, time_route, with_wait
from mission.traffic.planning import keep_apart
from mission.planning.workers import run_all
from mission.planning.values import (  # noqa: F401  (the Plan's values, where plan_mission's callers have always found them)
    software_version,
    starts_of,
    Start,
    RobotPlan,
    Request,
    Unserved,
    Late,
    TooLong,
    Limits,
    Stages,
    Plan,
)

CALIBRATION_ROUNDS = 4  # orderings tried when the timing misses a window or a max_mission_s
# the fleet search by default: OR-Tools descent up to this many points (PyVRP reached the same
# makespan on a 24-point yard, 30-70x slower), PyVRP above (on 200 points and 3 robots 24 % below
# descent's makespan in the same 10 s; see BENCHMARKS.md)
PYVRP_ABOVE = 40


def _select(site: Site, points, robots, cut_off: list | None = None) -> tuple[list, list]:
    """The robots and points of a request; with ``cut_off`` (a list), points no chosen robot can
    reach (blockages cut them off) go there instead of raising."""
    cfg = site.config
    if robots in (None, "all"):
        robot_cfgs = list(cfg.robots)
    else:
        if not isinstance(robots, (list, tuple)) or not robots or not all(isinstance(r, str) for r in robots):
            raise ConfigError(f"robots must be 'all' or a non-empty list of robot ids, got {robots!r}")
        robot_cfgs = [site.robot(r) for r in dict.fromkeys(robots)]
    if points in (None, "all"):
        point_cfgs = list(cfg.inspection)
    else:
        if not isinstance(points, (list, tuple)) or not all(isinstance(p, str) for p in points):
            raise ConfigError(f"points must be 'all' or a list of inspection point ids, got {points!r}")
        point_cfgs = [site.point(p) for p in dict.fromkeys(points)]
    ids = {r.id for r in robot_cfgs}
    for p in point_cfgs:
        if not ids & set(site.reach[p.id]):
            if cut_off is None:
                raise PlanningError(f"inspection point {p.id!r} cannot be reached by any of the robots {sorted(ids)}")
            cut_off.append(p)
    return robot_cfgs, point_cfgs


def _cost_resolution(site: Site, robot: RobotConfig) -> float:
    pg = site.planning[robot.id]
    wanted = site.config.planner.cost_resolution or max(pg.resolution, robot.radius)
    return pg.resolution * max(1, int(math.floor(wanted / pg.resolution + 1e-9)))


def home(robot: RobotConfig) -> Start:
    return Start(start_node(robot.id), 0, tuple(robot.start))


NEAREST = 32  # the cost matrix's searches stop at each point's 32 nearest; the rest go through them (BENCHMARKS.md)


def travel_matrices(site: Site, robot_cfgs, point_cfgs, on_progress: Callable | None = None, starts: dict | None = None,
                    nearest: int | None = NEAREST) -> list[np.ndarray]:
    """Per robot: seconds from node i to node j (node 0 = its start, 1..n = the points), the
    shortest path on its cost grid (the planning grid coarsened optimistically, so no connection
    is lost) driven rest to rest, plus the dwell at j; np.inf where it cannot go. Robots of the
    same radius share one cost grid and so one distance matrix (the points and all their starts).
    ``nearest``: exact to each point's nearest that many, the rest through them
    (``planner.distances.near_distance_matrix``: an upper bound, within a few per cent where not
    exact); None: every pair exact (a lower bound's need)."""
    groups: dict = {}
    for robot in robot_cfgs:
        groups.setdefault((robot.radius, _cost_resolution(site, robot)), []).append(robot)
    dist_of = {}
    for (_radius, resolution), members in groups.items():
        cost_grid = site.planning[members[0].id].coarsen(resolution, blocked_if="all")
        begins = [((starts or {}).get(r.id) or home(r)).pose[:2] for r in members]
        # (a point none of them reaches may lie in a cell blocked for their radius: searched from
        # their first start instead, and made unreachable below, as every point they do not reach)
        xy = [(p.pose[0], p.pose[1]) if any(r.id in site.reach[p.id] for r in members) else begins[0] for p in point_cfgs] + begins
        cells = np.array([cost_grid.world_to_cell(x, y) for x, y in xy])
        for k, (col, row) in enumerate(cells):
            if not cost_grid.in_bounds(col, row) or cost_grid.occ[row, col]:
                what = f"inspection point {point_cfgs[k].id!r}" if k < len(point_cfgs) else f"the start of robot {members[k - len(point_cfgs)].id!r}"
                raise PlanningError(f"{site.path}: {what} at ({xy[k][0]:.2f}, {xy[k][1]:.2f}) is on a blocked cell of the cost grid "
                                    f"of robots {', '.join(r.id for r in members)} (radius {members[0].radius} m)")
        label = members[0].id if len(members) == 1 else f"{members[0].id} (+{len(members) - 1})"
        dist = distance_matrix(cost_grid, cells, on_progress=(lambda d, n, r=label: on_progress(r, d, n)) if on_progress else None,
                               nearest=nearest)
        n = len(point_cfgs)
        for k, r in enumerate(members):
            keep = [n + k, *range(n)]  # its start first, then the points
            dist_of[r.id] = dist[np.ix_(keep, keep)] * cost_grid.resolution
    out = []
    for robot in robot_cfgs:
        dist_m = dist_of[robot.id].copy()
        for i, p in enumerate(point_cfgs, start=1):  # a point this robot cannot reach
            if robot.id not in site.reach[p.id]:
                dist_m[i, :] = dist_m[:, i] = np.inf
                dist_m[i, i] = 0.0
        dwell = np.array([0.0] + [p.dwell for p in point_cfgs])
        out.append(time_matrix(dist_m, dwell, robot.vmax, robot.amax, robot.bmax))
    return out


def _windows(point_cfgs, elapsed_s: float) -> list:
    """Each point's window in seconds from this plan's start (a route update starts
    ``elapsed_s`` into the mission), or None."""
    out = []
    for p in point_cfgs:
        w = p.window_s
        out.append(None if w is None else (max(0.0, w[0] - elapsed_s), w[1] - elapsed_s))
    return out


def _battery(robot_cfgs, elapsed_s: float) -> list:
    return [None if r.max_mission_s is None else r.max_mission_s - elapsed_s for r in robot_cfgs]


def choose_orders(site: Site, robot_cfgs, point_cfgs, matrices, elapsed_s: float = 0.0, initial: Routing | None = None) -> Routing:
    """One Tour per robot over the selected points, and the points none can serve within the
    time windows and mission limits. ``initial``: a split known to be close (the previous
    round's), where the fleet search (PyVRP) starts."""
    pc = site.config.planner
    windows, battery = _windows(point_cfgs, elapsed_s), _battery(robot_cfgs, elapsed_s)
    constrained = any(w is not None for w in windows) or any(b is not None for b in battery)
    closed = [r.return_to_start for r in robot_cfgs]
    if len(robot_cfgs) == 1 and not constrained:
        return Routing((order_points(matrices[0], closed[0], search=pc.order_search, time_limit_s=pc.order_time_limit_s, solutions=pc.order_solutions),))
    allowed = [[v for v, r in enumerate(robot_cfgs) if r.id in site.reach[p.id]] for p in point_cfgs]
    if len(robot_cfgs) > 1 and (pc.fleet_search == "pyvrp" or (pc.fleet_search == "auto" and len(point_cfgs) > PYVRP_ABOVE)):
        from mission.planning.vrp import pyvrp_routes

        return pyvrp_routes(matrices, closed, allowed, windows, battery, [p.dwell for p in point_cfgs], iterations=pc.fleet_iterations,
                            initial=None if initial is None else [o.sequence for o in initial.orders])
    routing = ortools_routes(
        matrices, closed, allowed, search=pc.order_search, time_limit_s=pc.order_time_limit_s, span_weight=10.0, solutions=pc.order_solutions,
        windows=windows, max_duration_s=battery, dwell_s=[p.dwell for p in point_cfgs],
    )
    orders = tuple(o if any(windows[i] is not None for i in o.sequence) else refine(T, o, c, pc.order_search, pc.order_time_limit_s, pc.order_solutions)  # (ignores windows)
                   for T, o, c in zip(matrices, routing.orders, closed))
    return Routing(orders, routing.unserved)


def limits_missed(sequence, T: np.ndarray, closed: bool, windows: Sequence, battery_s: float | None, dwell: np.ndarray) -> int:
    """How many windows and max_mission_s one robot's order misses on the travel times T (node
    0 its start; T[i, j] includes the dwell at j): the inspection at a point begins on arrival
    or when its window opens, whichever is later."""
    t, node, missed = 0.0, 0, 0
    for p in sequence:
        begin = t + T[node, p + 1] - dwell[p + 1]
        w = windows[p]
        if w is not None:
            begin = max(begin, w[0])
            missed += begin > w[1] + 1e-9
        t, node = begin + dwell[p + 1], p + 1
    if closed and sequence:
        t += T[node, 0]
    return missed + (battery_s is not None and t > battery_s + 1e-9)


def best_tried(tried: Sequence[Routing], matrices, closed, windows, battery, dwell: np.ndarray) -> Routing:
    """Of the orders tried while the legs were learnt, each costed again on the travel times
    learnt since (``matrices``): the one that leaves the fewest points out, then misses the
    fewest windows and max_mission_s, then brings the last robot back soonest, then takes the
    least time in all."""
    costed = [Routing(tuple(replace(o, cost_s=tour_cost(T, o.sequence, c))
                            for o, T, c in zip(r.orders, matrices, closed)), r.unserved) for r in tried]

    def key(r: Routing):
        missed = sum(limits_missed(o.sequence, T, c, windows, b, dwell) for o, T, c, b in zip(r.orders, matrices, closed, battery))
        return len(r.unserved), missed, max((o.cost_s for o in r.orders), default=0.0), sum(o.cost_s for o in r.orders)

    return min(costed, key=key)


def unserved_reasons(robot_cfgs, point_cfgs, matrices, unserved, elapsed_s: float = 0.0) -> tuple[Unserved, ...]:
    """Why each point left out could not be served, from the travel-time matrices."""
    windows, battery = _windows(point_cfgs, elapsed_s), _battery(robot_cfgs, elapsed_s)
    out = []
    for i in unserved:
        p, w = point_cfgs[i], windows[i]
        robots = [v for v, r in enumerate(robot_cfgs) if p.robots is None or r.id in p.robots]
        arrive = {v: matrices[v][0, i + 1] - p.dwell for v in robots}
        there_and_back = {v: matrices[v][0, i + 1] + (matrices[v][i + 1, 0] if robot_cfgs[v].return_to_start else 0.0) for v in robots}
        if w is not None and all(arrive[v] > w[1] for v in robots):
            reason = f"its window closes at {w[1]:.0f} s, before any of its robots can get there (earliest {min(arrive.values()):.0f} s)"
        elif all(battery[v] is not None and there_and_back[v] > battery[v] for v in robots):
            reason = "out of range: going there alone takes longer than every robot's max_mission_s"
        else:
            reason = "does not fit with the other points within the time windows and max_mission_s"
        out.append(Unserved(p.id, reason))
    return tuple(out)


def meet_windows(timed: TimedRoute, stop_ids: Sequence[str], windows: dict) -> TimedRoute:
    """Hold the robot at the stop before each point it would reach before its window opens, so
    the inspection begins at the opening (``windows``: point id -> (from, to) s)."""
    for k, sid in enumerate(stop_ids):
        w = windows.get(sid)
        if w is not None and timed.stops[k].eta_s < w[0]:
            timed = with_wait(timed, k - 1, w[0] - timed.stops[k].eta_s)
    return timed


def _scaled_driving(T: np.ndarray, factor: float, dwell: np.ndarray) -> np.ndarray:
    """T with its driving part (all but the dwell at the point driven to) times ``factor``."""
    if factor == 1.0:
        return T
    out = (T - dwell[None, :]) * factor + dwell[None, :]
    np.fill_diagonal(out, 0.0)
    return out


def _driving_ratio(rp: RobotPlan, point_cfgs) -> float:
    """Driving time (turns included) of the timed route over the order's estimate of it."""
    dwell = sum(point_cfgs[i].dwell for i in rp.order.sequence)
    return (rp.duration_s - dwell) / max(rp.order.cost_s - dwell, 1e-9) if rp.order.sequence else 1.0


def check_limits(plans: Sequence, windows: dict, battery: dict) -> tuple[tuple[Late, ...], tuple[TooLong, ...]]:
    """Windows missed and missions over their robot's max_mission_s, on the final timing (the
    order works on estimates; smoothing, turns and waits for other robots move the times)."""
    late, long_ = [], []
    for rp in plans:
        for st in rp.timed.stops:
            w = windows.get(st.id)
            if w is not None and st.eta_s > w[1] + 1e-9:
                late.append(Late(rp.robot.id, st.id, st.eta_s, tuple(w)))
        b = battery.get(rp.robot.id)
        if b is not None and rp.duration_s > b + 1e-9:
            long_.append(TooLong(rp.robot.id, rp.duration_s, b))
    return tuple(late), tuple(long_)


def _robot_legs(site: Site, robot: RobotConfig, point_cfgs: Sequence, order: Tour, start: Start | None, legs: Legs | None):
    """(start, stops, segments) of one robot's route: its legs searched and smoothed (taken from
    ``legs`` where the ordering searched them already)."""
    start = start or home(robot)
    back = home(robot)
    poses = [(start.node_id, start.pose)] + [(point_cfgs[i].id, point_cfgs[i].pose) for i in order.sequence]
    stops = [Stop(point_cfgs[i].id, point_cfgs[i].dwell, point_cfgs[i].pose[2]) for i in order.sequence]
    if robot.return_to_start:
        poses.append((back.node_id, back.pose))
        stops.append(Stop(back.node_id, 0.0, back.pose[2]))
    if legs is None:
        legs = Legs(site, [robot], point_cfgs, [])
    try:
        segments = [legs.segment(robot, a_id, a, b_id, b) for (a_id, a), (b_id, b) in zip(poses[:-1], poses[1:])]
    except PlanningError as exc:
        raise PlanningError(f"robot {robot.id}, {exc}") from None
    return start, stops, segments


def _time_robot(robot_id: str, routes, stops, limits, start_yaw: float, dt: float) -> tuple[TimedRoute, list]:
    """TOPP-RA over one robot's smoothed legs, as ``planner.route.time_chain`` (a worker
    process's job: plain values in and out), and where each timed leg is in ``routes``
    (route, leg): a copy sent back is tied to the caller's own legs again (``_own_legs``)."""
    try:
        timed = time_route(routes, stops, limits, start_yaw=start_yaw, dt=dt)
    except PlanningError as exc:
        raise PlanningError(f"robot {robot_id}, timing: {exc}") from None
    where = {id(leg): (k, m) for k, r in enumerate(routes) for m, leg in enumerate(r.legs)}
    return timed, [where[id(p.leg)] for p in timed.profiles]


def _own_legs(timed: TimedRoute, segments, where) -> TimedRoute:
    """``timed`` with each profile's leg the caller's object (legs are told apart by identity:
    a later re-timing, ``mission.traffic``'s rests, takes the profiles of the legs it knows)."""
    profiles = tuple(p if p.leg is segments[k].route.legs[m] else replace(p, leg=segments[k].route.legs[m])
                     for p, (k, m) in zip(timed.profiles, where))
    return timed if all(a is b for a, b in zip(profiles, timed.profiles)) else replace(timed, profiles=profiles)


PARALLEL_LEGS = 40  # legs to time in one plan from which the robots are timed on the worker processes (fewer: not worth sending)


def plan_robots(site: Site, wanted: Sequence, legs: Legs | None = None) -> list[RobotPlan]:
    """``plan_robot`` for each (robot, point_cfgs, order, start) of ``wanted``, the robots timed
    side by side on the worker processes (``mission.planning.workers``) when there is enough to time:
    the same plans as one after the other."""
    pc = site.config.planner
    prepared = [(robot, order, _robot_legs(site, robot, points, order, start, legs)) for robot, points, order, start in wanted]
    jobs = [(_time_robot, (robot.id, [s.route for s in segments], stops, site.limits(robot.id), start.pose[2], pc.dt), {})
            for robot, _order, (start, stops, segments) in prepared]
    timed = run_all(jobs, worth=sum(len(segments) for _r, _o, (_st, _s, segments) in prepared) >= PARALLEL_LEGS, share=True)
    return [RobotPlan(robot, start, order, tuple(s.id for s in stops), tuple(segments), _own_legs(t, segments, where))
            for (robot, order, (start, stops, segments)), (t, where) in zip(prepared, timed)]


def plan_robot(site: Site, robot: RobotConfig, point_cfgs: Sequence, order: Tour, start: Start | None = None,
               legs: Legs | None = None) -> RobotPlan:
    """Chain improved-A* segments from ``start`` (default: the robot's home) through the ordered
    points (and back home if it returns to start), smooth and time them (the segments the
    ordering searched already, in ``legs``, are taken from there)."""
    return plan_robots(site, [(robot, point_cfgs, order, start)], legs)[0]


def mission_id_for(site: Site, request: Request, version: str) -> str:
    h = hashlib.sha256()
    for part in (site.digest, site.grid.digest, json.dumps(request.to_dict(), sort_keys=True), version):
        h.update(part.encode("utf-8"))
    return f"{site.config.site}-{h.hexdigest()[:12]}"


def plan_site(site: Site, points="all", robots="all", on_progress: Callable | None = None, clock=None,
              starts: dict | None = None, mission_id: str | None = None, label: str | None = None,
              elapsed_s: float = 0.0, blockages=(), fixed: dict | None = None) -> Plan:
    """Plan one patrol on a loaded site. on_progress(robot_id, done, total) reports the cost
    matrix; clock() (default time.perf_counter) times the stages. For a route update, ``starts``
    maps robot ids to the Start they stitch at, ``mission_id`` is kept, and ``elapsed_s`` (how
    far into the mission the update starts) moves the time windows and shortens the robots'
    max_mission_s. ``label`` (e.g. the dispatch time) enters the request and so the mission id:
    the same patrol dispatched twice gets two ids, each reproducible from its recorded request.
    Points no robot can serve within the windows and limits are left out and listed in
    ``Plan.limits.unserved`` with the reason; windows missed and missions too long on the
    final timing in ``limits.late`` and ``limits.over_max_mission``. ``blockages`` ((id,
    polygon) pairs) are kept out of like keep-out zones; points they cut off are left out and
    listed in ``limits.unserved``. ``fixed`` (robot id -> point ids, for a route update) are
    robots that keep their order: planned from their start through those points as they are,
    so that the precedence covers every robot still driving (``mission.traffic``)."""
    clock = clock or time.perf_counter
    t0 = clock()
    blockages = tuple((str(b), tuple(tuple(v) for v in poly)) for b, poly in blockages)
    usable, ignored = usable_blockages(site, blockages)  # (a bad one is named in the plan, never the reason it fails)
    site = standing_free(blocked(site, usable), site, starts or {}) if usable else site
    cut: list = []
    fixed = {str(r): tuple(ps) for r, ps in sorted((fixed or {}).items())}
    if fixed:
        robots = [r for r in ([x.id for x in site.config.robots] if robots in (None, "all") else robots) if r not in fixed]
    robot_cfgs, point_cfgs = _select(site, points, robots, cut if usable else None)
    kept = {r: [site.point(p) for p in ps] for r, ps in fixed.items()}
    request = Request(tuple(p.id for p in point_cfgs), tuple(r.id for r in robot_cfgs), label, elapsed_s,
                      tuple(sorted((starts or {}).items())), blockages, tuple(fixed.items()))
    point_cfgs = [p for p in point_cfgs if p not in cut]
    t1 = clock()
    matrices = travel_matrices(site, robot_cfgs, point_cfgs, on_progress, starts)
    t2 = clock()
    window_list, battery_list = _windows(point_cfgs, elapsed_s), _battery(robot_cfgs, elapsed_s)
    windows = {p.id: w for p, w in zip(point_cfgs, window_list) if w is not None}
    windows.update({p.id: w for ps in kept.values() for p, w in zip(ps, _windows(ps, elapsed_s)) if w is not None})
    battery = {r.id: b for r, b in zip(robot_cfgs, battery_list) if b is not None}
    dwell = np.array([0.0] + [p.dwell for p in point_cfgs])
    factors = [1.0] * len(robot_cfgs)
    legs = Legs(site, robot_cfgs, point_cfgs, matrices, starts)
    closed = [r.return_to_start for r in robot_cfgs]
    # one robot with no window or battery limit: its order needs only relative costs, which the
    # learnt ones barely change (measured); its estimate is still the sum of its timed legs
    learning = len(robot_cfgs) > 1 or bool(windows) or bool(battery)
    routing = Routing(())
    apart = {"reference_s": 0.0, "precedence_s": 0.0}  # keep_apart's time (of the last ordering tried)
    for reorders in range(CALIBRATION_ROUNDS):
        tried = []
        for rnd in range(LEG_ROUNDS):  # order, time the legs it uses, order again on what was learnt
            scaled = [_scaled_driving(T, f, dwell) for T, f in zip(legs.matrices, factors)]
            routing = choose_orders(site, robot_cfgs, point_cfgs, scaled, elapsed_s, routing if rnd else None)
            tried.append(routing)
            if legs.learn(routing.orders, closed) == 0 or not learning or rnd == LEG_ROUNDS - 1:
                break
        scaled = [_scaled_driving(T, f, dwell) for T, f in zip(legs.matrices, factors)]
        routing = best_tried(tried, scaled, closed, window_list, battery_list, dwell)
        t3 = clock()
        rank = {r.id: k for k, r in enumerate(site.config.robots)}  # (the site's order: priority when keeping apart)
        timed = plan_robots(site, [(r, point_cfgs, o, (starts or {}).get(r.id)) for r, o in zip(robot_cfgs, routing.orders)]
                            + [(site.robot(r), ps, Tour(tuple(range(len(ps))), 0.0, "kept"), (starts or {}).get(r)) for r, ps in kept.items()], legs)
        raw = timed[:len(robot_cfgs)]
        every = sorted(timed, key=lambda rp: rank[rp.robot.id])
        plans, fleet = keep_apart(site, tuple(replace(rp, timed=meet_windows(rp.timed, rp.stop_ids, windows)) for rp in every), windows,
                                  meet_windows, timings=apart, clock=clock)
        late, too_long = check_limits(plans, windows, battery)
        if not (late or too_long):
            break
        # the estimate was optimistic (turns at stops, smoothing): scale each robot's driving
        # times by what the timing found, and order again
        factors = [f * max(1.0, _driving_ratio(rp, point_cfgs)) for f, rp in zip(factors, raw)]
    cut_off = tuple(Unserved(p.id, f"cut off by the blockages {', '.join(b for b, _ in usable)}") for p in cut)
    limits = Limits(unserved_reasons(robot_cfgs, point_cfgs, scaled, routing.unserved, elapsed_s) + cut_off, late, too_long,
                    tuple((r.id, f) for r, f in zip(robot_cfgs, factors)) if any(f != 1.0 for f in factors) else (), reorders,
                    ignored)
    t4 = clock()
    version = software_version()
    stages = Stages(t1 - t0, t2 - t1, t3 - t2, t4 - t3 - apart["reference_s"] - apart["precedence_s"], apart["reference_s"], apart["precedence_s"])
    return Plan(mission_id or mission_id_for(site, request, version), site, version, request, plans, stages, fleet, limits,
                tuple(scaled))


def plan_request(site: Site, request: dict, mission_id: str | None = None) -> Plan:
    """The plan of a recorded or stored request (``Request.to_dict``), again: plans are
    deterministic, so this is the plan it gave (``mission_id``: an update's mission)."""
    return plan_site(site, points=request["points"], robots=request["robots"], label=request.get("label"),
                     starts=starts_of(request) or None, mission_id=mission_id, elapsed_s=request.get("elapsed_s", 0.0),
                     blockages=request.get("blockages", ()), fixed=request.get("fixed"))


def plan_mission(site_path, points="all", robots="all", on_progress: Callable | None = None) -> Plan:
    """Load and validate ``site_path`` and plan one patrol (**fixed** name)."""
    return plan_site(load_site(site_path), points, robots, on_progress)


__all__ = ["Plan", "RobotPlan", "Segment", "Start", "plan_mission", "plan_site", "EXACT_MAX"]
