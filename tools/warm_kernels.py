#!/usr/bin/env python3
"""Compile the planner's kernels (numba, ``cache=True``) once, in one process, before the suite:
``make test`` runs it first, so that its four workers load the compiled kernels rather than
each compiling them at once on two cores (about 20 s of a core each, from a fresh clone).
Plans a small generated site and takes a cost matrix of 70 cells (the nearest-points search);
prints what it took.

    python tools/warm_kernels.py
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    t0 = time.perf_counter()
    from mission.planning.plan import plan_site
    from mission.site import sitegen
    from mission.site.loading import load_site

    import numpy as np

    from planner.distances import distance_matrix

    with tempfile.TemporaryDirectory() as tmp:
        sitegen.main([str(Path(tmp) / "warm"), "--width-m", "80", "--height-m", "50", "--points", "9", "--robots", "2"])
        site = load_site(Path(tmp) / "warm" / "site.yaml")
        plan_site(site)
        grid = next(iter(site.planning.values()))
        free = np.argwhere(~grid.occ)[:: max(1, int((~grid.occ).sum()) // 70)][:70]
        distance_matrix(grid, free[:, ::-1], nearest=32)  # (the nearest-points search: more than 64 cells)
    print(f"warm_kernels: the planner's kernels compiled or loaded in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
