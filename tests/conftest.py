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
