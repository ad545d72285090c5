#!/usr/bin/env python3
"""How long one scrape of ``patrol serve --metrics`` takes as the state and the records grow.

A mission service of the demo site on a loopback bus (no robots), its state file filled with N
finished missions (two robots each, 40 stops, three revisions, an open finding every tenth)
and its records folder with N record files (sparse, 1 MB each, a day folder per mission): the
median and the worst of 20 scrapes of ``/metrics`` and ``/healthz`` over HTTP, for each N, side
by side in one run.

    python tools/bench_scrape.py [--missions 0,365,1000,3650]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import urllib.request
from pathlib import Path

from mission.operations.exporter import Watch, serve_metrics
from mission.service import MissionService
from mission.service.store import FINISHED, open_state
from mission.site.loading import demo_site, load_site
from mission.site.nodes import Node, RobotRow
from transport.loopback import Bus


def fill(records: Path, site: str, n: int) -> None:
    state = open_state(records)
    stops = tuple(Node(f"P{k}", 2 * k) for k in range(40))
    for i in range(n):
        mid, at = f"{site}-{i:012x}", 1.7e9 + 86400 * i
        rows = [RobotRow(r, 2, stops, stops, True, False, 78) for r in ("dog-1", "dog-2")]
        state.mission_started(mid, site, {"points": [s.id for s in stops], "robots": ["dog-1", "dog-2"]}, at, rows)
        for rev in (1, 2):
            state.revision_added(mid, {"points": [s.id for s in stops[rev:]], "robots": ["dog-1"]}, at + rev, rows[:1])
        state.mission_ended(mid, FINISHED, "", at + 3000)
        if i % 10 == 0:
            state.finding(site, mid, "T3-front", "dog-1", "alarm", "112 °C: over its alarm (100 °C)", at + 100)
        day = records / f"day-{i:05d}"
        day.mkdir()
        with (day / f"{mid}.mcap").open("wb") as f:
            f.truncate(1_000_000)
        state.record_part(mid, day / f"{mid}.mcap")
    state.close()


def timed(url: str, k: int = 20) -> list[float]:
    out = []
    for _ in range(k):
        t0 = time.perf_counter()
        for path in ("/metrics", "/healthz"):
            try:
                urllib.request.urlopen(url + path, timeout=60).read()
            except urllib.error.HTTPError:  # (503: the demo's robots are not there)
                pass
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--missions", default="0,365,1000,3650")
    args = p.parse_args()
    site = load_site(demo_site())
    print(f"{'missions':>8} {'median ms':>10} {'max ms':>8}  (/metrics + /healthz, 20 scrapes)")
    for n in (int(v) for v in args.missions.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            records = Path(tmp) / "missions"
            records.mkdir()
            fill(records, site.config.site, n)
            bus = Bus()
            service = MissionService(site, bus.service_session, records_dir=records, resume=False)
            served = serve_metrics(Watch(service, "bench"))
            try:
                times = timed(served.url)
            finally:
                served.close()
                service.close()
                bus.close()
        print(f"{n:>8} {statistics.median(times) * 1e3:>10.1f} {max(times) * 1e3:>8.1f}")


if __name__ == "__main__":
    main()
