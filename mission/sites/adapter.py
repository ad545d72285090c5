"""The wiring: a site service's liveliness tokens (``service_key``, and its claim on the site's
keys, ``claim_key``, which it watches for others), its two queryables for a control room, and the
control room's questions. What is said and decided is in ``mission.sites.status``."""

from __future__ import annotations

import json
import logging
import time
from datetime import datetime, timezone

from mission.sites.status import claim_conflict, claims_seen, fleet_view, history_doc, read_status, site_status, upcoming
from transport.keys import anywhere, claim_key, claims_pattern, fleet_key, history_key, parse_claim_key, service_key, split_namespace
from transport.zenoh import refusal, sample_is_put

ASK_S = 2.0  # how long the control room waits for the sites' answers
CLAIMS_S = 1.0  # how long a starting service asks for the claims on its keys before it dispatches anything
log = logging.getLogger("patrol.service")  # (the service's log: what a control room asks of the site)


class SiteEndpoint:
    """What a site's service (``mission.service.MissionService``) shows a control room; the
    queries are answered at once under the service's lock (they only read)."""

    def __init__(self, service):
        self.service = service
        site = service.site.config.site
        session = service.session
        self.started_at = service.clock()
        self.claimant = str(session.info.zid())
        self.claims: set = set()  # (site, claimant) of every service's claim this service sees, its own too
        self.tokens = [session.liveliness().declare_token(service_key(site)),
                       session.liveliness().declare_token(claim_key(site, self.claimant))]
        self.watch = session.liveliness().declare_subscriber(claims_pattern(), lambda s: self._claim(str(s.key_expr), sample_is_put(s)),
                                                             history=True)  # (first: a claim gone meanwhile is seen going)
        for reply in session.liveliness().get(claims_pattern(), timeout=CLAIMS_S):  # (known before anything is dispatched)
            if reply.ok is not None:
                self._claim(str(reply.ok.key_expr), True)
        self.queryables = [session.declare_queryable(fleet_key(site), lambda q: self._answer(q, fleet_key(site), self.status)),
                           session.declare_queryable(history_key(site), self._on_history)]

    def _claim(self, key: str, put: bool) -> None:
        """A service's claim came or went: the site is its own, or it is not (``core.trust.site_conflict``)."""
        parsed = parse_claim_key(key)
        if parsed is None or not parsed[1]:
            return
        svc = self.service
        with svc.lock:
            (self.claims.add if put else self.claims.discard)(parsed)
            why = claim_conflict(svc.site.config.site, self.claimant, self.claims)
            if why != svc.core.trust.site_doubt:
                svc.apply(svc.core.trust.site_conflict(why, svc.clock()))

    def status(self) -> dict:
        from mission.results.grading import finding_doc

        svc = self.service
        site = svc.site.config.site
        alarms = [finding_doc(f) for f in svc.state.findings(site, open_only=True)] if svc.state is not None else []
        with svc.lock:
            cal = getattr(svc, "calendar", None)  # (the daily patrols switched off, and the bookings: mission.service.calendar)
            doc = site_status(site, self.started_at, svc.core, alarms,
                              upcoming(svc.site, datetime.fromtimestamp(svc.clock(), tz=timezone.utc),
                                       off=cal.off() if cal else frozenset(), bookings=tuple(cal.bookings) if cal else ()))
        return doc | {"timezone": svc.site.zone_name, "claimant": self.claimant} | ({"claim_conflict": svc.core.trust.site_doubt} if svc.core.trust.site_doubt else {})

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
        for q in (*self.queryables, self.watch, *self.tokens):
            q.undeclare()


def _services(session, site: str = "*", timeout: float = ASK_S) -> dict:
    """Site -> {namespace: claimants} of the services whose liveliness this link sees."""
    keys = [split_namespace(str(reply.ok.key_expr)) for reply in session.liveliness().get(anywhere(claims_pattern(site)), timeout=timeout)
            if reply.ok is not None]
    return claims_seen(keys)


def _at(ns: str, key: str) -> str:
    """``key`` of a site under namespace ``ns``, as a process outside every namespace names it
    (each asked by its own key: a mesh's access control allows a site's link only its own)."""
    return f"{ns}/{key}" if ns else key


def ask_fleet(session, expect=(), timeout: float = ASK_S) -> dict:
    """Every site that answers on this link (``patrol fleet``): the services' liveliness, then
    each site's status, asked of all at once (every claimant's answer, none merged into another)
    and awaited together for ``timeout`` at most; ``expect``: site names that should be there."""
    from zenoh import ConsolidationMode

    t0 = time.monotonic()
    seen = _services(session, timeout=timeout)
    left = lambda: max(0.1, timeout - (time.monotonic() - t0))  # noqa: E731
    pending = [(site, ns, session.get(_at(ns, fleet_key(site)), timeout=left(), consolidation=ConsolidationMode.NONE))
               for site, by_ns in sorted(seen.items()) for ns in sorted(by_ns)]
    answers: dict = {}  # site -> [(namespace, doc or None, why)]
    for site, ns, handler in pending:
        for reply in handler:
            if reply.ok is not None:
                answers.setdefault(site, []).append((ns, *read_status(site, reply.ok.payload.to_bytes())))
    alive = {site: sorted(by_ns)[0] for site, by_ns in seen.items()}
    replies, malformed, conflicts = {}, {}, {}
    for site, by_ns in seen.items():
        claimants = sorted((ns, c) for ns, cs in by_ns.items() for c in cs)
        got = answers.get(site, [])
        if len(claimants) > 1:
            conflicts[site] = [_claimant(ns, c, got) for ns, c in claimants]
            continue
        for ns, doc, why in got:
            if doc is not None:
                replies[site] = (ns, doc)
            else:
                malformed.setdefault(site, (ns, why))
    return fleet_view(alive, replies, expect, malformed, conflicts)


def _claimant(ns: str, claimant: str, answers) -> dict:
    """One of the services answering for one site, and what its status said (``answers``:
    (namespace, doc or None, why) of every answer for the site)."""
    mine = [(doc, why) for n, doc, why in answers if n == ns and (doc or {}).get("claimant", "") == claimant]
    doc, why = mine[0] if mine else (None, "no answer")
    if doc is None:
        return {"namespace": ns, "claimant": claimant, "status": why if mine else "no answer"}
    return {"namespace": ns, "claimant": claimant, "status": "answered", "started_at": doc.get("started_at"),
            "robots": [r["id"] for r in doc["robots"]], "missions": [m["mission_id"] for m in doc["missions"]]}


def ask_history(session, site: str, timeout: float = 10.0, since: float | None = None) -> dict:
    """One site's history over the mesh (``patrol missions --site --connect``)."""
    from mission.errors import PlanningError

    where = {name: sorted(by_ns)[0] for name, by_ns in _services(session, site, min(timeout, ASK_S)).items()}
    if site not in where:
        raise PlanningError(f"no service of site {site!r} is alive on this link ({service_key(site)} under any namespace): "
                            "is its patrol serve running, and is the link to it up?")
    body = json.dumps({"since": since} if since is not None else {})
    for reply in session.get(_at(where[site], history_key(site)), payload=body, timeout=timeout):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
        raise PlanningError(f"site {site} refused: {refusal(reply)}")
    raise PlanningError(f"the service of site {site!r} did not answer on {history_key(site)} within {timeout:g} s")
