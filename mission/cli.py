"""The ``patrol`` command: the edge where files, terminals and exit codes live.

Subcommand names are **fixed** (DESIGN.md §5). ``--json`` prints one JSON document on stdout;
human summaries and progress go to stderr. Bad input exits 2, an unanswerable request exits 1,
each with a message naming the file, key or id.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from mission.text import clock as _clock
from mission.text import counted as _n
from planner.errors import ConfigError, PlanningError
from planner.presets import PRESETS
from transport.errors import TransportError

EXIT_PLANNING = 1
EXIT_CONFIG = 2
DEMO = "the demo site"


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y (two numbers separated by a comma), got {text!r}") from None
    return x, y


def _say(*parts) -> None:
    print(*parts, file=sys.stderr)


def _load_site(args):
    """The site of a command (positional or --site), its doubts printed on stderr."""
    from mission.config import load_site

    site = load_site(_site_path(args))
    for w in site.warnings:
        _say(f"warning: {w}")
    return site


def _site_path(args) -> str:
    pos, opt = getattr(args, "site_file", None), getattr(args, "site", None)
    if pos and opt and Path(pos) != Path(opt):
        raise ConfigError(f"two site files given: {pos} and --site {opt}")
    path = pos or opt or getattr(args, "site_default", None)
    if path == DEMO:
        from mission.config import demo_site

        path = str(demo_site())
    if not path:
        raise ConfigError(f"patrol {args.command}: a site file is needed (SITE.yaml or --site SITE.yaml)")
    return path


# --- patrol route --------------------------------------------------------------------------------
def _cmd_route(args) -> int:
    import numpy as np

    from mission.figures import draw_route, draw_smooth_route, draw_speed_profile
    from planner import load_map, plan_path
    from planner.smooth import planning_grid, smooth_path
    from planner.timing import MotionLimits, Stop, time_route

    if args.speed_png and not args.smooth:
        raise ConfigError("--speed-png needs --smooth (the speed profile comes from the timed, smoothed route)")
    grid = load_map(args.map)
    # --smooth: the robot's planning grid (radius + half a cell diagonal), so the smoothed route
    # keeps the radius; otherwise a plain search on the map inflated by the radius.
    planning = planning_grid(grid, args.radius) if args.smooth else grid.inflate(args.radius)
    options = {"weight_max": args.weight_max} if args.weight_max is not None else {}

    def to_cell(pt, name):
        if args.cells:
            if pt[0] != int(pt[0]) or pt[1] != int(pt[1]):
                raise PlanningError(f"--{name} {pt} must be integer cells with --cells")
            return int(pt[0]), int(pt[1])
        return planning.world_to_cell(*pt)

    start, goal = to_cell(args.from_, "from"), to_cell(args.to, "to")
    result = plan_path(planning, start, goal, algorithm=args.algorithm, record=args.png is not None, **options)
    xs, ys = planning.cell_to_world(result.cells[:, 0], result.cells[:, 1])
    _say(
        f"{args.algorithm}: {result.length_m:.2f} m ({result.cost:.3f} cells) from {start} to {goal}, "
        f"{result.expanded} expanded in {result.seconds * 1e3:.2f} ms, {result.turns} turns"
    )
    doc = {
        "map": str(args.map),
        "start_cell": list(start),
        "goal_cell": list(goal),
        **result.summary(),
        "cells": result.cells.tolist(),
        "path_m": [[float(x), float(y)] for x, y in zip(xs, ys)],
    }
    title = f"{Path(args.map).name}: {args.algorithm}, {result.length_m:.1f} m, {result.expanded} expanded"
    inflated = planning if (args.radius or args.smooth) else None
    if args.smooth:
        limits = MotionLimits(
            vmax=args.vmax, amax=args.amax, bmax=args.bmax, alat_max=args.alat_max, yaw_rate_max=args.yaw_rate_max, radius=args.radius
        )
        exact = (None, None) if args.cells else (args.from_, args.to)
        route = smooth_path(result.cells, planning, grid, args.radius, start_xy=exact[0], goal_xy=exact[1])
        timed = time_route([route], [Stop("goal")], limits, dt=args.dt)
        traj = timed.trajectory
        _say(
            f"smoothed: {route.length_m:.2f} m, turning points {route.turns_before} -> {route.turns_after} "
            f"({route.rounded} rounded, {route.kept} turned in place), {timed.duration_s:.1f} s at up to {traj.v.max():.2f} m/s"
        )
        doc["smooth"] = {
            "length_m": route.length_m,
            "turns_before": route.turns_before,
            "turns_after": route.turns_after,
            "rounded": route.rounded,
            "kept": route.kept,
            "duration_s": timed.duration_s,
            "trajectory": {k: getattr(traj, k).tolist() for k in ("t", "x", "y", "yaw", "v", "a", "s")},
        }
        if args.png:
            draw_smooth_route(args.png, grid, route, result.cells if planning is grid else np.stack([xs, ys], axis=1), title,
                              stops=[("goal", route.legs[-1].x[-1], route.legs[-1].y[-1])], inflated=inflated)
            _say(f"picture: {args.png}")
        if args.speed_png:
            draw_speed_profile(args.speed_png, timed, limits, f"{Path(args.map).name}: speed profile, {timed.duration_s:.1f} s")
            _say(f"speed profile: {args.speed_png}")
    elif args.png:
        draw_route(args.png, grid if planning.resolution == grid.resolution else planning, result.cells, title,
                   visited=result.visited, inflated=inflated)
        _say(f"picture: {args.png}")
    if args.json:
        print(json.dumps(doc))
    return 0


# --- patrol scen ---------------------------------------------------------------------------------
def _cmd_scen(args) -> int:
    from tqdm import tqdm

    from planner import load_map
    from planner.scenarios import check_fits, default_map_for, load_scen, run_problems

    problems = load_scen(args.scen)
    map_path = Path(args.map) if args.map else default_map_for(args.scen, problems)
    grid = load_map(map_path)
    check_fits(grid, problems, args.scen)
    with tqdm(total=len(problems), desc=f"{Path(args.scen).name} [{args.algorithm}]", unit="problem", file=sys.stderr, disable=None) as bar:
        outcomes = run_problems(grid, problems, algorithm=args.algorithm, on_done=lambda _o: bar.update())
    mismatches = [o for o in outcomes if not o.matches]
    total_s = sum(o.seconds for o in outcomes)
    total_exp = sum(o.expanded for o in outcomes)
    summary = {
        "scenario": str(args.scen),
        "map": str(map_path),
        "algorithm": args.algorithm,
        "problems": len(outcomes),
        "matching_optimal": len(outcomes) - len(mismatches),
        "median_seconds": statistics.median(o.seconds for o in outcomes) if outcomes else 0.0,
        "total_seconds": total_s,
        "expanded": total_exp,
        "expansions_per_second": total_exp / total_s if total_s > 0 else 0.0,
        "median_excess": statistics.median(o.excess for o in outcomes) if outcomes else 0.0,
        "max_excess": max((o.excess for o in outcomes), default=0.0),
    }
    failed = args.algorithm == "optimal" and bool(mismatches)
    if args.json:
        doc = {
            "summary": summary,
            "problems": [
                {
                    "line": o.problem.line,
                    "bucket": o.problem.bucket,
                    "start": list(o.problem.start),
                    "goal": list(o.problem.goal),
                    "cost": o.cost,
                    "optimal": o.problem.optimal,
                    "expanded": o.expanded,
                    "seconds": o.seconds,
                }
                for o in outcomes
            ],
        }
        print(json.dumps(doc))
    else:
        print("line\tbucket\tcost\toptimal\texpanded\tseconds")
        for o in outcomes:
            p = o.problem
            print(f"{p.line}\t{p.bucket}\t{o.cost:.5f}\t{p.optimal}\t{o.expanded}\t{o.seconds:.6f}")
    _say(
        f"{summary['problems']} problems, {summary['matching_optimal']} at the optimal length, "
        f"median {summary['median_seconds'] * 1e3:.3f} ms, {summary['expansions_per_second'] / 1e6:.2f} M expansions/s, "
        f"median excess {summary['median_excess'] * 100:.2f}%"
    )
    for o in mismatches[:10] if args.algorithm == "optimal" else []:
        _say(f"  line {o.problem.line}: found {o.cost:.6f}, optimal {o.problem.optimal}")
    return EXIT_PLANNING if failed else 0


# --- patrol plan ----------------------------------------------------------------------------------
def _ids(text: str | None):
    return "all" if text in (None, "all") else [t for t in text.split(",") if t]


def _point_ids(site, text: str | None):
    """--points: ids or tags of inspection points, or all."""
    return site.point_ids(_ids(text), "--points")


def _report_limits(plan) -> int:
    """Say what the plan could not do: points left out, windows missed, missions too long.
    Returns how many such things there are."""
    lim = plan.limits
    for rp in plan.robots:
        if "time limit" in rp.order.method:
            _say(f"  WARNING {rp.robot.id}: order {rp.order.method}")
    for u in lim.get("unserved", []):
        _say(f"  NOT SERVED {u['id']}: {u['reason']}")
    for late in lim.get("late", []):
        _say(f"  LATE {late['robot']} at {late['id']}: arrives {late['eta_s']:.0f} s, window {late['window_s'][0]:.0f}-{late['window_s'][1]:.0f} s")
    for over in lim.get("over_max_mission", []):
        _say(f"  TOO LONG {over['robot']}: {over['duration_s']:.0f} s, max_mission_s {over['max_mission_s']:.0f} s")
    return sum(len(lim.get(k, [])) for k in ("unserved", "late", "over_max_mission"))


def _cmd_plan(args) -> int:
    from tqdm import tqdm

    from mission.outputs import write_plan_outputs
    from mission.plan import plan_site

    site = _load_site(args)
    bars: dict = {}

    def progress(robot_id, done, total):
        bar = bars.get(robot_id)
        if bar is None:
            bar = bars[robot_id] = tqdm(total=total, desc=f"cost matrix {robot_id}", unit="point", file=sys.stderr, disable=None)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    plan = plan_site(site, points=_point_ids(site, args.points), robots=_ids(args.robots), on_progress=progress)
    written = write_plan_outputs(plan, Path(args.out))
    _say(f"mission {plan.mission_id}: {_n(len(plan.request['points']), 'point')}, {_n(len(plan.robots), 'robot')}")
    missed = _report_limits(plan)
    for rp in plan.robots:
        inspected = sum(1 for sid in rp.stop_ids if not sid.endswith(":start"))
        back = " + the way back" if rp.stop_ids and rp.stop_ids[-1].endswith(":start") else ""
        _say(f"\n{rp.robot.id}: {_n(inspected, 'stop')}{back}, {rp.length_m:.1f} m, {_clock(rp.duration_s)} (order: {rp.order.method})")
        _say(f"  {'#':>3}  {'stop':<16} {'ETA':>8} {'depart':>8}")
        for i, st in enumerate(rp.timed.stops, start=1):
            _say(f"  {i:>3}  {st.id:<16} {_clock(st.eta_s):>8} {_clock(st.depart_s):>8}")
    stages = ", ".join(f"{k.removesuffix('_s')} {v:.2f} s" for k, v in plan.stages_s.items())
    _say(f"\nstages: {stages}")
    _say(f"wrote {', '.join(str(p) for p in written)}")
    if args.json:
        print(plan.to_json())
    if args.strict and missed:
        _say(f"--strict: {_n(missed, 'point or limit', 'points or limits')} not met (above)")
        return EXIT_PLANNING
    return 0


# --- Zenoh commands ---------------------------------------------------------------------------------
def _link(args, listen_default=(), connect_default=()):
    from transport.zenoh import LinkOptions

    if args.zenoh_config:  # the file says how to link; only options given on the command line go on top
        return LinkOptions(mode=args.mode, listen=tuple(args.listen or ()), connect=tuple(args.connect or ()), config_file=args.zenoh_config)
    mode = args.mode or "peer"
    listen = args.listen or (list(listen_default) if mode != "client" else [])
    connect = args.connect or list(connect_default)
    return LinkOptions(mode=mode, listen=tuple(listen), connect=tuple(connect))


def _logging(verbose: bool = True) -> None:
    import logging

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s: %(message)s", datefmt="%H:%M:%S")


def _stop_event():
    """An event set by SIGINT or SIGTERM; installed before any session opens, so a signal that
    comes early still ends the command cleanly."""
    import signal
    import threading

    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    return done


def _cmd_serve(args) -> int:
    from mission.service import MissionService
    from transport.zenoh import DEFAULT_ENDPOINT, missions_key, open_session

    _logging()
    stop = _stop_event()
    site = _load_site(args)
    session = open_session(_link(args, listen_default=[DEFAULT_ENDPOINT]))
    service = MissionService(site, session, records_dir=args.records, fresh=args.fresh, lost_grace_s=args.lost_grace,
                             signing_key=_signing_key(args.signing_key))
    from datetime import datetime

    from mission.schedule import Scheduler

    scheduler = Scheduler(site, service.run_scheduled, datetime.now())
    _say(f"patrol serve: {site.config.site}, queryable {missions_key(site.config.site)}, records in {args.records}/, "
         f"{_n(len(site.config.schedule), 'scheduled patrol')}; Ctrl-C to stop")
    try:
        while not stop.wait(1.0):  # the site's local time: the machine's clock
            scheduler.tick(datetime.now())
    finally:
        service.close()
        session.close()
    return 0


def _signing_key(path):
    """The Ed25519 private key (PEM) the records are signed with, or None."""
    if not path:
        return None
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    try:
        return load_pem_private_key(Path(path).read_bytes(), password=None)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a usable signing key: {exc}") from None


def _public_key(path) -> bytes | None:
    """The raw Ed25519 public key of a PEM file, or None."""
    if not path:
        return None
    from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat, load_pem_public_key

    try:
        return load_pem_public_key(Path(path).read_bytes()).public_bytes(Encoding.Raw, PublicFormat.Raw)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a usable public key: {exc}") from None


def _cmd_missions(args) -> int:
    from datetime import datetime, timezone

    from mission.store import STATE_FILE, StateStore

    path = Path(args.records) / STATE_FILE
    if not path.is_file():
        raise ConfigError(f"{path}: no mission state here (patrol serve --records {args.records} writes it)")
    site = args.site
    if site is not None and Path(site).is_file():  # a site file: its name
        import yaml

        doc = yaml.safe_load(Path(site).read_text(encoding="utf-8"))
        site = doc.get("site") if isinstance(doc, dict) else None
        if not isinstance(site, str):
            raise ConfigError(f"{args.site}: no site name in it")
    store = StateStore(path)
    try:
        rows = store.missions(site=site)
    finally:
        store.close()
    if args.json:
        print(json.dumps([m.to_dict() for m in rows]))
        return 0
    _say(f"{_n(len(rows), 'mission')} in {path}")
    for m in rows:
        when = datetime.fromtimestamp(m.started_at, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S")
        robots = ", ".join(f"{r.robot} {len(r.reached)}/{len(r.stops)}{' lost' if r.lost else ''}" for r in m.robots)
        _say(f"{when}  {m.id:<36} {m.status:<10} rev {len(m.revisions) - 1}  {robots}  {m.reason}")
        for part in m.records:
            _say(f"    {part}")
        for alarm in m.alarms:
            _say(f"    ALARM {alarm}")
    return 0


def _cmd_secure_config(args) -> int:
    from transport.secure import OPERATOR_CN, SERVICE_CN, client_config, make_certs, make_signing_key, router_config, write_config

    site = _load_site(args)
    robots = [r.id for r in site.config.robots]
    certs = Path(args.certs)
    names = ["router", SERVICE_CN, OPERATOR_CN, *robots]
    if args.make_certs:
        make_certs(certs, names)
        _say(f"throw-away CA and certificates for {', '.join(names)} in {certs}/ (for trials: use your own PKI on a site)")
        key, pub = make_signing_key(certs)
        _say(f"record signing key {key} (for patrol serve --signing-key) and its public key {pub} (for patrol audit --public-key)")
    certs = certs if not args.make_certs else certs.resolve()
    out = Path(args.out)
    written = [write_config(router_config(args.listen or args.endpoint, certs, robots), out / "router.json5")]
    for name in names[1:]:
        written.append(write_config(client_config(args.endpoint, certs, name), out / f"{name}.json5"))
    _say("wrote " + ", ".join(str(p) for p in written))
    site_file = _site_path(args)
    _say(f"run: patrol router --zenoh-config {out / 'router.json5'}; patrol serve {site_file} --zenoh-config {out / (SERVICE_CN + '.json5')}; "
         f"patrol robot {site_file} --id {robots[0]} --zenoh-config {out / (robots[0] + '.json5')}")
    return 0


def _cmd_robot(args) -> int:
    from mission.robot import RobotNode, RobotSim
    from transport.zenoh import DEFAULT_ENDPOINT, open_session

    _logging()
    stop = _stop_event()
    site = _load_site(args)
    robot = site.robot(args.id)
    if not args.speed > 0:
        raise ConfigError(f"--speed must be > 0, got {args.speed}")
    session = open_session(_link(args, connect_default=[DEFAULT_ENDPOINT]))
    node = RobotNode(session, RobotSim(robot.id, robot.manufacturer, robot.start, site.config.site, speed=args.speed),
                     rate_hz=args.rate, log=_say)
    _say(f"patrol robot {robot.id}: waiting for orders at {args.speed}x; Ctrl-C to stop")
    try:
        stop.wait()
    finally:
        node.close()
        session.close()
    return 0


def _cmd_router(args) -> int:
    from transport.zenoh import DEFAULT_ENDPOINT, LinkOptions, open_session, session_config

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
    from mission.client import request_mission
    from transport.zenoh import DEFAULT_ENDPOINT, open_session

    site = _load_site(args)
    request = {"points": _point_ids(site, args.points), "robots": _ids(args.robots)}
    if args.mission:
        request["mission_id"] = args.mission
    session = open_session(_link(args, connect_default=[DEFAULT_ENDPOINT]))
    try:
        reply = request_mission(session, site.config.site, request, args.timeout)
    finally:
        session.close()
    _say(f"mission {reply['mission_id']}{' updated' if args.mission else ''}: "
         + ", ".join(f"{r['robot']} {_n(len(r['stops']), 'stop')} {r['duration_s']:.0f} s" for r in reply["robots"]))
    for u in reply.get("unserved", []):
        _say(f"  NOT SERVED {u['id']}: {u['reason']}")
    if args.json:
        print(json.dumps(reply))
    return 0


def _cmd_demo(args) -> int:
    """Service and simulated robots in one process, each on its own Zenoh session over loopback."""
    import time
    from datetime import datetime

    from tqdm import tqdm

    from mission.client import request_mission
    from mission.outputs import write_plan_outputs
    from mission.robot import RobotNode, RobotSim
    from mission.service import MissionService
    from transport.loopback import Bus

    _logging(verbose=False)
    site = _load_site(args)
    bus = Bus(args.listen)
    service = MissionService(site, bus.service_session, records_dir=args.records, resume=False)  # a demo starts afresh
    robots = []
    try:
        for r in site.config.robots:
            robots.append(RobotNode(bus.open(), RobotSim(r.id, r.manufacturer, r.start, site.config.site, speed=args.speed), rate_hz=10))
        time.sleep(0.5)  # let the sessions meet
        _say(f"demo: service on {bus.endpoint}, robots {', '.join(r.id for r in site.config.robots)} at {args.speed}x; requesting the patrol")
        reply = request_mission(bus.open(), site.config.site, {"points": "all", "robots": "all"})
        plan = service.plans[reply["mission_id"]]
        write_plan_outputs(plan, Path(args.out), start=datetime.fromtimestamp(service.started[plan.mission_id]))
        longest = max(r["duration_s"] for r in reply["robots"])
        with tqdm(total=sum(len(r["stops"]) for r in reply["robots"]), desc="stops done", unit="stop", file=sys.stderr, disable=None) as bar:
            deadline = time.monotonic() + longest / args.speed + 60.0
            while time.monotonic() < deadline and not service.wait_finished(reply["mission_id"], 0.5):
                bar.update(sum(len(p.reached) for p in service.progress.values()) - bar.n)
            bar.update(sum(len(p.reached) for p in service.progress.values()) - bar.n)
        ok = service.wait_finished(reply["mission_id"], 0.0)
        for r in reply["robots"]:
            prog = service.progress[r["robot"]]
            _say(f"{r['robot']}: {len(prog.reached)}/{len(r['stops'])} stops done, {'finished' if prog.finished else 'NOT finished'}; "
                 f"planned {r['length_m']:.0f} m in {_clock(r['duration_s'])}")
        _say(f"demo: mission {reply['mission_id']} {'completed' if ok else 'did not complete'}; {service.counts['states']} states received; "
             f"plan and pictures in {args.out}/, record in {args.records}/ (check it: patrol audit FILE)")
        return 0 if ok else EXIT_PLANNING
    finally:
        for node in robots:
            node.close()
        service.close()
        bus.close()


# --- patrol schedule ------------------------------------------------------------------------------
def _cmd_schedule(args) -> int:
    from mission.figures import draw_day
    from dataclasses import replace
    from datetime import date as date_cls
    from datetime import datetime

    from mission.plan import plan_site
    from mission.schedule import queued_starts, runs_on

    try:
        day = date_cls.today() if args.date in (None, "today") else date_cls.fromisoformat(args.date)
    except ValueError:
        raise ConfigError(f"--date must be YYYY-MM-DD or today, got {args.date!r}") from None
    site = _load_site(args)
    runs = runs_on(site, day)
    doc = {"site": site.config.site, "date": day.isoformat(), "missions": []}
    rows = []
    _say(f"{site.config.site} on {day:%A %Y-%m-%d}: {_n(len(runs), 'patrol')}")
    plans = [plan_site(site, points=run.request["points"], robots=run.request["robots"], label=f"schedule {run.key}") for run in runs]
    starts = queued_starts([(run.when, {rp.robot.id: rp.duration_s for rp in plan.robots}) for run, plan in zip(runs, plans)])
    for run, plan, start in zip(runs, plans, starts):
        begin = (start - datetime.combine(day, datetime.min.time())).total_seconds()
        queued = f", queued until {start:%H:%M:%S} (its robots are out on an earlier patrol)" if start > run.when else ""
        _say(f"\n{run.when:%H:%M} {run.entry.name}: mission {plan.mission_id}{queued}")
        _report_limits(plan)
        mission = {"name": run.entry.name, "at": run.when.isoformat(timespec="minutes"), "start": start.isoformat(timespec="seconds"),
                   "mission_id": plan.mission_id, "unserved": plan.limits.get("unserved", []), "robots": []}
        for rp in plan.robots:
            stops = [{"id": st.id, "eta": _clock(begin + st.eta_s), "depart": _clock(begin + st.depart_s)} for st in rp.timed.stops]
            mission["robots"].append({"robot": rp.robot.id, "duration_s": rp.duration_s, "stops": stops})
            _say(f"  {rp.robot.id}: {_n(len(stops), 'stop')}, back at {_clock(begin + rp.duration_s)}: "
                 + ", ".join(f"{s['id']} {s['eta']}" for s in stops))
            rows.append((f"{run.entry.name} {rp.robot.id}",
                         [replace(st, eta_s=st.eta_s + begin, depart_s=st.depart_s + begin) for st in rp.timed.stops], begin))
        doc["missions"].append(mission)
    if args.png:
        draw_day(args.png, rows, f"{site.config.site}: patrols on {day:%a %Y-%m-%d}")
        _say(f"\nfleet timeline: {args.png}")
    if args.json:
        print(json.dumps(doc))
    return 0


# --- records ---------------------------------------------------------------------------------------
def _cmd_audit(args) -> int:
    from mission.audit import audit
    from transport.record import recover

    path = Path(args.file)
    if not path.is_file():
        raise ConfigError(f"{path}: record not found")
    if args.recover:
        out = path.with_name(path.stem + ".recovered.mcap")
        n = recover(path, out)
        _say(f"recovered {_n(n, 'message')} from {path} into {out}")
        path = out
    report = audit(path, trusted_key=_public_key(args.public_key), accept_loss=args.accept_loss)
    for name, passed, detail in report.checks:
        _say(f"  [{'ok' if passed else 'FAIL'}] {name}: {detail}")
    for r in report.robots:
        done = [s for s in r.stops if s.reached_s is not None]
        clock = f"; times in the robot's time (it ran at {r.time_factor:g}x)" if r.time_factor != 1.0 else ""
        _say(f"  {r.robot}: {len(done)}/{_n(len(r.stops), 'stop')} reached, {_n(r.states, 'state')}, "
             f"largest deviation from the plan {r.max_deviation_m:.2f} m{clock}")
        for st in r.stops:
            when = f"{st.reached_s:8.1f} s" if st.reached_s is not None else "     not reached"
            _say(f"      {st.id:<16} planned {st.planned_eta_s:8.1f} s, reached {when}")
    _say(f"audit of {path}: {'passed' if report.ok else 'FAILED'}")
    if args.json:
        print(json.dumps(report.to_dict()))
    return 0 if report.ok else EXIT_PLANNING


def _cmd_replay(args) -> int:
    from tqdm import tqdm
    import fnmatch
    import time

    from transport.record import read
    from transport.zenoh import DEFAULT_ENDPOINT, open_session, reliable_publisher

    if not args.speed > 0:
        raise ConfigError(f"--speed must be > 0, got {args.speed}")
    contents = read(args.file)
    messages = sorted((m for m in contents.messages if m[0].startswith("patrol/")), key=lambda m: m[2])
    if args.topics:
        topics = sorted({m[0] for m in messages})
        messages = [m for m in messages if any(fnmatch.fnmatch(m[0], pat) for pat in args.topics)]
        if not messages:
            raise ConfigError(f"--topics {' '.join(args.topics)}: no topic of {args.file} matches; its topics: {', '.join(topics)}")
    if not messages:
        raise ConfigError(f"{args.file}: no patrol/... messages to replay")
    stop = _stop_event()
    session = open_session(_link(args, connect_default=[DEFAULT_ENDPOINT]))
    publishers = {}
    try:
        for topic in dict.fromkeys(m[0] for m in messages):  # reliable, BLOCKing: a fast replay loses nothing
            publishers[topic] = reliable_publisher(session, topic)
        time.sleep(args.settle)
        start_wall, start_log = time.monotonic(), messages[0][2] if messages else 0
        for topic, _schema, t, data in tqdm(messages, desc="replay", unit="msg", file=sys.stderr, disable=None):
            delay = (t - start_log) / 1e9 / args.speed - (time.monotonic() - start_wall)
            if delay > 0 and stop.wait(delay):
                break
            publishers[topic].put(data)
    finally:
        for p in publishers.values():
            p.undeclare()
        session.close()
    _say(f"replayed {_n(len(messages), 'message')} from {args.file}")
    return 0


# --- the parser ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="patrol", description="Fleet mission planner for substation inspection robots.")
    parser.add_argument("--version", action="version", version=f"patrol {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def site_args(p, default=None):
        """The site file, as SITE.yaml or --site SITE.yaml (both forms on every command)."""
        p.add_argument("site_file", nargs="?", metavar="SITE.yaml", help="site YAML file" + (f" (default: {default})" if default else ""))
        p.add_argument("--site", metavar="SITE.yaml", help="the same, as an option")
        p.set_defaults(site_default=default)
    algorithms = sorted(PRESETS)

    route = sub.add_parser("route", help="plan one path on a map", description="Plan one path on a map (ROS YAML or MovingAI .map).")
    route.add_argument("map", help="map file: ROS map_server YAML or MovingAI .map")
    route.add_argument("--from", dest="from_", type=_point, required=True, metavar="X,Y", help="start, world metres (cells with --cells)")
    route.add_argument("--to", type=_point, required=True, metavar="X,Y", help="goal, world metres (cells with --cells)")
    route.add_argument("--cells", action="store_true", help="--from/--to are cells (col,row), MovingAI's (x,y)")
    route.add_argument("--algorithm", choices=algorithms, default="improved", help="search preset (default improved)")
    route.add_argument("--weight-max", type=float, default=None, help="override the preset's weight_max W >= 1")
    route.add_argument("--radius", type=float, default=0.0, help="inflate obstacles by this robot radius in metres (default 0)")
    route.add_argument("--smooth", action="store_true", help="shortcut, round corners and time the route with TOPP-RA")
    for flag, default, what in (
        ("--vmax", 1.2, "top speed, m/s"),
        ("--amax", 0.5, "acceleration limit, m/s^2"),
        ("--bmax", 0.8, "braking limit, m/s^2"),
        ("--alat-max", 0.5, "lateral acceleration limit, m/s^2"),
        ("--yaw-rate-max", 0.8, "in-place turn rate, rad/s"),
        ("--dt", 0.1, "trajectory sample period, s"),
    ):
        route.add_argument(flag, type=float, default=default, help=f"with --smooth: {what} (default {default})")
    route.add_argument("--json", action="store_true", help="print the result as one JSON document on stdout")
    route.add_argument("--png", metavar="FILE", help="draw the map, the path (smoothed with --smooth) and the expanded cells to FILE")
    route.add_argument("--speed-png", metavar="FILE", help="with --smooth: draw v(s) against its limits and a(t) to FILE")
    route.set_defaults(func=_cmd_route)

    scen = sub.add_parser("scen", help="run a MovingAI scenario file", description="Run every problem of a MovingAI .scen file.")
    scen.add_argument("scen", help="MovingAI .scen file")
    scen.add_argument("--map", help="map file (default: the scenario's map, beside the .scen file)")
    scen.add_argument("--algorithm", choices=algorithms, default="optimal", help="search preset (default optimal)")
    scen.add_argument("--json", action="store_true", help="print per-problem results and the summary as JSON on stdout")
    scen.set_defaults(func=_cmd_scen)

    plan = sub.add_parser("plan", help="plan one patrol of a site", description="Plan one patrol: order, routes, timing, pictures.")
    site_args(plan)
    plan.add_argument("--out", default="out", help="folder for plan.json and the pictures (default ./out)")
    plan.add_argument("--points", help="comma-separated inspection point ids or tags (default all)")
    plan.add_argument("--robots", help="comma-separated robot ids (default all)")
    plan.add_argument("--json", action="store_true", help="also print the plan JSON on stdout")
    plan.add_argument("--strict", action="store_true", help="exit 1 when a point is not served, a window is missed or a mission is too long")
    plan.set_defaults(func=_cmd_plan)

    def link_args(p):
        p.add_argument("--listen", action="append", metavar="ENDPOINT", help="zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7447")
        p.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to (repeatable)")
        p.add_argument("--mode", choices=["peer", "client", "router"], default=None, help="zenoh mode (default peer; with --zenoh-config, the file's)")
        p.add_argument("--zenoh-config", metavar="FILE", help="zenoh json5 config file (e.g. a secured one: patrol secure-config); "
                       "the options above go on top, and without it the defaults (peer, 127.0.0.1, no multicast) apply")

    serve = sub.add_parser("serve", help="run the mission service", description="The mission service over Zenoh (default: listen on tcp/127.0.0.1:7447).")
    site_args(serve)
    serve.add_argument("--records", default="missions", help="folder for the missions' MCAP records (default ./missions)")
    serve.add_argument("--fresh", action="store_true", help="start afresh: the state file is moved aside instead of checked and resumed")
    serve.add_argument("--lost-grace", type=float, default=10.0, metavar="S",
                       help="seconds without liveliness or state before a robot counts as lost (default 10)")
    serve.add_argument("--signing-key", metavar="PEM", help="Ed25519 private key to sign the records with (patrol secure-config --make-certs)")
    link_args(serve)
    serve.set_defaults(func=_cmd_serve)

    missions = sub.add_parser("missions", help="the missions' history", description="List the missions the service has run (its state file beside the records).")
    missions.add_argument("--records", default="missions", help="the service's records folder (default ./missions)")
    missions.add_argument("--site", help="only this site (its name or its site file)")
    missions.add_argument("--json", action="store_true", help="print the missions as JSON on stdout")
    missions.set_defaults(func=_cmd_missions)

    sec = sub.add_parser("secure-config", help="zenoh configs for a secured fleet link",
                         description="Write Zenoh configs for a TLS + access-control link: a router enforcing who may publish what, "
                                     "and one client config per role (mission service, operator, each robot of the site).")
    site_args(sec)
    sec.add_argument("--out", default="zenoh-secure", help="folder for the json5 files (default ./zenoh-secure)")
    sec.add_argument("--certs", default="certs", help="folder of ca.pem and <name>.pem / <name>.key (default ./certs)")
    sec.add_argument("--endpoint", default="tls/127.0.0.1:7447", help="the router's endpoint the clients connect to")
    sec.add_argument("--listen", help="the router's listen endpoint (default: --endpoint), e.g. tls/0.0.0.0:7447 on a site network")
    sec.add_argument("--make-certs", action="store_true", help="also write a throw-away CA and certificates into --certs")
    sec.set_defaults(func=_cmd_secure_config)

    robot = sub.add_parser("robot", help="run a simulated robot", description="A simulated robot following its orders (default: connect to tcp/127.0.0.1:7447).")
    site_args(robot)
    robot.add_argument("--id", required=True, help="robot id in the site file")
    robot.add_argument("--speed", type=float, default=1.0, help="time factor: 10 drives ten times faster than real time (default 1)")
    robot.add_argument("--rate", type=float, default=10.0, help="state messages per second (default 10)")
    link_args(robot)
    robot.set_defaults(func=_cmd_robot)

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

    demo = sub.add_parser("demo", help="service + simulated robots on loopback", description="Run the service and one simulated robot per robot of the site in one process, dispatch the patrol and wait for it to finish.")
    site_args(demo, default=DEMO)
    demo.add_argument("--speed", type=float, default=40.0, help="time factor of the simulated robots (default 40)")
    demo.add_argument("--out", default="out", help="folder for the plan and pictures (default ./out)")
    demo.add_argument("--records", default="missions", help="folder for the mission's MCAP record (default ./missions)")
    demo.add_argument("--listen", metavar="ENDPOINT", help="zenoh endpoint of the service (default: a free port of 127.0.0.1)")
    demo.set_defaults(func=_cmd_demo)

    sch = sub.add_parser("schedule", help="the day's scheduled patrols", description="Plan the patrols scheduled on a date: robots, ETAs, a fleet timeline.")
    site_args(sch)
    sch.add_argument("--date", default="today", help="YYYY-MM-DD (default today)")
    sch.add_argument("--png", metavar="FILE", help="draw the day's fleet timeline (Gantt) to FILE")
    sch.add_argument("--json", action="store_true", help="print the day's missions as JSON on stdout")
    sch.set_defaults(func=_cmd_schedule)

    aud = sub.add_parser("audit", help="verify a mission record", description="Check a mission's MCAP record: complete, CRCs, digest, re-plan, stops, deviations.")
    aud.add_argument("file", help="MCAP record")
    aud.add_argument("--recover", action="store_true", help="first rewrite a truncated file into FILE.recovered.mcap, then audit that")
    aud.add_argument("--accept-loss", action="store_true", help="a recovered record that lost its cut-short tail may pass (the loss is stated)")
    aud.add_argument("--public-key", metavar="PEM", help="the service's public key: the record must be signed with its private key")
    aud.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    aud.set_defaults(func=_cmd_audit)

    rep = sub.add_parser("replay", help="replay a mission record over Zenoh", description="Republish a record's messages with their relative timing.")
    rep.add_argument("file", help="MCAP record")
    rep.add_argument("--speed", type=float, default=1.0, help="replay this many times faster (default 1)")
    rep.add_argument("--topics", action="append", metavar="PATTERN", help="only topics matching this pattern (fnmatch, repeatable), e.g. '*/state'")
    rep.add_argument("--settle", type=float, default=0.5, help="seconds to wait for subscribers before the first message (default 0.5)")
    link_args(rep)
    rep.set_defaults(func=_cmd_replay)
    return parser


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("substation-patrol")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        _say(f"patrol {args.command}: error: {exc}")
        return EXIT_CONFIG
    except PlanningError as exc:
        _say(f"patrol {args.command}: error: {exc}")
        return EXIT_PLANNING
    except TransportError as exc:
        _say(f"patrol {args.command}: error: {exc}")
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(main())
