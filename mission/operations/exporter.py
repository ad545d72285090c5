"""The metrics and health endpoint of ``patrol serve --metrics HOST:PORT``: the thin adapter.

``Watch`` reads a running ``mission.service.MissionService`` into a ``metrics.Snapshot`` (the
site's status as a control room gets it, the stored missions, the records folder and its disk,
the service's counters and the timings it is fed through ``MissionService.observers``);
``PatrolCollector`` hands ``metrics.families`` of a fresh snapshot to ``prometheus_client`` at
each scrape; ``serve_metrics`` serves ``/metrics`` (Prometheus' text format) and ``/healthz``
(``health.verdict``: 200 "ok" or 503 with the problems) on one port, 127.0.0.1 unless told.
"""

from __future__ import annotations

import os
import shutil
import socket
import threading
from dataclasses import dataclass
from pathlib import Path
from socketserver import ThreadingMixIn
from wsgiref.simple_server import WSGIRequestHandler, WSGIServer, make_server

from mission.operations.metrics import PLAN_BUCKETS_S, PLAN_KINDS, ROUND_TRIP_BUCKETS_S, Snapshot, Tally, families
from mission.operations.health import problems, stalled, verdict

QUEUES = ("missions", "blockages", "control", "alarms", "schedule")  # MissionService.queues, in their order
LOCK_WAIT_S = 10.0  # the watchdog's patience with the service's lock (a plan is made outside it)


class Watch:
    """What the endpoint and the watchdog read off ``service``; registered with it to be told
    of each plan dispatched and each order acknowledged."""

    def __init__(self, service, version: str = ""):
        self.service, self.version = service, version
        self.plans = Tally(PLAN_BUCKETS_S, PLAN_KINDS)
        self.round_trips = Tally(ROUND_TRIP_BUCKETS_S, [r.id for r in service.site.config.robots])
        service.observers.append(self)

    # --- told by the service ---------------------------------------------------------------------
    def planned(self, plan, update: bool) -> None:
        self.plans.observe("update" if update else "dispatch", sum(v for _k, v in plan.stages_s.items()))

    def acked(self, robot: str, seconds: float) -> None:
        self.round_trips.observe(robot, seconds)

    # --- read off it -----------------------------------------------------------------------------
    def threads(self) -> dict:
        svc = self.service
        out = {f"request worker ({name})": q.worker.is_alive() for name, q in zip(QUEUES, svc.queues)}
        if svc.calendar.thread is not None:  # (started by patrol serve: the daily patrols and the bookings)
            out["scheduler"] = svc.calendar.thread.is_alive()
        return out

    def snapshot(self) -> Snapshot:
        svc = self.service
        status = svc.endpoint.status()
        state, records = svc.state, svc.recorder.records_dir
        missions = state.mission_counts(svc.site.config.site) if state is not None else {}
        record_bytes, record_files = folder_size(records) if records is not None else (0, 0)
        disk = shutil.disk_usage(records) if records is not None and Path(records).is_dir() else None
        return Snapshot(
            site=svc.site.config.site, version=self.version, now=svc.clock(), started_at=svc.endpoint.started_at, status=status,
            missions=missions, record_bytes=record_bytes, record_files=record_files,
            state_bytes=state_size(state.path) if state is not None else 0,
            disk_free_bytes=disk.free if disk else None, disk_size_bytes=disk.total if disk else None,
            store_failing=state.failing if state is not None else "", store_writable=writable(state.path) if state is not None else True,
            threads=self.threads(), counts=dict(svc.counts), plan_seconds=self.plans.spreads(), round_trips=self.round_trips.spreads())

    def health(self) -> tuple[int, str]:
        return verdict(problems(self.snapshot()))

    def alive(self) -> str:
        """The watchdog's check: "" when the service is alive (``health.stalled``)."""
        lock = self.service.lock
        free = lock.acquire(timeout=LOCK_WAIT_S)
        if free:
            lock.release()
        return stalled(self.threads(), free, LOCK_WAIT_S)


def folder_size(folder) -> tuple[int, int]:
    """(bytes, files) of the MCAP records under ``folder``."""
    total = n = 0
    for root, _dirs, files in os.walk(folder):
        for name in files:
            if name.endswith(".mcap"):
                try:
                    total += os.stat(os.path.join(root, name)).st_size
                    n += 1
                except OSError:  # (moved away by retention meanwhile)
                    pass
    return total, n


def state_size(path: Path) -> int:
    """The state file's bytes with its write-ahead log."""
    return sum(p.stat().st_size for p in (path, path.with_name(path.name + "-wal")) if p.exists())


def writable(path: Path) -> bool:
    return os.access(path.parent, os.W_OK) and (not path.exists() or os.access(path, os.W_OK))


class PatrolCollector:
    """A ``prometheus_client`` collector: ``metrics.families`` of a fresh snapshot at each scrape."""

    def __init__(self, watch: Watch):
        self.watch = watch

    def describe(self):
        return []  # (the families depend on the snapshot: nothing is collected at registration)

    def collect(self):
        from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily

        snap = self.watch.snapshot()
        for fam in families(snap, problems(snap)):
            labels = sorted({k for lab, _v in fam.samples for k in lab})
            if fam.kind == "histogram":
                out = HistogramMetricFamily(fam.name, fam.help, labels=labels)
                for lab, spread in fam.samples:
                    out.add_metric([lab[k] for k in labels], spread.cumulative(), spread.total)
            else:
                out = (CounterMetricFamily if fam.kind == "counter" else GaugeMetricFamily)(fam.name, fam.help, labels=labels)
                for lab, value in fam.samples:
                    out.add_metric([str(lab[k]) for k in labels], value)
            yield out


def parse_address(text: str, flag: str = "--metrics") -> tuple[str, int]:
    """(host, port) of ``HOST:PORT`` (or ``PORT`` alone: 127.0.0.1); UsageError for one malformed."""
    from mission.errors import UsageError

    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UsageError(f"{flag} must be HOST:PORT, e.g. 127.0.0.1:9101 (or PORT alone, on 127.0.0.1), got {text!r}")
    return host, int(port)


class _Server(ThreadingMixIn, WSGIServer):
    daemon_threads = True


class _Server6(_Server):
    address_family = socket.AF_INET6


class _Quiet(WSGIRequestHandler):
    def log_message(self, *_args) -> None:  # (a scrape every 15 s is no news for the journal)
        pass


@dataclass
class Served:
    """The endpoint being served: its address, and how to stop it."""

    url: str
    server: _Server
    thread: threading.Thread

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(timeout=5.0)


def app_of(watch: Watch, registry):
    """The WSGI application: ``/metrics``, ``/healthz``, and a line saying so elsewhere."""
    from prometheus_client import make_wsgi_app

    metrics = make_wsgi_app(registry)

    def app(environ, start_response):
        path = environ.get("PATH_INFO", "/")
        if path == "/metrics":
            return metrics(environ, start_response)
        if path == "/healthz":
            code, text = watch.health()
            start_response(f"{code} {'OK' if code == 200 else 'Service Unavailable'}", [("Content-Type", "text/plain; charset=utf-8")])
            return [text.encode("utf-8")]
        start_response("404 Not Found", [("Content-Type", "text/plain; charset=utf-8")])
        return [b"patrol serve: /metrics (Prometheus) and /healthz\n"]

    return app


def serve_metrics(watch: Watch, host: str = "127.0.0.1", port: int = 0) -> Served:
    """Serve ``watch`` on ``host:port`` (0: a free port) in a thread of its own; with the
    process' own figures (memory, CPU, file descriptors) beside the service's."""
    from prometheus_client import CollectorRegistry, PlatformCollector, ProcessCollector

    registry = CollectorRegistry(auto_describe=False)
    ProcessCollector(registry=registry)
    PlatformCollector(registry=registry)
    registry.register(PatrolCollector(watch))
    server = make_server(host, port, app_of(watch, registry), server_class=_Server6 if ":" in host else _Server, handler_class=_Quiet)
    thread = threading.Thread(target=server.serve_forever, name="metrics", daemon=True)
    thread.start()
    shown = f"[{host}]" if ":" in host else host
    return Served(f"http://{shown}:{server.server_port}", server, thread)
