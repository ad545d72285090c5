"""Daily patrols: which scheduled patrols run when, and dispatching them when their time comes.

A schedule entry runs at ``at`` (HH:MM, the site's local wall-clock time in its ``timezone``,
or the host's) on each of its ``days`` but its ``except`` dates and the site's ``blackout``
dates, with its robots and points ("all", or ids; a point entry may also name a tag of the
inspection points). Across DST changes: a time that does not exist on the spring-forward day
runs at the first minute after the gap; a time that occurs twice on the fall-back day runs
once, at the first.
An entry an admin has switched off (``off``) does not run until it is switched on again; a
``Booking`` is a patrol asked for once, at a time of its own (the operator's "start at").
``Scheduler.tick(now)`` dispatches every run whose time has come since the last tick, once per
date: the clock is whatever the caller passes, so tests run a whole day in milliseconds. A
patrol due while its robots are still out on an earlier one is queued and starts when they are
back (``queued_starts`` for the day's plan; the service queues the same way).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import date, datetime, time, timedelta, timezone

from mission.site.models import DAYS, ScheduleEntry, Site


@dataclass(frozen=True)
class Run:
    """One scheduled patrol on one date: when, which entry, and the request it makes."""

    when: datetime
    entry: ScheduleEntry
    request: dict

    @property
    def key(self) -> str:
        return f"{self.entry.name}@{self.when:%Y-%m-%dT%H:%M}"


@dataclass(frozen=True)
class Booking:
    """A patrol asked for once, at ``when`` (aware): its id, the request (points and robots:
    'all' or ids) and who booked it ("" when no one is named)."""

    id: str
    when: datetime
    request: dict
    by: str = ""

    @property
    def key(self) -> str:
        return f"{self.id}@{self.when:%Y-%m-%dT%H:%M:%S}"


def booking_time(text, zone, now: datetime) -> datetime:
    """When a booking asks to start: ISO 8601 text, with an offset or in the site's local time
    (``zone``), after ``now`` (aware) and at most BOOK_AHEAD_DAYS ahead. ValueError says why not."""
    if not isinstance(text, str) or len(text) > 40:
        raise ValueError("must be a date and time like 2026-12-24T15:30 (the site's local time) or with an offset")
    try:
        when = datetime.fromisoformat(text.strip())
    except ValueError:
        raise ValueError(f"{text!r} is not a date and time like 2026-12-24T15:30 (the site's local time)") from None
    if when.tzinfo is None:
        when = local_time(when.date(), when.time(), zone)
    if _utc(when) <= _utc(now):
        raise ValueError(f"{when.astimezone(zone).isoformat(timespec='minutes')} has passed (it is {now.astimezone(zone):%Y-%m-%d %H:%M:%S} at the site)")
    if _utc(when) > _utc(now) + timedelta(days=BOOK_AHEAD_DAYS):
        raise ValueError(f"at most {BOOK_AHEAD_DAYS} days ahead")
    return when.astimezone(zone)


BOOK_AHEAD_DAYS = 60


def resolve_points(site: Site, entry: ScheduleEntry):
    """'all', or the point ids an entry names (ids, or tags of points), in site order."""
    return site.point_ids(entry.points, f"schedule entry {entry.name!r}")


def local_time(day: date, at: time, zone) -> datetime:
    """``at`` on ``day`` in ``zone``, as an aware datetime: in a spring-forward gap the first
    minute after it, on a fall-back day the first of the two (fold 0)."""
    naive = datetime.combine(day, at)
    for minutes in range(0, 24 * 60):
        wall = naive + timedelta(minutes=minutes)
        when = wall.replace(tzinfo=zone, fold=0)
        if when.astimezone(timezone.utc).astimezone(zone).replace(tzinfo=None) == wall:  # it exists
            return when
    raise ValueError(f"{naive} does not exist in {zone}")


def blacked_out(site: Site, day: date):
    """The site's blackout range that covers ``day``, or None."""
    return next((b for b in site.config.blackout if b.covers(day)), None)


def runs_on(site: Site, day: date, off=frozenset()) -> list[Run]:
    """The patrols scheduled on ``day`` (a local date of the site), in time order; ``off``: the
    names of the entries switched off."""
    if blacked_out(site, day) is not None:
        return []
    weekday = DAYS[day.weekday()]
    out = []
    for entry in site.config.schedule:
        if weekday not in entry.days or day in entry.except_ or entry.name in off:
            continue
        hh, mm = (int(v) for v in entry.at.split(":"))
        robots = "all" if entry.robots == "all" else list(entry.robots)
        out.append(Run(local_time(day, time(hh, mm), site.zone), entry, {"points": resolve_points(site, entry), "robots": robots}))
    return sorted(out, key=lambda r: (r.when, r.entry.name))


def why_none(site: Site, day: date) -> str:
    """Why a day has no patrol: a blackout, the entries' except dates, or no entry that day."""
    b = blacked_out(site, day)
    if b is not None:
        return f"blackout {b}"
    weekday = DAYS[day.weekday()]
    skipped = [e.name for e in site.config.schedule if weekday in e.days and day in e.except_]
    if skipped:
        return f"{', '.join(skipped)}: except {day}"
    if not site.config.schedule:
        return "the site has no schedule"
    return f"no patrol is scheduled on {day:%A}s"


def queued_starts(runs: list[tuple[datetime, dict]]) -> list[datetime]:
    """When each patrol really starts: ``runs`` is (scheduled time, robot id -> mission
    seconds) in dispatch order; a patrol whose robots are still out on an earlier one waits
    until the last of them is back (a robot takes one order at a time)."""
    free: dict[str, datetime] = {}  # (in UTC: a zone's own arithmetic and comparisons are wall-clock)
    out = []
    for when, durations in runs:
        start = max([_utc(when), *(free[r] for r in durations if r in free)])
        for r, d in durations.items():
            free[r] = start + timedelta(seconds=d)
        out.append(start.astimezone(when.tzinfo) if when.tzinfo is not None else start.replace(tzinfo=None))
    return out


def _utc(t: datetime) -> datetime:
    return t.astimezone(timezone.utc) if t.tzinfo is not None else t.replace(tzinfo=timezone.utc)


class Scheduler:
    """Dispatches scheduled runs and bookings: ``dispatch(run)`` for each one due since the
    previous tick."""

    def __init__(self, site: Site, dispatch: Callable[[Run], None], start: datetime):
        self.site, self.dispatch = site, dispatch
        self.last = self._local(start)
        self.done: list[str] = []

    def _local(self, t: datetime) -> datetime:
        """``t`` in the site's zone (a naive time is read as the site's wall clock)."""
        return t.replace(tzinfo=self.site.zone) if t.tzinfo is None else t.astimezone(self.site.zone)

    def tick(self, now: datetime, off=frozenset(), bookings=()) -> list:
        """Dispatch the runs with ``last < when <= now`` (those of entries not ``off``) and the
        ``bookings`` with ``when <= now``, in time order; returns them. A booking has no lower
        bound: one booked for a time a tick had already passed when it came (booked within that
        second: the tick read the bookings before it) is due at the next tick, not skipped; the
        caller keeps only bookings still waiting."""
        now = self._local(now)
        due = [b for b in bookings if _utc(b.when) <= _utc(now) and b.key not in self.done]
        day = self.last.date()
        while day <= now.date():
            due += [r for r in runs_on(self.site, day, off) if _utc(self.last) < _utc(r.when) <= _utc(now) and r.key not in self.done]
            day += timedelta(days=1)
        due.sort(key=lambda r: (_utc(r.when), r.key))
        for run in due:
            self.done.append(run.key)
            self.dispatch(run)
        self.last = max(self.last, now, key=_utc)
        return due
