"""Keep-out and speed zones on a real generated yard: a keep-out square put on the robot's
route moves the route out of it (no sample's footprint enters it), a speed zone put on the
route caps v on every sample whose footprint overlaps it (and the patrol gets slower), a point
inside a keep-out zone is refused naming both, malformed polygons are refused, and the zones
reach the ordering's timed legs and the plan picture."""

from __future__ import annotations

import numpy as np
import pytest

from mission.site.loading import load_site
from mission.errors import ConfigError
from mission.planning.plan import plan_site
from planner.polygons import distance
from tests.checks import check_trajectory
from tests.sites import edit_site, fresh_copy, make_site


@pytest.fixture(scope="module")
def yard(tmp_path_factory):
    return make_site(tmp_path_factory.mktemp("zones"), points=4, robots=1)


@pytest.fixture(scope="module")
def free_plan(yard):
    return plan_site(load_site(yard))


def square_on_route(plan, frac: float, half: float):
    """A square of side 2 x half around the trajectory sample at ``frac`` of the patrol's driving."""
    traj = plan.robots[0].timed.trajectory
    k = int(frac * len(traj.x))
    stands = [p.pose[:2] for p in plan.site.config.inspection] + [r.start[:2] for r in plan.site.config.robots]
    far = np.min([np.hypot(traj.x - x, traj.y - y) for x, y in stands], axis=0) > half * 1.5 + 2.0  # no point or start in it
    moving = np.nonzero((traj.v > 0.5) & far)[0]
    k = moving[np.argmin(abs(moving - k))]
    x, y = float(traj.x[k]), float(traj.y[k])
    return [[x - half, y - half], [x + half, y - half], [x + half, y + half], [x - half, y + half]]


def with_zones(yard, tmp_path, zones):
    path = fresh_copy(yard.parent, tmp_path)
    return edit_site(path, lambda d: d.update(zones=zones))


def test_a_keepout_zone_on_the_route_is_never_entered(yard, free_plan, tmp_path):
    poly = square_on_route(free_plan, 0.3, 1.0)
    radius = free_plan.robots[0].robot.radius
    before = free_plan.robots[0].timed.trajectory
    assert (distance(poly, before.x, before.y) < radius).any()  # the route without the zone goes through it
    site = load_site(with_zones(yard, tmp_path, [{"id": "works", "kind": "keepout", "polygon": poly}]))
    plan = plan_site(site)
    traj = plan.robots[0].timed.trajectory
    assert distance(poly, traj.x, traj.y).min() >= radius - 1e-6  # no part of the footprint inside
    assert plan.robots[0].duration_s > free_plan.robots[0].duration_s  # the way around is longer
    for rp in plan.robots:
        check_trajectory(rp.timed, site.limits(rp.robot.id))
    assert rp.order.cost_s == pytest.approx(rp.duration_s, rel=0.02)  # the ordering's legs went around it too


def test_a_speed_zone_caps_the_speed_wherever_the_footprint_overlaps_it(yard, free_plan, tmp_path):
    poly = square_on_route(free_plan, 0.5, 3.0)
    site = load_site(with_zones(yard, tmp_path, [{"id": "bay-slow", "kind": "speed", "max_speed": 0.3, "polygon": poly}]))
    plan = plan_site(site)
    rp = plan.robots[0]
    traj = rp.timed.trajectory
    over = distance(poly, traj.x, traj.y) <= rp.robot.radius
    assert over.sum() > 10 and free_plan.robots[0].timed.trajectory.v.max() > 1.0
    assert traj.v[over].max() <= 0.3 * 1.01 + 1e-9
    assert rp.duration_s > free_plan.robots[0].duration_s
    check_trajectory(rp.timed, site.limits(rp.robot.id))


def test_a_zone_for_an_unknown_robot_is_refused(yard, free_plan, tmp_path):
    poly = square_on_route(free_plan, 0.3, 1.0)
    path = with_zones(yard, tmp_path, [{"id": "works", "kind": "keepout", "polygon": poly, "robots": ["dog-9"]}])
    with pytest.raises(ConfigError, match=r"zones\[0\] \(works\)\.robots: unknown robot 'dog-9'"):
        load_site(path)


@pytest.mark.parametrize("zone, says", [
    ({"id": "z", "kind": "keepout", "polygon": [[0, 0], [4, 4], [4, 0], [0, 3]]}, r"zones\[0\] \(z\): .*polygon is not simple"),
    ({"id": "z", "kind": "keepout", "polygon": [[0, 0], [1, 1]]}, r"zones\[0\] \(z\)\.polygon: .*at least 3"),
    ({"id": "z", "kind": "speed", "polygon": [[0, 0], [4, 0], [4, 4]]}, "a speed zone needs max_speed"),
    ({"id": "z", "kind": "fast", "polygon": [[0, 0], [4, 0], [4, 4]]}, r"zones\[0\] \(z\)\.kind: Input should be 'keepout' or 'speed'"),
])
def test_malformed_zones_are_refused_naming_the_key(yard, tmp_path, zone, says):
    with pytest.raises(ConfigError, match=says):
        load_site(with_zones(yard, tmp_path, [zone]))


def test_a_point_inside_a_keepout_zone_is_refused_naming_both(yard, tmp_path):
    site = load_site(yard)
    p = site.config.inspection[1]
    x, y = p.pose[0], p.pose[1]
    poly = [[x - 0.5, y - 0.5], [x + 0.5, y - 0.5], [x + 0.5, y + 0.5], [x - 0.5, y + 0.5]]
    with pytest.raises(ConfigError, match=rf"inspection\[1\] \({p.id}\)\.pose: .* inside keep-out zone closed-bay"):
        load_site(with_zones(yard, tmp_path, [{"id": "closed-bay", "kind": "keepout", "polygon": poly}]))


def test_zones_are_drawn_in_the_plan_picture(yard, free_plan, tmp_path):
    from mission.views.outputs import write_plan_outputs

    poly = square_on_route(free_plan, 0.5, 3.0)
    site = load_site(with_zones(yard, tmp_path, [{"id": "bay-slow", "kind": "speed", "max_speed": 0.3, "polygon": poly}]))
    plain = write_plan_outputs(free_plan, tmp_path / "plain")
    zoned = write_plan_outputs(plan_site(site), tmp_path / "zoned")
    png = [p for p in zoned if p.name == "plan.png"][0]
    assert png.stat().st_size > 0 and png.read_bytes() != [p for p in plain if p.name == "plan.png"][0].read_bytes()


def test_zones_are_in_the_record_and_the_record_audits(yard, free_plan, tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from mission.audit.check import audit
    from mission.audit.log import MissionLog

    poly = square_on_route(free_plan, 0.5, 3.0)
    site = load_site(with_zones(yard, tmp_path, [{"id": "bay-slow", "kind": "speed", "max_speed": 0.3, "polygon": poly}]))
    plan = plan_site(site)
    mlog = MissionLog(tmp_path / "records", plan)
    mlog.close()
    path = next((tmp_path / "records").rglob("*.mcap"))
    with open(path, "rb") as f:  # the zones' channel: foxglove.SceneUpdate in protobuf
        scenes = [m for _s, c, _m, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/zones"])]
    zone = next(e for e in scenes[-1].entities if e.id == "zone/bay-slow")
    assert [[p.x, p.y] for p in zone.lines[0].points[:-1]] == poly and "0.3 m/s" in zone.texts[0].text
    report = audit(path)
    assert report.ok, report
