"""What a new user met (issue 13): a finished order re-driven by a restarted robot, refusals the
service never heard of, mistakes accepted silently, and rough edges of the CLI. Real sites, real
Zenoh sessions on loopback, real records."""

from __future__ import annotations

import json
import time

import pytest

from mission.audit.check import audit
from mission.cli import build_parser, main
from mission.service.client import request_mission
from mission.site.loading import load_site
from mission.views.figures import _busy_spans
from mission.planning.plan import plan_site
from mission.vda.orders import build_order
from planner import ConfigError, PlanningError
from planner.timing import StopTime
from tests.running import Bus, free_endpoint, serving, start_robot, wait_for
from tests.sites import edit_site, fresh_copy, make_site
from transport.errors import TransportError
from transport.messages import timestamp
from transport.record import read
from transport.zenoh import LinkOptions, open_session


@pytest.fixture(scope="module")
def site_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("newuser")
    make_site(folder, points=4, robots=2)
    return folder


@pytest.fixture
def site_path(site_dir, tmp_path):
    return fresh_copy(site_dir, tmp_path)


# --- the defect: a finished order driven again, a refusal nobody heard -------------------------------
def test_a_robot_restarted_after_its_mission_never_drives_it_again(site_path):
    site = load_site(site_path)
    with serving(site) as (bus, service, robots, _):
        time.sleep(0.3)
        first = request_mission(bus.open(), site.config.site, {"robots": ["dog-1"]})
        assert service.wait_finished(first["mission_id"], 60)
        robots["dog-1"].close()
        again = start_robot(bus, site, "dog-1")  # restarted: no memory, joins late
        try:
            time.sleep(1.5)  # the cache (cleared) has had its chance
            assert again.sim.order is None and again.received["order"] <= 1
            second = request_mission(bus.open(), site.config.site, {"robots": ["dog-1"]})
            assert second["mission_id"] != first["mission_id"]
            assert service.wait_finished(second["mission_id"], 60), again.sim.errors
            assert again.sim.errors == []
        finally:
            again.close()


def test_a_refused_order_reaches_the_service_and_the_mission_goes_on(site_path, tmp_path):
    site = load_site(site_path)
    records = tmp_path / "missions"
    with serving(site, records_dir=records) as (bus, service, robots, _):
        # dog-2 is busy with an order the service does not know of (another master's)
        other = plan_site(site, robots=["dog-2"], label="elsewhere")
        order, traj = build_order(other.robots[0], "elsewhere-1", 0, 1, timestamp(time.time()), site.config.site)
        sim = robots["dog-2"].sim
        with robots["dog-2"]._lock:
            sim.speed = sim.rate = 2.0  # long enough to be still at it when our order comes (its rate is what it drives by)
            assert sim.accept_order(order, robots["dog-2"].clock())
            sim.accept_trajectory(traj, robots["dog-2"].clock())
        time.sleep(0.3)
        reply = request_mission(bus.open(), site.config.site, {})
        mid = reply["mission_id"]
        assert {r["robot"] for r in reply["robots"]} == {"dog-1", "dog-2"}
        # dog-2 refuses (busy); the service hears it, drops dog-2 and hands its points to dog-1
        wait_for(lambda: service.core.progress["dog-2"].dropped, 20, "the refusal to reach the service")
        assert "refused its order" in service.core.progress["dog-2"].dropped and "orderError" in service.core.progress["dog-2"].dropped
        assert service.wait_finished(mid, 60)
        points = {p.id for p in site.config.inspection}
        reached = {r.id for r in service.core.progress["dog-1"].reached}
        assert points <= reached  # every point inspected, by dog-1
        # no longer busy: the next request for dog-2 is not refused with "robots busy"
        assert not service.busy(["dog-2"])
    state = json.loads(_missions_json(records))
    row = next(m for m in state if m["mission_id"] == mid)
    assert row["status"] == "finished" and "dog-2 refused its order" in row["reason"]
    assert any("dog-2 rejected orderUpdateId 0" in a and "orderError" in a for a in row["alarms"])  # the operator sees the rejection
    record = next(records.rglob(f"{mid}.mcap"))
    events = [json.loads(d) for t, _s, _l, d in read(record).messages if t == "patrol/events"]
    assert any(e["kind"] == "order refused" and e["robot"] == "dog-2" and "busy" in e["text"] for e in events)
    # the audit compares in the robot's time: the robots ran at 150x
    report = audit(record)
    assert report.ok, report.checks
    dog1 = next(r for r in report.robots if r.robot == "dog-1")
    assert dog1.time_factor == 150.0


def _missions_json(records) -> str:
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["missions", "--records", str(records), "--json"]) == 0
    return out.getvalue()


def test_the_busy_refusal_names_the_option_that_changes_the_mission(site_path):
    site = load_site(site_path)
    with serving(site, speed=5.0) as (bus, service, robots, _):
        time.sleep(0.3)
        client = bus.open()
        first = request_mission(client, site.config.site, {"robots": ["dog-1"]})
        with pytest.raises(PlanningError, match=f"patrol request --mission {first['mission_id']}"):
            request_mission(client, site.config.site, {"robots": ["dog-1"]})
        assert build_parser().parse_args(["request", "--mission", first["mission_id"], "--site", str(site_path)]).mission == first["mission_id"]


# --- accepted silently before ------------------------------------------------------------------------
def expect(path, *parts):
    with pytest.raises(ConfigError) as info:
        load_site(path)
    for p in parts:
        assert p in str(info.value), str(info.value)


def test_a_pose_without_its_yaw_is_refused(site_path):
    edit_site(site_path, lambda d: d["inspection"][1].update(pose=d["inspection"][1]["pose"][:2]))
    expect(site_path, "inspection[1]", ".pose", "the yaw is required")


def test_a_start_without_its_yaw_is_refused(site_path):
    edit_site(site_path, lambda d: d["robots"][0].update(start=d["robots"][0]["start"][:2]))
    expect(site_path, "robots[0] (dog-1).start", "the yaw is required")


def test_degrees_and_impossible_limits_are_warned_about(site_path, capsys):
    edit_site(site_path, lambda d: (d["inspection"][0]["pose"].__setitem__(2, 90), d["robots"][1].update(vmax=1000)))
    site = load_site(site_path)
    assert any("inspection[0]" in w and "radians, not degrees" in w for w in site.warnings)
    assert any("robots[1] (dog-2).vmax" in w and "1000" in w for w in site.warnings)
    assert len(site.warnings) == 2
    assert main(["schedule", str(site_path), "--date", "2026-12-19"]) == 0
    assert "warning:" in capsys.readouterr().err


def test_a_robot_that_can_reach_no_point_is_refused(site_path):
    # dog-2's start walled in: a ring of wall drawn into a copy of the map around it
    import numpy as np
    import yaml
    from PIL import Image

    doc = yaml.safe_load(site_path.read_text())
    x, y = doc["robots"][1]["start"][:2]
    folder = site_path.parent
    meta = yaml.safe_load((folder / "map.yaml").read_text())
    img = np.array(Image.open(folder / meta["image"]))
    res = meta["resolution"]
    col, row = int(x / res), img.shape[0] - 1 - int(y / res)
    ring = img.copy()
    r0, r1, c0, c1 = row - 15, row + 15, col - 15, col + 15
    ring[r0:r1, c0:c0 + 2] = ring[r0:r1, c1 - 2:c1] = 0
    ring[r0:r0 + 2, c0:c1] = ring[r1 - 2:r1, c0:c1] = 0
    Image.fromarray(ring).save(folder / "pocket.pgm")
    (folder / "pocket.yaml").write_text((folder / "map.yaml").read_text().replace(meta["image"], "pocket.pgm"))
    edit_site(site_path, lambda d: d.update(map="pocket.yaml"))
    expect(site_path, "robots[1] (dog-2).start", "no inspection point can be reached")


def test_unquoted_times_are_read_as_times_and_impossible_ones_refused(site_path):
    text = site_path.read_text()
    assert "at: 08:30" in text or "at: '08:30'" in text
    site_path.write_text(text.replace("at: '08:30'", "at: 22:00").replace("at: 08:30", "at: 22:00"))
    assert load_site(site_path).config.schedule[0].at == "22:00"  # YAML read 1320
    site_path.write_text(text.replace("at: '08:30'", "at: 25:00").replace("at: 08:30", "at: 25:00"))
    expect(site_path, "schedule[0] (morning).at", "'25:00'")
    site_path.write_text(text.replace("at: '08:30'", "at: 8:61").replace("at: 08:30", "at: 8:61"))
    expect(site_path, "schedule[0] (morning).at", "'8:61'")


def test_strict_plan_exits_1_when_a_point_is_not_served_and_the_picture_marks_it(site_path, tmp_path, capsys):
    edit_site(site_path, lambda d: d["inspection"][3].update(window_s=[0.0, 1.0]))  # no robot gets there within 1 s
    out = tmp_path / "out"
    assert main(["plan", str(site_path), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "NOT SERVED" in err
    assert main(["plan", "--site", str(site_path), "--out", str(out), "--strict"]) == 1
    assert "--strict" in capsys.readouterr().err
    plan = json.loads((out / "plan.json").read_text())
    assert [u["id"] for u in plan["limits"]["unserved"]] == [load_site(site_path).config.inspection[3].id]
    assert (out / "plan.png").stat().st_size > 10_000


def test_plan_points_take_tags(site_path, tmp_path, capsys):
    edit_site(site_path, lambda d: [d["inspection"][i].update(tags=["east"]) for i in (1, 3)])
    site = load_site(site_path)
    tag = "east"
    tagged = [site.config.inspection[1].id, site.config.inspection[3].id]
    assert main(["plan", str(site_path), "--out", str(tmp_path / "o"), "--points", tag, "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["request"]["points"] == tagged
    assert main(["plan", str(site_path), "--out", str(tmp_path / "o"), "--points", "no-such-tag"]) == 2
    assert "--points: unknown inspection point ids or tags ['no-such-tag']" in capsys.readouterr().err


# --- rough edges ---------------------------------------------------------------------------------------
def test_replay_topics_do_not_swallow_the_file_and_a_pattern_matching_nothing_fails(tmp_path, capsys):
    args = build_parser().parse_args(["replay", "--topics", "*/state", "rec.mcap"])
    assert args.file == "rec.mcap" and args.topics == ["*/state"]
    args = build_parser().parse_args(["replay", "rec.mcap", "--topics", "*/state", "--topics", "*/order"])
    assert args.topics == ["*/state", "*/order"]
    from transport.record import Recorder

    rec = Recorder(tmp_path / "r.mcap")
    rec.write("patrol/uagv/v2/patrol/dog-1/state", b"{}", "x", {"type": "object"})
    rec.close()
    assert main(["replay", str(tmp_path / "r.mcap"), "--topics", "*/nothing"]) == 2
    err = capsys.readouterr().err
    assert "no topic of" in err and "patrol/uagv/v2/patrol/dog-1/state" in err


def test_a_request_with_no_service_says_nothing_answers_and_how_long_it_waited():
    bus = Bus()
    try:
        with pytest.raises(PlanningError, match=r"no mission service is reachable on patrol/nowhere/missions.*after \d+\.\d s"):
            request_mission(bus.open(), "nowhere", {}, timeout=30)
    finally:
        bus.close()


def test_a_port_in_use_is_one_line_naming_the_endpoint():
    endpoint = free_endpoint()
    first = open_session(LinkOptions(listen=(endpoint,)))
    try:
        with pytest.raises(TransportError) as info:
            open_session(LinkOptions(listen=(endpoint,)))
        text = str(info.value)
        assert text.startswith(f"cannot listen on {endpoint}: the address is already in use") and ".rs" not in text and "\n" not in text
    finally:
        first.close()


def test_site_file_as_argument_or_option_everywhere_and_help_defaults(site_path, capsys):
    parser = build_parser()
    for cmd in (["plan"], ["serve"], ["schedule"], ["demo"], ["robot", "--id", "dog-1"], ["request"], ["secure-config"]):
        a = parser.parse_args([*cmd, str(site_path)])
        b = parser.parse_args([*cmd, "--site", str(site_path)])
        assert a.site_file == str(site_path) and b.site == str(site_path), cmd
    assert parser.parse_args(["schedule", str(site_path)]).date == "today"
    for cmd, default in ((["robot"], "--speed"), (["request"], "--timeout"), (["replay"], "--settle")):
        with pytest.raises(SystemExit):
            parser.parse_args([*cmd, "--help"])
        help_text = capsys.readouterr().out
        line = help_text[help_text.rindex(default):][:300]
        assert "(default" in line, (cmd, line)
    with pytest.raises(SystemExit):
        parser.parse_args(["--version"])
    assert capsys.readouterr().out.startswith("patrol ")


def test_the_demo_site_is_found_outside_the_repository(tmp_path, monkeypatch):
    from mission.site.loading import demo_site

    monkeypatch.chdir(tmp_path)
    path = demo_site()
    assert path.is_file() and load_site(path).config.site == "demo-substation"


def test_the_day_picture_spans_only_the_hours_with_patrols():
    def row(start_h, minutes):
        begin = start_h * 3600
        return ("p", [StopTime("a", 0.0, 0.0, eta_s=begin + 60, turn_s=0.0, dwell_s=0.0, depart_s=begin + minutes * 60)], begin)

    assert _busy_spans([row(8.5, 5), row(22, 10)]) == [(8, 9), (22, 23)]
    assert _busy_spans([row(8.5, 5), row(9.25, 50)]) == [(8, 11)]
    assert _busy_spans([]) == [(0, 24)]
