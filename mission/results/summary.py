"""What ``patrol results`` prints, from the service's state (``mission.service.store``): pure functions
of the stored readings and findings.

``latest``: one entry per point, its last word (the final reading of its latest patrol: a
retry's, not the attempt before it). ``history``: a point's readings, one per patrol. Times are
ISO 8601 in UTC. Both are the **fixed** JSON shapes of DESIGN §5a, with ``false_alarms`` (the
findings on the point an operator rejected) and, for the latest, ``rule`` beside them.
"""

from __future__ import annotations

import math

from datetime import datetime, timezone


def iso(at: float) -> str:
    return datetime.fromtimestamp(at, tz=timezone.utc).isoformat(timespec="seconds")


def _finals(readings) -> list[dict]:
    """One reading per (mission, point): its final one (or its last, if none was final)."""
    out: dict = {}
    for r in readings:  # (oldest first)
        key = (r["mission_id"], r["point"])
        if r["final"] or key not in out or not out[key]["final"]:
            out[key] = r
    return sorted(out.values(), key=lambda r: (r["at"], r["point"]))


def shown_value(r: dict):
    """A stored reading's value as outputs show it: none for one graded not read (a value it
    refused, 1e308 say, is no value), nor for a number that is not finite."""
    v = r["value"]
    if r["status"] == "not-read" or (isinstance(v, float) and not math.isfinite(v)):
        return None
    return v


def false_alarms(findings) -> dict:
    """Point id -> how many of its findings were rejected as false alarms."""
    out: dict = {}
    for f in findings:
        if f["rejected"]:
            out[f["point"]] = out.get(f["point"], 0) + 1
    return out


def latest(readings, findings, order=None) -> dict:
    """``{"points": [{"id", "status", "value", "unit", "at", "mission_id", "rule", "false_alarms"}]}``;
    ``order``: point ids in the order wanted (the site's), the others after, by id."""
    last: dict = {}
    for r in _finals(readings):
        last[r["point"]] = r
    rank = {p: k for k, p in enumerate(order or ())}
    fa = false_alarms(findings)
    points = sorted(last, key=lambda p: (rank.get(p, len(rank)), p))
    return {"points": [{"id": p, "status": last[p]["status"], "value": shown_value(last[p]), "unit": last[p]["unit"], "at": iso(last[p]["at"]),
                        "mission_id": last[p]["mission_id"], "rule": last[p]["rule"], "false_alarms": fa.get(p, 0)} for p in points]}


def history(readings, findings, point: str) -> dict:
    """``{"id", "history": [{"mission_id", "at", "value", "status"}], "false_alarms"}``, oldest first."""
    rows = [r for r in _finals(readings) if r["point"] == point]
    return {"id": point, "history": [{"mission_id": r["mission_id"], "at": iso(r["at"]), "value": shown_value(r), "status": r["status"]} for r in rows],
            "false_alarms": false_alarms(findings).get(point, 0)}
