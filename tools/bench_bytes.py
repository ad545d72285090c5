#!/usr/bin/env python3
"""The bytes on the robot link (issue 38, item 2): per robot and per topic, scaled to a
patrol-hour at the real time factor.

A generated site (300 m x 200 m, 200 points, 3 robots: ``tools/gen_site.py``, as
``tools/bench_replan.py`` uses) is patrolled once, whole: the mission service and one simulated
robot per robot (``mission.sim.robot.RobotNode``, at ``--speed``), each on its own Zenoh session
over loopback (``transport.loopback.Bus``), and this tool's own session subscribed to
``patrol/**``: every sample's payload is counted, by robot (the robot of its key) and topic.

Scaling to a patrol-hour at the real time factor (1x). What a robot sends at a rate of its own
time, and everything sent on events (orders, trajectories, order updates, states on events,
connection, factsheet, instant actions), comes as often per patrol whatever the time factor: its
bytes over the patrol are scaled by 3600 / the patrol's duration in robot seconds (the wall
duration times the factor). What is sent at a rate of wall time does not: before this change
the robots' states came at ``--state-hz`` of wall time, so at the real factor there would be
``state-hz x 3600`` of them an hour, each of the mean size measured (the states are sampled
evenly over the patrol). The simulated robot looks at itself at most ``--state-hz`` times a
wall second (``RobotNode.rate_hz``): above ``visualization_hz x speed`` that caps its
visualization messages, which are then scaled as a wall-time stream at the site's rate (the
count seen is printed beside it).

    python tools/bench_bytes.py [--speed 60] [--points 200] [--robots 3] [--json]
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

from bench_common import given_site, patrol_site_args
from mission.service import MissionService
from mission.service.client import request_mission
from mission.sim.robot import RobotNode, limits_of, simulated
from mission.site.loading import load_site
from transport.keys import parse_robot_key
from transport.loopback import Bus

HOUR_S = 3600.0


def say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)


class Tally:
    """Bytes and samples per (robot, topic) of everything on ``patrol/**`` from the dispatch on
    (the first order or trajectory: what idle robots send while the patrol is planned would be
    counted ``speed`` times over)."""

    def __init__(self):
        self.bytes, self.count, self.lock = Counter(), Counter(), threading.Lock()
        self.started = False
        self.updates: dict = {}  # (robot, "order" | "trajectory") -> the orderUpdateId of each sample, in turn

    def on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        parsed = parse_robot_key(key)
        robot, topic = (parsed[1], parsed[2]) if parsed is not None else ("(service)", key.split("/", 2)[-1])
        data = sample.payload.to_bytes()
        n = len(data)
        if not n:  # (a DELETE: the cache of a robot's order and trajectory cleared at its end, no message)
            return
        update = json.loads(data).get("orderUpdateId") if topic in ("order", "trajectory") and data else None
        with self.lock:
            self.started = self.started or topic in ("order", "trajectory")
            if not self.started:
                return
            self.bytes[(robot, topic)] += n
            self.count[(robot, topic)] += 1
            if update is not None:
                self.updates.setdefault((robot, topic), []).append(update)


def event_driven_states() -> bool:
    """Does this code's simulated robot send states on events (and heartbeats), not at a steady rate?"""
    return "heartbeat_s" in inspect.signature(RobotNode.__init__).parameters


def run(site, speed: float, state_hz: float, records: Path, timeout_s: float) -> dict:
    bus = Bus()
    tally = Tally()
    watch = bus.open()
    sub = watch.declare_subscriber("patrol/**", tally.on_sample)
    service = MissionService(site, bus.service_session, records_dir=records, resume=False)
    link = getattr(site.config, "link", None)
    extra = {"heartbeat_s": link.state_heartbeat_s, "visualization_hz": link.visualization_hz} if event_driven_states() else {}
    nodes = [RobotNode(bus.open(), simulated(site, r.id, speed=speed), rate_hz=state_hz, limits=limits_of(r), **extra)
             for r in site.config.robots]
    try:
        time.sleep(1.0)
        t0 = time.monotonic()
        reply = request_mission(bus.open(), site.config.site, {"points": "all", "robots": "all"}, timeout=600)
        planned = time.monotonic() - t0
        mission = reply["mission_id"]
        say(f"mission {mission} dispatched after {planned:.1f} s of planning; following it")
        finished = service.wait_finished(mission, timeout_s)
        if not finished:  # (the rates over the part driven: what scales with the patrol is scaled by its time so far)
            say(f"the patrol did not finish within {timeout_s:.0f} s: measured over the part driven")
        wall_s = time.monotonic() - t0 - planned
        time.sleep(1.0)  # the last messages arrive
        plan_s = max(r["duration_s"] for r in reply["robots"])
    finally:
        for node in nodes:
            node.close()
        service.close(wait_s=1.0)
        sub.undeclare()
        bus.close()
    return {"mission": mission, "finished": finished, "wall_s": wall_s, "patrol_s": wall_s * speed, "plan_s": plan_s, "bytes": dict(tally.bytes),
            "count": dict(tally.count), "updates": dict(tally.updates), "link": extra}


def per_hour(res: dict, robots: list[str], speed: float, state_hz: float) -> dict:
    """Robot -> topic -> (samples, bytes over the patrol, bytes per patrol-hour at 1x)."""
    event_states = event_driven_states()
    vis_hz = res["link"].get("visualization_hz", 0.0)
    out: dict = {}
    for (robot, topic), b in sorted(res["bytes"].items()):
        if robot not in robots:
            continue
        n = res["count"][(robot, topic)]
        if topic == "state" and not event_states:  # a steady rate of wall time: state_hz an hour's second at 1x
            hourly = b / n * state_hz * HOUR_S
        elif topic == "visualization" and vis_hz * speed > state_hz:  # capped by the robot's wall rate: its site rate at 1x
            hourly = b / n * vis_hz * HOUR_S
        else:  # per patrol, whatever the factor
            hourly = b * HOUR_S / res["patrol_s"]
        out.setdefault(robot, {})[topic] = (n, b, hourly)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    patrol_site_args(ap)
    ap.add_argument("--speed", type=float, default=60.0, help="the simulated robots' time factor")
    ap.add_argument("--state-hz", type=float, default=10.0, help="RobotNode.rate_hz: how often a robot looks at itself, per wall second")
    ap.add_argument("--timeout", type=float, default=1200.0, help="wall seconds the patrol may take (then the part driven is measured)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-bytes-") as tmp:
        path = given_site(args, tmp, say)
        site = load_site(path)
        res = run(site, args.speed, args.state_hz, Path(tmp) / "missions", args.timeout)
    robots = [r.id for r in site.config.robots]
    table = per_hour(res, robots, args.speed, args.state_hz)
    topics = sorted({t for per in table.values() for t in per})
    print(f"# bench_bytes — {time.strftime('%Y-%m-%d')}\n")
    took = "took" if res["finished"] else "had not finished after"
    print(f"{len(robots)} robots, {len(site.config.inspection)} points, at {args.speed:g}x: the patrol {took} {res['wall_s']:.0f} s of wall "
          f"time ({res['patrol_s'] / 60:.1f} min at 1x; planned {res['plan_s'] / 60:.1f} min); states "
          + ("on events and heartbeats" if event_driven_states() else f"at {args.state_hz:g} Hz of wall time")
          + (f", link {res['link']}" if res["link"] else "") + "\n")
    print("| robot | " + " | ".join(topics) + " | total MB per patrol-hour |")
    print("|---|" + "---|" * (len(topics) + 1))
    for robot in robots:
        per = table.get(robot, {})
        cells = [f"{per[t][0]} msgs, {per[t][1] / 1e6:.2f} MB, **{per[t][2] / 1e6:.2f} MB/h**" if t in per else "—" for t in topics]
        print(f"| {robot} | " + " | ".join(cells) + f" | **{sum(v[2] for v in per.values()) / 1e6:.2f}** |")
    if args.json:
        print(json.dumps({"speed": args.speed, "finished": res["finished"], "wall_s": res["wall_s"], "patrol_s": res["patrol_s"], "link": res["link"],
                          "per_robot": {r: {t: {"messages": v[0], "bytes": v[1], "bytes_per_hour": v[2]} for t, v in per.items()}
                                        for r, per in table.items()},
                          "trajectories": {r: u for (r, t), u in res["updates"].items() if t == "trajectory"}}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
