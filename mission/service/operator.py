"""Operator control, pure: what cancelling a mission, pausing and resuming robots send (VDA 5050
instant actions) and what the robots' states then mean. Part of the service's core
(``ServiceCore.operator``), under the same lock.

Instant actions have no cache: one sent while a robot's link is down never reaches it. A cancel,
pause or resume is therefore followed until the robot's ``actionStates`` report it FINISHED or
FAILED, and sent again (the same actionId) every ``ACK_TIMEOUT_S`` of service time while they do
not, at most ``MAX_RESENDS`` times, then an alarm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mission.errors import RequestError
from mission.service.decisions import Alarm, ClearOrder, Finished, Instant, Note, Save, Shifted
from mission.vda.reports import RobotProgress, outstanding

CANCELLED = "cancelled"  # how a cancelled mission ends (as mission.service.store names it)
ACK_TIMEOUT_S = 3.0  # an instant action the robot's state does not report done this long (service time) is sent again ...
MAX_RESENDS = 5  # ... this many times, then an alarm
FOLLOWED = ("cancelOrder", "startPause", "stopPause")


@dataclass
class OperatorControl:
    """The operator's cancels and pauses over the core's robots and plans."""

    core: object  # the ServiceCore
    paused: set = field(default_factory=set)  # robots the operator paused
    stopped_since: dict = field(default_factory=dict)  # robot -> service time its state first said paused
    actions: int = 0  # instant actions sent (their ids count on)
    unconfirmed: dict = field(default_factory=dict)  # robot -> [type, actionId, service time sent, resends] not yet reported done

    def _action_id(self, kind: str, robot: str) -> str:
        """A new instant action's id: ``<type>:<robot>:<n>``; a cancel, pause or resume is followed
        until the robot reports it done (see the module docstring)."""
        self.actions += 1
        ident = f"{kind}:{robot}:{self.actions}"
        if kind in FOLLOWED:
            self.unconfirmed[robot] = [kind, ident, self.core.now, 0]
        return ident

    def confirm(self, robot: str, st, now: float) -> list:
        """The robot's state on the instant action it was last sent: reported done, or sent again."""
        sent = self.unconfirmed.get(robot)
        if sent is None:
            return []
        kind, ident, at, resends = sent
        if any(a.actionId == ident and a.actionStatus in ("FINISHED", "FAILED") for a in st.actionStates):
            del self.unconfirmed[robot]
            return []
        if now - at < ACK_TIMEOUT_S:
            return []
        mission = self.core.progress[robot].mission
        if resends >= MAX_RESENDS:
            del self.unconfirmed[robot]
            return [Alarm(mission, robot, f"{robot} has not reported {kind} ({ident}) done after {MAX_RESENDS} resends")]
        sent[2:] = [now, resends + 1]
        return [Instant(mission, robot, ((kind, ident),)),
                Note(mission, robot, "instant action resent", f"{kind} ({ident}) not reported done within {ACK_TIMEOUT_S:g} s "
                                                                f"(resend {resends + 1} of {MAX_RESENDS})")]

    def cancel(self, mission: str, robots) -> list:
        """Cancel ``mission`` for ``robots`` ('all' or ids): a ``cancelOrder`` to each of them
        still driving it. RequestError when there is no such running mission or nothing to cancel."""
        plan = self.core.plans.get(mission)
        if plan is None or mission in self.core.ended:
            raise RequestError(f"cancel: no running mission {mission!r}")
        ids = [rp.robot.id for rp in plan.robots]
        for rid in ([] if robots == "all" else robots):
            if rid not in ids:
                raise RequestError(f"cancel: robot {rid!r} is not in mission {mission} (its robots: {', '.join(ids)})")
        out: list = []
        for rid in ids if robots == "all" else robots:
            prog = self.core.progress[rid]
            if prog.mission != mission or prog.finished or prog.lost or prog.cancel:
                continue  # done, out, or already being cancelled: a repeated cancel changes nothing
            prog.cancel = self._action_id("cancelOrder", rid)
            out += [Instant(mission, rid, (("cancelOrder", prog.cancel),)), Note(mission, rid, "cancel requested", prog.cancel)]
        if not out:
            raise RequestError(f"cancel: mission {mission}: nothing left to cancel (its robots are done, out or already being cancelled)")
        return out

    def cancel_outcome(self, robot: str, prog: RobotProgress, st) -> list:
        """The robot's state on a cancel it was sent: stopped (FINISHED) or not (FAILED)."""
        done = next((a for a in st.actionStates if a.actionId == prog.cancel and a.actionStatus in ("FINISHED", "FAILED")), None)
        if done is None:
            return []
        mission, prog.cancel = prog.mission, ""
        if done.actionStatus == "FAILED":
            return [Alarm(mission, robot, f"cancel of {mission} failed at {robot}: {done.resultDescription or 'no reason given'}")]
        p = st.agvPosition
        where = f"stopped at ({p.x:.2f}, {p.y:.2f})" if p is not None else "stopped"
        prog.cancelled, prog.finished = f"{where} after node {st.lastNodeId} (sequenceId {st.lastNodeSequenceId})", True
        self.core.findings.kept_from(mission, outstanding([prog]), f"cancelled by the operator ({robot} {where})")
        return [Save(robot), ClearOrder(robot), Note(mission, robot, "cancelled", prog.cancelled), Finished(robot, mission),
                *self.core.close_if_done(mission)]

    def _known(self, robots, what: str) -> None:
        for rid in robots:
            if rid not in self.core.progress:
                raise RequestError(f"{what}: unknown robot {rid!r} (the site's robots: {', '.join(sorted(self.core.progress))})")

    def pause(self, robots) -> list:
        """Stand ``robots`` still (``startPause``). Nobody else need be paused with them: the
        precedence holds exactly the robots that must pass after a paused one (at their gates,
        by their bases), and lets the others go on."""
        self._known(robots, "pause")
        out: list = []
        for rid in robots:
            if rid in self.paused:
                continue
            self.paused.add(rid)
            mission = self.core.progress[rid].mission
            out += [Instant(mission, rid, (("startPause", self._action_id("startPause", rid)),)), Note(mission, rid, "pause requested")]
        return out

    def resume(self, robots) -> list:
        """Let paused ``robots`` go on (``stopPause``)."""
        self._known(robots, "resume")
        out: list = []
        for rid in robots:
            if rid not in self.paused:
                continue
            self.paused.discard(rid)
            mission = self.core.progress[rid].mission
            out += [Instant(mission, rid, (("stopPause", self._action_id("stopPause", rid)),)), Note(mission, rid, "resume requested")]
        return out

    def paused_or_not(self, robot: str, st, now: float) -> list:
        """A state saying the robot stands paused, or goes on after a pause (its ETAs move later);
        the instant action it was last sent, confirmed or sent again."""
        mission = self.core.progress[robot].mission
        out = self.confirm(robot, st, now)
        if st.paused and robot not in self.stopped_since:
            self.stopped_since[robot] = now
            p = st.agvPosition
            return out + [Note(mission, robot, "paused", f"at ({p.x:.2f}, {p.y:.2f})" if p is not None else "")]
        if not st.paused and robot in self.stopped_since:
            delay = round(now - self.stopped_since.pop(robot), 1)
            return out + [Note(mission, robot, "resumed", f"after {delay:g} s: its ETAs are {delay:g} s later"), Shifted(mission, robot, delay)]
        return out

    def is_paused(self, robot: str) -> bool:
        """Does the robot's last state say it stands paused?"""
        return robot in self.stopped_since
