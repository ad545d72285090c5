"""The site's schedule as the service keeps it: the daily patrols of the site file, each on or
switched off by an admin, and the patrols booked once for a time (an operator's "start at"),
kept in the state across restarts and dispatched by the service's own clock.

``parse_schedule_request`` and ``schedule_doc`` are pure; ``Calendar`` is the adapter: it
answers ``patrol/{site}/schedule``, keeps what changes in the state file and ticks the
``mission.site.schedule.Scheduler`` once a second in a thread of its own (``start``), which
also prunes the records once a day (``Recorder.prune_daily``, by the site's ``records``).

Requests (JSON; ``by`` names who asks, as on the other keys):
- ``{}``: the schedule as it stands (``schedule_doc``);
- ``{"book": {"at": "2026-12-24T15:30", "points": "all" | [ids or tags], "robots": "all" | [ids]}}``:
  a patrol at that time (the site's local time, or with an offset);
- ``{"unbook": "B3"}``: a booking removed before it starts;
- ``{"switch": "morning", "on": false}``: a daily patrol switched off (or on again).
Each change is answered with the schedule as it now stands, and ``said``: what was done.
"""

from __future__ import annotations

import json
import threading
from datetime import datetime, timezone

from mission.errors import ConfigError, RequestError
from mission.service.common import log, operator_of
from mission.site.schedule import Booking, Scheduler, blacked_out, booking_time
from mission.sites.status import upcoming
from transport.messages import decode_json

MAX_BOOKINGS = 50  # bookings waiting at once; more are refused
PENDING = "booked"
NEXT = 10  # patrols the schedule lists ahead


def parse_schedule_request(payload: bytes, site, now: datetime) -> dict:
    """One schedule request, checked against ``site`` at ``now`` (aware): {"list": True}, or
    {"book": Booking fields}, {"unbook": id}, {"switch": name, "on": bool}, each with "by".
    RequestError / ConfigError name the key that is wrong."""
    data = decode_json(payload, "schedule request") if payload else {}
    if not isinstance(data, dict):
        raise RequestError("schedule request: must be a JSON object")
    by = operator_of(payload, "schedule request") if payload else ""
    acts = [k for k in ("book", "unbook", "switch") if k in data]
    allowed = {"by", "timeout_s", *acts, *(("on",) if acts == ["switch"] else ())}
    if len(acts) > 1 or set(data) - allowed:
        raise RequestError(f"schedule request: unknown key(s) {sorted(set(data) - allowed)}" if len(acts) <= 1
                           else f"schedule request: one of book, unbook, switch at a time, got {acts}")
    if not acts:
        return {"list": True, "by": by}
    act = acts[0]
    if act == "book":
        book = data["book"]
        if not isinstance(book, dict) or set(book) - {"at", "points", "robots"}:
            raise RequestError("schedule request: book must be {\"at\": ..., \"points\": ..., \"robots\": ...}")
        try:
            when = booking_time(book.get("at"), site.zone, now)
        except ValueError as exc:
            raise RequestError(f"schedule request: book.at: {exc}") from None
        dark = blacked_out(site, when.date())
        if dark is not None:
            raise RequestError(f"schedule request: book.at: {when.date()} is in the site's blackout {dark}: no patrol at all that day")
        return {"book": {"when": when, "points": _points(site, book.get("points", "all")),
                         "robots": _robots(site, book.get("robots", "all"))}, "by": by}
    if act == "unbook":
        if not isinstance(data["unbook"], str) or not data["unbook"]:
            raise RequestError("schedule request: unbook must name a booking (B3)")
        return {"unbook": data["unbook"], "by": by}
    names = [e.name for e in site.config.schedule]
    if data["switch"] not in names:
        raise RequestError(f"schedule request: switch: {json.dumps(data['switch'])[:60]} is no daily patrol of the site "
                           f"(it has {', '.join(names) or 'none'})")
    if not isinstance(data.get("on"), bool):
        raise RequestError("schedule request: on must be true or false")
    return {"switch": data["switch"], "on": data["on"], "by": by}


def _points(site, value):
    if value != "all" and not (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
        raise RequestError("schedule request: book.points must be \"all\" or a list of ids or tags")
    try:
        return site.point_ids(value, "book.points")
    except ConfigError as exc:
        raise RequestError(f"schedule request: {str(exc).split(': ', 1)[-1]}") from None


def _robots(site, value):
    if value == "all":
        return "all"
    known = [r.id for r in site.config.robots]
    if not (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
        raise RequestError("schedule request: book.robots must be \"all\" or a list of robot ids")
    unknown = sorted(set(value) - set(known))
    if unknown:
        raise RequestError(f"schedule request: book.robots: unknown robot ids {unknown} (the site has {', '.join(known)})")
    return list(value)


def schedule_doc(site, now: datetime, switches: dict, bookings, runs) -> dict:
    """The schedule as an operator sees it: each daily patrol and whether it is on (who
    switched it, when), the bookings waiting, the next patrols in the site's local time and the
    last runs (``runs``: the state's schedule runs, newest last)."""
    off = frozenset(name for name, (on, _, _) in switches.items() if not on)

    def local(t: float) -> str:
        return datetime.fromtimestamp(t, tz=timezone.utc).astimezone(site.zone).isoformat(timespec="seconds")

    entries = []
    for e in site.config.schedule:
        on, by, at = switches.get(e.name, (True, "", None))
        entries.append({"name": e.name, "at": e.at, "days": list(e.days), "robots": e.robots if e.robots == "all" else list(e.robots),
                        "points": e.points if e.points == "all" else list(e.points), "on": on,
                        **({"switched_by": by, "switched_at": local(at)} if at is not None else {})})
    return {"site": site.config.site, "timezone": site.zone_name, "now": now.astimezone(site.zone).isoformat(timespec="seconds"),
            "entries": entries,
            "bookings": [{"id": b.id, "at": b.when.isoformat(timespec="minutes"), "by": b.by, "robots": b.request["robots"],
                          "points": b.request["points"]} for b in bookings],
            "next": upcoming(site, now, NEXT, off, bookings),
            "runs": [{**r, "at": local(r["at"])} for r in runs[-10:]]}


class Calendar:
    """The schedule of one service (``mission.service.MissionService``): see the module docstring."""

    def __init__(self, service):
        self.service = service
        svc, site = service, service.site.config.site
        self.lock = threading.Lock()
        self.switches: dict = svc.state.switches(site) if svc.state is not None else {}  # entry -> (on, by, at)
        self.bookings: list[Booking] = []
        self.numbered = 0
        now = self._now()
        for row in svc.state.bookings(site) if svc.state is not None else ():
            self.numbered = max(self.numbered, int(row["id"][1:]) if row["id"][1:].isdigit() else 0)
            if row["status"] != PENDING:
                continue
            b = Booking(row["id"], datetime.fromtimestamp(row["at"], tz=timezone.utc).astimezone(service.site.zone), row["request"], row["by"])
            if b.when <= now:  # (its time passed while the service was down, as a daily patrol's would)
                svc.state.booking_saved(site, b, "missed: the service was not running at its time")
                log.warning("booked patrol %s at %s missed: the service was not running then", b.id, b.when.isoformat(timespec="minutes"))
            else:
                self.bookings.append(b)
        for row in svc.state.schedule_runs(site) if svc.state is not None else ():
            if row["status"] == "queued":  # (the queue is not kept: said so, not lost without a word)
                self._ran(row["key"], "missed: the service was restarted while it waited for its robots")
                log.warning("scheduled patrol %s missed: the service was restarted while it waited for its robots", row["key"])
        self.scheduler = Scheduler(service.site, self._due, now)
        self.stopped = threading.Event()
        self.thread: threading.Thread | None = None

    def _now(self) -> datetime:
        return datetime.fromtimestamp(self.service.clock(), tz=timezone.utc)

    def off(self) -> frozenset:
        return frozenset(name for name, (on, _, _) in self.switches.items() if not on)

    # --- requests ---------------------------------------------------------------------------------
    def handle(self, payload: bytes, waited_s: float = 0.0) -> dict:
        svc, site = self.service, self.service.site.config.site
        req = parse_schedule_request(payload, svc.site, self._now())
        said = ""
        with self.lock:
            if "book" in req:
                if len(self.bookings) >= MAX_BOOKINGS:
                    raise RequestError(f"schedule request: {MAX_BOOKINGS} patrols are booked already; remove one first")
                self.numbered += 1
                b = Booking(f"B{self.numbered}", req["book"]["when"], {"points": req["book"]["points"], "robots": req["book"]["robots"]}, req["by"])
                self.bookings = sorted([*self.bookings, b], key=lambda x: (x.when, x.id))
                self._save(b, PENDING)
                said = f"{b.id}: a patrol booked for {b.when.isoformat(timespec='minutes')}"
            elif "unbook" in req:
                removed = f"removed by {req['by']}" if req["by"] else "removed"
                b = next((x for x in self.bookings if x.id == req["unbook"]), None)
                if b is not None:
                    self.bookings.remove(b)
                else:  # (due already, queued while its robots are out: taken off the queue)
                    queued = svc.patrols.take_back(lambda run: isinstance(run, Booking) and run.id == req["unbook"])
                    if not queued:
                        waiting = [x.id for x in self.bookings] + [x.id for x in svc.patrols.queued if isinstance(x, Booking)]
                        raise RequestError(f"schedule request: unbook: no booking {req['unbook']!r} waits "
                                           f"(waiting: {', '.join(waiting) or 'none'})")
                    b = queued[0]
                    self._ran(b.key, f"{removed} while it waited for its robots")
                self._save(b, removed)
                said = f"{b.id}: removed"
            elif "switch" in req:
                self.switches[req["switch"]] = (req["on"], req["by"], svc.clock())
                if svc.state is not None:
                    svc.state.switch_saved(site, req["switch"], req["on"], req["by"], svc.clock())
                said = f"{req['switch']}: switched {'on' if req['on'] else 'off'}"
                if not req["on"]:  # (a run of it already due and queued while its robots are out does not run either)
                    for run in svc.patrols.take_back(lambda run: not isinstance(run, Booking) and run.entry.name == req["switch"]):
                        self._ran(run.key, "switched off while it waited for its robots")
                        said += f"; {run.key}, queued for its robots, taken back"
        if said:
            log.info("schedule: %s%s", said, f" (by {req['by']})" if req["by"] else "")
        return self.doc() | ({"said": said} if said else {})

    def doc(self) -> dict:
        svc = self.service
        runs = svc.state.schedule_runs(svc.site.config.site) if svc.state is not None else []
        with svc.lock:  # (a booking due and queued while its robots are out is listed too: it can still be removed)
            queued = [r for r in svc.patrols.queued if isinstance(r, Booking)]
        with self.lock:
            return schedule_doc(svc.site, self._now(), dict(self.switches), list(self.bookings) + queued, runs)

    def _save(self, b: Booking, status: str) -> None:
        if self.service.state is not None:
            self.service.state.booking_saved(self.service.site.config.site, b, status)

    def _ran(self, key: str, status: str) -> None:
        """A run's (or a due booking's) row in the schedule's runs, as it stands now."""
        if self.service.state is not None:
            self.service.state.schedule_run(self.service.site.config.site, key, status, self.service.clock())

    # --- the clock ----------------------------------------------------------------------------------
    def tick(self, now: datetime | None = None) -> list:
        """Dispatch what is due at ``now`` (default the service's clock): the daily patrols
        switched on and the bookings; returns them."""
        with self.lock:
            off, bookings = self.off(), tuple(self.bookings)
        return self.scheduler.tick(now or self._now(), off, bookings)

    def _due(self, run) -> None:
        if isinstance(run, Booking):
            with self.lock:
                if run not in self.bookings:  # (removed meanwhile)
                    return
                self.bookings.remove(run)
                self._save(run, "due: dispatched, or queued while its robots are out (see the runs)")
        self.service.patrols.run(run)

    def start(self, on_failure) -> None:
        """Tick once a second in a thread until ``close``; ``on_failure(exc)`` if a tick fails."""
        def run() -> None:
            try:
                while not self.stopped.wait(1.0):
                    self.tick()
                    recorder, settings, now = self.service.recorder, self.service.site.config.records, self.service.clock()
                    if recorder.prune_due(settings, now):
                        with self.service.lock:  # (the records being written, seen under the lock; the pruning itself is not held under it)
                            active = frozenset(recorder.logs)
                        recorder.prune_daily(settings, now, active)
            except Exception as exc:
                on_failure(exc)

        self.thread = threading.Thread(target=run, name="schedule", daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stopped.set()
