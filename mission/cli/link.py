"""The link's own commands: ``patrol secure-config`` (the secured link's configs), ``robot`` (a
simulated robot, on Zenoh or as a plain MQTT vehicle), ``router`` and ``mqtt-bridge``."""

from __future__ import annotations

import json
import time
from pathlib import Path

from mission.cli.common import _link, _load_site, _logging, _say, _site_path, _stop_event, link_args, site_args
from mission.errors import ConfigError, UsageError
from mission.operations.health import loop_stalled
from mission.operations.notify import Supervised


STOP_GRACE_S = 0.1  # what a request being worked on when the service is told to stop is given to finish (the stop takes < 1 s)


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
    from mission.sim.robot import RobotNode, limits_of, link_rates, simulated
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
    options = {"rate_hz": args.rate, "log": _say, "limits": limits_of(robot, args.speed_max), **link_rates(site)}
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

    from mission.site.loading import load_site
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
    ticked = [time.monotonic()]
    supervised = Supervised(lambda: _session_closed(session) or loop_stalled(ticked[0], time.monotonic(), LOOP_STALE_S))
    supervised.ready("bridging")  # (under systemd: READY=1, and the watchdog's pings while the loop below turns)
    try:
        while not stop.wait(1.0):
            bridge.check()  # (its MQTT link down: the vehicles' liveliness goes with it)
            ticked[0] = time.monotonic()
    finally:
        supervised.stopping()
        bridge.close()
        session.close()
    _say(f"mqtt-bridge: {bridge.counts['to_zenoh']} messages to Zenoh, {bridge.counts['to_mqtt']} to MQTT")
    return 0


LOOP_STALE_S = 30.0  # the bridge's loop turns each second: this long without a turn, it is stuck


def _session_closed(session) -> str:
    """The watchdog's check of a command that lives by its Zenoh session ("" while it is open)."""
    return "its Zenoh session is closed" if session.is_closed() else ""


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
    supervised = Supervised(lambda: _session_closed(session))  # (under systemd: READY=1 and the watchdog's pings)
    supervised.ready("routing")
    try:
        stop.wait()
    finally:
        supervised.stopping()
        session.close()
    return 0


def add(sub) -> None:
    """Register these commands' parsers on ``sub``."""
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


    router = sub.add_parser("router", help="run a Zenoh router", description="A Zenoh router for multi-host deployments (default: listen on tcp/127.0.0.1:7447).")
    link_args(router)
    router.set_defaults(func=_cmd_router)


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
    _add_robot(sub)


def _add_robot(sub) -> None:
    """``robot``: a simulated robot, on Zenoh or (``--mqtt``) a plain MQTT vehicle."""
    robot = sub.add_parser("robot", help="run a simulated robot", description="A simulated robot following its orders (default: connect to tcp/127.0.0.1:7447).")
    site_args(robot)
    robot.add_argument("--id", required=True, help="robot id in the site file")
    robot.add_argument("--speed", type=float, default=1.0, help="time factor: 10 drives ten times faster than real time (default 1)")
    robot.add_argument("--rate", type=float, default=10.0, help="how often it looks at itself, per second (default 10): a state goes on each event "
                       "and heartbeat, a position at the site's link.visualization_hz, never more often than this")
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
