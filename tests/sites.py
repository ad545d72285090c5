"""Small generated sites for tests (mission.site.sitegen), and copies of the demo site, written
into a temporary folder."""

from __future__ import annotations

import shutil
from pathlib import Path

import yaml

from mission.site import sitegen

DEMO = Path(__file__).resolve().parents[1] / "configs" / "sites" / "demo"


def make_site(folder: Path, width=80.0, height=50.0, points=8, robots=1, measures=False, **overrides) -> Path:
    """A generated site (``measures``: each point with what it measures); ``overrides`` replace
    top-level keys of the site YAML."""
    sitegen.main([str(folder), "--width-m", str(width), "--height-m", str(height), "--points", str(points),
                   "--robots", str(robots), "--name", "test-site", *(["--measures"] if measures else [])])
    path = folder / "site.yaml"
    if overrides:
        doc = _load(path)
        doc.update(overrides)
        _dump(path, doc)
    return path


def edit_site(path: Path, edit) -> Path:
    """Apply ``edit(doc)`` to the site YAML in place."""
    doc = _load(path)
    edit(doc)
    _dump(path, doc)
    return path


def _load(path: Path):
    """A site YAML read with libyaml's safe loader where it is built in (as the service reads it;
    several times faster than the pure-Python one, for the many edited sites of the suite)."""
    return yaml.load(path.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def _dump(path: Path, doc) -> None:
    path.write_text(yaml.dump(doc, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), sort_keys=False))


def fresh_copy(site_dir: Path, tmp_path: Path) -> Path:
    """A fresh copy of ``site_dir``'s site YAML beside its map, for one test to edit."""
    path = site_dir / f"site-{tmp_path.name}.yaml"
    path.write_text((site_dir / "site.yaml").read_text())
    return path


def traffic_site(folder: Path, layout: str, **planner) -> Path:
    """A small site of mission.site.sitegen's traffic layouts (``corridor`` or ``crossing``)."""
    sitegen.main([str(folder), "--layout", layout, "--name", f"test-{layout}"])
    path = folder / "site.yaml"
    if planner:
        edit_site(path, lambda d: d["planner"].update(planner))
    return path


def demo_copy(folder: Path, edit=None) -> Path:
    """The demo site (its site file, map and readings) copied into ``folder``, ``edit(doc)``
    applied to the site file."""
    for name in ("site.yaml", "map.yaml", "map.pgm"):
        shutil.copy(DEMO / name, folder / name)
    path = folder / "site.yaml"
    if edit is not None:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        edit(doc)
        path.write_text(yaml.safe_dump(doc, sort_keys=False, allow_unicode=True), encoding="utf-8")
    return path
