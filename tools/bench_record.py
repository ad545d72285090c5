#!/usr/bin/env python3
"""Recording cost: time per recorded state, with and without the live view, file size per
robot-hour of 10 Hz states, and the time to audit a file.

A real record of the demo site's plan (MissionLog, as the service writes it) receives one
robot-hour of simulated states per robot: 36 000 states from RobotSim following its planned
trajectory (looped), each recorded as the service does (the State's bytes as received, the
pose as foxglove.PoseInFrame and the map -> robot frame, through the Foxglove SDK), and then
also published to a live view (``mission.views.live.LiveView`` on a real WebSocket server with a
client subscribed to every channel). Side by side in this run, the baseline: how the records
were written before the SDK (the State encoded again, a JSON foxglove.PoseInFrame, the hash
chain, the mcap library's writer with zstd chunks).

    python tools/bench_record.py [--robots 2] [--hours 1.0]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from mission.audit.check import audit
from mission.vda.orders import build_order
from mission.planning.plan import plan_mission
from mission.audit.log import MissionLog
from mission.sim.robot import simulated
from transport.messages import encode, timestamp
from transport.zenoh import robot_key


class BeforeTheSdk:
    """How the records were written before the SDK (the baseline): the State encoded again by
    pydantic, a JSON foxglove.PoseInFrame, the SHA-256 chain over both, the mcap library's
    writer (zstd chunks of 256 kB, data CRCs)."""

    def __init__(self, path: Path, clock):
        import hashlib

        from mcap.writer import CompressionType, Writer

        self.clock, self.f = clock, open(path, "wb")
        self.w = Writer(self.f, chunk_size=256 * 1024, compression=CompressionType.ZSTD, enable_data_crcs=True)
        self.w.start(profile="", library="baseline")
        self.sid = self.w.register_schema("patrol.State", "jsonschema", b"{}")
        self.pid = self.w.register_schema("foxglove.PoseInFrame", "jsonschema", b"{}")
        self.channels, self.h, self.seq = {}, hashlib.sha256(), 0

    def received(self, key, st, _data) -> None:
        import json

        from transport.record import _chain

        t = self.clock()
        if key not in self.channels:
            self.channels[key] = (self.w.register_channel(key, "json", self.sid),
                                  self.w.register_channel(f"/robots/{st.serialNumber}/pose", "json", self.pid))
        data = st.model_dump_json(exclude_none=True).encode("utf-8")
        p = st.agvPosition
        pose = json.dumps({"timestamp": {"sec": t // 10**9, "nsec": t % 10**9}, "frame_id": "map",
                           "pose": {"position": {"x": p.x, "y": p.y, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}).encode()
        for cid, topic, body in ((self.channels[key][0], key, data), (self.channels[key][1], f"/robots/{st.serialNumber}/pose", pose)):
            self.w.add_message(cid, log_time=t, data=body, publish_time=t, sequence=self.seq)
            _chain(self.h, topic, t, body)
            self.seq += 1

    def close(self) -> None:
        self.w.finish()
        self.f.close()


CLIENT = r"""
import json, sys
from websockets.sync.client import connect
frames, subscribed = 0, set()
with connect(sys.argv[1], subprotocols=["foxglove.sdk.v1"], max_size=None, proxy=None) as ws:
    while True:
        try:
            raw = ws.recv()
        except Exception:  # the server stopped: the bench is over
            break
        if isinstance(raw, str):
            msg = json.loads(raw)
            if msg["op"] == "advertise":
                new = [c["id"] for c in msg["channels"] if c["id"] not in subscribed]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c, "channelId": c} for c in new]}))
                subscribed.update(new)
                print("subscribed", flush=True)
        else:
            frames += 1
print(frames, flush=True)
"""


class Watched:
    """A live view (``mission.views.live.LiveView`` on a real server) with one WebSocket client
    subscribed to every channel, in a process of its own (so that its work is not counted
    here); ``frames`` is what it received."""

    def __init__(self, site, plan, clock, first):
        import subprocess

        from mission.views.live import LiveView
        from transport.live import LiveServer

        self.server = LiveServer("127.0.0.1", 0)
        self.view = LiveView(site, self.server, clock=lambda: clock() / 1e9)
        self.view.plan_written(plan)
        for key, st, data in first:  # every robot's state, pose and progress channels exist
            self.view.received(key, st, data)
        self.client = subprocess.Popen([sys.executable, "-c", CLIENT, self.server.url], stdout=subprocess.PIPE, text=True)
        self.client.stdout.readline()
        time.sleep(1.0)  # every channel subscribed
        self.frames = 0

    def received(self, key, st, data) -> None:
        self.view.received(key, st, data)

    def close(self) -> None:
        time.sleep(1.0)  # the last frames reach it
        self.view.close()  # ... and it stops with the server
        out, _ = self.client.communicate(timeout=60)
        self.frames = int(out.split()[-1])


BATCH = 200  # states fed to the live view between pauses that let the client read what was sent
ROUNDS = 10  # the states are fed in this many rounds, the three ways in turn: the machine's noise hits all three alike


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
            sim = simulated(plan.site, rp.robot.id)
            sim.accept_order(order, 0.0)
            sim.accept_trajectory(traj, 0.0)
            sims.append((sim, robot_key(rp.robot.manufacturer, rp.robot.id, "state"), traj.t[-1]))
        states = []
        for k in range(n):
            for sim, key, period in sims:
                st = sim.state((k * 0.1) % period, timestamp(k * 0.1))
                states.append((key, st, encode(st)))
        baseline = BeforeTheSdk(Path(tmp) / "baseline.mcap", clock)
        watched = Watched(plan.site, plan, clock, states[:len(sims)])

        def recorded(key, st, data):
            t_ns[0] += 100_000_000 // len(sims)
            mlog.received(key, st, data)

        per = {"baseline": [], "record": [], "live": []}
        size = -(-len(states) // ROUNDS)
        for k in range(ROUNDS):
            chunk = states[k * size:(k + 1) * size]
            for name, feed in (("baseline", baseline.received), ("record", recorded), ("live", watched.received))[:: 1 if k % 2 else -1]:
                spent = 0.0
                for j in range(0, len(chunk), BATCH):  # the client keeps up (a slow one is dropped by the server)
                    t0 = time.perf_counter()
                    for key, st, data in chunk[j:j + BATCH]:
                        feed(key, st, data)
                    spent += time.perf_counter() - t0
                    if name == "live":
                        time.sleep(0.05)
                per[name].append(spent / max(1, len(chunk)))
        baseline.close()
        watched.close()
        frames = watched.frames
        mlog.close()
        if mlog.failed:
            raise SystemExit(f"recording failed: {mlog.failed}")
        path = mlog.recorder.path
        size = path.stat().st_size
        t0 = time.perf_counter()
        report = audit(path)
        audit_s = time.perf_counter() - t0
    m = len(states)
    med = {k: statistics.median(v) * 1e6 for k, v in per.items()}
    ratio = statistics.median([(r + v) / b for b, r, v in zip(per["baseline"], per["record"], per["live"])])
    print(f"# bench_record — {time.strftime('%Y-%m-%d')}\n")
    print(f"{len(sims)} robots x {args.hours:g} h of 10 Hz states = {m} states, each recorded with its foxglove pose\n")
    print("| measure | value |")
    print("|---|---|")
    print(f"| record one state as before the SDK (baseline: State re-encoded, JSON pose, mcap writer) | {med['baseline']:.1f} µs |")
    print(f"| record one state (State bytes, PoseInFrame + frame via the SDK, chain hash, zstd) | {med['record']:.1f} µs "
          f"({med['record'] / med['baseline']:.2f}x the baseline) |")
    print(f"| publish it live (one client subscribed to every channel, {frames} frames received) | {med['live']:.1f} µs |")
    print(f"| record + publish live, against the baseline (median of {ROUNDS} rounds) | {ratio:.2f}x |")
    print(f"| file size | {size / 1e6:.1f} MB, {size / 1e6 / (len(sims) * args.hours):.1f} MB per robot-hour |")
    print(f"| audit (CRCs, digest, re-plan, stops, deviations) | {audit_s:.1f} s, {'passed' if report.ok else 'FAILED'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
