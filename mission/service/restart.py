"""Records and restarts: a mission's record (and the alarm when it cannot be written), resuming the active missions of a state file, the end of a mission.

A part of ``MissionService`` (``mission.service``); it works on the service's own state."""

from __future__ import annotations

import time
from pathlib import Path

from mission.mission_log import MissionLog, record_path
from mission.plan import Plan, Start, plan_site
from mission.service.common import log, merged
from mission.store import ACTIVE, FINISHED, INCOMPLETE
from mission.tracking import RobotProgress, parse_node
from planner import ConfigError, PlanningError
from transport.errors import TransportError
from transport.record import read as read_record
from transport.record import recover


class Restart:
    """Records and restarts (see the module docstring)."""

    def _open_log(self, first: Plan, current: Plan, previous=None) -> MissionLog | None:
        """Start the mission's record (or its next part, after a restart), noted in the state
        first; None (and an alarm) when it cannot be written: the mission goes on unrecorded."""
        mission_id = first.mission_id
        part = self._next_part(mission_id)
        path = record_path(self.records_dir, mission_id, time.time_ns(), part)
        if self.state is not None:
            self.state.record_part(mission_id, path)
        try:
            mlog = MissionLog(self.records_dir, first, part=part, previous=previous, path=path,
                              on_failure=lambda why: self._recording_failed(mission_id, why), signing_key=self.signing_key)
        except Exception as exc:  # a full disk, a folder gone
            self._recording_failed(mission_id, f"{type(exc).__name__}: {exc}")
            return None
        self.logs[mission_id] = mlog
        if current is not first:
            mlog.plan_written(current)
        log.info("recording %s to %s", mission_id, path)
        return mlog

    def _recording_failed(self, mission_id: str, why: str) -> None:
        """The record cannot be written (a full disk): one alarm; the mission is still followed."""
        text = f"recording of {mission_id} stopped: {why}; the mission goes on unrecorded"
        log.error("ALARM %s", text)
        if self.state is not None:
            self.state.alarm(mission_id, "", text, self.clock())  # (kept in memory while the disk is full)

    def _state_failed(self, why: str) -> None:
        """The state file cannot be written (a full disk): one alarm per episode, kept (with the
        changes) until it can be; the missions are followed meanwhile."""
        log.error("ALARM %s", why)
        for mission_id in list(self.plans):
            self.state.alarm(mission_id, "", why, self.clock())

    def _next_part(self, mission_id: str) -> int:
        return 1 if self.state is None else 1 + len(self.state.records_of(mission_id))

    def _rebuild(self, m) -> tuple[Plan, Plan]:
        """A stored mission's first plan and its current one, re-planned from its requests."""
        req0 = m.revisions[0]
        first = plan_site(self.site, points=req0["points"], robots=req0["robots"], label=req0.get("label"),
                          elapsed_s=req0.get("elapsed_s", 0.0))
        if first.mission_id != m.id:
            raise PlanningError(f"the site file, map or software changed since it was planned (re-planning gives {first.mission_id})")
        current = first
        for req in m.revisions[1:]:
            starts = {rid: Start(v[0], int(v[1]), tuple(v[2])) for rid, v in req.get("starts", {}).items()}
            upd = plan_site(self.site, points=req["points"], robots=req["robots"], starts=starts, mission_id=m.id,
                            elapsed_s=req.get("elapsed_s", 0.0))
            current = merged(current, upd)
        return first, current

    def _resume(self) -> None:
        """Take up every active mission of this site from the state file (after a restart or a
        kill): plans rebuilt, progress restored, the record's last part recovered if it was cut
        short and continued in a new part, each robot's current order published again (the same
        orderUpdateId: a robot that has it ignores it, one that lost it takes it)."""
        for m in self.state.missions(site=self.site.config.site, status=ACTIVE):
            try:
                first, current = self._rebuild(m)
            except (ConfigError, PlanningError) as exc:
                self.state.mission_ended(m.id, INCOMPLETE, f"cannot resume: {exc}", self.clock())
                log.warning("mission %s cannot be resumed: %s", m.id, exc)
                continue
            with self.lock:
                self.plans[m.id] = current
                self.started[m.id] = m.started_at
                for r in m.robots:
                    self.progress[r.robot] = RobotProgress(order_id=m.id, stops=tuple(parse_node(v) for v in r.stops), reached=list(r.reached), finished=r.finished,
                                                           lost=r.lost, update_id=r.update_id, alive=self.progress[r.robot].alive)
                mlog = None
                if self.records_dir is not None:
                    previous = self._recovered(m.records[-1]) if m.records else None
                    mlog = self._open_log(first, current, previous)
                    if mlog is not None:
                        mlog.event("resumed", "", f"service restarted; previous part {previous.name if previous else '(none)'}")
            to_send = [rp for rp in current.robots if not self.progress[rp.robot.id].finished]
            self._publish(m.id, to_send, {rp.robot.id: self.progress[rp.robot.id].update_id for rp in to_send}, mlog, "resent")
            log.info("resumed mission %s: %d robots still out", m.id, len(to_send))
            with self.lock:
                self._close_if_done(m.id)

    @staticmethod
    def _recovered(path_text: str):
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

    def _close_if_done(self, mission_id: str) -> None:
        """Close the mission's record once every robot of it has finished or is lost."""
        plan = self.plans.get(mission_id)
        if plan is None or mission_id in self.ended:
            return
        if all(self.progress[rp.robot.id].finished or self.progress[rp.robot.id].lost for rp in plan.robots):
            self.ended.add(mission_id)
            mlog = self.logs.pop(mission_id, None)
            if mlog is not None:  # (none: not recording, or the record could not be written)
                digest = mlog.close()
                log.info("record of %s closed (sha256 %s)", mission_id, digest[:16])
            if self.state is not None:
                lost = [f"{rp.robot.id} {self.progress[rp.robot.id].dropped or 'lost'}" for rp in plan.robots if self.progress[rp.robot.id].lost]
                reason = self.incomplete.get(mission_id, "")
                note = reason or (f"robots out: {'; '.join(lost)}; their points re-assigned" if lost else "")
                self.state.mission_ended(mission_id, INCOMPLETE if reason else FINISHED, note, self.clock())
