"""The fuzzing campaign's hostile site files (no service): ``fuzz_site_files`` loads hostile
variants of a site file and counts how each was taken. ``tools/fuzz_link.py --every-surface``
runs it after ``mission.sim.fuzz_campaign.fuzz_every``.
"""

from __future__ import annotations

import random
import shutil
import tempfile
import time
from collections import Counter
from pathlib import Path

from mission.errors import UsageError
from mission.site.loading import load_site
from mission.sim.mutations import hostile_site
from planner import ConfigError


def fuzz_site_files(site_path, n: int = 10_000, seed: int = 1, log=print) -> Counter:
    """``n`` hostile variants of the site file ``site_path`` (``mission.sim.mutations.hostile_site``),
    each loaded by ``mission.site.loading.load_site`` from a folder beside a copy of its map: loaded,
    or refused with a ConfigError / UsageError naming the file; anything else is counted as
    escaped, with its type. Also the slowest load."""
    site_path = Path(site_path)
    text = site_path.read_text()
    rng = random.Random(seed)
    out: Counter = Counter()
    worst = (0.0, "")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for f in site_path.parent.iterdir():
            if f.is_file() and f != site_path:
                shutil.copy(f, folder / f.name)
        path = folder / "site.yaml"
        load_site(site_path)
        for i in range(n):
            kind, data = hostile_site(text, rng)
            path.write_bytes(data)
            t0 = time.monotonic()
            try:
                load_site(path)
                out["loaded"] += 1
            except (ConfigError, UsageError) as exc:
                out["refused naming the file" if str(path) in str(exc) else "refused NOT naming the file"] += 1
            except Exception as exc:  # what the fuzzing looks for
                out[f"ESCAPED {type(exc).__name__} ({kind})"] += 1
                log(f"site file {kind}: {type(exc).__name__}: {str(exc)[:200]}")
            worst = max(worst, (time.monotonic() - t0, kind))
            if (i + 1) % 1000 == 0:
                log(f"site files: {i + 1}/{n}: " + ", ".join(f"{k} {v}" for k, v in out.items()))
    out[f"slowest {worst[0]:.2f} s ({worst[1]})"] = 1
    return out
