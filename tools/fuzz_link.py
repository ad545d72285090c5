#!/usr/bin/env python3
"""Fuzz the fleet link's message entry points over real Zenoh on loopback, and count
(``mission.sim.fuzzing``): every kind of malformed payload to the service's mission queryable and
state subscriptions and to a robot's order and trajectory subscriptions, then a valid mission.
Prints, per entry point and kind, what was tried and what happened.

    python tools/fuzz_link.py [--per-kind 50] [--seed 1] [--site configs/sites/demo/site.yaml]
    python tools/fuzz_link.py --surfaces [--messages 10000]   # blockages, control, the MQTT bridge
    python tools/fuzz_link.py --every-surface [--messages 10000] [--log FILE]   # issue 34's surfaces

``--surfaces`` starts a Mosquitto of its own on a free loopback port (Debian's ``mosquitto``) and
sends ``--messages`` generated messages each to the blockages and control queryables and to the
MQTT bridge's broker side, while an MQTT robot drives a patrol beside them
(``mission.sim.fuzzing.fuzz_surfaces``).

``--every-surface`` does the same for every surface of issue 34 (``mission.sim.fuzz_campaign``): a
robot's state, connection and factsheet over Zenoh and over MQTT (through the bridge), the
control room's fleet status from hostile sites, the alarms and blockages queryables, each with
``--messages`` mutants of real messages while the service is probed and a patrol runs beside;
then a patrol of both robots and what stayed stored; then the site files (``--messages``
hostile variants of ``--site``: ``mission.sim.fuzz_files``). Progress goes to ``--log``
(default: stderr); the table to stdout.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from mission.site.loading import load_site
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
    ap.add_argument("--messages", type=int, default=10_000, help="with --surfaces, --every-surface: messages to each surface")
    ap.add_argument("--every-surface", action="store_true", help="fuzz every surface of issue 34 (state, connection, factsheet over "
                    "Zenoh and MQTT, fleet status, alarms, blockages, site files)")
    ap.add_argument("--speed", type=float, default=20.0, help="with --every-surface: the simulated robots' time factor")
    ap.add_argument("--light", action="store_true", help="with --every-surface: leave out the megabyte-sized kinds (huge arrays, oversized)")
    ap.add_argument("--log", help="with --every-surface: progress to this file (default: stderr)")
    args = ap.parse_args(argv)
    if args.every_surface:
        return _every_surface(args)
    if args.surfaces:
        return _surfaces(args)
    report = fuzz(load_site(args.site), args.per_kind, args.seed)
    print(f"\n# fuzz_link — {time.strftime('%Y-%m-%d')}, {args.per_kind} per kind, seed {args.seed}\n")
    print("| entry point | tried | outcome |")
    print("|---|---|---|")
    for entry, (tried, outcome) in report.items():
        print(f"| {entry} | {sum(tried.values()) or ''} | {', '.join(f'{k} {v}' for k, v in outcome.items())} |")
    return 0


@contextmanager
def _mosquitto():
    """``127.0.0.1:PORT`` of a Mosquitto of our own for the with block (its queue unbounded: the
    fuzzer's bursts are not dropped by the broker)."""
    import shutil
    import socket
    import subprocess
    import tempfile

    binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        conf = Path(tmp) / "mosquitto.conf"
        user = "user root\n" if os.geteuid() == 0 else ""  # (as root it would drop to user mosquitto)
        conf.write_text(f"{user}listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\nmax_queued_messages 0\n")
        proc = subprocess.Popen([binary, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(0.5)
            yield f"127.0.0.1:{port}"
        finally:
            proc.terminate()
            proc.wait(10)


def _surfaces(args) -> int:
    from mission.sim.fuzzing import fuzz_surfaces

    with _mosquitto() as broker:
        t0 = time.time()
        report = fuzz_surfaces(load_site(args.site), broker, n=args.messages, seed=args.seed)
    print(f"\n# fuzz_link --surfaces — {time.strftime('%Y-%m-%d')}, {args.messages} messages each, seed {args.seed}, "
          f"{time.time() - t0:.0f} s\n")
    print("| surface | outcome |")
    print("|---|---|")
    for entry, outcome in report.items():
        print(f"| {entry} | {', '.join(f'{k} {v}' for k, v in outcome.items())} |")
    return 0 if report["the patrol beside it"] == {"finished": 1} else 1


def _every_surface(args) -> int:
    import tempfile

    from mission.sim.fuzz_campaign import fuzz_every
    from mission.sim.fuzz_files import fuzz_site_files

    out = open(args.log, "a", buffering=1) if args.log else sys.stderr
    t0 = time.time()

    def log(message: str) -> None:
        print(f"[{time.time() - t0:7.1f} s] {message[:2000]}", file=out)

    def row(entry: str, outcome) -> None:
        print(f"| {entry} | {', '.join(f'{k} {v}' for k, v in outcome.items())} |", flush=True)

    print(f"\n# fuzz_link --every-surface — {time.strftime('%Y-%m-%d')}, {args.messages} messages each, seed {args.seed}\n")
    print("| surface | outcome |")
    print("|---|---|")
    with _mosquitto() as broker, tempfile.TemporaryDirectory() as records:
        site = load_site(args.site)
        log(f"fuzzing every surface of {site.config.site}: {args.messages} messages each, seed {args.seed}, broker {broker}")
        report = fuzz_every(site, broker, Path(records), n=args.messages, seed=args.seed, speed=args.speed, heavy=not args.light, log=log)
    for entry, outcome in report.items():  # (printed before the site files: a table even if they go wrong)
        row(entry, outcome)
    log("site files ...")
    report["site files (load_site)"] = fuzz_site_files(args.site, n=args.messages, seed=args.seed, log=log)
    row("site files (load_site)", report["site files (load_site)"])
    print(f"\n{time.time() - t0:.0f} s in all")
    clean = (report["failures"] == {"service": 0, "bridge": 0, "robot": 0} and report["tracebacks logged"] == {"0": 1}
             and report["patrol afterwards"] == {"finished": 1} and all(k.startswith("refused naming") or k.startswith("loaded") or
                                                                       k.startswith("slowest") for k in report["site files (load_site)"]))
    return 0 if clean else 1


if __name__ == "__main__":
    sys.exit(main())
