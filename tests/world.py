"""The mission service's pure core and simulated robots in simulated time, without sockets,
with what the adapter does for the core's decisions done here: orders and instant actions
delivered to the robots (orders kept for a robot whose link is down, as the publisher's cache
keeps them; instant actions lost), route updates planned at once (``Replan``, the robot sent
home after a loss, the stop before a blockage with no way round), grace periods run out in
simulated time. Everything seen is kept: the core's decisions with their time, the robots'
own states (the truth the invariants compare with), and per mission the messages its record
would hold (its plans, orders, the states it took, its events, its readings), for the audit's
own checks (``mission.audit.check.robot_faults``, ``mission.results.audit.regraded``).

The operations (``World.do``) are what the property test sequences draw from: requests (new
or the same again), steps of time, cancels, pauses and resumes, robots lost and back, refused
orders, blockages, and states that come late, twice, or stale (a new order named with the
last node of the one before, before the robot listed any of its nodes).
"""

from __future__ import annotations

import json
from dataclasses import replace

from mission.audit.check import robot_faults
from mission.errors import ConfigError, PlanningError, RequestError
from mission.audit.log import EVENTS_TOPIC, PLAN_TOPIC, READINGS_TOPIC, reading_doc
from mission.site.nodes import order_of
from mission.planning.plan import plan_site
from mission.results.audit import regraded
from mission.sim.robot import simulated
from mission.service import core as c
from mission.service.common import merged
from mission.service.updates import NotYet
from mission.vda.orders import build_order
from transport.keys import robot_key
from transport.messages import InstantActions, timestamp

NOW = 1_800_000_000.0  # service time at the world's start
GRACE_S = 10.0
NOT_YET_STEPS = 6  # a re-plan whose robots have not reported on their orders yet is tried again at this many next steps


class Contents:
    """What a mission's record would hold, as ``transport.record.read`` gives it: ``messages`` of
    (topic, sequence, log time ns, bytes)."""

    def __init__(self):
        self.messages: list = []


class World:
    """See the module docstring. ``site``: a loaded Site; ``dt``: seconds per step."""

    def __init__(self, site, dt: float = 2.0, told: dict | None = None, planner=plan_site):
        self.site, self.dt, self.plan_site = site, dt, planner  # (planner: plan_site, or one that remembers its plans)
        self.core = c.ServiceCore(tuple((r.id, r.manufacturer) for r in site.config.robots), release_s=site.config.planner.release_ahead_s,
                                  bounds=site.grid.world_bounds, points={p.id: p for p in site.config.inspection})
        self.sims = {r.id: simulated(site, r.id, told or {}, speed=1.0) for r in site.config.robots}
        self.homes = {r.id: r.start for r in site.config.robots}
        self.t = 0.0
        self.headers = {rid: 0 for rid in self.sims}
        self.down: set = set()  # robots whose link is down: neither their states nor their liveliness are heard
        self.grace: dict = {}  # robot -> when its grace period began
        self.cached: dict = {}  # robot -> (order, trajectory) last published (what a robot gets on its return)
        self.refusing: set = set()  # robots that refuse the next order they get
        self.decisions: list = []  # (t, decision)
        self.truth: dict = {rid: [] for rid in self.sims}  # robot -> (t, orderId, lastNodeId, lastNodeSequenceId, nodes ahead)
        self.sent_states: dict = {rid: [] for rid in self.sims}  # robot -> the states it sent, in order
        self.records: dict = {}  # mission id -> Contents
        self.encoded: dict = {}  # mission id -> its robot plans' JSON written last (``Plan.to_json``'s known)
        self.closed: set = set()  # missions whose record is closed (their end applied)
        self.replans: list = []  # (Replan, tries left)
        self.blockages: dict = {}  # id -> polygon
        self.requests = 0
        self.last_request = None
        self.faults: list = []  # what broke an invariant as it happened
        # every mission's plan, dispatch time and points asked, as the core held them: the core
        # forgets a mission once its robots are on the next (ServiceCore.forget_ended), the checks do not
        self.plans: dict = {}
        self.started: dict = {}
        self.requested: dict = {}

    # --- the operations ------------------------------------------------------------------------
    def do(self, op: tuple) -> None:
        kind, *args = op
        getattr(self, "op_" + kind)(*args)

    def op_request(self, points, robots) -> None:
        """A patrol asked for (the service refuses robots out on a mission)."""
        self.last_request = (points, robots)
        robots = sorted(robots) if robots != "all" else "all"
        ids = [r.id for r in self.site.config.robots] if robots == "all" else robots
        if self.core.busy(ids):
            return
        self.requests += 1
        starts = c.where(self.core, ids, self.homes)
        try:
            plan = self.plan_site(self.site, points=points, robots=robots, label=f"request {self.requests}", starts=starts or None,
                             blockages=tuple(sorted(self.blockages.items())))
        except (ConfigError, PlanningError):
            return
        self.dispatch(plan)

    def op_again(self) -> None:
        """The same request as the last one."""
        if self.last_request is not None:
            self.op_request(*self.last_request)

    def op_update(self, keep: int) -> None:
        """An operator's route update of the running mission: every point of it but its ``keep``-th
        last one still to do (taken out), or the same points when it has none left."""
        mission = self._running()
        if mission is None:
            return
        left = self.core.outstanding([rp.robot.id for rp in self.core.plans[mission].robots])
        points = [p for k, p in enumerate(left) if k != len(left) - 1 - keep % max(len(left), 1)]
        gone = self.core.updates.withdrawn(mission, points, "all")
        try:
            self._update(mission, points, "all")
        except (ConfigError, PlanningError, RequestError):
            return
        self.core.findings.withdraw(mission, gone)

    def op_step(self, n: int = 1) -> None:
        for _ in range(n):
            self.step()

    def op_cancel(self) -> None:
        mission = self._running()
        if mission is not None:
            try:
                self.apply(self.core.operator.cancel(mission, "all"))
            except RequestError:
                pass

    def op_pause(self, robot: str) -> None:
        self.apply(self.core.operator.pause([robot]))

    def op_resume(self, robot: str) -> None:
        self.apply(self.core.operator.resume([robot]))

    def op_lose(self, robot: str) -> None:
        """Its link goes down: its liveliness token goes, its states are not heard."""
        if robot not in self.down:
            self.down.add(robot)
            self.apply(self.core.losses.alive(robot, False, GRACE_S, robot in self.grace))

    def op_back(self, robot: str) -> None:
        """Its link comes back: liveliness, ONLINE, and the order cached for it."""
        if robot in self.down:
            self.down.discard(robot)
            self.apply(self.core.losses.alive(robot, True, GRACE_S, robot in self.grace))
            if robot in self.cached:
                self._deliver(robot, *self.cached[robot])
            self.apply(self.core.online(robot, "conn"))

    def op_refuse(self, robot: str) -> None:
        """It refuses the next order or update it gets."""
        self.refusing.add(robot)

    def op_block(self, k: int) -> None:
        """A blockage across the route a running robot has still to drive (its ``k``-th planned sample ahead)."""
        mission = self._running()
        if mission is None:
            return
        plan = self.core.plans[mission]
        rp = plan.robots[k % len(plan.robots)]
        traj = rp.timed.trajectory
        j = (k * 37) % len(traj.t)
        x, y, h = float(traj.x[j]), float(traj.y[j]), 0.6
        ident = f"b{len(self.blockages) + 1}"
        self.blockages[ident] = ((x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h))
        self._replan_around(ident, self.blockages[ident])

    def op_unblock(self) -> None:
        for ident in sorted(b for b in self.blockages if not b.startswith("lost-")):
            del self.blockages[ident]
            self.apply(self.core.passage.cleared(ident))

    def op_late(self, robot: str, back: int) -> None:
        """One of its states of ``back`` steps ago comes again, late (its headerId is old)."""
        sent = self.sent_states[robot]
        if len(sent) > back and robot not in self.down:
            self._hear(robot, sent[-1 - back])

    def op_twice(self, robot: str) -> None:
        """Its latest state comes again under a new headerId (a repeat over another path)."""
        sent = self.sent_states[robot]
        if sent and robot not in self.down:
            self.headers[robot] += 1
            self._hear(robot, sent[-1].model_copy(update={"headerId": self.headers[robot]}))

    def op_stale(self, robot: str) -> None:
        """A state naming its newest order with the last node of the order before and no nodes
        listed (as a robot that has not yet taken up the order in its reports might send)."""
        prog = self.core.progress[robot]
        sent = self.sent_states[robot]
        if not sent or robot in self.down or not prog.order_id or prog.acked >= 0:
            return
        before = [s for s in sent if s.orderId and s.orderId != prog.order_id]
        if not before:
            return
        last = before[-1]
        self.headers[robot] += 1
        st = sent[-1].model_copy(update={"headerId": self.headers[robot], "orderId": prog.order_id, "orderUpdateId": prog.update_id,
                                         "lastNodeId": last.lastNodeId, "lastNodeSequenceId": last.lastNodeSequenceId,
                                         "nodeStates": (), "edgeStates": (), "driving": False, "actionStates": ()})
        self._hear(robot, st)

    # --- time --------------------------------------------------------------------------------
    def step(self) -> None:
        self.t += self.dt
        for rid, since in sorted(self.grace.items()):
            if self.t - since >= GRACE_S:
                del self.grace[rid]
                self.apply(self.core.losses.grace_over(rid, GRACE_S, NOW + self.t))
        self.replans, waiting = [], self.replans
        for d, tries in waiting:
            self._replan(d, tries)
        for rid, sim in self.sims.items():
            self.headers[rid] += 1
            st = sim.state(self.t, timestamp(NOW + self.t)).model_copy(update={"headerId": self.headers[rid]})
            self.sent_states[rid].append(st)
            self.truth[rid].append((self.t, st.orderId, st.lastNodeId, st.lastNodeSequenceId, tuple(n.sequenceId for n in st.nodeStates)))
            if rid not in self.down:
                self._hear(rid, st)

    def settle(self, limit_s: float = 3000.0) -> bool:
        """Every robot back, resumed, blockages cleared, time run until every mission ended (or ``limit_s``)."""
        for rid in sorted(self.down):
            self.op_back(rid)
        self.refusing.clear()
        self.op_unblock()
        self.apply(self.core.operator.resume(sorted(self.core.operator.paused)))
        end = self.t + limit_s
        while self.t < end:
            if all(m in self.core.ended for m in self.core.plans) and not self.replans:
                return True
            self.step()
        return all(m in self.core.ended for m in self.core.plans)

    # --- what the adapter does -----------------------------------------------------------------
    def _hear(self, rid: str, st) -> None:
        out = self.core.state(rid, st, "conn", NOW + self.t)
        took = next((d.mission for d in out if isinstance(d, c.Record)), "")
        if took:
            self._write(took, robot_key(st.manufacturer, rid, "state"), st.model_dump_json(exclude_none=True).encode())
        for d in out:
            if isinstance(d, c.Note) and d.kind == "reached":
                self._check_reached(rid, d, st)
        self.apply(out)

    def _check_reached(self, rid: str, note, st) -> None:
        """A stop counts as reached only from a state of the robot's own order in that mission,
        and only once the robot truly stood there (its own states said so)."""
        node = note.text.split(" ")[0]
        if st.orderId != order_of(note.mission, rid):
            self.faults.append(f"t={self.t}: {rid} {node} reached from a state of order {st.orderId!r}, not {order_of(note.mission, rid)!r}")
            return
        prog = self.core.progress[rid]
        seq = next((n.seq for n in prog.reached if n.id == node), None)
        truly = any(o == st.orderId and last >= seq and not any(a <= seq for a in ahead)
                    for _t, o, _n, last, ahead in self.truth[rid]) if seq is not None else False
        if not truly:
            self.faults.append(f"t={self.t}: {rid} {node} (sequenceId {seq}) reached before the robot stood there")

    def dispatch(self, plan, update: bool = False) -> None:
        sent = plan.robots
        if update:
            plan = merged(self.core.plans[plan.mission_id], plan)
        ids = self.core.dispatched(plan, sent, update, NOW + self.t)
        self.plans[plan.mission_id], self.started[plan.mission_id] = plan, self.core.started[plan.mission_id]
        self.requested[plan.mission_id] = self.core.findings.requested[plan.mission_id]  # (the same dict: withdrawn and added points follow)
        self._write(plan.mission_id, PLAN_TOPIC, plan.to_json(self.encoded.setdefault(plan.mission_id, {})).encode())  # (as the record does)
        for rp in sent:
            self._send(plan.mission_id, rp, ids[rp.robot.id])

    def _send(self, mission: str, rp, update_id: int) -> None:
        rid = rp.robot.id
        prog = self.core.progress[rid]
        through = prog.through if prog.through >= 0 else self.core.passage.first_through(mission, rp, NOW + self.t)
        order, traj = build_order(rp, mission, update_id, 1, timestamp(NOW + self.t), self.site.config.site,
                                  from_node=prog.from_node if prog.through >= 0 else 0, through=through)
        self._write(mission, robot_key(rp.robot.manufacturer, rid, "order"), order.model_dump_json(exclude_none=True).encode())
        self.cached[rid] = (order, traj)
        if rid not in self.down:
            self._deliver(rid, order, traj)

    def _deliver(self, rid: str, order, traj) -> None:
        sim = self.sims[rid]
        if rid in self.refusing:
            self.refusing.discard(rid)
            sim._refuse("validationError", order, "refused for the test")
            return
        sim.accept_trajectory(traj, self.t)  # (first, as the service sends them: a route update is refused without its trajectory)
        sim.accept_order(order, self.t)

    def apply(self, decisions) -> None:
        for d in decisions:
            self.decisions.append((self.t, d))
            if isinstance(d, (c.Extend, c.Resend)):
                rp = next(rp for rp in self.core.plans[d.mission].robots if rp.robot.id == d.robot)
                self._send(d.mission, rp, d.update_id)
            elif isinstance(d, c.Instant):
                if d.robot not in self.down:
                    sim = self.sims[d.robot]
                    msg = InstantActions(headerId=1, timestamp=timestamp(NOW + self.t), manufacturer=sim.manufacturer, serialNumber=sim.serial,
                                         actions=tuple({"actionType": k, "actionId": a, "blockingType": "HARD"} for k, a in d.actions))
                    sim.instant_actions(msg.actions, self.t)
            elif isinstance(d, c.ClearOrder):
                self.cached.pop(d.robot, None)
            elif isinstance(d, c.StartGrace):
                self.grace[d.robot] = self.t  # (started, or again from a state heard without liveliness)
            elif isinstance(d, c.StopGrace):
                self.grace.pop(d.robot, None)
            elif isinstance(d, c.Refusal):
                self.apply(self.core.losses.after_refusal(d))
            elif isinstance(d, c.Replan):
                self._replan(d, NOT_YET_STEPS)
            elif isinstance(d, c.Reserve):
                self.blockages[f"lost-{d.robot}"] = d.polygon
            elif isinstance(d, c.Unreserve):
                self.blockages.pop(f"lost-{d.robot}", None)
            elif isinstance(d, c.Graded):
                doc = reading_doc(d.robot, d.reading, d.grade, d.final)
                self._write(d.mission, READINGS_TOPIC, json.dumps(doc).encode())
            elif isinstance(d, c.Note):
                self._write(d.mission, EVENTS_TOPIC, json.dumps({"kind": d.kind, "robot": d.robot, "text": d.text}).encode())
            elif isinstance(d, c.Ended):
                self.closed.add(d.mission)

    def _write(self, mission: str, topic: str, data: bytes) -> None:
        if mission and mission not in self.closed:
            rec = self.records.setdefault(mission, Contents())
            rec.messages.append((topic, len(rec.messages), int((NOW + self.t) * 1e9), data))

    def _update(self, mission: str, points, robots, again=()):
        """A route update planned as the service plans one; None when nothing is worth sending."""
        upd = self.core.updates.begin(mission, points, robots, again)
        try:
            plan = self.plan_site(self.site, points=upd.points, robots=sorted(r for r in upd.starts if r not in (upd.fixed or {})),
                             starts=upd.starts, mission_id=mission, elapsed_s=round(self.t - (self.core.started[mission] - NOW), 3),
                             blockages=tuple(sorted(self.blockages.items())), fixed=upd.fixed)
        finally:
            self.core.updates.planned(upd.starts)
        useful = self.core.updates.worth_sending(plan)
        if not useful:
            c.unserved(self.core, plan)
            return plan
        self.dispatch(replace(plan, robots=useful), update=True)
        return plan

    def _replan(self, d, tries: int) -> None:
        try:
            self._update(d.mission, d.points, d.robots, d.again)
        except NotYet:
            if tries > 0:
                self.replans.append((d, tries - 1))
                return
            self._replan_failed(d, "its robots did not report on their orders")
            return
        except (ConfigError, PlanningError, RequestError) as exc:
            self._replan_failed(d, str(exc))
            return
        if d.then_home:
            self._home(d.mission, d.then_home)

    def _replan_failed(self, d, why: str) -> None:
        if d.retry_of:
            self.apply(self.core.losses.drop(d.mission, d.retry_of, d.why))
        else:
            self.apply(self.core.losses.give_up(d.mission, f"{d.why} and its points could not be re-assigned: {why}"))

    def _home(self, mission: str, robot: str) -> None:
        start = self.core.updates.next_node(mission, robot)
        if start is None:
            return
        try:
            plan = self.plan_site(self.site, points=[], robots=[robot], starts={robot: start}, mission_id=mission,
                             blockages=tuple(sorted((b, p) for b, p in self.blockages.items() if b != f"lost-{robot}")))
        except (ConfigError, PlanningError):
            return
        self.dispatch(plan, update=True)

    def _replan_around(self, ident: str, poly) -> None:
        for mission, robots in sorted(c.entering(self.core, poly).items()):
            try:
                self._update(mission, self.core.outstanding(robots), list(robots))
            except (ConfigError, PlanningError, RequestError):
                for rid in robots:
                    decisions, _left = self.core.passage.stop_before(mission, rid, ident, poly)
                    self.apply(decisions)

    def _running(self):
        running = [m for m in self.core.plans if m not in self.core.ended]
        return running[-1] if running else None

    # --- what the invariants look at ------------------------------------------------------------
    def of_kind(self, kind) -> list:
        return [(t, d) for t, d in self.decisions if isinstance(d, kind)]

    def audit_faults(self, mission: str) -> list[str]:
        """What the audit's own checks of the robots and the readings find in the mission's record."""
        contents = self.records.get(mission, Contents())
        return robot_faults(contents) + regraded(contents, {p.id: p.measure for p in self.site.config.inspection})
