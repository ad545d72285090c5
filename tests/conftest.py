"""Shared fixtures: where the reference data lives, and small helpers."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def data_dir() -> Path:
    """The reference data: $PATROL_DATA, else ../shared/data beside the project."""
    return Path(os.environ.get("PATROL_DATA", ROOT.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def movingai() -> Path:
    d = data_dir() / "movingai"
    if not (d / "arena.map").is_file():
        pytest.skip(f"MovingAI benchmark data not found in {d} (set PATROL_DATA or place ../shared/data beside the project)")
    return d


@pytest.fixture(scope="session")
def demo_map() -> Path:
    return ROOT / "configs" / "sites" / "demo" / "map.yaml"
