"""The mission service's operational state, in SQLite (stdlib ``sqlite3``, WAL mode).

One file beside the MCAP records (``<records>/state.sqlite``) holds every mission with its
status, each revision's request (the dispatch and every route update: plans are deterministic,
so a request is enough to rebuild its plan exactly), each robot's progress (orderUpdateId,
stops, stops reached, finished, lost), the MCAP part files of each mission, the schedule runs,
and the last VDA 5050 headerId sent. Every change is its own transaction, committed before the
service acts on it, so a SIGKILL loses nothing the service had done. ``patrol missions`` reads
it.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from dataclasses import dataclass, field
from pathlib import Path

from mission.errors import StateError
from mission.site.nodes import Node, RobotRow, without_vias  # noqa: F401  (RobotRow: as the state keeps a robot's progress)

STATE_FILE = "state.sqlite"
SCHEMA_VERSION = 2  # 2: stops as "id#sequenceId", alarms (the holds table was added later, beside: files of either read both ways)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS missions (
    id TEXT PRIMARY KEY, site TEXT NOT NULL, status TEXT NOT NULL, reason TEXT NOT NULL DEFAULT '',
    started_at REAL NOT NULL, updated_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS revisions (
    mission_id TEXT NOT NULL REFERENCES missions(id), revision INTEGER NOT NULL, request TEXT NOT NULL, at REAL NOT NULL,
    PRIMARY KEY (mission_id, revision));
CREATE TABLE IF NOT EXISTS robots (
    mission_id TEXT NOT NULL REFERENCES missions(id), robot TEXT NOT NULL, update_id INTEGER NOT NULL,
    stops TEXT NOT NULL, reached TEXT NOT NULL, finished INTEGER NOT NULL, lost INTEGER NOT NULL,
    acked INTEGER NOT NULL DEFAULT -1, PRIMARY KEY (mission_id, robot));
CREATE TABLE IF NOT EXISTS records (
    mission_id TEXT NOT NULL REFERENCES missions(id), part INTEGER NOT NULL, path TEXT NOT NULL,
    PRIMARY KEY (mission_id, part));
CREATE TABLE IF NOT EXISTS alarms (
    mission_id TEXT NOT NULL, robot TEXT NOT NULL, text TEXT NOT NULL, at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS readings (
    mission_id TEXT NOT NULL, site TEXT NOT NULL, point TEXT NOT NULL, robot TEXT NOT NULL, attempt INTEGER NOT NULL, at REAL NOT NULL,
    value TEXT NOT NULL, unit TEXT, status TEXT NOT NULL, rule TEXT NOT NULL, grade TEXT NOT NULL, final INTEGER NOT NULL,
    action TEXT NOT NULL DEFAULT '');
CREATE TABLE IF NOT EXISTS findings (
    id INTEGER PRIMARY KEY AUTOINCREMENT, site TEXT NOT NULL, mission_id TEXT NOT NULL, point TEXT NOT NULL, robot TEXT NOT NULL,
    status TEXT NOT NULL, text TEXT NOT NULL, at REAL NOT NULL, closed_by TEXT, closed_at REAL, note TEXT, rejected INTEGER NOT NULL DEFAULT 0,
    resolved TEXT);
CREATE TABLE IF NOT EXISTS holds (
    mission_id TEXT NOT NULL, robot TEXT NOT NULL, text TEXT NOT NULL, at REAL NOT NULL, until REAL);
CREATE TABLE IF NOT EXISTS blockages (
    site TEXT NOT NULL, id TEXT NOT NULL, polygon TEXT NOT NULL, reason TEXT NOT NULL, at REAL NOT NULL, PRIMARY KEY (site, id));
CREATE TABLE IF NOT EXISTS schedule_runs (
    key TEXT NOT NULL, site TEXT NOT NULL, mission_id TEXT NOT NULL DEFAULT '', status TEXT NOT NULL, at REAL NOT NULL,
    PRIMARY KEY (site, key));
"""

ACTIVE, FINISHED, INCOMPLETE = "active", "finished", "incomplete"


def _nodes_text(nodes) -> str:
    return json.dumps([f"{n.id}#{n.seq}" for n in nodes])


def _nodes(text: str) -> tuple[Node, ...]:
    out = []
    for v in json.loads(text):
        node, _, seq = v.rpartition("#")
        out.append(Node(node, int(seq)))
    return tuple(out)


@dataclass(frozen=True)
class MissionRow:
    """One mission as stored: its status, requests by revision, robots and record parts."""

    id: str
    site: str
    status: str
    reason: str
    started_at: float
    updated_at: float
    revisions: tuple[dict, ...] = ()
    robots: tuple[RobotRow, ...] = ()
    records: tuple[str, ...] = ()
    alarms: tuple[str, ...] = ()
    holds: tuple[dict, ...] = ()  # {robot, text, at, until (None: still held)}: the robots held by the precedence
    damaged: str = ""  # what of its stored rows cannot be read ("" when all can): such a mission is set aside, never resumed

    def to_dict(self) -> dict:
        return {
            "mission_id": self.id, "site": self.site, "status": self.status, "reason": self.reason,
            "started_at": self.started_at, "updated_at": self.updated_at, "revisions": len(self.revisions),
            "robots": [{"robot": r.robot, "order_update_id": r.update_id, "stops": len(without_vias(r.stops)), "reached": len(without_vias(r.reached)),
                        "finished": r.finished, "lost": r.lost} for r in self.robots],
            "records": list(self.records), "alarms": list(self.alarms), "holds": list(self.holds),
        }


@dataclass
class StateStore:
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
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.is_file() and self.path.stat().st_size == 0:
            raise StateError(f"{self.path}: the state file is empty (0 bytes): the missions it held are gone; "
                              "move it away, or start afresh (patrol serve --fresh)")
        try:
            self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=10.0)
            check = self._db.execute("PRAGMA quick_check").fetchone()
            if check is None or check[0] != "ok":
                raise StateError(f"{self.path}: the state file is damaged ({check[0] if check else 'no answer'}); "
                                  "move it away, or start afresh (patrol serve --fresh)")
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")  # WAL: a killed process loses no committed transaction
            self._db.executescript(_SCHEMA)
            if "acked" not in {c[1] for c in self._db.execute("PRAGMA table_info(robots)")}:  # (a file of an earlier version)
                self._db.execute("ALTER TABLE robots ADD COLUMN acked INTEGER NOT NULL DEFAULT -1")
            row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
            if row is None:
                self._db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
            elif int(row[0]) != SCHEMA_VERSION:
                raise StateError(f"{self.path}: state schema {row[0]}, this version reads {SCHEMA_VERSION}")
        except sqlite3.DatabaseError as exc:
            raise StateError(f"{self.path}: not a usable state file: {exc}") from None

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
                (mission_id, r.robot, r.update_id, _nodes_text(r.stops), _nodes_text(r.reached), int(r.finished), int(r.lost), r.acked))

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
        sql, args = "SELECT id, site, mission_id, point, robot, status, text, at, closed_by, closed_at, note, rejected, resolved FROM findings", []
        where = []
        for cond, val in (("site=?", site), ("point=?", point)):
            if val is not None:
                where.append(cond)
                args.append(val)
        if open_only:
            where.append("closed_at IS NULL")
        if where:
            sql += " WHERE " + " AND ".join(where)
        with self._lock:
            rows = self._db.execute(sql + " ORDER BY at, id", args).fetchall()
        keys = ("id", "site", "mission_id", "point", "robot", "status", "text", "at", "closed_by", "closed_at", "note", "rejected", "resolved")
        return [dict(zip(keys, r)) | {"rejected": bool(r[11])} for r in rows]

    def readings(self, site: str | None = None, point: str | None = None, mission_id: str | None = None) -> list[dict]:
        """Readings, oldest first: {mission_id, site, point, robot, attempt, at, value, unit, status, rule, grade, final, action}."""
        sql, args, where = "SELECT mission_id, site, point, robot, attempt, at, value, unit, status, rule, grade, final, action FROM readings", [], []
        for cond, val in (("site=?", site), ("point=?", point), ("mission_id=?", mission_id)):
            if val is not None:
                where.append(cond)
                args.append(val)
        if where:
            sql += " WHERE " + " AND ".join(where)
        with self._lock:
            rows = self._db.execute(sql + " ORDER BY at, attempt", args).fetchall()
        keys = ("mission_id", "site", "point", "robot", "attempt", "at", "value", "unit", "status", "rule", "grade", "final", "action")
        out = []
        for r in rows:  # (a reading whose value or grade cannot be read is left out, and counted: ``damaged_readings``)
            value, grade = _json_or_none(r[6]), _json_or_none(r[10])
            if not isinstance(grade, dict) or (value is None and r[6] != "null"):
                self.damaged_readings.add((r[0], r[2], r[4]))
                continue
            out.append(dict(zip(keys, r)) | {"value": value, "grade": grade, "final": bool(r[11])})
        return out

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
        """Missions, oldest first, with their revisions, robots and record parts."""
        sql, args = "SELECT id, site, status, reason, started_at, updated_at FROM missions", []
        where = []
        if site is not None:
            where.append("site=?")
            args.append(site)
        if status is not None:
            where.append("status=?")
            args.append(status)
        if where:
            sql += " WHERE " + " AND ".join(where)
        with self._lock:
            rows = self._db.execute(sql + " ORDER BY started_at, id", args).fetchall()
            out = []
            for mid, s, st, reason, t0, t1 in rows:
                damaged = []
                revs = tuple(_json_or_none(r) for (r,) in self._db.execute(
                    "SELECT request FROM revisions WHERE mission_id=? ORDER BY revision", (mid,)))
                if not all(isinstance(r, dict) for r in revs):
                    damaged.append("a revision's request is not a JSON object")
                    revs = tuple(r for r in revs if isinstance(r, dict))
                robots = []
                for r, u, a, b, f, lo, ak in self._db.execute(
                        "SELECT robot, update_id, stops, reached, finished, lost, acked FROM robots WHERE mission_id=? ORDER BY robot", (mid,)):
                    try:
                        robots.append(RobotRow(r, int(u), _nodes(a), _nodes(b), bool(f), bool(lo), int(ak)))
                    except (TypeError, ValueError, AttributeError) as exc:
                        damaged.append(f"robot {str(r)[:40]!r}'s progress cannot be read ({type(exc).__name__})")
                robots = tuple(robots)
                parts = tuple(p for (p,) in self._db.execute("SELECT path FROM records WHERE mission_id=? ORDER BY part", (mid,)))
                alarms = tuple(f"{r}: {t}" if r else t for r, t in self._db.execute(
                    "SELECT robot, text FROM alarms WHERE mission_id=? ORDER BY at", (mid,)))
                holds = tuple({"robot": r, "text": t, "at": a, "until": u} for r, t, a, u in self._db.execute(
                    "SELECT robot, text, at, until FROM holds WHERE mission_id=? ORDER BY at, robot", (mid,)))
                out.append(MissionRow(mid, s, st, reason, t0, t1, revs, robots, parts, alarms, holds, "; ".join(damaged)))
        return out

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
        return [{"id": i, "polygon": _json_or_none(p), "reason": r, "at": a} for i, p, r, a in rows]

    def schedule_runs(self, site: str) -> list[dict]:
        with self._lock:
            rows = self._db.execute("SELECT key, mission_id, status, at FROM schedule_runs WHERE site=? ORDER BY at, key", (site,)).fetchall()
        return [{"key": k, "mission_id": m, "status": s, "at": a} for k, m, s, a in rows]

    def close(self) -> None:
        with self._lock:
            self._db.close()


def _json_or_none(text):
    """A stored JSON value, or None where the row was damaged (the caller names and sets it aside)."""
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return None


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
        unknown = sorted(str(p) for p in Path(records_dir).rglob("*.mcap")
                         if p.resolve() not in known and not p.name.endswith(".recovered.mcap"))
        if unknown:
            store.close()
            raise StateError(f"{path}: {len(unknown)} records in {records_dir} are not in the state file (first: {unknown[0]}): "
                              "the state was lost or replaced; restore it, or start afresh (patrol serve --fresh)")
    return store
