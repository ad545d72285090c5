"""The state file stays bounded (``StateStore.compact``): a daily patrol for months, compacted
each day as the service prunes, keeps the file no larger than after its first keep_days, and
the baselines the findings read (``StateStore.history``) are still there."""

from __future__ import annotations

from mission.results.grading import Reading, grade
from mission.retention.expiry import DAY_S
from mission.service.store import StateStore
from mission.site.measure import MeasureConfig
from mission.site.nodes import Node, RobotRow

POINTS = [f"p{k}" for k in range(40)]
MEASURE = MeasureConfig(kind="temperature", warn=80, alarm=100)
KEEP_DAYS = 20
T0 = 1_700_000_000.0


def _patrol(state: StateStore, day: int) -> None:
    at = T0 + day * DAY_S
    mid = f"s-{day:04d}"
    robots = [RobotRow("r", 0, tuple(Node(p, 2 * k) for k, p in enumerate(POINTS)), (), False, False)]
    state.mission_started(mid, "s", {"points": POINTS, "robots": ["r"]}, at, robots)
    state.revision_added(mid, {"points": POINTS[1:], "robots": ["r"]}, at + 60, robots)
    state.hold(mid, "r", "at S1: another robot has not left it", at + 100)
    for k, p in enumerate(POINTS):
        r = Reading(p, 40.0 + (day + k) % 7 + (60.0 if k == 0 and day % 10 == 0 else 0.0), "degC", robot="r", mission=mid, at=at + 200 + k,
                    action=f"{p}-inspect")
        state.reading("s", mid, "r", r, grade(MEASURE, r), True)
    state.schedule_run("s", f"morning@{day}", "dispatched", at, mid)
    state.mission_ended(mid, "finished", "", at + 3600)


def test_months_of_daily_patrols_leave_the_state_file_bounded(tmp_path):
    state = StateStore(tmp_path / "state.sqlite")
    sizes, folded = {}, 0
    for day in range(6 * KEEP_DAYS):
        _patrol(state, day)
        done = state.compact(T0 + (day + 1) * DAY_S - KEEP_DAYS * DAY_S)
        folded += done["readings"]
        sizes[day] = done["bytes_after"]
    assert sizes[6 * KEEP_DAYS - 1] <= sizes[2 * KEEP_DAYS - 1] * 1.05, sizes  # (a line per mission grows it: 120 of them)
    kept = state.readings(site="s")
    assert len(kept) <= len(POINTS) * (KEEP_DAYS + 1)
    assert folded + len(kept) == 6 * KEEP_DAYS * len(POINTS)  # nothing lost: folded into the summaries, or kept
    # the baselines: each point's last 5 good values, as before the compaction
    history = state.history("s", set(POINTS))
    assert {p: len(v) for p, v in history.items()} == {p: 5 for p in POINTS}
    assert history["p3"] == [40.0 + (d + 3) % 7 for d in range(6 * KEEP_DAYS - 5, 6 * KEEP_DAYS)]
    # the old missions keep their line (status, times, record parts), their requests and progress folded
    old = state.missions()[0]
    assert old.status == "finished" and old.revisions == () and old.robots == () and old.holds == ()
    assert state.missions()[-1].revisions != ()
    state.close()


def test_the_summaries_count_what_was_folded(tmp_path):
    state = StateStore(tmp_path / "state.sqlite")
    for day in range(3):
        _patrol(state, day)
    state.compact(T0 + 10 * DAY_S, baseline=1)
    import sqlite3

    db = sqlite3.connect(tmp_path / "state.sqlite")
    rows = {(p, s): (n, lo, hi) for p, s, n, lo, hi in db.execute("SELECT point, status, n, min, max FROM reading_summaries")}
    db.close()
    assert rows[("p1", "ok")] == (2, 41.0, 42.0)  # (days 0 and 1 folded: 41, 42; day 2's 43 kept as the baseline)
    p0 = {s: v for (p, s), v in rows.items() if p == "p0"}
    status = grade(MEASURE, Reading("p0", 100.0, "degC")).status
    assert status != "ok" and sorted(p0) == sorted(["ok", status]) and p0[status] == (1, 100.0, 100.0)  # (day 0's 100 degC, folded with its grade)
    assert sum(n for n, _lo, _hi in p0.values()) + len(state.readings(point="p0")) == 3
    state.close()


def test_a_point_whose_last_reading_is_an_alarm_keeps_it_as_its_latest(tmp_path):
    """A point read less often than keep_days: its last reading, an alarm, is not folded away,
    so the console and ``patrol results`` do not show an older good one as its latest."""
    state = StateStore(tmp_path / "state.sqlite")
    for day in range(1, 3):
        _patrol(state, day)
    mid = "s-0002"
    hot = Reading("p3", 120.0, "degC", robot="r", mission=mid, at=T0 + 2 * DAY_S + 900, action="p3-inspect-2")
    assert grade(MEASURE, hot).status != "ok"
    state.reading("s", mid, "r", hot, grade(MEASURE, hot), True)
    state.compact(T0 + 400 * DAY_S, baseline=1)
    kept = state.readings(point="p3")
    assert kept[-1]["value"] == 120.0 and kept[-1]["status"] == grade(MEASURE, hot).status
    assert any(r["status"] == "ok" for r in kept)  # (and the baseline: its last good one)
    state.close()
