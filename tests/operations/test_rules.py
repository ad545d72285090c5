"""The metrics' and the health's rules (mission.operations.metrics, .health): pure, on snapshots
made by hand; the catalogue against docs/operations.md."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from mission.operations.metrics import CATALOGUE, METRICS, PLAN_BUCKETS_S, Snapshot, Spread, Tally, families, next_run_at
from mission.operations.health import DISK_LOW_BYTES, Problem, loop_stalled, problems, stalled, verdict

DOCS = Path(__file__).resolve().parents[2] / "docs" / "operations.md"


def robot(rid, alive=True, lost=False, mission="", battery=None):
    return {"id": rid, "alive": alive, "lost": lost, "mission_id": mission, "state": "idle", "battery": battery}


def snap(**kw) -> Snapshot:
    status = kw.pop("status", {"site": "s", "missions": [], "robots": [robot("dog-1")], "alarms": [], "next": [], "timezone": "UTC"})
    base = dict(site="s", version="1.2", now=1000.0, started_at=900.0, status=status, disk_free_bytes=10 * DISK_LOW_BYTES,
                disk_size_bytes=100 * DISK_LOW_BYTES)
    return Snapshot(**(base | kw))


def values(fams) -> dict:
    """(name, sorted labels) -> value, of the gauges and counters."""
    return {(f.name, tuple(sorted(lab.items()))): v for f in fams if f.kind != "histogram" for lab, v in f.samples}


def test_the_figures_count_missions_findings_and_robots_as_the_snapshot_has_them():
    status = {"site": "s", "timezone": "Europe/Berlin",
              "missions": [{"mission_id": "m3", "status": "running", "robots": ["dog-1"]}],
              "robots": [robot("dog-1", mission="m3", battery=81.5), robot("dog-2", alive=False, lost=True, mission="m3"), robot("dog-3", alive=False)],
              "alarms": [{"status": "alarm"}, {"status": "alarm"}, {"status": "warn"}, {"status": "odd"}],
              "next": [{"key": "b", "at": "2026-12-25T08:00+01:00"}, {"key": "a", "at": "2026-12-24T22:00+01:00"}]}
    s = snap(status=status, missions={"finished": 4, "incomplete": 1, "active": 1, "other": 2}, record_bytes=123, record_files=3,
             state_bytes=45, counts={"states": 10, "bad_states": 2, "requests": 5, "errors": 1, "failures": 0})
    v = values(families(s, problems(s)))
    assert [v[("patrol_missions", (("status", st),))] for st in ("active", "finished", "incomplete", "cancelled", "other")] == [1, 4, 1, 0, 2]
    assert v[("patrol_missions_running", ())] == 1
    assert {st: v[("patrol_findings_open", (("severity", st),))] for st in ("alarm", "warn", "not-read", "odd")} == \
        {"alarm": 2, "warn": 1, "not-read": 0, "odd": 1}
    assert (v[("patrol_robots_alive", ())], v[("patrol_robots_lost", ())]) == (1, 1)
    assert [v[("patrol_robot_alive", (("robot", r),))] for r in ("dog-1", "dog-2", "dog-3")] == [1, 0, 0]
    assert [v[("patrol_robot_lost", (("robot", r),))] for r in ("dog-1", "dog-2", "dog-3")] == [0, 1, 0]
    assert v[("patrol_robot_battery_percent", (("robot", "dog-1"),))] == 81.5 and ("patrol_robot_battery_percent", (("robot", "dog-2"),)) not in v
    assert v[("patrol_schedule_next_run_timestamp_seconds", ())] == 1798146000.0  # 2026-12-24 21:00 UTC: the earlier of the two
    assert (v[("patrol_record_bytes", ())], v[("patrol_record_files", ())], v[("patrol_state_bytes", ())]) == (123, 3, 45)
    assert (v[("patrol_states_received_total", ())], v[("patrol_states_refused_total", ())], v[("patrol_request_errors_total", ())]) == (10, 2, 1)
    assert v[("patrol_service_info", (("site", "s"), ("timezone", "Europe/Berlin"), ("version", "1.2")))] == 1
    assert v[("patrol_service_start_time_seconds", ())] == 900.0
    # unhealthy: the lost robot (robot) and the one off the link (link)
    assert v[("patrol_healthy", ())] == 0
    assert {c: v[("patrol_health_problem", (("check", c),))] for c in ("store", "disk", "robot", "link", "thread", "claim")} == \
        {"store": 0, "disk": 0, "robot": 1, "link": 1, "thread": 0, "claim": 0}


def test_every_family_is_in_the_catalogue_and_the_catalogue_in_the_docs():
    s = snap(plan_seconds={"dispatch": Spread(PLAN_BUCKETS_S, (0,) * 12)}, round_trips={"dog-1": Spread((0.1,), (1, 0), 0.05)},
             status={"robots": [], "next": [{"key": "a", "at": "2026-12-24T22:00+01:00"}]})
    fams = families(s, [])
    assert {f.name for f in fams} == set(CATALOGUE)  # (with a disk and a next run: every one)
    assert all(f.kind == CATALOGUE[f.name].kind for f in fams)
    docs = DOCS.read_text(encoding="utf-8")
    for m in METRICS:  # each a row of the Grafana list: name, type, labels, a PromQL
        row = next((line for line in docs.splitlines() if line.startswith(f"| `{m.name}`")), None)
        assert row is not None, f"{m.name} is not listed in docs/operations.md"
        assert f"| {m.kind} |" in row and m.promql.replace("|", "\\|") in row, m.name


def test_without_a_records_folder_or_a_next_patrol_those_figures_are_left_out_not_zero():
    s = snap(disk_free_bytes=None, disk_size_bytes=None)
    names = {f.name for f in families(s, [])}
    assert not names & {"patrol_disk_free_bytes", "patrol_disk_size_bytes", "patrol_schedule_next_run_timestamp_seconds"}
    assert next_run_at({"next": []}) is None


def test_a_tally_counts_each_observation_in_its_bucket_and_gives_prometheus_cumulative_buckets():
    t = Tally((0.1, 1.0), labels=["dog-1"])
    for v in (0.05, 0.1, 0.5, 3.0, -1.0):
        t.observe("dog-2", v)
    spreads = t.spreads()
    assert spreads["dog-1"] == Spread((0.1, 1.0), (0, 0, 0), 0.0)  # (listed from the start, empty)
    s = spreads["dog-2"]
    assert s.counts == (3, 1, 1) and s.n == 5 and s.total == pytest.approx(3.65)  # (a negative time counts as 0)
    assert s.cumulative() == [("0.1", 3), ("1.0", 4), ("+Inf", 5)]


@pytest.mark.parametrize("change, check, says", [
    ({"store_failing": "database or disk is full"}, "store", "the state store cannot be written: database or disk is full"),
    ({"store_writable": False}, "store", "read-only for this user"),
    ({"disk_free_bytes": DISK_LOW_BYTES - 1}, "disk", "disk low: 524 MB free on the records' disk, under 524 MB"),
    ({"threads": {"scheduler": False, "request worker (missions)": True}}, "thread", "the scheduler thread is dead"),
    ({"status": {"robots": [robot("dog-1", alive=False, lost=True, mission="m1")]}}, "robot", "robot dog-1 is lost on mission m1"),
    ({"status": {"robots": [robot("dog-1", alive=False, mission="m1")]}}, "link", "link to robot dog-1 down on mission m1"),
    ({"status": {"robots": [robot("dog-1", alive=False)]}}, "link", "robot dog-1 is not on the link"),
    ({"status": {"robots": [], "claim_conflict": "site s is served by another process too"}}, "claim", "served by another process"),
])
def test_each_problem_is_named_with_its_check_and_makes_healthz_503(change, check, says):
    found = problems(snap(**change))
    assert [p.check for p in found] == [check] and says in found[0].text, found
    code, body = verdict(found)
    assert code == 503 and body == f"{check}: {found[0].text}\n"


def test_a_well_service_is_ok_and_problems_come_in_the_order_of_the_checks():
    assert problems(snap()) == [] and verdict([]) == (200, "ok\n")
    found = problems(snap(threads={"scheduler": False}, store_failing="I/O error", status={"robots": [robot("b", alive=False, lost=True)]}))
    assert [p.check for p in found] == ["store", "robot", "thread"]
    assert problems(snap(disk_free_bytes=None)) == []  # (no records folder: no disk to watch)
    assert isinstance(found[0], Problem)


def test_the_watchdog_stops_pinging_only_for_a_stuck_service_or_a_dead_thread():
    assert stalled({"scheduler": True}, True, 10) == ""
    assert stalled({"scheduler": False, "request worker (missions)": False}, True, 10) == "thread request worker (missions), scheduler dead"
    assert stalled({}, False, 10) == "the service's lock was not free within 10 s (stuck)"
    assert loop_stalled(100.0, 120.0, 30.0) == "" and loop_stalled(None, 1e9, 30.0) == ""
    assert re.fullmatch(r"its loop has not turned for 31 s", loop_stalled(100.0, 131.0, 30.0))
