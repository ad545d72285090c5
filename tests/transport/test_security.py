"""The secured link: TLS with client certificates and Zenoh access control, on loopback with
throw-away certificates made at test time. A whole mission runs through it (late joiners
included); a forged order from a session that is not the mission service never reaches the
robot; a robot cannot speak for another or listen to its orders; no certificate, no link."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from mission.cli import main
from mission.service.client import request_blockages, request_control, request_mission
from mission.site.loading import load_site
from mission.planning.plan import plan_site
from mission.sim.robot import RobotNode, simulated
from mission.service import MissionService
from mission.vda.orders import build_order
from mission.site.nodes import order_of
from planner import PlanningError
from tests.running import free_endpoint
from tests.sites import make_site
from transport.errors import TransportError
from transport.messages import encode, timestamp
from transport.secure import client_config, write_config
from transport.zenoh import LinkOptions, open_session, robot_key

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    """A site, throw-away certificates, and the configs ``patrol secure-config`` writes."""
    pytest.importorskip("cryptography", reason="the certificates are made with the 'cryptography' package (test extra)")
    tmp = tmp_path_factory.mktemp("secure")
    site_path = make_site(tmp / "site", points=4, robots=2)
    endpoint = "tls/" + free_endpoint().removeprefix("tcp/")
    assert main(["secure-config", str(site_path), "--out", str(tmp / "zenoh"), "--certs", str(tmp / "certs"), "--endpoint", endpoint,
                 "--make-certs"]) == 0
    # an intruder with a certificate from the same CA, but a name nobody allowed
    from transport.secure import make_certs

    make_certs(tmp / "intruder-certs", ["intruder"])  # (another CA: refused at the handshake)
    intruder_same_ca = tmp / "certs"
    _sign_extra(intruder_same_ca, "intruder")
    write_config(client_config(endpoint, intruder_same_ca, "intruder"), tmp / "zenoh" / "intruder.json5")
    write_config(client_config(endpoint, tmp / "intruder-certs", "intruder"), tmp / "zenoh" / "stranger.json5")
    return load_site(site_path), tmp / "zenoh", endpoint


def _sign_extra(certs: Path, name: str) -> None:
    """One more certificate signed by the CA in ``certs`` (its key is beside it in the test)."""
    import datetime as dt

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    ca = x509.load_pem_x509_certificate((certs / "ca.pem").read_bytes())
    ca_key = serialization.load_pem_private_key((certs / "ca.key").read_bytes(), None)
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=1))
            .sign(ca_key, hashes.SHA256()))
    (certs / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (certs / f"{name}.key").write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                          serialization.NoEncryption()))


def session(zenoh_dir: Path, name: str):
    return open_session(LinkOptions(config_file=str(zenoh_dir / f"{name}.json5")))


def test_only_the_service_commands_and_each_robot_speaks_for_itself(secured):
    site, zdir, endpoint = secured
    router = session(zdir, "router")
    opened = []
    try:
        svc_s = session(zdir, "mission-service")
        opened.append(svc_s)
        service = MissionService(site, svc_s)
        operator = session(zdir, "operator")
        opened.append(operator)
        time.sleep(0.5)
        reply = request_mission(operator, site.config.site, {})  # dispatched before the robots are there
        robots = {}
        for r in site.config.robots:  # late joiners: their orders come from the service's cache, through the ACL
            s = session(zdir, r.id)
            opened.append(s)
            robots[r.id] = RobotNode(s, simulated(site, r.id, speed=150.0), rate_hz=20)
        assert service.wait_finished(reply["mission_id"], 90.0)

        # dog-2 eavesdropping on dog-1's orders (another session with its certificate) hears nothing
        dog2_s = opened[-1]
        spy = session(zdir, "dog-2")
        opened.append(spy)
        heard = []
        eaves = spy.declare_subscriber(robot_key("patrol", "dog-1", "order"), lambda m: heard.append(m))
        # a forged order for dog-1 (a well-formed VDA 5050 order) from the intruder, and from dog-2
        plan = plan_site(site, robots=["dog-1"], points=[site.config.inspection[0].id], label="forged")
        forged, traj = build_order(plan.robots[0], "forged-order", 0, 1, timestamp(time.time()), site.config.site)
        intruder = session(zdir, "intruder")
        opened.append(intruder)
        time.sleep(0.5)
        for s in (intruder, dog2_s):
            s.put(robot_key("patrol", "dog-1", "trajectory"), encode(traj))
            s.put(robot_key("patrol", "dog-1", "order"), encode(forged))
        # dog-2 speaking as dog-1
        before = service.core.progress["dog-1"].last_state
        spoof = before.model_copy(update={"headerId": before.headerId + 10_000, "orderId": "spoofed", "timestamp": timestamp(time.time() + 60)})
        dog2_s.put(robot_key("patrol", "dog-1", "state"), encode(spoof))
        # the intruder cannot ask for missions either
        with pytest.raises(PlanningError, match="no mission service is reachable"):  # denied: no route to it
            request_mission(intruder, site.config.site, {}, timeout=2.0)
        time.sleep(1.5)
        assert robots["dog-1"].sim.order.orderId == order_of(reply["mission_id"], "dog-1")  # idle, and it took nothing forged
        assert robots["dog-1"].sim.errors == []
        assert heard == []
        assert service.core.progress["dog-1"].last_state.orderId == order_of(reply["mission_id"], "dog-1")
        # the real service still commands: a new mission goes through
        again = request_mission(operator, site.config.site, {"robots": ["dog-1"], "points": [site.config.inspection[1].id]})
        assert service.wait_finished(again["mission_id"], 60.0)
        assert robots["dog-1"].sim.order.orderId == order_of(again["mission_id"], "dog-1") and heard == []
        # the operator fences an area off and clears it, and asks for control; the intruder can do neither
        fence = {"add": {"id": "works", "polygon": [[1.0, 1.0], [3.0, 1.0], [3.0, 3.0]], "reason": "maintenance"}}
        assert [b["id"] for b in request_blockages(operator, site.config.site, fence)["blockages"]] == ["works"]
        with pytest.raises(PlanningError, match="no mission service is reachable"):
            request_blockages(intruder, site.config.site, {"clear": "works"}, timeout=2.0)
        assert request_blockages(operator, site.config.site, {"clear": "works"})["blockages"] == []
        with pytest.raises(PlanningError, match="the service refused the request: .*no running mission"):
            request_control(operator, site.config.site, {"cancel": {"mission_id": again["mission_id"]}})
        with pytest.raises(PlanningError, match="no mission service is reachable"):
            request_control(intruder, site.config.site, {"pause": {"robots": ["dog-1"]}}, timeout=2.0)
        # the operator sees the site as a control room would (patrol fleet, patrol missions --connect); the intruder does not
        from mission.service.client import request_schedule
        from mission.sites.adapter import ask_fleet, ask_history

        # ... and what a console asks: the robots' states, the schedule, the console key
        states, spied = [], []
        watch = operator.declare_subscriber(robot_key("patrol", "dog-1", "state"), lambda m: states.append(m))
        spy_watch = intruder.declare_subscriber(robot_key("patrol", "dog-1", "state"), lambda m: spied.append(m))
        assert [e["name"] for e in request_schedule(operator, site.config.site, {})["entries"]] == [e.name for e in site.config.schedule]
        with pytest.raises(PlanningError, match="no mission service is reachable"):
            request_schedule(intruder, site.config.site, {"switch": site.config.schedule[0].name, "on": False}, timeout=2.0)
        deadline = time.monotonic() + 10.0
        while not states and time.monotonic() < deadline:
            time.sleep(0.1)
        assert states and spied == []
        # ... but it may not speak for a robot: another operator's session hears no state it sent
        listener = session(zdir, "operator")
        opened.append(listener)
        echoed = []
        hear = listener.declare_subscriber(robot_key("patrol", "dog-1", "state"),
                                           lambda m: echoed.append(m) if b"forged-by-operator" in m.payload.to_bytes() else None)
        time.sleep(0.5)
        last = service.core.progress["dog-1"].last_state
        operator.put(robot_key("patrol", "dog-1", "state"), encode(last.model_copy(update={"orderId": "forged-by-operator"})))
        time.sleep(1.0)
        assert echoed == [] and service.core.progress["dog-1"].last_state.orderId != "forged-by-operator"
        hear.undeclare()
        watch.undeclare()
        spy_watch.undeclare()

        (mine,) = ask_fleet(operator, (site.config.site,))["sites"]
        assert mine["alive"] and {r["id"] for r in mine["robots"]} == set(robots)
        assert ask_history(operator, site.config.site)["site"] == site.config.site
        assert [s["alive"] for s in ask_fleet(intruder, (site.config.site,), timeout=1.0)["sites"]] == [False]
        eaves.undeclare()
        for node in robots.values():
            node.close()
        service.close()
    finally:
        for s in reversed(opened):
            s.close()
        router.close()


def test_no_certificate_from_the_ca_no_link(secured):
    site, zdir, endpoint = secured
    router = session(zdir, "router")
    try:
        with pytest.raises(TransportError):
            session(zdir, "stranger")  # a certificate from another CA: the router refuses the handshake
        with pytest.raises(TransportError):
            open_session(LinkOptions(mode="client", connect=("tcp/" + endpoint.removeprefix("tls/"),)))  # plain TCP to the TLS port
    finally:
        router.close()


def test_the_shipped_example_is_what_secure_config_writes(tmp_path):
    assert main(["secure-config", str(ROOT / "configs/sites/demo/site.yaml"), "--out", str(tmp_path), "--certs", "/etc/patrol/certs"]) == 0
    shipped = ROOT / "configs/zenoh/secure"
    names = sorted(p.name for p in tmp_path.glob("*.json5"))
    assert names == sorted(p.name for p in shipped.glob("*.json5"))
    for name in names:
        assert json.loads((tmp_path / name).read_text()) == json.loads((shipped / name).read_text()), name
    acl = (tmp_path / "mosquitto.acl").read_text()
    assert acl == (shipped / "mosquitto.acl").read_text()
    conf = (tmp_path / "mosquitto.conf").read_text()  # (the ACL's path is where --out put it)
    assert conf.replace(str(tmp_path), "configs/zenoh/secure") == (shipped / "mosquitto.conf").read_text()
