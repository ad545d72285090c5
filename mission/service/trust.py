"""Whose states the service believes, and what it withholds while in doubt, pure: part of the
core (``ServiceCore.trust``), under the same lock.

Each robot's states pass its ``StateGate`` (``mission.vda.reports``: one robot, one stream). While
a robot's states come from two sources, or the site's keys are claimed by another service
(``site_conflict``), nothing is dispatched to it (``withheld``); when the doubt ends, the order
it should have is sent again (``send_again``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mission.service.decisions import Alarm, Note, Refuse, Resend
from mission.vda.reports import StateGate


@dataclass
class Trust:
    """The state gates of the core's robots and the doubt on the site's keys (see the module docstring)."""

    core: object  # the ServiceCore
    gates: dict = field(default_factory=dict)  # robot id -> StateGate
    site_doubt: str = ""  # why the site's keys are not its own now (another service on them: ``site_conflict``)

    def __post_init__(self) -> None:
        for rid, manufacturer in self.core.robots:
            self.gates.setdefault(rid, StateGate(rid, manufacturer))

    def admit(self, robot: str, st, connection: str, now: float) -> tuple[bool, list]:
        """Is the decoded state ``st`` on ``robot``'s key, from ``connection`` at service time
        ``now``, taken? With the decisions that come with the verdict: an alarm, the refusal of
        one not taken, or (one that ends a doubt) the order withheld meanwhile, sent now."""
        verdict = self.gates[robot].admit(st.serialNumber, st.manufacturer, st.headerId, st.timestamp, connection, now)
        mission = self.core.progress[robot].mission
        out: list = [Alarm(mission, robot, verdict.alarm)] if verdict.alarm else []
        if not verdict.take:
            return False, out + ([Refuse(robot, verdict.reason, quiet=not verdict.refused)] if verdict.refused or verdict.held else [])
        if verdict.trusted_again:  # one stream again: what was withheld meanwhile is sent now
            out += [Note(mission, robot, "trusted again", "its states come from one source again"), *self.send_again(robot, now)]
        return True, out

    def withheld(self, robot: str) -> str:
        """Why nothing is dispatched to ``robot`` now ("": it may be): its site is claimed twice
        (``site_conflict``), or its states come from two sources (``mission.vda.reports``)."""
        gate = self.gates.get(robot)
        return self.site_doubt or (gate.doubt if gate is not None else "")

    def site_conflict(self, why: str, now: float) -> list:
        """The site's keys are claimed by another service (``why``; "": no longer): an alarm, and
        nothing dispatched to any robot while it lasts; when it ends, what was withheld is sent."""
        core = self.core
        was, self.site_doubt = self.site_doubt, why
        if why and not was:  # (into each running mission's record, or the log alone)
            text = f"{why}: nothing is sent to this site's robots while this lasts"
            return [Alarm(mid, "", text) for mid in sorted(core.plans) if mid not in core.ended] or [Alarm("", "", text)]
        if was and not why:
            return [Note("", "", "trusted again", "this site's keys are its own again"),
                    *(d for rid in sorted(core.progress) for d in self.send_again(rid, now))]
        return []

    def send_again(self, robot: str, now: float) -> list:
        """The robot's current order, sent again (a dispatch or update withheld while it was in
        doubt), if it is out on a mission; a robot that has it ignores it."""
        prog = self.core.progress[robot]
        if self.withheld(robot) or prog.mission not in self.core.plans or prog.finished or prog.lost or prog.cancel:
            return []
        prog.sent_at, prog.resends = now, 0
        return [Resend(prog.mission, robot, prog.update_id)]
