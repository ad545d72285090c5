"""What the service's metrics say (``patrol serve --metrics``), computed from a snapshot: pure.

A ``Snapshot`` is what the adapter (``mission.operations.exporter``) reads off a running
service in one go: the site's status for a control room (``mission.sites.status.site_status``:
running missions, robots, open findings, next patrols), the stored missions by status, the
records folder's size and its disk, the service's counters and the timings it was fed
(``Tally``). ``families`` turns it into metric families (name, type, help, samples), the
catalogue ``METRICS`` says what each one is (docs/operations.md lists it for Grafana), and
nothing here knows of Prometheus' library or of sockets.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from datetime import datetime

PLAN_BUCKETS_S = (0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0)  # a plan takes 0.2 s (demo) to minutes (200 points)
ROUND_TRIP_BUCKETS_S = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)  # an order to its echo: a state period or two
MISSION_STATUSES = ("active", "finished", "incomplete", "cancelled")  # as mission.service.store keeps them (always listed, 0 when none)
SEVERITIES = ("alarm", "warn", "not-read")  # an open finding's status (mission.results.grading)
PLAN_KINDS = ("dispatch", "update")


@dataclass(frozen=True)
class Spread:
    """A histogram's value: ``counts[i]`` observations in (bounds[i-1], bounds[i]], the last one
    above every bound; ``total`` their sum."""

    bounds: tuple[float, ...]
    counts: tuple[int, ...]
    total: float = 0.0

    @property
    def n(self) -> int:
        return sum(self.counts)

    def cumulative(self) -> list[tuple[str, int]]:
        """Prometheus' buckets: (upper bound as text, observations at or below it), ``+Inf`` last."""
        out, running = [], 0
        for bound, k in zip((*self.bounds, float("inf")), self.counts):
            running += k
            out.append(("+Inf" if bound == float("inf") else repr(float(bound)), running))
        return out


class Tally:
    """Observations kept as bucket counts per label value (a fixed size whatever the number of
    missions); ``observe`` from any thread, ``spreads()`` a consistent copy."""

    def __init__(self, bounds: tuple[float, ...], labels=()):
        self.bounds = tuple(bounds)
        self._lock = threading.Lock()
        self._counts: dict[str, list[int]] = {}
        self._totals: dict[str, float] = {}
        for label in labels:
            self._slot(label)

    def _slot(self, label: str) -> list[int]:
        if label not in self._counts:
            self._counts[label], self._totals[label] = [0] * (len(self.bounds) + 1), 0.0
        return self._counts[label]

    def observe(self, label: str, value_s: float) -> None:
        value_s = max(0.0, float(value_s))
        i = next((k for k, b in enumerate(self.bounds) if value_s <= b), len(self.bounds))
        with self._lock:
            self._slot(label)[i] += 1
            self._totals[label] += value_s

    def spreads(self) -> dict[str, Spread]:
        with self._lock:
            return {label: Spread(self.bounds, tuple(c), self._totals[label]) for label, c in sorted(self._counts.items())}


@dataclass(frozen=True)
class Snapshot:
    """The service at one moment, as the metrics and the health rules read it. ``status``:
    the site's status document (``site_status``, with ``claim_conflict`` when there is one);
    ``missions``: stored missions per status; sizes in bytes (``disk_*`` None: no records
    folder); ``threads``: name -> alive, for the threads the service cannot do without;
    ``counts``: the service's counters (``MissionService.counts``); times in Unix seconds."""

    site: str
    version: str
    now: float
    started_at: float
    status: dict
    missions: dict = field(default_factory=dict)
    record_bytes: int = 0
    record_files: int = 0
    state_bytes: int = 0
    disk_free_bytes: int | None = None
    disk_size_bytes: int | None = None
    store_failing: str = ""  # why the state store's last write failed ("" when it did not)
    store_writable: bool = True
    threads: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    plan_seconds: dict = field(default_factory=dict)  # kind -> Spread
    round_trips: dict = field(default_factory=dict)  # robot -> Spread


@dataclass(frozen=True)
class Metric:
    """One entry of the catalogue: how Grafana finds it and what it means."""

    name: str
    kind: str  # gauge, counter, histogram
    labels: tuple[str, ...]
    help: str
    promql: str


METRICS = (
    Metric("patrol_service_info", "gauge", ("site", "version", "timezone"), "always 1: the site this service serves and its software version",
           "patrol_service_info"),
    Metric("patrol_service_start_time_seconds", "gauge", (), "when this service started (Unix time): a restart shows as a jump",
           "time() - patrol_service_start_time_seconds"),
    Metric("patrol_missions", "gauge", ("status",), "missions in the state store by status (active, finished, incomplete, cancelled)",
           "delta(patrol_missions{status=\"finished\"}[1d])"),
    Metric("patrol_missions_running", "gauge", (), "missions under way now", "max_over_time(patrol_missions_running[1h])"),
    Metric("patrol_findings_open", "gauge", ("severity",), "findings not yet answered by an operator, by severity (alarm, warn, not-read)",
           "patrol_findings_open{severity=\"alarm\"} > 0"),
    Metric("patrol_robots_alive", "gauge", (), "robots whose liveliness the service sees", "patrol_robots_alive < 2"),
    Metric("patrol_robots_lost", "gauge", (), "robots lost mid-mission (no liveliness and no state for the grace period)", "patrol_robots_lost > 0"),
    Metric("patrol_robot_alive", "gauge", ("robot",), "1 while the robot's liveliness is seen", "min_over_time(patrol_robot_alive[10m]) == 0"),
    Metric("patrol_robot_lost", "gauge", ("robot",), "1 while the robot counts as lost", "patrol_robot_lost == 1"),
    Metric("patrol_robot_battery_percent", "gauge", ("robot",), "the battery charge the robot last reported", "patrol_robot_battery_percent < 20"),
    Metric("patrol_link_round_trip_seconds", "histogram", ("robot",), "from an order (or update) sent to the first state of the robot "
           "that shows it: the robot link's round trip, with up to a state period on top",
           "histogram_quantile(0.95, sum by (le, robot) (rate(patrol_link_round_trip_seconds_bucket[1h])))"),
    Metric("patrol_plan_seconds", "histogram", ("kind",), "planning time of each plan dispatched: kind dispatch (a new patrol) or update "
           "(a re-plan of a running one)", "histogram_quantile(0.9, sum by (le, kind) (rate(patrol_plan_seconds_bucket[1d])))"),
    Metric("patrol_record_bytes", "gauge", (), "bytes of the MCAP records in the records folder", "predict_linear(patrol_record_bytes[7d], 90 * 86400)"),
    Metric("patrol_record_files", "gauge", (), "MCAP record files in the records folder", "patrol_record_files"),
    Metric("patrol_state_bytes", "gauge", (), "bytes of the state file (state.sqlite and its write-ahead log)", "deriv(patrol_state_bytes[7d])"),
    Metric("patrol_disk_free_bytes", "gauge", (), "free bytes on the records folder's disk",
           "patrol_disk_free_bytes / patrol_disk_size_bytes < 0.1"),
    Metric("patrol_disk_size_bytes", "gauge", (), "size of the records folder's disk", "patrol_disk_size_bytes"),
    Metric("patrol_schedule_next_run_timestamp_seconds", "gauge", (), "when the next patrol is due (daily or booked; absent when none is)",
           "patrol_schedule_next_run_timestamp_seconds - time()"),
    Metric("patrol_states_received_total", "counter", (), "robot states taken", "sum(rate(patrol_states_received_total[5m]))"),
    Metric("patrol_states_refused_total", "counter", (), "robot states refused (malformed, foreign, off the map, ...)",
           "increase(patrol_states_refused_total[1h]) > 0"),
    Metric("patrol_requests_total", "counter", (), "requests answered (missions, blockages, control, findings, schedule)",
           "increase(patrol_requests_total[1d])"),
    Metric("patrol_request_errors_total", "counter", (), "requests refused or failed", "increase(patrol_request_errors_total[1h]) > 0"),
    Metric("patrol_handling_failures_total", "counter", (), "messages whose handling failed (a bug: the service went on)",
           "increase(patrol_handling_failures_total[1d]) > 0"),
    Metric("patrol_healthy", "gauge", (), "1 when /healthz answers ok, 0 when it lists problems", "min_over_time(patrol_healthy[5m]) == 0"),
    Metric("patrol_health_problem", "gauge", ("check",), "1 per check that fails now: store, disk, robot, link, thread, claim",
           "patrol_health_problem == 1"),
)
CATALOGUE = {m.name: m for m in METRICS}


@dataclass(frozen=True)
class Family:
    """A metric's values now: ``samples`` (labels, value) for a gauge or a counter, (labels,
    Spread) for a histogram."""

    name: str
    kind: str
    help: str
    samples: tuple = ()


def _family(name: str, samples) -> Family:
    m = CATALOGUE[name]
    return Family(name, m.kind, m.help, tuple(samples))


def _counted(values, known) -> list[tuple[dict, float]]:
    """Counts per value, every ``known`` one listed (0 when none), others as they come."""
    counts = {k: 0 for k in known}
    for v in values:
        counts[v] = counts.get(v, 0) + 1
    return list(counts.items())


def families(snap: Snapshot, problems=()) -> list[Family]:
    """The metric families of ``snap`` (``problems``: ``mission.operations.health.problems`` of it)."""
    st = snap.status
    robots = st.get("robots", [])
    out = [
        _family("patrol_service_info", [({"site": snap.site, "version": snap.version, "timezone": st.get("timezone", "")}, 1)]),
        _family("patrol_service_start_time_seconds", [({}, snap.started_at)]),
        _family("patrol_missions", [({"status": s}, float(n)) for s, n in
                                    [*((s, snap.missions.get(s, 0)) for s in MISSION_STATUSES),
                                     *sorted((s, n) for s, n in snap.missions.items() if s not in MISSION_STATUSES)]]),
        _family("patrol_missions_running", [({}, len(st.get("missions", [])))]),
        _family("patrol_findings_open", [({"severity": s}, n) for s, n in _counted((a["status"] for a in st.get("alarms", [])), SEVERITIES)]),
        _family("patrol_robots_alive", [({}, sum(1 for r in robots if r["alive"]))]),
        _family("patrol_robots_lost", [({}, sum(1 for r in robots if r.get("lost")))]),
        _family("patrol_robot_alive", [({"robot": r["id"]}, int(r["alive"])) for r in robots]),
        _family("patrol_robot_lost", [({"robot": r["id"]}, int(bool(r.get("lost")))) for r in robots]),
        _family("patrol_robot_battery_percent", [({"robot": r["id"]}, r["battery"]) for r in robots if r.get("battery") is not None]),
        _family("patrol_link_round_trip_seconds", [({"robot": robot}, s) for robot, s in sorted(snap.round_trips.items())]),
        _family("patrol_plan_seconds", [({"kind": kind}, s) for kind, s in sorted(snap.plan_seconds.items())]),
        _family("patrol_record_bytes", [({}, snap.record_bytes)]),
        _family("patrol_record_files", [({}, snap.record_files)]),
        _family("patrol_state_bytes", [({}, snap.state_bytes)]),
    ]
    if snap.disk_free_bytes is not None:
        out += [_family("patrol_disk_free_bytes", [({}, snap.disk_free_bytes)]), _family("patrol_disk_size_bytes", [({}, snap.disk_size_bytes)])]
    due = next_run_at(st)
    if due is not None:
        out.append(_family("patrol_schedule_next_run_timestamp_seconds", [({}, due)]))
    c = snap.counts
    out += [
        _family("patrol_states_received_total", [({}, c.get("states", 0))]),
        _family("patrol_states_refused_total", [({}, c.get("bad_states", 0))]),
        _family("patrol_requests_total", [({}, c.get("requests", 0))]),
        _family("patrol_request_errors_total", [({}, c.get("errors", 0))]),
        _family("patrol_handling_failures_total", [({}, c.get("failures", 0))]),
        _family("patrol_healthy", [({}, 0 if problems else 1)]),
        _family("patrol_health_problem", [({"check": check}, int(any(p.check == check for p in problems)))
                                          for check in ("store", "disk", "robot", "link", "thread", "claim")]),
    ]
    return out


def next_run_at(status: dict) -> float | None:
    """When the first of the status' next patrols is due (Unix time), or None."""
    runs = status.get("next", [])
    return min(datetime.fromisoformat(r["at"]).timestamp() for r in runs) if runs else None
