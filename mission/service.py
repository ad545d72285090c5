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
import logging
import queue
from collections import Counter
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from mission.config import Site
from mission.vda import build_order
from mission.plan import Plan, Start, plan_site
from mission.mission_log import MissionLog, record_path
from mission.store import ACTIVE, FINISHED, INCOMPLETE, RobotRow, StateStore, open_state
from mission.tracking import (RobotProgress, StateGate, has_finished, outstanding, parse_node, passed, planned_nodes, points_left,
                              reached_nodes, take_refusal)
from planner import ConfigError, PlanningError
from transport.errors import TransportError
from transport.record import read as read_record
from transport.record import recover
from transport.messages import Connection, State, decode, decode_json, encode, timestamp
from transport.zenoh import alive_pattern, cached_publisher, missions_key, robot_key

log = logging.getLogger("patrol.service")

REQUEST_KEYS = {"points", "robots", "mission_id", "timeout_s"}
REQUEST_QUEUE = 64  # requests waiting to be planned; more are refused at once
LOST_GRACE_S = 10.0  # a robot's liveliness gone this long (no state either) before it counts as lost: a
# router restart or a short link cut loses every token at once, and must not end the mission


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
    if "timeout_s" in data:  # how long the caller waits: a request still queued after that is dropped
        t = data["timeout_s"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not t > 0:
            raise ConfigError("mission request: timeout_s must be a positive number of seconds")
        out["timeout_s"] = float(t)
    for key in ("points", "robots"):
        value = data.get(key, "all")
        if value != "all" and not (isinstance(value, list) and all(isinstance(v, str) for v in value) and len(value) <= 10_000):
            raise ConfigError(f"mission request: {key} must be \"all\" or a list of ids, got {json.dumps(value)[:80]}")
        out[key] = value
    return out


MIN_FREE_BYTES = 50 * 1024 * 1024  # the service does not start recording on less free disk than this


def check_room(records_dir) -> None:
    """Refuse to start on a records folder whose disk is (nearly) full."""
    import shutil

    Path(records_dir).mkdir(parents=True, exist_ok=True)
    free = shutil.disk_usage(records_dir).free
    if free < MIN_FREE_BYTES:
        raise ConfigError(f"{records_dir}: only {free / 1e6:.1f} MB free on its disk, less than the {MIN_FREE_BYTES / 1e6:.0f} MB "
                          "the records need; free some space or choose another --records folder")


def merged(old: Plan, update: Plan) -> Plan:
    """A mission's plan after a route update: the updated robots' plans replace theirs."""
    mine = {rp.robot.id for rp in update.robots}
    return Plan(update.mission_id, update.site, update.version, update.request,
                tuple(rp for rp in old.robots if rp.robot.id not in mine) + update.robots, update.stages_s, update.fleet, update.limits)


class MissionService:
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

    # --- requests ---------------------------------------------------------------------------
    def handle(self, payload: bytes, waited_s: float = 0.0) -> dict:
        """Plan and dispatch one request that waited ``waited_s`` in the queue; returns the
        reply document. One whose caller has given up (``timeout_s`` passed) is not carried out."""
        req = parse_request(payload)
        if waited_s > req.get("timeout_s", float("inf")):
            raise TransportError(f"mission request: dropped unplanned: it waited {waited_s:.1f} s, longer than its caller's "
                                 f"timeout_s {req['timeout_s']:g}")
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

    def _open_log(self, first: Plan, current: Plan, previous=None) -> MissionLog | None:
        """Start the mission's record (or its next part, after a restart), noted in the state
        first; None (and an alarm) when it cannot be written: the mission goes on unrecorded."""
        mission_id = first.mission_id
        part = self._next_part(mission_id)
        path = record_path(self.records_dir, mission_id, time.time_ns(), part)
        if self.state is not None:
            self.state.record_part(mission_id, path)
        try:
            mlog = MissionLog(self.records_dir, first, part=part, previous=previous, path=path,
                              on_failure=lambda why: self._recording_failed(mission_id, why), signing_key=self.signing_key)
        except Exception as exc:  # a full disk, a folder gone
            self._recording_failed(mission_id, f"{type(exc).__name__}: {exc}")
            return None
        self.logs[mission_id] = mlog
        if current is not first:
            mlog.plan_written(current)
        log.info("recording %s to %s", mission_id, path)
        return mlog

    def _recording_failed(self, mission_id: str, why: str) -> None:
        """The record cannot be written (a full disk): one alarm; the mission is still followed."""
        text = f"recording of {mission_id} stopped: {why}; the mission goes on unrecorded"
        log.error("ALARM %s", text)
        if self.state is not None:
            self.state.alarm(mission_id, "", text, self.clock())  # (kept in memory while the disk is full)

    def _state_failed(self, why: str) -> None:
        """The state file cannot be written (a full disk): one alarm per episode, kept (with the
        changes) until it can be; the missions are followed meanwhile."""
        log.error("ALARM %s", why)
        for mission_id in list(self.plans):
            self.state.alarm(mission_id, "", why, self.clock())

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
                    self.progress[r.robot] = RobotProgress(order_id=m.id, stops=tuple(parse_node(v) for v in r.stops), reached=list(r.reached), finished=r.finished,
                                                           lost=r.lost, update_id=r.update_id, alive=self.progress[r.robot].alive)
                mlog = None
                if self.records_dir is not None:
                    previous = self._recovered(m.records[-1]) if m.records else None
                    mlog = self._open_log(first, current, previous)
                    if mlog is not None:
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
            self.requests.put_nowait((time.monotonic(), query))
        except queue.Full:
            self.counts["requests"] += 1
            self.counts["errors"] += 1
            query.reply_err(json.dumps({"error": f"the service is busy: {REQUEST_QUEUE} requests wait already; ask again later"}))
            query.drop()

    def _serve(self) -> None:
        while not self._closed.is_set():
            try:
                queued_at, query = self.requests.get(timeout=0.2)
            except queue.Empty:
                continue
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self.counts["requests"] += 1
            try:
                reply = self.handle(payload, time.monotonic() - queued_at)
                query.reply(query.key_expr, json.dumps(reply))
            except (ConfigError, PlanningError, TransportError) as exc:
                self.counts["errors"] += 1
                log.warning("request refused: %s", exc)
                # the site's name, not where its file lies on the server
                query.reply_err(json.dumps({"error": str(exc).replace(str(self.site.path), f"site {self.site.config.site}")}))
            except Exception as exc:  # a bug must not stop the service
                self.counts["errors"] += 1
                log.exception("request failed")
                query.reply_err(json.dumps({"error": f"internal error: {exc}"}))
            finally:
                query.drop()

    # --- robots -----------------------------------------------------------------------------
    def _on_state(self, sample, robot_id: str) -> None:
        """A state on ``robot_id``'s key: decoded, admitted by its gate (the key's robot, sane
        timestamp, headerId order per connection), recorded either way, then followed."""
        key = str(sample.key_expr)
        self.received[key] += 1
        payload = sample.payload.to_bytes()
        try:
            st = decode(State, payload)
        except TransportError as exc:
            self.counts["bad_states"] += 1
            log.warning("bad state on %s: %s", key, exc)
            self._record_refused(robot_id, key, payload, str(exc))
            return
        connection = str(sample.timestamp.get_id()) if sample.timestamp is not None else ""
        with self.lock:
            verdict = self.gates[robot_id].admit(st.serialNumber, st.manufacturer, st.headerId, st.timestamp, connection, self.clock())
        if verdict.alarm:
            self._alarm(robot_id, verdict.alarm)
        if not verdict.take:
            if verdict.refused:
                self.counts["bad_states"] += 1
                log.warning("state on %s refused: %s", key, verdict.reason)
                self._record_refused(robot_id, key, payload, verdict.reason)
            return
        self.counts["states"] += 1
        try:
            self._take_state(st, key)
        except Exception:  # a bug must not stop the service
            self.counts["failures"] += 1
            log.exception("state from %s not handled", robot_id)

    def _record_refused(self, robot_id: str, key: str, payload: bytes, reason: str) -> None:
        with self.lock:
            mlog = self.logs.get(self.progress[robot_id].order_id)
            if mlog is not None:
                mlog.refused(key, payload, reason)

    def _alarm(self, robot_id: str, text: str) -> None:
        """Something an operator must see: logged, a mission event, and in ``patrol missions``."""
        log.error("ALARM %s", text)
        with self.lock:
            mission_id = self.progress[robot_id].order_id if robot_id in self.progress else ""
            mlog = self.logs.get(mission_id)
            if mlog is not None:
                mlog.event("alarm", robot_id, text)
        if self.state is not None and mission_id:
            self.state.alarm(mission_id, robot_id, text, self.clock())

    def _take_state(self, st: State, key: str) -> None:
        with self.lock:
            rid = st.serialNumber
            prog = self.progress[rid]
            prog.last_state = st
            self._cancel_loss(rid)  # it reports: whatever the liveliness said, it is there
            refused = take_refusal(prog, st.errors)
            if refused is not None:
                threading.Thread(target=self._on_refused, args=(prog.order_id, rid, *refused), daemon=True).start()
            if st.orderId != prog.order_id or not prog.order_id:
                return
            mlog = self.logs.get(prog.order_id)
            if mlog is not None:
                mlog.received(key, st)
            # every planned node up to the last one it reports, also those passed while we
            # could not hear it (the service or the link down)
            new = reached_nodes(prog.stops, {q for _n, q in passed(prog)}, st.lastNodeId, st.lastNodeSequenceId)
            for n, q in new:
                prog.reached.append(f"{n}#{q}")
                log.info("%s reached %s (%d/%d)", rid, n, len(prog.reached), len(prog.stops))
            if new:
                self._save(rid)
            if not prog.finished and has_finished(prog, st):  # (an update counts once the robot's state echoes it)
                prog.finished = True
                self._save(rid)
                self._clear_order(rid)
                log.info("%s finished %s", rid, st.orderId)
                if mlog is not None:
                    mlog.event("finished", rid)
                self._close_if_done(st.orderId)
                self.lock.notify_all()
                if self.queued:  # off Zenoh's callback thread: planning takes a while
                    threading.Thread(target=self._run_queued, name="queued", daemon=True).start()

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
        if plan is None or mission_id in self.ended:
            return
        if all(self.progress[rp.robot.id].finished or self.progress[rp.robot.id].lost for rp in plan.robots):
            self.ended.add(mission_id)
            mlog = self.logs.pop(mission_id, None)
            if mlog is not None:  # (none: not recording, or the record could not be written)
                digest = mlog.close()
                log.info("record of %s closed (sha256 %s)", mission_id, digest[:16])
            if self.state is not None:
                lost = [f"{rp.robot.id} {self.progress[rp.robot.id].dropped or 'lost'}" for rp in plan.robots if self.progress[rp.robot.id].lost]
                reason = self.incomplete.get(mission_id, "")
                note = reason or (f"robots out: {'; '.join(lost)}; their points re-assigned" if lost else "")
                self.state.mission_ended(mission_id, INCOMPLETE if reason else FINISHED, note, self.clock())

    def _on_connection(self, sample, robot_id: str) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        try:
            msg = decode(Connection, payload)
            if msg.serialNumber != robot_id:
                raise TransportError(f"Connection: the body names {msg.serialNumber}, the key is {robot_id}'s")
        except TransportError as exc:
            log.warning("connection message on %s refused: %s", key, exc)
            self._record_refused(robot_id, key, payload, str(exc))
            return
        with self.lock:
            mlog = self.logs.get(self.progress[robot_id].order_id)
            if mlog is not None:
                mlog.received(key, msg)

    def _on_alive(self, sample) -> None:
        serial = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            prog = self.progress.get(serial)
            if prog is None:
                return
            prog.alive = str(sample.kind).endswith("PUT")
            if prog.alive:
                self._cancel_loss(serial)
                if prog.lost and not prog.finished and not prog.dropped:  # back: it follows its current order again
                    prog.lost = False
                    self._save(serial)
                    if prog.order_id in self.logs:
                        self.logs[prog.order_id].event("robot back", serial, "liveliness regained")
            elif prog.order_id and not prog.finished and not prog.lost and serial not in self._loss_timers:
                # a lost link or a lost robot? wait: a router restart takes every token away at once
                timer = threading.Timer(self.lost_grace_s, self._lost, args=(serial,))
                timer.daemon = True
                self._loss_timers[serial] = timer
                timer.start()
                if prog.order_id in self.logs:
                    self.logs[prog.order_id].event("robot silent", serial, f"liveliness lost; lost after {self.lost_grace_s:g} s unless it comes back")
            self.lock.notify_all()
        log.info("robot %s %s", serial, "is online" if prog.alive else "is gone (liveliness lost)")

    def _cancel_loss(self, serial: str) -> None:
        timer = self._loss_timers.pop(serial, None)
        if timer is not None:
            timer.cancel()
            log.info("robot %s is back within the grace period", serial)

    def _lost(self, serial: str) -> None:
        """The grace period has passed with neither liveliness nor a state: the robot is lost."""
        with self.lock:
            if self._loss_timers.pop(serial, None) is None or self._closed.is_set():
                return
            prog = self.progress[serial]
            if prog.alive or prog.finished or prog.lost or not prog.order_id:
                return
            prog.lost = True
            self._save(serial)
            mission_id = prog.order_id
            if mission_id in self.logs:
                self.logs[mission_id].event("robot lost", serial, f"no liveliness and no state for {self.lost_grace_s:g} s")
            self.lock.notify_all()
        log.warning("robot %s lost (no liveliness and no state for %g s)", serial, self.lost_grace_s)
        self._reassign(mission_id, serial)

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
