"""What the service plans besides requests: scheduled patrols (dispatched, or queued while their robots are out on an earlier mission), the re-plans the core decides (points handed over, a robot sent home), and resuming the active missions of a state file after a restart."""

from __future__ import annotations

from mission.errors import ConfigError, PlanningError, RequestError
from mission.site.nodes import is_point
from mission.planning.plan import plan_site
from mission.service.common import log, operator_event
from mission.service.core import Replan, ready
from mission.service.recording import rebuild, recovered
from mission.service.store import ACTIVE, INCOMPLETE


class Patrols:
    """The scheduled patrols of one service (``mission.service.MissionService``)."""

    def __init__(self, service):
        self.service = service
        self.queued: list = []  # scheduled runs and bookings (mission.site.schedule.Run, Booking) waiting for their robots

    def run(self, run) -> None:
        """Plan and dispatch one scheduled patrol, or queue it while its robots are out on an
        earlier mission; failures are logged and kept in the state."""
        svc = self.service
        site = svc.site.config.site
        busy = svc.busy(run.request["robots"])
        if busy:
            with svc.lock:  # (its row too: an unbook or a switch-off taking it back writes after it, not before)
                self.queued.append(run)
                if svc.state is not None:
                    svc.state.schedule_run(site, run.key, "queued", svc.clock())
            log.info("scheduled patrol %s queued: %s", run.key, ", ".join(f"{r} is out on {m}" for r, m in sorted(busy.items())))
            return
        try:
            svc.control.check_fit(svc.robot_ids(run.request["robots"]))
            plan = svc.dispatcher.new_patrol(run.request["points"], run.request["robots"], f"schedule {run.key}")
            if svc.state is not None:
                svc.state.schedule_run(site, run.key, "dispatched", svc.clock(), plan.mission_id)
            log.info("scheduled patrol %s dispatched as %s", run.key, plan.mission_id, extra={"mission": plan.mission_id})
            if getattr(run, "by", ""):  # (a booking: who booked it, in the mission's record)
                operator_event(svc, [plan.mission_id], "", f"{run.by}: booked the patrol for {run.when.isoformat(timespec='minutes')} ({run.id})")
            for u in plan.limits.unserved:
                log.warning("scheduled patrol %s: point %s not served: %s", run.key, u.id, u.reason)
        except (ConfigError, PlanningError) as exc:
            if svc.state is not None:
                svc.state.schedule_run(site, run.key, f"failed: {exc}"[:500], svc.clock())
            log.warning("scheduled patrol %s not dispatched: %s", run.key, exc)

    def take_back(self, which) -> list:
        """The queued patrols ``which(run)`` picks (a booking removed, a daily patrol switched
        off), taken off the queue: returned."""
        with self.service.lock:
            out = [run for run in self.queued if which(run)]
            self.queued = [run for run in self.queued if run not in out]
        return out

    def run_queued(self) -> None:
        """Dispatch the queued patrols whose robots are back, in the order they were due."""
        svc = self.service
        with svc.lock:
            start = ready(svc.core, [(run, svc.robot_ids(run.request["robots"])) for run in self.queued])
            self.queued = [run for run in self.queued if run not in start]
        for run in start:
            self.run(run)


def carry_out(svc, d: Replan) -> None:
    """Plan a Replan decision; when it cannot be planned, the core decides what follows."""
    with svc.lock:
        had = {r: set(svc.core.outstanding([r])) for r in d.robots}  # (what each had before: the rest is handed to it)
    try:
        plan = svc.dispatcher.replan(d.mission, d.points, d.robots, again=d.again)  # (waits while the robots have not reported on their orders yet)
    except (ConfigError, PlanningError, RequestError) as exc:
        with svc.lock:
            if d.retry_of:  # a refused update that cannot be planned again: the robot is out
                log.warning("mission %s: the refused update of %s cannot be planned again: %s", d.mission, d.retry_of, exc)
                svc.apply(svc.core.losses.drop(d.mission, d.retry_of, d.why))
            else:
                svc.apply(svc.core.losses.give_up(d.mission, f"{d.why} and its points could not be re-assigned: {exc}"))
        return
    if not d.retry_of:
        log.info("mission %s: %s; %s", d.mission, d.why, handed_text(plan, had), extra={"mission": d.mission})
    if d.then_home:
        send_home(svc, d.mission, d.then_home)


def handed_text(plan, had: dict) -> str:
    """What a re-plan handed to whom (every robot with points in it got its order; ``had``:
    robot id -> the points it had before) and what it could not."""
    mine = [(rp.robot.id, [s for s in rp.stop_ids if is_point(s) and s not in had.get(rp.robot.id, ())]) for rp in plan.robots]
    said = [f"{', '.join(ps)} handed to {rid} (in its order now)" for rid, ps in mine if ps]
    said += [f"{u.id} not handed over: {u.reason}" for u in plan.limits.unserved]
    return "; ".join(said) or "no point left to hand over"


def send_home(svc, mission_id: str, robot_id: str) -> None:
    """The current order of a robot whose points went to others: from its next node straight
    home (an update it takes if it comes back, the same way as any update)."""
    with svc.lock:
        start = svc.core.updates.next_node(mission_id, robot_id)
    if start is None:
        return
    try:
        own = f"lost-{robot_id}"  # (its own space, kept out of while it is lost, is no obstacle to itself: its home may be in it)
        plan = plan_site(svc.site, points=[], robots=[robot_id], starts={robot_id: start}, mission_id=mission_id,
                         blockages=tuple(b for b in svc.blockages.current() if b[0] != own))
    except (ConfigError, PlanningError) as exc:
        log.warning("mission %s: no way home for %s: %s", mission_id, robot_id, exc, extra={"mission": mission_id, "robot": robot_id})
        return
    svc.dispatcher.dispatch(plan, update=True)
    log.info("mission %s: %s told to go home when it comes back", mission_id, robot_id, extra={"mission": mission_id, "robot": robot_id})


def owed(revisions) -> list:
    """The points a stored mission owes an outcome for: those its revisions asked for, less
    those an operator's later update took out (its ``withdrawn``), in the order first asked."""
    out: dict = {}
    for r in revisions:
        out.update((p, None) for p in (r.get("points") or ()) if p != "all")
        for p in r.get("withdrawn", ()):
            out.pop(p, None)
    return list(out)


def resume_missions(svc) -> None:
    """Take up every active mission of the service's site from its state file (after a restart
    or a kill): plans rebuilt, progress restored, the record's last part recovered if it was cut
    short and continued in a new part, each robot's current order published again (the same
    orderUpdateId: a robot that has it ignores it, one that lost it takes it)."""
    for m in svc.state.missions(site=svc.site.config.site, status=ACTIVE):
        if m.damaged:  # (set aside: the service starts without it)
            svc.state.mission_ended(m.id, INCOMPLETE, f"cannot resume: its stored state is damaged: {m.damaged}", svc.clock())
            log.error("mission %s cannot be resumed: its stored state is damaged: %s; it is ended incomplete, the service starts without it",
                      m.id, m.damaged)
            continue
        try:
            first, current = rebuild(svc.site, m)
        except (ConfigError, PlanningError, KeyError, TypeError, ValueError) as exc:  # (a stored request of another shape: set aside too)
            svc.state.mission_ended(m.id, INCOMPLETE, f"cannot resume: {exc}", svc.clock())
            log.warning("mission %s cannot be resumed: %s", m.id, exc)
            continue
        with svc.lock:
            to_send = svc.core.resumed(current, m.started_at, m.robots, owed(m.revisions), whole="yielding" in m.revisions[-1])
            site = svc.site.config.site  # (its readings so far, so that none is taken twice, and its points' baselines)
            svc.core.findings.resumed(m.id, svc.state.readings(site=site, mission_id=m.id),
                                      svc.state.history(site, set(current.request.points), not_of=m.id))
            previous = recovered(m.records[-1]) if m.records else None
            svc.recorder.resumed(first, current, previous)
        svc.outbox.publish(m.id, to_send, {rp.robot.id: svc.core.progress[rp.robot.id].update_id for rp in to_send}, "resent")
        log.info("resumed mission %s: %d robots still out", m.id, len(to_send))
        with svc.lock:
            svc.apply(svc.core.close_if_done(m.id))
