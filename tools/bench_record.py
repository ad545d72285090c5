#!/usr/bin/env python3
"""Recording cost: time per recorded message, file size per robot-hour of 10 Hz states, and
the time to audit a file.

A real record of the demo site's plan (MissionLog, as the service writes it) receives one
robot-hour of simulated states per robot: 36 000 states from RobotSim following its planned
trajectory (looped), each recorded as the service does (the State plus a foxglove.PoseInFrame).
The time per message is set against encoding the same State alone (the work the service does
anyway), side by side in this run.

    python tools/bench_record.py [--robots 2] [--hours 1.0]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from mission.audit import audit
from mission.vda import build_order
from mission.plan import plan_mission
from mission.mission_log import MissionLog
from mission.robot import RobotSim
from transport.messages import encode, timestamp
from transport.zenoh import robot_key


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=2)
    ap.add_argument("--hours", type=float, default=1.0)
    args = ap.parse_args(argv)
    plan = plan_mission(ROOT / "configs" / "sites" / "demo" / "site.yaml")
    robots = plan.robots[: args.robots]
    n = int(args.hours * 3600 * 10)
    with tempfile.TemporaryDirectory() as tmp:
        t_ns = [1_700_000_000_000_000_000]

        def clock() -> int:
            return t_ns[0]

        mlog = MissionLog(tmp, plan, clock=clock)
        sims = []
        for rp in robots:
            order, traj = build_order(rp, plan.mission_id, 0, 1, timestamp(0), plan.site.config.site)
            sim = RobotSim(rp.robot.id, rp.robot.manufacturer, rp.robot.start, plan.site.config.site)
            sim.accept_order(order, 0.0)
            sim.accept_trajectory(traj, 0.0)
            sims.append((sim, robot_key(rp.robot.manufacturer, rp.robot.id, "state"), traj.t[-1]))
        states = []
        for k in range(n):
            for sim, key, period in sims:
                states.append((key, sim.state((k * 0.1) % period, timestamp(k * 0.1))))
        t0 = time.perf_counter()
        for _key, st in states:
            encode(st)
        encode_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i, (key, st) in enumerate(states):
            t_ns[0] += 100_000_000 // len(sims)
            mlog.received(key, st)
        record_s = time.perf_counter() - t0
        mlog.close()
        if mlog.failed:
            raise SystemExit(f"recording failed: {mlog.failed}")
        path = mlog.recorder.path
        size = path.stat().st_size
        t0 = time.perf_counter()
        report = audit(path)
        audit_s = time.perf_counter() - t0
    m = len(states)
    print(f"# bench_record — {time.strftime('%Y-%m-%d')}\n")
    print(f"{len(sims)} robots x {args.hours:g} h of 10 Hz states = {m} states, each recorded with its foxglove pose\n")
    print("| measure | value |")
    print("|---|---|")
    print(f"| encode one State (baseline) | {encode_s / m * 1e6:.1f} µs |")
    print(f"| record one state (State + PoseInFrame, chain hash, zstd) | {record_s / m * 1e6:.1f} µs ({record_s / encode_s:.1f}x the encode) |")
    print(f"| file size | {size / 1e6:.1f} MB, {size / 1e6 / (len(sims) * args.hours):.1f} MB per robot-hour |")
    print(f"| audit (CRCs, digest, re-plan, stops, deviations) | {audit_s:.1f} s, {'passed' if report.ok else 'FAILED'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
