"""mission.site.cache and cache_files: a site loaded from a cold and a warm cache plans the same,
bit for bit; a corrupt, truncated or foreign entry is made again (one line said) and the plan is
still the same; a changed map, radius or point is a new entry of what it changes only; a failed
write leaves no entry behind; the folder keeps under its bound. On real maps and real files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mission.planning.plan import plan_site
from mission.site import cache as rules
from mission.site.cache_files import MapCache
from mission.site.loading import load_site
from tests.disks import small_tmpfs
from tests.sites import edit_site, make_site

KEEPOUT = {"id": "works", "kind": "keepout", "robots": ["dog-1"], "polygon": [[1.0, 1.0], [3.0, 1.0], [3.0, 2.0], [1.0, 2.0]]}


@pytest.fixture(scope="module")
def site_dir(tmp_path_factory):
    """A generated site of two robots, a keep-out zone for one of them (so each kind of entry is made)."""
    folder = tmp_path_factory.mktemp("cached-site")
    make_site(folder, points=6, robots=2, zones=[KEEPOUT])
    return folder


@pytest.fixture(scope="module")
def reference(site_dir):
    """The plan with no cache at all."""
    return plan_site(load_site(site_dir / "site.yaml", cache=False)).to_json()


def cache(folder, lines=None) -> MapCache:
    return MapCache(folder, min_cells=0, say=(lines.append if lines is not None else _no_line))


def _no_line(line):
    raise AssertionError(f"nothing should be said, but: {line}")


def kinds(folder: Path) -> dict:
    out: dict = {}
    for d in folder.iterdir():
        out.setdefault(d.name.rpartition("-")[0], set()).add(d.name)
    return out


def test_cold_and_warm_caches_give_the_same_plan(site_dir, reference, tmp_path):
    store = cache(tmp_path)
    cold = plan_site(load_site(site_dir / "site.yaml", cache=store)).to_json()
    assert set(kinds(tmp_path)) == {"map", "clearance", "planning", "components", "checks"}
    for d in tmp_path.iterdir():
        os.utime(d, (1, 1))
    warm_site = load_site(site_dir / "site.yaml", cache=store)
    assert all(d.stat().st_mtime > 1 for d in tmp_path.iterdir() if not d.name.startswith("components"))  # (each read, and checked)
    assert warm_site.reach == load_site(site_dir / "site.yaml", cache=False).reach
    assert cold == reference == plan_site(warm_site).to_json()


def _flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) * 2 // 3] ^= 0x10
    path.write_bytes(bytes(data))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _foreign(path: Path) -> None:  # a sound manifest, of another version
    body = {**json.loads(path.read_bytes())["body"], "version": "substation-patrol 0.0.1"}
    path.write_text(json.dumps({"body": body, "xxh3_128": rules.key_of(json.dumps(body, sort_keys=True, separators=(",", ":")))}))


def _values(path: Path) -> None:  # a byte of the checks' values changed, the JSON still valid
    path.write_bytes(path.read_bytes().replace(b'"dog-1"', b'"dog-2"', 1))


@pytest.mark.parametrize("kind, name, spoil, why", [
    ("map", "clearance.npy", _flip, "clearance does not match its digest"),
    ("clearance", "clearance.npy", _truncate, "clearance.npy cannot be read"),
    ("planning", "occ.npy", _flip, "occ does not match its digest"),
    ("map", "manifest.json", _foreign, "it is of another version"),
    ("checks", "manifest.json", _values, "its manifest does not match its digest"),
    ("map", "manifest.json", lambda p: p.unlink(), "its manifest is missing"),
])
def test_a_spoilt_entry_is_made_again(site_dir, reference, tmp_path, kind, name, spoil, why):
    load_site(site_dir / "site.yaml", cache=cache(tmp_path))
    (entry,) = kinds(tmp_path)[kind] if kind != "planning" else sorted(kinds(tmp_path)[kind])[:1]
    spoil(tmp_path / entry / name)
    lines: list = []
    site = load_site(site_dir / "site.yaml", cache=cache(tmp_path, lines))
    assert len(lines) == 1 and entry in lines[0] and why in lines[0] and "made again" in lines[0], lines
    assert plan_site(site).to_json() == reference
    load_site(site_dir / "site.yaml", cache=cache(tmp_path))  # (and it was written again, sound: nothing said)


def test_what_changes_makes_a_new_entry_of_what_depends_on_it(site_dir, tmp_path):
    store = cache(tmp_path)
    site = site_dir / "site.yaml"
    load_site(site, cache=store)
    before = kinds(tmp_path)
    edited = site_dir / "moved.yaml"
    edited.write_text(site.read_text())
    edit_site(edited, lambda d: d["inspection"][0].update(dwell=d["inspection"][0]["dwell"] + 1,
                                                         pose=[d["inspection"][0]["pose"][0] + 0.05, *d["inspection"][0]["pose"][1:]]))
    load_site(edited, cache=store)
    after = kinds(tmp_path)
    assert {k: after[k] - before[k] for k in after} == {k: set() for k in after} | {"checks": after["checks"] - before["checks"]}
    assert len(after["checks"]) == 2  # (a point moved: only the points checked again, on the kept grids)
    edit_site(edited, lambda d: d["robots"][1].update(radius=d["robots"][1]["radius"] + 0.05))
    load_site(edited, cache=store)
    bigger = kinds(tmp_path)
    assert bigger["map"] == before["map"] and bigger["clearance"] == before["clearance"]
    assert len(bigger["planning"] - after["planning"]) == 1 and len(bigger["components"] - after["components"]) == 1
    from PIL import Image

    with Image.open(site_dir / "map.pgm") as im:
        pixels = np.array(im)
    pixels[0, 0] = 0 if pixels[0, 0] else 254  # (a corner cell, far from every pose)
    Image.fromarray(pixels).save(site_dir / "map.pgm")
    try:
        load_site(site, cache=store)
    finally:
        pixels[0, 0] = 0 if pixels[0, 0] else 254
        Image.fromarray(pixels).save(site_dir / "map.pgm")
    assert len(kinds(tmp_path)["map"]) == 2


def test_a_failed_write_leaves_no_entry(site_dir, reference, tmp_path):
    """On a tmpfs too small for the map's entry: the write fails for want of space (the real
    error), the site still loads and plans the same, and no entry nor temporary folder is left."""
    mnt = small_tmpfs(tmp_path / "small", "128k")
    try:
        lines: list = []
        site = load_site(site_dir / "site.yaml", cache=cache(mnt, lines))
        assert len(lines) == 1 and "not written" in lines[0], lines  # (said once, not for each entry)
        assert not any(d.name.startswith((".tmp-", "map-", "clearance-")) for d in mnt.iterdir())
        assert all((d / "manifest.json").is_file() for d in mnt.iterdir())  # (what fitted is whole)
        assert plan_site(site).to_json() == reference
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_what_a_killed_writer_left_is_never_read_and_is_removed(site_dir, tmp_path):
    load_site(site_dir / "site.yaml", cache=cache(tmp_path))
    (entry,) = kinds(tmp_path)["map"]
    left = tmp_path / ".tmp-killed"
    (tmp_path / entry).rename(left)  # (a whole entry's files, never renamed into place)
    os.utime(left, (1, 1))
    lines: list = []
    load_site(site_dir / "site.yaml", cache=cache(tmp_path, lines))
    assert lines == [] and not left.exists() and entry in kinds(tmp_path)["map"]


def test_the_folder_keeps_under_its_bound(site_dir, tmp_path):
    store = cache(tmp_path)
    load_site(site_dir / "site.yaml", cache=store)
    one = sum(size for _n, _t, size in store.entries())
    small = MapCache(tmp_path, max_bytes=one // 2, min_cells=0, say=_no_line)
    load_site(site_dir / "site.yaml", cache=small)  # (read: nothing written, nothing removed)
    assert sum(size for _n, _t, size in small.entries()) == one
    edited = site_dir / "bound.yaml"
    edited.write_text((site_dir / "site.yaml").read_text())
    edit_site(edited, lambda d: d["robots"][0].update(radius=d["robots"][0]["radius"] + 0.05))
    load_site(edited, cache=small)
    assert sum(size for _n, _t, size in small.entries()) <= one // 2
    assert "checks" in kinds(tmp_path) and len(kinds(tmp_path)["checks"]) == 1  # (the newest stays)


def test_pruning_removes_the_least_recently_used_first():
    entries = [("a", 3.0, 50), ("b", 1.0, 50), ("c", 2.0, 50), ("d", 4.0, 50)]
    assert rules.to_prune(entries, 100) == ["b", "c"]
    assert rules.to_prune(entries, 100, keep={"b"}) == ["c", "a"]
    assert rules.to_prune(entries, 200) == []


def test_keys_and_labels():
    assert rules.key_of("ab", "c") != rules.key_of("a", "bc") != rules.key_of("abc")
    labels = np.array([[0, 1], [2, 300]], dtype=np.int32)
    narrow = rules.narrowest_labels(labels)
    assert narrow.dtype == np.uint16 and np.array_equal(narrow, labels)
    assert rules.narrowest_labels(labels % 200).dtype == np.uint8


@pytest.mark.long(23)
def test_plan_on_the_command_line_keeps_its_entries_in_the_folder_given(tmp_path):
    """``patrol plan --cache DIR`` keeps a map of a million cells in DIR (not in $PATROL_CACHE);
    ``--no-cache`` keeps nothing, and plans the same."""
    site = make_site(tmp_path / "site", width=100.0, height=100.0, points=3, robots=1)
    env = {**os.environ, "PATROL_CACHE": str(tmp_path / "elsewhere")}

    def plan(*extra) -> str:
        done = subprocess.run([sys.executable, "-m", "mission.cli", "plan", str(site), "--json", "--out", str(tmp_path / "out"), *extra],
                              capture_output=True, text=True, env=env, timeout=600)
        assert done.returncode == 0, done.stderr
        return done.stdout

    first = plan("--cache", str(tmp_path / "kept"))
    kept = kinds(tmp_path / "kept")
    assert set(kept) == {"map", "planning", "components", "checks"}
    assert plan("--no-cache") == first
    assert kinds(tmp_path / "kept") == kept and not (tmp_path / "elsewhere").exists()


def test_where_the_cache_is(tmp_path, monkeypatch):
    """``--cache DIR`` (a folder given), else $PATROL_CACHE, else the user's cache folder as
    platformdirs finds it ($XDG_CACHE_HOME on Linux); off with False or PATROL_CACHE=off."""
    from mission.site.cache_files import opened

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("PATROL_CACHE", raising=False)
    assert opened(True).root == tmp_path / "xdg" / "substation-patrol"
    monkeypatch.setenv("PATROL_CACHE", str(tmp_path / "env"))
    assert opened(True).root == tmp_path / "env" and opened(str(tmp_path / "given")).root == tmp_path / "given"
    monkeypatch.setenv("PATROL_CACHE", "off")
    assert opened(True) is None and opened(False) is None and opened(str(tmp_path / "given")).root == tmp_path / "given"


def test_entries_are_made_for_everyone_the_umask_lets_read_them(site_dir, tmp_path):
    """A cache shared by several users (``PATROL_CACHE`` on a group folder): each entry is made
    with the umask's modes, as any folder, not a private temporary folder's 0700 (the others
    would take it for one torn and make it again on every run)."""
    before = os.umask(0o022)
    try:
        load_site(site_dir / "site.yaml", cache=cache(tmp_path))
    finally:
        os.umask(before)
    entries = [d for d in tmp_path.iterdir() if d.is_dir()]
    assert entries
    for d in entries:
        assert d.stat().st_mode & 0o777 == 0o755, (d, oct(d.stat().st_mode))
        assert all(f.stat().st_mode & 0o777 == 0o644 for f in d.iterdir()), d
