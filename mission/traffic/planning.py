"""The plan's side of the traffic: the precedence of a fleet's timed routes, and its schedule.

``keep_apart`` takes each robot's timed route (driven with no wait for others) and:

1. finds a schedule that keeps the robots apart by waiting (``mission.traffic.conflicts.resolve``): the
   reference, which says who passes each shared space first;
2. builds the precedence from it (``mission.traffic.precedence``) and puts its gates and marks
   on the routes as vias (``mission.traffic.routes``);
3. computes the schedule with no delay (``mission.traffic.execution.earliest``). Where it holds
   a robot at a via, the robot must come to rest there: the route is cut at the via and timed
   again rest to rest through it (a *rest*), and the schedule computed again, until every hold
   is at a node where the robot stands anyway;
4. makes the plan's timeline that schedule: each hold a wait at its node (one wait per place,
   naming whom it waits for), while the robots are sent their routes without those waits
   (``RobotPlan.drive``): the precedence holds them, so a wait is never driven twice.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mission.traffic.conflicts import resolve
from mission.traffic.execution import Run, earliest
from mission.traffic.precedence import FORCED, Skipped, Space, Traffic, build, occupancy
from mission.site.nodes import is_via_node, stop_kind
from mission.traffic.routes import Passage, node_times, passages, place_vias, route_nodes
from mission.traffic.spaces import path_of
from planner.errors import PlanningError
from planner.route import Segment, time_chain
from planner.smooth import split_route
from planner.timing import Stop, with_wait

@dataclass(frozen=True)
class Wait:
    """``robot`` waits ``wait_s`` at node ``at`` before leaving it, for the robots ``for_robots``
    to leave the spaces ``spaces``."""

    robot: str
    at: str
    wait_s: float
    for_robots: tuple[str, ...] = ()
    spaces: tuple[str, ...] = ()
    node: int = -1  # the index of node ``at`` on the robot's route (0: where it begins)

    def to_dict(self) -> dict:
        return {"robot": self.robot, "at": self.at, "node": self.node, "before_leaving": True, **self.hold_dict()}

    def hold_dict(self) -> dict:
        """The hold as a stop of the plan shows it: how long it waits there, for whom, for which spaces."""
        return {"wait_s": self.wait_s, "for": list(self.for_robots), "spaces": list(self.spaces)}

    def text(self) -> str:
        """As people read it: 'waits 12 s for dog-2 to leave S3'."""
        spaces = f" to leave {', '.join(self.spaces)}" if self.spaces else ""
        return f"waits {self.wait_s:.0f} s for {', '.join(self.for_robots) or 'another robot'}{spaces}"


def waits_at(fleet, robot: str) -> dict:
    """Stop id -> the precedence's ``Wait`` of ``robot`` there, for its stops after where it
    begins (``fleet``: a FleetReport, or None with one robot)."""
    return {w.at: w for w in (fleet.waits if fleet is not None else ()) if w.robot == robot and w.node != 0}


def kind_of(stop_id: str, holds: dict) -> str:
    """``mission.site.nodes.stop_kind`` of a stop, a via where ``holds`` (``waits_at``) has a wait
    being a ``hold``."""
    kind = stop_kind(stop_id)
    return "hold" if kind == "via" and stop_id in holds else kind


@dataclass(frozen=True)
class Unresolved:
    """Two robots that still come too close: the reference schedule could not keep them apart."""

    robots: tuple[str, str]
    t0_s: float
    t1_s: float
    min_distance_m: float
    reason: str

    def to_dict(self) -> dict:
        return {"robots": list(self.robots), "t0_s": self.t0_s, "t1_s": self.t1_s, "min_distance_m": self.min_distance_m, "reason": self.reason}


@dataclass(frozen=True)
class FleetReport:
    """How the robots' routes were kept apart: the margin, the total wait, the waits (merged:
    one per robot and node), what is left, and the precedence (spaces, passages, the plan's holds)."""

    margin_m: float
    delay_s: float
    waits: tuple[Wait, ...]
    unresolved: tuple[Unresolved, ...]
    spaces: tuple[Space, ...] = ()
    passages: tuple[Passage, ...] = ()
    skipped: tuple[Skipped, ...] = ()

    def to_dict(self) -> dict:
        return {"margin_m": self.margin_m, "delay_s": self.delay_s, "waits": [w.to_dict() for w in self.waits],
                "unresolved": [u.to_dict() for u in self.unresolved], "spaces": [s.to_dict() for s in self.spaces],
                "skipped": [{"robots": list(s.robots), "x": round(s.x, 3), "y": round(s.y, 3), "why": s.why} for s in self.skipped]}


def _speed_at(traj):
    """s -> the planned speed there (m/s), from a sampled trajectory."""
    keep = np.concatenate([[True], np.diff(traj.s) > 1e-9])
    s, v = traj.s[keep], traj.v[keep]
    return lambda x: float(np.interp(x, s, v))


def _rests_of(traj) -> tuple[float, ...]:
    """Where a sampled trajectory stands still (metres along its route): its start and stops."""
    return tuple(float(s) for s in np.unique(traj.s[np.abs(traj.v) <= 1e-9]))


def stops_of(site, rp) -> list[Stop]:
    """The ``planner.timing.Stop`` of each stop of a robot plan's timeline (to time it again)."""
    out = []
    for st in rp.timed.stops:
        if is_via_node(st.id):
            out.append(Stop(st.id, 0.0, None))
        elif st.id == rp.robot.id + ":start":
            out.append(Stop(st.id, 0.0, rp.robot.start[2]))
        else:
            p = site.point(st.id)
            out.append(Stop(p.id, p.dwell, p.pose[2]))
    return out


def with_rests(site, rp, rests, windows: dict, meet_windows):
    """``rp`` with the robot coming to rest at each via of ``rests``: its segments cut there and
    the route timed again (legs not cut keep their TOPP-RA profiles), windows met again."""
    stops = stops_of(site, rp)
    bounds = [0.0] + [st.s_m for st in rp.timed.stops]
    segs, new_stops = [], []
    for k, (seg, stop) in enumerate(zip(rp.segments, stops)):
        inside = sorted((v for v in rests if bounds[k] + 1e-6 < v.s_m < bounds[k + 1] - 1e-6), key=lambda v: v.s_m)
        route, begin, from_id = seg.route, bounds[k], seg.start_id
        for v in inside:
            head, route = split_route(route, v.s_m - begin)
            segs.append(Segment(from_id, v.id, seg.path, head))
            new_stops.append(Stop(v.id, 0.0, None))
            from_id, begin = v.id, v.s_m
        segs.append(Segment(from_id, seg.goal_id, seg.path, route))
        new_stops.append(stop)
    pc = site.config.planner
    chain = time_chain(segs, new_stops, site.limits(rp.robot.id), start_yaw=rp.start.pose[2], dt=pc.dt,
                       cache={p.leg: p for p in rp.timed.profiles})
    ids = tuple(s.id for s in new_stops)
    return replace(rp, stop_ids=ids, segments=chain.segments, timed=meet_windows(chain.timed, ids, windows))


def keep_apart(site, plans: tuple, windows: dict, meet_windows, timings: dict | None = None, clock=None) -> tuple[tuple, FleetReport | None]:
    """The robots' plans kept apart by precedence (see the module docstring): each with its
    vias, its gates (node terms), its route to drive (``drive``) and its timeline with the
    plan's waits (``timed``); the report. ``meet_windows(timed, stop_ids, windows)`` holds a
    robot for the inspection windows (``mission.planning.plan.meet_windows``). ``timings`` (a dict) gets
    the seconds of the reference schedule and of the precedence (``clock``, default
    time.perf_counter)."""
    if len(plans) < 2:
        return plans, None
    import time

    clock = clock or time.perf_counter
    t0 = clock()
    pc = site.config.planner
    plans = list(plans)
    radii = [rp.robot.radius for rp in plans]
    ref = resolve([rp.timed for rp in plans], radii, pc.conflict_margin_m, pc.dt)
    t1 = clock()
    paths = [path_of(rp.robot.id, rp.robot.radius, rp.timed.trajectory.s, rp.timed.trajectory.x, rp.timed.trajectory.y) for rp in plans]
    refs = [occupancy(p, t.trajectory.t, t.trajectory.s) for p, t in zip(paths, ref.timed)]
    for force in (FORCED, FORCED[:1], ()):  # (the spaces the reference does not keep apart ordered by rules, unless that makes a cycle)
        traffic = build(paths, refs, [_speed_at(rp.timed.trajectory) for rp in plans], [rp.robot.bmax for rp in plans], pc.conflict_margin_m,
                        [_rests_of(rp.timed.trajectory) for rp in plans], force=force)
        vias = {}
        for rp, path in zip(plans, paths):
            rid = rp.robot.id
            wanted = [(g.s_m, "gate") for g in traffic.gates_of(rid)] + [(m, "mark") for m in traffic.marks(rid)]
            vias[rid] = place_vias(rid, rp.timed, wanted, path.at)
        if not traffic.forced or not _schedule(plans, vias, traffic)[3].stuck:
            break
    for _round in range(sum(len(v) for v in vias.values()) + 1):  # each round adds a rest, so it ends
        nodes, gates, found, sched = _schedule(plans, vias, traffic)
        # held at a via: the robot must come to rest there. The earliest such hold first: a rest
        # makes its robot later, which may spare holds after it
        at_via = [h for h in sched.holds if nodes[h.robot][h.node].stop is None]
        if not at_via:
            break
        first = min(at_via, key=lambda h: (h.t0_s, h.robot, h.node))
        held = {first.robot: [next(v for v in vias[first.robot] if v.id == nodes[first.robot][first.node].id)]}
        for k, rp in enumerate(plans):
            rest = held.get(rp.robot.id)
            if rest:
                plans[k] = with_rests(site, rp, rest, windows, meet_windows)
                vias[rp.robot.id] = tuple(v for v in vias[rp.robot.id] if v not in rest)
    if sched.stuck:  # (an acyclic precedence cannot: a bug, never a plan to send)
        raise PlanningError(f"the precedence of {', '.join(sched.stuck)} has a cycle: they would wait for each other for ever")
    out, waits = [], []
    for rp in plans:
        rid = rp.robot.id
        timed = rp.timed
        mine = sorted((h for h in sched.holds if h.robot == rid), key=lambda h: h.node)
        for h in mine:
            node = nodes[rid][h.node]
            stop = node.stop if node.stop is not None else -1
            before = timed.duration_s
            timed = with_wait(timed, stop, h.wait_s)
            waits.append(Wait(rid, node.id, timed.duration_s - before, tuple(sorted({r for r, _m in h.needs})),
                              tuple(sorted({sp for _r, _m, sp in dict(gates[rid]).get(h.node, ())})), h.node))
        out.append(replace(rp, timed=timed, drive=rp.timed, vias=vias[rid], gates=gates[rid]))
    unresolved = tuple(Unresolved((plans[c.a].robot.id, plans[c.b].robot.id), c.t0_s, c.t1_s, c.min_distance_m, c.reason) for c in ref.unresolved)
    report = FleetReport(pc.conflict_margin_m, float(sum(w.wait_s for w in waits)), tuple(waits), unresolved, traffic.spaces, found,
                         traffic.skipped)
    if timings is not None:
        timings["reference_s"], timings["precedence_s"] = t1 - t0, clock() - t1
    return tuple(out), report


def _schedule(plans, vias: dict, traffic: Traffic):
    """The nodes of every robot, the gates in node terms, the passages and the no-delay schedule."""
    nodes = {rp.robot.id: route_nodes(rp.start.node_id, rp.start.pose[:2], rp.timed, vias[rp.robot.id]) for rp in plans}
    gates, found = passages(traffic, nodes)
    runs = []
    for rp in plans:
        rid = rp.robot.id
        eta, dep = node_times(nodes[rid], rp.timed)
        runs.append(Run(rid, eta, dep, tuple((k, tuple((r, m) for r, m, _sp in ns)) for k, ns in gates[rid])))
    return nodes, gates, found, earliest(runs)


def runs_of(plans, drive: bool = True) -> list[Run]:
    """The ``execution.Run`` of each robot plan (its route to drive, or with ``drive=False`` its
    timeline with the plan's waits), its trajectory included, for ``execution.simulate``."""
    out = []
    for rp in plans:
        timed = (rp.drive or rp.timed) if drive else rp.timed
        nodes = route_nodes(rp.start.node_id, rp.start.pose[:2], timed, rp.vias)
        eta, dep = node_times(nodes, timed)
        traj = timed.trajectory
        out.append(Run(rp.robot.id, eta, dep, tuple((k, tuple((r, m) for r, m, _sp in ns)) for k, ns in rp.gates),
                       traj.t, traj.x, traj.y, rp.robot.radius))
    return out


__all__ = ["FleetReport", "Unresolved", "Wait", "keep_apart", "kind_of", "runs_of", "waits_at", "with_rests"]
