#!/usr/bin/env python3
"""Where loading a site goes, and what a cache of the map's derived arrays would save
(issue 37, item 1): each step of ``load_site`` timed in a fresh process (the imports, the map
read, the compiled kernels' first load, the exact distance transform, the planning grids,
their connected components, the checks), then, for the arrays a cache would keep, a verified
read of them from disk (``np.load`` of an uncompressed ``.npy`` and a BLAKE2b check of its
bytes; and as the cache reads them, mapped and checked with xxh3-128) against making them
again; and ``load_site`` from a cold and a warm cache (``mission.site.cache_files``).

    python tools/bench_site_load.py SITE.yaml [--runs 3]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mission.site import cache as rules


def steps(site_path: str, cache_dir: str) -> dict:
    """One cold run of the steps, in this process: seconds each (``cache_dir``: an empty folder)."""
    out, t = {}, time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t
        now = time.perf_counter()
        out[name] = round(now - t, 3)
        t = now

    import yaml

    from mission.site import loading
    from planner.grid import load_map
    lap("imports")
    grid = load_map(Path(site_path).parent / yaml.safe_load(Path(site_path).read_text())["map"])
    lap("map read")
    from planner.grid import Grid
    Grid.from_array(np.zeros((8, 8), dtype=bool)).clearance_m
    lap("compiled kernels' first load")
    grid.clearance_m
    lap("clearance (exact EDT)")
    loading.load_site(site_path, cache=False)
    lap("load_site (again: the planning grids, components, checks)")
    loading.load_site(site_path, cache=cache_dir)
    lap("load_site from a cold cache (made, and written)")
    loading.load_site(site_path, cache=cache_dir)
    lap("load_site from a warm cache (read back, checked)")
    return out


def ready(site_path: str, cache_dir: str | None) -> dict:
    """In this (fresh) process: ``load_site`` with the cache ``cache_dir`` (None: none), then
    the planner's first search (what a plan pays next whatever the cache: numba's first kernel);
    wall and CPU seconds of each."""
    w0, c0 = time.perf_counter(), time.process_time()
    from mission.site.loading import load_site

    load_site(site_path, cache=cache_dir or False)
    w1, c1 = time.perf_counter(), time.process_time()
    from planner.grid import Grid
    from planner.search import plan_path

    plan_path(Grid.from_array(np.zeros((8, 8), dtype=bool)), (0, 0), (7, 7))
    w2, c2 = time.perf_counter(), time.process_time()
    return {"load_site s": w1 - w0, "first search s": w2 - w1, "ready s": w2 - w0, "ready cpu s": c2 - c0}


def side_by_side(site_path: str, runs: int) -> None:
    """``ready`` with no cache and with a warm one, alternating, each in a fresh process."""
    with tempfile.TemporaryDirectory() as cache_dir:
        from mission.site.loading import load_site

        load_site(site_path, cache=cache_dir)  # (filled once)
        rows: dict = {"no cache": [], "warm cache": []}
        for _ in range(runs):
            for name, where in (("no cache", ""), ("warm cache", cache_dir)):
                rows[name].append(json.loads(subprocess.run([sys.executable, __file__, site_path, "--case", "ready", "--cache-dir", where],
                                                            check=True, capture_output=True, text=True).stdout))
    print(f"a fresh process, load_site then the first search (median of {runs}, alternating):")
    for name, rs in rows.items():
        print(f"  {name}: " + ", ".join(f"{k} {statistics.median(r[k] for r in rs):.3f}" for k in rs[0]))


def edits(site_path: str, runs: int) -> None:
    """``load_site`` in a fresh process from a warm cache: of the same site, of the site with a
    point moved (only the checks made again), with a robot's radius changed (its planning grid,
    components and the checks made again); alternating."""
    import yaml

    site = Path(site_path)
    code = "import sys, time; t = time.perf_counter(); from mission.site.loading import load_site; load_site(sys.argv[1], cache=sys.argv[2]); print(time.perf_counter() - t)"

    def once(path, cache_dir) -> float:
        return float(subprocess.run([sys.executable, "-c", code, str(path), cache_dir], capture_output=True, text=True, check=True).stdout)

    def edited(name: str, edit) -> Path:
        doc = yaml.safe_load(site.read_text())
        edit(doc)
        path = site.with_name(f".bench-{name}.yaml")  # (beside it: the map's path is relative)
        path.write_text(yaml.safe_dump(doc, sort_keys=False))
        return path

    rows: dict = {"the same site": [], "a point moved": [], "a robot's radius changed": []}
    with tempfile.TemporaryDirectory() as cache_dir:
        once(site, cache_dir)
        try:
            for i in range(runs):
                moved = edited(f"moved-{i}", lambda d: d["inspection"][0]["pose"].__setitem__(0, d["inspection"][0]["pose"][0] + 0.01 * (i + 1)))
                wider = edited(f"radius-{i}", lambda d: d["robots"][0].__setitem__("radius", d["robots"][0]["radius"] + 0.01 * (i + 1)))
                for name, path in zip(rows, (site, moved, wider)):
                    rows[name].append(once(path, cache_dir))
        finally:
            for p in site.parent.glob(".bench-*.yaml"):
                p.unlink()
    print(f"load_site from a warm cache in a fresh process, imports included (median of {runs}, alternating):")
    for name, seconds in rows.items():
        print(f"  {name}: {statistics.median(seconds):.2f} s")


def cached_read(arrays: dict) -> dict:
    """Seconds to write each array and to read it back verified, as a cache would."""
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, arr in arrays.items():
            path = Path(tmp) / f"{name}.npy"
            np.save(path, arr)
            digest = hashlib.blake2b(memoryview(np.ascontiguousarray(arr)).cast("B"), digest_size=16).hexdigest()
            t0 = time.perf_counter()
            back = np.load(path, allow_pickle=False)
            same = hashlib.blake2b(memoryview(back).cast("B"), digest_size=16).hexdigest() == digest
            t1 = time.perf_counter()
            quick = rules.digest(arr)
            t2 = time.perf_counter()
            mapped = np.load(path, mmap_mode="r", allow_pickle=False).view(np.ndarray)
            same = same and rules.digest(mapped) == quick
            out[name] = {"MB": round(arr.nbytes / 1e6), "verified read s": round(t1 - t0, 3),
                         "xxh3 mapped read s": round(time.perf_counter() - t2, 3), "same": same}
    return out


def derived(site_path: str) -> dict:
    """The derived arrays of the site and the seconds each took to make (kernels warm)."""
    from scipy import ndimage

    from mission.site.loading import load_site
    from planner.grid import load_map

    site = load_site(site_path, cache=False)
    grid = load_map(site.path.parent / site.config.map)
    t0 = time.perf_counter()
    clearance = grid.clearance_m
    t1 = time.perf_counter()
    pg = next(iter(site.planning.values()))
    labels, _ = ndimage.label(~pg.occ)
    t2 = time.perf_counter()
    return {"arrays": {"clearance": clearance, "components": labels}, "made s": {"clearance": round(t1 - t0, 3), "components": round(t2 - t1, 3)}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--cache-dir", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.case == "ready":
        print(json.dumps(ready(args.site, args.cache_dir or None)))
        return 0
    if args.case == "steps":
        with tempfile.TemporaryDirectory() as cache_dir:
            print(json.dumps(steps(args.site, cache_dir)))
        return 0
    runs = [json.loads(subprocess.run([sys.executable, __file__, args.site, "--case", "steps"], check=True, capture_output=True,
                                      text=True).stdout) for _ in range(args.runs)]
    print(f"load_site of {args.site}, each step in a fresh process (median of {args.runs}):")
    for name in runs[0]:
        print(f"  {name}: {statistics.median(r[name] for r in runs):.3f} s")
    made = derived(args.site)
    read = cached_read(made["arrays"])
    side_by_side(args.site, args.runs)
    edits(args.site, args.runs)
    for name, row in read.items():
        print(f"  {name}: made {made['made s'][name]:.3f} s; a verified read of its {row['MB']} MB {row['verified read s']:.3f} s "
              f"(np.load + BLAKE2b), {row['xxh3 mapped read s']:.3f} s (mapped + xxh3-128, as mission.site.cache_files reads it)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
