#!/usr/bin/env python3
"""Compile the planner's kernels (numba, ``cache=True``) once, before the suite: ``make test``
runs it first, so that its workers load the compiled kernels rather than each compiling them at
once on two cores (about 20 s of a core each, from a fresh clone).

The kernels compile in two processes side by side, one core each, each its own kernels (numba
keeps one cache file per kernel): the cost matrices' searches in a second process (``--part
distances``, the longest), the map's, the search's, the smoothing's, the timing's and the
ordering's here.
Then this process plans a small generated site whole: what the parts did not reach compiles
there, and the rest loads. Prints what it took.

    python tools/warm_kernels.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _distances() -> None:
    """The cost matrices' kernels (``planner.distances.warm``: a search per cell and the
    nearest-points search, on a small map of its own, no map kernel needed)."""
    from planner.distances import warm

    warm()


def _site(folder: Path):
    from mission.site import sitegen
    from mission.site.loading import load_site

    sitegen.main([str(folder / "warm"), "--width-m", "80", "--height-m", "50", "--points", "9", "--robots", "2"])
    return load_site(folder / "warm" / "site.yaml")


def _the_rest(site) -> None:
    """The map's kernels (in loading the site), then one robot's legs searched, smoothed and
    timed, and an order of a few points: every kernel of a plan but the cost matrices'."""
    import numpy as np

    from mission.planning.legs import Legs
    from mission.planning.ordering import Tour, order_points
    from mission.planning.plan import plan_robots

    robot, points = site.config.robots[0], list(site.config.inspection[:3])
    ones = np.ones((len(points) + 1, len(points) + 1))
    legs = Legs(site, [robot], points, [ones])
    legs.leg_s(0, 0, 1)
    plan_robots(site, [(robot, points, Tour(tuple(range(len(points))), 0.0, "warm"), None)], legs)
    order_points(ones * 3.0, True)


def main() -> int:
    t0 = time.perf_counter()
    here = [sys.executable, __file__, "--part", "distances"]
    beside = subprocess.Popen(here)
    with tempfile.TemporaryDirectory() as tmp:
        site = _site(Path(tmp))
        _the_rest(site)
        t1 = time.perf_counter()
        if beside.wait() != 0:
            print("warm_kernels: the cost matrices' part failed", file=sys.stderr)
            return 1
        t2 = time.perf_counter()
        from mission.planning.plan import plan_site

        plan_site(site)  # (the nearest-points search is ``planner.distances.warm``'s, in the other process)
    print(f"warm_kernels: the planner's kernels compiled or loaded in {time.perf_counter() - t0:.1f} s "
          f"(side by side {t2 - t0:.1f} s: the rest {t1 - t0:.1f} s, the cost matrices' until {t2 - t0:.1f} s; "
          f"a whole plan after them {time.perf_counter() - t2:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    if sys.argv[1:] == ["--part", "distances"]:
        _distances()
        sys.exit(0)
    sys.exit(main())
