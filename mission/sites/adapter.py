"""The wiring: a site service's liveliness token and its two queryables for a control room,
and the control room's questions. What is said is built in ``mission.sites.status``."""

from __future__ import annotations

import json
import logging
import time
from datetime import datetime, timezone

from mission.sites.status import fleet_view, history_doc, read_status, site_status, upcoming
from transport.keys import anywhere, fleet_key, history_key, service_key, split_namespace

ASK_S = 2.0  # how long the control room waits for the sites' answers
log = logging.getLogger("patrol.service")  # (the service's log: what a control room asks of the site)


class SiteEndpoint:
    """What a site's service (``mission.service.MissionService``) shows a control room; the
    queries are answered at once under the service's lock (they only read)."""

    def __init__(self, service):
        self.service = service
        site = service.site.config.site
        session = service.session
        self.started_at = service.clock()
        self.token = session.liveliness().declare_token(service_key(site))
        self.queryables = [session.declare_queryable(fleet_key(site), lambda q: self._answer(q, fleet_key(site), self.status)),
                           session.declare_queryable(history_key(site), self._on_history)]

    def status(self) -> dict:
        from mission.service.alarms import finding_doc

        svc = self.service
        site = svc.site.config.site
        alarms = [finding_doc(f) for f in svc.state.findings(site, open_only=True)] if svc.state is not None else []
        with svc.lock:
            doc = site_status(site, self.started_at, svc.core, alarms,
                              upcoming(svc.site, datetime.fromtimestamp(svc.clock(), tz=timezone.utc)))
        return doc | {"timezone": svc.site.zone_name}

    def history(self, since: float | None = None) -> dict:
        svc = self.service
        site = svc.site.config.site
        if svc.state is None:
            return {"site": site, "missions": [], "findings": [], "note": "this service keeps no state (no --records)"}
        return history_doc(site, svc.state.missions(site=site), svc.state.findings(site), since) | {"timezone": svc.site.zone_name}

    def _on_history(self, query) -> None:
        def since():
            raw = query.payload.to_bytes() if query.payload is not None else b""
            req = json.loads(raw) if raw.strip() else {}
            value = req.get("since") if isinstance(req, dict) else None
            return self.history(float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None)

        self._answer(query, history_key(self.service.site.config.site), since)

    def _answer(self, query, key: str, build) -> None:
        try:
            query.reply(key, json.dumps(build()))
        except Exception as exc:  # (a reply that cannot be built is an error reply, never a dead callback)
            log.warning("site query on %s failed: %s: %s", query.key_expr, type(exc).__name__, exc)
            try:
                query.reply_err(json.dumps({"error": self.service.public(f"{type(exc).__name__}: {exc}")}))  # (no server path)
            except Exception:
                pass

    def close(self) -> None:
        for q in self.queryables:
            q.undeclare()
        self.token.undeclare()


def _services(session, site: str = "*", timeout: float = ASK_S) -> dict:
    """Site -> the namespace its service's liveliness token comes from, as this link sees them."""
    alive: dict = {}
    for reply in session.liveliness().get(anywhere(service_key(site)), timeout=timeout):
        if reply.ok is not None:
            ns, key = split_namespace(str(reply.ok.key_expr))
            alive[key.split("/")[1]] = ns
    return alive


def _at(ns: str, key: str) -> str:
    """``key`` of a site under namespace ``ns``, as a process outside every namespace names it
    (each asked by its own key: a mesh's access control allows a site's link only its own)."""
    return f"{ns}/{key}" if ns else key


def ask_fleet(session, expect=(), timeout: float = ASK_S) -> dict:
    """Every site that answers on this link (``patrol fleet``): the services' liveliness, then
    each site's status, asked of all at once and awaited together for ``timeout`` at most;
    ``expect``: site names that should be there."""
    t0 = time.monotonic()
    alive = _services(session, timeout=timeout)
    left = lambda: max(0.1, timeout - (time.monotonic() - t0))  # noqa: E731
    pending = {site: (ns, session.get(_at(ns, fleet_key(site)), timeout=left())) for site, ns in alive.items()}
    replies: dict = {}
    malformed: dict = {}
    for site, (ns, handler) in pending.items():
        for reply in handler:
            if reply.ok is None:
                continue
            doc, why = read_status(site, reply.ok.payload.to_bytes())
            if doc is not None:
                replies[site] = (ns, doc)
            else:
                malformed[site] = (ns, why)
    return fleet_view(alive, replies, expect, malformed)


def ask_history(session, site: str, timeout: float = 10.0, since: float | None = None) -> dict:
    """One site's history over the mesh (``patrol missions --site --connect``)."""
    from mission.errors import PlanningError

    where = _services(session, site, min(timeout, ASK_S))
    if site not in where:
        raise PlanningError(f"no service of site {site!r} is alive on this link ({service_key(site)} under any namespace): "
                            "is its patrol serve running, and is the link to it up?")
    body = json.dumps({"since": since} if since is not None else {})
    for reply in session.get(_at(where[site], history_key(site)), payload=body, timeout=timeout):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
        raise PlanningError(f"site {site} refused: {reply.err.payload.to_bytes().decode(errors='replace')[:300]}")
    raise PlanningError(f"the service of site {site!r} did not answer on {history_key(site)} within {timeout:g} s")
