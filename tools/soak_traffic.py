#!/usr/bin/env python3
"""Soak execution by precedence over real Zenoh (``mission.sim.soak``): the corridor and crossroads
sites of ``mission.site.sitegen``, robots that run slower than planned and stop on their own at random
(seeded; the service is told of neither), watched from outside through their own states.

    python tools/soak_traffic.py [--runs 100] [--site crossing|corridor|SITE.yaml] [--speed 10] [--seed 1] [--json]

Reports, per run and in all: contacts (two centres closer than the radii plus half the
margin), deadlocks (a patrol that did not end), patrols finished, the closest approach, and for
the scenario runs (``--scenarios``) the targets of issue 25: a slow robot and a robot that
stops for a while on the corridor (the held robot's lateness against the delay it waited for),
and no-delay runs of both sites (makespan against the plan).
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

from mission.site import sitegen
from mission.site.loading import load_site
from mission.sim.soak import Behaviour, lateness, soak_run


def _site(which: str, folder: Path):
    if which in sitegen.LAYOUTS:
        sitegen.main([str(folder / which), "--layout", which, "--name", f"soak-{which}"])
        return load_site(folder / which / "site.yaml")
    return load_site(which)


def _random_behaviour(site, rng: random.Random) -> dict:
    out = {}
    for r in site.config.robots:
        slow = rng.choice([1.0, 1.0, 1.25, 1.5, 2.0, 3.0])
        every = rng.choice([None, 20.0, 40.0, 80.0])
        out[r.id] = Behaviour(slow, every, rng.uniform(5.0, 40.0), rng.randrange(1 << 30))
    return out


def _line(k, run, behaviour) -> str:
    margin = min((d - run.radii[p] for p, d in run.closest.items()), default=float("inf"))
    who = ", ".join(f"{r} x{b.slow:g}" + (f" stops/{b.stop_every_s:.0f}s" if b.stop_every_s else "") for r, b in behaviour.items())
    return (f"run {k:3d}: {run.status:<8} makespan {run.makespan_s:7.1f} s (plan {run.planned_s:6.1f}), closest-radii {margin:5.2f} m, "
            f"holds {run.holds}, switches {run.switches}{'  CONTACT' if run.contact else ''}  [{who}]")


def scenarios(folder: Path, speed: float, log) -> dict:
    """Issue 25's scenario targets on the corridor and crossroads sites."""
    out = {}
    corridor = _site("corridor", folder)
    for name, beh in (("slow dog-1 (x4)", {"dog-1": Behaviour(slow=4.0)}),
                      ("dog-1 stops on its own", {"dog-1": Behaviour(stop_every_s=15.0, stop_for_s=45.0, seed=3)})):
        run = soak_run(corridor, beh, speed=speed)
        own, waited = lateness(run, "dog-2")
        out[name] = {"status": run.status, "contact": run.contact, "closest_m": min(run.closest.values()),
                     "limit_half_margin_m": min(run.radii.values()) + run.margin_m / 2,
                     "dog-2 late_s": round(own, 1), "dog-1 late at the marks dog-2 waited for_s": round(waited, 1),
                     "ratio": round(own / waited, 3) if waited > 0 else None, "switches": run.switches}
        log(f"{name}: {out[name]}")
    for which in ("corridor", "crossing"):
        site = corridor if which == "corridor" else _site("crossing", folder)
        for factor in sorted({5.0, 10.0, speed}):  # (the simulated robots' time factor: the link's latency grows with it)
            ratios = []
            for _ in range(3):
                run = soak_run(site, speed=factor)
                ratios.append(run.makespan_s / run.planned_s)
            key = f"no delay, {which}, robots at {factor:g}x"
            out[key] = {"plan_s": round(run.planned_s, 2), "makespan / plan": [round(r, 4) for r in ratios]}
            log(f"{key}: {out[key]}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--site", default="crossing", help="crossing or corridor (generated), or a site file")
    ap.add_argument("--speed", type=float, default=10.0, help="the robots' time factor (default 10)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scenarios", action="store_true", help="also the scenario targets (slow, stopping, no delay)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    logging.getLogger("patrol").setLevel(logging.ERROR)  # (the service's holds and releases: counted, not printed)
    rng = random.Random(args.seed)
    summary: dict = {"runs": 0, "finished": 0, "contacts": 0, "deadlocks": 0, "closest_minus_radii_m": None, "holds": 0, "switches": 0}
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        site = _site(args.site, folder)
        for k in tqdm(range(args.runs), desc=f"soak {site.config.site}", unit="run", file=sys.stderr, disable=None):
            behaviour = _random_behaviour(site, rng)
            run = soak_run(site, behaviour, speed=args.speed)
            summary["runs"] += 1
            summary["finished"] += run.status == "finished"
            summary["contacts"] += run.contact
            summary["deadlocks"] += run.deadlock
            summary["holds"] += run.holds
            summary["switches"] += run.switches
            margin = min(d - run.radii[p] for p, d in run.closest.items())
            best = summary["closest_minus_radii_m"]
            summary["closest_minus_radii_m"] = margin if best is None else min(best, margin)
            tqdm.write(_line(k, run, behaviour), file=sys.stderr)
        if args.scenarios:
            summary["scenarios"] = scenarios(folder, args.speed, lambda m: print(m, file=sys.stderr))
    summary["wall_s"] = round(time.time() - t0, 1)
    print(f"{summary['runs']} runs of {site.config.site}: {summary['finished']} finished, {summary['contacts']} contacts, "
          f"{summary['deadlocks']} deadlocks; closest approach {summary['closest_minus_radii_m']:.3f} m beyond the radii "
          f"(margin {site.config.planner.conflict_margin_m} m); {summary['holds']} holds, {summary['switches']} switches; "
          f"{summary['wall_s']} s", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    return 0 if summary["contacts"] == 0 and summary["deadlocks"] == 0 and summary["finished"] == summary["runs"] else 1


if __name__ == "__main__":
    sys.exit(main())
