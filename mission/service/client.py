"""A client of the mission service: ask it for a mission (or a route update) over Zenoh."""

from __future__ import annotations

import json
import time

from planner.errors import PlanningError
from transport.keys import alarms_key, blockages_key, control_key, schedule_key
from transport.zenoh import missions_key, refusal


def request_mission(session, site_name: str, request: dict, timeout: float = 120.0) -> dict:
    """Ask the service for a mission; returns its reply or raises PlanningError with its error."""
    return ask(session, missions_key(site_name), site_name, {**request, "timeout_s": timeout}, timeout)


def request_blockages(session, site_name: str, request: dict, timeout: float = 120.0) -> dict:
    """Add (``{"add": {...}}``), clear (``{"clear": id}``) or list (``{}``) the service's blockages."""
    return ask(session, blockages_key(site_name), site_name, request, timeout)


def request_control(session, site_name: str, request: dict, timeout: float = 30.0) -> dict:
    """Cancel a mission, pause or resume robots (``{"cancel": {...}}``, ``{"pause": {...}}``,
    ``{"resume": {...}}``); the reply says what each robot did."""
    return ask(session, control_key(site_name), site_name, request, timeout)


def request_alarms(session, site_name: str, request: dict, timeout: float = 30.0) -> dict:
    """List the open findings (``{}``), or answer one (``{"ack": N, "by": NAME, "note": TEXT}``,
    ``{"reject": N, ...}``: a false alarm)."""
    return ask(session, alarms_key(site_name), site_name, request, timeout)


def request_schedule(session, site_name: str, request: dict, timeout: float = 30.0) -> dict:
    """The schedule (``{}``), or a change to it: ``{"book": {"at": ..., "points": ..., "robots": ...}}``,
    ``{"unbook": "B3"}``, ``{"switch": NAME, "on": false}`` (mission.service.calendar)."""
    return ask(session, schedule_key(site_name), site_name, request, timeout)


def ask(session, key: str, site_name: str, request: dict, timeout: float) -> dict:
    """One request on ``key`` (a queryable of ``site_name``'s service): its reply, or PlanningError."""
    t0 = time.monotonic()
    for reply in session.get(key, payload=json.dumps(request), timeout=timeout):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
        raise PlanningError(f"the service refused the request: {refusal(reply)}")
    waited = time.monotonic() - t0
    if waited < 0.9 * timeout:  # the query ended early: no queryable matched it
        raise PlanningError(f"no mission service is reachable on {key}: nothing answers that key on this link (is patrol serve "
                            f"running for site {site_name!r}, and are --connect / --zenoh-config right?); the query ended after {waited:.1f} s")
    raise PlanningError(f"no mission service answered on {key} within {waited:.0f} s (--timeout {timeout:g}): it may be busy planning")
