"""The site's own clock: schedule times are wall-clock times in the site's ``timezone`` (IANA,
tzdata), across DST changes (a time in the spring-forward gap runs at the first minute after it,
a time of the fall-back hour runs once, at the first); ``except`` dates and ``blackout`` ranges
leave a day empty and say why; ``patrol schedule --json`` gives ISO 8601 with the UTC offset;
the service's scheduler, fed UTC, dispatches at the site's instant."""

from __future__ import annotations

import json
from datetime import date, datetime, timedelta, timezone

import pytest

from mission.cli import main
from mission.site.loading import load_site
from mission.errors import ConfigError
from mission.site.schedule import Scheduler, runs_on, why_none
from tests.sites import edit_site, make_site

UTC = timezone.utc


@pytest.fixture(scope="module")
def berlin(tmp_path_factory):
    return make_site(tmp_path_factory.mktemp("berlin"), points=3, robots=1, timezone="Europe/Berlin", schedule=[
        {"name": "night", "at": "02:30", "days": ["sun"], "robots": ["dog-1"], "points": "all"},
        {"name": "morning", "at": "08:30", "except": ["2026-12-25"], "robots": ["dog-1"], "points": "all"},
    ], blackout=["2026-12-31..2027-01-01", {"from": "2026-08-03", "to": "2026-08-04", "reason": "outage"}])


def test_a_time_in_the_spring_forward_gap_runs_at_the_first_minute_after_it(berlin):
    site = load_site(berlin)
    (night,) = [r for r in runs_on(site, date(2026, 3, 29)) if r.entry.name == "night"]  # 02:00-03:00 does not exist
    assert night.when.isoformat() == "2026-03-29T03:00:00+02:00"


def test_a_time_of_the_fall_back_hour_runs_once_at_the_first(berlin):
    site = load_site(berlin)
    nights = [r for r in runs_on(site, date(2026, 10, 25)) if r.entry.name == "night"]  # 02:30 happens twice
    assert len(nights) == 1 and nights[0].when.isoformat() == "2026-10-25T02:30:00+02:00"
    # the scheduler, fed UTC minute by minute through the night, dispatches it once
    seen = []
    sched = Scheduler(site, seen.append, datetime(2026, 10, 24, 22, 0, tzinfo=UTC))
    t = datetime(2026, 10, 24, 22, 0, tzinfo=UTC)
    while t < datetime(2026, 10, 25, 3, 0, tzinfo=UTC):
        t += timedelta(minutes=1)
        sched.tick(t)
    assert [r.entry.name for r in seen] == ["night"]
    assert seen[0].when.astimezone(UTC).isoformat() == "2026-10-25T00:30:00+00:00"


def test_except_dates_and_blackouts_leave_the_day_empty_and_say_why(berlin):
    site = load_site(berlin)
    assert [r.entry.name for r in runs_on(site, date(2026, 12, 24))] == ["morning"]
    assert runs_on(site, date(2026, 12, 25)) == [] and why_none(site, date(2026, 12, 25)) == "morning: except 2026-12-25"
    for day in (date(2026, 12, 31), date(2027, 1, 1)):
        assert runs_on(site, day) == [] and why_none(site, day) == "blackout 2026-12-31..2027-01-01"
    assert why_none(site, date(2026, 8, 4)) == "blackout 2026-08-03..2026-08-04 (outage)"


def test_a_new_york_site_on_a_utc_host(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("TZ", "UTC")
    path = make_site(tmp_path, points=3, robots=1, timezone="America/New_York",
                     schedule=[{"name": "morning", "at": "08:30", "robots": ["dog-1"], "points": "all"}])
    assert main(["schedule", str(path), "--date", "2026-12-14", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["timezone"] == "America/New_York" and doc["missions"][0]["start"] == "2026-12-14T08:30:00-05:00"
    site = load_site(path)
    seen = []
    sched = Scheduler(site, seen.append, datetime(2026, 12, 14, 13, 0, tzinfo=UTC))
    sched.tick(datetime(2026, 12, 14, 13, 29, tzinfo=UTC))
    assert seen == []  # 08:29 in New York
    sched.tick(datetime(2026, 12, 14, 13, 31, tzinfo=UTC))
    assert [r.key for r in seen] == ["morning@2026-12-14T08:30"]
    # in summer the same wall-clock time is an hour earlier in UTC
    (summer,) = runs_on(site, date(2026, 7, 1))
    assert summer.when.astimezone(UTC).hour == 12


def test_patrol_schedule_says_why_a_day_is_empty(berlin, capsys):
    assert main(["schedule", str(berlin), "--date", "2026-12-25", "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["missions"] == [] and doc["none_because"] == "morning: except 2026-12-25"
    assert "times in Europe/Berlin" in captured.err and "morning: except 2026-12-25" in captured.err


@pytest.mark.parametrize("edit, says", [
    (lambda d: d.update(timezone="Mars/Olympus"), "timezone: .*unknown time zone 'Mars/Olympus'"),
    (lambda d: d.update(blackout=["2026-12-31..2026-12-01"]), "blackout.*ends .* before it begins"),
    (lambda d: d["schedule"][1].update({"except": ["25.12.2026"]}), r"schedule\[1\] \(morning\)\.except: must be a date YYYY-MM-DD"),
])
def test_bad_zones_and_dates_are_refused_naming_the_key(berlin, tmp_path, edit, says):
    import shutil

    for f in berlin.parent.iterdir():
        shutil.copy(f, tmp_path / f.name)
    path = edit_site(tmp_path / "site.yaml", edit)
    with pytest.raises(ConfigError, match=says):
        load_site(path)
