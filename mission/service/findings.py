"""What the patrol found, as the service takes it, pure: part of the core (``ServiceCore.findings``),
under the same lock.

On every state, the inspections the robot reports done (``mission.results.ledger``) are read,
graded, and returned as ``Graded`` decisions (kept in the state, recorded, a warning or an
alarm published on ``patrol/{site}/alarms`` and shown); a point not read is retried as its
``on_fail`` says (a route update that visits it again later), then skipped, or the robot sent
home (``return``), or the mission cancelled (``abort``).

Every point asked of a mission (its dispatch and every route update: ``requested``) ends it
with exactly one outcome: its reading, graded, or not-read with the reason. When the mission
ends, ``close`` gives each point still without one a not-read grade naming why no robot read it
(the last thing that kept one from it: its robot lost or dropped, the mission cancelled, a
blockage with no way around it, no robot able to serve it), so that it stands in the point's
history under the mission's id.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mission.site.nodes import is_point
from mission.results.grading import NOT_READ, OK, RANK, Grade, Reading
from mission.results.ledger import Ledger, inspections, reading_of
from mission.service.decisions import Graded, Note, Replan
from mission.site.text import control_free
from mission.vda.reports import outstanding, parse_stamp, refused_updates


@dataclass
class Findings:
    """The readings of the core's running missions (see the module docstring); ``points``:
    point id -> PointConfig of the site."""

    core: object  # the ServiceCore
    points: dict = field(default_factory=dict)
    ledgers: dict = field(default_factory=dict)  # mission id -> Ledger
    _before: dict = field(default_factory=dict)  # (mission, point) -> the grade last given
    nodes: dict = field(default_factory=dict)  # (mission, robot) -> update id -> {sequenceId: node id} of the orders sent
    requested: dict = field(default_factory=dict)  # mission id -> {point id: None}: every point asked of it, in the order asked
    why: dict = field(default_factory=dict)  # (mission, point) -> why it may go unread (the last thing that kept a robot from it)

    def planned(self, mission: str, history: dict | None = None) -> None:
        """A mission dispatched (``history``: point id -> its earlier good values); an update keeps its ledger."""
        if mission not in self.ledgers:
            self.ledgers[mission] = Ledger(self.points, dict(history or {}))

    def forget(self, mission: str) -> None:
        """An ended mission forgotten (``ServiceCore.forget_ended``): its ledger, orders and
        reasons (its grades are in the durable state, and each point's history with them)."""
        self.ledgers.pop(mission, None)
        self.requested.pop(mission, None)
        for kept in (self._before, self.nodes, self.why):
            for k in [k for k in kept if k[0] == mission]:
                del kept[k]

    def holds(self) -> dict:
        return {"ledgers": len(self.ledgers), "requested": len(self.requested), "graded": len(self._before), "orders": len(self.nodes),
                "reasons": len(self.why)}

    def on_state(self, robot: str, prog, st, now: float) -> list:
        ledger = self.ledgers.get(prog.mission)
        if ledger is None or st.orderId != prog.order_id or prog.mission in self.core.ended:
            return []  # (a mission that ended has given every point its outcome: what comes after is none)
        refused = refused_updates(prog)
        out: list = []
        for aid, seq, status, desc in inspections(st, prog.order_id):
            if (robot, aid) in ledger.seen:  # (every robot of a mission numbers its actions alike)
                continue
            ledger.seen.add((robot, aid))
            if status == "FAILED" and (prog.cancel or prog.cancelled):
                continue  # (failed by the cancel, not by the robot: the mission's end says why they were not read)
            point = self.point_of(prog.mission, robot, seq, st.orderUpdateId, refused, prog)
            if point is None or not is_point(point):
                continue
            ledger.attempts[point] += 1
            ledger.retry.pop(point, None)
            self.asked(prog.mission, [point])  # (what a robot inspected is an outcome of the mission, asked for still or not)
            at = parse_stamp(st.timestamp) or now
            cfg = ledger.points.get(point)
            if cfg is not None and cfg.measure is None:  # it measures nothing: inspected, or not
                reading = Reading(point, None, None, "" if status == "FINISHED" else control_free(desc or "")[:200] or "the robot could not inspect it",
                                  robot, prog.mission, at, ledger.attempts[point], aid)
                mine = _unmeasured(point, reading, status == "FINISHED")
                ledger.latest[point], ledger.grades[point] = reading, mine
                grades = [mine]
            else:
                reading = reading_of(point, status, desc, robot, prog.mission, at, ledger.attempts[point], aid)
                changed = ledger.take(reading)  # (its own, and its group's that changed with it)
                mine = ledger.grades.get(point)
                grades = ([mine] if mine is not None else []) + [g for g in changed if g.point != point]
            failed = mine is not None and mine.status == NOT_READ
            follow = ledger.after_failure(point) if failed else ""
            for g in grades:
                r = ledger.latest.get(g.point, reading)
                worse = g.status in ("warn", "alarm") and RANK[g.status] > RANK[getattr(self._before.get((prog.mission, g.point)), "status", OK)]
                self._before[(prog.mission, g.point)] = g
                out.append(Graded(prog.mission, r.robot or robot, r, g, worse, final=not (g.point == point and follow == "retry")))
            if failed:
                out += self._follow(prog.mission, robot, point, follow, mine)
        return out

    def _follow(self, mission: str, robot: str, point: str, what: str, g: Grade) -> list:
        """What a point not read calls for (``Ledger.after_failure``)."""
        why = g.text.removeprefix("not read: ")
        if what == "retry":
            self.ledgers[mission].retry[point] = robot  # (until it is read again: every update of the mission keeps it)
            left = [p for p in outstanding([self.core.progress[robot]]) if p != point]
            return [Note(mission, robot, "not read", f"{point}: {why}; it goes back to it later"),
                    Replan(mission, [*left, point], (robot,), why=f"{point} not read: retried", again=(point,))]
        if what == "return":
            self.kept_from(mission, outstanding([self.core.progress[robot]]), f"{robot} went home after {point} was not read (on_fail: return)")
            return [Note(mission, robot, "not read", f"{point}: {why}; its patrol ends here (on_fail: return)"),
                    Replan(mission, [], (robot,), why=f"{point} not read: {robot} returns")]
        if what == "abort":
            self.kept_from(mission, self.requested.get(mission, ()), f"the mission was aborted after {point} was not read (on_fail: abort)")
            out = [Note(mission, robot, "not read", f"{point}: {why}; the mission is aborted (on_fail: abort)")]
            try:
                out += self.core.operator.cancel(mission, "all")
            except Exception:  # (nothing left to cancel)
                pass
            return out
        return [Note(mission, robot, "not read", f"{point}: {why}; skipped")]

    def resumed(self, mission: str, stored: list, history: dict) -> None:
        """A mission taken up after a restart: its ledger from the readings kept (``stored``:
        mission.service.store readings of it), so none is taken twice."""
        from mission.results.grading import Check

        ledger = self.ledgers[mission] = Ledger(self.points, dict(history))
        self.asked(mission, [row["point"] for row in stored])  # (what a robot inspected is an outcome of the mission, as when it came)
        for row in stored:
            g = row["grade"]
            grade = Grade(g["point"], g["status"], g["value"], g["unit"], g["rule"], g["text"],
                          tuple(Check(c["status"], c["rule"], c["inputs"]) for c in g.get("checks", ())))
            ledger.seen.add((row["robot"], row["action"]))
            ledger.attempts[row["point"]] = max(ledger.attempts[row["point"]], row["attempt"])
            ledger.latest[row["point"]] = Reading(row["point"], row["value"], row["unit"], "", row["robot"], mission, row["at"],
                                                  row["attempt"], row["action"])
            ledger.grades[row["point"]] = self._before[(mission, row["point"])] = grade
            if row["final"]:
                ledger.retry.pop(row["point"], None)
            else:  # (not read, to be read again: the stored rows are oldest first)
                ledger.retry[row["point"]] = row["robot"]

    def sent(self, mission: str, robot: str, update_id: int, nodes) -> None:
        """An order (update ``update_id``) sent with ``nodes`` (tracking Nodes: id, seq): which
        point each of its sequenceIds is, as long as that order counts."""
        self.nodes.setdefault((mission, robot), {})[update_id] = {n.seq: n.id for n in nodes}

    def point_of(self, mission: str, robot: str, seq: int, echoed: int, refused, prog) -> str | None:
        """The point of node ``seq`` of the order the robot drives (its state echoes update
        ``echoed``): the latest update sent up to it, not refused, that has that node (an update
        renumbers the nodes after its stitching node; one refused was never driven)."""
        sent = self.nodes.get((mission, robot))
        if sent:
            for u in sorted((u for u in sent if u <= echoed and u not in refused), reverse=True):
                if seq in sent[u]:
                    return sent[u][seq]
        return next((n.id for n in prog.stops if n.seq == seq), None)  # (taken up after a restart: the stops it has)

    def asked(self, mission: str, points) -> None:
        """Points asked of ``mission`` (a dispatch or a route update): each ends it with an outcome."""
        mine = self.requested.setdefault(mission, {})
        for p in points:
            if is_point(p):
                mine.setdefault(p, None)

    def withdraw(self, mission: str, points) -> None:
        """``points`` are no longer asked of ``mission`` (an operator's route update took them out):
        those without an outcome are due none."""
        mine = self.requested.get(mission, {})
        for p in points:
            if self.outcome(mission, p) is None:
                mine.pop(p, None)

    def kept_from(self, mission: str, points, why: str) -> None:
        """``points`` of ``mission`` may now go unread because of ``why`` (a later reading
        overrides it; a later reason replaces it)."""
        for p in points:
            if is_point(p):
                self.why[(mission, p)] = why

    def outcome(self, mission: str, point: str) -> Grade | None:
        """The point's last word in ``mission``: its final grade (None: none yet, or a retry is due)."""
        ledger = self.ledgers.get(mission)
        if ledger is None or point in ledger.retry:
            return None
        return ledger.grades.get(point)

    def close(self, mission: str, now: float, default: str) -> tuple[list, list]:
        """The mission ends: a not-read ``Graded`` (final) for each point asked of it with no
        outcome yet, its reason the last thing that kept a robot from it (else ``default``);
        returns those decisions and (point, why) of every point not read, in the order asked."""
        from mission.results.grading import grade

        ledger = self.ledgers.setdefault(mission, Ledger(self.points))
        out: list = []
        unread: list = []
        for p in self.requested.get(mission, ()):
            g = self.outcome(mission, p)
            if g is not None:
                if g.status == NOT_READ:
                    unread.append((p, g.text.removeprefix("not read: ")))
                continue
            why = self.why.get((mission, p), default)
            robot = self._holder(mission, p)
            reading = Reading(p, None, None, why, robot, mission, now, ledger.attempts[p] + 1, "")
            cfg = self.points.get(p)
            g = grade(cfg.measure, reading) if cfg is not None and cfg.measure is not None else _unmeasured(p, reading, False)
            ledger.latest[p], ledger.grades[p] = reading, g
            ledger.retry.pop(p, None)
            out.append(Graded(mission, robot, reading, g, worse=False, final=True))
            unread.append((p, why))
        return out, unread

    def _holder(self, mission: str, point: str) -> str:
        """The robot whose order last held ``point`` in ``mission`` ('' when none did)."""
        sent = {rid: s for (m, rid), s in self.nodes.items() if m == mission and s}
        now = [rid for rid, s in sent.items() if point in s[max(s)].values()]  # (its latest order has it)
        once = [rid for rid, s in sent.items() if any(point in nodes.values() for nodes in s.values())]
        return (now or once or [""])[0]

    def retrying(self, mission: str) -> list:
        """The mission's points not read that are to be read again (passed, planned again)."""
        ledger = self.ledgers.get(mission)
        return list(ledger.retry) if ledger is not None else []

    def retry_by(self, mission: str, point: str) -> str:
        ledger = self.ledgers.get(mission)
        return ledger.retry.get(point, "") if ledger is not None else ""

    def grades(self, mission: str) -> dict:
        ledger = self.ledgers.get(mission)
        return dict(ledger.grades) if ledger is not None else {}


def _unmeasured(point: str, reading: Reading, done: bool) -> Grade:
    """A point that measures nothing: inspected, or not read."""
    if not done:
        return Grade(point, NOT_READ, None, None, "not read", f"not read: {reading.reason}")
    return Grade(point, OK, None, None, "inspected: it measures nothing", "inspected")
