"""The commands on the link: ``serve``, ``robot``, ``router``, ``request``, ``block``, ``cancel``, ``pause``, ``resume``, ``demo``, ``missions``, ``secure-config``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mission.cli.common import (
    DEMO,
    EXIT_PLANNING,
    _clock,
    _ids,
    _link,
    _load_site,
    _logging,
    _n,
    _point_ids,
    _say,
    _signing_key,
    _site_path,
    say_missions,
    site_name,
    _stop_event,
    link_args,
    site_args,
)
from mission.errors import ConfigError, StateError, UsageError
from mission.site.nodes import without_vias


STOP_GRACE_S = 0.1  # what a request being worked on when the service is told to stop is given to finish (the stop takes < 1 s)


def _cmd_serve(args) -> int:
    import threading
    from contextlib import ExitStack
    from datetime import datetime

    from mission.site.schedule import Scheduler
    from mission.service import MissionService
    from transport.zenoh import DEFAULT_ENDPOINT, missions_key, open_session

    _logging()
    stop = _stop_event()
    site = _load_site(args)
    failed: list = []
    with ExitStack() as opened:  # closed last opened first: the service, its session, the live view; a start that fails leaves none
        live = _live_view(args, site)
        if live is not None:
            opened.callback(live.close)
        session = open_session(_link(args, listen_default=[DEFAULT_ENDPOINT]))
        opened.callback(session.close)
        service = MissionService(site, session, records_dir=args.records, fresh=args.fresh, lost_grace_s=args.lost_grace,
                                 signing_key=_signing_key(args.signing_key), live=live)
        opened.callback(service.close, wait_s=STOP_GRACE_S)
        scheduler = Scheduler(site, service.patrols.run, datetime.now(site.zone))

        def schedule() -> None:  # (a thread: a patrol it is planning when the signal comes does not hold the stop up)
            try:
                while not stop.wait(1.0):  # the machine's clock, read in the site's zone
                    scheduler.tick(datetime.now(site.zone))
            except Exception as exc:
                if stop.is_set():  # (what it was planning goes nowhere: the service dispatches nothing once stopping)
                    _say(f"patrol serve: a scheduled patrol cut short by the stop: {exc}")
                else:
                    failed.append(exc)
                    stop.set()

        _say(f"patrol serve: {site.config.site}, queryable {missions_key(site.config.site)}, records in {args.records}/, "
             f"{_n(len(site.config.schedule), 'scheduled patrol')} in {site.zone_name} (now {datetime.now(site.zone):%Y-%m-%d %H:%M %Z}); Ctrl-C to stop")
        if live is not None:
            _say(f"patrol serve: Foxglove live view on {live.server.url} (open it in the Foxglove app: Open connection)")
        threading.Thread(target=schedule, name="schedule", daemon=True).start()
        stop.wait()
    if failed:
        raise failed[0]
    return 0


def _live_view(args, site):
    """The Foxglove live view asked for with ``--foxglove`` (None without it)."""
    if not getattr(args, "foxglove", None):
        return None
    from mission.views.live import open_live_view

    return open_live_view(site, args.foxglove, getattr(args, "foxglove_tls", None))


def _cmd_missions(args) -> int:
    from mission.site.config import site_zone
    from mission.service.store import STATE_FILE, StateStore

    if args.connect or args.zenoh_config:  # a site's service over the mesh
        from mission.cli.sites import remote_missions

        return remote_missions(args)
    path = Path(args.records) / STATE_FILE
    if not path.is_file():
        raise StateError(f"{path}: no mission state here (patrol serve --records {args.records} writes it)")
    site, zone_name = args.site, None
    if site is not None and Path(site).is_file():  # a site file: its name and time zone
        import yaml

        doc = yaml.safe_load(Path(site).read_text(encoding="utf-8"))
        site = doc.get("site") if isinstance(doc, dict) else None
        if not isinstance(site, str):
            raise ConfigError(f"{args.site}: no site name in it")
        zone_name = doc.get("timezone")
    zone = site_zone(zone_name if isinstance(zone_name, str) else None)[0]
    store = StateStore(path)
    try:
        rows = [m.to_dict() for m in store.missions(site=site)]
    finally:
        store.close()
    if args.json:
        print(json.dumps(rows))
        return 0
    _say(f"{_n(len(rows), 'mission')} in {path}")
    say_missions(rows, zone)
    return 0


def _cmd_secure_config(args) -> int:
    from transport.secure import (
        BRIDGE_CN,
        BROKER_CN,
        OPERATOR_CN,
        SERVICE_CN,
        client_config,
        make_certs,
        make_signing_key,
        mosquitto_acl,
        mosquitto_config,
        router_config,
        write_config,
    )

    site = _load_site(args)
    robots = [r.id for r in site.config.robots]
    certs = Path(args.certs)
    names = ["router", SERVICE_CN, OPERATOR_CN, BRIDGE_CN, *robots, BROKER_CN]
    if args.make_certs:
        make_certs(certs, names)
        _say(f"throw-away CA and certificates for {', '.join(names)} in {certs}/ (for trials: use your own PKI on a site)")
        key, pub = make_signing_key(certs)
        _say(f"record signing key {key} (for patrol serve --signing-key) and its public key {pub} (for patrol audit --public-key)")
    certs = certs if not args.make_certs else certs.resolve()
    out = Path(args.out)
    written = [write_config(router_config(args.listen or args.endpoint, certs, robots), out / "router.json5")]
    for name in names[1:-1]:
        written.append(write_config(client_config(args.endpoint, certs, name), out / f"{name}.json5"))
    acl = out / "mosquitto.acl"
    acl.write_text(mosquitto_acl([(r.manufacturer, r.id) for r in site.config.robots]), encoding="utf-8")
    conf = out / "mosquitto.conf"
    conf.write_text(mosquitto_config(args.mqtt_port, certs, acl), encoding="utf-8")  # (paths as given: mosquitto reads them from where it starts)
    written += [conf, acl]
    _say("wrote " + ", ".join(str(p) for p in written))
    site_file = _site_path(args)
    _say(f"run: patrol router --zenoh-config {out / 'router.json5'}; patrol serve {site_file} --zenoh-config {out / (SERVICE_CN + '.json5')}; "
         f"patrol robot {site_file} --id {robots[0]} --zenoh-config {out / (robots[0] + '.json5')}")
    _say(f"MQTT: mosquitto -c {conf}; patrol mqtt-bridge --broker 127.0.0.1:{args.mqtt_port} --mqtt-tls {certs} --site {site_file} "
         f"--zenoh-config {out / (BRIDGE_CN + '.json5')}; patrol robot {site_file} --id {robots[0]} --mqtt 127.0.0.1:{args.mqtt_port} "
         f"--mqtt-tls {certs}")
    return 0


def _cmd_robot(args) -> int:
    from mission.sim.motion import OwnStops
    from mission.sim.robot import RobotNode, simulated, limits_of
    from transport.zenoh import DEFAULT_ENDPOINT, open_session

    _logging()
    stop = _stop_event()
    site = _load_site(args)
    robot = site.robot(args.id)
    if not args.speed > 0:
        raise UsageError(f"--speed must be > 0, got {args.speed}")
    obstacle = _polygon(args.obstacle, "--obstacle") if args.obstacle else None
    if not args.slow >= 1.0:
        raise UsageError(f"--slow must be >= 1 (times slower than planned), got {args.slow}")
    if args.stop_every is not None and not (args.stop_every > 0 and args.stop_for >= 0):
        raise UsageError(f"--stop-every must be > 0 and --stop-for >= 0, got {args.stop_every}, {args.stop_for}")
    own = OwnStops(args.stop_every, args.stop_for, args.seed) if args.stop_every is not None else None
    try:
        sim = simulated(site, robot.id, _told(args.readings), _today(), speed=args.speed, obstacle=obstacle, slow=args.slow, stops=own)
    except ValueError as exc:  # (a point the site does not have)
        raise ConfigError(str(exc)) from None
    options = {"rate_hz": args.rate, "log": _say, "limits": limits_of(robot, args.speed_max)}
    if args.mqtt_tls and not args.mqtt:
        raise UsageError("--mqtt-tls goes with --mqtt HOST:PORT (the robot's MQTT broker)")
    if args.mqtt_tls:
        from transport.secure import mqtt_tls

        options["tls"] = mqtt_tls(args.mqtt_tls, robot.id)
    session = None if args.mqtt else open_session(_link(args, connect_default=[DEFAULT_ENDPOINT]))
    try:
        node = RobotNode.over_mqtt(args.mqtt, sim, **options) if args.mqtt else RobotNode(session, sim, **options)
    except BaseException:  # (a start that fails leaves no session behind: its declarations would keep the process alive)
        if session is not None:
            session.close()
        raise
    _say(f"patrol robot {robot.id}: waiting for orders at {args.speed}x" + (f" on MQTT {args.mqtt}" if args.mqtt else "") + "; Ctrl-C to stop")
    try:
        stop.wait()
    finally:
        node.close()
        if session is not None:
            session.close()
    return 0


def _told(path) -> dict:
    """``--readings FILE.yaml``: point id -> a value, ``fail``, a position word."""
    from mission.sim.readings import load_readings

    try:
        return load_readings(path) if path else {}
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _today() -> str:
    from datetime import datetime, timezone

    return datetime.now(timezone.utc).date().isoformat()


def _cmd_mqtt_bridge(args) -> int:
    """``patrol mqtt-bridge --broker HOST:PORT``: VDA 5050 between an MQTT broker and the Zenoh keys."""
    from transport.mqtt import MAX_VEHICLES, MqttBridge
    from transport.zenoh import DEFAULT_ENDPOINT, open_session

    from mission.site.config import load_site
    from transport.secure import BRIDGE_CN, mqtt_tls

    _logging()
    stop = _stop_event()
    vehicles = None
    if args.sites:
        vehicles = [(r.manufacturer, r.id) for path in args.sites for r in load_site(path).config.robots]
    tls = mqtt_tls(args.mqtt_tls, BRIDGE_CN) if args.mqtt_tls else None
    session = open_session(_link(args, connect_default=[DEFAULT_ENDPOINT]))
    try:
        bridge = MqttBridge(session, args.broker, log=_say, vehicles=vehicles, tls=tls, others=vehicles is None or args.others)
    except BaseException:  # (as _cmd_robot)
        session.close()
        raise
    _say(f"patrol mqtt-bridge: MQTT {args.broker} (uagv/v2/...) <-> Zenoh (patrol/uagv/v2/...)"
         + (f", {len(vehicles)} vehicles" if vehicles is not None else "") + (f" (and up to {MAX_VEHICLES} others)" if bridge.cap.others else "")
         + "; Ctrl-C to stop")
    try:
        while not stop.wait(1.0):
            bridge.check()  # (its MQTT link down: the vehicles' liveliness goes with it)
    finally:
        bridge.close()
        session.close()
    _say(f"mqtt-bridge: {bridge.counts['to_zenoh']} messages to Zenoh, {bridge.counts['to_mqtt']} to MQTT")
    return 0


def _cmd_router(args) -> int:
    from transport.zenoh import (
        DEFAULT_ENDPOINT,
        LinkOptions,
        open_session,
        session_config,
    )

    if args.namespace:
        raise UsageError("patrol router: a router carries every namespace; give --namespace to the site's service, robots and tools")
    stop = _stop_event()
    if args.zenoh_config:
        opts = LinkOptions(mode=args.mode or "router", listen=tuple(args.listen or ()), connect=tuple(args.connect or ()), config_file=args.zenoh_config)
    else:
        opts = LinkOptions(mode="router", listen=tuple(args.listen or [DEFAULT_ENDPOINT]), connect=tuple(args.connect or ()))
    session = open_session(opts)
    _say(f"patrol router: listening on {json.loads(session_config(opts).get_json('listen/endpoints'))}; Ctrl-C to stop")
    try:
        stop.wait()
    finally:
        session.close()
    return 0


def _cmd_request(args) -> int:
    from mission.service.client import request_mission

    site = _load_site(args)
    request = {"points": _point_ids(site, args.points), "robots": _ids(args.robots)}
    if args.mission:
        request["mission_id"] = args.mission
    reply = _ask(args, site, request_mission, request)
    _say(f"mission {reply['mission_id']}{' updated' if args.mission else ''}: "
         + ", ".join(f"{r['robot']} {_n(len(r['stops']), 'stop')} {r['duration_s']:.0f} s" for r in reply["robots"]))
    for u in reply.get("unserved", []):
        _say(f"  NOT SERVED {u['id']}: {u['reason']}")
    if args.json:
        print(json.dumps(reply))
    return 0


def _ask(args, site, ask, request: dict) -> dict:
    """One request to the running service over a session of the command's link options."""
    from transport.zenoh import DEFAULT_ENDPOINT, open_session

    session = open_session(_link(args, connect_default=[DEFAULT_ENDPOINT]))
    try:
        return ask(session, site.config.site, request, args.timeout)
    finally:
        session.close()


def _polygon(text: str, flag: str = "--polygon") -> list[list[float]]:
    """--polygon "x,y x,y x,y ...": the points, or UsageError."""
    from planner.polygons import problem

    try:
        poly = [[float(v) for v in pair.split(",")] for pair in text.split()]
    except ValueError:
        poly = []
    if not poly or any(len(v) != 2 for v in poly):
        raise UsageError(f"{flag} must be points \"x,y x,y x,y ...\" in metres, got {text!r}")
    why = problem(poly)
    if why:
        raise UsageError(f"{flag} {text!r} {why}")
    return poly


def _cmd_blockages(args) -> int:
    """``block``, ``unblock`` and ``blockages``: one request to the service's blockages queryable."""
    from mission.service.client import request_blockages

    site = _load_site(args)
    if args.command == "block":
        request = {"add": {"id": args.id, "polygon": _polygon(args.polygon), "reason": args.reason or ""}}
    elif args.command == "unblock":
        request = {"clear": args.id}
    else:
        request = {}
    reply = _ask(args, site, request_blockages, request)
    if "cleared" in reply:
        c = reply["cleared"]
        _say(f"cleared {c['id']}" + (f": released the space of {c['robot']} ({c['reason']})" if c.get("robot") else ""))
    _say(f"{_n(len(reply['blockages']), 'active blockage')} on {site.config.site}"
         + "".join(f"\n  {b['id']}: {' '.join(f'{x:g},{y:g}' for x, y in b['polygon'])}  {b['reason']}" for b in reply["blockages"]))
    for u in reply["updated"]:
        _say(f"  re-planned {u['robot']} on {u['order_id']}: orderUpdateId {u['order_update_id']}")
    for u in reply["unserved"]:
        _say(f"  LEFT OUT {u['id']} of {u['mission_id']}: {u['reason']}")
    if args.json:
        print(json.dumps(reply))
    return 0


def _cmd_control(args) -> int:
    """``cancel``, ``pause`` and ``resume``: one request to the service's control queryable."""
    from mission.service.client import request_control
    from transport.zenoh import DEFAULT_ENDPOINT, open_session

    site = site_name(args.site)
    robots = _ids(args.robots)
    if args.command == "cancel":
        request = {"cancel": {"mission_id": args.mission, "robots": robots}}
    else:
        request = {args.command: {"robots": robots}}
    session = open_session(_link(args, connect_default=[DEFAULT_ENDPOINT]))
    try:
        reply = request_control(session, site, request, args.timeout)
    finally:
        session.close()
    for r in reply["robots"]:
        _say(f"{r['robot']}: {r['status']}" + (f", {r['detail']}" if r["detail"] else ""))
    if args.json:
        print(json.dumps(reply))
    return 0 if all(r["status"] != "pending" for r in reply["robots"]) else EXIT_PLANNING


def _cmd_demo(args) -> int:
    """Service and simulated robots in one process, each on its own Zenoh session over loopback."""
    import threading
    import time
    from datetime import datetime

    from tqdm import tqdm

    from mission.service.client import request_mission
    from mission.views.outputs import write_plan_outputs
    from mission.sim.robot import RobotNode, simulated, limits_of
    from mission.service import MissionService
    from transport.loopback import Bus

    _logging(verbose=False)
    stop = _stop_event(interrupt=True)  # (SIGTERM or Ctrl-C: whatever it is doing stops; everything closed, the record too)
    site = _load_site(args)
    bus = Bus(args.listen)
    live = _live_view(args, site)
    service = MissionService(site, bus.service_session, records_dir=args.records, resume=False, live=live)  # a demo starts afresh
    robots = []
    readings = Path(args.readings) if args.readings else site.path.parent / "readings.yaml"  # (the demo site's: one point reads hot)
    told = _told(readings) if args.readings or readings.is_file() else {}
    try:
        for r in site.config.robots:
            robots.append(RobotNode(bus.open(), simulated(site, r.id, told, _today(), speed=args.speed), rate_hz=10,
                                    limits=limits_of(r)))
        time.sleep(0.5)  # let the sessions meet
        _say(f"demo: service on {bus.endpoint}, robots {', '.join(r.id for r in site.config.robots)} at {args.speed}x; requesting the patrol"
             + (f"; Foxglove live view on {live.server.url}" if live is not None else ""))
        asked = threading.Thread(target=lambda: answer.append(_answer(request_mission, bus.open(), site.config.site,
                                                                        {"points": "all", "robots": "all"})), daemon=True)
        answer: list = []
        asked.start()
        while asked.is_alive():  # (in a thread: a SIGTERM while the service plans stops the demo at once)
            asked.join(0.1)
        reply = answer[0]
        if isinstance(reply, Exception):
            raise reply
        plan = service.core.plans[reply["mission_id"]]
        write_plan_outputs(plan, Path(args.out), start=datetime.fromtimestamp(service.core.started[plan.mission_id]))
        longest = max(r["duration_s"] for r in reply["robots"])
        with tqdm(total=sum(len(r["stops"]) for r in reply["robots"]), desc="stops done", unit="stop", file=sys.stderr, disable=None) as bar:
            deadline = time.monotonic() + longest / args.speed + 60.0
            while time.monotonic() < deadline and not stop.is_set() and not service.wait_finished(reply["mission_id"], 0.5):
                bar.update(sum(len(without_vias(p.reached)) for p in service.core.progress.values()) - bar.n)
            bar.update(sum(len(without_vias(p.reached)) for p in service.core.progress.values()) - bar.n)
        ok = service.wait_finished(reply["mission_id"], 0.0)
        for r in reply["robots"]:
            prog = service.core.progress[r["robot"]]
            _say(f"{r['robot']}: {len(without_vias(prog.reached))}/{len(r['stops'])} stops done, {'finished' if prog.finished else 'NOT finished'}; "
                 f"planned {r['length_m']:.0f} m in {_clock(r['duration_s'])}")
        _say(f"demo: mission {reply['mission_id']} {'completed' if ok else 'did not complete'}; {service.counts['states']} states received; "
             f"plan and pictures in {args.out}/, record in {args.records}/ (check it: patrol audit FILE)")
        _demo_results(service, reply["mission_id"], args)
        return 0 if ok else EXIT_PLANNING
    except KeyboardInterrupt:  # (SIGTERM or Ctrl-C, see _stop_event)
        _say(f"demo: stopped; its mission left active in {args.records}/, the record closed")
        return 0
    finally:
        for node in robots:
            node.close()
        service.close(wait_s=0.5)
        bus.close()
        if live is not None:
            live.close()


def _demo_results(service, mission_id: str, args) -> None:
    """What the demo's patrol read, and its report (once its record is closed)."""
    import time

    from mission.views.report import write_report

    grades = service.core.findings.grades(mission_id)
    counts: dict = {}
    for g in grades.values():
        counts[g.status] = counts.get(g.status, 0) + 1
    _say("demo: readings: " + (", ".join(f"{n} {s}" for s, n in sorted(counts.items())) or "none"))
    for g in sorted(grades.values(), key=lambda g: g.point):
        if g.status != "ok":
            _say(f"  {g.status.upper()} {g.point}: {g.text}")
    deadline = time.monotonic() + 5.0
    while mission_id in service.recorder.logs and time.monotonic() < deadline:
        time.sleep(0.1)
    done = write_report(args.records, mission_id, Path(args.out) / "report")
    _say(f"demo: report in {done.out_dir}/ (report.html, report.pdf, results.csv); patrol results --records {args.records} lists "
         "every point's last reading")


def _answer(ask, *args):
    """``ask(*args)``, or the exception it raised (for a caller in another thread)."""
    try:
        return ask(*args)
    except Exception as exc:
        return exc


def foxglove_args(p) -> None:
    p.add_argument("--foxglove", metavar="[HOST:]PORT", help="a live view for the Foxglove app: a WebSocket server on PORT "
                   "(127.0.0.1 unless a host is given; 0 picks a free port)")


def add(sub) -> None:
    """Register these commands' parsers on ``sub``."""
    serve = sub.add_parser("serve", help="run the mission service", description="The mission service over Zenoh (default: listen on tcp/127.0.0.1:7447).")
    site_args(serve)
    serve.add_argument("--records", default="missions", help="folder for the missions' MCAP records (default ./missions)")
    serve.add_argument("--fresh", action="store_true", help="start afresh: the state file is moved aside instead of checked and resumed")
    serve.add_argument("--lost-grace", type=float, default=10.0, metavar="S",
                       help="seconds without liveliness or state before a robot counts as lost (default 10)")
    serve.add_argument("--signing-key", metavar="PEM", help="Ed25519 private key to sign the records with (patrol secure-config --make-certs)")
    foxglove_args(serve)
    serve.add_argument("--foxglove-tls", metavar="CERTS", help="serve the live view over TLS (wss://) with CERTS/mission-service.pem and .key "
                       "(patrol secure-config --make-certs writes them)")
    link_args(serve)
    serve.set_defaults(func=_cmd_serve)

    missions = sub.add_parser("missions", help="the missions' history", description="List the missions the service has run (its state file beside the records).")
    missions.add_argument("--records", default="missions", help="the service's records folder (default ./missions)")
    missions.add_argument("--site", help="only this site (its name or its site file)")
    missions.add_argument("--json", action="store_true", help="print the missions as JSON on stdout")
    missions.add_argument("--timeout", type=float, default=10.0, metavar="S", help="with --connect: seconds to wait for the site (default 10)")
    link_args(missions)
    missions.epilog = "With --connect (or --zenoh-config), --site names a site of the mesh and its service answers over the link."
    missions.set_defaults(func=_cmd_missions, mode=None)

    sec = sub.add_parser("secure-config", help="zenoh configs for a secured fleet link",
                         description="Write Zenoh configs for a TLS + access-control link: a router enforcing who may publish what, "
                                     "and one client config per role (mission service, operator, each robot of the site).")
    site_args(sec)
    sec.add_argument("--out", default="zenoh-secure", help="folder for the json5 files (default ./zenoh-secure)")
    sec.add_argument("--certs", default="certs", help="folder of ca.pem and <name>.pem / <name>.key (default ./certs)")
    sec.add_argument("--endpoint", default="tls/127.0.0.1:7447", help="the router's endpoint the clients connect to")
    sec.add_argument("--listen", help="the router's listen endpoint (default: --endpoint), e.g. tls/0.0.0.0:7447 on a site network")
    sec.add_argument("--make-certs", action="store_true", help="also write a throw-away CA and certificates into --certs")
    sec.add_argument("--mqtt-port", type=int, default=8883, help="the TLS port of the Mosquitto config it writes (default 8883)")
    sec.set_defaults(func=_cmd_secure_config)

    _add_robot(sub)

    router = sub.add_parser("router", help="run a Zenoh router", description="A Zenoh router for multi-host deployments (default: listen on tcp/127.0.0.1:7447).")
    link_args(router)
    router.set_defaults(func=_cmd_router)

    req = sub.add_parser("request", help="ask the service for a mission", description="Send a mission request to a running service and print its reply.")
    site_args(req)
    req.add_argument("--points", help="comma-separated inspection point ids or tags (default all)")
    req.add_argument("--robots", help="comma-separated robot ids (default all)")
    req.add_argument("--mission", metavar="ID", help="a running mission to change (a route update) instead of a new one")
    req.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for the reply (default 120)")
    req.add_argument("--json", action="store_true", help="print the service's reply as JSON on stdout")
    link_args(req)
    req.set_defaults(func=_cmd_request)

    for name, what in (("block", "add a blockage (a path found blocked): running robots are re-planned around it"),
                       ("unblock", "clear a blockage"), ("blockages", "list the active blockages")):
        cmd = sub.add_parser(name, help=what, description=f"{what[0].upper()}{what[1:]}, through the running service.")
        site_args(cmd)
        if name != "blockages":
            cmd.add_argument("--id", required=True, help="the blockage's id")
        if name == "block":
            cmd.add_argument("--polygon", required=True, metavar='"X,Y X,Y X,Y ..."', help="the blocked area, map frame, metres")
            cmd.add_argument("--reason", help="why (shown in the log and the records)")
        cmd.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for the reply (default 120)")
        cmd.add_argument("--json", action="store_true", help="print the service's reply as JSON on stdout")
        link_args(cmd)
        cmd.set_defaults(func=_cmd_blockages)

    _add_control(sub)

    demo = sub.add_parser("demo", help="service + simulated robots on loopback", description="Run the service and one simulated robot per robot of the site in one process, dispatch the patrol and wait for it to finish.")
    site_args(demo, default=DEMO)
    demo.add_argument("--speed", type=float, default=40.0, help="time factor of the simulated robots (default 40)")
    demo.add_argument("--out", default="out", help="folder for the plan and pictures (default ./out)")
    demo.add_argument("--readings", metavar="FILE.yaml", help="what the robots read (default: readings.yaml beside the site file, if there; "
                      "else plausible values)")
    demo.add_argument("--records", default="missions", help="folder for the mission's MCAP record (default ./missions)")
    demo.add_argument("--listen", metavar="ENDPOINT", help="zenoh endpoint of the service (default: a free port of 127.0.0.1)")
    foxglove_args(demo)
    demo.set_defaults(func=_cmd_demo)


def _add_control(sub) -> None:
    """``cancel``, ``pause``, ``resume``, ``mqtt-bridge`` (DESIGN §5)."""
    bridge = sub.add_parser("mqtt-bridge", help="VDA 5050 between an MQTT broker and the Zenoh link",
                            description="Carry every VDA 5050 topic (uagv/v2/{manufacturer}/{serial}/{topic}) between an MQTT broker and "
                                        "the Zenoh keys, with the standard's QoS and retain rules.")
    bridge.add_argument("--broker", required=True, metavar="HOST:PORT", help="the MQTT broker, e.g. 127.0.0.1:1883")
    bridge.add_argument("--site", action="append", metavar="SITE.yaml", dest="sites",
                        help="serve this site's robots, always (repeatable; default: the first 100 vehicles that come)")
    bridge.add_argument("--others", action="store_true",
                        help="with --site: serve vehicles of no site too, up to 100 at once (the site's robots never wait for them)")
    bridge.add_argument("--mqtt-tls", metavar="CERTS", help="connect with the certificate mqtt-bridge.pem from CERTS (patrol secure-config)")
    link_args(bridge)
    bridge.set_defaults(func=_cmd_mqtt_bridge)
    for name, what in (("cancel", "cancel a running mission (VDA 5050 cancelOrder): its robots stop where they are"),
                       ("pause", "stand robots still (startPause): a person in the yard"), ("resume", "let paused robots go on (stopPause)")):
        cmd = sub.add_parser(name, help=what, description=f"{what[0].upper()}{what[1:]}, through the running service; "
                             "prints what each robot did once its state shows it.")
        cmd.add_argument("--site", required=True, help="the site's name (or its site file)")
        if name == "cancel":
            cmd.add_argument("--mission", required=True, metavar="ID", help="the running mission")
        cmd.add_argument("--robots", required=name != "cancel", help="comma-separated robot ids" + (" (default: all of the mission's)" if name == "cancel" else ""))
        cmd.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the reply (default 30)")
        cmd.add_argument("--json", action="store_true", help="print the service's reply as JSON on stdout")
        link_args(cmd)
        cmd.set_defaults(func=_cmd_control)


def _add_robot(sub) -> None:
    """``robot``: a simulated robot, on Zenoh or (``--mqtt``) a plain MQTT vehicle."""
    robot = sub.add_parser("robot", help="run a simulated robot", description="A simulated robot following its orders (default: connect to tcp/127.0.0.1:7447).")
    site_args(robot)
    robot.add_argument("--id", required=True, help="robot id in the site file")
    robot.add_argument("--speed", type=float, default=1.0, help="time factor: 10 drives ten times faster than real time (default 1)")
    robot.add_argument("--rate", type=float, default=10.0, help="state messages per second (default 10)")
    robot.add_argument("--mqtt", metavar="HOST:PORT", help="be a plain VDA 5050 vehicle on this MQTT broker instead of Zenoh (patrol mqtt-bridge links it)")
    robot.add_argument("--mqtt-tls", metavar="CERTS", help="with --mqtt: connect with the robot's own certificate <id>.pem from CERTS")
    robot.add_argument("--speed-max", type=float, metavar="M_S", help="its factsheet's top speed (default: the site's vmax; below it, no orders)")
    robot.add_argument("--obstacle", metavar='"X,Y X,Y X,Y ..."', help="a polygon (map frame, m) the robot finds its path blocked by: it stops before it and reports it")
    robot.add_argument("--slow", type=float, default=1.0, metavar="FACTOR",
                       help="drive this many times slower than planned, without telling the service (default 1)")
    robot.add_argument("--stop-every", type=float, metavar="S", help="stand still on its own every S seconds on average (of its time), unannounced")
    robot.add_argument("--stop-for", type=float, default=20.0, metavar="S", help="... for S seconds on average (default 20)")
    robot.add_argument("--seed", type=int, default=0, help="seed of its own stops (default 0)")
    robot.add_argument("--readings", metavar="FILE.yaml", help="what it reads at its points: point id -> a value, fail, or a position "
                       "word (default: plausible values of the day, inside each point's limits)")
    link_args(robot)
    robot.set_defaults(func=_cmd_robot)
