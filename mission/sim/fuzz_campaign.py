"""Fuzzing every surface of issue 34 beside a patrol, and counting: ``fuzz_every``, ``fuzz_site_files``.

The site's service (with its SQLite state and MCAP records), its first two robots (simulated,
over Zenoh) and an MQTT bridge on a Mosquitto broker run on a loopback bus. A patrol of each
robot first seeds what is stored (missions, a finding: one point is told to read hot) and a
blockage, and lends its messages as templates: the second robot's real states (idle, driving,
inspecting, done), its connection and its factsheet. Then that robot stops, and each surface is
sent ``n`` messages made from the templates by ``mission.sim.mutations.mutant`` (malformed, and
plausible but wrong):

- the second robot's ``state``, ``connection`` and ``factsheet`` on Zenoh, then the same on MQTT
  through the bridge (``Stand.topic``);
- the control room's fleet status: hostile sites answering ``patrol/{site}/fleet`` and holding
  liveliness tokens, asked by ``mission.sites.adapter.ask_fleet`` beside the real site
  (``HostileSites``, ``fuzz_fleet``);
- the alarms queryable (list, ack, reject) and the blockages queryable (add, clear, list).

All along the first robot drives short patrols, and every ``n // PROBES`` messages the service is
probed: a mission request and an alarms list must each be answered within ``PROBE_S``.
Afterwards the second robot comes back and a patrol of both must run to its end, and what was
stored before must still be there and readable, in the state file and in a service started again
on it. ``Watch`` counts every traceback logged (by our handlers' guards or by Zenoh's, around a
callback that raised) and every exception that ended a thread: a crash anywhere shows there.
``fuzz_site_files`` loads hostile variants of a site file (no service). ``tools/fuzz_link.py
--every-surface`` runs both and prints the table; ``tests/test_fuzz.py`` runs a bounded one.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter

from mission.sim.mutations import mutant
from transport.keys import alarms_key, blockages_key, missions_key, robot_key
from transport.messages import PAYLOAD_LIMITS

PROBES = 20  # probes of the service per surface
PROBE_S = 10.0  # a probe not answered within this long counts as not answered
CATCH_UP_BYTES = 32 * 1024 * 1024  # the fuzzer waits for the handlers after this many bytes sent ...
CATCH_UP_MESSAGES = 100  # ... or this many messages
MODELS = {"state": "State", "connection": "Connection", "factsheet": "Factsheet"}


class Watch(logging.Handler):
    """Counts the tracebacks logged anywhere (records with exc_info) and the exceptions that end
    a thread, keeping the first few: ``with Watch() as watch: ...``."""

    def __init__(self, log=lambda _m: None):
        super().__init__(logging.ERROR)
        self.count = 0
        self.first: list[str] = []
        self.log = log  # (the first ones in full, traceback and all)
        self._hook = threading.excepthook

    def _note(self, text: str, exc_info) -> None:
        import traceback

        self.count += 1
        if len(self.first) < 10:
            self.first.append(text[:400])
            self.log(f"TRACEBACK {text}\n" + "".join(traceback.format_exception(*exc_info)))

    def emit(self, record) -> None:
        if record.exc_info:
            exc = record.exc_info[1]
            self._note(f"{record.name}: {record.getMessage()[:200]}: {type(exc).__name__}: {exc}", record.exc_info)

    def _thread(self, args) -> None:
        self._note(f"thread {args.thread.name if args.thread else '?'}: {args.exc_type.__name__}: {args.exc_value}",
                   (args.exc_type, args.exc_value, args.exc_traceback))
        self._hook(args)

    def __enter__(self):
        logging.getLogger().addHandler(self)
        threading.excepthook = self._thread
        return self

    def __exit__(self, *_exc):
        logging.getLogger().removeHandler(self)
        threading.excepthook = self._hook


def told_hot(site) -> dict:
    """Point id -> a value over its alarm limit, for the first point with one: a finding to keep."""
    for p in site.config.inspection:
        m = p.measure
        if m is not None and m.alarm is not None:
            return {p.id: m.alarm + 10.0}
        if m is not None and m.alarm_below is not None:
            return {p.id: m.alarm_below - 10.0}
    return {}


def classify(replies) -> str:
    """What a queryable's replies say: 'answered', 'refused with a reason', 'internal error', 'no reply'."""
    if not replies:
        return "no reply"
    if replies[0].err is not None:
        text = replies[0].err.payload.to_bytes().decode("utf-8", "replace")
        return "internal error" if "internal error" in text else "refused with a reason"
    return "answered"


class Stand:
    """The service, its robots, the bridge and the fuzzer's links (see the module docstring)."""

    def __init__(self, site, broker: str, records, speed: float = 20.0, log=print):
        import paho.mqtt.client as mqtt

        from mission.service import MissionService
        from transport.loopback import Bus
        from transport.mqtt import MqttBridge, parse_broker

        self.site, self.speed, self.log, self.name = site, speed, log, site.config.site
        if len(site.config.robots) < 2:
            raise ValueError(f"{site.path}: the fuzzing needs a site with two robots (one drives, the other's messages are fuzzed)")
        self.first, self.second = site.config.robots[0], site.config.robots[1]
        self.bus = Bus()
        self.service = MissionService(site, self.bus.service_session, records_dir=records)
        self.bridge = MqttBridge(self.bus.open(), broker, vehicles=[(r.manufacturer, r.id) for r in site.config.robots])
        self.fuzzer = self.bus.open()
        self.nodes = {r.id: self.robot(r) for r in (self.first, self.second)}
        host, port = parse_broker(broker)
        self.attacker = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="fuzzer", protocol=mqtt.MQTTv311)
        self.attacker.connect(host, port)
        self.attacker.loop_start()
        self.probes: Counter = Counter()
        self.worst_probe_s = 0.0
        self.patrols: Counter = Counter()  # the first robot's patrols beside the fuzzing
        self.beside = ""  # the one running
        self.templates: dict = {}
        self.stored: dict = {}
        self.seeded: dict = {}  # robot id -> (its seeding mission, its points)
        self.engaged = ""  # the second robot's mission while its messages are fuzzed
        self.header_id = 10**6  # the headerIds the fuzzer's templates carry, one higher each message

    def robot(self, r):
        from mission.sim.robot import RobotNode, limits_of, simulated

        return RobotNode(self.bus.open(), simulated(self.site, r.id, told=told_hot(self.site), speed=self.speed), rate_hz=20,
                         limits=limits_of(r))

    def ask(self, key: str, request, timeout: float = PROBE_S) -> list:
        payload = request if isinstance(request, bytes) else json.dumps(request).encode()
        return list(self.fuzzer.get(key, payload=payload, timeout=timeout))

    def wait(self, cond, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise RuntimeError(f"fuzzing: timed out after {timeout:g} s waiting for {what}")
            time.sleep(0.05)

    # --- before: what is stored, and the templates -----------------------------------------------
    def seed(self, points_each: int = 2) -> None:
        """A patrol of each robot (the templates of the second robot's messages recorded on the
        way) and a blockage: what must still be stored afterwards."""
        from mission.service.client import request_blockages, request_mission
        from transport.zenoh import late_joiner_subscriber

        svc, second = self.service, self.second
        self.wait(lambda: all(svc.core.progress[r.id].alive for r in (self.first, self.second)), 30, "both robots alive")
        seen: dict = {t: [] for t in MODELS}
        subs = [late_joiner_subscriber(self.fuzzer, robot_key(second.manufacturer, second.id, t),
                                       lambda s, t=t: seen[t].append(json.loads(s.payload.to_bytes()))) for t in MODELS]
        hot = list(told_hot(self.site))
        ids = [p.id for p in self.site.config.inspection if p.id not in hot]
        firsts = (hot + ids)[:points_each]
        seconds = [p for p in ids if p not in firsts][:points_each]
        missions = [request_mission(self.fuzzer, self.name, {"robots": [r.id], "points": pts}, timeout=120)["mission_id"]
                    for r, pts in ((self.first, firsts), (second, seconds))]
        self.seeded = {self.first.id: (missions[0], firsts), second.id: (missions[1], seconds)}
        for mid in missions:
            if not svc.wait_finished(mid, 300):
                raise RuntimeError(f"fuzzing: the seeding patrol {mid} did not finish")
        request_blockages(self.fuzzer, self.name, {"add": {"id": "kept-1", "polygon": [[0.5, 0.5], [1.5, 0.5], [1.5, 1.5], [0.5, 1.5]],
                                                           "reason": "kept through the fuzzing"}})
        self.wait(lambda: all(seen.values()) and len(seen["state"]) > 5, 30, f"{second.id}'s messages")
        for s in subs:
            s.undeclare()
        states = seen["state"]
        self.templates = {"state": states[:: max(1, len(states) // 50)], "connection": seen["connection"][-1:], "factsheet": seen["factsheet"][-1:]}
        self.nodes.pop(second.id).close()  # (its key is the fuzzers' now)
        self.wait(lambda: not svc.core.progress[second.id].alive, 30, f"{second.id} gone")
        self.stored = self.stored_now(svc.state)

    def stored_now(self, state) -> dict:
        """What the state file holds of the site: missions (id -> status), findings (ids), blockages (id -> polygon)."""
        return {"missions": {m.id: m.status for m in state.missions(site=self.name)},
                "findings": {f["id"] for f in state.findings(self.name)},
                "blockages": {b["id"]: b["polygon"] for b in state.blockages(self.name)}}

    def engage(self) -> None:
        """The second robot (not running) is given its seeding patrol again, and the state
        templates are made to name that mission (its orderId, its actions' ids; a patrol from the
        same start plans the same nodes), with a refusal and a blocked path among them: fuzzed
        states then reach what the service does with progress, readings, refusals and reports."""
        from mission.service.client import request_mission
        from mission.site.nodes import order_of

        second = self.second
        before, points = self.seeded[second.id]
        self.engaged = request_mission(self.fuzzer, self.name, {"robots": [second.id], "points": points}, timeout=120)["mission_id"]
        old, new = order_of(before, second.id), order_of(self.engaged, second.id)
        states = [json.loads(json.dumps(st).replace(old, new)) for st in self.templates["state"]]
        mid = states[len(states) // 2]

        def error(kind: str, *refs) -> dict:
            return {"errorType": kind, "errorLevel": "WARNING", "errorDescription": "fuzz",
                    "errorReferences": [{"referenceKey": k, "referenceValue": v} for k, v in (("orderId", new), ("orderUpdateId", "0"), *refs)]}

        states += [dict(mid, errors=[error("orderUpdateError")]), dict(mid, errors=[error("pathBlocked", ("polygon", "5,5 6,5 6,6"))])]
        self.templates["state"] = states

    def tidy(self) -> None:
        """The blockages the fuzzing made (added, or reported by forged states) are cleared."""
        from mission.service.client import request_blockages

        for ident in {b for b, _poly in self.service.blockages.current()} - set(self.stored["blockages"]):
            request_blockages(self.fuzzer, self.name, {"clear": ident})

    # --- all along: probes and the patrol beside ---------------------------------------------------
    def probe(self) -> None:
        """A mission request (of a point that does not exist: refused at once, with the reason) and
        an alarms list, each to be answered; the first robot is given its next patrol when idle."""
        t0 = time.monotonic()
        refused = self.ask(missions_key(self.name), {"points": ["NOPE-probe"]})
        listed = self.ask(alarms_key(self.name), {})
        ok = (classify(refused) == "refused with a reason"
              and classify(listed) == "answered" and "findings" in json.loads(listed[0].ok.payload.to_bytes()))
        self.probes["answered" if ok else "NOT answered"] += 1
        self.worst_probe_s = max(self.worst_probe_s, time.monotonic() - t0)
        self.next_patrol()

    def next_patrol(self) -> None:
        from mission.service.client import request_mission
        from planner.errors import PlanningError

        core = self.service.core
        if self.beside and not core.finished(self.beside):
            return
        if self.beside:
            self.patrols["finished"] += 1
        k = self.patrols["dispatched"]
        ids = [p.id for p in self.site.config.inspection]
        points = [ids[(2 * k) % len(ids)], ids[(2 * k + 1) % len(ids)]]
        try:
            self.beside = request_mission(self.fuzzer, self.name, {"robots": [self.first.id], "points": points}, timeout=60)["mission_id"]
            self.patrols["dispatched"] += 1
        except PlanningError as exc:
            self.beside = ""
            self.patrols["refused"] += 1
            self.log(f"patrol beside refused: {exc}")

    # --- the surfaces --------------------------------------------------------------------------------
    def topic(self, topic: str, over: str, n: int, rng, heavy: bool = True) -> Counter:
        """``n`` mutants of the second robot's ``topic`` ('state', 'connection', 'factsheet')
        over 'zenoh' (on its key) or 'mqtt' (on the broker, through the bridge)."""
        from transport.mqtt import mqtt_topic
        from transport.zenoh import reliable_publisher

        second, svc, bridge = self.second, self.service, self.bridge
        key = robot_key(second.manufacturer, second.id, topic)
        limit = PAYLOAD_LIMITS[MODELS[topic]]
        handled0, refused0 = svc.received[key], svc.counts["bad_states"]
        carried0 = {k: bridge.counts[k] for k in ("to_zenoh", "dropped", "failed")}
        pub = reliable_publisher(self.fuzzer, key) if over == "zenoh" else None
        where = mqtt_topic(second.manufacturer, second.id, topic)
        kinds: Counter = Counter()
        every, sent, since = max(1, n // PROBES), 0, 0
        for i in range(n):
            self.header_id += 1  # (in order: a mutant out of order is one of the kinds)
            template = dict(rng.choice(self.templates[topic]), headerId=self.header_id)
            kind, payload = mutant(template, rng, self.site.grid.world_bounds, heavy, limit)
            kinds[kind] += 1
            if pub is not None:
                pub.put(payload)
            else:
                self.attacker.publish(where, payload, qos=0)
            since += len(payload)
            if since > CATCH_UP_BYTES or (i + 1) % CATCH_UP_MESSAGES == 0 or (i + 1) % every == 0 or i == n - 1:
                sent, since = i + 1, 0
                self._catch_up(key, handled0, carried0, sent, over)
            if (i + 1) % every == 0:
                self.probe()
        if pub is not None:
            pub.undeclare()
        out = Counter({"sent": n, "handled by the service": svc.received[key] - handled0})
        if over == "mqtt":
            out.update({f"bridge {k}": bridge.counts[k] - v for k, v in carried0.items()})
        out["not handled"] = n - out["handled by the service"] - out["bridge dropped"]
        if topic == "state":  # (the service counts the states it refuses, not the others' messages)
            out["refused by the service"] = svc.counts["bad_states"] - refused0
        self.log(f"{topic} over {over}: " + ", ".join(f"{k} {v}" for k, v in out.items()) + "; kinds " + ", ".join(f"{k} {v}" for k, v in kinds.items()))
        return out

    def _catch_up(self, key: str, handled0: int, carried0: dict, sent: int, over: str, timeout: float = 120.0) -> None:
        """Wait until the ``sent`` messages have been handled (by the bridge and the service)."""
        svc, bridge = self.service, self.bridge

        def done():
            handled = svc.received[key] - handled0
            if over == "zenoh":
                return handled >= sent
            through = sum(bridge.counts[k] - v for k, v in carried0.items())
            return through >= sent and handled >= bridge.counts["to_zenoh"] - carried0["to_zenoh"]

        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            time.sleep(0.01)

    # --- after ---------------------------------------------------------------------------------------
    def afterwards(self, points: int = 4) -> tuple[str, str]:
        """The second robot back, driving (or cancelled out of) what is left of the mission its
        fuzzed states were about; then a patrol of both robots. (how that mission ended, and
        'finished' or 'NOT finished')"""
        from mission.service.client import request_control, request_mission

        svc = self.service
        self.nodes[self.second.id] = self.robot(self.second)
        self.wait(lambda: svc.core.progress[self.second.id].alive and self.second.id not in svc.control.unfit, 30, f"{self.second.id} back")
        engaged = "ended"
        if self.engaged and not self._ended(self.engaged, 120):
            request_control(self.fuzzer, self.name, {"cancel": {"mission_id": self.engaged, "robots": "all"}})
            engaged = "ended" if self._ended(self.engaged, 60) else "NOT ended"
        if self.engaged:
            row = next((m for m in svc.state.missions(site=self.name) if m.id == self.engaged), None)
            engaged = f"{engaged}: {row.status if row else '?'}"
        if self.beside:
            svc.wait_finished(self.beside, 300)
        ids = [p.id for p in self.site.config.inspection][:points]
        reply = request_mission(self.fuzzer, self.name, {"robots": [self.first.id, self.second.id], "points": ids}, timeout=120)
        return engaged, "finished" if svc.wait_finished(reply["mission_id"], 600) else "NOT finished"

    def _ended(self, mission: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while mission not in self.service.core.ended and time.monotonic() < deadline:
            time.sleep(0.1)
        return mission in self.service.core.ended

    def close(self) -> None:
        self.attacker.loop_stop()
        self.attacker.disconnect()
        for node in self.nodes.values():
            node.close()
        self.bridge.close()
        self.service.close()
        self.bus.close()


def fuzz_queryable(stand: Stand, name: str, n: int, rng, heavy: bool = True) -> Counter:
    """``n`` hostile requests to the alarms or the blockages queryable ('alarms', 'blockages')."""
    from mission.sim.mutations import hostile_alarms, hostile_blockages

    key = (alarms_key if name == "alarms" else blockages_key)(stand.name)
    make = hostile_alarms if name == "alarms" else hostile_blockages
    out: Counter = Counter()
    every = max(1, n // PROBES)
    for i in range(n):
        verdict = classify(stand.ask(key, make(rng, stand.site, heavy)))
        if verdict == "answered" and name == "blockages":
            verdict = "answered (added, cleared or listed)"
        out[verdict] += 1
        if (i + 1) % every == 0:
            stand.probe()
    stand.tidy()
    stand.log(f"{name} queryable: " + ", ".join(f"{k} {v}" for k, v in out.items()))
    return out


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


def kept(site, records, before: dict) -> str:
    """Is what was stored ``before`` still in the state file, readable, and does a service
    started again on it list it? '' if so, else what is missing."""
    from mission.service import MissionService
    from mission.service.store import open_state
    from transport.loopback import Bus

    name = site.config.site
    state = open_state(records)
    try:
        now = {"missions": {m.id: m.status for m in state.missions(site=name)}, "findings": {f["id"] for f in state.findings(name)},
               "blockages": {b["id"]: b["polygon"] for b in state.blockages(name)}}
        [m.to_dict() for m in state.missions(site=name)]  # (readable whole)
    finally:
        state.close()
    lost = [f"mission {m}" for m, status in before["missions"].items() if now["missions"].get(m) != status]
    lost += [f"finding F{f}" for f in before["findings"] - now["findings"]]
    lost += [f"blockage {b}" for b, poly in before["blockages"].items() if now["blockages"].get(b) != poly]
    with Bus() as bus:
        svc = MissionService(site, bus.service_session, records_dir=records)
        try:
            listed = {b["id"] for b in svc.blockages.listing()}
            known = {int(f["id"][1:]) for f in svc.alarms.handle(b"{}")["findings"]} | {f["id"] for f in svc.state.findings(name)}
        finally:
            svc.close()
    lost += [f"blockage {b} (restarted)" for b in before["blockages"] if b not in listed]
    lost += [f"finding F{f} (restarted)" for f in before["findings"] if f not in known]
    return ", ".join(lost)


def fuzz_every(site, broker: str, records, n: int = 10_000, seed: int = 1, speed: float = 20.0, heavy: bool = True,
               fleet_sites: int = 8, after_points: int = 4, log=print, ask_s: float = 2.0) -> dict:
    """Every service surface of the module docstring, ``n`` messages each; returns surface ->
    Counter of outcomes, with the probes, failures, tracebacks, the patrol afterwards (of both
    robots, ``after_points`` points) and what stayed stored. ``records``: an empty folder for
    the service's state and records."""
    import random

    rng = random.Random(seed)
    report: dict = {}
    with Watch(log) as watch:
        stand = Stand(site, broker, records, speed, log)
        try:
            stand.seed()
            log(f"seeded: {len(stand.stored['missions'])} missions, {len(stand.stored['findings'])} findings, "
                f"{len(stand.stored['blockages'])} blockages; templates: {len(stand.templates['state'])} states")
            stand.engage()
            for over in ("zenoh", "mqtt"):
                for topic in MODELS:
                    probes0 = stand.probes.copy()
                    report[f"{topic} ({over})"] = stand.topic(topic, over, n, rng, heavy) + _probed(stand, probes0)
                    stand.tidy()
            probes0 = stand.probes.copy()
            report["fleet status (control room)"] = fuzz_fleet(stand, n, rng, fleet_sites, heavy, ask_s) + _probed(stand, probes0)
            for name in ("alarms", "blockages"):
                probes0 = stand.probes.copy()
                report[f"{name} queryable"] = fuzz_queryable(stand, name, n, rng, heavy) + _probed(stand, probes0)
            report["patrols beside"] = Counter(stand.patrols)
            engaged, after = stand.afterwards(after_points)
            report["the fuzzed robot's mission"] = Counter({engaged: 1})
            report["patrol afterwards"] = Counter({after: 1})
            report["failures"] = Counter({"service": stand.service.counts["failures"], "bridge": stand.bridge.counts["failed"],
                                          "robot": sum(nd.failures for nd in stand.nodes.values())})
            report["probes"] = Counter({**stand.probes, f"worst {stand.worst_probe_s:.2f} s": 1})
        finally:
            stand.close()
        missing = kept(site, records, stand.stored)
        report["stored before, after"] = Counter({"all kept and readable, also after a restart" if not missing else f"LOST: {missing}": 1})
    report["tracebacks logged"] = Counter({str(watch.count): 1, **{t: 1 for t in watch.first}})
    return report


def _probed(stand, before: Counter) -> Counter:
    done = stand.probes - before
    return Counter({f"probes {k}": v for k, v in done.items()})


def fuzz_site_files(site_path, n: int = 10_000, seed: int = 1, log=print) -> Counter:
    """``n`` hostile variants of the site file ``site_path`` (``mission.sim.mutations.hostile_site``),
    each loaded by ``mission.site.loading.load_site`` from a folder beside a copy of its map: loaded,
    or refused with a ConfigError / UsageError naming the file; anything else is counted as
    escaped, with its type. Also the slowest load."""
    import random
    import shutil
    import tempfile
    from pathlib import Path

    from mission.site.loading import load_site
    from mission.errors import UsageError
    from mission.sim.mutations import hostile_site
    from planner import ConfigError

    site_path = Path(site_path)
    text = site_path.read_text()
    rng = random.Random(seed)
    out: Counter = Counter()
    worst = (0.0, "")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for f in site_path.parent.iterdir():
            if f.is_file() and f != site_path:
                shutil.copy(f, folder / f.name)
        path = folder / "site.yaml"
        load_site(site_path)
        for i in range(n):
            kind, data = hostile_site(text, rng)
            path.write_bytes(data)
            t0 = time.monotonic()
            try:
                load_site(path)
                out["loaded"] += 1
            except (ConfigError, UsageError) as exc:
                out["refused naming the file" if str(path) in str(exc) else "refused NOT naming the file"] += 1
            except Exception as exc:  # what the fuzzing looks for
                out[f"ESCAPED {type(exc).__name__} ({kind})"] += 1
                log(f"site file {kind}: {type(exc).__name__}: {str(exc)[:200]}")
            worst = max(worst, (time.monotonic() - t0, kind))
            if (i + 1) % 1000 == 0:
                log(f"site files: {i + 1}/{n}: " + ", ".join(f"{k} {v}" for k, v in out.items()))
    out[f"slowest {worst[0]:.2f} s ({worst[1]})"] = 1
    return out
