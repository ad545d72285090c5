"""The mission service over Zenoh: plans on request, publishes orders, follows the robots.

Over one Zenoh session it answers the queryable ``patrol/{site}/missions`` with a JSON request
``{"points": "all" | [ids], "robots": "all" | [ids]}`` (both optional): it plans (``plan_site``),
publishes each robot's order and trajectory (cached for late joiners) and replies with the
mission summary; a bad or impossible request gets ``reply_err`` with ``{"error": "..."}`` and
the service goes on serving. A request with ``"mission_id"`` of a running mission re-plans it
(points added or removed, robots changed): the same orderId with orderUpdateId + 1 per robot,
starting at the robot's next node. A request for a robot that is out on a mission is refused;
a scheduled patrol for one is queued until it is back.

What the service believes and decides lives in the pure core (``mission.service.core``): this
adapter decodes what Zenoh delivers, hands it to the core under one lock, and carries out the
decisions it returns: publishing, timers, SQLite (``mission.service.store``), MCAP
(``mission.service.recording``). Planning runs off Zenoh's threads (requests on the worker of
``mission.service.requests``, re-plans on threads of their own). A service started on a state
file with active missions resumes them (``resume=True``): plans rebuilt from the stored
requests, progress restored, the cut-short record recovered and continued in a new part,
orders resent.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import replace

from mission.site.models import Site
from mission.errors import PlanningError, RequestError
from mission.planning.plan import Plan, plan_site
from mission.results import ledger
from mission.service import core as c
from mission.service.alarms import Alarms
from mission.service.blockages import Blockages
from mission.service.control import Control
from mission.service.common import (
    LOST_GRACE_S,
    ServiceStopping,
    check_room,
    log,
    merged,
    parse_request,
    public_text,
    reply_of,
)
from mission.service.jobs import Patrols, carry_out, resume_missions, standing, when_ready
from mission.service.recording import Recorder
from mission.service.requests import RequestQueue
from mission.service.store import ACTIVE, INCOMPLETE, StateStore, open_state
from mission.vda.orders import build_order
from transport.errors import TransportError
from transport.keys import alarms_key, alive_pattern, blockages_key, control_key, missions_key, parse_alive_key, robot_key
from transport.messages import Connection, State, decode, encode, timestamp
from transport.zenoh import cached_publisher, sample_connection, sample_is_put

CONTROL = {"paused", "resumed", "cancelled"}  # mission events a control request waits for


class GraceTimers:
    """One timer per silent robot: ``on_expiry(robot, timer)`` when it fires, and ``expired``
    says whether the grace period is over. ``start`` again while one runs (a state heard while
    the robot's liveliness is gone) moves the end later without a new timer: one that fires
    before it waits out the rest."""

    def __init__(self, grace_s: float, on_expiry, clock: Callable[[], float] = time.monotonic):
        self.grace_s, self.on_expiry, self.clock = grace_s, on_expiry, clock
        self.running: dict[str, threading.Timer] = {}
        self.ends: dict[str, float] = {}  # robot -> when its grace period ends (clock time)
        self.closed = False

    def __contains__(self, robot: str) -> bool:
        return robot in self.running

    def start(self, robot: str) -> None:
        """Start the robot's grace period, or start it again from now."""
        self.ends[robot] = self.clock() + self.grace_s
        if robot not in self.running:
            self._arm(robot, self.grace_s)

    def _arm(self, robot: str, after_s: float) -> None:
        timer = threading.Timer(after_s, lambda: self.on_expiry(robot, timer))
        timer.daemon = True
        self.running[robot] = timer
        timer.start()

    def stop(self, robot: str) -> None:
        self.ends.pop(robot, None)
        if (timer := self.running.pop(robot, None)) is not None:
            timer.cancel()
            log.info("robot %s is back within the grace period", robot)

    def expired(self, robot: str, timer) -> bool:
        """The robot's ``timer`` ran out and its grace period is over: not stopped nor replaced
        meanwhile, not closed, not started again (then it waits out the rest, and says no).
        Called under the same lock as ``start`` and ``stop``."""
        if self.closed or self.running.get(robot) is not timer:
            return False
        left = self.ends.get(robot, 0.0) - self.clock()
        if left > 0:
            self._arm(robot, left)
            return False
        del self.running[robot]
        self.ends.pop(robot, None)
        return True

    def close(self) -> None:
        self.closed = True
        for timer in self.running.values():
            timer.cancel()
        self.running.clear()


class MissionService:
    """See the module docstring. ``clock`` gives wall time (s) for message timestamps."""

    def __init__(self, site: Site, session, clock: Callable[[], float] = time.time, records_dir=None, state: StateStore | None = None,
                 resume: bool = True, lost_grace_s: float = LOST_GRACE_S, fresh: bool = False, signing_key=None, live=None):
        self.site, self.session, self.clock, self.lost_grace_s = site, session, clock, lost_grace_s
        self.closing = False
        if records_dir is not None:
            check_room(records_dir)
        self.state = state if state is not None else (open_state(records_dir, fresh) if records_dir is not None else None)
        if self.state is not None:
            self.state.on_failure = lambda why: self.recorder.alarm_all(list(self.core.plans), why)
        self.recorder = Recorder(records_dir, self.state, clock, signing_key, live)  # live: a mission.views.live.LiveView
        self.core = c.ServiceCore(tuple((r.id, r.manufacturer) for r in site.config.robots), release_s=site.config.planner.release_ahead_s,
                                  bounds=site.grid.world_bounds, points={p.id: p for p in site.config.inspection})
        self.header_id = 0
        self.updating: dict = {}  # mission id -> the lock its route updates are planned under, one at a time
        self.lock = threading.Condition()  # (reentrant) the core, the records and the timers are used under it
        self.timers = GraceTimers(lost_grace_s, self._grace_over)
        self.patrols = Patrols(self)  # scheduled patrols, and those waiting for their robots
        self.counts = Counter({"requests": 0, "errors": 0, "states": 0, "bad_states": 0, "failures": 0, "expired": 0})
        self.received: Counter = Counter()  # state, connection and factsheet samples per key, good or bad
        self.publishers = {r.id: (cached_publisher(session, robot_key(r.manufacturer, r.id, "order")),
                                  cached_publisher(session, robot_key(r.manufacturer, r.id, "trajectory"))) for r in site.config.robots}
        # one subscription per robot and topic, on its exact key: with access control a robot
        # is told only of subscribers to its own keys
        self.subscribers = []
        for r in site.config.robots:
            for topic, handler in (("state", self._on_state), ("connection", self._on_connection)):
                self.subscribers.append(session.declare_subscriber(robot_key(r.manufacturer, r.id, topic),
                                                                   lambda sample, rid=r.id, h=handler: h(sample, rid)))
        self.alive_sub = session.liveliness().declare_subscriber(alive_pattern(), self._on_alive, history=True)
        public = self.public = lambda text: public_text(text, site)  # noqa: E731
        from mission.sites.adapter import SiteEndpoint

        self.endpoint = SiteEndpoint(self)  # its liveliness and claim (before any request is taken or anything resent), what a control room asks
        self.blockages = Blockages(self)  # paths found blocked: kept out of by every plan until cleared
        self.recorder.blockages(self.blockages.current())
        self.control = Control(self)  # operator control: cancel, pause, resume (VDA 5050 instant actions)
        self.alarms = Alarms(self)  # what the patrol found: kept, published, answered
        # the queryables: mission requests, blockages, control, findings; each request queue has a worker of its own
        self.queues = [RequestQueue(h, self.counts, public) for h in (self.handle, self.blockages.handle, self.control.handle, self.alarms.handle)]
        self.requests = self.queues[0]
        self.queryables = [session.declare_queryable(key(site.config.site), q.on_query)
                           for key, q in zip((missions_key, blockages_key, control_key, alarms_key), self.queues)]
        if self.state is not None:
            if resume:
                resume_missions(self)
            else:
                for m in self.state.missions(site=site.config.site, status=ACTIVE):
                    self.state.mission_ended(m.id, INCOMPLETE, "not resumed: a later service was started without resuming", self.clock())
        log.info("serving %s on %s", site.config.site, missions_key(site.config.site))

    # --- requests and plans --------------------------------------------------------------------
    def handle(self, payload: bytes, waited_s: float = 0.0) -> dict:
        """Plan and dispatch one request that waited ``waited_s`` in the queue; returns the
        reply document. One whose caller has given up (``timeout_s`` passed) is not carried out."""
        req = parse_request(payload)
        if waited_s > req.get("timeout_s", float("inf")):
            self.counts["expired"] += 1
            raise RequestError(f"mission request: dropped unplanned: it waited {waited_s:.1f} s, longer than its caller's "
                               f"timeout_s {req['timeout_s']:g}")
        self.control.check_fit(self.robot_ids(req["robots"]))
        if "mission_id" in req:
            with self.lock:  # (the points it takes out are due no outcome once it is planned)
                gone = self.core.withdrawn(req["mission_id"], req["points"], req["robots"])
            plan = self.replan(req["mission_id"], req["points"], req["robots"], withdrawn=gone)
        else:
            busy = self.busy(req["robots"])
            if busy:
                raise PlanningError("robots busy: " + ", ".join(f"{r} is out on mission {m}" for r, m in sorted(busy.items()))
                                    + "; change that mission (patrol request --mission " + sorted(busy.values())[0]
                                    + " ...), or ask again when it is done")
            plan = self.new_patrol(req["points"], req["robots"], f"dispatch {timestamp(self.clock())}")
        return reply_of(plan)

    def new_patrol(self, points, robots, label: str) -> Plan:
        """Plan and dispatch a new mission (a request, a scheduled patrol), with the points left
        unread before carried over into it (``results.ledger.carried``: until one is read, or an
        operator answers its finding)."""
        carried = []
        if self.state is not None and points != "all":
            points = self.site.point_ids(points)
            carried = ledger.carried(points, self.state.findings(self.site.config.site, open_only=True), self.robot_ids(robots),
                                     self.site.config.inspection)
            points = [*points, *(p for p, _m in carried)]
        plan = plan_site(self.site, points=points, robots=robots, label=label, starts=standing(self, robots) or None,
                         blockages=self.blockages.current())
        self.dispatch(plan)
        for point, mission in carried:
            log.info("mission %s: %s carried over: not read on mission %s", plan.mission_id, point, mission)
            self.recorder.write(plan.mission_id, lambda mlog: mlog.event("carried over", "", f"{point}: not read on mission {mission}"))
        return plan

    def busy(self, robots) -> dict:
        """Robot id -> the mission it is out on, for those of ``robots`` ('all' or ids) that are."""
        with self.lock:
            return self.core.busy(self.robot_ids(robots))

    def robot_ids(self, robots) -> list[str]:
        return [r.id for r in self.site.config.robots] if robots == "all" else list(robots)

    def replan(self, mission_id: str, points, robots, again=(), withdrawn=()) -> Plan:
        """A route update of a running mission, from each chosen robot's next node (``again``:
        points passed already to visit again; ``withdrawn``: points an operator took out, kept
        with the revision so that a restarted service owes no outcome for them either). One at a time per mission: an update planned
        while another is, from the same states, would stitch where the robot no longer is."""
        with self.lock:
            one = self.updating.setdefault(mission_id, threading.Lock())
        with one:
            return self._replan(mission_id, points, robots, again, withdrawn)

    def _replan(self, mission_id: str, points, robots, again, withdrawn) -> Plan:
        upd = when_ready(lambda: self.core.update(mission_id, points, robots, again), self.lock)
        elapsed = round(max(0.0, self.clock() - self.core.started.get(mission_id, self.clock())), 3)
        try:
            plan = plan_site(self.site, points=upd.points, robots=sorted(r for r in upd.starts if r not in (upd.fixed or {})), starts=upd.starts,
                             mission_id=mission_id, elapsed_s=elapsed, blockages=self.blockages.current(), fixed=upd.fixed)
        finally:
            with self.lock:
                c.planned(self.core, upd.starts)
        with self.lock:
            self.core.findings.withdraw(mission_id, withdrawn)  # (with the decision to send: nothing closes the mission between)
            useful = self.core.worth_sending(plan)
            if not useful:
                c.unserved(self.core, plan)
        if useful:
            self.dispatch(replace(plan, robots=useful), update=True, withdrawn=withdrawn)
        return plan

    def dispatch(self, plan: Plan, update: bool = False, withdrawn=()) -> None:
        """Publish each robot's trajectory, then its order (update 0, or the next update).
        ServiceStopping once the service is stopping: nothing of the plan is sent or recorded."""
        sent, request = plan.robots, plan.request
        with self.lock:
            if self.closing:  # (set under this lock: a plan finished as the service stops goes nowhere)
                raise ServiceStopping(f"plan {plan.mission_id} not dispatched: the service is stopping")
            if update:  # the mission's robots not in this update keep their plans
                plan = merged(self.core.plans[plan.mission_id], plan)
            ids = self.core.dispatched(plan, sent, update, self.clock())
            if not update and self.state is not None:  # (each point's baseline: its last good readings)
                self.core.findings.ledgers[plan.mission_id].history = self.state.history(self.site.config.site, set(plan.request.points))
            self.recorder.planned(plan, update)
            if self.state is not None:
                rows = [self.core.row(rp.robot.id) for rp in sent]
                if update:
                    self.state.revision_added(plan.mission_id, {**request.to_dict(), **({"withdrawn": sorted(withdrawn)} if withdrawn else {})},
                                              self.clock(), rows)
                else:
                    self.state.mission_started(plan.mission_id, self.site.config.site, request.to_dict(), self.core.started[plan.mission_id], rows)
        self.publish(plan.mission_id, sent, ids, "update" if update else "dispatch")

    def publish(self, mission_id: str, sent, ids: dict, kind: str) -> None:
        """Publish each robot's current order (as its progress says: from which node, released how far)."""
        if self.closing:
            return
        for rp in sent:
            with self.lock:
                if self.core.progress[rp.robot.id].mission != mission_id:  # (a resend of a mission the robot has left: stale)
                    continue
                if ids[rp.robot.id] < self.core.progress[rp.robot.id].update_id:  # (a resend overtaken by a later update: stale)
                    log.info("%s %s update %d to %s not sent: update %d is out", kind, mission_id, ids[rp.robot.id], rp.robot.id,
                             self.core.progress[rp.robot.id].update_id)
                    continue
                why = self.core.withheld(rp.robot.id)
                if why:  # (sent once the doubt is over: core.send_again)
                    log.warning("%s %s update %d to %s withheld: %s", kind, mission_id, ids[rp.robot.id], rp.robot.id, why)
                    self.recorder.write(mission_id, lambda m, rp=rp: m.event("withheld", rp.robot.id, why))
                    continue
                prog = self.core.progress[rp.robot.id]
                through = prog.through if prog.through >= 0 else self.core.passage.first_through(mission_id, rp, self.clock())
                start = prog.from_node if prog.through >= 0 else 0
            order, traj = build_order(rp, mission_id, ids[rp.robot.id], self._next_header(), timestamp(self.clock()), self.site.config.site,
                                      from_node=start, through=through)
            order_pub, traj_pub = self.publishers[rp.robot.id]
            with self.lock:
                self.recorder.write(mission_id, lambda m, rp=rp, traj=traj, order=order: (
                    m.sent(robot_key(rp.robot.manufacturer, rp.robot.id, "trajectory"), traj),
                    m.sent(robot_key(rp.robot.manufacturer, rp.robot.id, "order"), order),
                    m.event(kind, rp.robot.id, f"orderUpdateId {ids[rp.robot.id]}")))
            try:
                traj_pub.put(encode(traj))
                order_pub.put(encode(order))
            except Exception:  # (the service closing under a thread that publishes: nothing to tell)
                if self.closing:
                    return
                raise
            log.info("%s %s update %d to %s: %d stops, %.0f m, %.0f s", kind, mission_id, ids[rp.robot.id], rp.robot.id,
                     len(rp.stop_ids), rp.length_m, rp.duration_s)

    def _next_header(self) -> int:
        if self.state is not None:
            return self.state.next_header_id()
        self.header_id += 1
        return self.header_id

    # --- what Zenoh delivers -------------------------------------------------------------------
    def _on_state(self, sample, robot_id: str) -> None:
        """A state on ``robot_id``'s key: decoded, judged by the core, recorded either way."""
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        self.received[key] += 1
        try:
            st = decode(State, payload)
        except TransportError as exc:
            st, decisions = None, [c.Refuse(robot_id, str(exc))]
        with self.lock:
            try:
                if st is not None:
                    decisions = self.core.state(robot_id, st, sample_connection(sample), self.clock())
                if st is not None and self.core.progress[robot_id].last_state is st:
                    self.counts["states"] += 1
                elif any(isinstance(d, c.Refuse) for d in decisions):
                    self.counts["bad_states"] += 1
                self.apply(decisions, key, payload, st)
            except Exception:  # a bug must not stop the service
                self.counts["failures"] += 1
                log.exception("state from %s not handled", robot_id)

    def _on_connection(self, sample, robot_id: str) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        self.received[key] += 1
        try:
            msg = decode(Connection, payload)
            if msg.serialNumber != robot_id:
                raise TransportError(f"Connection: the body names {msg.serialNumber}, the key is {robot_id}'s")
        except TransportError as exc:
            with self.lock:
                self.apply([c.Refuse(robot_id, str(exc))], key, payload)
            return
        with self.lock:
            self.apply([c.Record(self.core.mission_of(robot_id))], key, payload, msg)
            if msg.connectionState == "ONLINE":
                self.apply(self.core.online(robot_id, sample_connection(sample)))

    def _on_alive(self, sample) -> None:
        robot_id, alive = parse_alive_key(str(sample.key_expr)), sample_is_put(sample)
        with self.lock:
            if robot_id not in self.core.progress:
                return
            log.info("robot %s %s", robot_id, "is online" if alive else "is gone (liveliness lost)")  # (first: who sees the change sees it)
            self.apply(self.core.alive(robot_id, alive, self.lost_grace_s, robot_id in self.timers))
            self.lock.notify_all()

    def _grace_over(self, robot_id: str, timer) -> None:
        with self.lock:
            if not self.timers.expired(robot_id, timer):
                return
            self.apply(self.core.grace_over(robot_id, self.lost_grace_s, self.clock()))
            self.lock.notify_all()

    # --- carrying out the core's decisions -----------------------------------------------------
    def apply(self, decisions, key: str = "", payload: bytes = b"", msg=None) -> None:
        """Carry out the core's decisions (under the lock; planning goes to threads of its own)."""
        for d in decisions:
            if isinstance(d, (c.Refuse, c.Record, c.Note, c.Alarm, c.Shifted, c.Hold)):  # logged and recorded
                self.recorder.decided(d, self.core.mission_of(getattr(d, "robot", "")), key, payload, msg)
                if isinstance(d, c.Note) and d.kind in CONTROL:
                    self.lock.notify_all()  # (a control request waits for these)
            elif isinstance(d, c.Instant):
                self.control.send(d)
            elif isinstance(d, (c.Resend, c.Extend)):  # the same order again, or more of the route (off Zenoh's callback thread)
                rp = next(rp for rp in self.core.plans[d.mission].robots if rp.robot.id == d.robot)
                args = (d.mission, (rp,), {d.robot: d.update_id}, "extend" if isinstance(d, c.Extend) else "resent")
                threading.Thread(target=self.publish, args=args, daemon=True).start()
            elif isinstance(d, c.Save):
                if self.state is not None and self.core.progress[d.robot].mission:
                    self.state.robot_changed(self.core.progress[d.robot].mission, self.core.row(d.robot), self.clock())
            elif isinstance(d, c.ClearOrder):  # a robot that (re)joins later must never drive a finished order
                for pub in self.publishers[d.robot]:
                    pub.delete()
            elif isinstance(d, c.StartGrace):
                self.timers.start(d.robot)
            elif isinstance(d, c.StopGrace):
                self.timers.stop(d.robot)
            elif isinstance(d, c.Refusal):
                log.warning("%s refused mission %s update %d: %s: %s", d.robot, d.mission, d.update_id, d.kind, d.why)
                self.apply(self.core.after_refusal(d))
            elif isinstance(d, c.Graded):
                self.alarms.graded(d)
            elif isinstance(d, c.Reserve):
                self.blockages.reserve(d)
            elif isinstance(d, c.Unreserve):
                self.blockages.unreserve(d.robot)
            elif isinstance(d, c.Blocked):
                self._aside(self.blockages.reported, d, name="blocked")
            elif isinstance(d, c.Replan):
                self._aside(carry_out, self, d, name="replan")
            elif isinstance(d, c.Finished):
                self.lock.notify_all()
                if self.patrols.queued:  # off Zenoh's callback thread: planning takes a while
                    self._aside(self.patrols.run_queued, name="queued")
            elif isinstance(d, c.Ended):
                self.recorder.end(d.mission)
                if self.state is not None:
                    self.state.mission_ended(d.mission, d.status, d.note, self.clock())

    @staticmethod
    def _aside(work, *args, name: str) -> None:
        """``work(*args)`` on a thread of its own; one the service's stopping cuts short
        (``ServiceStopping``) ends with a line in the log."""
        def run():
            try:
                work(*args)
            except ServiceStopping as exc:
                log.info("%s dropped: %s", name, exc)

        threading.Thread(target=run, name=name, daemon=True).start()

    def wait_finished(self, mission_id: str, timeout: float) -> bool:
        """Block until every robot of the mission has finished, or the timeout."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while not self.core.finished(mission_id):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.lock.wait(left)
        return True

    def close(self, wait_s: float = 5.0) -> None:
        """Stop serving: nothing dispatched from now on (``dispatch``), then timers, control,
        declarations, the request workers (each given ``wait_s`` to finish the request it is
        on; one still on it then is answered as cut short, and its plan goes nowhere), the
        records (closed whole) and the state."""
        with self.lock:
            self.closing = True
            self.timers.close()
        self.control.close()
        self.alarms.close()
        try:
            self.endpoint.close()
        except Exception:
            pass
        for obj in (*self.queryables, *self.subscribers, self.alive_sub, *(p for pubs in self.publishers.values() for p in pubs)):
            try:
                obj.undeclare()
            except Exception:
                pass
        for q in self.queues:  # (all told first: their workers stop side by side)
            q.closed.set()
        for q in self.queues:
            q.close(wait_s)
        with self.lock:
            self.recorder.close()
        if self.state is not None:
            self.state.close()
