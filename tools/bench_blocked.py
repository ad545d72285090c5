#!/usr/bin/env python3
"""A blockage drawn into a loaded site: ``mission.site.loading.blocked`` (around the blockage)
against the whole-site remake it replaced (keep-out maps, planning grids with the map's distance
transform, reach), alternated in one process on the same site, one 2 m square a run.

    python tools/bench_blocked.py SITE.yaml [--runs 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

from mission.site.loading import _keepout_maps, _planning_grids, _reach, blocked, load_site
from mission.site.models import ZoneConfig


def remade(site, blockages):
    """The site with ``blockages`` as the whole site made again would have it."""
    extra = tuple(ZoneConfig(id=f"blockage-{b}", kind="keepout", polygon=poly) for b, poly in blockages)
    cfg = site.config.model_copy(update={"zones": site.config.zones + extra})
    maps = _keepout_maps(cfg, site.grid)
    planning = _planning_grids(cfg, site.grid, maps)
    return replace(site, config=cfg, planning=planning, reach=_reach(cfg, planning, site.grid, maps), maps=maps)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    site = load_site(args.site)
    x0, y0, x1, y1 = site.grid.world_bounds
    whole, around = [], []
    for k in range(args.runs):
        x, y = x0 + (x1 - x0) * (k + 1) / (args.runs + 1), (y0 + y1) / 2
        poly = ((x, y), (x + 2.0, y), (x + 2.0, y + 2.0), (x, y + 2.0))
        for fn, out in ((remade, whole), (blocked, around)):
            t = time.perf_counter()
            fn(site, [(f"b{k}", poly)])
            out.append(time.perf_counter() - t)
            site.__dict__.pop("_blocked", None)  # (blocked keeps its sites per blockage set)
    for name, v in (("whole site remade", whole), ("around the blockage", around)):
        print(f"{name}: median {statistics.median(v):.2f} s ({', '.join(f'{s:.2f}' for s in v)})")


if __name__ == "__main__":
    main()
