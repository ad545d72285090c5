#!/usr/bin/env python3
"""Plan many yards of other layouts (``mission.site.yards``: a wall with gates, staggered bays,
points beside equipment, several docks, unequal robots) at 5 cm and 10 cm, and say how each
ended: planned, refused (by the site's check or by the planner, with the message), or crashed
(a traceback: a defect). The suite's hypothesis test plans a few; this runs many.

    python tools/fuzz_yards.py [--yards 200] [--seed 0] [--points 12] [--keep DIR] [--json]

Exit 1 when any yard crashed; ``--keep DIR`` keeps the crashed yards' files there (to plan
again with ``patrol plan DIR/yard-SEED/site.yaml``).
"""

from __future__ import annotations

import argparse
import json
import random
import re
import shutil
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

from tqdm import tqdm

from mission.errors import ConfigError, PlanningError
from mission.planning.plan import plan_site
from mission.site.loading import load_site
from mission.site.yards import random_yard, write_yard


def one(seed: int, resolution: float, points: int, folder: Path) -> dict:
    """Plan the yard of ``seed``: {seed, resolution, outcome, seconds, detail}."""
    spec = random_yard(random.Random(seed), resolution, max_points=points)
    path = write_yard(spec, folder / f"yard-{seed}")
    t0 = time.perf_counter()
    row = {"seed": seed, "resolution": resolution, "robots": len(spec.robots), "points": len(spec.points)}
    try:
        plan = plan_site(load_site(path))
        row |= {"outcome": "planned", "detail": f"{len(plan.limits.unserved)} unserved"}
    except ConfigError as exc:
        row |= {"outcome": "refused by the site check", "detail": str(exc).replace(str(path), "site.yaml")}
    except PlanningError as exc:
        row |= {"outcome": "refused by the planner", "detail": str(exc).replace(str(path), "site.yaml")}
    except Exception:  # (what the tool is for: a crash is reported, the run goes on)
        row |= {"outcome": "crashed", "detail": traceback.format_exc(limit=-4)}
    return row | {"seconds": round(time.perf_counter() - t0, 2), "path": str(path)}


def summary(rows: list[dict]) -> dict:
    by = Counter(r["outcome"] for r in rows)
    kinds = Counter(re.sub(r"-?\d+(\.\d+)?", "#", r["detail"].split(": ", 2)[-1])[:90] for r in rows if r["outcome"].startswith("refused"))
    slowest = max(rows, key=lambda r: r["seconds"]) if rows else None
    return {"yards": len(rows), "outcomes": dict(by), "refusals": dict(kinds.most_common(8)),
            "slowest": {k: slowest[k] for k in ("seed", "resolution", "seconds")} if slowest else None,
            "crashed": [{k: r[k] for k in ("seed", "resolution", "detail")} for r in rows if r["outcome"] == "crashed"],
            "refused_by_the_planner": [{k: r[k] for k in ("seed", "resolution", "detail")} for r in rows if r["outcome"] == "refused by the planner"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--yards", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0, help="the first yard's seed (the yards are seeds SEED, SEED+1, ...)")
    ap.add_argument("--points", type=int, default=12, help="at most this many points a yard")
    ap.add_argument("--keep", type=Path, help="copy the crashed yards here")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        rows = [one(s, 0.05 if s % 2 else 0.1, args.points, Path(tmp))
                for s in tqdm(range(args.seed, args.seed + args.yards), desc="yards", unit="yard", file=sys.stderr)]
        if args.keep:
            for r in rows:
                if r["outcome"] == "crashed":
                    shutil.copytree(r["path"], args.keep / Path(r["path"]).name, dirs_exist_ok=True)
    out = summary(rows)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{out['yards']} yards: " + ", ".join(f"{n} {k}" for k, n in sorted(out["outcomes"].items())))
        for kind, n in out["refusals"].items():
            print(f"  {n:4d} refused: {kind}")
        for r in out["refused_by_the_planner"]:  # (the site check passed: the planner should have been able to)
            print(f"refused by the planner, seed {r['seed']} at {r['resolution']} m: {r['detail']}")
        for c in out["crashed"]:
            print(f"CRASHED seed {c['seed']} at {c['resolution']} m:\n{c['detail']}")
        print(f"slowest: seed {out['slowest']['seed']} at {out['slowest']['resolution']} m, {out['slowest']['seconds']} s")
    return 1 if out["crashed"] else 0


if __name__ == "__main__":
    sys.exit(main())
