#!/usr/bin/env python3
"""``patrol plan --out`` from a cold and a warm map cache, side by side (issue 37, item 1): the
runs alternate, no cache (``--no-cache``), cold (an empty cache folder, filled by the run), then
warm (the folder the cold run filled), each a fresh process; wall time, peak RSS (the largest of the process and the
workers it waited for), the command's own stages, and whether plan.json is the same bytes.

    python tools/bench_plan_cache.py SITE.yaml [--runs 3]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(site: str, cache: Path | None, out: Path) -> dict:
    """One ``patrol plan`` in a fresh process (``cache`` None: ``--no-cache``): seconds, peak
    MB, stages, plan.json's digest."""
    patrol = Path(sys.executable).with_name("patrol")
    t0 = time.perf_counter()
    proc = subprocess.Popen([str(patrol), "plan", site, "--out", str(out), *(["--cache", str(cache)] if cache else ["--no-cache"])],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err = proc.stderr.read()
    _pid, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if status != 0:
        raise SystemExit(f"patrol plan failed:\n{err[-2000:]}")
    line = next(ln for ln in err.splitlines() if ln.startswith("stages:"))
    stages = {k: float(v) for k, v in re.findall(r"([a-z_.A-Z ,]+?) (\d+\.\d+) s", line.split(";")[0].removeprefix("stages:"))}
    return {"wall s": wall, "cpu s": usage.ru_utime + usage.ru_stime, "peak MB": usage.ru_maxrss / 1024, "stages": {k.strip(" ,"): v for k, v in stages.items()},
            "plan.json": hashlib.sha256((out / "plan.json").read_bytes()).hexdigest()[:16]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench-plan-cache-"))
    rows: dict = {"no cache": [], "cold": [], "warm": []}
    try:
        for i in range(args.runs):
            cache = work / f"cache-{i}"
            for name, where in (("no cache", None), ("cold", cache), ("warm", cache)):
                rows[name].append(run(args.site, where, work / "out"))
            print(f"round {i + 1}: " + ", ".join(f"{k} {v[-1]['wall s']:.2f} s" for k, v in rows.items()), file=sys.stderr)
            shutil.rmtree(cache)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    digests = {r["plan.json"] for rs in rows.values() for r in rs}
    print(f"patrol plan --out {args.site}: {args.runs} runs each with no cache, a cold and a warm one, alternating (median; min-max)")
    for name, rs in rows.items():
        walls, peaks = [r["wall s"] for r in rs], [r["peak MB"] for r in rs]
        print(f"  {name}: wall {statistics.median(walls):.2f} s ({min(walls):.2f}-{max(walls):.2f}), "
              f"CPU {statistics.median(r['cpu s'] for r in rs):.2f} s (the process and the children it waited for), "
              f"peak {statistics.median(peaks):.0f} MB ({min(peaks):.0f}-{max(peaks):.0f})")
        stages = {k: statistics.median(r["stages"].get(k, 0.0) for r in rs) for k in rs[0]["stages"]}
        print("    stages: " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
    ratio = [w["wall s"] / c["wall s"] for c, w in zip(rows["cold"], rows["warm"])]
    print(f"  warm / cold, round by round: {', '.join(f'{r:.2f}' for r in ratio)}")
    print(f"  plan.json the same bytes in every run: {'yes' if len(digests) == 1 else 'NO: ' + ', '.join(sorted(digests))}")
    return 0 if len(digests) == 1 else 1


if __name__ == "__main__":
    sys.exit(main())
