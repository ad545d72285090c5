"""Which records expire (``mission.retention.expiry``): the pure rule, on values."""

from __future__ import annotations

from pathlib import PurePath

from mission.retention.expiry import DAY_S, Part, archived_path, cutoff, due, expired

NOW = 1_800_000_000.0


def part(mid: str, days_ago: float, status: str = "finished", n: int = 1) -> Part:
    return Part(mid, n, f"/r/2027-01-01/{mid}.mcap", status, NOW - days_ago * DAY_S)


def test_a_record_expires_keep_days_after_its_mission_ended():
    parts = [part("old", 91), part("edge", 90), part("young", 89.9), part("old-2", 400, "incomplete", 2)]
    assert [p.mission_id for p in expired(parts, NOW, 90)] == ["old", "old-2"]  # (exactly 90 days: not yet)
    assert cutoff(NOW, 90) == NOW - 90 * DAY_S


def test_an_active_mission_is_never_touched_however_old():
    parts = [part("running", 1000, "active"), part("running-here", 1000), part("done", 1000)]
    assert [p.mission_id for p in expired(parts, NOW, 1, active={"running-here"})] == ["done"]


def test_without_keep_days_nothing_expires():
    assert expired([part("ancient", 10_000)], NOW, None) == [] and cutoff(NOW, None) is None


def test_an_archived_record_keeps_its_place_under_the_archive():
    assert archived_path("/r/2027-01-01/m.mcap", "/r", "archive") == PurePath("/r/archive/2027-01-01/m.mcap")
    assert archived_path("/r/2027-01-01/m.part2.mcap", "/r", "/mnt/cold") == PurePath("/mnt/cold/2027-01-01/m.part2.mcap")
    assert archived_path("/elsewhere/2027-01-02/m.mcap", "/r", "archive") == PurePath("/r/archive/2027-01-02/m.mcap")


def test_the_service_prunes_once_a_day_and_once_after_it_starts():
    assert due(None, NOW) and not due(NOW, NOW + DAY_S - 1) and due(NOW, NOW + DAY_S)
