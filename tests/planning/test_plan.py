"""mission.planning.plan and patrol plan, end to end on small generated sites and the demo site."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from mission.cli import main
from mission.planning.plan import plan_mission
from tests.checks import check_trajectory
from tests.sites import edit_site, make_site


@pytest.fixture(scope="module")
def one_robot(tmp_path_factory):
    return make_site(tmp_path_factory.mktemp("one"), points=8, robots=1)


@pytest.fixture(scope="module")
def two_robots(tmp_path_factory):
    return make_site(tmp_path_factory.mktemp("two"), points=14, robots=2)


def test_one_robot_plan_end_to_end(one_robot):
    plan = plan_mission(one_robot)
    (rp,) = plan.robots
    points = [p.id for p in plan.site.config.inspection]
    assert rp.order.method == "exact"
    visited = list(rp.point_ids)
    assert sorted(visited) == sorted(points) and rp.stop_ids[-1] == "dog-1:start"
    stops = rp.timed.stops
    assert all(a.depart_s <= b.eta_s for a, b in zip(stops[:-1], stops[1:]))
    for st in stops:
        p = next((p for p in plan.site.config.inspection if p.id == st.id), None)
        if p is not None:  # the robot stops on the point, faces the equipment and dwells
            assert (st.x, st.y) == pytest.approx(p.pose[:2]) and st.dwell_s == p.dwell
            i = int(np.argmin(np.abs(rp.timed.trajectory.t - (st.depart_s - 0.5 * st.dwell_s))))
            assert rp.timed.trajectory.yaw[i] == pytest.approx(p.pose[2], abs=1e-9)
    check_trajectory(rp.timed, rp.robot.limits())
    traj = rp.timed.trajectory
    assert (traj.x[-1], traj.y[-1]) == pytest.approx(rp.robot.start[:2])
    assert rp.duration_s == pytest.approx(traj.t[-1]) and rp.length_m == pytest.approx(traj.s[-1])
    for seg in rp.segments:
        for leg in seg.route.legs:
            assert leg.clearance.min() >= rp.robot.radius


def test_two_robots_share_the_points(two_robots):
    plan = plan_mission(two_robots)
    assert [rp.robot.id for rp in plan.robots] == ["dog-1", "dog-2"]
    visited = [s for rp in plan.robots for s in rp.point_ids]
    assert sorted(visited) == sorted(p.id for p in plan.site.config.inspection)
    assert all(rp.point_ids for rp in plan.robots)  # both robots work


def test_plan_is_deterministic_bit_for_bit(two_robots):
    a, b = plan_mission(two_robots), plan_mission(two_robots)
    assert a.mission_id == b.mission_id and a.to_json() == b.to_json()
    c = plan_mission(two_robots, points=[p.id for p in a.site.config.inspection[:5]])
    assert c.mission_id != a.mission_id


def test_plan_json_has_the_fixed_fields(one_robot):
    doc = json.loads(plan_mission(one_robot).to_json())
    assert set(doc) >= {"mission_id", "robots"}
    r = doc["robots"][0]
    assert set(r) >= {"robot", "stops", "length_m", "duration_s", "trajectory"}
    assert set(r["stops"][0]) >= {"id", "eta_s", "depart_s"}
    assert set(r["trajectory"]) >= {"t", "x", "y", "yaw", "v", "a"}
    n = len(r["trajectory"]["t"])
    assert all(len(r["trajectory"][k]) == n for k in ("x", "y", "yaw", "v", "a"))
    assert doc["inputs"]["site_sha256"] and doc["inputs"]["map_sha256"] and doc["version"]


def test_patrol_plan_writes_outputs_and_reports(one_robot, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["plan", str(one_robot), "--out", str(out), "--json"])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    doc = json.loads(stdout)
    assert json.loads((out / "plan.json").read_text()) == doc
    for name in ("plan.png", "timeline.png", "speed-dog-1.png"):
        with Image.open(out / name) as im:
            assert im.format == "PNG"
    assert "ETA" in stderr and doc["robots"][0]["stops"][0]["id"] in stderr
    assert not [p for p in out.iterdir() if p.name.startswith(".plan-")]
    # the stages line names every stage the wall time went to, the pictures too
    stages = next(line for line in stderr.splitlines() if line.startswith("stages: "))
    for name in ("validation", "cost_matrix", "order", "segments", "plan.json", "plan.png", "timeline.png", "speed", "total"):
        assert f"{name} " in stages, (name, stages)


def test_the_map_is_drawn_at_the_pictures_resolution_and_a_thin_wall_stays():
    import numpy as np

    from mission.views.figures import map_image

    occ = np.zeros((5000, 7001), dtype=bool)
    occ[:, 3500] = True  # a wall one cell thick
    occ[1234, 17] = True  # a post of one cell
    rgb, (rows, cols) = map_image(occ, max_px=2400)
    f = cols // rgb.shape[1]
    assert rgb.dtype == np.uint8 and max(rgb.shape[:2]) <= 2400 and (rows, cols) == (rgb.shape[0] * f, rgb.shape[1] * f)
    assert rows >= 5000 and cols >= 7001 and f == 3
    blocked = (rgb == 38).all(axis=2)
    assert blocked[:, 3500 // f].all() and blocked.sum() == rgb.shape[0] + 1 and blocked[1234 // f, 17 // f]
    small, _ = map_image(np.eye(10, dtype=bool))
    assert (small[..., 0] == 38).sum() == 10  # (a small map: cell for pixel)


def test_patrol_plan_bad_input_writes_nothing(one_robot, tmp_path, capsys):
    bad = one_robot.parent / "bad-site.yaml"  # beside the map it names
    bad.write_text(one_robot.read_text().replace("vmax: 1.2", "vmax: -1.2", 1))
    out = tmp_path / "out"
    code = main(["plan", str(bad), "--out", str(out)])
    _, stderr = capsys.readouterr()
    assert code == 2 and "robots[0] (dog-1).vmax" in stderr
    assert not out.exists() or not any(out.iterdir())
    code = main(["plan", str(one_robot), "--out", str(out), "--points", "NOPE"])
    _, stderr = capsys.readouterr()
    assert code == 2 and "NOPE" in stderr


def test_demo_site_plans(demo_map):
    plan = plan_mission(demo_map.parent / "site.yaml")
    assert len(plan.robots) == 2
    total = sum(len(rp.point_ids) for rp in plan.robots)
    assert total == 30
    for rp in plan.robots:
        check_trajectory(rp.timed, rp.robot.limits())


@pytest.fixture(scope="module")
def limited(tmp_path_factory):
    """Two robots; a window that forces an order, one nobody can meet, one point only dog-2 may
    inspect (its camera), and a battery limit on dog-1."""
    path = make_site(tmp_path_factory.mktemp("limits"), points=9, robots=2)
    free = plan_mission(path)
    first = {rp.robot.id: list(rp.point_ids) for rp in free.robots}

    def edit(doc):
        pts = {p["id"]: p for p in doc["inspection"]}
        pts[first["dog-1"][0]]["window_s"] = [150, 400]  # its first point: not before 150 s
        pts[first["dog-2"][-1]]["window_s"] = [0, 1]  # nobody gets anywhere in 1 s
        pts[first["dog-1"][1]]["robots"] = ["dog-2"]
        doc["robots"][0]["max_mission_s"] = 0.8 * next(rp.duration_s for rp in free.robots if rp.robot.id == "dog-1")

    edit_site(path, edit)
    return path, first


@pytest.mark.parametrize("fleet_search", ["ortools", "pyvrp"])
def test_windows_robot_restrictions_and_battery_hold_on_the_final_timing(limited, fleet_search):
    from dataclasses import replace

    from mission.site.loading import load_site
    from mission.planning.plan import plan_site

    path, first = limited
    site = load_site(path)
    site = replace(site, config=site.config.model_copy(update={"planner": site.config.planner.model_copy(update={"fleet_search": fleet_search})}))
    plan = plan_site(site)
    assert all(rp.order.method.startswith(fleet_search) for rp in plan.robots)
    cfg = {p.id: p for p in plan.site.config.inspection}
    unserved = {u.id: u.reason for u in plan.limits.unserved}
    impossible = first["dog-2"][-1]
    assert impossible in unserved and "window closes at 1 s" in unserved[impossible]
    assert plan.limits.late == () and plan.limits.over_max_mission == ()
    # the order's estimate is the timed patrol's, so ordering again for the limits is needed
    # at most once; how often it ran is in the plan (when it ran)
    assert plan.limits.reorders <= 1
    assert plan.to_dict()["limits"].get("reorders", 0) == plan.limits.reorders
    served = set()
    for rp in plan.robots:
        check_trajectory(rp.timed, rp.robot.limits())
        if rp.robot.max_mission_s is not None:
            assert rp.duration_s <= rp.robot.max_mission_s
        for st in rp.timed.stops:
            p = cfg.get(st.id)
            if p is None:
                continue
            served.add(st.id)
            if p.window_s is not None:
                assert p.window_s[0] - 1e-9 <= st.eta_s <= p.window_s[1]
            if p.robots is not None:
                assert rp.robot.id in p.robots
    assert served | set(unserved) == set(cfg) and not served & set(unserved)  # every point served or reported
    assert plan_site(site).to_json() == plan.to_json()


def test_of_the_orders_tried_the_best_is_one_that_meets_the_limits():
    """An order whose timed legs turned out longer may break a window or a max_mission_s it met
    on the guesses: the plan takes one that keeps them, even if its last robot is back later."""
    from mission.planning.ordering import Routing, Tour
    from mission.planning.plan import best_tried, limits_missed

    dwell = np.array([0.0, 5.0, 5.0])
    T = np.array([[0.0, 15.0, 25.0], [10.0, 0.0, 15.0], [20.0, 15.0, 0.0]])  # (the dwell at j included)
    windows = [None, (0.0, 25.0)]  # point 1's inspection begins by 25 s
    assert limits_missed((0, 1), T, False, windows, None, dwell) == 0  # it begins at 15 + 15 - 5 = 25 s
    assert limits_missed((1, 0), T, False, windows, None, dwell) == 0  # at 25 - 5 = 20 s
    assert limits_missed((0, 1), T, False, [None, (0.0, 24.0)], None, dwell) == 1
    assert limits_missed((0, 1), T, True, windows, 49.9, dwell) == 1  # back at 25 + 5 + 20 = 50 s
    assert limits_missed((0, 1), T, True, windows, 50.0, dwell) == 0
    assert limits_missed((1,), T, True, [None, (30.0, 40.0)], 54.9, dwell) == 1  # waits to 30 s, back at 55 s
    assert limits_missed((1,), T, True, [None, (30.0, 40.0)], 55.0, dwell) == 0
    assert limits_missed((1,), T, True, [None, (0.0, 10.0)], 54.0, dwell) == 1  # too late, and no battery limit missed
    quick = Routing((Tour((0, 1), 0.0, "x"), Tour((), 0.0, "x")))  # 30 s
    slow = Routing((Tour((1, 0), 0.0, "x"), Tour((), 0.0, "x")))  # 40 s
    tight = [None, (0.0, 24.0)]  # the quick one is late at point 1
    chosen = best_tried([quick, slow], [T, T], [False, False], tight, [None, None], dwell)
    assert chosen.orders[0].sequence == (1, 0) and chosen.orders[0].cost_s == pytest.approx(40.0)
    assert best_tried([quick, slow], [T, T], [False, False], windows, [None, None], dwell).orders[0].sequence == (0, 1)


def test_patrol_plan_says_what_it_could_not_serve(limited, tmp_path, capsys):
    path, first = limited
    assert main(["plan", str(path), "--out", str(tmp_path / "out"), "--json"]) == 0
    out, err = capsys.readouterr()
    assert f"NOT SERVED {first['dog-2'][-1]}" in err
    assert json.loads(out)["limits"]["unserved"]


def test_bad_window_and_unknown_robot_are_refused(one_robot):
    from mission.site.loading import load_site
    from planner import ConfigError

    for key, value, msg in (("window_s", [50, 10], "window_s must be"), ("robots", ["dog-9"], "unknown robot 'dog-9'")):
        bad = one_robot.parent / f"bad-{key}.yaml"
        bad.write_text(one_robot.read_text())
        edit_site(bad, lambda d: d["inspection"][2].update({key: value}))
        with pytest.raises(ConfigError, match=rf"inspection\[2\] \(.*\)\.{key}: .*{msg}"):
            load_site(bad)


def test_the_pooled_map_is_each_blocks_any_and_the_tight_box_is_matplotlibs(tmp_path):
    """The map's blocks or-ed row by row then column by column are the blocks' ``any``; and
    the box the pictures crop to, found with the map hidden, gives the file "tight" gives."""
    import io

    import numpy as np

    from mission.views.figures import _map_axes, _tight_box, map_image
    from planner.grid import Grid

    occ = np.random.default_rng(7).random((1001, 2503)) < 0.02  # (sizes no block divides)
    rgb, (rows, cols) = map_image(occ, max_px=600)
    f = cols // rgb.shape[1]
    padded = np.zeros((rows, cols), dtype=bool)
    padded[:occ.shape[0], :occ.shape[1]] = occ
    assert f == 5 and np.array_equal((rgb == 38).all(axis=2), padded.reshape(rows // f, f, cols // f, f).any(axis=(1, 3)))
    fig, ax, _ = _map_axes(Grid.from_array(occ, resolution=0.05), "a map")
    ax.plot([1.0, 100.0], [1.0, 40.0], label="a route")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))  # (outside the axes: the box is wider than the figure)
    box = _tight_box(fig)
    assert box != "tight" and box.x1 > fig.get_size_inches()[0]
    files = []
    for how in ("tight", box):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", bbox_inches=how)
        files.append(buf.getvalue())
    assert files[0] == files[1] and len(fig.axes[0].images) == 1 and fig.axes[0].images[0].get_visible()
