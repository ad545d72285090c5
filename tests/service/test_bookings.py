"""The schedule as the service keeps it (mission.service.calendar): a patrol booked for a time
(the console's "start at"), a daily patrol switched off by an admin. The rules without sockets
first, then the service's schedule key over real Zenoh with real robots, and across a restart."""

from __future__ import annotations

import json
import time
from datetime import date, datetime, timedelta, timezone
from zoneinfo import ZoneInfo

import pytest

from mission.errors import RequestError
from mission.service.calendar import parse_schedule_request, schedule_doc
from mission.site.loading import load_site
from mission.site.schedule import Booking, Scheduler, booking_time, runs_on
from tests.running import serving, wait_for
from tests.sites import edit_site, make_site


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    def berlin(doc):
        doc["timezone"] = "Europe/Berlin"

    return load_site(edit_site(make_site(tmp_path_factory.mktemp("bookings"), points=4, robots=2), berlin))


NOW = datetime(2026, 12, 14, 7, 0, tzinfo=ZoneInfo("Europe/Berlin"))  # a Monday, before the morning patrol


def test_a_booking_time_is_the_sites_local_time_unless_it_has_an_offset(site):
    assert booking_time("2026-12-14T15:30", site.zone, NOW) == datetime(2026, 12, 14, 15, 30, tzinfo=site.zone)
    assert booking_time("2026-12-14T15:30Z", site.zone, NOW).isoformat() == "2026-12-14T16:30:00+01:00"
    spring = datetime(2027, 3, 28, 1, 0, tzinfo=site.zone)  # 02:30 does not exist that night: the first minute after the gap
    assert booking_time("2027-03-28T02:30", site.zone, spring).isoformat() == "2027-03-28T03:00:00+02:00"
    for text, why in (("2026-12-14T06:59", "has passed"), ("2027-03-01T10:00", "at most 60 days ahead"),
                      ("tomorrow", "is not a date and time"), (1734, "must be a date and time")):
        with pytest.raises(ValueError, match=why):
            booking_time(text, site.zone, NOW)


def test_schedule_requests_are_checked_naming_the_key(site):
    def refused(request: dict, why: str) -> None:
        with pytest.raises(RequestError, match=why):
            parse_schedule_request(json.dumps(request).encode(), site, NOW)

    ok = parse_schedule_request(json.dumps({"book": {"at": "2026-12-14T09:00", "robots": ["dog-2"]}, "by": "ana"}).encode(), site, NOW)
    assert ok == {"book": {"when": datetime(2026, 12, 14, 9, 0, tzinfo=site.zone), "points": "all", "robots": ["dog-2"]}, "by": "ana"}
    assert parse_schedule_request(b"", site, NOW) == {"list": True, "by": ""}
    refused({"book": {"at": "2026-12-14T09:00", "points": ["NOPE"]}}, r"book.points: unknown inspection point ids or tags \['NOPE'\]")
    refused({"book": {"at": "2026-12-14T09:00", "robots": ["dog-9"]}}, r"book.robots: unknown robot ids \['dog-9'\]")
    refused({"book": {"at": "2026-12-13T09:00"}}, "book.at: .* has passed")
    refused({"book": {"at": "2026-12-14T09:00", "when": 1}}, "book must be")
    refused({"switch": "brunch", "on": False}, "switch: \"brunch\" is no daily patrol of the site \\(it has morning, night\\)")
    refused({"switch": "morning", "on": "no"}, "on must be true or false")
    refused({"switch": "morning", "on": False, "unbook": "B1"}, "one of book, unbook, switch at a time")
    refused({"book": {"at": "2026-12-14T09:00"}, "on": True}, r"unknown key\(s\) \['on'\]")
    refused({"unbook": 3}, "unbook must name a booking")
    refused({"switch": "morning", "on": False, "by": "x\ny"}, "by must name who asks")


def test_a_booking_on_a_blackout_day_is_refused_naming_the_blackout(tmp_path):
    def holidays(doc):
        doc["blackout"] = [{"from": "2026-12-24", "to": "2026-12-26", "reason": "holidays"}]

    site = load_site(edit_site(make_site(tmp_path / "site", points=2, robots=1), holidays))
    with pytest.raises(RequestError, match=r"book.at: 2026-12-25 is in the site's blackout 2026-12-24..2026-12-26 \(holidays\): no patrol at all"):
        parse_schedule_request(json.dumps({"book": {"at": "2026-12-25T10:00"}}).encode(), site, NOW)
    ok = parse_schedule_request(json.dumps({"book": {"at": "2026-12-27T10:00"}}).encode(), site, NOW)
    assert ok["book"]["when"].date() == date(2026, 12, 27)


def test_an_entry_switched_off_does_not_run_and_a_booking_runs_once_at_its_time(site):
    monday = date(2026, 12, 14)
    assert [r.entry.name for r in runs_on(site, monday, off=frozenset({"morning"}))] == ["night"]
    booked = Booking("B1", datetime(2026, 12, 14, 12, 0, 30, tzinfo=site.zone), {"points": "all", "robots": ["dog-1"]}, "ana")
    dispatched = []
    sched = Scheduler(site, lambda run: dispatched.append(run.key), NOW)
    t = NOW
    while t < NOW + timedelta(hours=16):
        t += timedelta(minutes=1)
        sched.tick(t, off=frozenset({"morning"}), bookings=(booked,))
    assert dispatched == ["B1@2026-12-14T12:00:30", "night@2026-12-14T22:00"]


def test_a_booking_that_came_after_a_tick_had_passed_its_time_is_due_at_the_next_not_skipped(site):
    """The race of a booking made within the second of a tick: the tick read the bookings, the
    booking came (for a time just after the one it was checked against), then the tick went
    past its time. It runs at the next tick, once."""
    dispatched = []
    sched = Scheduler(site, lambda run: dispatched.append(run.key), NOW)
    booked = Booking("B1", NOW + timedelta(seconds=0.5), {"points": "all", "robots": ["dog-1"]}, "ana")
    assert sched.tick(NOW + timedelta(seconds=1)) == []  # (read before B1 came: it passed its time without it)
    assert [r.key for r in sched.tick(NOW + timedelta(seconds=2), bookings=(booked,))] == [booked.key]
    assert sched.tick(NOW + timedelta(seconds=3), bookings=(booked,)) == [] and dispatched == [booked.key]


def test_the_schedule_doc_says_what_is_on_and_what_comes_next(site):
    booked = Booking("B4", datetime(2026, 12, 14, 9, 0, tzinfo=site.zone), {"points": ["T1-front"], "robots": "all"}, "ana")
    doc = schedule_doc(site, NOW, {"morning": (False, "root", NOW.timestamp())}, [booked], [])
    assert [(e["name"], e["on"]) for e in doc["entries"]] == [("morning", False), ("night", True)]
    assert doc["entries"][0]["switched_by"] == "root" and doc["entries"][0]["switched_at"] == "2026-12-14T07:00:00+01:00"
    assert [(n["key"], n["kind"], n["at"]) for n in doc["next"][:3]] == [
        ("B4@2026-12-14T09:00:00", "booked", "2026-12-14T09:00+01:00"), ("night@2026-12-14T22:00", "daily", "2026-12-14T22:00+01:00"),
        ("night@2026-12-15T22:00", "daily", "2026-12-15T22:00+01:00")]  # (no morning: it is off)
    assert doc["bookings"] == [{"id": "B4", "at": "2026-12-14T09:00+01:00", "by": "ana", "robots": "all", "points": ["T1-front"]}]


def test_a_patrol_booked_over_zenoh_starts_at_its_time_and_the_schedule_survives_a_restart(site, tmp_path, capsys):
    """Book a patrol 2 s ahead and another an hour ahead, remove a third, switch the morning
    patrol off, all on the schedule key: the first starts by the service's own clock, with
    who booked it in its record; after a restart the switch and the hour-ahead booking are
    still there, and a booking whose time passed while the service was down is missed, not run."""
    from mission.audit.check import audit
    from mission.cli import main
    from mission.cli.common import EXIT_PLANNING
    from mission.service.client import request_schedule
    from mission.service.store import open_state

    records = tmp_path / "missions"
    zone = site.zone
    with serving(site, records_dir=records, speed=40.0) as (bus, service, _robots, _):
        ask = bus.open()
        soon = (datetime.now(zone) + timedelta(seconds=2)).replace(microsecond=0)
        first = request_schedule(ask, site.config.site, {"book": {"at": soon.isoformat(), "points": ["T1-front"], "robots": ["dog-1"]}, "by": "ana"})
        assert first["said"].startswith("B1: a patrol booked for ")
        later = datetime.now(zone) + timedelta(hours=1)
        request_schedule(ask, site.config.site, {"book": {"at": later.isoformat(timespec="minutes")}, "by": "ana"})
        assert main(["request", str(site.path), "--connect", bus.endpoint, "--at", f"{later:%Y-%m-%dT%H:%M}", "--robots", "dog-1"]) == 0
        assert f"B3: a patrol booked for {later:%Y-%m-%dT%H:%M}+01:00 (Europe/Berlin)" in capsys.readouterr().err
        assert main(["request", str(site.path), "--connect", bus.endpoint, "--at", "yesterday"]) == EXIT_PLANNING
        assert "book.at: 'yesterday' is not a date and time" in capsys.readouterr().err
        gone = request_schedule(ask, site.config.site, {"unbook": "B3", "by": "ana"})
        assert [b["id"] for b in gone["bookings"]] == ["B1", "B2"]
        off = request_schedule(ask, site.config.site, {"switch": "morning", "on": False, "by": "root"})
        assert [(e["name"], e["on"]) for e in off["entries"]] == [("morning", False), ("night", True)]
        assert all(n.get("entry") != "morning" for n in off["next"])
        with pytest.raises(Exception, match="unbook: no booking 'B3' waits"):
            request_schedule(ask, site.config.site, {"unbook": "B3"})
        service.calendar.start(lambda exc: pytest.fail(f"the schedule failed: {exc}"))
        wait_for(lambda: any(p.request.label == f"schedule B1@{soon:%Y-%m-%dT%H:%M:%S}" for p in service.core.plans.values()), 30, "B1 to start")
        mid = next(m for m, p in service.core.plans.items() if p.request.label.startswith("schedule B1@"))
        assert service.wait_finished(mid, 60.0)
        assert [b["id"] for b in request_schedule(ask, site.config.site, {})["bookings"]] == ["B2"]
        ask.close()
    (part,) = sorted(records.rglob(f"{mid}*.mcap"))
    report = audit(part)
    assert report.ok and any("ana: booked the patrol for" in o and "(B1)" in o for o in report.operators), report.operators
    state = open_state(records)
    state.booking_saved(site.config.site, Booking("B9", datetime.now(zone) + timedelta(seconds=1), {"points": "all", "robots": "all"}, "ana"),
                        "booked")
    state.close()
    time.sleep(1.2)  # (B9's time passes while no service runs)
    with serving(site, records_dir=records, speed=40.0) as (bus, service, _robots, _):
        doc = service.calendar.doc()
        assert [b["id"] for b in doc["bookings"]] == ["B2"] and doc["entries"][0]["on"] is False
        assert doc["entries"][0]["switched_by"] == "root"
    state = open_state(records)
    statuses = {b["id"]: b["status"] for b in state.bookings(site.config.site)}
    state.close()
    assert statuses == {"B1": "due: dispatched, or queued while its robots are out (see the runs)", "B2": "booked", "B3": "removed by ana", "B9": "missed: the service was not running at its time"}


def test_a_patrol_queued_for_its_robots_is_taken_back_when_removed_or_switched_off_and_a_restart_says_it_missed(site, tmp_path):
    """Due while its robots were out, a booking or a daily run waits in the service's queue: an
    operator's unbook takes the booking off it, an admin's switch-off the entry's runs; a restart
    (the queue is not kept) marks what still waited as missed, in the schedule's runs."""
    from mission.service import MissionService
    from mission.service.store import open_state
    from transport.loopback import Bus

    records = tmp_path / "missions"
    booked = Booking("B7", datetime(2026, 12, 14, 12, 0, tzinfo=site.zone), {"points": "all", "robots": ["dog-1"]}, "ana")
    morning, = [r for r in runs_on(site, date(2026, 12, 14)) if r.entry.name == "morning"]
    night, = [r for r in runs_on(site, date(2026, 12, 14)) if r.entry.name == "night"]
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records, resume=False)
    try:
        service.patrols.queued += [booked, morning, night]  # (as Patrols.run queues them while their robots are out)
        for run in (booked, morning, night):
            service.state.schedule_run(site.config.site, run.key, "queued", service.clock())
        assert [b["id"] for b in service.calendar.doc()["bookings"]] == ["B7"]  # (listed, so the console offers to remove it)
        said = service.calendar.handle(json.dumps({"unbook": "B7", "by": "olga"}).encode())
        assert said["said"] == "B7: removed" and service.patrols.queued == [morning, night]
        said = service.calendar.handle(json.dumps({"switch": "morning", "on": False, "by": "ada"}).encode())
        assert said["said"] == f"morning: switched off; {morning.key}, queued for its robots, taken back" and service.patrols.queued == [night]
        with pytest.raises(RequestError, match=r"unbook: no booking 'B7' waits \(waiting: none\)"):
            service.calendar.handle(json.dumps({"unbook": "B7"}).encode())
    finally:
        service.close()
        bus.close()
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records, resume=False)  # (the night run still waited: not kept)
    service.close()
    bus.close()
    state = open_state(records)
    runs = {r["key"]: r["status"] for r in state.schedule_runs(site.config.site)}
    state.close()
    assert runs == {booked.key: "removed by olga while it waited for its robots", morning.key: "switched off while it waited for its robots",
                    night.key: "missed: the service was restarted while it waited for its robots"}
