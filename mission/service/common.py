"""What the parts of the mission service share: the request format, limits, helpers."""

from __future__ import annotations

import json
import logging
import re
from dataclasses import replace
from pathlib import Path

from mission.errors import RequestError, StateError
from mission.site.nodes import is_via_node, order_of
from mission.site.text import has_control
from mission.planning.plan import Plan
from transport.messages import decode_json

log = logging.getLogger("patrol.service")

class ServiceStopping(Exception):
    """What asking the service to dispatch raises once it is stopping (``MissionService.close``
    has begun): nothing more is sent or recorded. Not a RequestError: no caller retries it,
    gives a mission up over it or records it; each drops what it was doing."""


REQUEST_KEYS = {"points", "robots", "mission_id", "timeout_s", "by"}
REQUEST_QUEUE = 64  # requests waiting to be planned; more are refused at once
LOST_GRACE_S = 10.0  # a robot's liveliness gone this long (no state either) before it counts as lost: a
# router restart or a short link cut loses every token at once, and must not end the mission


MAX_BY = 100


def operator_of(payload: bytes, what: str) -> str:
    """Who asks, as a request's ``by`` names them ("" when it names no one): the user a console
    logged in, kept with what they did. RequestError when ``by`` is not a name."""
    data = decode_json(payload, what) if payload else {}
    by = data.get("by", "") if isinstance(data, dict) else ""
    if not isinstance(by, str) or len(by) > MAX_BY or has_control(by) or "\n" in by or (by and not by.strip()):
        raise RequestError(f"{what}: by must name who asks (1-{MAX_BY} characters, no control characters)")
    return by.strip()


def operator_event(service, missions, robot: str, text: str) -> None:
    """An operator's act kept in the record of each of ``missions`` (``patrol audit`` lists them)."""
    for mission in dict.fromkeys(m for m in missions if m):
        service.recorder.write(mission, lambda mlog: mlog.event("operator", robot, text))
    log.info("operator: %s", text)


def parse_request(payload: bytes) -> dict:
    """The request's points and robots ('all' or lists of ids). TransportError / RequestError
    name what is wrong."""
    if not payload:  # only a truly empty payload means "everything"; limits apply to the raw bytes
        return {"points": "all", "robots": "all"}
    data = decode_json(payload, "mission request")
    if not isinstance(data, dict):
        raise RequestError("mission request: must be a JSON object like {\"points\": \"all\", \"robots\": [\"dog-1\"]}")
    extra = set(data) - REQUEST_KEYS
    if extra:
        raise RequestError(f"mission request: unknown key(s) {sorted(extra)}; allowed: {sorted(REQUEST_KEYS)}")
    out = {}
    if "mission_id" in data:
        if not isinstance(data["mission_id"], str) or not data["mission_id"]:
            raise RequestError("mission request: mission_id must be the id of a running mission")
        out["mission_id"] = data["mission_id"]
    if "timeout_s" in data:  # how long the caller waits: a request still queued after that is dropped
        t = data["timeout_s"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not t > 0:
            raise RequestError("mission request: timeout_s must be a positive number of seconds")
        out["timeout_s"] = float(t)
    if "by" in data:
        out["by"] = operator_of(payload, "mission request")
    for key in ("points", "robots"):
        value = data.get(key, "all")
        if value != "all" and not (isinstance(value, list) and all(isinstance(v, str) for v in value) and len(value) <= 10_000):
            raise RequestError(f"mission request: {key} must be \"all\" or a list of ids, got {json.dumps(value)[:80]}")
        out[key] = value
    return out


MIN_FREE_BYTES = 50 * 1024 * 1024  # the service does not start recording on less free disk than this


def check_room(records_dir) -> None:
    """Refuse to start on a records folder whose disk is (nearly) full."""
    import shutil

    Path(records_dir).mkdir(parents=True, exist_ok=True)
    free = shutil.disk_usage(records_dir).free
    if free < MIN_FREE_BYTES:
        raise StateError(f"{records_dir}: only {free / 1e6:.1f} MB free on its disk, less than the {MIN_FREE_BYTES / 1e6:.0f} MB "
                          "the records need; free some space or choose another --records folder")


def reply_of(plan: Plan) -> dict:
    """The reply to a mission request: the mission id, each robot's part, the points not served."""
    return {"mission_id": plan.mission_id, "unserved": [u.to_dict() for u in plan.limits.unserved],
            "robots": [{"robot": rp.robot.id, "order_id": order_of(plan.mission_id, rp.robot.id), "stops": [s for s in rp.stop_ids if not is_via_node(s)], "length_m": rp.length_m,
                        "duration_s": rp.duration_s} for rp in plan.robots]}


def merged(old: Plan, update: Plan) -> Plan:
    """A mission's plan after a route update: the updated robots' plans replace theirs."""
    mine = {rp.robot.id for rp in update.robots}
    return replace(update, robots=tuple(rp for rp in old.robots if rp.robot.id not in mine) + update.robots)


_DIRS = re.compile(r"(?<![\w.])/(?:[^\s/:'\"()\[\]]+/)+")


def public_text(text: str, site) -> str:
    """An error as a requester may see it: the server's paths left out (the site file named by
    its site, any other file by its name alone)."""
    return _DIRS.sub("", text.replace(str(site.path), f"site {site.config.site}"))
