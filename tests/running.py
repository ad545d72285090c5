"""Running missions in tests: the service and robots on a loopback bus of real Zenoh sessions,
through a router, and a whole mission from request to end."""

from __future__ import annotations

import time
from contextlib import contextmanager

from mission.service.client import request_mission
from mission.sim.robot import RobotNode, simulated, limits_of
from mission.service import MissionService
from transport.loopback import Bus, free_endpoint
from transport.zenoh import LinkOptions, open_session

SPEED = 150.0
GRACE_S = 1.0  # a robot silent this long is lost (the service's default is 10 s; the robots here run at 150x)


def wait_for(cond, timeout: float = 20.0, what: str = "the condition"):
    """Poll ``cond`` until it returns something true and return that; AssertionError naming
    ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.05)


def ask_when_up(session, site_name: str, request: dict, timeout: float = 60.0) -> dict:
    """``request_mission`` once the site's service is reachable. Only a query that no queryable
    matched is asked again (the service never saw it); retrying a request that timed out would
    be no test: the service may have carried it out, and the retry would be a second mission."""
    from planner.errors import PlanningError

    deadline = time.monotonic() + timeout
    while True:
        try:
            return request_mission(session, site_name, request, timeout=timeout)
        except PlanningError as exc:
            if not str(exc).startswith("no mission service is reachable") or time.monotonic() > deadline:
                raise
        time.sleep(0.1)


def audited(records_dir) -> int:
    """Audit every MCAP record under ``records_dir`` (an honest record of one robot or many
    audits); AssertionError naming the first that does not and its failed checks. Returns how
    many there were."""
    from pathlib import Path

    from mission.audit.check import audit

    parts = sorted(Path(records_dir).rglob("*.mcap"))
    for part in parts:
        report = audit(part)
        assert report.ok, (part.name, [c for c in report.checks if not c[1]])
    return len(parts)


def refused_only_in_a_race(sim, resent: int | None = None) -> bool:
    """Whether every refusal of a simulated robot is the one race a route update may lose (it
    reached the node the update stitched at while the update was on its way), each followed by a
    later update it took (the service plans it again from where it is). Stale, repeated or
    foreign orders are never refused in a sound run. ``resent``: the orderUpdateId a restarted
    service sent again; a kill between saving that update and sending it leaves the robot
    without it, and the resend (from its plan's first node) is refused, then planned again."""
    def raced_one(e) -> bool:
        if e.errorDescription.startswith("update must start at the next node"):
            return True
        return resent is not None and e.errorDescription.startswith("update must start at") and any(
            ref.referenceKey == "orderUpdateId" and ref.referenceValue == str(resent) for ref in e.errorReferences)

    raced = [e for e in sim.errors if raced_one(e)]
    refused = [int(ref.referenceValue) for e in raced for ref in e.errorReferences if ref.referenceKey == "orderUpdateId"]
    return len(raced) == len(sim.errors) and (not refused or sim.order.orderUpdateId > max(refused))


def start_robot(bus, site, robot_id, speed=SPEED, speed_max=None):
    """A simulated robot of the site on the bus, publishing its factsheet (``speed_max``: its top speed, default the site's vmax)."""
    r = site.robot(robot_id)
    return RobotNode(bus.open(), simulated(site, r.id, speed=speed), rate_hz=20, limits=limits_of(r, speed_max))


class Routed:
    """A router on a free port and, as its clients, the mission service, dog-1 and a client
    session. ``stop_router()`` takes the router away, ``start_router()`` brings it back on the
    same port."""

    def __init__(self, site, speed, records_dir=None):
        self.endpoint = free_endpoint()
        self.start_router()
        self.sessions = [open_session(LinkOptions(mode="client", connect=(self.endpoint,))) for _ in range(3)]
        service_s, robot_s, self.client = self.sessions
        r = site.robot("dog-1")
        self.service = MissionService(site, service_s, records_dir=records_dir)  # the default grace: a router restart is no loss
        self.robot = RobotNode(robot_s, simulated(site, r.id, speed=speed), rate_hz=20)

    def start_router(self) -> None:
        self.router = open_session(LinkOptions(mode="router", listen=(self.endpoint,)))

    def stop_router(self) -> None:
        self.router.close()

    def close(self) -> None:
        self.robot.close()
        self.service.close()
        for s in self.sessions:
            s.close()
        self.router.close()


@contextmanager
def routed(site, speed=SPEED, records_dir=None):
    """``Routed`` for the length of a with block."""
    link = Routed(site, speed, records_dir)
    try:
        yield link
    finally:
        link.close()


@contextmanager
def serving(site, records_dir=None, speed=SPEED, before=None):
    """Service + one robot per robot of the site on a fresh bus; yields (bus, service, robots
    by id, before(bus) or None); closes everything on the way out. before(bus) runs once the
    service is up, before the robots start."""
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records_dir, lost_grace_s=GRACE_S)
    try:
        extra = before(bus) if before else None
        robots = {r.id: start_robot(bus, site, r.id, speed=speed) for r in site.config.robots}
        try:
            yield bus, service, robots, extra
        finally:
            for r in robots.values():
                r.close()
    finally:
        service.close()
        bus.close()


@contextmanager
def mission(site, request=None, speed=SPEED, records_dir=None, before=None):
    """``serving``, and the request answered: yields (bus, service, robots, reply, extra)."""
    with serving(site, records_dir, speed, before) as (bus, service, robots, extra):
        time.sleep(0.3)
        reply = request_mission(bus.open(), site.config.site, request or {})
        yield bus, service, robots, reply, extra
