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
    say_missions,
    site_name,
    _stop_event,
    _version,
    link_args,
    site_args,
)
from mission.cli.link import _today, _told
from mission.errors import ConfigError, StateError, UsageError
from mission.site.nodes import without_vias


STOP_GRACE_S = 0.1  # what a request being worked on when the service is told to stop is given to finish (the stop takes < 1 s)


def _cmd_serve(args) -> int:
    from contextlib import ExitStack
    from datetime import datetime

    from mission.operations.exporter import Watch, parse_address, serve_metrics
    from mission.operations.notify import Supervised
    from mission.service import MissionService
    from transport.zenoh import DEFAULT_ENDPOINT, missions_key, open_session

    _logging()
    if args.metrics:
        parse_address(args.metrics)  # (a malformed address refused before anything starts)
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
        watch = Watch(service, _version())  # (what the metrics and the watchdog read)
        if args.metrics:
            served = serve_metrics(watch, *parse_address(args.metrics))
            opened.callback(served.close)
        from mission.console.endpoint import ConsoleEndpoint

        opened.callback(ConsoleEndpoint(service).close)  # (what an operator's console asks: patrol console)

        def schedule_failed(exc) -> None:  # (the schedule's thread: a patrol it is planning when the signal comes does not hold the stop up)
            if stop.is_set():  # (what it was planning goes nowhere: the service dispatches nothing once stopping)
                _say(f"patrol serve: a scheduled patrol cut short by the stop: {exc}")
            else:
                failed.append(exc)
                stop.set()

        _say(f"patrol serve: {site.config.site}, queryable {missions_key(site.config.site)}, records in {args.records}/, "
             f"{_n(len(site.config.schedule), 'scheduled patrol')} in {site.zone_name} (now {datetime.now(site.zone):%Y-%m-%d %H:%M %Z}); Ctrl-C to stop")
        if live is not None:
            _say(f"patrol serve: Foxglove live view on {live.server.url} (open it in the Foxglove app: Open connection)")
        if args.metrics:
            _say(f"patrol serve: metrics on {served.url}/metrics, health on {served.url}/healthz")
        service.calendar.start(schedule_failed)
        supervised = Supervised(watch.alive)  # (under systemd: READY=1 now, the watchdog's pings, STOPPING=1 first on the way out)
        supervised.ready(f"serving {site.config.site}")
        opened.callback(supervised.stopping)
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
    from mission.site.models import site_zone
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


def _cmd_request(args) -> int:
    from mission.service.client import request_mission

    site = _load_site(args)
    request = {"points": _point_ids(site, args.points), "robots": _ids(args.robots)}
    if args.at:
        return _book(args, site, request)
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


def _book(args, site, request: dict) -> int:
    """``patrol request --at``: the patrol booked for that time on the service's schedule."""
    from mission.service.client import request_schedule

    if args.mission:
        raise UsageError("--at books a new patrol; a running mission (--mission) is changed at once")
    reply = _ask(args, site, request_schedule, {"book": {"at": args.at, **request}})
    _say(f"{reply['said']} ({site.zone_name}); patrol serve starts it then")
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
    from mission.sim.robot import RobotNode, limits_of, link_rates, simulated
    from mission.service import MissionService
    from transport.loopback import Bus

    _logging(verbose=False)
    stop = _stop_event(interrupt=True)  # (SIGTERM or Ctrl-C: whatever it is doing stops; everything closed, the record too)
    site = _load_site(args)
    bus = Bus(args.listen)
    live = _live_view(args, site)
    service = MissionService(site, bus.service_session, records_dir=args.records, resume=False, live=live)  # a demo starts afresh
    from mission.console.endpoint import ConsoleEndpoint

    endpoint = ConsoleEndpoint(service)
    console = None
    robots = []
    readings = Path(args.readings) if args.readings else site.path.parent / "readings.yaml"  # (the demo site's: one point reads hot)
    told = _told(readings) if args.readings or readings.is_file() else {}
    try:
        for r in site.config.robots:
            robots.append(RobotNode(bus.open(), simulated(site, r.id, told, _today(), speed=args.speed), rate_hz=10,
                                    limits=limits_of(r), **link_rates(site)))
        time.sleep(0.5)  # let the sessions meet
        if args.console:
            console = _demo_console(bus, site, args)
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
        if console is not None:
            _console_stays(console, service, stop)
        return 0 if ok else EXIT_PLANNING
    except KeyboardInterrupt:  # (SIGTERM or Ctrl-C, see _stop_event)
        _say(f"demo: stopped; its mission left active in {args.records}/, the record closed")
        return 0
    finally:
        if console is not None:
            console.close()
        for node in robots:
            node.close()
        endpoint.close()
        service.close(wait_s=0.5)
        bus.close()
        if live is not None:
            live.close()


def _console_stays(console, service, stop) -> None:
    """After the demo's patrol: the console up until Ctrl-C, and the site's schedule run
    meanwhile (its daily patrols, and those booked from the console)."""
    service.calendar.start(lambda exc: _say(f"demo: the schedule stopped: {exc}"))
    _say(f"demo: the patrol is over; the console stays on {console.url} until Ctrl-C; the site's schedule runs meanwhile")
    try:
        stop.wait()
    except KeyboardInterrupt:  # (the patrol was over: nothing is left active but what the schedule started since)
        _say("demo: the console stopped")


def _demo_console(bus, site, args):
    """The console beside the demo, with a login made for it (an admin, its password new each
    time, kept beside the demo's records)."""
    import secrets

    from mission.console.server import serve_console
    from mission.console.users import add_user

    users = Path(args.records) / "console-users.json"
    password = secrets.token_urlsafe(9)
    add_user(users, "demo", "admin", password)
    served = serve_console(bus.open(), site.config.site, users, args.console_listen)
    _say(f"demo: console on {served.url}  log in as demo, password {password}")
    return served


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
    serve.add_argument("--metrics", metavar="HOST:PORT", help="serve Prometheus metrics on http://HOST:PORT/metrics and the health "
                       "on /healthz (PORT alone: on 127.0.0.1; docs/operations.md lists the metrics)")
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

    req = sub.add_parser("request", help="ask the service for a mission", description="Send a mission request to a running service and print its reply.")
    site_args(req)
    req.add_argument("--points", help="comma-separated inspection point ids or tags (default all)")
    req.add_argument("--robots", help="comma-separated robot ids (default all)")
    req.add_argument("--mission", metavar="ID", help="a running mission to change (a route update) instead of a new one")
    req.add_argument("--at", metavar="TIME", help="book the patrol for a time instead of now: 2026-12-24T15:30 in the site's "
                                                 "local time, or with an offset (the service's schedule keeps it)")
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
    demo.add_argument("--console", action="store_true", help="serve the operator's console beside the patrol, with a login made for the "
                      "demo, and keep it up after the patrol until Ctrl-C")
    demo.add_argument("--console-listen", default="127.0.0.1:8080", metavar="HOST:PORT", help="where that console listens (default 127.0.0.1:8080)")
    foxglove_args(demo)
    demo.set_defaults(func=_cmd_demo)


def _add_control(sub) -> None:
    """``cancel``, ``pause``, ``resume`` (DESIGN §5)."""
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
