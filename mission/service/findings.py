"""What the patrol found, as the service takes it, pure: part of the core (``ServiceCore.findings``),
under the same lock.

On every state, the inspections the robot reports done (``mission.results.ledger``) are read,
graded, and returned as ``Graded`` decisions (kept in the state, recorded, a warning or an
alarm published on ``patrol/{site}/alarms`` and shown); a point not read is retried as its
``on_fail`` says (a route update that visits it again later), then skipped, or the robot sent
home (``return``), or the mission cancelled (``abort``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mission.nodes import is_point
from mission.results.grading import NOT_READ, OK, RANK, Grade, Reading
from mission.results.ledger import Ledger, inspections, reading_of
from mission.service.decisions import Graded, Note, Replan
from mission.tracking import outstanding, parse_stamp, refused_updates


@dataclass
class Findings:
    """The readings of the core's running missions (see the module docstring); ``points``:
    point id -> PointConfig of the site."""

    core: object  # the ServiceCore
    points: dict = field(default_factory=dict)
    ledgers: dict = field(default_factory=dict)  # mission id -> Ledger
    _before: dict = field(default_factory=dict)  # (mission, point) -> the grade last given
    nodes: dict = field(default_factory=dict)  # (mission, robot) -> update id -> {sequenceId: node id} of the orders sent

    def planned(self, mission: str, history: dict | None = None) -> None:
        """A mission dispatched (``history``: point id -> its earlier good values); an update keeps its ledger."""
        if mission not in self.ledgers:
            self.ledgers[mission] = Ledger(self.points, dict(history or {}))

    def on_state(self, robot: str, prog, st, now: float) -> list:
        ledger = self.ledgers.get(prog.order_id)
        if ledger is None or st.orderId != prog.order_id:
            return []
        refused = refused_updates(prog)
        out: list = []
        for aid, seq, status, desc in inspections(st, prog.order_id):
            if (robot, aid) in ledger.seen:  # (every robot of a mission numbers its actions alike)
                continue
            ledger.seen.add((robot, aid))
            point = self.point_of(prog.order_id, robot, seq, st.orderUpdateId, refused, prog)
            if point is None or not is_point(point):
                continue
            ledger.attempts[point] += 1
            ledger.retry.pop(point, None)
            at = parse_stamp(st.timestamp) or now
            cfg = ledger.points.get(point)
            if cfg is not None and cfg.measure is None:  # it measures nothing: inspected, or not
                reading = Reading(point, None, None, "" if status == "FINISHED" else (desc or "the robot could not inspect it")[:200],
                                  robot, prog.order_id, at, ledger.attempts[point], aid)
                mine = _unmeasured(point, reading, status == "FINISHED")
                ledger.latest[point], ledger.grades[point] = reading, mine
                grades = [mine]
            else:
                reading = reading_of(point, status, desc, robot, prog.order_id, at, ledger.attempts[point], aid)
                changed = ledger.take(reading)  # (its own, and its group's that changed with it)
                mine = ledger.grades.get(point)
                grades = ([mine] if mine is not None else []) + [g for g in changed if g.point != point]
            failed = mine is not None and mine.status == NOT_READ
            follow = ledger.after_failure(point) if failed else ""
            for g in grades:
                r = ledger.latest.get(g.point, reading)
                worse = g.status in ("warn", "alarm") and RANK[g.status] > RANK[getattr(self._before.get((prog.order_id, g.point)), "status", OK)]
                self._before[(prog.order_id, g.point)] = g
                out.append(Graded(prog.order_id, r.robot or robot, r, g, worse, final=not (g.point == point and follow == "retry")))
            if failed:
                out += self._follow(prog.order_id, robot, point, follow, mine)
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
            return [Note(mission, robot, "not read", f"{point}: {why}; its patrol ends here (on_fail: return)"),
                    Replan(mission, [], (robot,), why=f"{point} not read: {robot} returns")]
        if what == "abort":
            out = [Note(mission, robot, "not read", f"{point}: {why}; the mission is aborted (on_fail: abort)")]
            try:
                out += self.core.operator.cancel(mission, "all")
            except Exception:  # (nothing left to cancel)
                pass
            return out
        return [Note(mission, robot, "not read", f"{point}: {why}; skipped")]

    def resumed(self, mission: str, stored: list, history: dict) -> None:
        """A mission taken up after a restart: its ledger from the readings kept (``stored``:
        mission.store readings of it), so none is taken twice."""
        from mission.results.grading import Check

        ledger = self.ledgers[mission] = Ledger(self.points, dict(history))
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
