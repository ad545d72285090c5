"""The service's side of the console: the queryable ``patrol/{site}/console``, answered by a
worker off Zenoh's threads (a report takes seconds to build). A request is JSON
``{"what": ...}``:

- ``site``: the site as drawn (``answers.site_doc``); ``map``: the map picture, PNG bytes;
- ``live``: what moves (``answers.live_doc``), and ``routes``: the running missions' routes
  (``answers.routes_doc``), asked when ``live``'s ``routes_key`` changed; ``findings``: every finding, newest first;
- ``missions``: the missions' history (as ``patrol missions --json``);
- ``point`` with ``id``: the point's readings, one per patrol, and its limits;
- ``report`` with ``mission`` and ``file`` (report.html, report.pdf, results.csv, map.png,
  trends.png): the file's bytes, the report built once per state of the mission;
- ``record`` with ``mission`` (and ``part``, from 1): the record's bytes; ``audit`` with
  ``mission``: the verdict of ``patrol audit`` on its first part.

A request it cannot answer gets ``reply_err`` ``{"error"}`` naming what is wrong."""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from mission.console import answers
from mission.errors import RequestError, StateError
from mission.views.report import REPORT_FILES
from transport.keys import console_key
from transport.messages import decode_json

log = logging.getLogger("patrol.service")
REPORTS_KEPT = 8  # the built reports kept (their folders on disk), the ones asked last; one asked again after is built again
AUDITS_KEPT = 64  # the audit verdicts kept, likewise (a service runs for months: neither grows with its missions)


class ConsoleEndpoint:
    """Beside a ``MissionService``: what its consoles ask (see the module docstring)."""

    def __init__(self, service):
        self.service = service
        self.drawn: tuple | None = None  # (the map picture, the site as drawn): made when a console first asks (0.6 s on a 5 cm map)
        self.drawing = threading.Lock()
        self.reports_dir = Path(tempfile.mkdtemp(prefix="patrol-console-"))
        self.built: OrderedDict = OrderedDict()  # mission id -> the updated_at its report was built at, the last asked last
        self.audits: OrderedDict = OrderedDict()  # mission id -> (updated_at, verdict), likewise
        self.keeping = threading.Lock()  # (over ``audits``, asked from the pool's two threads)
        self.grades: tuple = ((), {})  # (the readings' mark they were built at, point -> its last grade)
        self.building = threading.Lock()
        self.pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="console")
        self.queryable = service.session.declare_queryable(console_key(service.site.config.site), self._on_query)

    def _on_query(self, query) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        try:
            self.pool.submit(self._answer, query, raw)
        except RuntimeError:  # (closing)
            query.drop()

    def _answer(self, query, raw: bytes) -> None:
        try:
            body = self.answer(raw)
            query.reply(query.key_expr, body if isinstance(body, bytes) else json.dumps(body))
        except Exception as exc:
            if not isinstance(exc, (RequestError, StateError)):
                log.exception("console request failed")
            try:
                query.reply_err(json.dumps({"error": self.service.public(str(exc))}))
            except Exception:
                pass
        finally:
            query.drop()

    def answer(self, raw: bytes):
        """The reply to one request: a document, or bytes (a picture, a file)."""
        req = decode_json(raw, "console request") if raw else {}
        what = req.get("what") if isinstance(req, dict) else None
        svc = self.service
        if what in ("site", "map"):
            return self._drawn()[what == "site"]
        if what == "live":
            grades = self._grades()
            with svc.lock:
                return answers.live_doc(svc.core, svc.blockages.listing(), grades)
        if what == "routes":
            with svc.lock:
                return answers.routes_doc(svc.core)
        if what == "findings":
            return answers.findings_doc(self._state().findings(svc.site.config.site))
        if what == "missions":
            return {"missions": [m.to_dict() for m in self._state().missions(site=svc.site.config.site)]}
        if what == "point":
            return self._point(req.get("id"))
        if what in ("report", "record", "audit"):
            return self._mission_file(what, req)
        raise RequestError(f"console request: what must be site, map, live, routes, findings, missions, point, report, record or audit, got {what!r}")

    def _drawn(self) -> tuple:
        """(the map picture, the site as drawn), made once."""
        from mission.console.picture import map_picture

        with self.drawing:
            if self.drawn is None:
                picture, where = map_picture(self.service.site.grid)
                self.drawn = (picture, answers.site_doc(self.service.site, where))
            return self.drawn

    def _state(self):
        if self.service.state is None:
            raise StateError("this service keeps no state (no --records): no findings, missions or readings")
        return self.service.state

    def _grades(self) -> dict:
        """Point -> its last grade, built again only once a reading was kept since (a page asks
        every second; the readings of months are many)."""
        from mission.results import summary

        state = self.service.state
        if state is None:
            return {}
        site = self.service.site.config.site
        mark = state.readings_mark(site)
        if self.grades[0] != mark:
            self.grades = (mark, {p["id"]: p["status"] for p in summary.latest(state.readings(site=site), state.findings(site))["points"]})
        return self.grades[1]

    def _point(self, point):
        from mission.results import summary

        site = self.service.site
        if not isinstance(point, str) or point not in {p.id for p in site.config.inspection}:
            raise RequestError(f"console request: no point {str(point)[:80]!r} on site {site.config.site}")
        state = self._state()
        doc = summary.history(state.readings(site=site.config.site), state.findings(site.config.site), point)
        return doc | {"point": next(p for p in self._drawn()[1]["points"] if p["id"] == point)}

    def _mission(self, mission_id):
        rows = self._state().missions(site=self.service.site.config.site)
        m = next((m for m in rows if m.id == mission_id), None)
        if m is None:
            raise RequestError(f"console request: no mission {str(mission_id)[:80]!r}")
        return m

    def _mission_file(self, what: str, req: dict):
        m = self._mission(req.get("mission"))
        if what == "record":
            part = req.get("part", 1)
            if not isinstance(part, int) or isinstance(part, bool) or not 1 <= part <= len(m.records):
                raise RequestError(f"console request: mission {m.id} has {len(m.records)} record part(s), no part {part!r}")
            return Path(m.records[part - 1]).read_bytes()
        if what == "audit":
            return self._audit(m)
        name = req.get("file")
        if name not in REPORT_FILES:
            raise RequestError(f"console request: file must be one of {', '.join(REPORT_FILES)}")
        out = self.reports_dir / m.id
        with self.building:
            if self.built.get(m.id) != m.updated_at:
                from mission.views.report import write_report

                write_report(self.service.recorder.records_dir, m.id, out)
                self.built[m.id] = m.updated_at
            self.built.move_to_end(m.id)
            while len(self.built) > REPORTS_KEPT:
                shutil.rmtree(self.reports_dir / self.built.popitem(last=False)[0], ignore_errors=True)
            path = out / name
            if not path.is_file():
                raise RequestError(f"console request: the report of {m.id} has no {name}")
            return path.read_bytes()

    def _audit(self, m) -> dict:
        with self.keeping:
            cached = self.audits.get(m.id)
            if cached is not None and cached[0] == m.updated_at:
                self.audits.move_to_end(m.id)
                return cached[1]
        if not m.records:
            raise RequestError(f"console request: mission {m.id} has no record")
        from mission.audit.check import audit

        report = audit(m.records[0])
        verdict = {"mission_id": m.id, "ok": report.ok, "parts": len(m.records),
                   "checks": [{"name": n, "passed": p, "detail": d, "skipped": n in report.skipped} for n, p, d in report.checks],
                   "operators": list(getattr(report, "operators", ()))}
        with self.keeping:
            self.audits[m.id] = (m.updated_at, verdict)
            self.audits.move_to_end(m.id)
            while len(self.audits) > AUDITS_KEPT:
                self.audits.popitem(last=False)
        return verdict

    def close(self) -> None:
        try:
            self.queryable.undeclare()
        except Exception:
            pass
        self.pool.shutdown(wait=False, cancel_futures=True)
        shutil.rmtree(self.reports_dir, ignore_errors=True)
