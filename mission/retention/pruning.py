"""Pruning a records folder: the expired records (``mission.retention.expiry``) deleted or moved
to the archive, each one's digests kept in the state before its file is touched, then the
state itself compacted (``StateStore.compact``) and vacuumed.

Nothing is left half-done: each record goes in three steps, each safe to be cut short:
1. the state notes what is to be done, with the file's SHA-256 and the record's own digest;
2. the file is moved (one rename on the same disk; else copied, synced and renamed into place)
   or deleted;
3. the state says it was done (an archived record's part now names its new path).
A copy of a part an auditor recovered (``patrol audit --recover`` writes ``<part>.recovered.mcap``
beside it) goes with its part in step 2.
A run cut between 1 and 3 (a kill, a power cut) is finished by the next run, which first looks
at what was begun: the file where it was, or already where it went. A part whose file cannot
be moved or deleted (an archive disk gone) stays begun and is named in ``PruneReport.failed``;
the run goes on with the others, and the state is still compacted.

``state`` is the service's ``StateStore`` (``records_parts``, ``prune_begun``, ``prune_done``,
``prunes_pending``, ``compact``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mission.retention.expiry import archived_path, cutoff, expired
from transport.errors import TransportError
from transport.record import stored_digest

RECOVERED = ".recovered.mcap"  # (the name's end of a recovered copy: see recovered_copy)


@dataclass(frozen=True)
class Pruned:
    """One record part pruned (or to be, in a dry run)."""

    mission_id: str
    part: int
    path: str
    action: str  # "delete" or "archive"
    to: str  # where it was archived ("" when deleted)
    bytes: int
    file_sha256: str  # of the file's bytes ("" when it was already gone)
    record_sha256: str  # the record's own digest of its messages ("" when it holds none: cut short, damaged)
    note: str = ""  # e.g. "the file was already gone"


@dataclass
class PruneReport:
    records_dir: str
    keep_days: int | None
    dry_run: bool
    cutoff: float | None = None
    records: list[Pruned] = field(default_factory=list)
    resumed: int = 0  # prunes a run cut short had begun, finished by this one
    failed: list[dict] = field(default_factory=list)  # {mission_id, part, path, error}: parts that could not be moved or deleted (tried again the next run)
    state: dict = field(default_factory=dict)  # what compacting the state did (``StateStore.compact``)

    @property
    def bytes(self) -> int:
        return sum(r.bytes for r in self.records)

    def to_dict(self) -> dict:
        return {"records_dir": self.records_dir, "keep_days": self.keep_days, "dry_run": self.dry_run, "cutoff": self.cutoff,
                "bytes": self.bytes, "resumed": self.resumed, "records": [asdict(r) for r in self.records], "failed": self.failed, "state": self.state}


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _entry(part, action: str, to: str) -> Pruned:
    path = Path(part.path)
    if not path.is_file():
        return Pruned(part.mission_id, part.part, part.path, action, to, 0, "", "", "the file was already gone")
    try:
        digest = stored_digest(path).get("sha256", "")
        note = "" if digest else "the record stores no digest (cut short or never closed)"
    except TransportError as exc:
        digest, note = "", f"the record cannot be read: {exc}"
    return Pruned(part.mission_id, part.part, part.path, action, to, path.stat().st_size, file_sha256(path), digest, note)


def _move(src: Path, dst: Path) -> None:
    """``src`` to ``dst``: a rename on the same disk, else a copy synced and renamed into place (then ``src`` removed)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.replace(src, dst)
        return
    except OSError as exc:
        if exc.errno != 18:  # EXDEV: another disk
            raise
    tmp = dst.with_name(dst.name + ".tmp")
    with open(src, "rb") as f, open(tmp, "wb") as g:
        shutil.copyfileobj(f, g, 1 << 20)
        g.flush()
        os.fsync(g.fileno())
    os.replace(tmp, dst)
    src.unlink()


def recovered_copy(path: Path) -> Path:
    """Where ``patrol audit --recover`` writes what it recovered of the cut-short record ``path``."""
    return path.with_name(path.stem + RECOVERED)


def _carry_out(e: Pruned) -> None:
    """Step 2 for ``e``, from wherever a cut-short run left it. A copy an auditor recovered of
    the part (``recovered_copy``) goes with it: deleted with it, or archived beside it."""
    src = Path(e.path)
    copy = recovered_copy(src)
    if e.action == "archive":
        dst = Path(e.to)
        if copy.is_file():
            _move(copy, recovered_copy(dst))
        if src.is_file() and not (dst.is_file() and e.file_sha256 and file_sha256(dst) == e.file_sha256):
            _move(src, dst)
        elif src.is_file():  # (copied to the other disk, not yet removed here)
            src.unlink()
    else:
        copy.unlink(missing_ok=True)
        if src.is_file():
            src.unlink()


def _failure(part, path: str, exc: OSError) -> dict:
    """A ``PruneReport.failed`` entry: the part (a ``Pruned`` or an expired ``Part``), its file and why."""
    return {"mission_id": part.mission_id, "part": part.part, "path": path, "error": str(exc)}


def _done(e: Pruned, state, now: float, report: PruneReport) -> bool:
    """Steps 2 and 3 for ``e``; False, with the reason in ``report.failed``, when its file could
    not be moved or deleted (it stays begun: the next run tries again)."""
    try:
        _carry_out(e)
    except OSError as exc:
        report.failed.append(_failure(e, e.path, exc))
        return False
    state.prune_done(e, now)
    return True


def prune(records_dir, settings, state, now: float | None = None, active=frozenset(), dry_run: bool = False) -> PruneReport:
    """Prune ``records_dir`` by the site's ``settings`` (``mission.site.models.RecordsConfig``)
    at ``now`` (default: the clock): see the module docstring. ``active``: ids of the
    missions running, never touched. A dry run says what it would do and changes nothing."""
    now = time.time() if now is None else now
    root = Path(records_dir).resolve()
    report = PruneReport(str(root), settings.keep_days, dry_run, cutoff(now, settings.keep_days))
    if not dry_run:
        for e in state.prunes_pending():
            if _done(e, state, now, report):
                report.resumed += 1
    for part in expired(state.record_parts(), now, settings.keep_days, frozenset(active)):
        archive = settings.expired == "archive"
        path = Path(part.path) if Path(part.path).is_absolute() else Path(part.path).resolve()
        to = str(archived_path(str(path), str(root), settings.archive_dir)) if archive else ""
        try:
            e = _entry(type(part)(part.mission_id, part.part, str(path), part.status, part.ended_at), settings.expired, to)
        except OSError as exc:  # (the file cannot be read)
            report.failed.append(_failure(part, str(path), exc))
            continue
        if dry_run:
            report.records.append(e)
            continue
        state.prune_begun(e, now)
        if _done(e, state, now, report):  # (one that failed is in ``failed``, not counted as pruned)
            report.records.append(e)
    # the state is compacted even when a part could not be moved (an archive disk gone for
    # months must not let the state grow): what compacting folds never includes record parts
    if not dry_run and settings.keep_days is not None:
        report.state = state.compact(report.cutoff)
    return report
