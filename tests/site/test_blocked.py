"""A blockage drawn into a loaded site (``mission.site.loading.blocked``) only around itself:
the same maps, planning grids and reach as the site made again from scratch with the blockage
as a keep-out zone, and the same clearance wherever it is below what planning looks at; the
reach made in windows about it where it parts nothing (``mission.site.around``), the whole
grid labelled where it does."""

from __future__ import annotations

import numpy as np
import pytest

from mission.site import around
from mission.site.loading import _blocked_maps, _keepout_maps, _planning_grids, _reach, _reach_m, blocked, load_site
from mission.site.models import ZoneConfig
from tests.sites import traffic_site


ACROSS = ((12.0, 5.0), (14.0, 5.0), (14.0, 7.5), (12.0, 7.5))  # (across the corridor: the rooms cut apart)
POLYGONS = {
    "across": ACROSS,
    "point": ((25.0, 8.5), (27.0, 8.5), (27.0, 9.5), (25.0, 9.5)),  # (over a point)
    "edge": ((32.0, 10.0), (35.0, 10.0), (35.0, 13.0)),  # (over the map's edge)
    "start": ((2.5, 5.5), (3.5, 5.5), (3.5, 6.5), (2.5, 6.5)),  # (over dog-1's start)
    "room": ((20.0, 4.0), (22.0, 4.0), (22.0, 6.0), (20.0, 6.0)),  # (in the east room, on nothing)
}


@pytest.mark.parametrize("resolution", [None, 0.3, 0.7])  # (0.7: the coarse grid hangs over the top and the right)
@pytest.mark.parametrize("name", sorted(POLYGONS))
def test_a_blockage_is_drawn_as_the_site_made_again_would_have_it(tmp_path, name, resolution):
    poly = POLYGONS[name]
    site = load_site(traffic_site(tmp_path, "corridor", **({"planning_resolution": resolution} if resolution else {})))
    got = blocked(site, [("b", poly)])
    cfg = site.config.model_copy(update={"zones": site.config.zones + (ZoneConfig(id="blockage-b", kind="keepout", polygon=poly),)})
    maps = _keepout_maps(cfg, site.grid)
    planning = _planning_grids(cfg, site.grid, maps)
    assert got.reach == _reach(cfg, planning, site.grid, maps)
    cap = _reach_m(site)
    for r in site.config.robots:
        assert np.array_equal(got.map_for(r.id).occ, maps[r.id].occ)
        assert np.array_equal(got.planning[r.id].occ, planning[r.id].occ)
        mine, full = got.map_for(r.id).clearance_m, maps[r.id].clearance_m
        low = full < cap
        assert np.array_equal(mine[low], full[low]) and (mine[~low] >= cap).all()
        assert not np.array_equal(mine, site.map_for(r.id).clearance_m)  # (it did change around the blockage)


@pytest.mark.parametrize("resolution", [None, 0.7])
def test_the_reach_is_made_around_the_blockage_unless_it_parts_the_grid(tmp_path, resolution):
    """Across the corridor the windows' border cells are parted: the whole grid is labelled
    (None); elsewhere the reach made in the windows is ``_reach``'s, also with two blockages."""
    site = load_site(traffic_site(tmp_path, "corridor", **({"planning_resolution": resolution} if resolution else {})))
    for polys, parts in (([ACROSS], True), ([POLYGONS["point"]], False), ([POLYGONS["start"]], False),
                         ([POLYGONS["point"], POLYGONS["edge"]], False)):
        cfg = site.config.model_copy(update={"zones": site.config.zones + tuple(
            ZoneConfig(id=f"blockage-{k}", kind="keepout", polygon=p) for k, p in enumerate(polys))})
        maps, windows = _blocked_maps(site, polys)
        planning = _planning_grids(cfg, site.grid, maps)
        got = around.reach_patched(cfg, site, planning, maps, windows)
        if parts:
            assert got is None
        else:
            assert got == _reach(cfg, planning, site.grid, maps)


def test_a_pocket_the_blockage_closes_is_cut_off_and_the_rest_stays_joined():
    """A window whose border stays joined round the blockage: the cells it closes in are a
    component of their own, the rest is joined to the outside as before."""
    old = np.zeros((12, 12), dtype=bool)
    old[3:9, 3] = old[3:9, 8] = old[8, 3:9] = True  # (a cup open at the top)
    new = old.copy()
    new[3, 3:9] = True  # (the blockage closes it)
    windows = [(1, 11, 1, 11)]
    labels = around.joined_within(old, new, windows)
    assert labels is not None
    assert around.place_of(0, 0, windows, labels) == around.place_of(2, 2, windows, labels) == ("outside",)
    inside = around.place_of(5, 5, windows, labels)
    assert inside != ("outside",) and inside == around.place_of(7, 6, windows, labels)
    wall = new.copy()
    wall[:, 6] = True  # (a wall across the window: its border parted)
    assert around.joined_within(old, wall, windows) is None


def test_a_spare_clearance_made_ahead_is_drawn_into_and_gives_the_same_site(tmp_path):
    """``spare_clearances``: the next blockage's map draws into the copy made ahead (which it
    takes: the one after makes its own), and the site is the same as drawn without one."""
    from mission.site.loading import spare_clearances

    site = load_site(traffic_site(tmp_path, "corridor"))
    spare_clearances(site)
    (spare,) = site.__dict__["_spare_clearances"].values()
    spare_clearances(site)  # (one a map: made once)
    assert site.__dict__["_spare_clearances"][id(site.grid)] is spare
    got = blocked(site, [("b", POLYGONS["point"])])
    assert got.map_for("dog-1").clearance_m.base is spare and not site.__dict__["_spare_clearances"]
    site.__dict__.pop("_blocked")
    again = blocked(site, [("b", POLYGONS["point"])])
    assert again.map_for("dog-1").clearance_m.base is not spare
    assert np.array_equal(got.map_for("dog-1").clearance_m, again.map_for("dog-1").clearance_m)
    assert got.reach == again.reach and np.array_equal(got.planning["dog-1"].occ, again.planning["dog-1"].occ)


@pytest.mark.parametrize("name", ["point", "edge", "across"])
def test_the_smoothing_frame_handed_over_is_the_one_made_afresh(tmp_path, name):
    """A blocked map takes its smoothing frame from the site's map's (``hand_over_frame``): the
    same free cells as a frame made on a copy of it, and changed around the blockage."""
    from planner.grid import Grid
    from planner.smooth import _frame_for

    site = load_site(traffic_site(tmp_path, "corridor"))
    radius = site.robot("dog-1").radius
    before = _frame_for(site.map_for("dog-1"), radius)
    new = blocked(site, [("b", POLYGONS[name])]).map_for("dog-1")
    handed = new.derived(("smoothing frame", float(radius)), lambda: None)
    assert handed is not None and handed.grid is new
    alone = Grid(new.occ.copy(), new.resolution, new.origin, new.source).with_clearance(np.array(new.clearance_m))
    fresh = _frame_for(alone, radius)
    assert handed.safe.dtype == fresh.safe.dtype and np.array_equal(handed.safe, fresh.safe)
    assert not np.array_equal(handed.safe, before.safe)


def test_only_the_latest_blocked_sites_are_kept_and_one_drawn_again_is_the_same(tmp_path):
    from mission.site.loading import BLOCKED_KEPT

    site = load_site(traffic_site(tmp_path, "corridor"))
    names = sorted(POLYGONS)
    first = blocked(site, [("b", POLYGONS[names[0]])])
    for k in range(1, BLOCKED_KEPT + 2):  # (more sets than are kept: a service meets many over months)
        blocked(site, [("b", POLYGONS[names[k % len(names)]]), ("c", ((30.0, 2.0 + k), (31.0, 2.0 + k), (31.0, 3.0 + k)))])
    kept = site.__dict__["_blocked"]
    assert len(kept) == BLOCKED_KEPT and first not in kept.values()
    used = next(iter(kept.values()))  # (the least recently used: used again, a newer set goes instead)
    assert blocked(site, [(b, poly) for b, poly in next(iter(kept))]) is used
    blocked(site, [("d", ((30.0, 9.0), (31.0, 9.0), (31.0, 10.0)))])
    assert used in kept.values() and len(kept) == BLOCKED_KEPT
    again = blocked(site, [("b", POLYGONS[names[0]])])
    assert again is not first and again.reach == first.reach
    for r in site.config.robots:
        assert np.array_equal(again.map_for(r.id).occ, first.map_for(r.id).occ)
        assert np.array_equal(again.planning[r.id].occ, first.planning[r.id].occ)
