#!/usr/bin/env python3
"""How the control room scales: N sites behind one control router, on one machine (as root).

Each site is a network namespace joined to the control room's namespace by a veth link
(198.18.0.0/15 addresses, all removed at the end), with one worker process that runs the site's
router (linked to the control room's), its service and its robots (every session under the
site's namespace, robot ids the same at every site) and patrols back to back, noting for every
order the time from its stamp to the robot's receipt. Side by side, one lone site (no link to
the control room) does the same: the baseline for the order latency. From the control room's
namespace, ``patrol fleet`` is asked again and again (the ask itself, and the whole command with
its interpreter start); with ``--cut S`` every WAN link goes down for S seconds in the middle,
and afterwards every site's history is asked and checked for every mission once.

    sudo .venv/bin/python tools/bench_mesh.py [--sites 20] [--robots 2] [--speed 40] [--seconds 60] [--cut 0]
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path


def pct(values, q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(q * (len(v) - 1) + 0.5))] if v else float("nan")


# --- one site, in its own namespace ------------------------------------------------------------------
def worker(args) -> int:
    from mission.service.client import request_mission
    from mission.site.loading import load_site
    from mission.sim.robot import RobotNode, limits_of, simulated
    from mission.service import MissionService
    from transport.keys import robot_key
    from transport.messages import Order, decode
    from transport.zenoh import LinkOptions, open_session
    from mission.vda.reports import parse_stamp

    site = load_site(args.worker)
    name = site.config.site
    local = "tcp/127.0.0.1:7447"
    router = open_session(LinkOptions(mode="router", listen=(local,), connect=tuple(c for c in [args.control] if c)))
    sessions = []

    def client():
        s = open_session(LinkOptions(mode="client", connect=(local,), namespace=name))
        sessions.append(s)
        return s

    service = MissionService(site, client(), records_dir=Path(args.records))
    lat: list = []
    watch = client()
    subs = [watch.declare_subscriber(robot_key(r.manufacturer, r.id, "order"),
                                     lambda s: s.payload.to_bytes() and lat.append(time.time() - parse_stamp(decode(Order, s.payload.to_bytes()).timestamp)))
            for r in site.config.robots]
    robots = [RobotNode(client(), simulated(site, r.id, speed=args.speed), rate_hz=args.rate, limits=limits_of(r)) for r in site.config.robots]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    while not all(service.core.progress[r.id].alive for r in site.config.robots) and not stop.is_set():
        time.sleep(0.1)
    done = []
    asker = client()
    while not stop.is_set():
        try:
            mid = request_mission(asker, name, {}, timeout=60)["mission_id"]
        except Exception as exc:  # (logged; the next patrol is asked)
            print(f"{name}: request failed: {exc}", file=sys.stderr)
            time.sleep(1)
            continue
        while not stop.is_set() and not service.wait_finished(mid, 0.5):
            pass
        if mid in service.core.ended:
            done.append(mid)
    Path(args.result).write_text(json.dumps({"site": name, "latency": lat, "missions": done}))
    for s in subs:
        s.undeclare()
    for r in robots:
        r.close()
    service.close()
    for s in sessions:
        s.close()
    router.close()
    return 0


def ask(args) -> int:
    """In the control room's namespace: ``ask_fleet`` ``--times`` times; prints the durations."""
    from mission.sites.adapter import ask_fleet
    from transport.zenoh import LinkOptions, open_session

    s = open_session(LinkOptions(mode="client", connect=(args.ask,)))
    if args.history:
        from mission.sites.adapter import ask_history

        print(json.dumps({n: [m["mission_id"] for m in ask_history(s, n, 10.0)["missions"]] for n in args.history.split(",")}))
        s.close()
        return 0
    out = []
    for _ in range(args.times):
        t0 = time.monotonic()
        view = ask_fleet(s, (), 2.0)
        out.append({"s": time.monotonic() - t0, "alive": sum(x["alive"] for x in view["sites"]), "answered": sum(1 for x in view["sites"] if x.get("robots"))})
    s.close()
    print(json.dumps(out))
    return 0


# --- the run -------------------------------------------------------------------------------------------
ME = (str(Path(__file__).resolve()),)  # this script, run again in a namespace (--worker, --ask)


def arguments() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sites", type=int, default=20)
    ap.add_argument("--robots", type=int, default=2)
    ap.add_argument("--points", type=int, default=3)
    ap.add_argument("--speed", type=float, default=40.0, help="the robots' time factor")
    ap.add_argument("--rate", type=float, default=10.0, help="the robots' states per second (default 10)")
    ap.add_argument("--seconds", type=float, default=60.0, help="how long the sites patrol once all are up")
    ap.add_argument("--cut", type=float, default=0.0, metavar="S", help="every WAN link down for S seconds in the middle")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--control", default="", help=argparse.SUPPRESS)
    ap.add_argument("--records", help=argparse.SUPPRESS)
    ap.add_argument("--result", help=argparse.SUPPRESS)
    ap.add_argument("--ask", help=argparse.SUPPRESS)
    ap.add_argument("--times", type=int, default=10, help=argparse.SUPPRESS)
    ap.add_argument("--history", help=argparse.SUPPRESS)
    return ap.parse_args()


@dataclass(frozen=True)
class Mesh:
    """The sites stood up: the control room's namespace, each meshed site's WAN address (of the
    control router on its link) and link (the control room's end), every site's worker."""

    hosts: object  # transport.netns.Hosts
    tmp: Path
    ctl: object
    names: list  # the meshed sites, then "lone"
    wans: dict  # meshed site -> "tcp/ADDRESS:7447"
    ifaces: dict  # meshed site -> its link's interface in the control room's namespace
    procs: dict  # site -> its worker process
    first: str  # the WAN address the control room's asks connect to

    def in_ctl(self, *flags: str):
        """This script's --ask mode in the control room's namespace: its JSON, or None."""
        done = self.hosts.call(self.ctl, "--ask", self.first, *flags, program=ME, timeout=300)
        return json.loads(done.stdout) if done.returncode == 0 and done.stdout.strip() else None

    def asks(self, times: int) -> list:
        return self.in_ctl("--times", str(times)) or []


@dataclass(frozen=True)
class Measured:
    ask_times: list  # the asks' {"s", "alive", "answered"}
    cli: list  # (seconds, sites listed) of each whole `patrol fleet`
    cut_note: str  # how the sites came back after the cut ('' without one)
    results: dict  # site -> its worker's {"site", "latency", "missions"}


def setup(hosts, tmp: Path, args) -> Mesh:
    """The control room's namespace and router; a namespace, a site file and a worker per site."""
    from mission.site import sitegen

    ctl = hosts.host("ctl")
    names = [f"site-{k:02d}" for k in range(args.sites)] + ["lone"]
    wans, ifaces, workers = {}, {}, {}
    for name in names:
        ns = hosts.host(name)
        if name != "lone":
            a_ctl, _a_site, if_ctl, _ = hosts.link(ctl, ns)
            wans[name], ifaces[name] = f"tcp/{a_ctl}:7447", if_ctl
        sitegen.main([str(tmp / name), "--width-m", "80", "--height-m", "50", "--points", str(args.points), "--robots", str(args.robots),
                      "--name", name])
        site_file = tmp / name / "site.yaml"
        workers[name] = (ns, site_file)
    hosts.run(ctl, "ctl-router", "router", *sum((["--listen", w] for w in wans.values()), []))
    procs = {name: hosts.run(ns, name, "--worker", str(site_file), "--control", wans.get(name, ""), "--records", str(tmp / name / "missions"),
                             "--result", str(tmp / f"{name}.json"), "--speed", str(args.speed), "--rate", str(args.rate), program=ME)
             for name, (ns, site_file) in workers.items()}
    return Mesh(hosts, tmp, ctl, names, wans, ifaces, procs, next(iter(wans.values())))


def wait_up(mesh: Mesh, args, t_start: float) -> float:
    """Until every meshed site answers the control room; the seconds since ``t_start``."""
    print(f"bench_mesh: {args.sites} sites + 1 lone site starting ({len(mesh.procs)} workers)", file=sys.stderr)
    while True:
        got = mesh.asks(1)
        if got and got[-1]["answered"] == args.sites:
            break
        if time.monotonic() - t_start > 900:
            raise SystemExit("bench_mesh: the sites did not all come up in 15 minutes")
        time.sleep(3)
    up_s = time.monotonic() - t_start
    print(f"bench_mesh: all {args.sites} sites answer the control room after {up_s:.0f} s", file=sys.stderr)
    return up_s


def cut(mesh: Mesh, args, t0: float) -> tuple[str, dict]:
    """In the middle of the patrols every WAN link down for ``--cut`` s: how the sites came back,
    and every meshed site's history as the control room has it then."""
    time.sleep(max(0.0, args.seconds / 2 - (time.monotonic() - t0)))
    for iface in mesh.ifaces.values():
        mesh.hosts.down(mesh.ctl, iface)
    cut_at = time.monotonic()
    print(f"bench_mesh: every WAN link down for {args.cut:g} s", file=sys.stderr)
    time.sleep(args.cut)
    for iface in mesh.ifaces.values():
        mesh.hosts.up(mesh.ctl, iface)
    back = None
    while back is None and time.monotonic() - cut_at < args.cut + 120:
        got = mesh.asks(1)
        if got and got[-1]["answered"] == args.sites:
            back = time.monotonic() - cut_at - args.cut
        time.sleep(1)
    cut_note = f"back in the control room {back:.1f} s after the links came up" if back is not None else "NOT all back within 120 s"
    return cut_note, mesh.in_ctl("--history", ",".join(mesh.wans)) or {}


def checked(mesh: Mesh, histories: dict) -> list:
    """The sites whose history, as the control room had it after the cut, is the start of the
    site's own, every mission once."""
    from mission.service.store import STATE_FILE, StateStore

    out = []
    for name, remote in histories.items():
        store = StateStore(mesh.tmp / name / "missions" / STATE_FILE)
        own = [m.id for m in store.missions()]
        store.close()
        if len(set(remote)) == len(remote) and remote == own[:len(remote)]:
            out.append(name)
    return out


def measure(mesh: Mesh, args) -> Measured:
    """The asks and the whole commands, the cut if any, ``--seconds`` of patrols; then the
    workers stopped and their results read."""
    t0 = time.monotonic()
    ask_times = mesh.asks(10)
    cli = []
    for _ in range(3):
        c0 = time.monotonic()
        done = mesh.hosts.call(mesh.ctl, "fleet", "--connect", mesh.first, "--json")
        cli.append((time.monotonic() - c0, len(json.loads(done.stdout)["sites"]) if done.stdout.strip() else 0))
    cut_note, histories = cut(mesh, args, t0) if args.cut > 0 else ("", {})
    time.sleep(max(0.0, args.seconds - (time.monotonic() - t0)))
    for p in mesh.procs.values():
        p.send_signal(signal.SIGTERM)
    for p in mesh.procs.values():
        p.wait(60)
    tmp = mesh.tmp
    results = {n: json.loads((tmp / f"{n}.json").read_text()) for n in mesh.names if (tmp / f"{n}.json").is_file()}
    if histories:
        cut_note += f"; every mission once in the control room's history of {len(checked(mesh, histories))}/{len(histories)} sites"
    return Measured(ask_times, cli, cut_note, results)


def report(args, up_s: float, m: Measured) -> None:
    results, ask_times = m.results, m.ask_times
    lone = results.get("lone", {}).get("latency", [])
    meshed = [x for n, r in results.items() if n != "lone" for x in r["latency"]]
    missions = sum(len(r["missions"]) for n, r in results.items() if n != "lone")
    print(f"## bench_mesh: {args.sites} sites x {args.robots} robots at {args.speed:g}x and {args.rate:g} states/s, {args.seconds:g} s of patrols"
          + (f", WAN down {args.cut:g} s" if args.cut else ""))
    print(f"sites up and answering after {up_s:.0f} s; {missions} patrols finished at the meshed sites, "
          f"{len(results.get('lone', {}).get('missions', []))} at the lone site")
    print(f"patrol fleet, the ask (10 times): median {statistics.median(a['s'] for a in ask_times):.3f} s, "
          f"max {max(a['s'] for a in ask_times):.3f} s, sites answered {min(a['answered'] for a in ask_times)}..{max(a['answered'] for a in ask_times)}"
          if ask_times else "patrol fleet: no answer")
    print("patrol fleet, the whole command with its interpreter start: " + ", ".join(f"{t:.2f} s ({n} sites)" for t, n in m.cli))
    print(f"order to robot, meshed sites: {len(meshed)} orders, p50 {pct(meshed, 0.5) * 1000:.1f} ms, p99 {pct(meshed, 0.99) * 1000:.1f} ms")
    print(f"order to robot, lone site:    {len(lone)} orders, p50 {pct(lone, 0.5) * 1000:.1f} ms, p99 {pct(lone, 0.99) * 1000:.1f} ms")
    if meshed and lone:
        print(f"p99 ratio meshed / lone: {pct(meshed, 0.99) / pct(lone, 0.99):.2f}")
    if m.cut_note:
        print(f"after the cut: {m.cut_note}")


def main() -> int:
    args = arguments()
    if args.worker:
        return worker(args)
    if args.ask:
        return ask(args)

    from transport.netns import Hosts, why_not

    reason = why_not()
    if reason:
        raise SystemExit(f"bench_mesh: {reason}")
    tmp = Path(tempfile.mkdtemp(prefix="bench-mesh-"))
    hosts = Hosts(tmp)
    t_start = time.monotonic()
    try:
        mesh = setup(hosts, tmp, args)
        up_s = wait_up(mesh, args, t_start)
        report(args, up_s, measure(mesh, args))
    finally:
        hosts.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
