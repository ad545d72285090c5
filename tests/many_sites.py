"""Many sites on loopback: a site's router linked to the control room's, the site's service and
robots under its namespace (tests/control_room/test_sites.py, and the control room in the
console, tests/console/test_browser.py)."""

from __future__ import annotations

import json

from mission.service import MissionService
from mission.service.client import request_mission
from mission.sim.robot import RobotNode, limits_of, simulated
from mission.site.loading import load_site
from tests.running import GRACE_S, wait_for
from tests.sites import make_site
from transport.keys import robot_key
from transport.loopback import free_endpoint
from transport.zenoh import LinkOptions, open_session

SPEED = 30.0


class Site:
    """A site's router (linked to the control room's), its service and its robots, every
    session but the router's under the site's namespace."""

    def __init__(self, folder, name: str, control: str):
        self.name, self.control = name, control
        self.site = load_site(make_site(folder, points=4, robots=2, site=name))
        self.endpoint = free_endpoint()
        self.router = open_session(LinkOptions(mode="router", listen=(self.endpoint,), connect=(control,)))
        self.sessions = []
        self.service = MissionService(self.site, self.open(), records_dir=folder / "missions", lost_grace_s=GRACE_S)
        self.orders: list = []  # (robot, orderId) of every order seen on the site's side
        for r in self.site.config.robots:
            self.open().declare_subscriber(robot_key(r.manufacturer, r.id, "order"),
                                           lambda s, rid=r.id: s.payload.to_bytes() and self.orders.append((rid, json.loads(s.payload.to_bytes())["orderId"])))
        self.robots = [RobotNode(self.open(), simulated(self.site, r.id, speed=SPEED), rate_hz=20, limits=limits_of(r))
                       for r in self.site.config.robots]
        wait_for(lambda: all(self.service.core.progress[r.id].alive for r in self.site.config.robots), 15, f"{name}'s robots online")

    def open(self):
        s = open_session(LinkOptions(mode="client", connect=(self.endpoint,), namespace=self.name))
        self.sessions.append(s)
        return s

    def request(self) -> str:
        return request_mission(self.open(), self.name, {})["mission_id"]

    def close(self) -> None:
        for r in self.robots:
            r.close()
        if not self.service.closing:
            self.service.close()
        for s in self.sessions:
            s.close()
        self.router.close()
