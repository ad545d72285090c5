#!/usr/bin/env python3
"""Fuzz the fleet link's message entry points over real Zenoh on loopback, and count
(``mission.fuzzing``): every kind of malformed payload to the service's mission queryable and
state subscriptions and to a robot's order and trajectory subscriptions, then a valid mission.
Prints, per entry point and kind, what was tried and what happened.

    python tools/fuzz_link.py [--per-kind 50] [--seed 1] [--site configs/sites/demo/site.yaml]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from mission.config import load_site
from mission.fuzzing import fuzz

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    import logging

    logging.getLogger("patrol").setLevel(logging.ERROR)  # each refusal is a warning: thousands of them
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-kind", type=int, default=50, help="payloads of each kind per entry point")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--site", default=str(ROOT / "configs/sites/demo/site.yaml"))
    args = ap.parse_args(argv)
    report = fuzz(load_site(args.site), args.per_kind, args.seed)
    print(f"\n# fuzz_link — {time.strftime('%Y-%m-%d')}, {args.per_kind} per kind, seed {args.seed}\n")
    print("| entry point | tried | outcome |")
    print("|---|---|---|")
    for entry, (tried, outcome) in report.items():
        print(f"| {entry} | {sum(tried.values()) or ''} | {', '.join(f'{k} {v}' for k, v in outcome.items())} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
