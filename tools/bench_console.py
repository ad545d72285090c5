#!/usr/bin/env python3
"""The console's figures (issue 36), in Debian's chromium through Playwright: a login made and
checked, the site page ready (map drawn, routes and stops on it), a robot's state on the bus to
its mark on the screen (p50 / p95), the console process's memory and CPU with N browsers
following the site, and a reading over its limit to its row on the Alarms page (the site's
``readings.yaml`` makes one, as the demo's T3-front reads hot). The service and simulated robots run in this process; the console runs as
its own process (``patrol console``), as at a site.

    python tools/bench_console.py [--site configs/sites/demo/site.yaml] [--browsers 20] [--seconds 20] [--speed 10]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

PASSWORD = "bench password"


def proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


@dataclass
class World:
    """The site's service and robots on a loopback bus, and ``patrol console`` as a process."""

    site: object
    bus: object
    service: object
    endpoint: object
    robots: list
    console: subprocess.Popen
    url: str
    arrived: dict = field(default_factory=dict)  # (robot, headerId) -> when the bus carried it
    alarmed: dict = field(default_factory=dict)  # finding id -> when the service published it

    def close(self) -> None:
        self.console.terminate()
        self.console.wait(10)
        for r in self.robots:
            r.close()
        self.endpoint.close()
        self.service.close(wait_s=0.5)
        self.bus.close()


def start(site_path: str, speed: float) -> World:
    from mission.console.endpoint import ConsoleEndpoint
    from mission.console.users import add_user
    from mission.service import MissionService
    from mission.service.client import request_mission
    from mission.sim.readings import load_readings
    from mission.sim.robot import RobotNode, limits_of, simulated
    from mission.site.loading import load_site
    from transport.keys import alarms_key
    from transport.loopback import Bus, free_endpoint

    site = load_site(site_path)
    tmp = Path(tempfile.mkdtemp(prefix="bench-console-"))
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=tmp / "missions", resume=False)
    endpoint = ConsoleEndpoint(service)
    told_file = Path(site_path).parent / "readings.yaml"
    told = load_readings(told_file) if told_file.is_file() else {}
    robots = [RobotNode(bus.open(), simulated(site, r.id, told, time.strftime("%Y-%m-%d"), speed=speed), rate_hz=10, limits=limits_of(r))
              for r in site.config.robots]
    users = tmp / "users.json"
    add_user(users, "bench", "operator", PASSWORD)
    port = free_endpoint().rsplit(":", 1)[1]
    console = subprocess.Popen([sys.executable, "-m", "mission.cli", "console", site.config.site, "--users", str(users),
                                "--connect", bus.endpoint, "--listen", f"127.0.0.1:{port}"], stderr=subprocess.DEVNULL)
    world = World(site, bus, service, endpoint, robots, console, f"http://127.0.0.1:{port}/")
    bus.open().declare_subscriber("patrol/uagv/v2/*/*/state", lambda s: world.arrived.setdefault(
        (lambda d: (d["serialNumber"], d["headerId"]))(json.loads(s.payload.to_bytes())), time.monotonic()))
    bus.open().declare_subscriber(alarms_key(site.config.site), lambda s: world.alarmed.setdefault(
        json.loads(s.payload.to_bytes())["id"], time.monotonic()))
    time.sleep(1.0)
    request_mission(bus.open(), site.config.site, {"points": "all", "robots": "all"}, timeout=300)
    return world


def open_pages(chromium, world: World, n: int) -> tuple[list, list, list]:
    """``n`` browsers logged in on the site page: (the pages, each login's seconds, each page's
    seconds from the login's click to every robot drawn on the map)."""
    pages, logins, ready = [], [], []
    for k in range(n):
        page = chromium.new_context(viewport={"width": 1280, "height": 800}).new_page()
        page.goto(world.url)
        page.get_by_label("User name").fill("bench")
        page.get_by_label("Password").fill(PASSWORD)
        t0 = time.monotonic()
        with page.expect_response(lambda r: r.url.endswith("/api/login")):
            page.get_by_role("button", name="Log in").click()
        logins.append(time.monotonic() - t0)
        while len(page.evaluate("window.patrolView.drawn()")) < len(world.site.config.robots):
            time.sleep(0.02)
        ready.append(time.monotonic() - t0)
        pages.append(page)
        print(f"browser {k + 1}/{n}: login {logins[-1]:.3f} s, site page ready {ready[-1]:.3f} s", file=sys.stderr)
    return pages, logins, ready


def follow(probe, world: World, seconds: float) -> tuple[list, float]:
    """For ``seconds``, the page ``probe`` asked every 10 ms which state each mark shows: (each
    new mark's delay after the bus carried its state, sorted; the console's share of a core)."""
    lags, seen = [], set()
    cpu0, t0 = proc_cpu_s(world.console.pid), time.monotonic()
    while time.monotonic() - t0 < seconds:
        drawn = probe.evaluate("window.patrolView.drawn()")
        now = time.monotonic()
        for rid, d in drawn.items():
            key = (rid, d["header"])
            if key not in seen and key in world.arrived:
                seen.add(key)
                lags.append(now - world.arrived[key])
        time.sleep(0.01)
    return sorted(lags), (proc_cpu_s(world.console.pid) - cpu0) / (time.monotonic() - t0)


def alarm_rows(page, world: World, timeout_s: float) -> list:
    """``page`` on the Alarms page until the first alarm's row shows (at most ``timeout_s``): each
    row's delay after the service published its finding, asked every 20 ms."""
    page.goto(f"{world.url}#/alarms/{world.site.config.site}")
    lags, t0 = {}, time.monotonic()
    while time.monotonic() - t0 < timeout_s and not lags:
        now = time.monotonic()
        for fid in page.evaluate("[...document.querySelectorAll('table.findings tr[data-finding]')].map((r) => r.dataset.finding)"):
            if fid in world.alarmed and fid not in lags:
                lags[fid] = now - world.alarmed[fid]
        time.sleep(0.02)
    return sorted(lags.values())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="configs/sites/demo/site.yaml")
    ap.add_argument("--browsers", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--speed", type=float, default=10.0)
    ap.add_argument("--alarm-wait", type=float, default=180.0, help="seconds to wait for the patrol's first alarm")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    world = start(args.site, args.speed)
    try:
        with sync_playwright() as pw:
            chromium = pw.chromium.launch(executable_path="/usr/bin/chromium", args=["--no-sandbox", "--disable-gpu"])
            pages, logins, ready = open_pages(chromium, world, args.browsers)
            lags, cpu = follow(pages[0], world, args.seconds)
            rss = proc_rss_mb(world.console.pid)
            alarms = alarm_rows(pages[-1], world, args.alarm_wait)
            chromium.close()
        grid = world.site.grid
        print(f"logins: median {statistics.median(logins):.3f} s, max {max(logins):.3f} s")
        print(f"site page ready: median {statistics.median(ready):.3f} s, max {max(ready):.3f} s ({grid.cols} x {grid.rows} map)")
        print(f"state on the bus -> mark on the screen: {len(lags)} marks, p50 {lags[len(lags) // 2]:.3f} s, "
              f"p95 {lags[int(len(lags) * 0.95)]:.3f} s (the page asked every 10 ms)")
        print("reading over its limit -> its row on the Alarms page: " + (", ".join(f"{a:.3f} s" for a in alarms) if alarms else
                                                                             f"no alarm within {args.alarm_wait:g} s"))
        print(f"console process with {args.browsers} browsers, {len(world.robots)} robots at 10 states/s: {rss:.0f} MB, {cpu * 100:.0f} % of a core")
    finally:
        world.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
