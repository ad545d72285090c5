"""The mission service: plans on request, publishes orders, follows the robots.

Over one Zenoh session it answers the queryable ``patrol/{site}/missions`` with a JSON request
``{"points": "all" | [ids], "robots": "all" | [ids]}`` (both optional): it plans (``plan_site``),
publishes each robot's order and trajectory (cached for late joiners) and replies with the
mission summary; a bad or impossible request gets ``reply_err`` with ``{"error": "..."}`` and
the service goes on serving. A request with ``"mission_id"`` of a running mission re-plans it
(points added or removed, robots changed): the same orderId with orderUpdateId + 1 per robot,
starting at the robot's next node. A robot of a running mission that loses its liveliness has
its remaining points handed to the mission's other robots the same way, and is itself sent
home. A request for a robot that is out on a mission is refused; a scheduled patrol for one is
queued until it is back. It subscribes to each robot's state (VDA 5050, validated) and watches
the robots' liveliness, logging progress, robots coming and going, and each robot's end.
Queries are served one at a time by a worker thread, so planning never blocks Zenoh's threads.

With a records folder, every mission is recorded (``mission.mission_log``) and the operational
state kept in ``mission.store`` (SQLite); a service started on a state file with active
missions resumes them (``resume=True``): plans rebuilt from the stored requests, progress
restored, the cut-short record recovered and continued in a new part, orders resent.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import replace

from mission.config import Site
from mission.plan import Plan, Start, plan_site
from mission.service.common import LOST_GRACE_S, REQUEST_QUEUE, check_room, log, merged
from mission.service.faults import Faults
from mission.service.reports import Reports
from mission.service.requests import Requests
from mission.service.restart import Restart
from mission.store import ACTIVE, INCOMPLETE, RobotRow, StateStore, open_state
from mission.tracking import RobotProgress, StateGate, outstanding, passed, planned_nodes, points_left
from mission.vda import build_order
from planner import ConfigError, PlanningError
from transport.messages import encode, timestamp
from transport.zenoh import alive_pattern, cached_publisher, missions_key, robot_key


class MissionService(Requests, Reports, Faults, Restart):
    """See the module docstring. ``clock`` gives wall time (s) for message timestamps."""

    def __init__(self, site: Site, session, clock: Callable[[], float] = time.time, records_dir=None, state: StateStore | None = None,
                 resume: bool = True, lost_grace_s: float = LOST_GRACE_S, fresh: bool = False, signing_key=None):
        self.site, self.session, self.clock = site, session, clock
        self.records_dir = records_dir
        self.signing_key = signing_key  # Ed25519: the records' digests are signed with it
        if records_dir is not None:
            check_room(records_dir)
        self.state = state if state is not None else (open_state(records_dir, fresh) if records_dir is not None else None)
        if self.state is not None:
            self.state.on_failure = self._state_failed
        self.logs: dict = {}  # mission id -> MissionLog, while the mission runs
        self.header_id = 0
        self.incomplete: dict[str, str] = {}  # mission id -> why it cannot be completed
        self.lock = threading.Condition()
        self.progress: dict[str, RobotProgress] = {r.id: RobotProgress() for r in site.config.robots}
        self.gates = {r.id: StateGate(r.id, r.manufacturer) for r in site.config.robots}
        self.lost_grace_s = lost_grace_s
        self._loss_timers: dict[str, threading.Timer] = {}
        self.plans: dict[str, Plan] = {}
        self.ended: set[str] = set()  # missions whose end was recorded
        self.started: dict[str, float] = {}  # mission id -> clock() at dispatch
        self.queued: list = []  # scheduled runs waiting for their robots
        self.counts = {"requests": 0, "errors": 0, "states": 0, "bad_states": 0, "failures": 0, "expired": 0}
        self.received: Counter = Counter()  # state samples per key, good or bad
        self.publishers = {}
        for r in site.config.robots:
            self.publishers[r.id] = (
                cached_publisher(session, robot_key(r.manufacturer, r.id, "order")),
                cached_publisher(session, robot_key(r.manufacturer, r.id, "trajectory")),
            )
        # one subscription per robot and topic, on its exact key: with access control a robot
        # is told only of subscribers to its own keys
        self.subscribers = []
        for r in site.config.robots:
            self.subscribers.append(session.declare_subscriber(robot_key(r.manufacturer, r.id, "state"),
                                                               lambda sample, rid=r.id: self._on_state(sample, rid)))
            self.subscribers.append(session.declare_subscriber(robot_key(r.manufacturer, r.id, "connection"),
                                                               lambda sample, rid=r.id: self._on_connection(sample, rid)))
        self.alive_sub = session.liveliness().declare_subscriber(alive_pattern(), self._on_alive, history=True)
        # requests wait in a bounded queue of our own: Zenoh's thread only enqueues (or refuses
        # when full), so a flood of requests never blocks it, and the worker stops at once
        self.requests: queue.Queue = queue.Queue(maxsize=REQUEST_QUEUE)
        self.queryable = session.declare_queryable(missions_key(site.config.site), self._on_query)
        self._closed = threading.Event()
        if self.state is not None:
            if resume:
                self._resume()
            else:
                for m in self.state.missions(site=site.config.site, status=ACTIVE):
                    self.state.mission_ended(m.id, INCOMPLETE, "not resumed: a later service was started without resuming", self.clock())
        self.worker = threading.Thread(target=self._serve, name="missions", daemon=True)
        self.worker.start()
        log.info("serving %s on %s", site.config.site, missions_key(site.config.site))

    def replan(self, mission_id: str, points, robots) -> Plan:
        """A route update of a running mission (see the module docstring)."""
        with self.lock:
            old = self.plans.get(mission_id)
            if old is None:
                raise ConfigError(f"mission request: unknown mission_id {mission_id!r}")
            mission_robots = [rp.robot.id for rp in old.robots]
            wanted = self._outstanding(mission_robots) if points == "all" else list(points)
            chosen = mission_robots if robots == "all" else list(robots)
            starts, stitched, reached = {}, set(), set()
            for rid in mission_robots:
                reached |= {n for n, _q in passed(self.progress[rid])}
            for rid in chosen:
                if rid not in mission_robots:
                    raise ConfigError(f"mission request: robot {rid!r} is not in mission {mission_id}")
                prog = self.progress[rid]
                st = prog.last_state
                if prog.lost or prog.finished or st is None or st.orderId != mission_id or not st.nodeStates:
                    continue  # gone, done, or not yet reporting on this order: nothing to update
                nxt = st.nodeStates[0]
                pos = nxt.nodePosition
                starts[rid] = Start(nxt.nodeId, nxt.sequenceId, (pos.x, pos.y, pos.theta or 0.0))
                stitched.add(nxt.nodeId)
            if not starts:
                raise PlanningError(f"mission {mission_id}: no robot of it can take an update now (done, gone or silent)")
            remaining = [p for p in wanted if p not in reached and p not in stitched]
        elapsed = round(max(0.0, self.clock() - self.started.get(mission_id, self.clock())), 3)
        plan = plan_site(self.site, points=remaining, robots=sorted(starts), starts=starts, mission_id=mission_id, elapsed_s=elapsed)
        # a robot with no point left before and none now keeps its order (an update would only
        # repeat its way home)
        useful = tuple(rp for rp in plan.robots if rp.order.sequence or points_left(self.progress[rp.robot.id]))
        if useful:
            self.dispatch(replace(plan, robots=useful), update=True)
        return plan

    def _outstanding(self, robot_ids) -> list[str]:
        return outstanding(self.progress[rid] for rid in robot_ids)

    def dispatch(self, plan: Plan, update: bool = False) -> None:
        """Publish each robot's trajectory, then its order (update 0, or the next update)."""
        to_send = plan.robots
        to_send_request = plan.request
        with self.lock:
            if update:  # the mission's robots not in this update keep their plans
                plan = merged(self.plans[plan.mission_id], plan)
            self.plans[plan.mission_id] = plan
            if not update:
                self.started[plan.mission_id] = self.clock()
            mlog = self.logs.get(plan.mission_id)
            if mlog is None and self.records_dir is not None and not update:
                mlog = self._open_log(plan, plan)
            elif mlog is not None:
                mlog.plan_written(plan)
            ids = {}
            for rp in to_send:
                prog = self.progress[rp.robot.id]
                if update and prog.order_id == plan.mission_id:
                    prog.update_id += 1
                    # the nodes it really passed, the stitching node, then the update's
                    prog.stops = tuple(passed(prog)) + ((rp.start.node_id, rp.start.sequence_id),) + planned_nodes(rp)
                else:
                    self.progress[rp.robot.id] = prog = RobotProgress(order_id=plan.mission_id, stops=planned_nodes(rp), alive=prog.alive)
                ids[rp.robot.id] = prog.update_id
            if self.state is not None:
                rows = [self._row(rp.robot.id) for rp in to_send]
                if update:
                    self.state.revision_added(plan.mission_id, to_send_request, self.clock(), rows)
                else:
                    self.state.mission_started(plan.mission_id, self.site.config.site, plan.request, self.started[plan.mission_id], rows)
        self._publish(plan.mission_id, to_send, ids, mlog, "update" if update else "dispatch")

    def _publish(self, mission_id: str, to_send, ids: dict, mlog, kind: str) -> None:
        for rp in to_send:
            order, traj = build_order(rp, mission_id, ids[rp.robot.id], self._next_header(), timestamp(self.clock()), self.site.config.site)
            order_pub, traj_pub = self.publishers[rp.robot.id]
            if mlog is not None:
                mlog.sent(robot_key(rp.robot.manufacturer, rp.robot.id, "trajectory"), traj)
                mlog.sent(robot_key(rp.robot.manufacturer, rp.robot.id, "order"), order)
                mlog.event(kind, rp.robot.id, f"orderUpdateId {ids[rp.robot.id]}")
            traj_pub.put(encode(traj))
            order_pub.put(encode(order))
            log.info("%s %s update %d to %s: %d stops, %.0f m, %.0f s", kind, mission_id, ids[rp.robot.id], rp.robot.id,
                     len(rp.stop_ids), rp.length_m, rp.duration_s)

    def _next_header(self) -> int:
        if self.state is not None:
            return self.state.next_header_id()
        self.header_id += 1
        return self.header_id

    def _row(self, robot_id: str) -> RobotRow:
        prog = self.progress[robot_id]
        return RobotRow(robot_id, prog.update_id, tuple(f"{n}#{q}" for n, q in prog.stops), tuple(prog.reached), prog.finished, prog.lost)

    def _save(self, robot_id: str) -> None:
        prog = self.progress[robot_id]
        if self.state is not None and prog.order_id:
            self.state.robot_changed(prog.order_id, self._row(robot_id), self.clock())

    def wait_finished(self, mission_id: str, timeout: float) -> bool:
        """Block until every robot of the mission has finished, or the timeout."""
        deadline = time.monotonic() + timeout
        with self.lock:
            plan = self.plans.get(mission_id)
            robots = [rp.robot.id for rp in plan.robots] if plan else []
            while not all(self.progress[r].finished and self.progress[r].order_id == mission_id for r in robots
                          if not self.progress[r].lost):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.lock.wait(left)
        return True

    def close(self) -> None:
        self._closed.set()
        with self.lock:
            for timer in self._loss_timers.values():
                timer.cancel()
            self._loss_timers.clear()
        for obj in (self.queryable, *self.subscribers, self.alive_sub):
            try:
                obj.undeclare()
            except Exception:
                pass
        self.worker.join(timeout=5)
        while True:  # requests still waiting: say so rather than let them time out
            try:
                _t, query = self.requests.get_nowait()
            except queue.Empty:
                break
            query.reply_err(json.dumps({"error": "the service is stopping"}))
            query.drop()
        with self.lock:
            for mission_id, mlog in list(self.logs.items()):
                mlog.event("service stopped", "", "the record ends before the mission")
                mlog.close()
            self.logs.clear()
        for pubs in self.publishers.values():
            for p in pubs:
                try:
                    p.undeclare()
                except Exception:
                    pass
        if self.state is not None:
            self.state.close()
