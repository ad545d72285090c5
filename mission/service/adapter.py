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
adapter decodes what Zenoh delivers (``mission.service.inbox``), hands it to the core under one
lock, and carries out the decisions it returns: publishing (``mission.service.outbox``), timers,
SQLite (``mission.service.store``), MCAP (``mission.service.recording``). Plans are made and
sent by ``mission.service.dispatching``, off Zenoh's threads (requests on the worker of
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

from mission.site.models import Site
from mission.errors import PlanningError, RequestError
from mission.service import core as c
from mission.service.alarms import Alarms
from mission.service.blockages import Blockages
from mission.service.calendar import Calendar
from mission.service.control import Control
from mission.service.dispatching import Dispatcher
from mission.service.common import (
    LOST_GRACE_S,
    ServiceStopping,
    check_room,
    log,
    operator_event,
    parse_request,
    public_text,
    reply_of,
)
from mission.service.inbox import Inbox
from mission.service.jobs import Patrols, carry_out, resume_missions
from mission.service.outbox import Outbox
from mission.service.recording import Recorder
from mission.service.requests import RequestQueue
from mission.service.store import ACTIVE, INCOMPLETE, StateStore, open_state
from transport.keys import alarms_key, blockages_key, control_key, missions_key, schedule_key
from transport.messages import timestamp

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
        self.lock = threading.Condition()  # (reentrant) the core, the records and the timers are used under it
        self.timers = GraceTimers(lost_grace_s, self._grace_over)
        self.patrols = Patrols(self)  # scheduled patrols, and those waiting for their robots
        self.counts = Counter({"requests": 0, "errors": 0, "states": 0, "visualizations": 0, "bad_states": 0, "failures": 0, "expired": 0})
        self.received: Counter = Counter()  # state, connection and factsheet samples per key, good or bad
        self.observers: list = []  # told .planned(plan, update) of each plan dispatched, .acked(robot, s) of each order echoed (mission.operations)
        self.outbox = Outbox(self)  # each robot's order and trajectory, cached for late joiners
        self.inbox = Inbox(self)  # each robot's state and connection, on its exact key, and the liveliness of all
        self.dispatcher = Dispatcher(self)  # new patrols and route updates, planned and sent
        public = self.public = lambda text: public_text(text, site)  # noqa: E731
        from mission.sites.adapter import SiteEndpoint

        self.endpoint = SiteEndpoint(self)  # its liveliness and claim (before any request is taken or anything resent), what a control room asks
        self.blockages = Blockages(self)  # paths found blocked: kept out of by every plan until cleared
        self.recorder.blockages(self.blockages.current())
        self.control = Control(self)  # operator control: cancel, pause, resume (VDA 5050 instant actions)
        self.alarms = Alarms(self)  # what the patrol found: kept, published, answered
        self.calendar = Calendar(self)  # the daily patrols switched on or off, the patrols booked for a time (its clock: start)
        # the queryables: mission requests, blockages, control, findings, schedule; each request queue has a worker of its own
        handlers = (self.handle, self.blockages.handle, self.control.handle, self.alarms.handle, self.calendar.handle)
        self.queues = [RequestQueue(h, self.counts, public) for h in handlers]
        self.requests = self.queues[0]
        self.queryables = [session.declare_queryable(key(site.config.site), q.on_query)
                           for key, q in zip((missions_key, blockages_key, control_key, alarms_key, schedule_key), self.queues)]
        if self.state is not None:
            if resume:
                resume_missions(self)
            else:
                for m in self.state.missions(site=site.config.site, status=ACTIVE):
                    self.state.mission_ended(m.id, INCOMPLETE, "not resumed: a later service was started without resuming", self.clock())
        log.info("serving %s on %s", site.config.site, missions_key(site.config.site))

    # --- requests -------------------------------------------------------------------------------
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
                gone = self.core.updates.withdrawn(req["mission_id"], req["points"], req["robots"])
            plan = self.dispatcher.replan(req["mission_id"], req["points"], req["robots"], withdrawn=gone)
        else:
            busy = self.busy(req["robots"])
            if busy:
                raise PlanningError("robots busy: " + ", ".join(f"{r} is out on mission {m}" for r, m in sorted(busy.items()))
                                    + "; change that mission (patrol request --mission " + sorted(busy.values())[0]
                                    + " ...), or ask again when it is done")
            plan = self.dispatcher.new_patrol(req["points"], req["robots"], f"dispatch {timestamp(self.clock())}")
        if req.get("by"):
            operator_event(self, [plan.mission_id], "", f"{req['by']}: " + ("changed the patrol" if "mission_id" in req else "requested the patrol"))
        return reply_of(plan)

    def busy(self, robots) -> dict:
        """Robot id -> the mission it is out on, for those of ``robots`` ('all' or ids) that are."""
        with self.lock:
            return self.core.busy(self.robot_ids(robots))

    def robot_ids(self, robots) -> list[str]:
        return [r.id for r in self.site.config.robots] if robots == "all" else list(robots)

    # --- what the robots' timers say -----------------------------------------------------------
    def _grace_over(self, robot_id: str, timer) -> None:
        with self.lock:
            if not self.timers.expired(robot_id, timer):
                return
            self.apply(self.core.losses.grace_over(robot_id, self.lost_grace_s, self.clock()))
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
                threading.Thread(target=self.outbox.publish, args=args, daemon=True).start()
            elif isinstance(d, c.Save):
                if self.state is not None and self.core.progress[d.robot].mission:
                    self.state.robot_changed(self.core.progress[d.robot].mission, self.core.row(d.robot), self.clock())
            elif isinstance(d, c.ClearOrder):  # a robot that (re)joins later must never drive a finished order
                self.outbox.clear(d.robot)
            elif isinstance(d, c.StartGrace):
                self.timers.start(d.robot)
            elif isinstance(d, c.StopGrace):
                self.timers.stop(d.robot)
            elif isinstance(d, c.Refusal):
                log.warning("%s refused mission %s update %d: %s: %s", d.robot, d.mission, d.update_id, d.kind, d.why,
                            extra={"mission": d.mission, "robot": d.robot})
                self.apply(self.core.losses.after_refusal(d))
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
                self.dispatcher.updating.pop(d.mission, None)  # (an ended mission takes no more route updates)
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
        self.calendar.close()
        self.control.close()
        self.alarms.close()
        try:
            self.endpoint.close()
        except Exception:
            pass
        for obj in self.queryables:
            try:
                obj.undeclare()
            except Exception:
                pass
        self.inbox.close()
        self.outbox.close()
        for q in self.queues:  # (all told first: their workers stop side by side)
            q.closed.set()
        for q in self.queues:
            q.close(wait_s)
        with self.lock:
            self.recorder.close()
        if self.state is not None:
            self.state.close()
