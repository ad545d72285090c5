"""The console's side of Zenoh: the robots' states and positions (``visualization``) as they
come (on the same VDA 5050 keys the service reads), the sites the link answers for, and the questions and requests to a site's
service (its ``console``, ``missions``, ``blockages``, ``control``, ``alarms`` and ``schedule`` queryables).
A site's "what moves" is asked once a second while a page follows it, shared by every page."""

from __future__ import annotations

import json
import threading
import time

from mission.errors import RequestError
from transport.errors import TransportError
from transport.keys import (PREFIX, alarms_key, anywhere, blockages_key, console_key, control_key, fleet_key, missions_key,
                            parse_robot_key, schedule_key, split_namespace)
from transport.messages import State, Visualization, decode
from transport.zenoh import refusal

LIVE_EVERY_S = 1.0  # what moves, asked of a followed site's service this often
FOLLOW_S = 10.0  # a site no page has asked of for this long is no longer followed
SITES_EVERY_S = 3.0  # the control room's list of sites, asked at most this often
QUERIES = {"missions": missions_key, "blockages": blockages_key, "control": control_key, "alarms": alarms_key, "schedule": schedule_key}


class ConsoleLink:
    """``site``: the one site of a console at a site; None in a control room (every site the mesh
    answers for, each under its namespace)."""

    def __init__(self, session, site: str | None, timeout: float = 30.0):
        self.session, self.site, self.timeout = session, site, timeout
        self.lock = threading.Lock()
        self.positions: dict = {}  # (namespace, robot) -> {"x", "y", "theta", "at", "driving", "paused", "header": "state/12" or "visualization/40"}
        self.version = 0  # counts every position taken
        self.live: dict = {}  # site -> (its "what moves" doc, when asked)
        self.routes: dict = {}  # site -> (its routes doc, when asked): asked again only when the live doc's routes_key changed
        self.followed: dict = {}  # site -> when a page last asked for it
        self.heard: dict = {}  # site -> the Unix time it last answered
        self.namespaces: dict = {} if site is None else {site: ""}
        self._sites: tuple = (0.0, [])
        key, vis = f"{PREFIX}/*/*/state", f"{PREFIX}/*/*/visualization"  # (states on events, positions between them)
        self.subscriber = session.declare_subscriber(key if site is not None else anywhere(key), self._on_state)
        self.visualizations = session.declare_subscriber(vis if site is not None else anywhere(vis), self._on_state)
        self.closed = threading.Event()
        self.worker = threading.Thread(target=self._follow, name="console-live", daemon=True)
        self.worker.start()

    # --- robots' states ------------------------------------------------------------------------
    def _on_state(self, sample) -> None:
        ns, key = split_namespace(str(sample.key_expr)) if self.site is None else ("", str(sample.key_expr))
        parsed = parse_robot_key(key)
        if parsed is None:
            return
        model = State if parsed[2] == "state" else Visualization
        try:
            st = decode(model, sample.payload.to_bytes())
        except TransportError:
            return  # (what the service refuses, the console does not draw)
        pos = st.agvPosition
        if pos is None or st.serialNumber != parsed[1]:
            return
        with self.lock:
            was = self.positions.get((ns, parsed[1]), {})  # (a position alone: driving and paused as its last state said)
            flags = {"driving": bool(st.driving), "paused": bool(st.paused)} if model is State else {k: was.get(k, False) for k in ("driving", "paused")}
            self.positions[(ns, parsed[1])] = {"x": round(pos.x, 3), "y": round(pos.y, 3), "theta": round(pos.theta, 3), "at": time.time(),
                                               "header": f"{parsed[2]}/{st.headerId}", **flags}  # (the message it came from)
            self.version += 1

    def robots_at(self, site: str) -> dict:
        """robot -> its last reported position, of the robots under ``site``'s namespace."""
        ns = self.namespace(site)
        with self.lock:
            return {r: p for (n, r), p in self.positions.items() if n == ns}

    # --- sites -----------------------------------------------------------------------------------
    def namespace(self, site: str) -> str:
        if site not in self.namespaces:
            self.sites()
        if site not in self.namespaces:
            raise RequestError(f"no site {site[:80]!r} answers on this link")
        return self.namespaces[site]

    def _key(self, site: str, key: str) -> str:
        ns = self.namespace(site)
        return f"{ns}/{key}" if ns else key

    def sites(self) -> list[dict]:
        """Every site with its status (``patrol fleet``'s entries), and when it was last heard."""
        from mission.sites.adapter import ask_fleet

        at, last = self._sites
        if time.monotonic() - at < SITES_EVERY_S:
            return last
        if self.site is not None:
            got = self._ask_json(fleet_key(self.site), {}, 5.0)
            entries = [({**got, "namespace": ""} if got is not None else {"site": self.site, "namespace": "", "alive": False,
                                                                         "missions": [], "robots": [], "alarms": [], "next": []})]
        else:
            entries = ask_fleet(self.session)["sites"]
        now = time.time()
        for e in entries:
            if e.get("alive") and not e.get("note", "").startswith("no answer") and "conflict" not in e:
                self.heard[e["site"]] = now
                self.namespaces[e["site"]] = e.get("namespace", "")
            e["last_heard"] = self.heard.get(e["site"])
        self._sites = (time.monotonic(), entries)
        return entries

    # --- questions -------------------------------------------------------------------------------
    def _ask_json(self, key: str, request: dict, timeout: float):
        for reply in self.session.get(key, payload=json.dumps(request), timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        return None

    def ask(self, site: str, what: str, timeout: float | None = None, **args):
        """A question to ``site``'s console queryable: the document, or bytes for a picture or
        a file; RequestError with the service's reason, or when nothing answers."""
        key = self._key(site, console_key(site))
        for reply in self.session.get(key, payload=json.dumps({"what": what, **args}), timeout=timeout or self.timeout):
            if reply.ok is not None:
                self.heard[site] = time.time()
                raw = reply.ok.payload.to_bytes()
                return raw if what in ("map", "report", "record") else json.loads(raw)
            raise RequestError(refusal(reply))
        raise RequestError(f"the service of site {site} did not answer on {key}")

    def request(self, site: str, which: str, request: dict) -> dict:
        """A request to one of the service's queryables (``QUERIES``): its reply."""
        from mission.service.client import ask

        return ask(self.session, self._key(site, QUERIES[which](site)), site, request, self.timeout)

    def live_of(self, site: str) -> dict:
        """``site``'s "what moves", at most ``LIVE_EVERY_S`` old (asked now the first time)."""
        self.followed[site] = time.monotonic()
        got = self.live.get(site)
        if got is None:
            self._refresh(site)
            got = self.live.get(site)
        return got[0] if got else {}

    def routes_of(self, site: str) -> list:
        """``site``'s running routes, as last asked (``live_of`` asks them when they changed)."""
        got = self.routes.get(site)
        return got[0]["routes"] if got else []

    def _refresh(self, site: str) -> None:
        try:
            doc = self.ask(site, "live", timeout=5.0)
            had = self.routes.get(site)
            if had is None or had[0]["key"] != doc["routes_key"]:
                self.routes[site] = (self.ask(site, "routes", timeout=5.0), time.monotonic())
        except RequestError as exc:
            doc = {"error": str(exc), "routes_key": [], "robots": [], "blockages": [], "grades": {}}
        self.live[site] = (doc, time.monotonic())

    def _follow(self) -> None:
        while not self.closed.wait(LIVE_EVERY_S):
            now = time.monotonic()
            for site, at in list(self.followed.items()):
                if now - at > FOLLOW_S:
                    del self.followed[site]
                    self.live.pop(site, None)
                    self.routes.pop(site, None)
                else:
                    self._refresh(site)

    def close(self) -> None:
        self.closed.set()
        for sub in (self.subscriber, self.visualizations):
            try:
                sub.undeclare()
            except Exception:
                pass
