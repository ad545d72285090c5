"""What a site's service tells its console, pure: the site as drawn (its points, zones, robots
and the map's place), what moves (the routes of the running missions, sent when they change, each robot's next node and
what it waits for, the blockages, each point's last grade), a point's history and the findings.
Built from the service's values (its site, its core, its state's rows) under its lock."""

from __future__ import annotations

from mission.results.grading import finding_doc
from mission.site.nodes import is_via_node
from mission.sites.status import robot_row

MAX_LINE_POINTS = 1500  # a route's line is thinned to about this many points
MAX_FINDINGS = 500  # the findings a console is sent, newest first


def _limits(p) -> dict:
    m = p.measure
    if m is None:
        return {}
    return {k: v for k, v in {"kind": m.kind, "unit": m.unit, "warn": m.warn, "alarm": m.alarm, "warn_below": m.warn_below,
                              "alarm_below": m.alarm_below, "expect": m.expect}.items() if v is not None}


def site_doc(site, where: dict) -> dict:
    """The site as the console draws it; ``where``: the map picture's place (``picture.map_picture``)."""
    cfg = site.config
    return {"site": cfg.site, "timezone": site.zone_name, "map": where,
            "points": [{"id": p.id, "name": p.name, "x": p.pose[0], "y": p.pose[1], "measure": _limits(p)} for p in cfg.inspection],
            "zones": [{"id": z.id, "kind": z.kind, "polygon": [list(v) for v in z.polygon], "max_speed": z.max_speed} for z in cfg.zones],
            "robots": [{"id": r.id, "manufacturer": r.manufacturer, "radius": r.radius} for r in cfg.robots]}


def route_doc(rp, mission_id: str) -> dict:
    traj = rp.timed.trajectory
    step = max(1, len(traj.x) // MAX_LINE_POINTS)
    xs, ys = traj.x[::step].tolist(), traj.y[::step].tolist()
    if len(traj.x) and (len(traj.x) - 1) % step:  # (the route's end is kept)
        xs.append(float(traj.x[-1]))
        ys.append(float(traj.y[-1]))
    return {"robot": rp.robot.id, "mission_id": mission_id, "line": [[round(x, 2), round(y, 2)] for x, y in zip(xs, ys)],
            "stops": [{"id": st.id, "x": round(st.x, 2), "y": round(st.y, 2), "eta_s": round(st.eta_s, 1)}
                      for st in rp.timed.stops if not is_via_node(st.id)]}


def _next_node(prog) -> str:
    done = {n.seq for n in prog.reached}
    return next((n.id for n in sorted(prog.stops, key=lambda n: n.seq) if n.seq not in done and not is_via_node(n.id)), "")


def _waits_for(core, prog) -> str:
    if prog.held is None:
        return ""
    from mission.traffic.release import held_text

    pre = core.passage.missions.get(prog.mission)
    return held_text(pre, prog.held[2]) if pre is not None else "the precedence"


def _running(core):
    """(mission id, robot plan) of each robot out on a running mission."""
    for mid, plan in sorted(core.plans.items()):
        if mid not in core.ended:
            for rp in plan.robots:
                prog = core.progress[rp.robot.id]
                if prog.mission == mid and not prog.finished:
                    yield mid, rp


def routes_key(core) -> list:
    """What the routes are drawn from: (mission, robot, orderUpdateId) of each robot out; it
    changes with every route update, and only then."""
    return [[mid, rp.robot.id, core.progress[rp.robot.id].update_id] for mid, rp in _running(core)]


def routes_doc(core) -> dict:
    """The running missions' routes, with their ``routes_key`` (a few hundred kB on a large
    site: asked again only when the key changed)."""
    return {"key": routes_key(core), "routes": [route_doc(rp, mid) for mid, rp in _running(core)]}


def live_doc(core, blockages, grades: dict) -> dict:
    """What moves, but the routes (``routes_doc``; their ``routes_key`` is here): the robots
    (with ``next`` and ``waits_for``), the active blockages ({"id", "polygon", "reason"}) and
    ``grades``: point -> its last status."""
    robots = []
    for rid in sorted(core.progress):
        prog = core.progress[rid]
        row = robot_row(rid, prog, core.plans)
        st = prog.last_state
        pos = st.agvPosition if st is not None else None
        running = bool(row["mission_id"])
        robots.append(row | {"theta": round(pos.theta, 3) if pos is not None else None, "paused_by_operator": core.operator.is_paused(rid),
                             "next": _next_node(prog) if running else "", "waits_for": _waits_for(core, prog) if running else ""})
    return {"routes_key": routes_key(core), "robots": robots, "blockages": list(blockages), "grades": grades}


def findings_doc(findings: list[dict]) -> dict:
    """Every finding, open or answered, newest first (``MAX_FINDINGS`` at most)."""
    rows = sorted(findings, key=lambda f: (f["at"], f["id"]), reverse=True)[:MAX_FINDINGS]
    return {"findings": [finding_doc(f) for f in rows]}
