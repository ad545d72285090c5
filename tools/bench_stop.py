#!/usr/bin/env python3
"""How long ``patrol serve``, ``robot``, ``router`` and ``mqtt-bridge`` take to exit after
SIGTERM (and SIGINT), from the signal to the process gone, each a real process on free ports
of 127.0.0.1, idle and at work; median and max over --runs, the exit status, and whether the
port it listened on can be bound again at once.

Cases: ``serve`` alone (up: its blockages queryable answers); ``serve`` planning a request
(stopped --plan-after-s after it, no robots); ``serve`` while the demo patrol runs with two
simulated robots (one robot is stopped first: ``robot, driving``; the other drives on while
the service stops); ``robot`` idle beside a router; ``router`` alone and with a client robot
linked; ``mqtt-bridge`` idle and with an MQTT vehicle (``patrol robot --mqtt``, stopped after
it: ``robot, MQTT``) on a Mosquitto of its own (Debian ``mosquitto``; the MQTT cases are left
out without it); and, in this process, how long a Zenoh session's ``close()`` takes (``zenoh``).

    python tools/bench_stop.py [--runs 5] [--signals TERM,INT] [--cases serve,planning,robot,router,mqtt,zenoh]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SITE = ROOT / "configs" / "sites" / "demo" / "site.yaml"
UP_S = 120.0  # how long a process may take to come up (a loaded machine)
GONE_S = 30.0  # how long it may take to exit before it counts as hung (and is killed)

from mission.service.client import request_blockages, request_mission
from mission.site.loading import load_site
from transport.keys import alive_key
from transport.loopback import free_endpoint, listening
from transport.zenoh import LinkOptions, open_session


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--signals", default="TERM,INT", help="comma-separated: TERM, INT")
    ap.add_argument("--cases", default="serve,planning,robot,router,mqtt,zenoh",
                    help="comma-separated: serve, planning, robot, router, mqtt, zenoh (Session.close alone)")
    ap.add_argument("--patrol-s", type=float, default=1.0, help="how long the patrol runs before the service is stopped")
    ap.add_argument("--plan-after-s", type=float, default=0.5, help="how long after a request the service planning it is stopped")
    args = ap.parse_args(argv)
    signals = [getattr(signal, "SIG" + s.strip().upper()) for s in args.signals.split(",") if s.strip()]
    cases = {c.strip() for c in args.cases.split(",") if c.strip()}
    patrol = shutil.which("patrol", path=str(Path(sys.executable).parent)) or "patrol"
    site = load_site(SITE)
    rows: dict[tuple[str, str], list[tuple[float, int, bool]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        bench = Bench(Path(tmp), patrol, site, rows)
        try:
            for run in range(args.runs):
                for sig in signals:
                    _progress(f"run {run + 1}/{args.runs}, SIG{signal.Signals(sig).name[3:]}")
                    if "serve" in cases:
                        bench.serve_idle(sig)
                        bench.serve_patrol(sig, args.patrol_s)
                    if "planning" in cases:
                        bench.serve_planning(sig, args.plan_after_s)
                    if "robot" in cases:
                        bench.robot_idle(sig)
                    if "router" in cases:
                        bench.router(sig, client=False)
                        bench.router(sig, client=True)
                    if "mqtt" in cases and bench.broker() is not None:
                        bench.bridge(sig, vehicle=False)
                        bench.bridge(sig, vehicle=True)
        finally:
            bench.close()
    if "zenoh" in cases:
        rows[("zenoh Session.close in this process (a peer linked, 8 declarations)", "-")] = [(session_close_s(), 0, True) for _ in range(args.runs)]
    print(f"| process, case | signal | runs | median s | max s | exit status | port free at once |  ({time.strftime('%Y-%m-%d')})")
    print("|---|---|---|---|---|---|---|")
    for (case, sig), got in rows.items():
        times = [t for t, _rc, _free in got]
        codes = ", ".join(str(c) for c in sorted({rc for _t, rc, _f in got}))
        free = sum(f for _t, _rc, f in got)
        print(f"| {case} | {sig} | {len(got)} | {statistics.median(times):.3f} | {max(times):.3f} | {codes} | {free}/{len(got)} |")
    return 0


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def session_close_s() -> float:
    """Seconds ``close()`` of a listening Zenoh session takes with a peer linked to it and a few
    declarations of its own (publishers, subscribers, a queryable, a liveliness token): the
    part of a stop that is Zenoh's."""
    endpoint = free_endpoint()
    session = open_session(LinkOptions(listen=(endpoint,)))
    peer = open_session(LinkOptions(connect=(endpoint,)))
    try:
        held = [session.declare_publisher(f"bench/stop/{i}") for i in range(3)]
        held += [session.declare_subscriber(f"bench/stop/{i}", lambda _s: None) for i in range(3)]
        held += [session.declare_queryable("bench/stop/q", lambda q: q.drop()), session.liveliness().declare_token("bench/stop/alive")]
        seen = peer.declare_subscriber("bench/stop/*", lambda _s: None)
        for pub in held[:3]:
            pub.put(b"x")
        time.sleep(0.3)  # (the peer's declarations reach it)
        t0 = time.perf_counter()
        session.close()
        took = time.perf_counter() - t0
        seen.undeclare()
    finally:
        peer.close()
    return took


def _answer(ask, session, site_name: str) -> str:
    """What a request got: "answered", or the error's words."""
    try:
        ask(session, site_name, {}, timeout=GONE_S)
        return "answered"
    except Exception as exc:
        return f"{type(exc).__name__}: {str(exc)[:120]}"


def _port(endpoint: str | None) -> int | None:
    return int(endpoint.rsplit(":", 1)[1]) if endpoint else None


def _port_free(port: int | None) -> bool:
    """Whether ``port`` of 127.0.0.1 can be bound now (True where the process listened on none)."""
    if port is None:
        return True
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # (as Zenoh binds: a socket of the dead process in TIME_WAIT is no holder)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


class Proc:
    """A ``patrol`` process with its output in a log file."""

    def __init__(self, patrol: str, args: list, log: Path, listen: str | None = None):
        self.log, self.listen = log, listen
        with open(log, "wb") as out:
            self.popen = subprocess.Popen([patrol, *map(str, args)], stdout=out, stderr=out, cwd=ROOT)

    def said(self, text: str) -> bool:
        return text in self.log.read_text(errors="replace")

    def wait_until(self, cond, what: str) -> None:
        deadline = time.monotonic() + UP_S
        while not cond():
            if self.popen.poll() is not None:
                raise SystemExit(f"{what}: the process ended (status {self.popen.returncode}): {self.log.read_text(errors='replace')[-1500:]}")
            if time.monotonic() > deadline:
                raise SystemExit(f"{what}: not up after {UP_S:.0f} s: {self.log.read_text(errors='replace')[-1500:]}")
            time.sleep(0.05)

    def stop(self, sig) -> tuple[float, int, bool]:
        """Send ``sig``; (seconds to the process gone, its exit status, its port free at once)."""
        hung = threading.Event()

        def kill() -> None:
            hung.set()
            self.popen.kill()

        killer = threading.Timer(GONE_S, kill)  # (a blocking wait: Popen.wait with a timeout polls, in steps of up to 50 ms)
        t0 = time.perf_counter()
        self.popen.send_signal(sig)
        killer.start()
        rc = self.popen.wait()
        took = time.perf_counter() - t0
        killer.cancel()
        if hung.is_set():
            raise SystemExit(f"{self.log.name}: still alive {GONE_S:.0f} s after SIG{signal.Signals(sig).name[3:]}: "
                             f"{self.log.read_text(errors='replace')[-1500:]}")
        return took, rc, _port_free(_port(self.listen))

    def end(self) -> None:
        """SIGTERM it if it still runs (the hub, or one left by a failed case); SIGKILL if that does not end it."""
        if self.popen.poll() is None:
            self.popen.terminate()
            try:
                self.popen.wait(GONE_S)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()


class Bench:
    """The cases; a router (the hub robots and bridges meet on) and a Mosquitto, started once,
    and a client session of this process on the hub."""

    def __init__(self, tmp: Path, patrol: str, site, rows: dict):
        self.tmp, self.patrol, self.site, self.rows = tmp, patrol, site, rows
        self.n = 0
        self.procs: list[Proc] = []
        self.hub_endpoint = free_endpoint()
        self.hub = self.start("hub", ["router", "--listen", self.hub_endpoint], self.hub_endpoint)
        self.hub.wait_until(lambda: self.hub.said("Ctrl-C to stop"), "the hub router")
        self.client = open_session(LinkOptions(mode="client", connect=(self.hub_endpoint,)))
        self._broker = False
        self.mosquitto = None

    def start(self, name: str, args: list, listen: str | None = None) -> Proc:
        self.n += 1
        p = Proc(self.patrol, args, self.tmp / f"{self.n:03d}-{name}.log", listen)
        self.procs.append(p)
        return p

    def record(self, case: str, sig, got: tuple[float, int, bool]) -> None:
        self.rows.setdefault((case, f"SIG{signal.Signals(sig).name[3:]}"), []).append(got)
        _progress(f"  {case}: {got[0]:.3f} s, exit {got[1]}{'' if got[2] else ', PORT HELD'}")

    def alive(self, serial: str) -> bool:
        """Whether the hub sees the robot's liveliness token."""
        manufacturer = self.site.robot(serial).manufacturer
        return any(r.ok is not None for r in self.client.liveliness().get(alive_key(manufacturer, serial), timeout=1.0))

    # --- the cases -------------------------------------------------------------------------------
    def serve_idle(self, sig) -> None:
        endpoint = free_endpoint()
        serve = self.start("serve", ["serve", SITE, "--records", self.tmp / f"records-{self.n}", "--listen", endpoint], endpoint)
        serve.wait_until(lambda: serve.said("Ctrl-C to stop"), "patrol serve")
        asker = open_session(LinkOptions(mode="client", connect=(endpoint,)))
        try:
            request_blockages(asker, self.site.config.site, {}, timeout=UP_S)
        finally:
            asker.close()
        self.record("serve, idle", sig, serve.stop(sig))

    def serve_patrol(self, sig, patrol_s: float) -> None:
        endpoint = free_endpoint()
        serve = self.start("serve", ["serve", SITE, "--records", self.tmp / f"records-{self.n}", "--listen", endpoint], endpoint)
        robots = {r.id: self.start(r.id, ["robot", SITE, "--id", r.id, "--connect", endpoint, "--speed", "10"]) for r in self.site.config.robots}
        serve.wait_until(lambda: serve.said("Ctrl-C to stop"), "patrol serve")
        asker = open_session(LinkOptions(mode="client", connect=(endpoint,)))
        try:
            for p in robots.values():
                p.wait_until(lambda p=p: p.said("Ctrl-C to stop"), "patrol robot")
            request_blockages(asker, self.site.config.site, {}, timeout=UP_S)
            time.sleep(0.5)  # (the robots' liveliness reaches the service)
            request_mission(asker, self.site.config.site, {}, timeout=UP_S)
        finally:
            asker.close()
        time.sleep(patrol_s)
        first, *others = robots
        self.record("robot, driving", sig, robots[first].stop(sig))
        self.record("serve, patrol running", sig, serve.stop(sig))
        for rid in others:
            robots[rid].stop(signal.SIGTERM)

    def serve_planning(self, sig, after_s: float) -> None:
        """Stopped ``after_s`` after a patrol request (the demo's takes it about 2 s to plan),
        no robots: the request is being planned."""
        endpoint = free_endpoint()
        serve = self.start("serve", ["serve", SITE, "--records", self.tmp / f"records-{self.n}", "--listen", endpoint], endpoint)
        serve.wait_until(lambda: serve.said("Ctrl-C to stop"), "patrol serve")
        asker = open_session(LinkOptions(mode="client", connect=(endpoint,)))
        answer: list = []
        try:
            request_blockages(asker, self.site.config.site, {}, timeout=UP_S)
            thread = threading.Thread(target=lambda: answer.append(_answer(request_mission, asker, self.site.config.site)), daemon=True)
            thread.start()
            time.sleep(after_s)
            self.record("serve, planning a request", sig, serve.stop(sig))
            thread.join(GONE_S)
        finally:
            asker.close()
        _progress(f"    the request: {answer[0] if answer else 'no answer'}")

    def robot_idle(self, sig) -> None:
        rid = self.site.config.robots[0].id
        robot = self.start("robot", ["robot", SITE, "--id", rid, "--connect", self.hub_endpoint])
        robot.wait_until(lambda: robot.said("Ctrl-C to stop") and self.alive(rid), "patrol robot")
        self.record("robot, idle (a router up)", sig, robot.stop(sig))

    def router(self, sig, client: bool) -> None:
        endpoint = free_endpoint()
        router = self.start("router", ["router", "--listen", endpoint], endpoint)
        router.wait_until(lambda: router.said("Ctrl-C to stop"), "patrol router")
        if not client:
            self.record("router, alone", sig, router.stop(sig))
            return
        rid = self.site.config.robots[0].id
        robot = self.start("robot", ["robot", SITE, "--id", rid, "--mode", "client", "--connect", endpoint])
        robot.wait_until(lambda: robot.said("Ctrl-C to stop"), "patrol robot")
        time.sleep(0.5)  # (its session joins the router)
        self.record("router, a client robot", sig, router.stop(sig))
        robot.stop(signal.SIGTERM)

    def broker(self) -> str | None:
        """``127.0.0.1:PORT`` of this bench's Mosquitto, started at the first call; None without one."""
        if self._broker is not False:
            return self._broker
        binary = shutil.which("mosquitto") or next((p for p in ("/usr/sbin/mosquitto",) if Path(p).is_file()), None)
        if binary is None:
            _progress("no mosquitto here (Debian package 'mosquitto'): the MQTT cases are left out")
            self._broker = None
            return None
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        conf = self.tmp / "mosquitto.conf"
        conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
                        + ("user root\n" if hasattr(os, "geteuid") and os.geteuid() == 0 else ""))  # (as root it would drop to user mosquitto)
        self.mosquitto = subprocess.Popen([binary, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if not listening(port, self.mosquitto):
            raise SystemExit("mosquitto did not start")
        self._broker = f"127.0.0.1:{port}"
        return self._broker

    def bridge(self, sig, vehicle: bool) -> None:
        broker = self.broker()
        bridge = self.start("bridge", ["mqtt-bridge", "--broker", broker, "--site", SITE, "--connect", self.hub_endpoint])
        bridge.wait_until(lambda: bridge.said("Ctrl-C to stop"), "patrol mqtt-bridge")
        if not vehicle:
            self.record("mqtt-bridge, idle", sig, bridge.stop(sig))
            return
        rid = self.site.config.robots[0].id
        robot = self.start("robot", ["robot", SITE, "--id", rid, "--mqtt", broker])
        robot.wait_until(lambda: robot.said("Ctrl-C to stop") and self.alive(rid), "patrol robot --mqtt (through the bridge)")
        self.record("mqtt-bridge, a vehicle on it", sig, bridge.stop(sig))
        self.record("robot, MQTT", sig, robot.stop(sig))

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            for p in self.procs:
                p.end()
            if self.mosquitto is not None:
                self.mosquitto.terminate()
                self.mosquitto.wait(10)


if __name__ == "__main__":
    sys.exit(main())
