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

With a records folder, every mission is recorded (``mission.records``) and the operational
state kept in ``mission.state`` (SQLite); a service started on a state file with active
missions resumes them (``resume=True``): plans rebuilt from the stored requests, progress
restored, the cut-short record recovered and continued in a new part, orders resent.
"""

from __future__ import annotations

import json
import logging
import queue
from collections import Counter
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from mission.config import Site
from mission.orders import build_order
from mission.plan import Plan, Start, plan_site
from mission.records import MissionLog
from mission.state import ACTIVE, FINISHED, INCOMPLETE, RobotRow, StateStore, open_state
from planner import ConfigError, PlanningError
from transport.errors import TransportError
from transport.record import read as read_record
from transport.record import recover
from transport.messages import Connection, State, decode, decode_json, encode, timestamp
from transport.zenoh import alive_pattern, cached_publisher, missions_key, robot_key

log = logging.getLogger("patrol.service")

REQUEST_KEYS = {"points", "robots", "mission_id"}
REQUEST_QUEUE = 64  # requests waiting to be planned; more are refused at once


@dataclass
class RobotProgress:
    """What the service knows of one robot in the current mission."""

    order_id: str = ""
    stops: tuple[str, ...] = ()
    reached: list[str] = field(default_factory=list)
    finished: bool = False
    last_state: State | None = None
    alive: bool = False
    update_id: int = 0
    lost: bool = False
    dropped: str = ""  # why the robot left the mission before its end (liveliness lost, refused its order)
    refusals: set = field(default_factory=set)  # (orderUpdateId, errorType) already handled


def parse_request(payload: bytes) -> dict:
    """The request's points and robots ('all' or lists of ids). TransportError / ConfigError
    name what is wrong."""
    if not payload:  # only a truly empty payload means "everything"; limits apply to the raw bytes
        return {"points": "all", "robots": "all"}
    data = decode_json(payload, "mission request")
    if not isinstance(data, dict):
        raise ConfigError("mission request: must be a JSON object like {\"points\": \"all\", \"robots\": [\"dog-1\"]}")
    extra = set(data) - REQUEST_KEYS
    if extra:
        raise ConfigError(f"mission request: unknown key(s) {sorted(extra)}; allowed: {sorted(REQUEST_KEYS)}")
    out = {}
    if "mission_id" in data:
        if not isinstance(data["mission_id"], str) or not data["mission_id"]:
            raise ConfigError("mission request: mission_id must be the id of a running mission")
        out["mission_id"] = data["mission_id"]
    for key in ("points", "robots"):
        value = data.get(key, "all")
        if value != "all" and not (isinstance(value, list) and all(isinstance(v, str) for v in value) and len(value) <= 10_000):
            raise ConfigError(f"mission request: {key} must be \"all\" or a list of ids, got {json.dumps(value)[:80]}")
        out[key] = value
    return out


def merged(old: Plan, update: Plan) -> Plan:
    """A mission's plan after a route update: the updated robots' plans replace theirs."""
    mine = {rp.robot.id for rp in update.robots}
    return Plan(update.mission_id, update.site, update.version, update.request,
                tuple(rp for rp in old.robots if rp.robot.id not in mine) + update.robots, update.stages_s, update.fleet, update.limits)


class MissionService:
    """See the module docstring. ``clock`` gives wall time (s) for message timestamps."""

    def __init__(self, site: Site, session, clock: Callable[[], float] = time.time, records_dir=None, state: StateStore | None = None,
                 resume: bool = True):
        self.site, self.session, self.clock = site, session, clock
        self.records_dir = records_dir
        self.state = state if state is not None else (open_state(records_dir) if records_dir is not None else None)
        self.logs: dict = {}  # mission id -> MissionLog, while the mission runs
        self.header_id = 0
        self.incomplete: dict[str, str] = {}  # mission id -> why it cannot be completed
        self.lock = threading.Condition()
        self.progress: dict[str, RobotProgress] = {r.id: RobotProgress() for r in site.config.robots}
        self.plans: dict[str, Plan] = {}
        self.started: dict[str, float] = {}  # mission id -> clock() at dispatch
        self.queued: list = []  # scheduled runs waiting for their robots
        self.counts = {"requests": 0, "errors": 0, "states": 0, "bad_states": 0, "failures": 0}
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
            self.subscribers.append(session.declare_subscriber(robot_key(r.manufacturer, r.id, "state"), self._on_state))
            self.subscribers.append(session.declare_subscriber(robot_key(r.manufacturer, r.id, "connection"), self._on_connection))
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

    # --- requests ---------------------------------------------------------------------------
    def handle(self, payload: bytes) -> dict:
        """Plan and dispatch one request; returns the reply document."""
        req = parse_request(payload)
        if "mission_id" in req:
            plan = self.replan(req["mission_id"], req["points"], req["robots"])
        else:
            busy = self.busy(req["robots"])
            if busy:
                raise PlanningError("robots busy: " + ", ".join(f"{r} is out on mission {m}" for r, m in sorted(busy.items()))
                                    + "; change that mission (patrol request --mission "
                                    + sorted(busy.values())[0] + " ...), or ask again when it is done")
            plan = plan_site(self.site, points=req["points"], robots=req["robots"], label=f"dispatch {timestamp(self.clock())}")
            self.dispatch(plan)
        return self.summary(plan)

    def _robot_ids(self, robots) -> list[str]:
        """'all' or a list of ids, as ids."""
        return [r.id for r in self.site.config.robots] if robots == "all" else list(robots)

    def busy(self, robots) -> dict:
        """Robot id -> the mission it is out on, for those of ``robots`` ('all' or ids) that are."""
        ids = self._robot_ids(robots)
        with self.lock:
            return {r: self.progress[r].order_id for r in ids
                    if r in self.progress and self.progress[r].order_id and not self.progress[r].finished and not self.progress[r].lost}

    def run_scheduled(self, run) -> None:
        """Plan and dispatch one scheduled patrol (mission.schedule.Run), or queue it while its
        robots are out on an earlier mission; failures are logged."""
        busy = self.busy(run.request["robots"])
        if busy:
            with self.lock:
                self.queued.append(run)
            if self.state is not None:
                self.state.schedule_run(self.site.config.site, run.key, "queued", self.clock())
            log.info("scheduled patrol %s queued: %s", run.key, ", ".join(f"{r} is out on {m}" for r, m in sorted(busy.items())))
            return
        try:
            plan = plan_site(self.site, points=run.request["points"], robots=run.request["robots"], label=f"schedule {run.key}")
            self.dispatch(plan)
            if self.state is not None:
                self.state.schedule_run(self.site.config.site, run.key, "dispatched", self.clock(), plan.mission_id)
            log.info("scheduled patrol %s dispatched as %s", run.key, plan.mission_id)
            for u in plan.limits.get("unserved", []):
                log.warning("scheduled patrol %s: point %s not served: %s", run.key, u["id"], u["reason"])
        except (ConfigError, PlanningError) as exc:
            if self.state is not None:
                self.state.schedule_run(self.site.config.site, run.key, f"failed: {exc}"[:500], self.clock())
            log.warning("scheduled patrol %s not dispatched: %s", run.key, exc)

    def _run_queued(self) -> None:
        """Dispatch the queued patrols whose robots are back, in the order they were due."""
        with self.lock:
            ready = [run for run in self.queued if not self.busy(run.request["robots"])]
            taken: set = set()
            start = []
            for run in ready:  # two queued patrols sharing a robot: the earlier one goes first
                robots = set(self._robot_ids(run.request["robots"]))
                if robots & taken:
                    continue
                taken |= robots
                start.append(run)
            self.queued = [run for run in self.queued if run not in start]
        for run in start:
            self.run_scheduled(run)

    def summary(self, plan: Plan) -> dict:
        return {
            "mission_id": plan.mission_id,
            "robots": [
                {"robot": rp.robot.id, "order_id": plan.mission_id, "stops": list(rp.stop_ids), "length_m": rp.length_m,
                 "duration_s": rp.duration_s}
                for rp in plan.robots
            ],
            "unserved": plan.limits.get("unserved", []),
        }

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
                prog = self.progress[rid]
                reached |= {r.split("#")[0] for r in prog.reached}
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
        useful = tuple(rp for rp in plan.robots if rp.order.sequence or self._points_left(rp.robot.id))
        if useful:
            self.dispatch(replace(plan, robots=useful), update=True)
        return plan

    def _outstanding(self, robot_ids) -> list[str]:
        """The inspection points planned for these robots and not yet reached, in plan order."""
        out = []
        for rid in robot_ids:
            prog = self.progress[rid]
            done = {r.split("#")[0] for r in prog.reached}
            out += [s for s in prog.stops if not s.endswith(":start") and s not in done and s not in out]
        return out

    def _points_left(self, robot_id: str) -> bool:
        prog = self.progress[robot_id]
        return any(not s.endswith(":start") for s in prog.stops[len(prog.reached):])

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
                    prog.stops = tuple(r.split("#")[0] for r in prog.reached) + (rp.start.node_id,) + rp.stop_ids
                else:
                    self.progress[rp.robot.id] = prog = RobotProgress(order_id=plan.mission_id, stops=rp.stop_ids, alive=prog.alive)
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
        return RobotRow(robot_id, prog.update_id, tuple(prog.stops), tuple(prog.reached), prog.finished, prog.lost)

    def _save(self, robot_id: str) -> None:
        prog = self.progress[robot_id]
        if self.state is not None and prog.order_id:
            self.state.robot_changed(prog.order_id, self._row(robot_id), self.clock())

    def _open_log(self, first: Plan, current: Plan, previous=None) -> MissionLog:
        """Start the mission's record (or its next part, after a restart) and note it in the state."""
        mlog = self.logs[first.mission_id] = MissionLog(self.records_dir, first, part=self._next_part(first.mission_id), previous=previous)
        if current is not first:
            mlog.plan_written(current)
        if self.state is not None:
            self.state.record_part(first.mission_id, mlog.recorder.path)
        log.info("recording %s to %s", first.mission_id, mlog.recorder.path)
        return mlog

    def _next_part(self, mission_id: str) -> int:
        return 1 if self.state is None else 1 + len(self.state.records_of(mission_id))

    # --- restart ----------------------------------------------------------------------------
    def _rebuild(self, m) -> tuple[Plan, Plan]:
        """A stored mission's first plan and its current one, re-planned from its requests."""
        req0 = m.revisions[0]
        first = plan_site(self.site, points=req0["points"], robots=req0["robots"], label=req0.get("label"),
                          elapsed_s=req0.get("elapsed_s", 0.0))
        if first.mission_id != m.id:
            raise PlanningError(f"the site file, map or software changed since it was planned (re-planning gives {first.mission_id})")
        current = first
        for req in m.revisions[1:]:
            starts = {rid: Start(v[0], int(v[1]), tuple(v[2])) for rid, v in req.get("starts", {}).items()}
            upd = plan_site(self.site, points=req["points"], robots=req["robots"], starts=starts, mission_id=m.id,
                            elapsed_s=req.get("elapsed_s", 0.0))
            current = merged(current, upd)
        return first, current

    def _resume(self) -> None:
        """Take up every active mission of this site from the state file (after a restart or a
        kill): plans rebuilt, progress restored, the record's last part recovered if it was cut
        short and continued in a new part, each robot's current order published again (the same
        orderUpdateId: a robot that has it ignores it, one that lost it takes it)."""
        for m in self.state.missions(site=self.site.config.site, status=ACTIVE):
            try:
                first, current = self._rebuild(m)
            except (ConfigError, PlanningError) as exc:
                self.state.mission_ended(m.id, INCOMPLETE, f"cannot resume: {exc}", self.clock())
                log.warning("mission %s cannot be resumed: %s", m.id, exc)
                continue
            with self.lock:
                self.plans[m.id] = current
                self.started[m.id] = m.started_at
                for r in m.robots:
                    self.progress[r.robot] = RobotProgress(order_id=m.id, stops=r.stops, reached=list(r.reached), finished=r.finished,
                                                           lost=r.lost, update_id=r.update_id, alive=self.progress[r.robot].alive)
                mlog = None
                if self.records_dir is not None:
                    previous = self._recovered(m.records[-1]) if m.records else None
                    mlog = self._open_log(first, current, previous)
                    mlog.event("resumed", "", f"service restarted; previous part {previous.name if previous else '(none)'}")
            to_send = [rp for rp in current.robots if not self.progress[rp.robot.id].finished]
            self._publish(m.id, to_send, {rp.robot.id: self.progress[rp.robot.id].update_id for rp in to_send}, mlog, "resent")
            log.info("resumed mission %s: %d robots still out", m.id, len(to_send))
            with self.lock:
                self._close_if_done(m.id)

    @staticmethod
    def _recovered(path_text: str):
        """The previous part of a record: as it is if complete, else rewritten with every record
        that made it to disk (a kill cuts the file short)."""
        path = Path(path_text)
        if not path.is_file():
            return None
        try:
            read_record(path)
        except TransportError:
            n = recover(path, path)
            log.info("record part %s was cut short: recovered %d messages", path, n)
        return path

    def _on_query(self, query) -> None:
        """Zenoh's thread: enqueue the request, or refuse it at once when the queue is full."""
        try:
            self.requests.put_nowait(query)
        except queue.Full:
            self.counts["requests"] += 1
            self.counts["errors"] += 1
            query.reply_err(json.dumps({"error": f"the service is busy: {REQUEST_QUEUE} requests wait already; ask again later"}))
            query.drop()

    def _serve(self) -> None:
        while not self._closed.is_set():
            try:
                query = self.requests.get(timeout=0.2)
            except queue.Empty:
                continue
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self.counts["requests"] += 1
            try:
                reply = self.handle(payload)
                query.reply(query.key_expr, json.dumps(reply))
            except (ConfigError, PlanningError, TransportError) as exc:
                self.counts["errors"] += 1
                log.warning("request refused: %s", exc)
                query.reply_err(json.dumps({"error": str(exc)}))
            except Exception as exc:  # a bug must not stop the service
                self.counts["errors"] += 1
                log.exception("request failed")
                query.reply_err(json.dumps({"error": f"internal error: {exc}"}))
            finally:
                query.drop()

    # --- robots -----------------------------------------------------------------------------
    def _on_state(self, sample) -> None:
        self.received[str(sample.key_expr)] += 1
        try:
            st = decode(State, sample.payload.to_bytes())
        except TransportError as exc:
            self.counts["bad_states"] += 1
            log.warning("bad state on %s: %s", sample.key_expr, exc)
            return
        self.counts["states"] += 1
        try:
            self._take_state(st, sample)
        except Exception:  # a bug must not stop the service
            self.counts["failures"] += 1
            log.exception("state from %s not handled", st.serialNumber)

    def _take_state(self, st: State, sample) -> None:
        with self.lock:
            prog = self.progress.get(st.serialNumber)
            if prog is None:
                return
            prev = prog.last_state
            if prev is not None and st.headerId <= prev.headerId and st.timestamp <= prev.timestamp:
                return  # a repeated or out-of-order state
            prog.last_state = st
            refused = self._refusal(prog, st)
            if refused is not None:
                threading.Thread(target=self._on_refused, args=(prog.order_id, st.serialNumber, *refused), daemon=True).start()
            if st.orderId != prog.order_id or not prog.order_id:
                return
            mlog = self.logs.get(prog.order_id)
            if mlog is not None:
                mlog.received(str(sample.key_expr), st)
            if st.lastNodeId and (not prog.reached or prog.reached[-1] != f"{st.lastNodeId}#{st.lastNodeSequenceId}"):
                if st.lastNodeSequenceId > 0 and f"{st.lastNodeId}#{st.lastNodeSequenceId}" not in prog.reached:
                    prog.reached.append(f"{st.lastNodeId}#{st.lastNodeSequenceId}")
                    log.info("%s reached %s (%d/%d)", st.serialNumber, st.lastNodeId, len(prog.reached), len(prog.stops))
                    self._save(st.serialNumber)
            done = not st.nodeStates and not st.edgeStates and not st.driving and all(a.actionStatus == "FINISHED" for a in st.actionStates)
            if done and len(prog.reached) >= len(prog.stops) and not prog.finished:
                prog.finished = True
                self._save(st.serialNumber)
                self._clear_order(st.serialNumber)
                log.info("%s finished %s", st.serialNumber, st.orderId)
                if mlog is not None:
                    mlog.event("finished", st.serialNumber)
                self._close_if_done(st.orderId)
                self.lock.notify_all()
                if self.queued:  # off Zenoh's callback thread: planning takes a while
                    threading.Thread(target=self._run_queued, name="queued", daemon=True).start()

    REFUSALS = ("orderError", "orderUpdateError", "validationError", "noRouteError")

    def _refusal(self, prog: RobotProgress, st: State):
        """(orderUpdateId, errorType, description) of a refusal of the robot's current order
        that was not handled yet, or None."""
        if not prog.order_id or prog.finished or prog.lost:
            return None
        for e in st.errors:
            refs = {r.referenceKey: r.referenceValue for r in e.errorReferences}
            if e.errorType in self.REFUSALS and refs.get("orderId") == prog.order_id and refs.get("orderUpdateId") == str(prog.update_id):
                key = (prog.update_id, e.errorType)
                if key not in prog.refusals:
                    prog.refusals.add(key)
                    return prog.update_id, e.errorType, e.errorDescription or ""
        return None

    MAX_UPDATE_RETRIES = 3  # refused updates re-planned from where the robot is, before it is given up

    def _on_refused(self, mission_id: str, robot_id: str, update_id: int, kind: str, why: str) -> None:
        """A robot refused its order or an update: logged, recorded, and the mission goes on. A
        refused first order (the robot did not take the mission) hands its points to the others;
        a refused update is planned again from the robot's real next node."""
        log.warning("%s refused mission %s update %d: %s: %s", robot_id, mission_id, update_id, kind, why)
        with self.lock:
            mlog = self.logs.get(mission_id)
            if mlog is not None:
                mlog.event("order refused", robot_id, f"orderUpdateId {update_id}: {kind}: {why}")
            retry = update_id > 0 and len(self.progress[robot_id].refusals) <= self.MAX_UPDATE_RETRIES
            own = self._outstanding([robot_id])
        if retry:
            try:
                self.replan(mission_id, own, [robot_id])
                return
            except (ConfigError, PlanningError) as exc:
                log.warning("mission %s: the refused update of %s cannot be planned again: %s", mission_id, robot_id, exc)
        self._drop(mission_id, robot_id, f"refused its order ({kind}: {why})")

    def _drop(self, mission_id: str, robot_id: str, why: str) -> None:
        """Take a robot out of a running mission (it refused it): its cached order is cleared, so
        it never drives it later, and its points go to the mission's other robots."""
        with self.lock:
            prog = self.progress[robot_id]
            if prog.order_id != mission_id or prog.finished or prog.lost:
                return
            prog.lost, prog.dropped = True, why
            self._save(robot_id)
            self._clear_order(robot_id)
        self._reassign(mission_id, robot_id, home=False)

    def _clear_order(self, robot_id: str) -> None:
        """Clear the cached order and trajectory of a robot whose part is over: a robot that
        (re)joins later must never be given a finished order to drive again."""
        for pub in self.publishers[robot_id]:
            pub.delete()

    def _close_if_done(self, mission_id: str) -> None:
        """Close the mission's record once every robot of it has finished or is lost."""
        plan = self.plans.get(mission_id)
        mlog = self.logs.get(mission_id)
        if plan is None or mlog is None:
            return
        if all(self.progress[rp.robot.id].finished or self.progress[rp.robot.id].lost for rp in plan.robots):
            digest = self.logs.pop(mission_id).close()
            log.info("record of %s closed (sha256 %s)", mission_id, digest[:16])
            if self.state is not None:
                lost = [f"{rp.robot.id} {self.progress[rp.robot.id].dropped or 'lost'}" for rp in plan.robots if self.progress[rp.robot.id].lost]
                reason = self.incomplete.get(mission_id, "")
                note = reason or (f"robots out: {'; '.join(lost)}; their points re-assigned" if lost else "")
                self.state.mission_ended(mission_id, INCOMPLETE if reason else FINISHED, note, self.clock())

    def _on_connection(self, sample) -> None:
        try:
            msg = decode(Connection, sample.payload.to_bytes())
        except TransportError as exc:
            log.warning("bad connection message on %s: %s", sample.key_expr, exc)
            return
        with self.lock:
            prog = self.progress.get(msg.serialNumber)
            mlog = self.logs.get(prog.order_id) if prog is not None else None
            if mlog is not None:
                mlog.received(str(sample.key_expr), msg)

    def _on_alive(self, sample) -> None:
        serial = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            prog = self.progress.get(serial)
            if prog is None:
                return
            prog.alive = str(sample.kind).endswith("PUT")
            lost_mission = prog.order_id if (not prog.alive and prog.order_id and not prog.finished and not prog.lost) else None
            if lost_mission:
                prog.lost = True
                self._save(serial)
                if lost_mission in self.logs:
                    self.logs[lost_mission].event("robot lost", serial, "liveliness lost")
            elif prog.alive and prog.lost and not prog.finished:  # back: it follows its current order again
                prog.lost = False
                self._save(serial)
                if prog.order_id in self.logs:
                    self.logs[prog.order_id].event("robot back", serial, "liveliness regained")
            self.lock.notify_all()
        log.info("robot %s %s", serial, "is online" if prog.alive else "is gone (liveliness lost)")
        if lost_mission:  # hand its remaining points to the others, off Zenoh's callback thread
            threading.Thread(target=self._reassign, args=(lost_mission, serial), daemon=True).start()

    def _reassign(self, mission_id: str, lost: str, home: bool = True) -> None:
        try:
            with self.lock:
                plan = self.plans[mission_id]
                others = [rp.robot.id for rp in plan.robots if rp.robot.id != lost and not self.progress[rp.robot.id].lost]
                gone = self.progress[lost].dropped or "lost"
            if not others:
                why = f"robot {lost} {gone} and no other robot to take its points"
                log.warning("mission %s: %s: mission incomplete", mission_id, why)
                with self.lock:
                    self.incomplete[mission_id] = why
                    self._close_if_done(mission_id)
                return
            self.replan(mission_id, "all", others)  # 'all': every point of the mission not yet reached
            log.info("mission %s: robot %s %s, its remaining points handed to %s", mission_id, lost, gone, ", ".join(others))
        except (ConfigError, PlanningError) as exc:
            why = f"robot {lost} {gone} and its points could not be re-assigned: {exc}"
            log.warning("mission %s: %s; mission incomplete", mission_id, why)
            with self.lock:
                self.incomplete[mission_id] = why
                self._close_if_done(mission_id)
            return
        if home:
            self._send_home(mission_id, lost)


    def _send_home(self, mission_id: str, robot_id: str) -> None:
        """The current order of a robot whose points went to others: from its next node straight
        home (an update it takes if it comes back, the same way as any update)."""
        with self.lock:
            prog = self.progress[robot_id]
            st = prog.last_state
            if st is None or st.orderId != mission_id or not st.nodeStates:
                return
            nxt = st.nodeStates[0]
            pos = nxt.nodePosition
            start = Start(nxt.nodeId, nxt.sequenceId, (pos.x, pos.y, pos.theta or 0.0))
        try:
            plan = plan_site(self.site, points=[], robots=[robot_id], starts={robot_id: start}, mission_id=mission_id)
        except (ConfigError, PlanningError) as exc:
            log.warning("mission %s: no way home for %s: %s", mission_id, robot_id, exc)
            return
        self.dispatch(plan, update=True)
        log.info("mission %s: %s told to go home when it comes back", mission_id, robot_id)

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
        for obj in (self.queryable, *self.subscribers, self.alive_sub):
            try:
                obj.undeclare()
            except Exception:
                pass
        self.worker.join(timeout=5)
        while True:  # requests still waiting: say so rather than let them time out
            try:
                query = self.requests.get_nowait()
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
