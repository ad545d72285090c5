"""The state file's tables (``mission.service.store``): their schema, opening a file (checked,
in WAL mode, brought up to date) and reading its rows back as values. Nodes are kept as
``"id#sequenceId"`` text; a row that cannot be read is named and set aside, never taken
for what it is not.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path

from mission.errors import StateError
from mission.site.nodes import Node, RobotRow, without_vias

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
CREATE TABLE IF NOT EXISTS bookings (
    site TEXT NOT NULL, id TEXT NOT NULL, at REAL NOT NULL, request TEXT NOT NULL, by TEXT NOT NULL, status TEXT NOT NULL,
    PRIMARY KEY (site, id));
CREATE TABLE IF NOT EXISTS schedule_switches (
    site TEXT NOT NULL, entry TEXT NOT NULL, is_on INTEGER NOT NULL, by TEXT NOT NULL, at REAL NOT NULL, PRIMARY KEY (site, entry));
CREATE TABLE IF NOT EXISTS pruned (
    mission_id TEXT NOT NULL, part INTEGER NOT NULL, path TEXT NOT NULL, action TEXT NOT NULL, to_path TEXT NOT NULL,
    bytes INTEGER NOT NULL, file_sha256 TEXT NOT NULL, record_sha256 TEXT NOT NULL, note TEXT NOT NULL, at REAL NOT NULL,
    done INTEGER NOT NULL, PRIMARY KEY (mission_id, part));
CREATE TABLE IF NOT EXISTS reading_summaries (
    site TEXT NOT NULL, point TEXT NOT NULL, status TEXT NOT NULL, n INTEGER NOT NULL, first_at REAL NOT NULL, last_at REAL NOT NULL,
    min REAL, max REAL, sum REAL, PRIMARY KEY (site, point, status));
CREATE TABLE IF NOT EXISTS schedule_runs (
    key TEXT NOT NULL, site TEXT NOT NULL, mission_id TEXT NOT NULL DEFAULT '', status TEXT NOT NULL, at REAL NOT NULL,
    PRIMARY KEY (site, key));
"""


def connect(path: Path) -> sqlite3.Connection:
    """The state file at ``path`` (made if missing), checked and in WAL mode, its tables made or
    brought up to date. StateError when it is empty, damaged, not a state file or of another schema."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_file() and path.stat().st_size == 0:
        raise StateError(f"{path}: the state file is empty (0 bytes): the missions it held are gone; "
                          "move it away, or start afresh (patrol serve --fresh)")
    try:
        db = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=10.0)
        check = db.execute("PRAGMA quick_check").fetchone()
        if check is None or check[0] != "ok":
            raise StateError(f"{path}: the state file is damaged ({check[0] if check else 'no answer'}); "
                              "move it away, or start afresh (patrol serve --fresh)")
        db.execute("PRAGMA journal_mode=WAL")
        db.execute("PRAGMA synchronous=NORMAL")  # WAL: a killed process loses no committed transaction
        db.executescript(_SCHEMA)
        if "acked" not in {c[1] for c in db.execute("PRAGMA table_info(robots)")}:  # (a file of an earlier version)
            db.execute("ALTER TABLE robots ADD COLUMN acked INTEGER NOT NULL DEFAULT -1")
        row = db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
        if row is None:
            db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
        elif int(row[0]) != SCHEMA_VERSION:
            raise StateError(f"{path}: state schema {row[0]}, this version reads {SCHEMA_VERSION}")
    except sqlite3.DatabaseError as exc:
        raise StateError(f"{path}: not a usable state file: {exc}") from None
    return db


def filtered(sql: str, equal, also=()) -> tuple[str, list]:
    """``sql`` with a WHERE clause of the ``equal`` conditions ((``"column=?"``, value) pairs)
    whose value is not None and the conditions ``also``; with its arguments."""
    where = [cond for cond, val in equal if val is not None] + list(also)
    args = [val for _cond, val in equal if val is not None]
    return (sql + " WHERE " + " AND ".join(where) if where else sql), args


def nodes_text(nodes) -> str:
    return json.dumps([f"{n.id}#{n.seq}" for n in nodes])


def nodes_of(text: str) -> tuple[Node, ...]:
    out = []
    for v in json.loads(text):
        node, _, seq = v.rpartition("#")
        out.append(Node(node, int(seq)))
    return tuple(out)


def json_or_none(text):
    """A stored JSON value, or None where the row was damaged (the caller names and sets it aside)."""
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return None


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


def read_missions(db: sqlite3.Connection, site: str | None = None, status: str | None = None) -> list[MissionRow]:
    """Missions, oldest first, with their revisions, robots, record parts, alarms and holds; what
    of a mission's rows cannot be read is left out and named in its ``damaged``."""
    sql, args = filtered("SELECT id, site, status, reason, started_at, updated_at FROM missions", (("site=?", site), ("status=?", status)))
    out = []
    for mid, s, st, reason, t0, t1 in db.execute(sql + " ORDER BY started_at, id", args).fetchall():
        damaged = []
        revs = tuple(json_or_none(r) for (r,) in db.execute("SELECT request FROM revisions WHERE mission_id=? ORDER BY revision", (mid,)))
        if not all(isinstance(r, dict) for r in revs):
            damaged.append("a revision's request is not a JSON object")
            revs = tuple(r for r in revs if isinstance(r, dict))
        robots = []
        for r, u, a, b, f, lo, ak in db.execute(
                "SELECT robot, update_id, stops, reached, finished, lost, acked FROM robots WHERE mission_id=? ORDER BY robot", (mid,)):
            try:
                robots.append(RobotRow(r, int(u), nodes_of(a), nodes_of(b), bool(f), bool(lo), int(ak)))
            except (TypeError, ValueError, AttributeError) as exc:
                damaged.append(f"robot {str(r)[:40]!r}'s progress cannot be read ({type(exc).__name__})")
        parts = tuple(p for (p,) in db.execute("SELECT path FROM records WHERE mission_id=? ORDER BY part", (mid,)))
        alarms = tuple(f"{r}: {t}" if r else t for r, t in db.execute("SELECT robot, text FROM alarms WHERE mission_id=? ORDER BY at", (mid,)))
        holds = tuple({"robot": r, "text": t, "at": a, "until": u} for r, t, a, u in db.execute(
            "SELECT robot, text, at, until FROM holds WHERE mission_id=? ORDER BY at, robot", (mid,)))
        out.append(MissionRow(mid, s, st, reason, t0, t1, revs, tuple(robots), parts, alarms, holds, "; ".join(damaged)))
    return out


_NUMERIC = "json_valid(value) AND json_type(value) IN ('integer', 'real')"
_OLD_READINGS = f"""
SELECT rowid FROM readings r WHERE at < :before AND mission_id NOT IN (SELECT id FROM missions WHERE status='active')
AND rowid NOT IN (SELECT rowid FROM (SELECT rowid, ROW_NUMBER() OVER (PARTITION BY site, point ORDER BY at DESC, attempt DESC) AS k
                                     FROM readings WHERE status='ok' AND {_NUMERIC}) WHERE k <= :baseline)
AND rowid NOT IN (SELECT rowid FROM (SELECT rowid, ROW_NUMBER() OVER (PARTITION BY site, point ORDER BY at DESC, attempt DESC) AS k
                                     FROM readings) WHERE k = 1)"""  # (nor each point's last reading, whatever it was: what the console and results show as its latest)


def compact(db: sqlite3.Connection, before: float | None, baseline: int) -> dict:
    """Fold what is older than ``before`` (s since the epoch; None: nothing) into what is still
    read back, in one transaction: the readings, into per point and status summaries
    (``reading_summaries``: how many, first and last, min, max and sum of the numeric values),
    but the last ``baseline`` good numeric ones of each point (the baselines) and its last of any
    grade (an alarm stays its latest); the revisions,
    robots' progress and holds of the missions ended before it (their line in ``missions``, their
    record parts and alarms stay); the schedule's runs and the bookings done with. Returns how
    many rows of each went."""
    if before is None:
        return {}
    args = {"before": before, "baseline": baseline}
    ended = "SELECT id FROM missions WHERE status != 'active' AND updated_at < :before"
    db.execute("BEGIN IMMEDIATE")
    try:
        db.execute(f"""
            INSERT INTO reading_summaries (site, point, status, n, first_at, last_at, min, max, sum)
            SELECT site, point, status, COUNT(*), MIN(at), MAX(at),
                   MIN(CASE WHEN {_NUMERIC} THEN CAST(value AS REAL) END), MAX(CASE WHEN {_NUMERIC} THEN CAST(value AS REAL) END),
                   SUM(CASE WHEN {_NUMERIC} THEN CAST(value AS REAL) END)
            FROM readings WHERE rowid IN ({_OLD_READINGS}) GROUP BY site, point, status
            ON CONFLICT (site, point, status) DO UPDATE SET n = n + excluded.n, first_at = MIN(first_at, excluded.first_at),
                last_at = MAX(last_at, excluded.last_at), min = MIN(COALESCE(min, excluded.min), COALESCE(excluded.min, min)),
                max = MAX(COALESCE(max, excluded.max), COALESCE(excluded.max, max)), sum = COALESCE(sum, 0) + COALESCE(excluded.sum, 0)""",
                   args)
        out = {"readings": db.execute(f"DELETE FROM readings WHERE rowid IN ({_OLD_READINGS})", args).rowcount}
        for table in ("revisions", "robots", "holds"):
            out[table] = db.execute(f"DELETE FROM {table} WHERE mission_id IN ({ended})", args).rowcount
        out["schedule_runs"] = db.execute("DELETE FROM schedule_runs WHERE at < :before", args).rowcount
        out["bookings"] = db.execute("DELETE FROM bookings WHERE at < :before AND status != 'booked'", args).rowcount
        db.execute("COMMIT")
    except BaseException:
        db.execute("ROLLBACK")
        raise
    return out
