"""A blockage drawn into a loaded site (``mission.site.loading.blocked``) only around itself:
the same maps, planning grids and reach as the site made again from scratch with the blockage
as a keep-out zone, and the same clearance wherever it is below what planning looks at."""

from __future__ import annotations

import numpy as np
import pytest

from mission.site.loading import _keepout_maps, _planning_grids, _reach, _reach_m, blocked, load_site
from mission.site.models import ZoneConfig
from tests.sites import traffic_site


@pytest.mark.parametrize("poly", [
    ((12.0, 5.0), (14.0, 5.0), (14.0, 7.5), (12.0, 7.5)),  # (across the corridor: the rooms cut apart)
    ((25.0, 8.5), (27.0, 8.5), (27.0, 9.5), (25.0, 9.5)),  # (over a point)
    ((32.0, 10.0), (35.0, 10.0), (35.0, 13.0)),  # (over the map's edge)
])
def test_a_blockage_is_drawn_as_the_site_made_again_would_have_it(tmp_path, poly):
    site = load_site(traffic_site(tmp_path, "corridor"))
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
