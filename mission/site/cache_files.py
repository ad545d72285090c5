"""The cache's files: where it lives, an entry read back and checked (``mission.site.cache``),
an entry written so that no half-written one is ever read, the folder kept under its size; and
``Derived``, what ``load_site`` asks of it: the map, its keep-out maps' clearances, the planning
grids, their components and the points' checks, each read back or made and kept.

Where: ``--cache DIR``, else ``$PATROL_CACHE``, else the user's cache folder (platformdirs:
``$XDG_CACHE_HOME/substation-patrol``, ``~/.cache/substation-patrol``); ``PATROL_CACHE=off`` (or
``--no-cache``) turns it off. It keeps at most ``$PATROL_CACHE_GB`` (2) GB, the least recently
used entries removed first. An entry is a folder ``<kind>-<key>`` of ``.npy`` arrays and a
``manifest.json``, written in a temporary folder and renamed into place whole.
"""

from __future__ import annotations

import functools
import json
import os
import secrets
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from mission.site import cache as rules

ENV = "PATROL_CACHE"  # a folder, or "off"
ENV_GB = "PATROL_CACHE_GB"
MAX_GB = 2.0
MIN_CELLS = 1_000_000  # smaller maps are made again faster than they are read and checked: not written
STALE_S = 3600.0  # a temporary folder this old is what a killed writer left


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


class MapCache:
    """A cache folder. ``min_cells``: maps with fewer cells are looked up but not written;
    ``say``: where the one line about an entry made again goes (stderr)."""

    def __init__(self, root, max_bytes: int | None = None, min_cells: int = MIN_CELLS, say=_stderr):
        self.root = Path(root)
        self.max_bytes = int(max_bytes if max_bytes is not None else _max_gb() * 1e9)
        self.min_cells = min_cells
        self.say = say
        self.unwritable = False  # (a folder that cannot be written is said once, not for every entry)

    def key(self, kind: str, *parts) -> str:
        return rules.key_of(rules.FORMAT, _version(), kind, *parts)

    def entry(self, kind: str, key: str, make, cells: int | None = None) -> tuple[dict, dict]:
        """(arrays, values) of the entry ``kind``/``key``: read back and checked, else
        ``make()``'s, written if its map has ``min_cells`` (``cells``, else its largest array's)."""
        got = self._read(kind, key)
        if got is not None:
            return got
        arrays, values = make()
        if (cells if cells is not None else max((a.size for a in arrays.values()), default=0)) >= self.min_cells:
            self._write(kind, key, arrays, values)
        return arrays, values

    def _read(self, kind: str, key: str):
        where = self.root / f"{kind}-{key}"
        if not where.is_dir():
            return None
        try:
            body, why = rules.read_manifest((where / "manifest.json").read_bytes(), kind, key, _version())
        except PermissionError as exc:
            body, why = None, f"its manifest cannot be read ({exc.strerror})"
        except OSError:
            body, why = None, "its manifest is missing"
        arrays = {}
        for name, spec in (body or {}).get("arrays", {}).items():
            try:
                # (mapped, not copied: a fifth of the time; every byte is still read once, by the check)
                arrays[name] = np.load(where / f"{name}.npy", mmap_mode="r", allow_pickle=False).view(np.ndarray)
            except (OSError, ValueError, EOFError) as exc:
                why = f"{name}.npy cannot be read ({str(exc)[:80]})"
                break
            why = rules.array_problem(name, arrays[name], spec)
            if why:
                break
        if why:
            self.say(f"cache: {where}: {why}; made again")
            shutil.rmtree(where, ignore_errors=True)
            return None
        try:
            os.utime(where)  # (last used: the pruning keeps what is used)
        except OSError:
            pass
        return arrays, body["values"]

    def _write(self, kind: str, key: str, arrays: dict, values: dict) -> None:
        where = self.root / f"{kind}-{key}"
        tmp = None
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            # (made as any folder, under the umask: mkdtemp's 0700 would keep the entry from the
            # other users of a shared cache, who would take it for one torn and make it again)
            tmp = self.root / f".tmp-{os.getpid()}-{secrets.token_hex(8)}"
            tmp.mkdir()
            for name, arr in arrays.items():
                np.save(tmp / f"{name}.npy", arr, allow_pickle=False)
            # the manifest last, and the folder renamed whole: no reader sees a part of an entry
            # (one torn by a crash after the rename fails its digests, and is made again)
            (tmp / "manifest.json").write_bytes(rules.manifest(kind, key, _version(), arrays, values))
            try:
                tmp.rename(where)
            except OSError:
                if not where.is_dir():  # (else another process wrote it first: the same entry)
                    raise
        except OSError as exc:
            if not self.unwritable:
                self.say(f"cache: {where} not written ({exc}); going on without it")
            self.unwritable = True
        finally:
            if tmp is not None and tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        self.prune(keep={where.name})

    def entries(self) -> list:
        """(name, last used, bytes) of each entry in the folder."""
        out = []
        for d in self._folders():
            if d.name.startswith(".tmp-"):
                continue
            try:
                out.append((d.name, d.stat().st_mtime, sum(f.stat().st_size for f in d.iterdir())))
            except OSError:
                continue
        return out

    def prune(self, keep=()) -> None:
        """Remove the least recently used entries beyond ``max_bytes``, and what killed writers left."""
        now = time.time()
        for d in self._folders():
            try:
                if d.name.startswith(".tmp-") and now - d.stat().st_mtime > STALE_S:
                    shutil.rmtree(d, ignore_errors=True)
            except OSError:
                continue
        for name in rules.to_prune(self.entries(), self.max_bytes, keep):
            shutil.rmtree(self.root / name, ignore_errors=True)

    def _folders(self) -> list:
        try:
            return [d for d in self.root.iterdir() if d.is_dir() and (d.name.startswith(".tmp-") or _entry_name(d.name))]
        except OSError:
            return []


def _entry_name(name: str) -> bool:
    kind, _, key = name.rpartition("-")
    return bool(kind) and len(key) == 32 and all(c in "0123456789abcdef" for c in key)


def _max_gb() -> float:
    text = os.environ.get(ENV_GB, "")
    try:
        return float(text) if text else MAX_GB
    except ValueError:
        return MAX_GB


def opened(cache) -> MapCache | None:
    """The cache ``load_site`` was asked for: True for the default (``$PATROL_CACHE``, else the
    user's cache folder), False or None for none, a folder, or a MapCache."""
    if isinstance(cache, MapCache) or not cache:
        return cache or None
    if cache is True:
        env = os.environ.get(ENV, "")
        if env.lower() == "off":
            return None
        if env:
            return MapCache(env)
        import platformdirs

        return MapCache(platformdirs.user_cache_dir("substation-patrol"))
    return MapCache(cache)


@functools.cache
def _version() -> str:
    """The package's version and the digest of the source that derives what is kept (a
    checkout's edits change it without a release), with the libraries' versions that make it."""
    from importlib import metadata

    import planner

    versions = []
    for dist in ("substation-patrol", "numpy", "scipy", "pillow"):
        try:
            versions.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{dist} unknown")
    here, plan = Path(__file__).parent, Path(planner.__file__).parent
    sources = [plan / "grid.py", plan / "smooth.py", plan / "polygons.py", here / "loading.py", here / "cache.py", Path(__file__)]
    try:
        source = rules.key_of(*(p.read_bytes() for p in sources))[:16]
    except OSError:  # (installed without its source: the versions alone)
        source = "unknown"
    return ", ".join(versions) + ", source " + source


def map_sources(map_path: Path) -> list | None:
    """The bytes a map is made from (a ROS map's YAML and image, a MovingAI file), or None when
    they cannot be read as such (``load_map`` then says why)."""
    try:
        if map_path.suffix.lower() == ".map":
            return [b"movingai", map_path.read_bytes()]
        if map_path.suffix.lower() not in (".yaml", ".yml"):
            return None
        text = map_path.read_bytes()
        image = yaml.safe_load(text).get("image")
        image_path = Path(image) if Path(image).is_absolute() else map_path.parent / image
        return [b"ros", text, image_path.read_bytes()]
    except (OSError, ValueError, TypeError, AttributeError, yaml.YAMLError):
        return None


class Derived:
    """What ``load_site`` derives from a site's map, read from ``store`` or made and kept there
    (``store`` None: made every time). It remembers what each grid it gave was made from, so
    that what is made from that grid is keyed by it."""

    def __init__(self, store: MapCache | None):
        self.store = store
        self.keys: dict = {}  # id(grid) -> the key of the entry it came from

    def map(self, map_path: Path):
        """The map, its clearance made or read back."""
        from planner.grid import Grid, load_map

        sources = map_sources(map_path) if self.store is not None else None
        if sources is None:
            return load_map(map_path)
        key = self.store.key("map", "unknown=blocked", *sources)
        made = []

        def make():
            made.append(load_map(map_path))
            g = made[0]
            return {"occ": g.occ, "clearance": g.clearance_m}, {"resolution": g.resolution, "origin": list(g.origin)}

        arrays, values = self.store.entry("map", key, make)
        grid = made[0] if made else Grid(arrays["occ"], values["resolution"], tuple(values["origin"]), str(map_path))
        return self._kept(grid.with_clearance(arrays["clearance"]), key)

    def keepout(self, grid, polygons):
        """``grid`` with ``polygons`` blocked (``planner.polygons.block``), its clearance read back
        or made."""
        from planner.polygons import block

        out = block(grid, polygons)
        parent = self.keys.get(id(grid))
        if parent is None or out is grid:
            return out
        key = self.store.key("clearance", parent, json.dumps([[[float(v) for v in xy] for xy in p] for p in polygons]))
        arrays, _ = self.store.entry("clearance", key, lambda: ({"clearance": out.clearance_m}, {}))
        return self._kept(out.with_clearance(arrays["clearance"]), key)

    def planning(self, source, radius_m: float, planning_resolution: float | None):
        """``planner.smooth.planning_grid(source, radius_m, planning_resolution)``, read back or made."""
        from planner.grid import Grid
        from planner.smooth import planning_grid

        parent = self.keys.get(id(source))
        if parent is None:
            return planning_grid(source, radius_m, planning_resolution)
        key = self.store.key("planning", parent, repr(float(radius_m)), repr(planning_resolution))
        made = []

        def make():
            made.append(planning_grid(source, radius_m, planning_resolution))
            return {"occ": made[0].occ}, {"resolution": made[0].resolution}

        arrays, values = self.store.entry("planning", key, make)
        return self._kept(made[0] if made else Grid(arrays["occ"], values["resolution"], source.origin, source.source), key)

    def checks(self, cfg, grid, planning: dict, maps: dict | None, check) -> dict:
        """Point id -> the robots that reach it: ``check(known)``'s answer (``known``: id of a
        planning grid -> its components), or the answer it gave on the same map, grids, robots'
        starts and radii and points."""
        robots = cfg.robots
        keys = [self.keys.get(id(planning[r.id])) for r in robots] + [self.keys.get(id((maps or {}).get(r.id, grid))) for r in robots]
        if None in keys:
            return check(None)
        key = self.store.key("checks", *keys, json.dumps([[r.id, list(r.start), r.radius] for r in robots]),
                             json.dumps([[p.id, list(p.pose), p.robots and list(p.robots)] for p in cfg.inspection]))

        def make():
            known = {id(g): self._components(g) for g in planning.values()}
            return {}, {"reach": {pid: list(rids) for pid, rids in check(known).items()}}

        _, values = self.store.entry("checks", key, make, cells=grid.occ.size)
        return {p.id: tuple(values["reach"][p.id]) for p in cfg.inspection}  # (the site's order, as check gives it)

    def _components(self, g):
        """The connected components of a planning grid's free cells (``scipy.ndimage.label``),
        read back or made."""
        from scipy import ndimage

        def make():
            return {"labels": rules.narrowest_labels(ndimage.label(~g.occ)[0])}, {}

        return self.store.entry("components", self.store.key("components", self.keys[id(g)]), make)[0]["labels"]

    def _kept(self, grid, key: str):
        self.keys[id(grid)] = key
        return grid
