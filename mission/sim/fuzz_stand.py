"""The stand the fuzzing campaign (``mission.sim.fuzz_campaign``) runs on, and what it watches.

``Stand``: the site's service (its SQLite state, its MCAP records), its first two robots
(simulated, over Zenoh) and an MQTT bridge on a Mosquitto broker, on a loopback bus, with the
fuzzer's Zenoh session and MQTT client. Before the fuzzing it seeds what is stored (``seed``: a
patrol of each robot, a finding, a blockage) and records the second robot's messages as
templates, then stops that robot and sends it out again (``engage``) so that forged states
reach a mission; all along it probes the service (``probe``: a mission request and an alarms
list, each answered within ``PROBE_S``) and gives the first robot its next patrol; afterwards
the second robot comes back and a patrol of both runs (``afterwards``). The surfaces' drivers
(``mission.sim.fuzz_service``, ``mission.sim.fuzz_fleet``) take the stand.

``Watch`` counts every traceback logged (by our handlers' guards or by Zenoh's, around a
callback that raised) and every exception that ended a thread: a crash anywhere shows there.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter

from transport.keys import alarms_key, missions_key, robot_key

PROBES = 20  # probes of the service per surface
PROBE_S = 10.0  # a probe not answered within this long counts as not answered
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


def stored(state, site: str) -> dict:
    """What the state file holds of ``site``: missions (id -> status), findings (ids), blockages (id -> polygon)."""
    return {"missions": {m.id: m.status for m in state.missions(site=site)},
            "findings": {f["id"] for f in state.findings(site)},
            "blockages": {b["id"]: b["polygon"] for b in state.blockages(site)}}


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
        self.stored = stored(svc.state, self.name)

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
