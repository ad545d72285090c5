"""Who may do what, pure: the three roles, the actions each may take, and the console's requests
turned into the service's (with the user's name as the one who acts, never a typed one)."""

from __future__ import annotations

from mission.errors import RequestError

ROLES = ("viewer", "operator", "admin")  # each may do what the one before it may, and more
VIEW = "view"
ACT = ("acknowledge", "reject", "request", "book", "unbook", "pause", "resume", "cancel", "block", "unblock")  # an operator's
ADMIN = ("users", "switch")  # an admin's besides: the users, and the daily patrols switched on or off
NEEDS = {VIEW: "viewer", **{a: "operator" for a in ACT}, **{a: "admin" for a in ADMIN}}


def allowed(role: str, action: str) -> bool:
    """May a user of ``role`` take ``action``? Unknown roles and actions may nothing."""
    need = NEEDS.get(action)
    return need is not None and role in ROLES and ROLES.index(role) >= ROLES.index(need)


def abilities(role: str) -> list[str]:
    """What the page shows a user of ``role`` (the controls it may use)."""
    return [a for a in NEEDS if allowed(role, a)]


def _text(body: dict, key: str, limit: int, required: bool = False) -> str:
    value = body.get(key, "")
    if not isinstance(value, str) or len(value) > limit or (required and not value.strip()):
        raise RequestError(f"{key}: must be text of at most {limit} characters" + (", not empty" if required else ""))
    return value


def _ids(body: dict, key: str, default="all"):
    value = body.get(key, default)
    if value == "all":
        return "all"
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise RequestError(f"{key}: must be \"all\" or a list of ids")
    return value


def service_request(action: str, body: dict, user: str) -> tuple[str, dict]:
    """(which queryable, the request) for a console action by ``user``; RequestError names the
    key that is wrong. The name recorded is ``user``'s: a ``by`` in ``body`` is refused."""
    if not isinstance(body, dict):
        raise RequestError("the request must be a JSON object")
    if "by" in body:
        raise RequestError("by: the name recorded is the logged-in user's; it is not given")
    if action in ("acknowledge", "reject"):
        finding = body.get("finding")
        if not isinstance(finding, (str, int)) or isinstance(finding, bool):
            raise RequestError("finding: must name the finding (F12 or 12)")
        verb = "ack" if action == "acknowledge" else "reject"
        return "alarms", {verb: finding, "by": user, "note": _text(body, "note", 500)}
    if action in ("pause", "resume"):
        robots = _ids(body, "robots", None)
        if robots == "all" or robots is None:
            raise RequestError("robots: must be a list of robot ids")
        return "control", {action: {"robots": robots}, "by": user}
    if action == "cancel":
        return "control", {"cancel": {"mission_id": _text(body, "mission_id", 200, required=True), "robots": _ids(body, "robots")},
                           "by": user}
    if action == "request":
        return "missions", {"points": _ids(body, "points"), "robots": _ids(body, "robots"), "by": user}
    if action == "book":
        return "schedule", {"book": {"at": _text(body, "at", 40, required=True), "points": _ids(body, "points"), "robots": _ids(body, "robots")},
                            "by": user}
    if action == "unbook":
        return "schedule", {"unbook": _text(body, "id", 64, required=True), "by": user}
    if action == "switch":
        if not isinstance(body.get("on"), bool):
            raise RequestError("on: must be true or false")
        return "schedule", {"switch": _text(body, "name", 64, required=True), "on": body["on"], "by": user}
    if action == "block":
        poly = body.get("polygon")
        if not isinstance(poly, list) or len(poly) < 3 or len(poly) > 100 or not all(
                isinstance(p, list) and len(p) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p) for p in poly):
            raise RequestError("polygon: must be 3 to 100 points [x, y] in metres")
        return "blockages", {"add": {"id": _text(body, "id", 64, required=True), "polygon": poly, "reason": _text(body, "reason", 200)},
                             "by": user}
    if action == "unblock":
        return "blockages", {"clear": _text(body, "id", 64, required=True), "by": user}
    raise RequestError(f"no action {action!r}")
