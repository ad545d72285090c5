#!/usr/bin/env python3
"""Record sizes of a real patrol, and what a year of them takes with ``records.keep_days``.

The 200-point, 3-robot site (``tools/gen_site.py --width-m 300 --height-m 200 --points 200
--robots 3``, 0.1 m), the mission service and one simulated robot per robot
(``mission.sim.robot.RobotNode`` at the site file's link rates: states on events and a heartbeat,
positions on ``visualization``) on a real Zenoh bus on
loopback; one full patrol (every point, every robot) at each time factor of ``--speeds``, one
after the other, each in a fresh records folder. For each: the record's bytes on disk, what its
messages weigh before compression by kind, how many of the robots' reports it kept
(``mission.audit.sampling``), the state file after the patrol, and the audit. Then a year of
one such patrol a day at ``--keep-days``: the records on disk at once are the last keep_days
days' (the largest measured record each), the state file bounded by its compaction.

    python tools/bench_retention.py [--speeds 60,15] [--keep-days 90] [--points 200] [--robots 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from bench_common import generated_site
from mission.audit.check import audit
from mission.retention.pruning import prune
from mission.service import MissionService
from mission.service.client import request_mission
from mission.sim.robot import RobotNode, limits_of, simulated
from mission.site.loading import load_site
from mission.site.models import RecordsConfig
from transport.keys import parse_robot_key
from transport.loopback import Bus
from transport.record import read


def kind_of(topic: str) -> str:
    parsed = parse_robot_key(topic)
    if parsed is not None:
        return parsed[2]
    return topic if topic.startswith("patrol/") else "foxglove (" + topic.split("/")[1] + ")"


def without_repeats(path: Path, out: Path) -> int:
    """A copy of the record with only the first trajectory sent to each robot: the link's diet
    (issue 38, item 2, another change) sends one per order and again only on a re-plan, and
    this patrol has none (no blockage, no robot lost; an update of the precedence releases base
    and changes no route); the orders are kept as sent. The size the record would have; zstd
    chunks of 256 kB as the service's recorder writes them."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    last: dict = {}
    with open(path, "rb") as f, open(out, "wb") as g:
        reader = make_reader(f)
        w = Writer(g, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        w.start()
        ids, sids = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            parsed = parse_robot_key(channel.topic)
            if parsed is not None and parsed[2] == "trajectory":
                if parsed[1] in last:
                    continue
                last[parsed[1]] = True
            if schema.id not in sids:
                sids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in ids:
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sids[schema.id])
            w.add_message(ids[channel.id], log_time=msg.log_time, data=msg.data, publish_time=msg.publish_time)
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        w.finish()
    return out.stat().st_size


def one_patrol(site, speed: float, records: Path, timeout_s: float) -> dict:
    """One patrol at ``speed``: the service and the robots on a fresh bus; its record measured
    (also when it did not finish within ``timeout_s``: the record then ends with the service)."""
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records, resume=False)
    nodes = [RobotNode(bus.open(), simulated(site, r.id, speed=speed), rate_hz=10.0, limits=limits_of(r)) for r in site.config.robots]
    try:
        time.sleep(1.0)
        t0 = time.monotonic()
        reply = request_mission(bus.open(), site.config.site, {"points": "all", "robots": "all"}, timeout=600)
        finished = service.wait_finished(reply["mission_id"], timeout_s)
        wall = time.monotonic() - t0
    finally:
        for node in nodes:
            node.close()
        service.close(wait_s=2.0)
        bus.close()
    (path,) = records.rglob("*.mcap")
    contents = read(path)
    by_kind: Counter = Counter()
    for topic, _s, _t, data in contents.messages:
        by_kind[kind_of(topic)] += len(data)
    t1 = time.perf_counter()
    report = audit(path)
    audit_s = time.perf_counter() - t1
    projected = without_repeats(path, records / "projected.mcap.tmp")
    return {"speed": speed, "wall_s": wall, "finished": finished, "bytes": path.stat().st_size, "raw": sum(by_kind.values()), "by_kind": by_kind,
            "messages": len(contents.messages), "sampling": contents.metadata.get("sampling", {}), "audit_ok": report.ok,
            "audit_s": audit_s, "projected": projected, "state_bytes": (records / "state.sqlite").stat().st_size,
            "robot_s": max((s.planned_eta_s for r in report.robots for s in r.stops), default=0.0)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="60,15", help="time factors, one patrol each (default 60,15)")
    ap.add_argument("--keep-days", type=int, default=90)
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=1800.0, help="wall seconds a patrol may take before it is measured as it stands")
    args = ap.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        ns = argparse.Namespace(width_m=300.0, height_m=200.0, resolution=0.1, points=args.points, robots=args.robots, clutter=0.0, speeds="")
        site = load_site(generated_site(Path(tmp) / "site", ns))
        for k, speed in enumerate(float(s) for s in args.speeds.split(",")):
            records = Path(tmp) / f"records-{k}"
            runs.append(one_patrol(site, speed, records, args.timeout))
            r = runs[-1]
            print(f"{speed:g}x: {r['bytes'] / 1e6:.2f} MB in {r['wall_s']:.0f} s, audit {'passed' if r['audit_ok'] else 'FAILED'}", file=sys.stderr)
            # the state compacted as the service does once a day (nothing old enough here: the VACUUM is what is measured)
            from mission.service.store import StateStore

            state = StateStore(records / "state.sqlite")
            r["state_compacted"] = prune(records, RecordsConfig(keep_days=args.keep_days), state, active=frozenset()).state["bytes_after"]
            state.close()
    print_report(runs, args)
    return 0


def print_report(runs: list, args) -> None:
    print(f"# bench_retention — {time.strftime('%Y-%m-%d')}\n")
    print(f"{args.points} points, {args.robots} robots, 300 m x 200 m at 0.1 m; robots report at the site's link rates (states on events and a heartbeat)\n")
    print("| time factor | wall time | patrol (robot time) | record on disk | with one trajectory per robot | "
          "messages before compression | reports kept | audit |")
    print("|---|---|---|---|---|---|---|---|")
    for r in runs:
        kept = "; ".join(f"{k.removeprefix('robot:')}: {v.removeprefix('kept ')}" for k, v in sorted(r["sampling"].items()) if k.startswith("robot:"))
        print(f"| {r['speed']:g}x | {r['wall_s']:.0f} s{'' if r['finished'] else ' (NOT finished)'} | {r['robot_s'] / 60:.0f} min | {r['bytes'] / 1e6:.2f} MB | {r['projected'] / 1e6:.2f} MB | {r['raw'] / 1e6:.1f} MB "
              f"({r['messages']} messages) | {kept} | {'passed' if r['audit_ok'] else 'FAILED'} in {r['audit_s']:.1f} s |")
    kinds = sorted({k for r in runs for k in r["by_kind"]}, key=lambda k: -max(r["by_kind"][k] for r in runs))
    print("\nMessages before compression, by kind (MB):\n")
    print("| kind | " + " | ".join(f"{r['speed']:g}x" for r in runs) + " |")
    print("|---|" + "---|" * len(runs))
    for k in kinds:
        print(f"| {k} | " + " | ".join(f"{r['by_kind'][k] / 1e6:.2f}" for r in runs) + " |")
    state = max(r["state_compacted"] for r in runs)
    for what, key in (("as recorded", "bytes"), ("with one trajectory per robot", "projected")):
        worst = max(r[key] for r in runs)
        year = args.keep_days * worst + args.keep_days * state
        print(f"\nA year of one patrol a day with keep_days {args.keep_days}, {what}: at most {args.keep_days} records on disk at once "
              f"(the largest measured, {worst / 1e6:.2f} MB, each) = {args.keep_days * worst / 1e9:.2f} GB, and the state file "
              f"(bounded by its compaction to about keep_days patrols' rows: under {args.keep_days} x {state / 1e6:.2f} MB) = "
              f"{year / 1e9:.2f} GB in all: {'within' if year < 5e9 else 'OVER'} 5 GB.")


if __name__ == "__main__":
    sys.exit(main())
