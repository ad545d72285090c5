"""What the patrol found, on the service's edges: readings kept in the state (SQLite), recorded in
the mission's MCAP (``patrol/readings``), warnings and alarms published on
``patrol/{site}/alarms`` (**fixed**) for other systems, logged, made mission events and shown
in the live view; and the same key's queryable, where an operator lists the open findings and
answers one.

A request is ``{}`` (list the open findings, each with its point's ``false_alarms``), ``{"all": true}``
(every finding, answered ones too, newest first), or ``{"ack": N, "by": NAME, "note": TEXT}`` /
``{"reject": N, "by": NAME, "note": TEXT}`` (a false alarm); the reply is ``{"findings": [...]}``
or the finding answered, or ``reply_err`` ``{"error"}``. Each published alarm is the JSON
``{"id", "site", "mission_id", "robot", "point", "status", "value", "unit", "rule", "text", "at"}``.
"""

from __future__ import annotations

import json
from datetime import datetime, timezone

from mission.errors import RequestError
from mission.results.grading import ALARM, NOT_READ, WARN, finding_doc
from mission.service.common import log, operator_event
from mission.site.text import has_control
from transport.keys import alarms_key
from transport.messages import decode_json

MAX_NOTE = 500


def parse_alarms_request(payload: bytes) -> tuple[str, object]:
    """("list", None), or ("ack" | "reject", (number, by, note)); RequestError names what is wrong."""
    data = decode_json(payload, "alarms request") if payload else {}
    usage = 'alarms request: must be {} (list), {"ack": N, "by": NAME, "note": TEXT} or {"reject": N, "by": NAME, "note": TEXT}'
    if not isinstance(data, dict):
        raise RequestError(usage)
    if not data:
        return "list", None
    if data == {"all": True}:
        return "all", None
    verb = next((k for k in ("ack", "reject") if k in data), None)
    if verb is None or set(data) - {verb, "by", "note"}:
        raise RequestError(usage)
    number, by, note = data[verb], data.get("by"), data.get("note", "")
    digits = number[1:] if isinstance(number, str) and number.upper().startswith("F") else ""
    if digits.isascii() and digits.isdigit() and len(digits) <= 18:  # (not '²', which isdigit() takes and int() does not)
        number = int(digits)
    if isinstance(number, bool) or not isinstance(number, int) or not 0 < number < 2**63:
        raise RequestError(f"alarms request: {verb} must name a finding by its number (F12 or 12)")
    if not isinstance(by, str) or not by.strip() or len(by) > 100 or has_control(by) or "\n" in by:
        raise RequestError("alarms request: by must name who answers (1-100 characters, no control characters)")
    if not isinstance(note, str) or len(note) > MAX_NOTE or has_control(note):
        raise RequestError(f"alarms request: note must be text of at most {MAX_NOTE} characters, no control characters but line breaks")
    return verb, (number, by.strip(), note)


class Alarms:
    """The findings of one service (``mission.service.MissionService``)."""

    def __init__(self, service):
        self.service = service
        site = service.site.config.site
        self.publisher = service.session.declare_publisher(alarms_key(site))
        self.poses = {p.id: tuple(p.pose[:2]) for p in service.site.config.inspection}
        self.alarm_unread = {p.id for p in service.site.config.inspection if p.on_fail.alarm}  # (on_fail: {alarm: true})

    def graded(self, d) -> None:
        """A ``core.Graded``: kept, recorded; a worsened warning or alarm, or a point left unread
        for good, becomes a finding (published, logged, an event, in the live view)."""
        svc = self.service
        site = svc.site.config.site
        g, r = d.grade, d.reading
        if svc.state is not None:
            svc.state.reading(site, d.mission, d.robot, r, g, d.final)
        pose = self.poses.get(g.point, (0.0, 0.0))
        svc.recorder.write(d.mission, lambda out: out.reading(d.robot, r, g, d.final, pose))  # (the record and the live view)
        finding = (g.status in (WARN, ALARM) and d.worse) or (g.status == NOT_READ and d.final)
        if not finding:
            return
        number = svc.state.finding(site, d.mission, g.point, d.robot, g.status, g.text, r.at) if svc.state is not None else 0
        doc = {"id": f"F{number}" if number else "", "site": site, "mission_id": d.mission, "robot": d.robot, "point": g.point,
               "status": g.status, "value": g.value, "unit": g.unit, "rule": g.rule, "text": g.text,
               "at": datetime.fromtimestamp(r.at, tz=timezone.utc).isoformat(timespec="milliseconds")}
        alarm = g.status == ALARM or (g.status == NOT_READ and g.point in self.alarm_unread)
        if g.status != NOT_READ or alarm:
            try:
                self.publisher.put(json.dumps(doc))
            except Exception:  # (closing)
                log.exception("alarm not published")
        (log.error if alarm else log.warning)("%s %s %s: %s", "ALARM" if alarm else g.status.upper(), doc["id"], g.point, g.text,
                                              extra={"mission": d.mission, "robot": d.robot, "point": g.point})
        svc.recorder.write(d.mission, lambda mlog: mlog.event("finding", d.robot, f"{doc['id']} {g.point} {g.status}: {g.text}"))

    def handle(self, payload: bytes, waited_s: float = 0.0) -> dict:
        """The queryable (see the module docstring)."""
        svc = self.service
        verb, arg = parse_alarms_request(payload)
        if svc.state is None:
            raise RequestError("alarms request: this service keeps no state (no --records): it has no findings")
        site = svc.site.config.site
        if verb == "all":  # (every finding, open or answered, newest first)
            return {"findings": [finding_doc(f) for f in sorted(svc.state.findings(site), key=lambda f: (f["at"], f["id"]), reverse=True)]}
        if verb == "list":  # (with each point's false alarms so far: how far to trust it)
            false = {}
            for f in svc.state.findings(site):
                false[f["point"]] = false.get(f["point"], 0) + int(f["rejected"])
            return {"findings": [finding_doc(f) | {"false_alarms": false.get(f["point"], 0)} for f in svc.state.findings(site, open_only=True)]}
        number, by, note = arg
        known = next((f for f in svc.state.findings(site) if f["id"] == number), None)
        if known is None:
            raise RequestError(f"alarms request: no finding F{number} on site {site}")
        if known["closed_at"] is not None:
            raise RequestError(f"alarms request: F{number} was answered already ({known['closed_by'] or known['resolved']})")
        done = svc.state.close_finding(site, number, by, svc.clock(), note, verb == "reject")
        operator_event(svc, [known["mission_id"]], known["robot"], f"{by}: F{number} {known['point']} "
                       + ("rejected as a false alarm" if verb == "reject" else "acknowledged") + (f": {note}" if note else ""))
        return {"finding": finding_doc(done)}

    def close(self) -> None:
        try:
            self.publisher.undeclare()
        except Exception:
            pass
