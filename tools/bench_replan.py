#!/usr/bin/env python3
"""Live re-plans (issue 37, item 4): on a running 200-point, 3-robot patrol, the time from an
event to the new orders on the bus. The service, the simulated robots and this tool's watching
session run in this process, each on its own Zenoh session on loopback (``transport.loopback``).
Each run is a fresh patrol on the same generated site (300 m x 200 m: gen_site's 120 m x 80 m
default has room for 40 points); once every robot has reached its first stop, the events follow
one another, each on another robot still driving (turned over from run to run), each once the
last has settled (no re-plan running, every robot's state echoing its latest order or refusing it):

1. ``blockage``: a small square across the robot's next legs (--ahead-m along its route past its
   next node, clear of points and starts, where it can on no other robot's route still to drive),
   added through the service's blockages queryable; timed from the request, sent on a Zenoh
   session opened just before (its opening, ``session_open_s``, is not in the time).
2. ``lost``: the robot's session closed abruptly (no OFFLINE), so its liveliness goes; after the
   service's grace (--grace) its points go to the others; timed from the close (and from the
   loss of its liveliness token as this tool saw it).
3. ``refused``: the robot refuses the next route update it gets (this tool wraps its simulated
   vehicle's ``accept_order``: an ``orderUpdateError`` in its state, as a vehicle reports one),
   an operator's update of its patrol, its own points again; timed from the state carrying the refusal.

For each: the time to the first new re-plan order (``update``) of each robot it touches (a
subscriber on the robots' order keys notes each order's arrival and orderUpdateId); who got new
orders; whether the others got no new orderUpdateId (yes/no, the counts by kind: ``update``, a
base ``extend``ed at a gate, ``resent``); the service's own parts of each re-plan (its turn, the
``NotYet`` waits for acks, the plan's ``stages``, the dispatch), read by wrapping methods of this
service instance (its code unchanged). Progress on stderr, a summary (or --json) on stdout.

    python tools/bench_replan.py [--runs 3] [--resolution 0.1] [--speed 20] [--state-hz 10] [--grace 1.0] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench_common import given_site, patrol_site_args
from bench_replan_report import EVENTS, brief, print_summary, summary
from mission.service import MissionService
from mission.service import core as c
from mission.service.client import request_blockages, request_mission
from mission.service.updates import NotYet
from mission.sim.robot import RobotNode, limits_of, simulated
from mission.site.loading import load_site
from mission.site.nodes import is_point
from mission.vda.orders import order_nodes
from mission.vda.reports import refused_updates
from planner.errors import PlanningError
from transport.keys import alive_pattern, parse_alive_key, robot_key
from transport.loopback import Bus
from transport.messages import Error, ErrorReference
from transport.zenoh import sample_is_put

WAIT_S = 300.0  # the longest an event's new orders are waited for


def say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)


def wait_until(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not (value := cond()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.02)
    return value


@dataclass
class Seen:
    """What the tool's own session saw on the bus: every order (arrival, robot, orderUpdateId),
    the first state carrying each refusal, and when each robot's liveliness token went."""

    orders: list = field(default_factory=list)  # (monotonic time, robot, orderUpdateId)
    refusals: dict = field(default_factory=dict)  # (robot, orderUpdateId) -> monotonic time
    gone: dict = field(default_factory=dict)  # robot -> monotonic time
    cleared: list = field(default_factory=list)  # (monotonic time, robot) of each order the service deleted
    said: list = field(default_factory=list)  # (robot, orderUpdateId, errorDescription) of each refusal, in turn
    robot_log: list = field(default_factory=list)  # what the simulated robots logged (each order taken or not, and why)

    def on_order(self, robot: str, sample) -> None:
        data = sample.payload.to_bytes()
        if data:
            self.orders.append((time.monotonic(), robot, int(json.loads(data)["orderUpdateId"])))
        else:  # (the service cleared the cached order: the robot is out of the mission)
            self.cleared.append((time.monotonic(), robot))

    def on_state(self, robot: str, sample) -> None:
        data = sample.payload.to_bytes()
        if b'"errorReferences"' not in data:  # (no error in it: not parsed, to spare the process the service runs in)
            return
        for err in json.loads(data).get("errors", ()):
            for ref in err.get("errorReferences", ()):
                if ref["referenceKey"] == "orderUpdateId" and (robot, int(ref["referenceValue"])) not in self.refusals:
                    self.refusals[(robot, int(ref["referenceValue"]))] = time.monotonic()
                    self.said.append((robot, int(ref["referenceValue"]), err.get("errorDescription", "")))

    def on_alive(self, sample) -> None:
        if not sample_is_put(sample):
            self.gone.setdefault(parse_alive_key(str(sample.key_expr)), time.monotonic())

    def latest(self, robot: str) -> int:
        return max((u for _t, r, u in list(self.orders) if r == robot), default=-1)

    def new(self, robot: str, t0: float, above: int) -> list:
        """(arrival, orderUpdateId) of the robot's orders seen since ``t0`` with an id over ``above``."""
        return [(t, u) for t, r, u in list(self.orders) if r == robot and t >= t0 and u > above]


@dataclass
class Probe:
    """The service's own timings, read by wrapping methods of its instance (``instrument``)."""

    kinds: dict = field(default_factory=dict)  # (robot, orderUpdateId) -> update / extend / resent / dispatch
    replans: list = field(default_factory=list)  # one dict per Dispatcher.replan call, in the order they ended
    running: int = 0  # replan calls under way
    started: int = 0  # replan calls so far
    counting: threading.Lock = field(default_factory=threading.Lock)
    refuse: set = field(default_factory=set)  # robots that refuse the next route update they get
    local: threading.local = field(default_factory=threading.local)

    def kind(self, robot: str, update_id: int) -> str:
        return self.kinds.get((robot, update_id), "?")

    def add(self, key: str, seconds: float) -> None:
        """Count ``seconds`` to ``key`` of the re-plan this thread runs, if it runs one."""
        rec = getattr(self.local, "rec", None)
        if rec is not None:
            rec[key] = rec.get(key, 0.0) + seconds


def instrument(service, probe: Probe) -> None:
    """Wrap ``Outbox.publish``, ``Dispatcher.replan`` / ``dispatch``, ``RouteUpdates.begin`` and
    ``Recorder.planned`` of this service instance (its code unchanged) to note what each order
    sent is and how long each re-plan's parts take."""
    publish, replan, dispatch, begin = service.outbox.publish, service.dispatcher.replan, service.dispatcher.dispatch, service.core.updates.begin
    planned = service.recorder.planned

    def on_publish(mission_id, sent, ids, kind):
        for rp in sent:
            probe.kinds.setdefault((rp.robot.id, ids[rp.robot.id]), kind)  # (a resend keeps the kind of the order it repeats)
        t = time.monotonic()
        try:
            return publish(mission_id, sent, ids, kind)
        finally:
            probe.add("publish_s", time.monotonic() - t)

    def on_planned(*args, **kw):
        t = time.monotonic()
        try:
            return planned(*args, **kw)
        finally:
            probe.add("record_s", time.monotonic() - t)

    def on_replan(mission_id, points, robots, *args, **kw):
        rec = probe.local.rec = {"t0": time.monotonic(), "robots": list(robots), "not_yet": 0}
        with probe.counting:
            probe.running, probe.started = probe.running + 1, probe.started + 1
        try:
            plan = replan(mission_id, points, robots, *args, **kw)
            rec["planned"] = [rp.robot.id for rp in plan.robots]
            rec["stages"] = {k: round(v, 3) for k, v in plan.stages_s.items()}
            return plan
        except Exception as exc:
            rec["error"] = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            rec["t_end"] = time.monotonic()
            probe.replans.append(rec)
            probe.local.rec = None
            with probe.counting:
                probe.running -= 1

    def on_begin(*args, **kw):
        rec = getattr(probe.local, "rec", None) or {}
        rec.setdefault("t_begin", time.monotonic())
        try:
            out = begin(*args, **kw)
        except NotYet:
            rec["not_yet"] = rec.get("not_yet", 0) + 1
            raise
        rec["t_begun"] = time.monotonic()
        return out

    def on_dispatch(plan, *args, **kw):
        rec = getattr(probe.local, "rec", None) or {}
        rec.setdefault("t_dispatch", time.monotonic())
        try:
            return dispatch(plan, *args, **kw)
        finally:
            rec["t_sent"] = time.monotonic()

    service.outbox.publish, service.dispatcher.replan, service.dispatcher.dispatch = on_publish, on_replan, on_dispatch
    service.core.updates.begin, service.recorder.planned = on_begin, on_planned


def refusing(node: RobotNode, probe: Probe) -> None:
    """The node's simulated vehicle refuses the next route update (``update``) it gets while
    its robot is in ``probe.refuse``, as a vehicle does that finds an update it cannot drive."""
    sim, take = node.sim, node.sim.accept_order

    def accept(order, now):
        cur = sim.order
        if (sim.serial in probe.refuse and cur is not None and order.orderId == cur.orderId and order.orderUpdateId > cur.orderUpdateId
                and probe.kind(sim.serial, order.orderUpdateId) == "update"):
            probe.refuse.discard(sim.serial)
            refs = (ErrorReference(referenceKey="orderId", referenceValue=order.orderId),
                    ErrorReference(referenceKey="orderUpdateId", referenceValue=str(order.orderUpdateId)))
            sim.errors = [*sim.errors, Error(errorType="orderUpdateError", errorReferences=refs, errorLevel="WARNING",
                                             errorDescription="bench: this update cannot be driven")][-8:]
            return False
        return take(order, now)

    sim.accept_order = accept


@dataclass
class Patrol:
    """One running patrol: the service, the robots, the tool's watching session."""

    site: object
    bus: Bus
    service: MissionService
    nodes: dict
    seen: Seen
    probe: Probe
    mission: str = ""
    plan_s: float = 0.0
    started: float = field(default_factory=time.monotonic)

    def robots(self) -> list[str]:
        return [r.id for r in self.site.config.robots]

    def running(self) -> list[str]:
        """The mission's robots not finished and not out of it."""
        with self.service.lock:
            return [r for r in self.robots() if (p := self.service.core.progress[r]).mission == self.mission and not p.finished and not p.lost]

    def close(self) -> None:
        for node in self.nodes.values():
            node.close()
        self.service.close(wait_s=1.0)
        self.bus.close()


def start_patrol(site, speed: float, grace_s: float, records: Path, state_hz: float = 10.0) -> Patrol:
    """The service and one simulated robot per robot of the site on a fresh loopback bus, the
    tool's subscribers, and the patrol requested (all points, all robots)."""
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records, resume=False, lost_grace_s=grace_s)
    probe, seen = Probe(), Seen()
    instrument(service, probe)
    watch = bus.open()
    for r in site.config.robots:
        watch.declare_subscriber(robot_key(r.manufacturer, r.id, "order"), lambda s, rid=r.id: seen.on_order(rid, s))
        watch.declare_subscriber(robot_key(r.manufacturer, r.id, "state"), lambda s, rid=r.id: seen.on_state(rid, s))
    watch.liveliness().declare_subscriber(alive_pattern(), seen.on_alive)
    nodes = {r.id: RobotNode(bus.open(), simulated(site, r.id, speed=speed), rate_hz=state_hz, limits=limits_of(r), log=seen.robot_log.append)
             for r in site.config.robots}
    for node in nodes.values():
        refusing(node, probe)
    patrol = Patrol(site, bus, service, nodes, seen, probe)
    time.sleep(1.0)
    t0 = time.monotonic()
    reply = request_mission(bus.open(), site.config.site, {"points": "all", "robots": "all"}, timeout=600)
    patrol.mission, patrol.plan_s = reply["mission_id"], time.monotonic() - t0
    return patrol


def lag(p: Patrol) -> dict:
    """Per robot, how many of its states the service has not handled yet (its last headerId sent
    less the last one the service took: the service behind the robots when it cannot keep up)."""
    with p.service.lock:
        return {r: n.sim.header_id - (st.headerId if (st := p.service.core.progress[r].last_state) else 0) for r, n in p.nodes.items()}


def progress(p: Patrol) -> dict:
    """What the service believes of each robot now (why an update waits: ``NotYet`` while an
    order it sent has not been echoed, ``sent_s_ago``), for an event that failed."""
    with p.service.lock:
        now, core = p.service.clock(), p.service.core
        return {r: {"update_id": pr.update_id, "echoed": pr.last_state.orderUpdateId if pr.last_state else None,
                    "sent_s_ago": None if pr.sent_at is None else round(now - pr.sent_at, 1), "refused": sorted(refused_updates(pr)),
                    "out": pr.dropped or pr.lost} for r in p.robots() if (pr := core.progress[r])}


def settle(p: Patrol, quiet_s: float = 1.0, timeout: float = 30.0) -> None:
    """Until no re-plan runs and every running robot's state echoes its latest order (or it
    refused it), twice ``quiet_s`` apart with no re-plan begun between (one re-plan's failure
    may start another: a robot dropped, its points handed over); after ``timeout`` it goes on."""
    def calm():
        with p.service.lock:
            core = p.service.core
            latest = {r: core.progress[r].update_id for r in p.running()}
            echoed = {r: (st := core.progress[r].last_state) is not None and st.orderUpdateId >= latest[r] for r in latest}
        return p.probe.running == 0 and all(echoed[r] or (r, latest[r]) in p.seen.refusals for r in latest)
    deadline = time.monotonic() + timeout
    try:
        while True:
            wait_until(calm, max(deadline - time.monotonic(), 0.0), "the re-plans to settle and every running robot to echo its latest order")
            started = p.probe.started
            time.sleep(quiet_s)
            if calm() and p.probe.started == started:
                return
    except TimeoutError as exc:
        say(f"{exc}; going on")


def square(x: float, y: float, half: float) -> list:
    return [[x - half, y - half], [x + half, y - half], [x + half, y + half], [x - half, y + half]]


def square_ahead(p: Patrol, rid: str, ahead_m: float, half: float):
    """A square across the robot's route still to drive, past its next node (where an update
    stitches) and ``ahead_m`` on along the route, clear of points and starts; the first of
    those no other robot's route enters, else the first. (polygon, robots whose route enters it)."""
    svc = p.service
    with svc.lock:
        plan, prog = svc.core.plans[p.mission], svc.core.progress[rid]
        st, passed = prog.last_state, {n.id for n in prog.reached}
    rp = next(rp for rp in plan.robots if rp.robot.id == rid)
    traj = rp.timed.trajectory
    since = max((s.eta_s for s in rp.timed.stops if s.id in passed), default=0.0)
    left = np.nonzero(traj.t >= since)[0]
    here = left[int(np.argmin(np.hypot(traj.x[left] - st.agvPosition.x, traj.y[left] - st.agvPosition.y)))]
    nxt = next((n for n in order_nodes(rp) if st.nodeStates and n.seq == st.nodeStates[0].sequenceId), None)
    t_from = max(float(traj.t[here]), nxt.depart_s if nxt is not None else 0.0)
    s_from = float(traj.s[min(int(np.searchsorted(traj.t, t_from)), len(traj.t) - 1)])
    stands = [q.pose[:2] for q in p.site.config.inspection] + [r.start[:2] for r in p.site.config.robots]
    far = np.min([np.hypot(traj.x - x, traj.y - y) for x, y in stands], axis=0) > half * 1.5 + 2.0
    ks = np.nonzero((traj.t >= t_from) & (traj.s >= s_from + ahead_m) & (traj.v > 0.5) & far)[0]
    if not len(ks):
        return None, ()
    first = None
    for k in ks[: 40 * 20: 20]:  # (every 20th sample of the first 800)
        poly = square(float(traj.x[k]), float(traj.y[k]), half)
        with svc.lock:
            entering = c.entering(svc.core, poly).get(p.mission, ())
        first = first or (poly, entering)
        if tuple(entering) == (rid,):
            return poly, entering
    return first


def outcome(p: Patrol, t0: float, t_end: float, affected, baseline: dict) -> dict:
    """What the bus carried between ``t0`` and ``t_end``: per robot, the seconds from ``t0`` to its
    first new re-plan order (``update``), its new orderUpdateIds by kind; who left the mission."""
    first, others, kinds_of = {}, {}, {}
    for rid in p.robots():
        new = [(t, u) for t, u in p.seen.new(rid, t0, baseline[rid]) if t <= t_end]
        replanned = [(t, u) for t, u in new if p.probe.kind(rid, u) == "update"]
        first[rid] = {"s": round(replanned[0][0] - t0, 3), "order_update_id": replanned[0][1]} if replanned else None
        kinds_of[rid] = kinds = dict(Counter(p.probe.kind(rid, u) for _t, u in new))
        if rid not in affected:
            others[rid] = kinds
    with p.service.lock:
        out = {r: (pr.dropped or "lost") for r in p.robots() if (pr := p.service.core.progress[r]).lost}
    return {"affected": sorted(affected), "first_order": {r: first[r] for r in sorted(affected)},
            "others_first_order": {r: first[r] for r in others}, "got_new_orders": sorted(r for r, k in kinds_of.items() if k),
            "new_orders": kinds_of, "others": others, "others_untouched": all(not k for k in others.values()),
            "others_not_replanned": all(not k.get("update") for k in others.values()), "out_of_mission": out,
            "replans": replans_between(p, t0, t_end)}


def replans_between(p: Patrol, t0: float, t_end: float) -> list:
    """The service's re-plans that began in [t0, t_end]: their parts in seconds (the wait for
    its turn, one update per mission at a time; ``begin``, with its NotYet retries as the robots answer;
    the planning; the dispatch, with the plan recorded and the orders built, recorded and put)."""
    out = []
    for rec in (r for r in list(p.probe.replans) if t0 <= r["t0"] <= t_end):
        t = {k: rec.get(k) for k in ("t0", "t_begin", "t_begun", "t_dispatch", "t_sent", "t_end")}
        part = {"robots": rec["robots"], "planned": rec.get("planned", []), "total_s": t["t_end"] - t["t0"],
                "not_yet": rec.get("not_yet", 0), "stages": rec.get("stages", {}), **({"error": rec["error"]} if "error" in rec else {})}
        for key, a, b in (("turn_wait_s", "t0", "t_begin"), ("begin_s", "t_begin", "t_begun"), ("plan_s", "t_begun", "t_dispatch"),
                          ("dispatch_s", "t_dispatch", "t_sent")):
            if t[a] is not None and t[b] is not None:
                part[key] = t[b] - t[a]
        if "t_sent" in rec:
            part.update(record_s=rec.get("record_s", 0.0), publish_s=rec.get("publish_s", 0.0))
        out.append({k: round(v, 3) if isinstance(v, float) else v for k, v in part.items()})
    return out


def await_orders(p: Patrol, t0: float, robots, baseline: dict, timeout: float = WAIT_S) -> None:
    """Until each of ``robots`` has a new re-plan order on the bus since ``t0``, or is out of the
    mission (lost, dropped, finished), or the timeout."""
    def have():
        out = set(robots) - set(p.running())
        return all(r in out or any(p.probe.kind(r, u) == "update" for _t, u in p.seen.new(r, t0, baseline[r])) for r in robots)
    try:
        wait_until(have, timeout, f"new orders for {', '.join(robots)}")
    except TimeoutError as exc:
        say(str(exc))


def ev_blockage(p: Patrol, rid: str, args, tag: str) -> dict:
    # (at least two state periods of driving ahead: the service judges from the robot's last state, as this tool does)
    ahead = max(args.ahead_m, 2.0 * p.site.robot(rid).vmax * args.speed / args.state_hz)
    poly, entering = square_ahead(p, rid, ahead, args.half_m)
    if poly is None:
        return {"event": "blockage", "robot": rid, "skipped": "no place on its route ahead"}
    baseline = {r: p.seen.latest(r) for r in p.robots()}
    say(f"blockage on {rid}'s route at ({poly[0][0] + args.half_m:.1f}, {poly[0][1] + args.half_m:.1f}); "
        f"routes entering it: {', '.join(entering)}")
    t_open = time.monotonic()
    client = p.bus.open()  # (the requester's session, open before it asks, as an operator's console or CLI session is)
    t0 = time.monotonic()
    answer = request_blockages(client, p.site.config.site, {"add": {"id": tag, "polygon": poly, "reason": "bench"}}, timeout=WAIT_S)
    t_reply = time.monotonic()
    updated = sorted({u["robot"] for u in answer["updated"]})
    if set(entering) - set(updated):
        say(f"the service re-planned {', '.join(updated) or 'no robot'}: by its robots' states, the square was behind {rid} already")
    await_orders(p, t0, updated, baseline)
    settle(p)
    out = outcome(p, t0, time.monotonic(), entering, baseline)
    return {"event": "blockage", "robot": rid, "polygon": poly, "ahead_m": round(ahead, 1), "reply_s": round(t_reply - t0, 3), "session_open_s": round(t0 - t_open, 3), "service_updated": updated,
            "unserved": [u["id"] for u in answer["unserved"]], **out}


def ev_refused(p: Patrol, rid: str, args, tag: str) -> dict:
    with p.service.lock:
        points = p.service.core.outstanding([rid])
    baseline = {r: p.seen.latest(r) for r in p.robots()}
    p.probe.refuse.add(rid)
    say(f"{rid} refuses its next route update; an operator's update of its patrol ({len(points)} points) asked")
    t_ask, asks_refused = time.monotonic(), []
    while True:  # (the service may refuse it: an order not echoed yet, NotYet for 10 s; asked again, at most 3 times)
        try:
            request_mission(p.bus.open(), p.site.config.site, {"mission_id": p.mission, "robots": [rid], "points": points}, timeout=WAIT_S)
            break
        except PlanningError as exc:
            asks_refused.append({"after_s": round(time.monotonic() - t_ask, 3), "why": str(exc), "progress": progress(p)})
            say(f"the update was refused: {exc}")
            if len(asks_refused) == 3:
                raise
    refused = wait_until(lambda: next(((u, t) for (r, u), t in list(p.seen.refusals.items()) if r == rid and t >= t_ask
                                       and p.probe.kind(rid, u) == "update"), None), 60, f"{rid}'s refusal")
    uid, t_ref = refused
    with p.service.lock:  # (what the service had sent by then is none of the refusal's doing)
        base2 = {**{r: p.service.core.progress[r].update_id for r in p.robots()}, rid: uid}
    await_orders(p, t_ref, [rid], base2)
    settle(p)
    out = outcome(p, t_ref, time.monotonic(), [rid], base2)
    sent_at = next((t for t, r, u in p.seen.orders if r == rid and u == uid), t_ask)
    out["dropped_s"] = next((round(t - t_ref, 3) for t, r in p.seen.cleared if r == rid and t >= t_ref), None)  # (its order cleared)
    return {"event": "refused", "robot": rid, "refused_update": uid, "ask_to_refused_order_s": round(sent_at - t_ask, 3),
            "refused_order_to_refusal_s": round(t_ref - sent_at, 3), "asks_refused": asks_refused, **out}


def ev_lost(p: Patrol, rid: str, args, tag: str) -> dict:
    others = [r for r in p.running() if r != rid]
    baseline = {r: p.seen.latest(r) for r in p.robots()}
    node = p.nodes[rid]
    say(f"{rid} lost: its session closed abruptly; its points go to {', '.join(others)} after the {args.grace:g} s grace")
    t0 = time.monotonic()
    node.mute(1e9)  # (no state after this one)
    node.session.close()
    await_orders(p, t0, others, baseline)
    settle(p)
    out = outcome(p, t0, time.monotonic(), others, baseline)
    gone = p.seen.gone.get(rid)
    out["from_liveliness_loss"] = {r: (round(v["s"] - (gone - t0), 3) if v and gone else None) for r, v in out["first_order"].items()}
    return {"event": "lost", "robot": rid, "grace_s": args.grace, "close_to_liveliness_loss_s": round(gone - t0, 3) if gone else None,
            "lost_robot_orders": [p.probe.kind(rid, u) for _t, u in p.seen.new(rid, t0, baseline[rid])],
            **out}


def one_run(site, args, k: int, records: Path) -> tuple[dict, list]:
    """A fresh patrol, its events each on another robot still driving (turned over by run
    ``k``): (what the run was, the events' results)."""
    say(f"run {k + 1}: starting the service and {len(site.config.robots)} robots, asking for the patrol")
    p = start_patrol(site, args.speed, args.grace, records / f"run{k + 1}", args.state_hz)
    results, used = [], []
    try:
        say(f"run {k + 1}: mission {p.mission} planned and answered in {p.plan_s:.1f} s")
        t0 = time.monotonic()
        first = {rp.robot.id: next(s for s in rp.stop_ids if is_point(s)) for rp in p.service.core.plans[p.mission].robots}
        wait_until(lambda: all(any(n.id == first[r] for n in p.service.core.progress[r].reached) for r in first), WAIT_S,
                   "every robot at its first stop")
        info = {"run": k + 1, "mission": p.mission, "plan_s": round(p.plan_s, 3), "first_stops_s": round(time.monotonic() - t0, 3)}
        settle(p)
        ids = p.robots()
        for j, name in enumerate(args.events):
            turn = [ids[(k + j + i) % len(ids)] for i in range(len(ids))]
            rid = next((r for r in turn if r in p.running() and r not in used), None)
            if rid is None:
                results.append({"event": name, "run": k + 1, "skipped": "no robot still driving that no event has had"})
                continue
            used.append(rid)
            behind = lag(p)
            try:
                res = {"blockage": ev_blockage, "refused": ev_refused, "lost": ev_lost}[name](p, rid, args, f"bench-{k + 1}-{j + 1}")
            except (PlanningError, TimeoutError) as exc:  # (the service refused what was asked, or never did it)
                res = {"event": name, "robot": rid, "failed": f"{type(exc).__name__}: {exc}", "progress": progress(p)}
                p.probe.refuse.discard(rid)
            res["run"], res["service_behind_states"] = k + 1, behind
            say(f"run {k + 1}: {name}: " + brief(res))
            results.append(res)
        info["refusals"] = [list(x) for x in p.seen.said]  # (every refusal a robot's state carried in the run)
        info["orders_not_taken"] = [line for line in p.seen.robot_log if "not taken" in line]
        info["orders_taken"] = sum(1 for line in p.seen.robot_log if line.endswith(" taken"))
        info["robots"] = {r: {"received": dict(n.received), "bad_messages": n.bad_messages, "failures": n.failures,
                              "update_id": n.sim.order.orderUpdateId if n.sim.order else None,
                              "service_update_id": p.service.core.progress[r].update_id} for r, n in p.nodes.items()}
        info["patrol_s"] = round(time.monotonic() - t0, 3)
        info["states_handled_per_s"] = round(p.service.counts["states"] / (time.monotonic() - p.started), 1)
        info["states_sent_per_s"] = round(len(p.nodes) * args.state_hz, 1)
    finally:
        p.close()
    return info, results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    patrol_site_args(ap)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--speed", type=float, default=20.0, help="the simulated robots' time factor")
    ap.add_argument("--state-hz", type=float, default=10.0, help="each robot's states per second (patrol robot's default: 10)")
    ap.add_argument("--grace", type=float, default=1.0, help="the service's lost_grace_s")
    ap.add_argument("--ahead-m", type=float, default=5.0, help="the blockage this far along the route past the robot's next node "
                    "(at least two state periods of driving)")
    ap.add_argument("--half-m", type=float, default=1.0, help="half the blockage square's side")
    ap.add_argument("--events", default=",".join(EVENTS), help="which, in this order, comma-separated")
    ap.add_argument("--log", help="the service's log (patrol.service, INFO and up) into this file")
    ap.add_argument("--json", action="store_true", help="the results as JSON on stdout (the summary on stderr)")
    args = ap.parse_args(argv)
    args.events = [e for e in args.events.split(",") if e]
    if set(args.events) - set(EVENTS):
        ap.error(f"--events: one or more of {', '.join(EVENTS)}")
    if args.log:
        handler = logging.FileHandler(args.log)
        handler.setFormatter(logging.Formatter("%(asctime)s %(threadName)s %(message)s"))
        logging.getLogger("patrol.service").addHandler(handler)
        logging.getLogger("patrol.service").setLevel(logging.INFO)
    with tempfile.TemporaryDirectory(prefix="bench-replan-") as tmp:
        path = given_site(args, tmp, say)
        site = load_site(path)
        runs, results = [], []
        for k in range(args.runs):
            info, res = one_run(site, args, k, Path(tmp) / "missions")
            runs.append(info)
            results += res
        summ = summary(results)
    with contextlib.redirect_stdout(sys.stderr) if args.json else contextlib.nullcontext():  # (with --json: the summary on stderr)
        print_summary(site, args, runs, summ)
    if args.json:
        print(json.dumps({"site": site.config.site, "cells": [site.grid.cols, site.grid.rows], "resolution": site.grid.resolution, "speed": args.speed,
                          "state_hz": args.state_hz, "grace_s": args.grace, "runs": runs, "summary": summ, "events": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
