"""Daily patrols: which scheduled patrols run when, and dispatching them when their time comes.

A schedule entry runs at ``at`` (HH:MM, the site's local time) on each of its ``days``, with its
robots and points ("all", or ids; a point entry may also name a tag of the inspection points).
``Scheduler.tick(now)`` dispatches every run whose time has come since the last tick, once per
date: the clock is whatever the caller passes, so tests run a whole day in milliseconds. A
patrol due while its robots are still out on an earlier one is queued and starts when they are
back (``queued_starts`` for the day's plan; the service queues the same way).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import date, datetime, time, timedelta

from mission.config import DAYS, ScheduleEntry, Site


@dataclass(frozen=True)
class Run:
    """One scheduled patrol on one date: when, which entry, and the request it makes."""

    when: datetime
    entry: ScheduleEntry
    request: dict

    @property
    def key(self) -> str:
        return f"{self.entry.name}@{self.when:%Y-%m-%dT%H:%M}"


def resolve_points(site: Site, entry: ScheduleEntry):
    """'all', or the point ids an entry names (ids, or tags of points), in site order."""
    return site.point_ids(entry.points, f"schedule entry {entry.name!r}")


def runs_on(site: Site, day: date) -> list[Run]:
    """The patrols scheduled on ``day``, in time order."""
    weekday = DAYS[day.weekday()]
    out = []
    for entry in site.config.schedule:
        if weekday not in entry.days:
            continue
        hh, mm = (int(v) for v in entry.at.split(":"))
        robots = "all" if entry.robots == "all" else list(entry.robots)
        out.append(Run(datetime.combine(day, time(hh, mm)), entry, {"points": resolve_points(site, entry), "robots": robots}))
    return sorted(out, key=lambda r: (r.when, r.entry.name))


def queued_starts(runs: list[tuple[datetime, dict]]) -> list[datetime]:
    """When each patrol really starts: ``runs`` is (scheduled time, robot id -> mission
    seconds) in dispatch order; a patrol whose robots are still out on an earlier one waits
    until the last of them is back (a robot takes one order at a time)."""
    free: dict[str, datetime] = {}
    out = []
    for when, durations in runs:
        start = max([when, *(free[r] for r in durations if r in free)])
        for r, d in durations.items():
            free[r] = start + timedelta(seconds=d)
        out.append(start)
    return out


class Scheduler:
    """Dispatches scheduled runs: ``dispatch(run)`` for each run due since the previous tick."""

    def __init__(self, site: Site, dispatch: Callable[[Run], None], start: datetime):
        self.site, self.dispatch = site, dispatch
        self.last = start
        self.done: list[str] = []

    def tick(self, now: datetime) -> list[Run]:
        """Dispatch the runs with ``last < when <= now``; returns them."""
        due = []
        day = self.last.date()
        while day <= now.date():
            due += [r for r in runs_on(self.site, day) if self.last < r.when <= now and r.key not in self.done]
            day += timedelta(days=1)
        for run in due:
            self.done.append(run.key)
            self.dispatch(run)
        self.last = max(self.last, now)
        return due
