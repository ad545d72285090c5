"""Plans out to the robots: a new patrol, planned with the points left unread before carried
over into it; a route update of a running mission, planned from where its robots are (one at a
time per mission); either dispatched: the core told (``ServiceCore.dispatched``), the plan
recorded (MCAP) and stored (SQLite), each robot's trajectory and order published
(``mission.service.outbox``). Part of the adapter: planning runs on the caller's thread (a
request's worker, a re-plan's own thread), the core is used under the service's lock.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace

from mission.planning.plan import Plan, plan_site
from mission.results import ledger
from mission.service import core as c
from mission.service.common import ServiceStopping, log, merged
from mission.service.passage import may_yield, snapshot, yield_gates
from mission.service.updates import NotYet


class Dispatcher:
    """The plans of one ``MissionService``, planned and sent."""

    def __init__(self, service):
        self.service = service
        self.updating: dict = {}  # mission id -> the lock its route updates are planned under, one at a time

    def new_patrol(self, points, robots, label: str) -> Plan:
        """Plan and dispatch a new mission (a request, a scheduled patrol), with the points left
        unread before carried over into it (``results.ledger.carried``: until one is read, or an
        operator answers its finding)."""
        svc = self.service
        carried = []
        if svc.state is not None and points != "all":
            points = svc.site.point_ids(points)
            carried = ledger.carried(points, svc.state.findings(svc.site.config.site, open_only=True), svc.robot_ids(robots),
                                     svc.site.config.inspection)
            points = [*points, *(p for p, _m in carried)]
        plan = plan_site(svc.site, points=points, robots=robots, label=label, starts=standing(svc, robots) or None,
                         blockages=svc.blockages.current())
        self.dispatch(plan)
        for point, mission in carried:
            log.info("mission %s: %s carried over: not read on mission %s", plan.mission_id, point, mission)
            svc.recorder.write(plan.mission_id, lambda mlog: mlog.event("carried over", "", f"{point}: not read on mission {mission}"))
        return plan

    def replan(self, mission_id: str, points, robots, again=(), withdrawn=()) -> Plan:
        """A route update of a running mission, from each chosen robot's next node (``again``:
        points passed already to visit again; ``withdrawn``: points an operator took out, kept
        with the revision so that a restarted service owes no outcome for them either). One at a time per mission: an update planned
        while another is, from the same states, would stitch where the robot no longer is."""
        svc = self.service
        with svc.lock:
            one = self.updating.setdefault(mission_id, threading.Lock())
        with one:
            return self._replan(mission_id, points, robots, again, withdrawn)

    def _replan(self, mission_id: str, points, robots, again, withdrawn, alone: bool | None = None) -> Plan:
        svc = self.service
        if alone is None:  # one robot of a mission with a precedence: it yields to the others, who keep their orders
            with svc.lock:
                alone = robots != "all" and len(robots) == 1 and may_yield(svc.core, mission_id, robots[0])
        upd = when_ready(lambda: svc.core.updates.begin(mission_id, points, robots, again, alone=alone), svc.lock)
        elapsed = round(max(0.0, svc.clock() - svc.core.started.get(mission_id, svc.clock())), 3)
        try:
            plan = plan_site(svc.site, points=upd.points, robots=sorted(r for r in upd.starts if r not in (upd.fixed or {})), starts=upd.starts,
                             mission_id=mission_id, elapsed_s=elapsed, blockages=svc.blockages.current(), fixed=upd.fixed)
            held = ()
            if alone:
                with svc.lock:
                    rp = yield_gates(svc.core, mission_id, plan.robots[0]) if len(plan.robots) == 1 else None
                    # those held before its start keep their bases as they are until it is out (``Passage.planned``)
                    held = tuple(o for o, _n, _m, _sp in svc.core.passage.holds_of.get((mission_id, robots[0]), ())) if rp is not None else ()
                    for o in held:
                        svc.core.progress[o].replanning = True
                if rp is None:  # (another parks in it, or is released too far: all planned again)
                    log.info("mission %s: the update of %s cannot yield to the others: every robot planned again", mission_id, robots[0],
                             extra={"mission": mission_id})
                    with svc.lock:
                        svc.core.updates.planned(upd.starts)
                    return self._replan(mission_id, points, robots, again, withdrawn, alone=False)
                plan = replace(plan, robots=(rp,))
        except BaseException:
            with svc.lock:
                svc.core.updates.planned(upd.starts)
            raise
        try:
            return self._send(mission_id, plan, upd, withdrawn, alone)
        finally:
            with svc.lock:
                svc.core.updates.planned(held)

    def _send(self, mission_id: str, plan: Plan, upd, withdrawn, alone: bool) -> Plan:
        svc = self.service
        # the robots sent the update have their bases held until it is out (``ServiceCore.dispatched``
        # frees them): a base extended in between, on the old plan, would make the update start
        # behind the robot, and the robot refuse it
        with svc.lock:
            svc.core.findings.withdraw(mission_id, withdrawn)  # (with the decision to send: nothing closes the mission between)
            useful = svc.core.updates.worth_sending(plan)
            if not useful:
                c.unserved(svc.core, plan)
            svc.core.updates.planned([r for r in upd.starts if r not in {rp.robot.id for rp in useful}])
        if useful:
            try:
                self.dispatch(replace(plan, robots=useful), update=True, withdrawn=withdrawn, alone=alone)
            finally:
                with svc.lock:  # (sent: freed already; not sent, the service stopping: freed here)
                    svc.core.updates.planned([rp.robot.id for rp in useful])
        return plan

    def dispatch(self, plan: Plan, update: bool = False, withdrawn=(), alone: bool = False) -> None:
        """Publish each robot's trajectory, then its order (update 0, or the next update).
        ``alone``: an update of one robot that yields to the others (the mission's precedence
        and fleet report stand). ServiceStopping once the service is stopping: nothing of the
        plan is sent or recorded."""
        svc = self.service
        sent, request = plan.robots, plan.request
        with svc.lock:
            if svc.closing:  # (set under this lock: a plan finished as the service stops goes nowhere)
                raise ServiceStopping(f"plan {plan.mission_id} not dispatched: the service is stopping")
            if update:  # the mission's robots not in this update keep their plans
                old = svc.core.plans[plan.mission_id]
                plan = replace(merged(old, plan), fleet=old.fleet) if alone else merged(old, plan)
            ids = svc.core.dispatched(plan, sent, update, svc.clock(), alone=alone, sent_now=False)  # (the outbox says when each went)
            if not update and svc.state is not None:  # (each point's baseline: its last good readings)
                svc.core.findings.ledgers[plan.mission_id].history = svc.state.history(svc.site.config.site, set(plan.request.points))
            svc.recorder.planned(plan, update)
            for o in svc.observers:  # (its planning time, for the metrics)
                o.planned(plan, update)
            if svc.state is not None:
                rows = [svc.core.row(rp.robot.id) for rp in sent]
                if update:  # (a yielding update keeps the precedence as it is now, for a restart: ``passage.restored``)
                    kept = {"yielding": snapshot(svc.core.passage.missions[plan.mission_id], sent[0])} if alone else {}
                    svc.state.revision_added(plan.mission_id, {**request.to_dict(), **({"withdrawn": sorted(withdrawn)} if withdrawn else {}), **kept},
                                             svc.clock(), rows)
                else:
                    svc.state.mission_started(plan.mission_id, svc.site.config.site, request.to_dict(), svc.core.started[plan.mission_id], rows)
        svc.outbox.publish(plan.mission_id, sent, ids, "update" if update else "dispatch")
        if request.blockages:  # (its plan drew them into the site: the next blockage's copies made again)
            svc.blockages.spare()


def standing(svc, robots) -> dict:
    """Where the robots away from home stand (a new mission begins there)."""
    with svc.lock:
        return c.where(svc.core, svc.robot_ids(robots), {r.id: r.start for r in svc.site.config.robots})


NOT_YET_WAIT_S = 10.0  # a re-plan right after a dispatch waits this long in all for the robots to answer their orders


def when_ready(decide, lock, wait_s: float = NOT_YET_WAIT_S, clock=time.monotonic):
    """``decide()`` under ``lock`` (a ``threading.Condition``), tried again while it raises NotYet
    (robots that have not answered their latest order yet): each time the lock is notified (the
    inbox notifies it on each state it takes, and when a visualization acknowledges an order),
    for ``wait_s`` in all; then the last NotYet is raised."""
    deadline = clock() + wait_s
    with lock:
        while True:
            try:
                return decide()
            except NotYet:
                left = deadline - clock()
                if left <= 0:
                    raise
                lock.wait(left)
