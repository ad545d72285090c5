"""Which records expire, and where an archived one goes: pure (values in, values out).

A record part expires when its mission is not active (neither in the state nor among the
missions the service is running) and ended more than ``keep_days`` days before now. A mission's
end is its last change in the state (``updated_at``). ``keep_days`` None keeps everything.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import PurePath

DAY_S = 86400.0
PRUNE_EVERY_S = DAY_S  # the service prunes once a day (and once after it starts)


@dataclass(frozen=True)
class Part:
    """One record part as the state knows it."""

    mission_id: str
    part: int
    path: str
    status: str  # its mission's: active, finished, incomplete, ...
    ended_at: float  # its mission's last change (s since the epoch)


def cutoff(now: float, keep_days: int | None) -> float | None:
    """The time before which a mission's end makes its records expire (None: nothing expires)."""
    return None if keep_days is None else now - keep_days * DAY_S


def expired(parts, now: float, keep_days: int | None, active=frozenset()) -> list[Part]:
    """The parts of ``parts`` that expire at ``now`` with ``keep_days``; ``active``: ids of the
    missions running (never touched, whatever the state says)."""
    limit = cutoff(now, keep_days)
    if limit is None:
        return []
    return [p for p in parts if p.status != "active" and p.mission_id not in active and p.ended_at < limit]


def archived_path(path: str, records_dir: str, archive_dir: str) -> PurePath:
    """Where ``archive`` moves the record at ``path``: under ``archive_dir`` (relative to
    ``records_dir`` unless absolute) at the same place as under ``records_dir`` (its day's
    folder); a path outside ``records_dir`` keeps its folder's name."""
    p, root = PurePath(path), PurePath(records_dir)
    target = PurePath(archive_dir) if PurePath(archive_dir).is_absolute() else root / archive_dir
    try:
        rel = p.relative_to(root)
    except ValueError:
        rel = PurePath(p.parent.name) / p.name
    return target / rel


def due(last_run: float | None, now: float) -> bool:
    """Whether the service prunes at ``now``: never run yet, or a day since it last did."""
    return last_run is None or now - last_run >= PRUNE_EVERY_S
