"""A secured mesh of two sites and a control room, on loopback (TLS with client certificates,
Zenoh's access control on every router, the configs ``patrol mesh-config`` writes): each site's
patrol runs; the control room's viewer reads both sites and may not control them, its
controller may; a robot's or an operator's certificate of site A gets nothing of site B."""

from __future__ import annotations

import json
import time

import pytest

from mission.service.client import request_mission
from mission.site.loading import load_site
from mission.errors import PlanningError
from mission.sim.robot import RobotNode, limits_of, simulated
from mission.service import MissionService
from mission.sites.adapter import ask_fleet
from tests.running import wait_for
from tests.sites import make_site
from transport.keys import robot_key
from transport.loopback import free_endpoint
from transport.zenoh import LinkOptions, open_session

pytest.importorskip("cryptography")

SITES = ("site-a", "site-b")


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    """The configs and certificates of ``patrol mesh-config`` for two sites of two robots each."""
    from mission.cli import main

    folder = tmp_path_factory.mktemp("mesh")
    files = [str(make_site(folder / s, points=3, robots=2, site=s)) for s in SITES]
    control = free_endpoint().replace("tcp/", "tls/")
    listen = {s: free_endpoint().replace("tcp/", "tls/") for s in SITES}
    assert main(["mesh-config", *files, "--control", control, *sum((["--site-listen", f"{s}={e}"] for s, e in listen.items()), []),
                 "--out", str(folder / "zenoh"), "--certs", str(folder / "certs"), "--make-certs"]) == 0
    return folder, control, listen, {s: load_site(f) for s, f in zip(SITES, files)}


def config(folder, *parts: str) -> LinkOptions:
    return LinkOptions(config_file=str(folder / "zenoh" / "/".join(parts)))


@pytest.mark.long(15)
def test_a_secured_mesh_keeps_each_site_to_itself_and_the_control_room_reads_them_all(mesh):
    folder, control, listen, sites = mesh
    opened, services, robots = [], [], []

    def session(*parts):
        s = open_session(config(folder, *parts))
        opened.append(s)
        return s

    try:
        session("control-room.json5")
        for name, site in sites.items():
            session(name, "router.json5")
        for name, site in sites.items():
            services.append(MissionService(site, session(name, "mission-service.json5"), records_dir=folder / name / "missions"))
            robots += [RobotNode(session(name, f"{r.id}.json5"), simulated(site, r.id, speed=30.0), rate_hz=20, limits=limits_of(r))
                       for r in site.config.robots]
        for svc in services:
            wait_for(lambda svc=svc: all(p.alive for p in svc.core.progress.values()), 20, "each site's robots online through its router")
        # each site's operator asks its own site for a patrol, and it runs to its end
        ids = {name: request_mission(session(name, "operator.json5"), name, {})["mission_id"] for name in sites}
        for svc, name in zip(services, sites):
            assert svc.wait_finished(ids[name], 90)
        # the control room's viewer reads both sites ...
        viewer = session("control-viewer.json5")
        def both():
            v = ask_fleet(viewer, SITES)
            return v if all(s["alive"] and s["robots"] for s in v["sites"]) else None

        view = wait_for(both, 20, "both sites in the viewer's fleet")
        assert [s["site"] for s in view["sites"]] == list(SITES)
        # ... and may not control them; the controller may
        with pytest.raises(PlanningError, match="no mission service"):
            _ask_at(viewer, "site-a", "alarms", {})
        assert "findings" in _ask_at(session("control-operator.json5"), "site-a", "alarms", {})
        # site A's operator certificate, asking site B through the mesh: nothing answers
        intruder = open_session(LinkOptions(config_file=str(folder / "zenoh" / "site-a" / "operator.json5"), namespace="site-b"))
        opened.append(intruder)
        with pytest.raises(PlanningError, match="no mission service"):
            request_mission(intruder, "site-b", {}, timeout=2.0)
        # site A's dog-1 certificate at site B's own router, as site B's dog-1: refused every key
        svc_b = services[1]
        r = sites["site-b"].robot("dog-1")
        a_cfg = json.loads((folder / "zenoh" / "site-a" / "dog-1.json5").read_text())
        a_cfg["connect"]["endpoints"] = [listen["site-b"]]
        a_cfg["namespace"] = "site-b"
        (folder / "zenoh" / "forged.json5").write_text(json.dumps(a_cfg))
        forged = session("forged.json5")
        heard: list = []
        forged.declare_subscriber(robot_key(r.manufacturer, r.id, "order"), heard.append)
        before = svc_b.counts["states"]
        for _ in range(20):
            forged.put(robot_key(r.manufacturer, r.id, "state"), b'{"headerId": 1}')
            time.sleep(0.05)
        ids_b = request_mission(session("site-b", "operator.json5"), "site-b", {})["mission_id"]  # (an order for B's dog-1 goes out)
        assert svc_b.wait_finished(ids_b, 90)
        assert heard == []  # not one of B's orders
        assert svc_b.counts["bad_states"] == 0 and svc_b.counts["states"] > before  # (B's own robots were heard, the forger not)
    finally:
        for rn in robots:
            rn.close()
        for svc in services:
            svc.close()
        for s in reversed(opened):
            s.close()


def _ask_at(session, site: str, what: str, request: dict, timeout: float = 3.0) -> dict:
    """A request to ``site``'s ``what`` queryable from outside every namespace (the control room)."""
    from mission.service.client import ask

    return ask(session, f"{site}/patrol/{site}/{what}", site, request, timeout)
