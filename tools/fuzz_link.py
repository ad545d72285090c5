#!/usr/bin/env python3
"""Fuzz the fleet link's message entry points over real Zenoh on loopback, and count
(``mission.sim.fuzzing``): every kind of malformed payload to the service's mission queryable and
state subscriptions and to a robot's order and trajectory subscriptions, then a valid mission.
Prints, per entry point and kind, what was tried and what happened.

    python tools/fuzz_link.py [--per-kind 50] [--seed 1] [--site configs/sites/demo/site.yaml]
    python tools/fuzz_link.py --surfaces [--messages 10000]   # blockages, control, the MQTT bridge

``--surfaces`` starts a Mosquitto of its own on a free loopback port (Debian's ``mosquitto``) and
sends ``--messages`` generated messages each to the blockages and control queryables and to the
MQTT bridge's broker side, while an MQTT robot drives a patrol beside them
(``mission.sim.fuzzing.fuzz_surfaces``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from mission.site.config import load_site
from mission.sim.fuzzing import fuzz

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    import logging

    logging.getLogger("patrol").setLevel(logging.ERROR)  # each refusal is a warning: thousands of them
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-kind", type=int, default=50, help="payloads of each kind per entry point")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--site", default=str(ROOT / "configs/sites/demo/site.yaml"))
    ap.add_argument("--surfaces", action="store_true", help="fuzz the blockages and control queryables and the MQTT bridge instead")
    ap.add_argument("--messages", type=int, default=10_000, help="with --surfaces: messages to each surface")
    args = ap.parse_args(argv)
    if args.surfaces:
        return _surfaces(args)
    report = fuzz(load_site(args.site), args.per_kind, args.seed)
    print(f"\n# fuzz_link — {time.strftime('%Y-%m-%d')}, {args.per_kind} per kind, seed {args.seed}\n")
    print("| entry point | tried | outcome |")
    print("|---|---|---|")
    for entry, (tried, outcome) in report.items():
        print(f"| {entry} | {sum(tried.values()) or ''} | {', '.join(f'{k} {v}' for k, v in outcome.items())} |")
    return 0


def _surfaces(args) -> int:
    import shutil
    import socket
    import subprocess
    import tempfile

    from mission.sim.fuzzing import fuzz_surfaces

    binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        conf = Path(tmp) / "mosquitto.conf"
        conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n")
        proc = subprocess.Popen([binary, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(0.5)
            t0 = time.time()
            report = fuzz_surfaces(load_site(args.site), f"127.0.0.1:{port}", n=args.messages, seed=args.seed)
        finally:
            proc.terminate()
            proc.wait(10)
    print(f"\n# fuzz_link --surfaces — {time.strftime('%Y-%m-%d')}, {args.messages} messages each, seed {args.seed}, "
          f"{time.time() - t0:.0f} s\n")
    print("| surface | outcome |")
    print("|---|---|")
    for entry, outcome in report.items():
        print(f"| {entry} | {', '.join(f'{k} {v}' for k, v in outcome.items())} |")
    return 0 if report["the patrol beside it"] == {"finished": 1} else 1


if __name__ == "__main__":
    sys.exit(main())
