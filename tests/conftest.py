"""Shared fixtures: where the reference data lives, and small helpers."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# The map cache (mission.site.cache_files) of the tests and of the commands they start: a
# folder of this session's (each xdist worker its own), removed at its end; never the user's.
_CACHE = tempfile.mkdtemp(prefix="patrol-test-cache-")
os.environ["PATROL_CACHE"] = _CACHE
atexit.register(shutil.rmtree, _CACHE, True)


def data_dir() -> Path:
    """The reference data: $PATROL_DATA, else ../shared/data beside the project."""
    return Path(os.environ.get("PATROL_DATA", ROOT.parent / "shared" / "data"))


def vda_validators(*names: str) -> dict:
    """Validators of the official VDA 5050 2.1.0 JSON schemas (``order``, ``state``, ...); the
    test skips, saying where it looked, when they are not there."""
    import json

    import jsonschema

    d = data_dir() / "vda5050-2.1.0"
    if not all((d / f"{name}.schema").is_file() for name in names):
        pytest.skip(f"official VDA 5050 schemas not found in {d}")
    return {name: jsonschema.Draft202012Validator(json.loads((d / f"{name}.schema").read_text())) for name in names}


@pytest.fixture(scope="session")
def movingai() -> Path:
    d = data_dir() / "movingai"
    if not (d / "arena.map").is_file():
        pytest.skip(f"MovingAI benchmark data not found in {d} (set PATROL_DATA or place ../shared/data beside the project)")
    return d


@pytest.fixture(scope="session")
def demo_map() -> Path:
    return ROOT / "configs" / "sites" / "demo" / "map.yaml"


def pytest_configure(config):
    config.addinivalue_line("markers", "long(seconds): a test that takes about this long on a worker of `make test` "
                                       "(dealt to the front of the workers' shares, see pytest_collection_modifyitems)")


def pytest_collection_modifyitems(config, items):
    """On xdist's workers, the tests marked ``long`` dealt to the fronts of the workers' first
    shares, the longest first to the share with the least so far. ``--dist worksteal`` hands
    the collection out in contiguous shares and steals from their ends: a long test near the
    end of a share starts late and ends after the others (the suite waited 15-20 s for such
    tests). Every worker orders the same collection the same way, as xdist requires."""
    workers = getattr(config, "workerinput", {}).get("workercount")
    marked = [(it.get_closest_marker("long").args[0], k, it) for k, it in enumerate(items) if it.get_closest_marker("long")]
    if not workers or workers < 2 or not marked:
        return
    long_ids = {id(it) for _s, _k, it in marked}
    rest = [it for it in items if id(it) not in long_ids]
    sizes, left = [], len(items)
    for i in range(workers):  # (the first shares' sizes, as the scheduler cuts them)
        sizes.append(left // (workers - i))
        left -= sizes[-1]
    fronts, load = [[] for _ in range(workers)], [0.0] * workers
    for seconds, _k, it in sorted(marked, key=lambda m: (-m[0], m[1])):
        w = min(range(workers), key=lambda i: (load[i], i))
        fronts[w].append(it)
        load[w] += seconds
    ordered = []
    for front, size in zip(fronts, sizes):
        ordered += front
        take = max(0, size - len(front))
        ordered += rest[:take]
        del rest[:take]
    items[:] = ordered + rest
