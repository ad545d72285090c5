"""Robots lost to a mission, and back, pure: part of the core (``ServiceCore.losses``), under the
same lock.

A robot whose liveliness goes is given a grace period (a router restart takes every token away
at once); silent past it (``grace_over``), it is lost: its points go to the mission's other
robots and it is sent home for when it comes back. A robot that refuses its first order is
dropped the same way; a refused update is planned again from where the robot is, at most
``MAX_UPDATE_RETRIES`` times in a row (``after_refusal``). With no robot left to take the points,
the mission is given up (``give_up``): it ends incomplete once its robots are done or gone.
"""

from __future__ import annotations

from dataclasses import dataclass

from mission.service.decisions import Alarm, ClearOrder, Note, Refusal, Replan, Save, StartGrace, StopGrace, Unreserve
from mission.vda.reports import outstanding, refused_updates

MAX_UPDATE_RETRIES = 3  # refused updates in a row re-planned from where the robot is, before it is given up


@dataclass
class Losses:
    """The robots of the core's missions that go silent, are lost or dropped, or come back (see the module docstring)."""

    core: object  # the ServiceCore

    def alive(self, robot: str, alive: bool, grace_s: float, in_grace: bool) -> list:
        """The robot's liveliness token came (``alive``) or went; ``in_grace``: its grace period runs."""
        core = self.core
        prog = core.progress.get(robot)
        if prog is None:
            return []
        prog.alive = alive
        if alive:
            out: list = [StopGrace(robot)]
            if prog.lost and not prog.finished and not prog.dropped:  # back: it follows its current order again
                prog.lost = False
                out += [Save(robot), Note(prog.mission, robot, "robot back", "liveliness regained"), Unreserve(robot)]
            return out
        if prog.mission and not prog.finished and not prog.lost and not in_grace:
            # a lost link or a lost robot? wait: a router restart takes every token away at once
            return [StartGrace(robot), Note(prog.mission, robot, "robot silent", f"liveliness lost; lost after {grace_s:g} s unless it comes back")]
        return []

    def grace_over(self, robot: str, grace_s: float, now: float | None = None) -> list:
        """The grace period passed with neither liveliness nor a state: the robot is lost, its
        points go to the mission's others and it is sent home."""
        core = self.core
        prog = core.progress[robot]
        if prog.alive or prog.finished or prog.lost or not prog.mission:
            return []
        core.now = max(core.now, now if now is not None else core.now)
        prog.lost = True
        core.findings.kept_from(prog.mission, outstanding([prog]), f"robot {robot} lost (no liveliness and no state for {grace_s:g} s)")
        reserve = core.passage.reserve(prog.mission, robot)
        return [Save(robot), Note(prog.mission, robot, "robot lost", f"no liveliness and no state for {grace_s:g} s"),
                *([reserve] if reserve is not None else []), *self.reassign(prog.mission, robot, home=True)]

    def after_refusal(self, r: Refusal) -> list:
        """A refused first order drops the robot (its points go to the others); a refused update
        is planned again from the robot's next node, at most ``MAX_UPDATE_RETRIES`` times in a row. An
        update the robot overtook is no fault of the robot's: noted, without an alarm."""
        core = self.core
        out = refusal_said(r)
        prog = core.progress[r.robot]
        taken = prog.last_state.orderUpdateId if prog.last_state is not None and prog.last_state.orderId == prog.order_id else -1
        in_a_row = sum(1 for u in refused_updates(prog) if u > taken)  # (since the last update it took)
        if r.update_id > 0 and in_a_row <= MAX_UPDATE_RETRIES:
            return out + [Replan(r.mission, core.outstanding([r.robot]), (r.robot,), why=f"refused its order ({r.kind}: {r.why})",
                                 retry_of=r.robot)]
        return out + self.drop(r.mission, r.robot, f"refused its order ({r.kind}: {r.why})")

    def drop(self, mission: str, robot: str, why: str) -> list:
        """Take a robot out of a running mission: its cached order is cleared (it never drives
        it later) and its points go to the mission's other robots."""
        core = self.core
        prog = core.progress[robot]
        if prog.mission != mission or prog.finished or prog.lost:
            return []
        prog.lost, prog.dropped = True, why
        core.findings.kept_from(mission, outstanding([prog]), f"robot {robot} {why}")
        return [Save(robot), ClearOrder(robot), *self.reassign(mission, robot, home=False)]

    def reassign(self, mission: str, gone: str, home: bool) -> list:
        """The points of robot ``gone`` to the mission's robots still in it, or the mission is incomplete."""
        core = self.core
        others = tuple(rp.robot.id for rp in core.plans[mission].robots
                       if rp.robot.id != gone and not core.progress[rp.robot.id].lost and not core.progress[rp.robot.id].cancel
                       and not core.progress[rp.robot.id].cancelled)
        what = core.progress[gone].dropped or "lost"
        if not others:
            return self.give_up(mission, f"robot {gone} {what} and no other robot to take its points")
        return [Replan(mission, "all", others, why=f"robot {gone} {what}", then_home=gone if home else "")]

    def give_up(self, mission: str, why: str) -> list:
        """The mission cannot be completed: say why; it ends once its robots are done or gone."""
        core = self.core
        core.incomplete[mission] = why
        f = core.findings
        f.kept_from(mission, [p for p in f.requested.get(mission, ()) if f.outcome(mission, p) is None and (mission, p) not in f.why], why)
        return [Note(mission, "", "incomplete", why), *core.close_if_done(mission)]


def refusal_said(r: Refusal) -> list:
    """The record's note of a refusal, and the operator's alarm unless the robot overtook the update."""
    out: list = [Note(r.mission, r.robot, "order refused", f"orderUpdateId {r.update_id}: {r.kind}: {r.why}"
                      + (" (it had passed the node the update starts at; planned again from where it is)" if r.overtaken else ""))]
    if not r.overtaken:
        out.append(Alarm(r.mission, r.robot, f"{r.robot} rejected orderUpdateId {r.update_id} of {r.mission} ({r.kind}: {r.why}); "
                                             + ("planned again from where it is" if r.update_id > 0 else "its points go to the others")))
    return out
