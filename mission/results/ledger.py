"""One mission's readings as the service keeps them, pure: what the robots' states say they read,
graded (``mission.results.grading``), and what follows a point not read.

``inspections(st, order_id)`` finds, in a VDA 5050 state, the ``inspect`` actions of the order
that are done (FINISHED with ``resultDescription`` ``{"value", "unit"}``, or FAILED with the
reason); ``reading_of`` makes a ``Reading`` of one, refusing what is not a reading (not JSON,
NaN, 1e308: not read, with the reason). ``Ledger.take`` grades it against the point's limits,
its group's readings of this patrol (the other members graded again: a hot phase shows once
its sisters are read) and its history, and returns every grade that changed.
``Ledger.after_failure`` says what a point not read calls for: ``retry`` (the robot goes back
to it later in its patrol) while the point's ``on_fail.retry`` allows, then its ``then``:
``skip``, ``return`` or ``abort``.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field, replace

from mission.results.grading import NOT_READ, Grade, Reading, grade
from mission.site.units import convert
from mission.site.text import control_free

MAX_RESULT = 4096  # bytes of a resultDescription read as a reading


def inspections(st, order_id: str) -> list[tuple[str, int, str, str | None]]:
    """(actionId, node sequenceId, actionStatus, resultDescription) of the order's inspections
    that are done in ``st`` (an inspection's id is ``<order>:<sequenceId>:inspect``: its node)."""
    out = []
    for a in st.actionStates or ():
        if a.actionType != "inspect" or not a.actionId.startswith(order_id + ":") or a.actionStatus not in ("FINISHED", "FAILED"):
            continue
        try:
            seq = int(a.actionId[len(order_id) + 1:].split(":")[0])
        except ValueError:
            continue
        out.append((a.actionId, seq, a.actionStatus, a.resultDescription))
    return out


def reading_of(point: str, status: str, description: str | None, robot: str, mission: str, at: float, attempt: int,
               action: str = "") -> Reading:
    """The reading an inspection's state carries (see the module docstring)."""
    return replace(_reading_of(point, status, description, robot, mission, at, attempt), action=action)


def _reading_of(point: str, status: str, description: str | None, robot: str, mission: str, at: float, attempt: int) -> Reading:
    if status == "FAILED":  # (its reason as words: no control characters reach a log, a terminal or a report)
        return Reading(point, None, None, control_free(description or "")[:200] or "the robot could not read it", robot, mission, at, attempt)
    if description is None:
        return Reading(point, None, None, "the robot reported no reading", robot, mission, at, attempt)
    text = description.encode("utf-8", "replace")
    if len(text) > MAX_RESULT:
        return Reading(point, None, None, f"a resultDescription of {len(text)} bytes is no reading", robot, mission, at, attempt)
    try:
        doc = json.loads(description, parse_constant=_reject)
    except (ValueError, RecursionError):
        return Reading(point, None, None, f"resultDescription {description[:40]!r} is not the JSON {{\"value\", \"unit\"}}", robot, mission, at, attempt)
    if not isinstance(doc, dict) or "value" not in doc:
        return Reading(point, None, None, "resultDescription has no \"value\"", robot, mission, at, attempt)
    value, unit = doc.get("value"), doc.get("unit")
    if not isinstance(value, (int, float, str)) or isinstance(value, bool):
        return Reading(point, None, None, f"value {str(value)[:40]!r} is neither a number nor a word", robot, mission, at, attempt)
    if isinstance(value, float) and not math.isfinite(value):  # (1e999 parses as infinity)
        return Reading(point, None, None, f"value {value!r} is no reading a sensor gives", robot, mission, at, attempt)
    return Reading(point, value, unit if isinstance(unit, str) else None, "", robot, mission, at, attempt)


def _reject(name: str):
    raise ValueError(f"{name} is not a JSON number")


@dataclass
class Ledger:
    """One mission's readings (see the module docstring). ``points``: point id -> PointConfig of
    the points it may read (with ``measure`` and ``on_fail``); ``history``: point id -> its
    earlier good values, oldest first."""

    points: dict
    history: dict = field(default_factory=dict)
    seen: set = field(default_factory=set)  # (robot, action id) taken
    attempts: Counter = field(default_factory=Counter)  # point -> inspections reported
    latest: dict = field(default_factory=dict)  # point -> its latest Reading
    grades: dict = field(default_factory=dict)  # point -> its Grade
    retry: dict = field(default_factory=dict)  # point -> the robot to read it again (not read, retried: until its next reading)

    def take(self, reading: Reading) -> list[Grade]:
        """Grade ``reading`` (and again the members of its group); the grades that changed."""
        point = self.points.get(reading.point)
        if point is None or point.measure is None:
            return []
        self.latest[reading.point] = reading
        m = point.measure
        changed = [self._grade(reading.point)]
        if m.group is not None:  # its sisters compare with it now
            for other, cfg in self.points.items():
                if other != reading.point and cfg.measure is not None and cfg.measure.group == m.group and other in self.latest:
                    changed.append(self._grade(other))
        if any(cfg.measure is not None and cfg.measure.ambient == reading.point for cfg in self.points.values()):
            changed += [self._grade(other) for other, cfg in self.points.items() if cfg.measure is not None
                        and cfg.measure.ambient == reading.point and other in self.latest]
        return [g for g in changed if g is not None]

    def _grade(self, point: str) -> Grade | None:
        m = self.points[point].measure
        reading = self.latest[point]
        group = None
        if m.group is not None:  # (its sisters' values as graded: in their unit, which is the point's)
            group = {p: self.grades[p].value for p in self.latest if p != point and self.points[p].measure is not None
                     and self.points[p].measure.group == m.group and self._graded(p)}
        ambient = None
        if m.ambient is not None and self._graded(m.ambient):  # (the ambient point's value, in this point's unit)
            ambient = convert(self.grades[m.ambient].value, self.points[m.ambient].measure.unit, m.unit)
        g = grade(m, reading, group, ambient, self.history.get(point, ()))
        before = self.grades.get(point)
        self.grades[point] = g
        return None if before is not None and (before.status, before.value, before.rule) == (g.status, g.value, g.rule) else g

    def _graded(self, point: str) -> bool:
        """Has ``point`` a number graded this patrol (a reading refused is none)?"""
        g = self.grades.get(point)
        return g is not None and g.status != NOT_READ and _number(g.value)

    def after_failure(self, point: str) -> str:
        """What a point not read (just now, its ``attempts`` so far) calls for: 'retry', or its
        ``on_fail.then``."""
        cfg = self.points.get(point)
        if cfg is None:
            return "skip"
        return "retry" if self.attempts[point] <= cfg.on_fail.retry else cfg.on_fail.then

    def unread(self) -> dict:
        """Point id -> its not-read Grade, for the points left unread."""
        return {p: g for p, g in self.grades.items() if g.status == NOT_READ}


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def carried(points, open_findings, robots, site_points) -> list[tuple[str, str]]:
    """The points to carry into a new patrol of ``robots`` asked for ``points`` (ids): those an
    open not-read finding names (``open_findings``: mission.service.store findings; an operator's ack
    or reject closes one, and it is carried no more) that are not asked for already and that
    one of ``robots`` may inspect (``site_points``: the site's PointConfigs). (point, the
    mission it was not read on), in site order."""
    asked, chosen = set(points), set(robots)
    unread = {}
    for f in open_findings:
        if f["status"] == NOT_READ and f["point"] not in asked:
            unread.setdefault(f["point"], f["mission_id"])
    return [(p.id, unread[p.id]) for p in site_points if p.id in unread and (p.robots is None or chosen & set(p.robots))]
