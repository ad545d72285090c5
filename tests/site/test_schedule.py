"""mission.site.schedule: the day's runs, a simulated day in milliseconds, scheduled patrols dispatched
to real robots on loopback (two days: two orders), tags, and patrol schedule."""

from __future__ import annotations

import json
import time
from datetime import date, datetime, timedelta

import pytest
from PIL import Image

from mission.cli import main
from mission.site.loading import load_site
from mission.site.nodes import order_of
from mission.site.schedule import Scheduler, queued_starts, runs_on
from planner import ConfigError
from tests.running import serving
from tests.sites import edit_site, make_site


@pytest.fixture(scope="module")
def site_path(tmp_path_factory):
    path = make_site(tmp_path_factory.mktemp("sched"), points=4, robots=2)

    def tag(doc):
        for p in doc["inspection"][:2]:
            p["tags"] = ["breakers-west"]
        doc["schedule"].append({"name": "west", "at": "13:15", "days": ["sat"], "robots": ["dog-2"], "points": ["breakers-west"]})

    return edit_site(path, tag)


@pytest.fixture(scope="module")
def site(site_path):
    return load_site(site_path)


def test_runs_of_a_weekday_and_a_weekend_day(site):
    monday, saturday = date(2026, 12, 14), date(2026, 12, 19)
    assert [(r.entry.name, r.when.strftime("%H:%M")) for r in runs_on(site, monday)] == [("morning", "08:30"), ("night", "22:00")]
    sat = runs_on(site, saturday)
    assert [(r.entry.name, r.when.strftime("%H:%M")) for r in sat] == [("west", "13:15"), ("night", "22:00")]
    west = sat[0].request
    assert west["robots"] == ["dog-2"] and west["points"] == [p.id for p in site.config.inspection[:2]]


def test_a_simulated_day_dispatches_each_run_once_at_its_time(site):
    dispatched = []
    start = datetime(2026, 12, 14, 0, 0)
    sched = Scheduler(site, lambda run: dispatched.append((run.key, now[0])), start)
    now = [start]
    for minute in range(1, 2 * 24 * 60 + 1):  # two days, one tick a minute
        now[0] = start + timedelta(minutes=minute)
        sched.tick(now[0])
    sched.tick(now[0])  # ticking again dispatches nothing new
    assert [k for k, _ in dispatched] == [
        "morning@2026-12-14T08:30", "night@2026-12-14T22:00", "morning@2026-12-15T08:30", "night@2026-12-15T22:00"]
    for key, when in dispatched:
        assert when.strftime("%Y-%m-%dT%H:%M") == key.split("@")[1]


def test_scheduled_patrols_reach_the_robots_two_days_running(site, tmp_path):
    with serving(site, tmp_path / "missions", speed=200.0) as (_bus, service, _robots, _):
        sched = Scheduler(site, service.patrols.run, datetime(2026, 12, 14, 8, 0))
        ids = []
        for now in (datetime(2026, 12, 14, 8, 31), datetime(2026, 12, 14, 22, 1), datetime(2026, 12, 15, 8, 31)):
            (run,) = sched.tick(now)  # one patrol at a time: each ends before the next is due
            mission_id = next(m for m, p in service.core.plans.items() if p.request.label == f"schedule {run.key}")
            ids.append(mission_id)
            assert service.wait_finished(mission_id, 60.0), run.key
        assert len(set(ids)) == 3  # a new orderId each time, so the robots take the same patrol again
        assert len(list((tmp_path / "missions").rglob("*.mcap"))) == 3


def test_unknown_schedule_tag_is_refused(site_path, tmp_path):
    bad = site_path.parent / "bad-tag.yaml"
    bad.write_text(site_path.read_text())
    edit_site(bad, lambda d: d["schedule"][-1].update(points=["breakers-east"]))
    with pytest.raises(ConfigError, match="unknown inspection point or tag 'breakers-east'"):
        load_site(bad)


def test_patrol_schedule_prints_and_draws_the_day(site_path, tmp_path, capsys):
    png = tmp_path / "day.png"
    assert main(["schedule", str(site_path), "--date", "2026-12-19", "--png", str(png), "--json"]) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert [m["name"] for m in doc["missions"]] == ["west", "night"]
    west = doc["missions"][0]["robots"][0]
    assert west["robot"] == "dog-2" and west["stops"][0]["eta"] > "13:15:00"
    assert "13:15 west" in err
    with Image.open(png) as im:
        assert im.format == "PNG"
    assert main(["schedule", str(site_path), "--date", "19/12/2026"]) == 2


def test_queued_starts_wait_for_the_robots_of_an_earlier_patrol():
    t = datetime(2026, 12, 20, 10, 0)
    starts = queued_starts([
        (t, {"dog-1": 600.0, "dog-2": 300.0}),
        (t + timedelta(minutes=1), {"dog-2": 100.0}),  # dog-2 is back at 10:05
        (t + timedelta(minutes=2), {"dog-3": 50.0}),  # another robot: on time
        (t + timedelta(minutes=3), {"dog-1": 10.0, "dog-2": 10.0}),  # dog-1 back at 10:10
    ])
    assert starts == [t, t + timedelta(minutes=5), t + timedelta(minutes=2), t + timedelta(minutes=10)]


@pytest.fixture(scope="module")
def overlap_path(site_path):
    path = site_path.parent / "overlap.yaml"
    path.write_text(site_path.read_text())
    return edit_site(path, lambda d: d.update(schedule=[
        {"name": "first", "at": "10:00", "days": ["sun"], "robots": ["dog-1"]},
        {"name": "second", "at": "10:01", "days": ["sun"], "robots": ["dog-1"], "points": [d["inspection"][0]["id"]]},
    ]))


def test_an_overlapping_patrol_is_queued_until_its_robot_is_back(overlap_path, tmp_path):
    site = load_site(overlap_path)
    with serving(site, tmp_path / "missions", speed=100.0) as (_bus, service, robots, _):
        sched = Scheduler(site, service.patrols.run, datetime(2026, 12, 20, 9, 0))
        assert len(sched.tick(datetime(2026, 12, 20, 10, 2))) == 2  # both due at once: dog-1 takes the first
        assert [run.entry.name for run in service.patrols.queued] == ["second"]
        first = next(m for m, p in service.core.plans.items() if (p.request.label or "").startswith("schedule first"))
        assert service.wait_finished(first, 60.0)
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not any((p.request.label or "").startswith("schedule second") for p in service.core.plans.values()):
            time.sleep(0.05)
        second = next(m for m, p in service.core.plans.items() if (p.request.label or "").startswith("schedule second"))
        assert service.wait_finished(second, 60.0) and service.patrols.queued == []
        sim = robots["dog-1"].sim
        assert sim.order.orderId == order_of(second, "dog-1") and not sim.errors  # taken, not refused as busy


def test_patrol_schedule_shows_the_queued_start(overlap_path, capsys):
    assert main(["schedule", str(overlap_path), "--date", "2026-12-20", "--json"]) == 0
    out, err = capsys.readouterr()
    first, second = json.loads(out)["missions"]
    start = datetime.fromisoformat(first["start"])  # ISO 8601 with the site's UTC offset (here the host's zone)
    assert start.tzinfo is not None and start.replace(tzinfo=None) == datetime(2026, 12, 20, 10, 0)
    back = datetime.fromisoformat(first["start"]) + timedelta(seconds=first["robots"][0]["duration_s"])
    assert datetime.fromisoformat(second["start"]) >= back.replace(microsecond=0) and "queued until" in err
