#!/usr/bin/env python3
"""Zenoh link benchmark on loopback: order latency and many robots' states.

1. Latency from ``put`` of an order (cached, reliable, congestion control BLOCK) on the service's
   session to its receipt and validation (decode) on a robot's session, both in this process,
   for orders of 50 and 500 nodes: p50 and p99 over --orders messages each.
2. --robots simulated robots (RobotNode, idle, a heartbeat at every look) in one process, each
   on its own session, publishing state at 10 Hz for --seconds; a subscriber counts what arrives per robot against
   what each published (headerIds): lost = published - received.

    python tools/bench_link.py [--orders 300] [--robots 20] [--seconds 20]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from mission.sim.motion import RobotSim

from mission.sim.robot import RobotNode
from transport.messages import Edge, Node, NodePosition, Order, decode, encode, timestamp
from transport.loopback import free_endpoint
from transport.zenoh import PREFIX, LinkOptions, cached_publisher, late_joiner_subscriber, open_session, robot_key


def synthetic_order(n_nodes: int, k: int) -> Order:
    nodes = tuple(Node(nodeId=f"n{i}", sequenceId=2 * i, released=True, nodePosition=NodePosition(x=float(i), y=0.0, mapId="m"))
                  for i in range(n_nodes))
    edges = tuple(Edge(edgeId=f"e{i}", sequenceId=2 * i + 1, released=True, startNodeId=f"n{i}", endNodeId=f"n{i + 1}", maxSpeed=1.2)
                  for i in range(n_nodes - 1))
    return Order(headerId=k, timestamp=timestamp(time.time()), manufacturer="patrol", serialNumber="bench", orderId="o",
                 orderUpdateId=k, nodes=nodes, edges=edges)


def latency(n_nodes: int, count: int) -> dict:
    ep = free_endpoint()
    a = open_session(LinkOptions(listen=(ep,)))
    b = open_session(LinkOptions(connect=(ep,)))
    got: dict[int, float] = {}
    done = threading.Event()

    def on_order(sample):
        order = decode(Order, sample.payload.to_bytes())
        got[order.orderUpdateId] = time.perf_counter()
        if len(got) >= count:
            done.set()

    pub = cached_publisher(a, robot_key("patrol", "bench", "order"))
    sub = late_joiner_subscriber(b, robot_key("patrol", "bench", "order"), on_order)
    time.sleep(0.5)
    payloads = [encode(synthetic_order(n_nodes, k)) for k in range(1, count + 1)]
    sent = {}
    for k, p in enumerate(payloads, start=1):
        sent[k] = time.perf_counter()
        pub.put(p)
        time.sleep(0.005)
    done.wait(30)
    lat = sorted((got[k] - sent[k]) * 1e3 for k in sent if k in got)
    sub.undeclare()
    pub.undeclare()
    b.close()
    a.close()
    return {"nodes": n_nodes, "bytes": len(payloads[0]), "sent": count, "received": len(lat),
            "p50_ms": statistics.median(lat), "p99_ms": lat[int(0.99 * (len(lat) - 1))]}


def many_robots(n: int, seconds: float) -> dict:
    ep = free_endpoint()
    hub = open_session(LinkOptions(listen=(ep,)))
    counts: dict[str, int] = {}
    lock = threading.Lock()

    def on_state(sample):
        serial = str(sample.key_expr).split("/")[-2]
        with lock:
            counts[serial] = counts.get(serial, 0) + 1

    sub = hub.declare_subscriber(f"{PREFIX}/*/*/state", on_state)
    sessions, nodes = [], []
    for k in range(n):
        s = open_session(LinkOptions(connect=(ep,)))
        sessions.append(s)
    time.sleep(1.0)
    for k, s in enumerate(sessions):
        # (idle robots send states on events and heartbeats: a heartbeat at every look keeps the old 10 Hz stream)
        nodes.append(RobotNode(s, RobotSim(f"r{k:02d}", "patrol", (float(k), 0.0, 0.0), "m"), rate_hz=10.0, heartbeat_s=0.1,
                               visualization_hz=0.0))
    time.sleep(seconds)
    for node in nodes:
        node.close()
    time.sleep(1.0)
    published = {node.sim.serial: node.sim.header_id - 2 for node in nodes}  # minus the two connection messages
    sub.undeclare()
    for s in sessions:
        s.close()
    hub.close()
    lost = {k: published[k] - counts.get(k, 0) for k in published}
    return {"robots": n, "seconds": seconds, "published": sum(published.values()), "received": sum(counts.values()),
            "lost": sum(lost.values()), "rate_per_robot_hz": sum(published.values()) / n / seconds}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--orders", type=int, default=300)
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args(argv)
    print(f"# bench_link — {time.strftime('%Y-%m-%d')}\n")
    print("| order nodes | bytes | sent | received | p50 ms | p99 ms |")
    print("|---|---|---|---|---|---|")
    for n in (50, 500):
        r = latency(n, args.orders)
        print(f"| {r['nodes']} | {r['bytes']} | {r['sent']} | {r['received']} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} |")
    r = many_robots(args.robots, args.seconds)
    print(f"\n{r['robots']} robots x {r['rate_per_robot_hz']:.1f} Hz for {r['seconds']:.0f} s: {r['published']} states published, "
          f"{r['received']} received, {r['lost']} lost")
    print(json.dumps(r), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
