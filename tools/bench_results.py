#!/usr/bin/env python3
"""How fast an alarm goes out: from the robot's reading to the alarm on ``patrol/{site}/alarms``.

The demo site's patrol (configs/sites/demo), its robots simulated on real Zenoh sessions over
loopback, reading what ``--readings`` tells them (default: the demo's readings.yaml, where the
bushings of T3 read hot) and plausible values elsewhere, with some points made to read hot, low
or unread so that several alarms go out. A subscriber on the site's alarms key notes when each
arrives; the latency is that time minus the reading's own time (the timestamp of the robot's
state that carried the inspect action's result, which is where the service takes it from).
Robot and subscriber share this machine's clock.

    python tools/bench_results.py [--runs 3] [--speed 20]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from mission.service.client import request_mission
from mission.site.loading import load_site
from mission.sim.readings import load_readings
from mission.sim.robot import RobotNode, limits_of, simulated
from mission.service import MissionService
from transport.keys import alarms_key
from transport.loopback import Bus


def one_run(site, told: dict, speed: float, records: Path) -> tuple[list[float], float]:
    """The latencies (s) of the alarms of one patrol, and its wall time."""
    bus = Bus()
    heard: list = []
    sub = bus.open().declare_subscriber(alarms_key(site.config.site), lambda s: heard.append((time.time(), json.loads(s.payload.to_bytes()))))
    service = MissionService(site, bus.service_session, records_dir=records)
    robots = [RobotNode(bus.open(), simulated(site, r.id, told, "2026-12-17", speed=speed), rate_hz=20, limits=limits_of(r))
              for r in site.config.robots]
    try:
        deadline = time.monotonic() + 20
        while not all(service.core.progress[r.id].alive for r in site.config.robots):
            if time.monotonic() > deadline:
                raise SystemExit("the robots did not come online")
            time.sleep(0.05)
        t0 = time.monotonic()
        reply = request_mission(bus.open(), site.config.site, {})
        if not service.wait_finished(reply["mission_id"], 300):
            raise SystemExit("the patrol did not finish")
        wall = time.monotonic() - t0
        time.sleep(0.5)
        return [t - datetime.fromisoformat(a["at"]).timestamp() for t, a in heard if a["mission_id"] == reply["mission_id"]], wall
    finally:
        sub.undeclare()
        for r in robots:
            r.close()
        service.close()
        bus.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default=str(ROOT / "configs/sites/demo/site.yaml"))
    ap.add_argument("--readings", default="", help="what the robots read (default: readings.yaml beside the site, and more alarms)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--speed", type=float, default=20.0, help="the robots' time factor")
    args = ap.parse_args()
    site = load_site(Path(args.site))
    told = load_readings(Path(args.readings)) if args.readings else {}
    if not args.readings:
        beside = Path(args.site).parent / "readings.yaml"
        told = load_readings(beside) if beside.is_file() else {}
        # more alarms: every third measured point over (or under) its alarm limit, or unread
        for k, p in enumerate(q for q in site.config.inspection if q.measure is not None and q.id not in told):
            m = p.measure
            if k % 3:
                continue
            if m.alarm is not None:
                told[p.id] = m.alarm + 5.0
            elif m.alarm_below is not None:
                told[p.id] = m.alarm_below - 1.0
            elif m.expect:
                told[p.id] = "open" if m.expect == "closed" else "closed"
    lat: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for run in range(args.runs):
            got, wall = one_run(site, told, args.speed, Path(tmp) / f"run-{run}")
            lat += got
            print(f"run {run + 1}/{args.runs}: {len(got)} alarms, patrol {wall:.1f} s wall", file=sys.stderr)
    if not lat:
        raise SystemExit("no alarm was heard")
    lat.sort()
    print(f"alarms heard: {len(lat)} over {args.runs} patrols of {site.config.site} at {args.speed:g}x")
    print(f"latency from the reading to the alarm: median {statistics.median(lat) * 1000:.0f} ms, "
          f"p90 {lat[int(0.9 * (len(lat) - 1))] * 1000:.0f} ms, max {lat[-1] * 1000:.0f} ms (target < 1000 ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
