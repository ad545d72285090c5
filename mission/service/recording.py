"""The mission service's records: one MCAP (``mission.audit.log``) per running mission, the alarm when one cannot be written, the parts after a restart,
and their retention (``mission.retention``: the service prunes once a day; ``prune_records`` for ``patrol records prune``).

Not thread-safe: the service calls it under its lock."""

from __future__ import annotations

import time
from pathlib import Path

from mission.errors import PlanningError
from mission.audit.log import MissionLog, record_path
from mission.planning.plan import Plan, plan_request
from mission.service import decisions as c
from mission.service.common import log, merged
from mission.service.passage import restored
from mission.retention.expiry import due
from mission.retention.pruning import PruneReport, prune
from mission.service.store import ACTIVE, StateStore, open_state
from transport.errors import TransportError
from transport.record import read as read_record
from transport.record import recover


WARN = {"robot lost", "incomplete", "order refused"}  # mission events logged as warnings
QUIET = {"reached", "incomplete"}  # ... and those only logged, not recorded as events


class Recorder:
    """The records of the running missions, in ``records_dir`` (None: nothing is recorded), and
    the live view (``mission.views.live.LiveView``, if any), which is told everything a record is."""

    def __init__(self, records_dir, state: StateStore | None, clock, signing_key=None, live=None):
        self.records_dir, self.state, self.clock, self.signing_key, self.live = records_dir, state, clock, signing_key, live
        self.logs: dict[str, MissionLog] = {}  # mission id -> its record, while the mission runs
        self.pruned_at: float | None = None  # when the records were last pruned (None: not since the service started)

    def _to_live(self, write) -> None:
        if self.live is not None:
            try:
                write(self.live)
            except Exception:  # the live view must never stop the service
                log.exception("live view: update failed")

    def open(self, first: Plan, current: Plan, previous: Path | None = None) -> MissionLog | None:
        """Start the mission's record (or its next part, after a restart), noted in the state
        first; None (and an alarm) when it cannot be written: the mission goes on unrecorded."""
        if self.records_dir is None:
            return None
        mission_id = first.mission_id
        part = 1 if self.state is None else 1 + len(self.state.records_of(mission_id))
        path = record_path(self.records_dir, mission_id, time.time_ns(), part)
        if self.state is not None:
            self.state.record_part(mission_id, path)
        try:
            mlog = MissionLog(self.records_dir, first, part=part, previous=previous, path=path,
                              on_failure=lambda why: self.failed(mission_id, why), signing_key=self.signing_key)
        except Exception as exc:  # a full disk, a folder gone
            self.failed(mission_id, f"{type(exc).__name__}: {exc}")
            return None
        self.logs[mission_id] = mlog
        if current is not first:
            mlog.plan_written(current)
        log.info("recording %s to %s", mission_id, path)
        return mlog

    def resumed(self, first: Plan, current: Plan, previous: Path | None) -> None:
        """A mission resumed after a restart: its record goes on in a new part."""
        mlog = self.open(first, current, previous)
        if mlog is not None:
            mlog.event("resumed", "", f"service restarted; previous part {previous.name if previous else '(none)'}")
        self._to_live(lambda view: view.plan_written(current))

    def planned(self, plan: Plan, update: bool) -> None:
        """A plan dispatched (a new mission's record is opened) or a route update."""
        mlog = self.logs.get(plan.mission_id)
        if mlog is not None:
            mlog.plan_written(plan)
        elif not update:
            self.open(plan, plan)
        self._to_live(lambda view: view.plan_written(plan))

    def of(self, mission_id: str) -> MissionLog | None:
        return self.logs.get(mission_id)

    def write(self, mission_id: str, write) -> None:
        """``write(record)`` on the mission's record, if it has one, and on the live view."""
        mlog = self.logs.get(mission_id)
        if mlog is not None:
            write(mlog)
        self._to_live(write)

    def decided(self, d, robot_mission: str, key: str, payload: bytes, msg) -> None:
        """Log and record one of the core's decisions about what happened (``core.Refuse``,
        ``Record``, ``Note``, ``Alarm``, ``Shifted``) for a message on ``key`` (``payload``
        decoded as ``msg``); ``robot_mission``: the mission of the decision's robot."""
        if isinstance(d, c.Refuse):
            if not d.quiet:
                log.warning("message on %s refused: %s", key, d.reason, extra={"mission": robot_mission, "robot": getattr(d, "robot", "")})
            self.write(robot_mission, lambda mlog: mlog.refused(key, payload, d.reason))
        elif isinstance(d, c.Record):
            self.write(d.mission, lambda mlog: mlog.received(key, msg, payload))
        elif isinstance(d, c.Note):
            (log.warning if d.kind in WARN else log.info)("%s: %s %s", f"mission {d.mission}" if d.mission else "site",
                                                          f"{d.robot} {d.kind}".strip(), d.text, extra=about(d))
            if d.kind not in QUIET:
                self.write(d.mission, lambda mlog: mlog.event(d.kind, d.robot, d.text))
            if d.kind == "released":  # a hold is over
                if self.state is not None:
                    self.state.hold_ended(d.mission, d.robot, self.clock())
                self._to_live(lambda view: view.unhold(d.robot))
        elif isinstance(d, c.Hold):
            log.warning("mission %s: %s holds %s", d.mission, d.robot, d.text, extra=about(d))
            self.write(d.mission, lambda mlog: mlog.event("hold", d.robot, d.text))
            if self.state is not None:
                self.state.hold(d.mission, d.robot, d.text, self.clock())
            self._to_live(lambda view: view.hold(d.robot, d.at, d.spaces, d.text))
        elif isinstance(d, c.Alarm):
            log.error("ALARM %s", d.text, extra=about(d))
            self.write(d.mission, lambda mlog: mlog.event("alarm", d.robot, d.text))
            if self.state is not None and d.mission:
                self.state.alarm(d.mission, d.robot, d.text, self.clock())
        elif isinstance(d, c.Shifted):  # a robot stood paused: the live view shows its ETAs that much later
            self._to_live(lambda view: view.shifted(d.robot, d.delay_s))

    def blockages(self, active) -> None:
        """The set of blockages changed: the live view shows ``active``."""
        self._to_live(lambda view: view.blockages(active))

    def failed(self, mission_id: str, why: str) -> None:
        """The record cannot be written (a full disk): one alarm; the mission is still followed."""
        text = f"recording of {mission_id} stopped: {why}; the mission goes on unrecorded"
        log.error("ALARM %s", text)
        if self.state is not None:
            self.state.alarm(mission_id, "", text, self.clock())  # (kept in memory while the disk is full)

    def alarm_all(self, missions, why: str) -> None:
        """The state file cannot be written (a full disk): one alarm per episode for each running
        mission, kept (with the changes) until it can be; the missions are followed meanwhile."""
        log.error("ALARM %s", why)
        for mission_id in missions:
            self.state.alarm(mission_id, "", why, self.clock())

    def end(self, mission_id: str) -> None:
        self._to_live(lambda view: view.ended(mission_id))
        mlog = self.logs.pop(mission_id, None)
        if mlog is not None:  # (none: not recording, or the record could not be written)
            digest = mlog.close()
            log.info("record of %s closed (sha256 %s)", mission_id, digest[:16])

    def close(self) -> None:
        """The service stops: every open record says so and is closed."""
        for mlog in self.logs.values():
            mlog.event("service stopped", "", "the record ends before the mission")
            mlog.close()
        self.logs.clear()

    def prune_due(self, settings, now: float) -> bool:
        """Is a daily prune due: records kept with a ``keep_days``, and a day since the last?"""
        return self.records_dir is not None and self.state is not None and settings.keep_days is not None and due(self.pruned_at, now)

    def prune_daily(self, settings, now: float, active: frozenset | None = None) -> PruneReport | None:
        """Prune the records by the site's ``settings`` (``RecordsConfig``) if a day has passed
        since the last time (or none since the start); the missions being recorded (``active``:
        taken under the service's lock by a caller outside it, as the schedule's thread is) are
        left alone. A failure is logged and tried again the next day."""
        if not self.prune_due(settings, now):
            return None
        self.pruned_at = now
        try:
            report = prune(self.records_dir, settings, self.state, now, active=frozenset(self.logs) if active is None else active)
        except Exception:  # (a full disk, an archive disk gone: the missions go on; the state says what was begun)
            log.exception("pruning the records in %s failed", self.records_dir)
            return None
        for f in report.failed:
            log.warning("pruning: %s part %s (%s) could not be %s: %s; tried again the next day", f["mission_id"], f["part"], f["path"],
                        "archived" if settings.expired == "archive" else "deleted", f["error"])
        if report.records:
            log.info("records pruned: %d older than %d days (%.1f MB) %s", len(report.records), settings.keep_days, report.bytes / 1e6,
                     "archived" if settings.expired == "archive" else "deleted")
        return report


def about(d) -> dict:
    """What a decision's log line is about, kept as journal fields (mission.operations.journal):
    its mission, robot, and the point a robot reached."""
    point = d.text.split(" ", 1)[0] if getattr(d, "kind", "") == "reached" else ""
    return {"mission": d.mission, "robot": d.robot, "point": point}


def prune_records(records_dir, settings, dry_run: bool = False, keep_days: int | None = None, now: float | None = None) -> PruneReport:
    """``patrol records prune``: prune ``records_dir`` by the site's ``settings`` (``keep_days``
    given: instead of the site's), its state file opened as the service opens it (active
    missions, as the state says, are left alone)."""
    if keep_days is not None:
        settings = settings.model_copy(update={"keep_days": keep_days})
    state = open_state(records_dir)
    try:
        active = frozenset(m.id for m in state.missions(status=ACTIVE))
        return prune(records_dir, settings, state, now, active=active, dry_run=dry_run)
    finally:
        state.close()


def recovered(path_text: str) -> Path | None:
    """The previous part of a record: as it is if complete, else rewritten with every record
    that made it to disk (a kill cuts the file short)."""
    path = Path(path_text)
    if not path.is_file():
        return None
    try:
        read_record(path)
    except TransportError:
        n = recover(path, path)
        log.info("record part %s was cut short: recovered %d messages", path, n)
    return path


def rebuild(site, m) -> tuple[Plan, Plan]:
    """A stored mission's (mission.service.tables.MissionRow) first plan and its current one, re-planned
    from its requests (plans are deterministic)."""
    first = plan_request(site, m.revisions[0])
    if first.mission_id != m.id:
        raise PlanningError(f"the site file, map or software changed since it was planned (re-planning gives {first.mission_id})")
    current = first
    for req in m.revisions[1:]:
        update = plan_request(site, req, mission_id=m.id)
        current = restored(current, update, req["yielding"]) if "yielding" in req else merged(current, update)
    return first, current
