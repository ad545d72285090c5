"""The mission service's operational state, in SQLite (stdlib ``sqlite3``, WAL mode).

One file beside the MCAP records (``<records>/state.sqlite``) holds every mission with its
status, each revision's request (the dispatch and every route update: plans are deterministic,
so a request is enough to rebuild its plan exactly), each robot's progress (orderUpdateId,
stops, stops reached, finished, lost), the MCAP part files of each mission, the schedule runs,
and the last VDA 5050 headerId sent. Every change is its own transaction, committed before the
service acts on it, so a SIGKILL loses nothing the service had done. ``patrol missions`` reads
it. The tables, how a file is opened and checked, and how rows read back as values are
``mission.service.tables``.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from dataclasses import dataclass, field
from pathlib import Path

from mission.errors import StateError
from mission.retention.pruning import RECOVERED
from mission.site.nodes import RobotRow  # noqa: F401  (as the state keeps a robot's progress)
from mission.service.tables import MissionRow, connect, filtered, json_or_none, nodes_text, read_missions

STATE_FILE = "state.sqlite"
BASELINE_KEPT = 5  # good readings kept per point whatever their age: the baselines (``history``) read as many
ACTIVE, FINISHED, INCOMPLETE = "active", "finished", "incomplete"


class _Retention:
    """The state's part in pruning the records (``mission.retention.pruning``) and keeping itself
    bounded; mixed into ``StateStore`` (its ``_db``, ``_lock``, ``_tx``)."""

    def record_parts(self) -> list:
        """Every record part not yet pruned, with its mission's status and last change
        (``mission.retention.expiry.Part``)."""
        from mission.retention.expiry import Part

        with self._lock:
            rows = self._db.execute(
                "SELECT r.mission_id, r.part, r.path, m.status, m.updated_at FROM records r JOIN missions m ON m.id = r.mission_id "
                "LEFT JOIN pruned p ON p.mission_id = r.mission_id AND p.part = r.part WHERE p.mission_id IS NULL "
                "ORDER BY m.updated_at, r.mission_id, r.part").fetchall()
        return [Part(*row) for row in rows]

    def prune_begun(self, e, at: float) -> None:
        """A record part is about to be pruned (``mission.retention.pruning.Pruned``): its digests, kept first."""
        self._tx([("INSERT OR REPLACE INTO pruned VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, 0)",
                   (e.mission_id, e.part, e.path, e.action, e.to, e.bytes, e.file_sha256, e.record_sha256, e.note[:500], at))])

    def prune_done(self, e, at: float) -> None:
        """It was pruned: an archived part now names its new path."""
        stmts = [("UPDATE pruned SET done=1, at=? WHERE mission_id=? AND part=?", (at, e.mission_id, e.part))]
        if e.action == "archive":
            stmts.append(("UPDATE records SET path=? WHERE mission_id=? AND part=?", (e.to, e.mission_id, e.part)))
        self._tx(stmts)

    def prunes_pending(self) -> list:
        """Prunes begun and not known to be done (a run cut short)."""
        from mission.retention.pruning import Pruned

        with self._lock:
            rows = self._db.execute("SELECT mission_id, part, path, action, to_path, bytes, file_sha256, record_sha256, note "
                                    "FROM pruned WHERE done=0 ORDER BY at").fetchall()
        return [Pruned(*row) for row in rows]

    def pruned(self) -> list[dict]:
        """The record parts pruned, oldest first, with their digests as they were."""
        keys = ("mission_id", "part", "path", "action", "to", "bytes", "file_sha256", "record_sha256", "note", "at", "done")
        with self._lock:
            rows = self._db.execute(f"SELECT {', '.join(k if k != 'to' else 'to_path' for k in keys)} FROM pruned ORDER BY at, mission_id, part").fetchall()
        return [dict(zip(keys, r)) | {"done": bool(r[10])} for r in rows]

    def compact(self, before: float | None, baseline: int = BASELINE_KEPT) -> dict:
        """Keep the state bounded (``mission.service.tables.compact``) and vacuum it; what was done."""
        from mission.service.tables import compact

        with self._lock:
            size = self.path.stat().st_size
            done = compact(self._db, before, baseline)
            self._db.execute("VACUUM")
            self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            return done | {"bytes_before": size, "bytes_after": self.path.stat().st_size}


@dataclass
class StateStore(_Retention):
    """The state file (see the module docstring). Safe to use from several threads."""

    path: Path
    _db: sqlite3.Connection = field(init=False, repr=False)
    _lock: threading.Lock = field(init=False, repr=False, default_factory=threading.Lock)
    _backlog: list = field(init=False, repr=False, default_factory=list)
    damaged_readings: set = field(init=False, repr=False, default_factory=set)  # (mission, point, attempt) of readings left out: not readable
    _header: int | None = field(init=False, repr=False, default=None)
    failing: str = field(init=False, default="")  # why the last transaction could not be written
    on_failure: object = field(init=False, repr=False, default=lambda _why: None)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        self._db = connect(self.path)  # (checked, StateError when it cannot be used)

    def _tx(self, statements) -> None:
        """One transaction. When the disk is full the statements wait in memory, in order, and
        go in with the next transaction that can be written: the service goes on meanwhile and
        nothing it did is forgotten once there is room again. ``on_failure(reason)`` is told
        once per such episode."""
        news = ""
        with self._lock:
            batch = [*self._backlog, *statements]
            self._db.execute("BEGIN IMMEDIATE")
            try:
                for sql, args in batch:
                    self._db.execute(sql, args)
                self._db.execute("COMMIT")
                self._backlog, self.failing = [], ""
            except sqlite3.OperationalError as exc:  # disk full, I/O error: keep it for later
                self._rollback()
                self._backlog = batch
                if not self.failing:
                    self.failing = news = str(exc)
            except BaseException:
                self._rollback()
                raise
        if news:  # (outside the lock: the callback may store an alarm)
            self.on_failure(f"state file {self.path}: {news}; changes kept in memory until they can be written")

    def _rollback(self) -> None:
        try:
            self._db.execute("ROLLBACK")
        except sqlite3.OperationalError:
            pass  # SQLite rolled back already

    # --- writes -----------------------------------------------------------------------------
    def mission_started(self, mission_id: str, site: str, request: dict, at: float, robots: list) -> None:
        """A new mission: revision 0, its robots (RobotRow) and status active."""
        stmts = [("INSERT INTO missions VALUES (?, ?, ?, '', ?, ?)", (mission_id, site, ACTIVE, at, at)),
                 ("INSERT INTO revisions VALUES (?, 0, ?, ?)", (mission_id, json.dumps(request, sort_keys=True), at))]
        stmts += [self._robot_stmt(mission_id, r) for r in robots]
        self._tx(stmts)

    def revision_added(self, mission_id: str, request: dict, at: float, robots: list) -> None:
        """A route update: the next revision (numbered as it is written) and the robots it changed."""
        self._tx([("INSERT INTO revisions SELECT ?, COUNT(*), ?, ? FROM revisions WHERE mission_id=?",
                   (mission_id, json.dumps(request, sort_keys=True), at, mission_id)),
                  ("UPDATE missions SET updated_at=? WHERE id=?", (at, mission_id))]
                 + [self._robot_stmt(mission_id, r) for r in robots])

    @staticmethod
    def _robot_stmt(mission_id: str, r: RobotRow):
        return ("INSERT OR REPLACE INTO robots (mission_id, robot, update_id, stops, reached, finished, lost, acked) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (mission_id, r.robot, r.update_id, nodes_text(r.stops), nodes_text(r.reached), int(r.finished), int(r.lost), r.acked))

    def robot_changed(self, mission_id: str, r: RobotRow, at: float) -> None:
        self._tx([self._robot_stmt(mission_id, r), ("UPDATE missions SET updated_at=? WHERE id=?", (at, mission_id))])

    def mission_ended(self, mission_id: str, status: str, reason: str, at: float) -> None:
        self._tx([("UPDATE missions SET status=?, reason=?, updated_at=? WHERE id=?", (status, reason, at, mission_id))])

    def record_part(self, mission_id: str, path: Path) -> None:
        """The next MCAP part file of a mission (part 1 first, numbered as it is written)."""
        self._tx([("INSERT INTO records SELECT ?, COUNT(*) + 1, ? FROM records WHERE mission_id=?", (mission_id, str(path), mission_id))])

    def alarm(self, mission_id: str, robot: str, text: str, at: float) -> None:
        self._tx([("INSERT INTO alarms VALUES (?, ?, ?, ?)", (mission_id, robot, text[:500], at))])

    def hold(self, mission_id: str, robot: str, text: str, at: float) -> None:
        """A robot of the mission stands held by the precedence (``text``: where, for whom)."""
        self._tx([("INSERT INTO holds VALUES (?, ?, ?, ?, NULL)", (mission_id, robot, text[:500], at))])

    def hold_ended(self, mission_id: str, robot: str, at: float) -> None:
        """The robot's hold is over (it was let go)."""
        self._tx([("UPDATE holds SET until=? WHERE mission_id=? AND robot=? AND until IS NULL", (at, mission_id, robot))])

    # --- readings and findings (mission.results) ---------------------------------------------
    def reading(self, site: str, mission_id: str, robot: str, reading, grade, final: bool) -> None:
        """A reading and its grade (``mission.results.grading``); a point's later reading on the
        same mission (a retry) is kept beside it, the same reading graded again (its group read
        since) replaces its row. A good reading closes the point's open
        not-read findings (it was read after all). The value kept is the grade's: in the point's
        unit (a reading in another one converted; the record keeps it as the robot said it)."""
        value = json.dumps(grade.value)
        stmts = [("DELETE FROM readings WHERE mission_id=? AND robot=? AND point=? AND action=? AND action!=''",
                  (mission_id, robot, reading.point, reading.action)),  # (graded again, with its group: one row a reading)
                 ("INSERT INTO readings VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                  (mission_id, site, reading.point, robot, reading.attempt, reading.at, value, grade.unit, grade.status, grade.rule[:300],
                   json.dumps(grade.to_dict()), int(final), reading.action))]
        if grade.status != "not-read":
            stmts.append(("UPDATE findings SET closed_at=?, resolved=? WHERE site=? AND point=? AND status='not-read' AND closed_at IS NULL",
                          (reading.at, f"read on {mission_id}", site, reading.point)))
        self._tx(stmts)

    def finding(self, site: str, mission_id: str, point: str, robot: str, status: str, text: str, at: float) -> int:
        """An open finding (a warning, an alarm, a point left unread); its number."""
        with self._lock:
            cur = self._db.execute("INSERT INTO findings (site, mission_id, point, robot, status, text, at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                                   (site, mission_id, point, robot, status, text[:500], at))
            return int(cur.lastrowid)

    def close_finding(self, site: str, number: int, by: str, at: float, note: str, rejected: bool) -> dict | None:
        """An operator answers a finding: acknowledged (or rejected: a false alarm), with a note."""
        self._tx([("UPDATE findings SET closed_by=?, closed_at=?, note=?, rejected=? WHERE site=? AND id=? AND closed_at IS NULL",
                   (by[:100], at, note[:500], int(rejected), site, number))])
        return next((f for f in self.findings(site) if f["id"] == number), None)

    def findings(self, site: str | None = None, open_only: bool = False, point: str | None = None) -> list[dict]:
        """Findings, oldest first: {id, site, mission_id, point, robot, status, text, at, closed_by, closed_at, note, rejected, resolved}."""
        sql, args = filtered("SELECT id, site, mission_id, point, robot, status, text, at, closed_by, closed_at, note, rejected, resolved FROM findings",
                             (("site=?", site), ("point=?", point)), ("closed_at IS NULL",) if open_only else ())
        with self._lock:
            rows = self._db.execute(sql + " ORDER BY at, id", args).fetchall()
        keys = ("id", "site", "mission_id", "point", "robot", "status", "text", "at", "closed_by", "closed_at", "note", "rejected", "resolved")
        return [dict(zip(keys, r)) | {"rejected": bool(r[11])} for r in rows]

    def readings(self, site: str | None = None, point: str | None = None, mission_id: str | None = None) -> list[dict]:
        """Readings, oldest first: {mission_id, site, point, robot, attempt, at, value, unit, status, rule, grade, final, action}."""
        sql, args = filtered("SELECT mission_id, site, point, robot, attempt, at, value, unit, status, rule, grade, final, action FROM readings",
                             (("site=?", site), ("point=?", point), ("mission_id=?", mission_id)))
        with self._lock:
            rows = self._db.execute(sql + " ORDER BY at, attempt", args).fetchall()
        keys = ("mission_id", "site", "point", "robot", "attempt", "at", "value", "unit", "status", "rule", "grade", "final", "action")
        out = []
        for r in rows:  # (a reading whose value or grade cannot be read is left out, and counted: ``damaged_readings``)
            value, grade = json_or_none(r[6]), json_or_none(r[10])
            if not isinstance(grade, dict) or (value is None and r[6] != "null"):
                self.damaged_readings.add((r[0], r[2], r[4]))
                continue
            out.append(dict(zip(keys, r)) | {"value": value, "grade": grade, "final": bool(r[11])})
        return out

    def readings_mark(self, site: str) -> tuple:
        """(how many readings of ``site`` are kept, the latest one's time): it changes with every
        reading kept, so what is built from them can be kept until it does."""
        with self._lock:
            return tuple(self._db.execute("SELECT COUNT(*), MAX(at) FROM readings WHERE site=?", (site,)).fetchone())

    def history(self, site: str, points, of: int = 5, not_of: str | None = None) -> dict:
        """Point id -> its last ``of`` good (ok) numeric values, oldest first: a baseline
        (``not_of``: leaving out that mission's own)."""
        out: dict = {}
        for r in self.readings(site=site):
            if r["point"] in points and r["mission_id"] != not_of and r["status"] == "ok" and isinstance(r["value"], (int, float)) and not isinstance(r["value"], bool):
                out.setdefault(r["point"], []).append(r["value"])
        return {p: v[-of:] for p, v in out.items()}

    def schedule_run(self, site: str, key: str, status: str, at: float, mission_id: str = "") -> None:
        self._tx([("INSERT OR REPLACE INTO schedule_runs VALUES (?, ?, ?, ?, ?)", (key, site, mission_id, status, at))])

    def booking_saved(self, site: str, booking, status: str) -> None:
        """A booked patrol (mission.site.schedule.Booking) and where it stands: booked, due, removed, missed."""
        request = json.dumps(booking.request)
        self._tx([("INSERT OR REPLACE INTO bookings VALUES (?, ?, ?, ?, ?, ?)",
                   (site, booking.id, booking.when.timestamp(), request, booking.by, status[:500]))])

    def bookings(self, site: str) -> list[dict]:
        """The site's bookings, in the order they were made: {id, at, request, by, status}."""
        with self._lock:
            rows = self._db.execute("SELECT id, at, request, by, status FROM bookings WHERE site=? ORDER BY rowid", (site,)).fetchall()
        return [{"id": i, "at": a, "request": json_or_none(r) or {"points": [], "robots": []}, "by": b, "status": s} for i, a, r, b, s in rows]

    def switch_saved(self, site: str, entry: str, on: bool, by: str, at: float) -> None:
        self._tx([("INSERT OR REPLACE INTO schedule_switches VALUES (?, ?, ?, ?, ?)", (site, entry, int(on), by, at))])

    def switches(self, site: str) -> dict:
        """Daily patrol name -> (on, who switched it, when), for those an admin switched."""
        with self._lock:
            rows = self._db.execute("SELECT entry, is_on, by, at FROM schedule_switches WHERE site=?", (site,)).fetchall()
        return {e: (bool(on), by, at) for e, on, by, at in rows}

    def next_header_id(self) -> int:
        """The next VDA 5050 headerId: it keeps counting across restarts."""
        with self._lock:
            if self._header is None:
                row = self._db.execute("SELECT value FROM meta WHERE key='header_id'").fetchone()
                self._header = int(row[0]) if row else 0
            self._header += 1
            n = self._header
        self._tx([("INSERT OR REPLACE INTO meta VALUES ('header_id', ?)", (str(n),))])
        return n

    # --- reads ------------------------------------------------------------------------------
    def missions(self, site: str | None = None, status: str | None = None) -> list[MissionRow]:
        """Missions, oldest first, with their revisions, robots and record parts (``tables.read_missions``)."""
        with self._lock:
            return read_missions(self._db, site, status)

    def mission_counts(self, site: str) -> dict:
        """Status -> how many of the site's missions have it (the metrics: one query, not every row read)."""
        with self._lock:
            return dict(self._db.execute("SELECT status, COUNT(*) FROM missions WHERE site=? GROUP BY status", (site,)).fetchall())

    def records_of(self, mission_id: str) -> list[str]:
        with self._lock:
            return [p for (p,) in self._db.execute("SELECT path FROM records WHERE mission_id=? ORDER BY part", (mission_id,))]

    def blockage_added(self, site: str, ident: str, polygon, reason: str, at: float) -> None:
        self._tx([("INSERT OR REPLACE INTO blockages VALUES (?, ?, ?, ?, ?)", (site, ident, json.dumps([list(v) for v in polygon]), reason[:500], at))])

    def blockage_cleared(self, site: str, ident: str) -> None:
        self._tx([("DELETE FROM blockages WHERE site=? AND id=?", (site, ident))])

    def blockages(self, site: str) -> list[dict]:
        """The site's active blockages, by id: {id, polygon, reason, at}."""
        with self._lock:
            rows = self._db.execute("SELECT id, polygon, reason, at FROM blockages WHERE site=? ORDER BY id", (site,)).fetchall()
        return [{"id": i, "polygon": json_or_none(p), "reason": r, "at": a} for i, p, r, a in rows]

    def schedule_runs(self, site: str) -> list[dict]:
        with self._lock:
            rows = self._db.execute("SELECT key, mission_id, status, at FROM schedule_runs WHERE site=? ORDER BY at, key", (site,)).fetchall()
        return [{"key": k, "mission_id": m, "status": s, "at": a} for k, m, s, a in rows]

    def close(self) -> None:
        with self._lock:
            self._db.close()


def open_state(records_dir, fresh: bool = False) -> StateStore:
    """The state file of a records folder, checked: a file that is empty or damaged, or records
    that the state does not know of (a lost or replaced state file, a deleted WAL), are refused,
    unless ``fresh`` (start afresh: the old file is kept beside, renamed)."""
    path = Path(records_dir) / STATE_FILE
    if fresh and path.exists():
        stamp = int(path.stat().st_mtime)
        for suffix in ("", "-wal", "-shm"):
            old = Path(str(path) + suffix)
            if old.exists():
                old.replace(Path(f"{path}.{stamp}.old{suffix}"))
    store = StateStore(path)
    if not fresh:
        known = {Path(p).resolve() for m in store.missions() for p in m.records}
        known |= {Path(p["to"]).resolve() for p in store.pruned() if p["to"]}  # (archived inside the folder, maybe cut short)
        unknown = sorted(str(p) for p in Path(records_dir).rglob("*.mcap")
                         if p.resolve() not in known and not p.name.endswith(RECOVERED))
        if unknown:
            store.close()
            raise StateError(f"{path}: {len(unknown)} records in {records_dir} are not in the state file (first: {unknown[0]}): "
                              "the state was lost or replaced; restore it, or start afresh (patrol serve --fresh)")
    return store
