"""What ``patrol plan`` and ``patrol demo`` leave in their output folder: the plan JSON and its
pictures, written whole or not at all."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from mission.site.nodes import is_point
from mission.site.text import counted as _n


def write_plan_outputs(plan, out_dir: Path, start=None, times: dict | None = None, drawn: dict | None = None) -> list[Path]:
    """plan.json, plan.png, timeline.png and speed-<robot>.png in ``out_dir``. Everything is
    written to a temporary folder first and moved in at the end: a failure leaves nothing half
    written. ``start`` (a datetime): the timeline shows clock times from it. ``times``: filled
    with the wall seconds spent on "plan.json" and on "pictures" (drawn side by side on the
    worker processes, ``mission.views.pictures``, while plan.json is written: the seconds waited for
    them); ``drawn``: with the seconds each kind of picture took to draw ("plan.png",
    "timeline.png", "speed")."""
    import time

    from mission.views.pictures import start_drawing

    times = times if times is not None else {}
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".plan-", dir=out_dir))
    try:
        t = time.perf_counter()
        drawing = start_drawing(picture_jobs(plan, tmp, start))  # (on the workers while plan.json is written here)
        t1 = time.perf_counter()
        (tmp / "plan.json").write_text(plan.to_json(), encoding="utf-8")
        t2 = time.perf_counter()
        spent = drawing()
        times["plan.json"], times["pictures"] = t2 - t1, (t1 - t) + (time.perf_counter() - t2)
        if drawn is not None:
            for name, s in spent:
                kind = "speed" if name.startswith("speed-") else name
                drawn[kind] = drawn.get(kind, 0.0) + s
        written = []
        for f in sorted(tmp.iterdir()):
            target = out_dir / f.name
            f.replace(target)
            written.append(target)
        return written
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def picture_jobs(plan, folder: Path, start=None) -> list:
    """The pictures of a plan, as ``mission.views.pictures`` jobs: (file name, drawing function of
    ``mission.views.figures`` by name, arguments), plain values only (the map without the grids
    derived from it)."""
    from planner.grid import Grid

    grid = plan.site.grid
    grid = Grid(grid.occ, grid.resolution, grid.origin, grid.source)
    robots = []
    for rp in plan.robots:
        stops = [(st.id, st.x, st.y, plan.site.point(st.id).pose[2]) for st in rp.timed.stops if is_point(st.id)]
        robots.append((rp.robot.id, [seg.route for seg in rp.segments], stops, rp.robot.start))
    unserved = [(u.id, *plan.site.point(u.id).pose[:2]) for u in plan.limits.unserved]
    served = sum(len(r[2]) for r in robots)
    where = {(rp.robot.id, st.id): (st.x, st.y) for rp in plan.robots for st in rp.timed.stops}
    where.update({(rp.robot.id, rp.start.node_id): rp.start.pose[:2] for rp in plan.robots})  # (node 0 first: a wait there is at the start)
    waits = plan.fleet.waits if plan.fleet is not None else ()
    marks = [(*where[(w.robot, w.at)], f"{w.robot} waits {w.wait_s:.0f} s for {', '.join(w.for_robots)}") for w in waits if (w.robot, w.at) in where]
    title = f"{plan.mission_id}: {_n(served, 'stop')}, {_n(len(robots), 'robot')}" + (f", {len(unserved)} not served" if unserved else "")
    first = {w.robot: w.wait_s for w in waits if w.node == 0}
    jobs = [("plan.png", "draw_plan", (folder / "plan.png", grid, robots, title),
             {"unserved": unserved, "zones": tuple(plan.site.config.zones), "waits": marks}),
            ("timeline.png", "draw_timeline", (folder / "timeline.png", [(rp.robot.id, rp.timed.stops, first.get(rp.robot.id, 0.0)) for rp in plan.robots],
                                             f"{plan.mission_id}: timeline"),
             {"start": start, "holds": {(w.robot, w.at): f"hold for {', '.join(w.for_robots)}" for w in waits if w.node != 0}})]
    for rp in plan.robots:
        name = f"speed-{rp.robot.id}.png"
        jobs.append((name, "draw_speed_profile", (folder / name, rp.timed, plan.site.limits(rp.robot.id),
                                                f"{rp.robot.id}: speed profile, {rp.duration_s:.0f} s"), {}))
    return jobs


def stop_table(rp, fleet) -> list[str]:
    """A robot's plan as rows for people (``patrol plan``): its inspection stops numbered 1..n
    with ETA and departure; a hold of the precedence as a row of its own, unnumbered, saying
    where it is, whom it waits for and how long; the way back home last. ``fleet``: the plan's
    FleetReport (None with one robot)."""
    from mission.site.text import clock
    from mission.traffic.planning import kind_of, waits_at

    rows = []
    holds = waits_at(fleet, rp.robot.id)
    for w in (w for w in (fleet.waits if fleet is not None else ()) if w.robot == rp.robot.id and w.node == 0):
        rows.append(f"{'':>3}  {'hold at start':<16} {'':>8} {clock(w.wait_s):>8}  {w.text()}")  # before it leaves where it begins
    n = 0
    for st in rp.timed.stops:
        kind = kind_of(st.id, holds)
        w = holds.get(st.id)
        why = f"  {w.text()}" if w is not None else ""
        if kind == "inspect":
            n += 1
            rows.append(f"{n:>3}  {st.id:<16} {clock(st.eta_s):>8} {clock(st.depart_s):>8}{why}")
        elif kind in ("hold", "via"):  # (a hold where the plan has it wait; else it only passes there)
            rows.append(f"{'':>3}  {kind:<16} {clock(st.eta_s):>8} {clock(st.depart_s):>8}{why}  at ({st.x:.1f}, {st.y:.1f}) m")
        else:
            rows.append(f"{'':>3}  {kind + ' ' + st.id:<16} {clock(st.eta_s):>8} {clock(st.depart_s):>8}{why}")
    return rows
