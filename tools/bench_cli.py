#!/usr/bin/env python3
"""How long ``patrol --help`` and ``patrol schedule --help`` take from a warm cache, beside a bare
``python -c pass`` (the interpreter's own start), alternating run by run.

    python tools/bench_cli.py [--runs 15]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15)
    args = ap.parse_args(argv)
    patrol = shutil.which("patrol") or str(__import__("pathlib").Path(sys.executable).with_name("patrol"))
    commands = {"python -c pass": [sys.executable, "-c", "pass"], "patrol --help": [patrol, "--help"],
                "patrol schedule --help": [patrol, "schedule", "--help"]}
    for cmd in commands.values():  # warm the caches
        subprocess.run(cmd, capture_output=True, check=True)
    times = {name: [] for name in commands}
    for _ in range(args.runs):
        for name, cmd in commands.items():
            t0 = time.perf_counter()
            subprocess.run(cmd, capture_output=True, check=True)
            times[name].append(time.perf_counter() - t0)
    print(f"| command | median s | min s | ratio to python -c pass |  ({args.runs} runs each, {time.strftime('%Y-%m-%d')})")
    print("|---|---|---|---|")
    base = statistics.median(times["python -c pass"])
    for name, ts in times.items():
        print(f"| `{name}` | {statistics.median(ts):.3f} | {min(ts):.3f} | {statistics.median(ts) / base:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
