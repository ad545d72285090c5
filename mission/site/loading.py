"""Loading a site: its file read, validated and checked against its map, and its grids made.

``load_site(path)`` parses the YAML (safe loader), validates it into the frozen models of
``mission.site.models`` and checks it against the map: every error is a ``ConfigError`` naming
the file, the key path (``robots[1] (dog-2).vmax``) and the reason. Paths in a site file are
relative to it. What the map costs to derive (its clearance, the planning grids, their
components, the points' checks) is kept in a cache and read back checked
(``mission.site.cache_files``). ``blocked`` and ``standing_free`` make the same grids again for
blockages found at run time.
"""

from __future__ import annotations

import hashlib
import math
import threading
from dataclasses import replace
from pathlib import Path

import yaml
from pydantic import ValidationError
from mission.site import units
from mission.site.measure import UNITS_LATER
from mission.site.models import Site, SiteConfig, ZoneConfig
from mission.site.text import char_name, first_control, printable
from planner import ConfigError

# (the map and its grids -- numpy, scipy, numba -- load only once a site file has been read and
# validated: a file with a typo is refused before any of that is imported)

# What a site file may hold (docs/site-files.md#limits; how many robots, points, zones: the
# models'): each refused with a clear error within a second (libyaml reads 320 KiB of the
# densest numbers, a polygon's, in about 0.9 s; 2000 points with names and tags are about
# 270 KiB, read in 0.4 s)
MAX_SITE_BYTES = 320 * 1024
MAX_VALUES = 400_000  # values in the document once its YAML aliases are expanded (320 KiB of numbers are about 80 000)


def _where(cfg: dict, loc: tuple) -> str:
    """'robots[1] (dog-2).vmax' from a pydantic error location (ids and keys escaped for a
    terminal: the error may be about the very characters they hold)."""
    out, node = "", cfg
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
            node = node[part] if isinstance(node, list) and part < len(node) else None
            if isinstance(node, dict) and isinstance(node.get("id") or node.get("name"), str):
                out += f" ({printable(node.get('id') or node.get('name'))})"
        else:
            out += f".{printable(part)}" if out else printable(part)
            node = node.get(part) if isinstance(node, dict) else None
    return out or "(top level)"


def _check_text(path: Path, raw: dict) -> None:
    """Refuse a site file whose text (any key or value: ids, names, tags, reasons, paths) holds
    a control or format character (ESC, NUL, DEL, C1, the bidi overrides and isolates, a line
    break): the site's text reaches logs, terminals, reports, CSV cells and Zenoh keys as it
    is. The first such string, in the file's order, is named by its key path."""
    why = "text in a site file reaches logs, terminals, reports and keys as it is: it must be printable (no control or bidi characters)"
    todo = [((), raw)]
    while todo:  # (depth first, in the file's order; no recursion however deep the YAML nests)
        loc, node = todo.pop()
        if isinstance(node, dict):
            for key in node:
                c = first_control(key, newlines=False) if isinstance(key, str) else ""
                if c:
                    raise ConfigError(f"{path}: {_where(raw, loc)}: the key {key[:80]!r} holds {char_name(c)}: {why}")
            todo += reversed([(loc + (k,), v) for k, v in node.items()])
        elif isinstance(node, list):
            todo += reversed([(loc + (i,), v) for i, v in enumerate(node)])
        elif isinstance(node, str):
            c = first_control(node, newlines=False)
            if c:
                raise ConfigError(f"{path}: {_where(raw, loc)}: {node[:80]!r} holds {char_name(c)}: {why}")


def _parse(path: Path, text: str) -> SiteConfig:
    try:
        raw = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))  # (libyaml's safe loader: 5x faster)
    except (yaml.YAMLError, ValueError) as exc:  # (ValueError: a scalar PyYAML cannot construct, as the date 2026-02-30)
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: a site file must be a mapping with site, map, robots, inspection")
    if _expands_beyond(raw, MAX_VALUES):
        raise ConfigError(f"{path}: its aliases expand to more than {MAX_VALUES:,} values, or refer to themselves")
    _check_text(path, raw)
    try:
        cfg = SiteConfig.model_validate(raw, context={UNITS_LATER: True})
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            msg = err["msg"].removeprefix("Value error, ")
            if err["type"] == "extra_forbidden":
                msg = "unknown key"
            elif err["type"] == "missing":
                msg = "missing key"
            lines.append(f"{path}: {_where(raw, err['loc'])}: {msg}")
        raise ConfigError("\n".join(lines)) from None
    for i, p in enumerate(cfg.inspection):  # (the units, once the rest is sound: pint loads only then)
        if p.measure is not None:
            try:
                units.fits(p.measure.kind, p.measure.unit)
            except ValueError as exc:
                raise ConfigError(f"{path}: inspection[{i}] ({p.id}).measure.unit: {exc}") from None
    return cfg


def _expands_beyond(doc, limit: int) -> bool:
    """Does the document, its YAML aliases expanded, hold more than ``limit`` values? (a few kB
    of aliases can stand for billions, and a cycle for infinitely many; the walk stops at ``limit``)"""
    stack, n = [doc], 0
    while stack:
        node = stack.pop()
        n += 1
        if n > limit:
            return True
        if isinstance(node, dict):
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return False


def _check_references(path: Path, cfg: SiteConfig) -> None:
    for key, items in (("robots", cfg.robots), ("inspection", cfg.inspection), ("schedule", cfg.schedule), ("zones", cfg.zones)):
        seen: dict[str, int] = {}
        for i, item in enumerate(items):
            ident = getattr(item, "id", None) or item.name
            if ident in seen:
                raise ConfigError(f"{path}: {key}[{i}]: duplicate id {ident!r} (first at {key}[{seen[ident]}])")
            seen[ident] = i
    robots = {r.id for r in cfg.robots}
    for i, z in enumerate(cfg.zones):
        for r in z.robots or ():
            if r not in robots:
                raise ConfigError(f"{path}: zones[{i}] ({z.id}).robots: unknown robot {r!r}")
    for i, p in enumerate(cfg.inspection):
        for r in p.robots or ():
            if r not in robots:
                raise ConfigError(f"{path}: inspection[{i}] ({p.id}).robots: unknown robot {r!r}")
    by_id = {p.id: p for p in cfg.inspection}
    groups: dict = {}
    for i, p in enumerate(cfg.inspection):
        m = p.measure
        if m is None:
            continue
        if m.ambient is not None:
            ref = by_id.get(m.ambient)
            if ref is None or ref.measure is None or ref.measure.kind != "temperature" or ref.id == p.id:
                raise ConfigError(f"{path}: inspection[{i}] ({p.id}).measure.ambient: {m.ambient!r} is not another temperature point of the site")
        if m.group is not None:
            groups.setdefault(m.group, []).append((i, p))
    for name, members in groups.items():
        (_i, first), *others = members
        for i, p in others:  # (degC and °C are one unit; degC and K are two: the members compare by their values)
            if not units.same(p.measure.unit, first.measure.unit):
                raise ConfigError(f"{path}: inspection[{i}] ({p.id}).measure.group: group {name!r} mixes units "
                                  f"{sorted({first.measure.unit, p.measure.unit})}: its members compare")
    points = {p.id for p in cfg.inspection} | {t for p in cfg.inspection for t in p.tags}
    for i, entry in enumerate(cfg.schedule):
        for r in entry.robots if entry.robots != "all" else ():
            if r not in robots:
                raise ConfigError(f"{path}: schedule[{i}] ({entry.name}).robots: unknown robot {r!r}")
        for p in entry.points if entry.points != "all" else ():
            if p not in points:
                raise ConfigError(f"{path}: schedule[{i}] ({entry.name}).points: unknown inspection point or tag {p!r}")
    if cfg.planner.planning_resolution is not None and cfg.planner.cost_resolution is not None:
        if cfg.planner.cost_resolution < cfg.planner.planning_resolution:
            raise ConfigError(f"{path}: planner.cost_resolution must not be finer than planner.planning_resolution")


DEMO_SITE = Path("configs") / "sites" / "demo" / "site.yaml"


def demo_site() -> Path:
    """The shipped demo site: ./configs/... in a checkout, the checkout the package runs from,
    or the copy a wheel installs under <prefix>/share/substation-patrol/."""
    import sys

    here = Path(__file__).resolve()
    candidates = [Path.cwd() / DEMO_SITE, *(p / DEMO_SITE for p in here.parents),
                  Path(sys.prefix) / "share" / "substation-patrol" / "sites" / "demo" / "site.yaml"]
    for c in candidates:
        if c.is_file():
            return c
    raise ConfigError(f"the demo site is not installed here (looked for {DEMO_SITE} from {Path.cwd()} and beside {here.parent}); "
                      "name a site file")


def resolve_inside(site_path: Path, name: str, key: str, allow_outside: bool = False) -> Path:
    """A path named in a site file, relative to it; refused if it leaves the site's directory."""
    base = site_path.parent.resolve()
    target = (base / name).resolve()
    if not allow_outside and base not in target.parents and target != base:
        raise ConfigError(f"{site_path}: {key}: {name!r} points outside the site's directory {base}")
    return target


def load_site(path, allow_outside: bool = False, cache=True) -> Site:
    """Load, validate and check a site file against its map (see the module docstring).
    ``cache``: where what the map costs to derive is kept (``mission.site.cache_files.opened``:
    True for the user's cache, False for none, a folder)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: site file not found")
    size = path.stat().st_size
    if size > MAX_SITE_BYTES:
        raise ConfigError(f"{path}: {size} bytes, more than the {MAX_SITE_BYTES} a site file may have (docs/site-files.md#limits)")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text ({exc})") from None
    cfg = _parse(path, text)
    _check_references(path, cfg)
    try:
        map_path = resolve_inside(path, cfg.map, "map", allow_outside)
        is_file = map_path.is_file()
    except ConfigError:
        raise
    except (OSError, ValueError) as exc:  # (a NUL byte in it, a name too long)
        raise ConfigError(f"{path}: map: {cfg.map[:80]!r} is no file name: {str(exc)[:100]}") from None
    if not is_file:
        raise ConfigError(f"{path}: map: {cfg.map!r} not found (looked for {map_path})")
    from mission.site.cache_files import Derived, opened

    derived = Derived(opened(cache))
    try:
        grid = derived.map(map_path)
    except ConfigError as exc:
        raise ConfigError(f"{path}: map: {exc}") from None
    maps = _keepout_maps(cfg, grid, derived)
    try:
        planning = _planning_grids(cfg, grid, maps, derived)
    except ConfigError as exc:
        raise ConfigError(f"{path}: planner.planning_resolution: {exc}") from None
    _check_zones(path, cfg, grid)
    reach = derived.checks(cfg, grid, planning, maps, lambda known: _check_geometry(path, cfg, grid, planning, maps, known))
    return Site(cfg, path, text, hashlib.sha256(text.encode("utf-8")).hexdigest(), grid, planning, reach, tuple(_doubts(path, cfg)), maps)


def _planning_grids(cfg: SiteConfig, grid, maps: dict | None, derived=None) -> dict:
    """Robot id -> its planning grid; robots of one radius on one map share it (made once;
    ``derived``: a ``mission.site.cache_files.Derived`` that reads it back or keeps it)."""
    made: dict = {}
    out = {}
    for r in cfg.robots:
        source = maps[r.id] if maps else grid
        key = (id(source), r.radius)
        if key not in made:
            from planner.smooth import planning_grid

            made[key] = (derived.planning if derived else planning_grid)(source, r.radius, cfg.planner.planning_resolution)
        out[r.id] = made[key]
    return out


def _keepout_maps(cfg: SiteConfig, grid, derived=None) -> dict | None:
    """Robot id -> the map with the keep-out zones that apply to it blocked (before inflation,
    so no part of the footprint enters them); None without keep-out zones."""
    from planner.polygons import block

    keepouts = [z for z in cfg.zones if z.kind == "keepout"]
    if not keepouts:
        return None
    made: dict = {}
    out = {}
    for r in cfg.robots:
        mine = tuple(z.id for z in keepouts if z.applies(r.id))
        if mine not in made:
            made[mine] = (derived.keepout if derived else block)(grid, [z.polygon for z in keepouts if z.id in mine])
        out[r.id] = made[mine]
    return out


def _check_zones(path: Path, cfg: SiteConfig, grid) -> None:
    """A zone must lie on the map; a start or an inspection point inside a keep-out zone that
    applies to it is refused."""
    from planner.polygons import inside, problem

    for i, z in enumerate(cfg.zones):
        why = problem(z.polygon, grid.world_bounds)
        if why:
            raise ConfigError(f"{path}: zones[{i}] ({z.id}).polygon: {why}")
    for i, z in enumerate(cfg.zones):
        if z.kind != "keepout":
            continue
        for j, r in enumerate(cfg.robots):
            if z.applies(r.id) and inside(z.polygon, r.start[0], r.start[1]):
                raise ConfigError(f"{path}: robots[{j}] ({r.id}).start: ({r.start[0]}, {r.start[1]}) is inside keep-out zone {z.id} (zones[{i}])")
        for j, p in enumerate(cfg.inspection):
            if inside(z.polygon, p.pose[0], p.pose[1]) and all(z.applies(r) for r in (p.robots or [r.id for r in cfg.robots])):
                raise ConfigError(f"{path}: inspection[{j}] ({p.id}).pose: ({p.pose[0]}, {p.pose[1]}) is inside keep-out zone {z.id} "
                                  f"(zones[{i}]): no robot may go there")


# Limits beyond what any ground inspection robot has: accepted, with a warning (a unit slip?)
PLAUSIBLE = {"vmax": 5.0, "amax": 5.0, "bmax": 10.0, "alat_max": 10.0, "yaw_rate_max": 2 * math.pi, "radius": 5.0}


def _doubts(path: Path, cfg: SiteConfig) -> list[str]:
    """What is valid but probably a mistake: yaws above 2 pi (degrees where radians are meant)
    and motion limits no ground robot has."""
    out = []
    for i, r in enumerate(cfg.robots):
        where = f"{path}: robots[{i}] ({r.id})"
        for key, top in PLAUSIBLE.items():
            value = getattr(r, key)
            if value > top:
                out.append(f"{where}.{key}: {value} is more than any ground robot has (above {top:g}); check the unit")
        if abs(r.start[2]) > 2 * math.pi:
            out.append(f"{where}.start: yaw {r.start[2]} is above 2 pi: yaws are radians, not degrees")
    for i, p in enumerate(cfg.inspection):
        if abs(p.pose[2]) > 2 * math.pi:
            out.append(f"{path}: inspection[{i}] ({p.id}).pose: yaw {p.pose[2]} is above 2 pi: yaws are radians, not degrees")
    return out


def _components(planning: dict, known: dict | None = None) -> dict:
    """Robot id -> the connected components of the free cells of its planning grid under the
    search's moves (8-connected without corner cutting equals 4-connected for connectivity);
    labelled once per grid (robots may share one; ``known``: id of a grid -> its labels)."""
    made: dict = dict(known or {})
    for g in planning.values():
        if id(g) not in made:
            from scipy import ndimage

            made[id(g)] = ndimage.label(~g.occ)[0]
    return {rid: made[id(g)] for rid, g in planning.items()}


def _check_pose(where: str, grid, x: float, y: float, radius: float, whose: str) -> None:
    """A pose must lie inside the map, outside obstacles, and ``radius`` from them."""
    col, row = grid.world_to_cell(x, y)
    if not grid.in_bounds(col, row):
        raise ConfigError(f"{where}: ({x}, {y}) is outside the map ({grid.size_m[0]:.1f} m x {grid.size_m[1]:.1f} m)")
    if grid.occ[row, col]:
        raise ConfigError(f"{where}: ({x}, {y}) is inside an obstacle")
    clear = grid.clearance_m[row, col]
    if clear < radius:
        raise ConfigError(f"{where}: ({x}, {y}) is {clear:.2f} m from an obstacle, less than {whose} {radius} m")


def usable_blockages(site: Site, blockages) -> tuple[tuple, tuple]:
    """``blockages`` ((id, polygon) pairs) split into those a plan can keep out of and those it
    cannot ((id, why): not a finite, simple polygon on the map): one bad blockage must never
    make every plan fail."""
    from planner.polygons import problem

    good, bad = [], []
    for ident, poly in blockages:
        try:
            why = problem(poly, site.grid.world_bounds)
        except Exception as exc:  # (whatever was stored: it is named, never a crash)
            why = f"not a polygon ({type(exc).__name__})"
        (bad.append((str(ident), why)) if why else good.append((str(ident), tuple(tuple(map(float, v)) for v in poly))))
    return tuple(good), tuple(bad)


def standing_free(site: Site, unblocked: Site, starts: dict) -> Site:
    """``site`` (``unblocked`` with blockages) with the cells around where each robot of
    ``starts`` (robot id -> a node with ``pose``) stands free again, where only a blockage
    blocked them: in the planning grids within its radius and a cell, in the maps the route's
    clearance is checked on within twice that. A blockage drawn over a robot (the space of a
    lost robot beside it, kept out of) never leaves it unable to move: it is planned out of it
    the shortest way, and the rest of the blockage is still kept out of."""
    import numpy as np

    def freed(g, base, x, y, reach_m):
        col, row = (int(v) for v in g.world_to_cell(x, y))
        if not g.in_bounds(col, row):
            return None
        k = int(math.ceil(reach_m / g.resolution)) + 1
        r0, r1, c0, c1 = max(0, row - k), min(g.rows, row + k + 1), max(0, col - k), min(g.cols, col + k + 1)
        rr, cc = np.mgrid[r0:r1, c0:c1]
        free = ((rr - row) ** 2 + (cc - col) ** 2 <= k * k) & ~base.occ[r0:r1, c0:c1] & g.occ[r0:r1, c0:c1]
        if not free.any():
            return None
        occ = g.occ.copy()
        occ[r0:r1, c0:c1][free] = False
        return replace(g, occ=occ)

    planning, maps = dict(site.planning), dict(site.maps or {})
    changed = False
    for rid, start in sorted(starts.items()):
        if rid not in planning:
            continue
        (x, y), radius = start.pose[:2], site.robot(rid).radius
        col, row = (int(v) for v in planning[rid].world_to_cell(x, y))
        if not planning[rid].in_bounds(col, row) or not planning[rid].occ[row, col]:
            continue  # (it stands free: nothing to do)
        for other in sorted(planning):
            g = freed(planning[other], unblocked.planning[other], x, y, radius)
            if g is not None:
                planning[other], changed = g, True
            if other in maps:
                m = freed(maps[other], unblocked.map_for(other), x, y, 2 * radius)
                if m is not None:
                    maps[other], changed = m, True
    return replace(site, planning=planning, maps=maps or site.maps) if changed else site


BLOCKED_KEPT = 4  # blocked sites kept per site, the sets last used (each holds map-sized arrays: about 250 MB at 5 cm)
_BLOCKING = threading.Lock()  # (``blocked``'s cache: the service's request threads plan at once)


def blocked(site: Site, blockages) -> Site:
    """The site with ``blockages`` ((id, polygon) pairs: paths found blocked at run time) as
    keep-out zones for every robot. Unlike a site file's zones, a blockage may cut off points:
    their reach is then empty (the plan reports them), never an error. Kept per blockage set, the
    BLOCKED_KEPT last used (an older set is drawn again when it comes back: the same site). The
    service's request threads call it at once: one draws a set while the others wait for it."""
    blockages = tuple((str(b), tuple(tuple(map(float, v)) for v in poly)) for b, poly in blockages)
    if not blockages:
        return site
    with _BLOCKING:
        cache = site.__dict__.setdefault("_blocked", {})
        if blockages in cache:
            cache[blockages] = out = cache.pop(blockages)  # (the last used goes to the end)
            return out
        out = _blocked_site(site, blockages, next(reversed(cache.values()), site))
        cache[blockages] = out
        while len(cache) > BLOCKED_KEPT:  # (the least recently used goes: a service runs for months, and each holds its maps)
            del cache[next(iter(cache))]
        return out


def _blocked_site(site: Site, blockages: tuple, last: Site) -> Site:
    """``blocked``'s site of ``blockages``, made (``last``: the site whose search workspaces
    the blocked grids take over, ``_planning_around``)."""
    extra = tuple(ZoneConfig(id=f"blockage-{b}", kind="keepout", polygon=poly) for b, poly in blockages)
    cfg = site.config.model_copy(update={"zones": site.config.zones + extra})
    maps, windows = _blocked_maps(site, [poly for _b, poly in blockages])
    from mission.site import around  # (numpy's: not loaded before a site file is known good)
    from planner.smooth import hand_over_frame

    for r in site.config.robots:  # (the routes' smoothing on them begins at once)
        hand_over_frame(site.map_for(r.id), maps[r.id], r.radius, windows)
    planning = _planning_around(cfg, site, maps, windows, last)
    reach = around.reach_patched(cfg, site, planning, maps, windows)
    if reach is None:  # (it parts a planning grid near it: the whole grid labelled)
        reach = _reach(cfg, planning, site.grid, maps)
    return replace(site, config=cfg, planning=planning, reach=reach, maps=maps)


def _planning_around(cfg: SiteConfig, site: Site, maps: dict, windows, last: Site) -> dict:
    """``_planning_grids`` of the blocked ``maps``, each made from the site's own planning grid
    again only in ``windows`` (``mission.site.around.planning_patched``), shared as there, and
    given the search workspaces of ``last``'s (the site blocked last, or the site itself:
    ``planner.search.hand_over``)."""
    from mission.site import around
    from planner.search import hand_over

    made: dict = {}
    out = {}
    for r in cfg.robots:
        key = (id(maps[r.id]), r.radius)
        if key not in made:
            made[key] = around.planning_patched(site.planning[r.id], maps[r.id], windows, r.radius, cfg.planner.planning_resolution)
            hand_over(last.planning[r.id], made[key])  # (searches on it begin at once)
        out[r.id] = made[key]
    return out


def _blocked_maps(site: Site, polygons) -> tuple[dict, list]:
    """Robot id -> its map (``site.map_for``) with ``polygons`` blocked (``planner.polygons.block``),
    its clearance (``Grid.clearance_m``) drawn again only around them: the lower of the map's and
    the polygons' own within ``_reach_m`` of them, the map's beyond. Exact wherever the clearance
    is below ``_reach_m`` (what inflation, smoothing and the narrow-passage speed limit look at:
    a cell further than that from the polygons keeps the map's value, and its true one is below
    that only where the map's is); the whole map's distance transform is not made again. And
    the windows of map cells (r0, r1, c0, c1: rows from the top) outside which nothing changed."""
    import numpy as np
    from scipy import ndimage

    from planner.grid import HALF_CELL_DIAGONAL
    from planner.polygons import as_array, block

    reach_m = _reach_m(site)
    made: dict = {}
    out, windows = {}, set()
    for r in site.config.robots:
        base = site.map_for(r.id)
        if id(base) not in made:
            grid = block(base, polygons)
            res, (x0, y0, _yaw) = base.resolution, base.origin
            k = int(math.ceil(reach_m / res)) + 2
            clear = site.__dict__.get("_spare_clearances", {}).pop(id(base), None)  # (one made ahead: ``spare_clearances``)
            clear = np.array(base.clearance_m) if clear is None else clear
            for poly in polygons:
                p = as_array(poly)
                c0, c1 = max(int(np.floor((p[:, 0].min() - x0) / res)) - k, 0), min(int(np.ceil((p[:, 0].max() - x0) / res)) + k, base.cols)
                lo, hi = max(int(np.floor((p[:, 1].min() - y0) / res)) - k, 0), min(int(np.ceil((p[:, 1].max() - y0) / res)) + k, base.rows)
                r0, r1 = base.rows - hi, base.rows - lo  # (rows counted from the top)
                if c1 <= c0 or r1 <= r0:
                    continue
                windows.add((r0, r1, c0, c1))
                drawn = grid.occ[r0:r1, c0:c1] & ~base.occ[r0:r1, c0:c1]  # (its own cells: the polygons')
                if not drawn.any():
                    continue
                d = ndimage.distance_transform_edt(~drawn)
                mine = np.where(grid.occ[r0:r1, c0:c1], 0.0, np.maximum(d - HALF_CELL_DIAGONAL, 0.0) * res)
                clear[r0:r1, c0:c1] = np.minimum(clear[r0:r1, c0:c1], mine)
            made[id(base)] = grid.with_clearance(clear)  # (drawn here, not made again)
        out[r.id] = made[id(base)]
    return out, sorted(windows)


def spare_clearances(site: Site) -> None:
    """A copy of each robot map's clearance made now and kept with the site, for the next
    blockage's maps (``_blocked_maps``) to draw into instead of copying it then: a fresh copy
    of a 6000 x 4000 map's (192 MB) costs its page faults, 0.25-0.8 s on a busy machine, while
    the robots wait for the update. The same values either way; the service makes them on a
    thread of its own, before a blockage comes and after each."""
    import numpy as np

    spares = site.__dict__.setdefault("_spare_clearances", {})
    for r in site.config.robots:
        base = site.map_for(r.id)
        if id(base) not in spares:
            spares[id(base)] = np.array(base.clearance_m)


def _reach_m(site: Site) -> float:
    """How far from a blockage its clearance must be exact: beyond every inflation (radius and
    half a cell), every robot's narrow-passage clearance, and a metre besides."""
    from planner.smooth import safety_margin_m

    return max(max(r.radius + safety_margin_m(site.grid) for r in site.config.robots),
               max(r.narrow_clearance_m for r in site.config.robots)) + 1.0


def _reach(cfg: SiteConfig, planning: dict, grid, maps: dict | None, known: dict | None = None) -> dict:
    """Point id -> the robots that reach it (maybe none): its cell on their planning grid joined
    to their start's, and its exact pose to its cell (``maps``: robot id -> its map with the
    keep-out zones, where any; else ``grid``)."""
    from planner.smooth import joins_its_cell

    comps = _components(planning, known)
    home = {}
    for r in cfg.robots:
        pg = planning[r.id]
        c, row = pg.world_to_cell(r.start[0], r.start[1])
        home[r.id] = None if not pg.in_bounds(c, row) or pg.occ[row, c] else comps[r.id][row, c]
    out = {}
    for p in cfg.inspection:
        ok = []
        for r in cfg.robots:
            if (p.robots is not None and r.id not in p.robots) or home[r.id] is None:
                continue
            pg = planning[r.id]
            c, row = pg.world_to_cell(p.pose[0], p.pose[1])
            if pg.in_bounds(c, row) and not pg.occ[row, c] and comps[r.id][row, c] == home[r.id] and joins_its_cell(pg, (maps or {}).get(r.id, grid), r.radius, *p.pose[:2]):
                ok.append(r.id)
        out[p.id] = tuple(ok)
    return out


def _check_geometry(path: Path, cfg: SiteConfig, grid, planning: dict, maps: dict | None = None, known: dict | None = None) -> dict:
    """Check every start and point against the map (``maps``: robot id -> its map with the
    keep-out zones, where any); returns point id -> robots that reach it (``_reach``; ``known``:
    the planning grids' components, by id, where they were kept)."""
    from planner.smooth import joins_its_cell

    for i, r in enumerate(cfg.robots):
        where = f"{path}: robots[{i}] ({r.id}).start"
        _check_pose(where, grid, r.start[0], r.start[1], r.radius, "the radius")
        pg = planning[r.id]
        pc, pr_ = pg.world_to_cell(r.start[0], r.start[1])
        if pg.occ[pr_, pc] or not joins_its_cell(pg, (maps or {}).get(r.id, grid), r.radius, r.start[0], r.start[1]):
            from planner.smooth import safety_margin_m

            raise ConfigError(f"{where}: ({r.start[0]}, {r.start[1]}) is too close to an obstacle to plan from (radius plus {safety_margin_m(grid):.3f} m margin)")
    out = _reach(cfg, planning, grid, maps, known)
    min_radius = min(r.radius for r in cfg.robots)
    for i, p in enumerate(cfg.inspection):
        where = f"{path}: inspection[{i}] ({p.id}).pose"
        _check_pose(where, grid, p.pose[0], p.pose[1], min_radius, "the radius of every robot, the smallest being")
        if not out[p.id]:
            allowed = "" if p.robots is None else f" of its robots {list(p.robots)}"
            raise ConfigError(f"{where}: no robot{allowed} can reach ({p.pose[0]}, {p.pose[1]}): it is not connected to the robot's start, or too close to an obstacle to plan to")
    for i, r in enumerate(cfg.robots):
        if not any(r.id in robots for robots in out.values()):
            raise ConfigError(f"{path}: robots[{i}] ({r.id}).start: ({r.start[0]}, {r.start[1]}): no inspection point can be reached "
                              f"from here (the start is cut off from every point, or every point names other robots)")
    return out
