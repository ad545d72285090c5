#!/usr/bin/env python3
"""How large a mission's record is once it is opened: the site is planned, a ``MissionLog``
opened on the plan (inputs, attachments, the map grid, the zones, the first plan) and closed,
and its size printed.

    python tools/record_size.py configs/sites/demo/site.yaml
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site", help="site YAML")
    args = ap.parse_args(argv)
    from mission.audit.log import MissionLog
    from mission.planning.plan import plan_site
    from mission.site.loading import load_site

    plan = plan_site(load_site(args.site))
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        log = MissionLog(tmp, plan)
        log.close()
        (path,) = Path(tmp).rglob("*.mcap")
        print(f"{args.site}: record of {path.stat().st_size} bytes once opened ({time.perf_counter() - t:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
