"""Soak runs of execution by precedence over real Zenoh: a mission service on a loopback bus,
simulated robots that run late and stop on their own (``Behaviour``; the service is told of
neither), and an observer that only reads the robots' own VDA 5050 states and visualization.

``soak_run`` dispatches one patrol and reports what the observer saw: every pair's closest
approach (the states' positions put on one clock by their timestamps, interpolated), whether
the mission finished or stalled (a deadlock), its makespan in the robots' time, how often a
robot was held and how often an order was switched. ``tools/soak_traffic.py`` runs it many
times; the tests run it a few.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from mission.site.nodes import order_of


@dataclass(frozen=True)
class Behaviour:
    """How one robot runs behind its plan: ``slow`` times slower, standing still on its own every
    ``stop_every_s`` (None: never) for ``stop_for_s`` on average (its own seconds), ``seed``."""

    slow: float = 1.0
    stop_every_s: float | None = None
    stop_for_s: float = 20.0
    seed: int = 0

    def sim_options(self) -> dict:
        from mission.sim.motion import OwnStops

        own = OwnStops(self.stop_every_s, self.stop_for_s, self.seed) if self.stop_every_s else None
        return {"slow": self.slow, "stops": own}


@dataclass(frozen=True)
class SoakRun:
    """What the observer saw of one patrol (times in the robots' seconds from the dispatch)."""

    closest: dict  # (robot, robot) -> metres between their reported centres at the closest
    radii: dict  # (robot, robot) -> the sum of their radii, metres
    margin_m: float  # the site's conflict_margin_m
    status: str  # how the mission ended ('finished', ...), or 'stalled' when it did not end in time
    makespan_s: float  # from the first state on the order to the last robot's state saying it is home, done
    planned_s: float  # the plan's: when its last robot arrives home
    holds: int = 0
    switches: int = 0
    reached: dict = field(default_factory=dict)  # robot -> {sequenceId: when its state first named it its last node}
    ends: dict = field(default_factory=dict)  # robot -> when its state first said it was home, done
    plan: object = None  # the mission's plan, as dispatched

    @property
    def contact(self) -> bool:
        """Did two robots come closer than their radii plus half the margin?"""
        return any(d < self.radii[k] + self.margin_m / 2 for k, d in self.closest.items())

    @property
    def deadlock(self) -> bool:
        return self.status == "stalled"


def soak_run(site, behaviour: dict | None = None, speed: float = 10.0, rate_hz: float = 50.0, timeout_s: float | None = None,
             request: dict | None = None) -> SoakRun:
    """One patrol of ``site`` over a fresh loopback bus (see the module docstring);
    ``behaviour``: robot id -> Behaviour (default: as planned)."""
    from mission.service.client import request_mission
    from mission.sim.robot import RobotNode, simulated, limits_of
    from mission.service import MissionService
    from mission.vda.reports import parse_stamp
    from transport.loopback import Bus
    from transport.messages import State, Visualization, decode
    from transport.zenoh import robot_key

    behaviour = behaviour or {}
    bus = Bus()
    service = MissionService(site, bus.service_session, lost_grace_s=max(10.0 / speed, 2.0))
    seen: dict = {r.id: [] for r in site.config.robots}
    orders: dict = {}  # order id -> when a robot's state first named it
    done: dict = {}  # (order id, robot) -> when its state first said it was home with nothing left
    nodes: dict = {}  # (order id, robot, sequenceId) -> when its state first named that node its last
    lock = threading.Lock()
    observer = bus.open()

    def on_report(sample, rid, model):  # (a state, or the position between states, which come on events)
        try:
            msg = decode(model, sample.payload.to_bytes())
        except Exception:
            return
        t = parse_stamp(msg.timestamp)
        if t is not None and msg.agvPosition is not None:
            with lock:
                seen[rid].append((t, msg.agvPosition.x, msg.agvPosition.y))
                if model is not State:
                    return
                if msg.orderId and msg.orderId not in orders:
                    orders[msg.orderId] = t
                if msg.orderId and not msg.nodeStates and not msg.driving and msg.lastNodeId.endswith(":start") and msg.lastNodeSequenceId > 0:
                    done.setdefault((msg.orderId, rid), t)
                nodes.setdefault((msg.orderId, rid, msg.lastNodeSequenceId), t)

    subs = [observer.declare_subscriber(robot_key(r.manufacturer, r.id, topic), lambda s, rid=r.id, m=model: on_report(s, rid, m))
            for r in site.config.robots for topic, model in (("state", State), ("visualization", Visualization))]
    robots = {}
    try:
        for r in site.config.robots:
            sim = simulated(site, r.id, speed=speed, **behaviour.get(r.id, Behaviour()).sim_options())
            # a position at every look (rate_hz of wall time), as dense as the states it watched before they came on events
            robots[r.id] = RobotNode(bus.open(), sim, rate_hz=rate_hz, limits=limits_of(r), visualization_hz=rate_hz / speed)
        time.sleep(0.3)
        t0 = time.time()
        reply = request_mission(bus.open(), site.config.site, request or {})
        mid = reply["mission_id"]
        plan = service.core.plans[mid]
        ended = service.wait_finished(mid, timeout_s if timeout_s is not None else _budget(plan, behaviour, speed))
        t_end = time.time()
        deadline = t_end + 3.0  # (the observer hears each robot's last state a little after the service)
        while ended and time.time() < deadline and len([1 for (o, r) in done if o == order_of(mid, r)]) < len(plan.robots):
            time.sleep(0.05)
        counts = dict(service.core.passage.counts)
    finally:
        for s in subs:
            s.undeclare()
        for node in robots.values():
            node.close()
        service.close()
        bus.close()
    with lock:
        tracks = {rid: np.array(sorted(v)) for rid, v in seen.items() if v}  # (states and visualization, on one clock)
    return _result(site, plan, mid, ended, speed, t0, t_end, tracks, orders, done, nodes, counts)


def _budget(plan, behaviour: dict, speed: float) -> float:
    """How long (wall seconds) a patrol of ``plan`` may take with the robots' ``behaviour``."""
    planned = max(rp.timed.stops[-1].eta_s for rp in plan.robots)
    slowest = max((b.slow for b in behaviour.values()), default=1.0)
    stops = sum(b.stop_for_s * 1.5 * (planned * slowest / b.stop_every_s + 1) for b in behaviour.values() if b.stop_every_s)
    return (3.0 * planned * slowest + stops) / speed + 30.0


def _result(site, plan, mid: str, ended: bool, speed: float, t0: float, t_end: float, tracks: dict, orders: dict, done: dict,
            nodes: dict, counts: dict) -> SoakRun:
    """What a soak's observer saw, in the robots' time: closest approaches, makespan, nodes reached."""
    radius = {r.id: r.radius for r in site.config.robots}
    closest, radii = {}, {}
    ids = sorted(tracks)
    for k, a in enumerate(ids):
        for b in ids[k + 1:]:
            closest[(a, b)] = closest_approach(tracks[a], tracks[b])
            radii[(a, b)] = radius[a] + radius[b]
    ends = [t for (o, r), t in done.items() if o == order_of(mid, r)]
    named = [orders[o] for o in (order_of(mid, rp.robot.id) for rp in plan.robots) if o in orders]  # (when the mission's orders were first named)
    makespan = (max(ends) - min(named)) * speed if ended and ends and named else (t_end - t0) * speed
    begin = min(named, default=t0)
    reached = {}
    for (o, rid, seq), t in nodes.items():
        if o == order_of(mid, rid):
            reached.setdefault(rid, {})[seq] = (t - begin) * speed
    planned = max(rp.timed.stops[-1].eta_s for rp in plan.robots)
    return SoakRun(closest, radii, site.config.planner.conflict_margin_m, "finished" if ended else "stalled", makespan, planned,
                   counts.get("holds", 0), counts.get("switches", 0), reached,
                   {rid: (t - begin) * speed for (o, rid), t in done.items() if o == order_of(mid, rid)}, plan)


def lateness(run: SoakRun, robot: str) -> tuple[float, float]:
    """(how late ``robot`` finished against the plan, the most the robots it waited for were
    late at the marks that let it go), robot seconds: a robot held behind a late one should
    lose no more than that one's delay."""
    from mission.vda.orders import order_nodes

    plan = run.plan
    rp = next(rp for rp in plan.robots if rp.robot.id == robot)
    own = run.ends.get(robot, float("inf")) - rp.timed.stops[-1].eta_s
    waited = 0.0
    for _node, needs in rp.gates:
        for other, m, _space in needs:
            orp = next(r for r in plan.robots if r.robot.id == other)
            mark = order_nodes(orp)[m]
            planned = _timeline_eta(orp, mark)
            seen = run.reached.get(other, {}).get(mark.seq)
            if seen is not None:
                waited = max(waited, seen - planned)
    return own, waited


def _timeline_eta(rp, node) -> float:
    """When the plan's timeline (its waits included) reaches ``node`` (an OrderNode)."""
    from mission.traffic.routes import passing

    if node.stop is not None and node.stop >= 0:
        return rp.timed.stops[node.stop].eta_s
    return passing(rp.timed.trajectory, node.s_m)


def closest_approach(a: np.ndarray, b: np.ndarray) -> float:
    """The least distance between two tracks (t, x, y rows), each interpolated onto the other's
    times within the span both cover."""
    lo, hi = max(a[0, 0], b[0, 0]), min(a[-1, 0], b[-1, 0])
    ts = np.unique(np.concatenate([a[:, 0], b[:, 0]]))
    ts = ts[(ts >= lo) & (ts <= hi)]
    if len(ts) == 0:
        return float("inf")
    ax, ay = np.interp(ts, a[:, 0], a[:, 1]), np.interp(ts, a[:, 0], a[:, 2])
    bx, by = np.interp(ts, b[:, 0], b[:, 1]), np.interp(ts, b[:, 0], b[:, 2])
    return float(np.hypot(ax - bx, ay - by).min())
