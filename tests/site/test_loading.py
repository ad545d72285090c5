"""mission.site.loading: the demo site loads; every kind of bad site file is refused with the file,
the key path and the reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from mission.site.loading import load_site
from planner import ConfigError
from tests.sites import edit_site, fresh_copy, make_site


@pytest.fixture(scope="module")
def site_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("site")
    make_site(folder, robots=2)
    return folder


@pytest.fixture
def site(site_dir, tmp_path):
    return fresh_copy(site_dir, tmp_path)


def test_demo_site_loads(demo_map):
    site = load_site(demo_map.parent / "site.yaml")
    cfg = site.config
    assert cfg.site == "demo-substation" and len(cfg.robots) == 2 and len(cfg.inspection) == 30
    assert site.grid.resolution == 0.1 and set(site.planning) == {"dog-1", "dog-2"}
    assert all(site.reach[p.id] == ("dog-1", "dog-2") for p in cfg.inspection)
    assert len(site.digest) == 64
    with pytest.raises(Exception):
        cfg.robots[0].vmax = 3.0  # frozen


def expect(path, *words):
    with pytest.raises(ConfigError) as err:
        load_site(path)
    msg = str(err.value)
    assert str(path) in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


def test_unknown_keys(site):
    edit_site(site, lambda d: d["robots"][1].update(colour="red"))
    expect(site, "robots[1] (dog-2).colour", "unknown key")


def test_unknown_top_level_key(site):
    edit_site(site, lambda d: d.update(weather="fine"))
    expect(site, "weather", "unknown key")


def test_non_positive_limits(site):
    edit_site(site, lambda d: d["robots"][1].update(vmax=0))
    expect(site, "robots[1] (dog-2).vmax", "greater than 0")
    edit_site(site, lambda d: d["robots"][1].update(vmax=1.0, bmax=-0.5))
    expect(site, "robots[1] (dog-2).bmax")


def test_the_link_rates_have_defaults_and_are_validated(site):
    link = load_site(site).config.link
    assert (link.state_heartbeat_s, link.visualization_hz, link.horizon_nodes) == (30.0, 2.0, 8)
    edit_site(site, lambda d: d.update(link={"visualization_hz": -1}))
    expect(site, "link.visualization_hz", "greater than or equal to 0")
    edit_site(site, lambda d: d.update(link={"state_heartbeat_s": 0.5}))
    expect(site, "link.state_heartbeat_s")
    edit_site(site, lambda d: d.update(link={"heartbeat": 10}))
    expect(site, "link.heartbeat", "unknown key")
    edit_site(site, lambda d: d.update(link={"state_heartbeat_s": 10, "visualization_hz": 0, "horizon_nodes": None}))
    assert load_site(site).config.link.horizon_nodes is None


def test_missing_key_and_missing_map(site):
    edit_site(site, lambda d: d["robots"][0].pop("radius"))
    expect(site, "robots[0] (dog-1).radius", "missing key")
    edit_site(site, lambda d: (d["robots"][0].update(radius=0.4), d.update(map="nowhere.yaml")))
    expect(site, "map", "nowhere.yaml", "not found")


def test_map_outside_the_site_folder_is_refused(site):
    edit_site(site, lambda d: d.update(map="../../../etc/map.yaml"))
    expect(site, "map", "outside the site's directory")


def test_a_map_outside_the_folder_loads_only_when_allowed(site_dir, tmp_path):
    inner = tmp_path / "sites" / "a"
    inner.mkdir(parents=True)
    path = inner / "site.yaml"
    path.write_text((site_dir / "site.yaml").read_text())
    edit_site(path, lambda d: d.update(map=str(Path("..") / ".." / ".." / site_dir.name / "map.yaml")))
    expect(path, "map", "outside the site's directory")
    assert load_site(path, allow_outside=True).grid.digest == load_site(site_dir / "site.yaml").grid.digest


def test_duplicate_ids(site):
    edit_site(site, lambda d: d["inspection"].append(dict(d["inspection"][0])))
    msg = expect(site, "duplicate id")
    assert "inspection[8]" in msg and "inspection[0]" in msg


def test_point_inside_an_obstacle(site):
    # the control building spans x 3..18, y 32..45 on an 80 x 50 m site
    edit_site(site, lambda d: d["inspection"][2].update(pose=[10.0, 40.0, 0.0]))
    expect(site, "inspection[2]", ".pose", "inside an obstacle")


def test_a_pose_or_start_that_is_no_finite_number_is_refused_naming_it(site):
    edit_site(site, lambda d: d["inspection"][5].update(pose=[float("nan"), 20.0, 0.0]))
    expect(site, "inspection[5]", ".pose", "finite")
    edit_site(site, lambda d: (d["inspection"][5].update(pose=[20.0, 20.0, 0.0]), d["inspection"][6].update(pose=[20.0, float("inf"), 0.0])))
    expect(site, "inspection[6]", ".pose", "finite")
    edit_site(site, lambda d: (d["inspection"][6].update(pose=[20.0, 20.0, 0.0]), d["robots"][1].update(start=[float("-inf"), 5.0, 0.0])))
    expect(site, "robots[1] (dog-2)", "start", "finite")


def test_a_pose_beyond_any_map_is_outside_it_with_no_warning(site):
    """1e308 m is finite: it is refused as outside the map, naming the point, and numpy's
    overflow in working out its cell is no warning (it was, and then an error under -W error)."""
    import warnings

    edit_site(site, lambda d: d["inspection"][5].update(pose=[1e308, 20.0, 0.0]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        expect(site, "inspection[5]", ".pose", "outside the map")


def test_point_too_close_to_an_obstacle(site):
    edit_site(site, lambda d: d["inspection"][3].update(pose=[10.0, 31.8, 0.0]))  # 0.2 m below the building
    expect(site, "inspection[3]", "from an obstacle", "radius")


def test_point_no_robot_can_reach(site):
    # a closed pocket: a ring of wall around free space, drawn into a copy of the map
    import numpy as np
    from PIL import Image

    folder = site.parent
    img = np.array(Image.open(folder / "map.pgm"))
    ring = img.copy()
    r0, r1, c0, c1 = 40, 140, 450, 550  # rows from the top: y 36..46 m; x 45..55 m, free ground
    ring[r0:r1, c0:c0 + 3] = ring[r0:r1, c1 - 3:c1] = 0
    ring[r0:r0 + 3, c0:c1] = ring[r1 - 3:r1, c0:c1] = 0
    Image.fromarray(ring).save(folder / "ring.pgm")
    (folder / "ring.yaml").write_text((folder / "map.yaml").read_text().replace("map.pgm", "ring.pgm"))
    edit_site(site, lambda d: (d.update(map="ring.yaml"), d["inspection"][4].update(pose=[50.0, 41.0, 0.0])))
    expect(site, "inspection[4]", "no robot can reach")


def test_robot_start_in_an_obstacle(site):
    edit_site(site, lambda d: d["robots"][0].update(start=[10.0, 40.0, 0.0]))
    expect(site, "robots[0] (dog-1).start", "inside an obstacle")


def test_schedule_references_and_times(site):
    edit_site(site, lambda d: d["schedule"][0].update(robots=["dog-9"]))
    expect(site, "schedule[0] (morning).robots", "unknown robot 'dog-9'")
    edit_site(site, lambda d: d["schedule"][0].update(robots=["dog-1"], at="25:00"))
    expect(site, "schedule[0] (morning).at", "HH:MM")
    edit_site(site, lambda d: d["schedule"][0].update(at="08:30", days=["monday"]))
    expect(site, "schedule[0] (morning).days")


def test_not_yaml_and_not_a_mapping(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("site: [unclosed\n")
    expect(bad, "not valid YAML")
    bad.write_text("- just\n- a list\n")
    expect(bad, "must be a mapping")
    expect(tmp_path / "absent.yaml", "site file not found")
    bad.write_text("!!python/object/apply:os.system ['echo hi']\n")
    expect(bad, "not valid YAML")
