#!/usr/bin/env python3
"""The console's figures (issue 36), in Debian's chromium through Playwright: a login made and
checked, the site page ready (map drawn, routes and stops on it), a robot's state on the bus to
its mark on the screen (p50 / p95), and the console process's memory and CPU with N browsers
following the site. The service and simulated robots run in this process; the console runs as
its own process (``patrol console``), as at a site.

    python tools/bench_console.py [--site configs/sites/demo/site.yaml] [--browsers 20] [--seconds 20] [--speed 10]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="configs/sites/demo/site.yaml")
    ap.add_argument("--browsers", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--speed", type=float, default=10.0)
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    from mission.console.endpoint import ConsoleEndpoint
    from mission.console.users import add_user
    from mission.service import MissionService
    from mission.service.client import request_mission
    from mission.sim.robot import RobotNode, limits_of, simulated
    from mission.site.loading import load_site
    from transport.loopback import Bus, free_endpoint

    site = load_site(args.site)
    name = site.config.site
    tmp = Path(tempfile.mkdtemp(prefix="bench-console-"))
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=tmp / "missions", resume=False)
    endpoint = ConsoleEndpoint(service)
    robots = [RobotNode(bus.open(), simulated(site, r.id, speed=args.speed), rate_hz=10, limits=limits_of(r)) for r in site.config.robots]
    arrived: dict = {}  # (robot, headerId) -> when the bus carried it
    watch = bus.open()
    import json

    watch.declare_subscriber("patrol/uagv/v2/*/*/state", lambda s: arrived.setdefault(
        (lambda d: (d["serialNumber"], d["headerId"]))(json.loads(s.payload.to_bytes())), time.monotonic()))
    users = tmp / "users.json"
    add_user(users, "bench", "operator", "bench password")
    port = free_endpoint().rsplit(":", 1)[1]
    console = subprocess.Popen([sys.executable, "-m", "mission.cli", "console", name, "--users", str(users), "--connect", bus.endpoint,
                                "--listen", f"127.0.0.1:{port}"], stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}/"
    try:
        time.sleep(1.0)
        request_mission(bus.open(), name, {"points": "all", "robots": "all"})
        with sync_playwright() as pw:
            chromium = pw.chromium.launch(executable_path="/usr/bin/chromium", args=["--no-sandbox", "--disable-gpu"])
            pages, logins, ready = [], [], []
            for k in range(args.browsers):
                page = chromium.new_context(viewport={"width": 1280, "height": 800}).new_page()
                page.goto(url)
                page.get_by_label("User name").fill("bench")
                page.get_by_label("Password").fill("bench password")
                t0 = time.monotonic()
                with page.expect_response(lambda r: r.url.endswith("/api/login")):
                    page.get_by_role("button", name="Log in").click()
                logins.append(time.monotonic() - t0)
                while len(page.evaluate("window.patrolView.drawn()")) < len(site.config.robots):
                    time.sleep(0.02)
                ready.append(time.monotonic() - t0)
                pages.append(page)
                print(f"browser {k + 1}/{args.browsers}: login {logins[-1]:.3f} s, site page ready {ready[-1]:.3f} s", file=sys.stderr)
            cpu0, t0 = proc_cpu_s(console.pid), time.monotonic()
            lags, probe = [], pages[0]
            seen: set = set()
            while time.monotonic() - t0 < args.seconds:
                drawn = probe.evaluate("window.patrolView.drawn()")
                now = time.monotonic()
                for rid, d in drawn.items():
                    key = (rid, d["header"])
                    if key not in seen and key in arrived:
                        seen.add(key)
                        lags.append(now - arrived[key])
                time.sleep(0.01)
            cpu = (proc_cpu_s(console.pid) - cpu0) / (time.monotonic() - t0)
            rss = proc_rss_mb(console.pid)
            chromium.close()
        lags.sort()
        print(f"logins: median {statistics.median(logins):.3f} s, max {max(logins):.3f} s")
        print(f"site page ready: median {statistics.median(ready):.3f} s, max {max(ready):.3f} s ({site.grid.cols} x {site.grid.rows} map)")
        print(f"state on the bus -> mark on the screen: {len(lags)} marks, p50 {lags[len(lags) // 2]:.3f} s, "
              f"p95 {lags[int(len(lags) * 0.95)]:.3f} s (every 10 ms the page was asked)")
        print(f"console process with {args.browsers} browsers, {len(robots)} robots at 10 states/s: {rss:.0f} MB, {cpu * 100:.0f} % of a core")
    finally:
        console.terminate()
        console.wait(10)
        for r in robots:
            r.close()
        endpoint.close()
        service.close(wait_s=0.5)
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
