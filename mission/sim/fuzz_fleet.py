"""The fuzzing campaign's driver of the control room's fleet status: ``fuzz_fleet`` asks
``mission.sites.adapter.ask_fleet`` again and again beside the real site while ``HostileSites``
answer ``patrol/{site}/fleet`` with mutants of the real site's status and hold liveliness
tokens that come and go, and of odd shapes.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter

from mission.sim.fuzz_stand import PROBES, Stand
from mission.sim.mutations import mutant


def _until_seen(session, names, wait_s: float = 20.0) -> None:
    """Until every site of ``names`` holds a service token this session can see (or ``wait_s``)."""
    from transport.keys import anywhere, service_key

    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        seen = {str(r.ok.key_expr).rsplit("/", 2)[-2] for r in session.liveliness().get(anywhere(service_key("*")), timeout=2.0) if r.ok is not None}
        if set(names) <= seen:
            return
        time.sleep(0.05)


class HostileSites:
    """``k`` hostile sites, each on a session of its own holding its service's liveliness token and
    answering its fleet key with what it is given (``give``), and tokens of odd shapes: a site
    under a namespace, one named like our root, one two namespaces deep."""

    ODD = ("ns-x/patrol/evil-ns/service", "patrol/patrol/service", "a/b/patrol/evil-deep/service")

    def __init__(self, bus, k: int):
        from transport.keys import fleet_key, service_key

        self.names = [f"evil-{i}" for i in range(k)]
        self.sessions = {name: bus.open() for name in self.names}
        self.given: dict = {name: ("none", ()) for name in self.names}
        self.sent = 0  # status replies sent
        self.trouble: Counter = Counter()  # what the hostile side itself could not do (a reply Zenoh refused)
        self.tokens = {name: s.liveliness().declare_token(service_key(name)) for name, s in self.sessions.items()}
        self.queryables = [s.declare_queryable(fleet_key(name), lambda q, name=name: self._answer(name, q)) for name, s in self.sessions.items()]
        odd = self.sessions[self.names[0]]
        self.odd = [odd.liveliness().declare_token(key) for key in self.ODD]
        self.queryables.append(odd.declare_queryable("ns-x/patrol/evil-ns/fleet", lambda q: self._answer(self.names[0], q)))

    def give(self, name: str, mode: str, payloads=()) -> None:
        """What ``name`` answers next: 'reply' (each of ``payloads``), 'error' (a reply_err of the
        first) or 'none' (the query dropped unanswered)."""
        self.given[name] = (mode, tuple(payloads))

    def _answer(self, name: str, query) -> None:
        mode, payloads = self.given[name]
        try:
            if mode == "error":
                query.reply_err(payloads[0])
            elif mode == "reply":
                for p in payloads:
                    query.reply(query.key_expr, p)
                    self.sent += 1
        except Exception as exc:  # (the hostile side's own trouble, not the control room's)
            self.trouble[type(exc).__name__] += 1
        finally:
            query.drop()

    def churn(self, name: str) -> None:
        """Its liveliness token goes and comes back."""
        from transport.keys import service_key

        self.tokens[name].undeclare()
        self.tokens[name] = self.sessions[name].liveliness().declare_token(service_key(name))

    def close(self) -> None:
        for obj in (*self.queryables, *self.odd, *self.tokens.values()):
            try:
                obj.undeclare()
            except Exception:
                pass


def fuzz_fleet(stand: Stand, n: int, rng, k: int = 8, heavy: bool = True, ask_s: float = 2.0) -> Counter:
    """``n`` hostile status replies from ``k`` hostile sites, mutants of the real site's status
    renamed, asked by ``ask_fleet`` beside the real site until ``n`` were sent: it must never
    raise, the real site must be shown as it is, no hostile site hidden, and what it returns
    must be JSON (``patrol fleet --json`` prints it)."""
    from mission.sites.adapter import ask_fleet
    from mission.sites.status import MAX_STATUS_BYTES

    hostile = HostileSites(stand.bus, k)
    _until_seen(stand.fuzzer, hostile.names)  # (their tokens reach the control room's session a moment after they are declared)
    real = stand.service.endpoint.status()
    robots = sorted(r.id for r in stand.site.config.robots)
    out: Counter = Counter()
    every, asks = max(1, n // PROBES), 0
    try:
        while hostile.sent < n:
            for name in hostile.names:
                roll = rng.random()
                mode = "error" if roll < 0.03 else "none" if roll < 0.06 else "reply"
                count = 2 if roll > 0.96 else 1
                hostile.give(name, mode, [mutant(dict(real, site=name), rng, stand.site.grid.world_bounds, heavy, MAX_STATUS_BYTES)[1]
                                          for _ in range(count)])
            churned = rng.choice(hostile.names) if asks % 50 == 49 else ""
            if churned:  # (its token goes and comes back just before the ask: it may be seen gone)
                hostile.churn(churned)
            before, asks = hostile.sent, asks + 1
            try:
                view = ask_fleet(stand.fuzzer, expect=[stand.name], timeout=ask_s)
            except Exception:  # what the fuzzing looks for: logged, so Watch counts it
                logging.getLogger("patrol.fuzz").exception("ask_fleet raised")
                out["ask_fleet RAISED"] += 1
                continue
            sites = {s["site"]: s for s in view["sites"]}
            mine = sites.get(stand.name, {})
            shown = mine.get("alive") and not mine.get("malformed") and sorted(r["id"] for r in mine.get("robots", ())) == robots
            out["real site shown" if shown else "real site NOT shown"] += 1
            out["hostile sites all listed" if set(hostile.names) - {churned} <= set(sites) else "a hostile site HIDDEN"] += 1
            if churned:
                out["the one whose token just came back: " + ("listed" if churned in sites else "not yet seen")] += 1
            out.update("hostile: listed malformed" if s.get("malformed") else "hostile: listed, no answer" if "did not answer" in str(s.get("note"))
                       else "hostile: listed with its status" for name, s in sites.items() if name in hostile.names)
            try:
                json.dumps(view, allow_nan=False)
            except ValueError:
                out["view NOT JSON"] += 1
            if before // every != hostile.sent // every:
                stand.probe()
    finally:
        hostile.close()
    out["asks"] = asks
    out["status replies sent"] = hostile.sent
    out.update({f"hostile side could not: {k}": v for k, v in hostile.trouble.items()})
    stand.log("fleet status: " + ", ".join(f"{k} {v}" for k, v in out.items()))
    return out
