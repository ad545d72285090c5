"""``patrol plan`` and ``patrol schedule``: one patrol of a site, the day's patrols."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mission.cli.common import (
    EXIT_PLANNING,
    _clock,
    _ids,
    _load_site,
    _n,
    _point_ids,
    _report_limits,
    _say,
    site_args,
)
from mission.errors import UsageError
from mission.views.outputs import stop_table, write_plan_outputs


def _cmd_plan(args) -> int:
    import time

    t0 = time.perf_counter()
    site = _load_site(args)  # (first: a bad site file is refused before the planner and the pictures are loaded)
    validated = time.perf_counter() - t0
    points, robots = _point_ids(site, args.points), _ids(args.robots)
    from mission.planning.workers import warm

    warm()  # (the worker processes' server loads TOPP-RA and matplotlib while the plan is made)
    from tqdm import tqdm

    from mission.site.nodes import is_point, is_start_node
    from mission.planning.plan import plan_site
    from planner.parallel import cores

    bars: dict = {}

    def progress(robot_id, done, total):
        bar = bars.get(robot_id)
        if bar is None:
            bar = bars[robot_id] = tqdm(total=total, desc=f"cost matrix {robot_id}", unit="point", file=sys.stderr, disable=None)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    t1 = time.perf_counter()
    plan = plan_site(site, points=points, robots=robots, on_progress=progress)
    t2 = time.perf_counter()
    outputs: dict = {}
    drawn: dict = {}
    written = write_plan_outputs(plan, Path(args.out), times=outputs, drawn=drawn)
    t3 = time.perf_counter()
    _say(f"mission {plan.mission_id}: {_n(len(plan.request.points), 'point')}, {_n(len(plan.robots), 'robot')}")
    missed = _report_limits(plan)
    for rp in plan.robots:
        inspected = sum(1 for sid in rp.stop_ids if is_point(sid))
        back = " + the way back" if rp.stop_ids and is_start_node(rp.stop_ids[-1]) else ""
        _say(f"\n{rp.robot.id}: {_n(inspected, 'stop')}{back}, {rp.length_m:.1f} m, {_clock(rp.duration_s)} (order: {rp.order.method})")
        _say(f"  {'#':>3}  {'stop':<16} {'ETA':>8} {'depart':>8}  wait")
        for line in stop_table(rp, plan.fleet):
            _say("  " + line)
    inside = sum(v for _k, v in plan.stages_s.items())
    stages = ", ".join([f"validation {validated:.2f} s", f"loading {t1 - t0 - validated:.2f} s",
                        *(f"{k.removesuffix('_s')} {v:.2f} s" for k, v in plan.stages_s.items()),
                        *([f"planning, other {t2 - t1 - inside:.2f} s"] if t2 - t1 - inside >= 0.005 else []),
                        f"plan.json {outputs['plan.json']:.2f} s",
                        f"pictures {outputs['pictures']:.2f} s ({_n(cores(), 'core')}: " + ", ".join(f"{k} {v:.2f} s" for k, v in drawn.items()) + ")",
                        f"writing, other {t3 - t2 - sum(outputs.values()):.2f} s"])
    _say(f"\nstages: {stages}; total {time.perf_counter() - t0:.2f} s (of the command's wall time, all but the interpreter's start)")
    _say(f"wrote {', '.join(str(p) for p in written)}")
    if args.json:
        print(plan.to_json())
    if args.strict and missed:
        _say(f"--strict: {_n(missed, 'point or limit', 'points or limits')} not met (above)")
        return EXIT_PLANNING
    return 0


def _cmd_schedule(args) -> int:
    from dataclasses import replace
    from datetime import date as date_cls
    from datetime import datetime, timezone

    from mission.views.figures import draw_day
    from mission.planning.plan import plan_site
    from datetime import timedelta

    from mission.site.schedule import queued_starts, runs_on, why_none

    site = _load_site(args)
    try:
        day = datetime.now(site.zone).date() if args.date in (None, "today") else date_cls.fromisoformat(args.date)
    except ValueError:
        raise UsageError(f"--date must be YYYY-MM-DD or today, got {args.date!r}") from None
    runs = runs_on(site, day)
    doc = {"site": site.config.site, "date": day.isoformat(), "timezone": site.zone_name, "missions": []}
    if not runs:
        doc["none_because"] = why_none(site, day)
    rows = []
    _say(f"{site.config.site} on {day:%A %Y-%m-%d}, times in {site.zone_name}: {_n(len(runs), 'patrol')}"
         + (f" ({doc['none_because']})" if not runs else ""))
    plans = [plan_site(site, points=run.request["points"], robots=run.request["robots"], label=f"schedule {run.key}") for run in runs]
    starts = queued_starts([(run.when, {rp.robot.id: rp.duration_s for rp in plan.robots}) for run, plan in zip(runs, plans)])
    def clock(t):  # the site's wall clock, seconds after the start
        return (start.astimezone(timezone.utc) + timedelta(seconds=t)).astimezone(site.zone).strftime("%H:%M:%S")

    for run, plan, start in zip(runs, plans, starts):
        begin = start.hour * 3600 + start.minute * 60 + start.second  # (wall-clock seconds of the day, for the picture)
        queued = f", queued until {start:%H:%M:%S} (its robots are out on an earlier patrol)" if start > run.when else ""
        _say(f"\n{run.when:%H:%M} {run.entry.name}: mission {plan.mission_id}{queued}")
        _report_limits(plan)
        mission = {"name": run.entry.name, "at": run.when.isoformat(timespec="minutes"), "start": start.isoformat(timespec="seconds"),
                   "mission_id": plan.mission_id, "unserved": [u.to_dict() for u in plan.limits.unserved], "robots": []}
        for rp in plan.robots:
            stops = [{"id": st.id, "eta": clock(st.eta_s), "depart": clock(st.depart_s)} for st in rp.timed.stops]
            mission["robots"].append({"robot": rp.robot.id, "duration_s": rp.duration_s, "stops": stops})
            _say(f"  {rp.robot.id}: {_n(len(stops), 'stop')}, back at {clock(rp.duration_s)}: "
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


def add(sub) -> None:
    """Register these commands' parsers on ``sub``."""
    plan = sub.add_parser("plan", help="plan one patrol of a site", description="Plan one patrol: order, routes, timing, pictures.")
    site_args(plan)
    plan.add_argument("--out", default="out", help="folder for plan.json and the pictures (default ./out)")
    plan.add_argument("--points", help="comma-separated inspection point ids or tags (default all)")
    plan.add_argument("--robots", help="comma-separated robot ids (default all)")
    plan.add_argument("--json", action="store_true", help="also print the plan JSON on stdout")
    plan.add_argument("--strict", action="store_true", help="exit 1 when a point is not served, a window is missed or a mission is too long")
    plan.set_defaults(func=_cmd_plan)

    sch = sub.add_parser("schedule", help="the day's scheduled patrols", description="Plan the patrols scheduled on a date: robots, ETAs, a fleet timeline.")
    site_args(sch)
    sch.add_argument("--date", default="today", help="YYYY-MM-DD (default today)")
    sch.add_argument("--png", metavar="FILE", help="draw the day's fleet timeline (Gantt) to FILE")
    sch.add_argument("--json", action="store_true", help="print the day's missions as JSON on stdout")
    sch.set_defaults(func=_cmd_schedule)
