"""Fuzzing the fleet link's message entry points over real Zenoh on loopback, and counting.

The mission service (its queryable for mission requests, its state subscriptions) and a
simulated robot (its order and trajectory subscriptions) run on a loopback bus; a fuzzing
session sends each entry point malformed payloads of every kind (``KINDS``); afterwards a valid
mission must still run to its end. ``fuzz`` returns, per entry point and kind, what was tried
and what happened. ``tools/fuzz_link.py`` runs it and prints the table; the tests use it too.
"""

from __future__ import annotations

import json
import random
import time
from collections import Counter

from mission.sim.mutations import KINDS, hostile_request, malformed
from mission.planning.plan import plan_site
from mission.vda.orders import build_order
from transport.messages import encode, timestamp
from transport.zenoh import missions_key, reliable_publisher, robot_key


def _templates(site, robot, silent) -> dict:
    """A valid payload of each kind the fuzzer corrupts."""
    from mission.sim.robot import simulated

    plan = plan_site(site, robots=[robot.id], points=[site.config.inspection[0].id], label="fuzz template")
    order, traj = build_order(plan.robots[0], "fuzz-template", 0, 1, timestamp(time.time()), site.config.site)
    sim_state = simulated(site, silent.id).state(0.0, timestamp(time.time()))
    return {
        "request": {"points": [p.id for p in site.config.inspection[:2]], "robots": [robot.id, "NOPE-robot"]},
        "state": json.loads(encode(sim_state)),
        "order": json.loads(encode(order)),
        "trajectory": json.loads(encode(traj)),
    }


def _fuzz_requests(fuzzer, site, template: dict, per_kind: int, rng, log) -> tuple[Counter, Counter]:
    """Malformed mission requests: every reply must be an error (each payload names an unknown
    point or is malformed)."""
    tried, outcome = Counter(), Counter()
    for kind in KINDS:
        for _ in range(per_kind):
            valid = dict(template, points=template["points"] + [f"NOPE-{rng.randint(0, 10**6)}"])
            payload = malformed(kind, valid, rng)
            tried[kind] += 1
            replies = list(fuzzer.get(missions_key(site.config.site), payload=payload, timeout=10.0))
            verdict = "error reply" if replies and replies[0].err is not None else "accepted" if replies else "no reply"
            outcome[verdict] += 1
            if verdict != "error reply":
                log(f"mission request {verdict}: {payload[:200]!r}")
    return tried, outcome


def _fuzz_topic(fuzzer, key: str, template: dict, per_kind: int, rng, counts) -> tuple[Counter, Counter]:
    """Malformed messages on ``key``, each reaching its handler; ``counts()`` gives the
    handler's (received, refused) so far. Every one must be refused or decoded and checked."""
    tried, outcome = Counter(), Counter()
    pub = reliable_publisher(fuzzer, key)  # nothing dropped on the way: every payload reaches its handler
    start_total, start_bad = counts()
    for kind in KINDS:
        for _ in range(per_kind):
            pub.put(malformed(kind, template, rng))
            tried[kind] += 1
    n = sum(tried.values())
    deadline = time.monotonic() + max(60.0, 0.1 * n)  # 250 oversized trajectories are 2 GB to move
    # "not received": not handled before the deadline
    while time.monotonic() < deadline and counts()[0] - start_total < n:
        time.sleep(0.1)
    time.sleep(0.3)  # the last one handled
    total, bad = counts()
    outcome["refused as malformed"] = bad - start_bad
    outcome["decoded (then checked)"] = (total - start_total) - (bad - start_bad)
    outcome["not received"] = n - (total - start_total)
    pub.undeclare()
    return tried, outcome


def fuzz(site, per_kind: int = 20, seed: int = 1, speed: float = 100.0, log=print) -> dict:
    """Run the fuzzing on a fresh loopback bus; returns the counts (see the module docstring)."""
    import resource

    from mission.service.client import request_mission
    from mission.sim.robot import RobotNode, simulated
    from mission.service import MissionService
    from transport.loopback import Bus

    rng = random.Random(seed)
    if len(site.config.robots) < 2:
        raise SystemExit("fuzz_link needs a site with two robots (one runs, the other's state key is fuzzed)")
    robot, silent = site.config.robots[0], site.config.robots[1]
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    templates = _templates(site, robot, silent)
    bus = Bus()
    service = MissionService(site, bus.service_session)
    node = RobotNode(bus.open(), simulated(site, robot.id, speed=speed), rate_hz=20)
    fuzzer = bus.open()
    report: dict = {}
    try:
        time.sleep(0.5)
        report["mission requests (service queryable)"] = _fuzz_requests(fuzzer, site, templates["request"], per_kind, rng, log)
        # states on the key of a robot of the site that is not running, and orders and trajectories at the robot
        for entry, topic, target, counts in (
            ("states (service)", "state", silent,
             lambda: (service.received[robot_key(silent.manufacturer, silent.id, "state")], service.counts["bad_states"])),
            ("orders (robot)", "order", robot, lambda: (node.received["order"], node.bad_messages)),
            ("trajectories (robot)", "trajectory", robot, lambda: (node.received["trajectory"], node.bad_messages)),
        ):
            key = robot_key(target.manufacturer, target.id, topic)
            report[entry] = _fuzz_topic(fuzzer, key, templates[topic], per_kind, rng, counts)
        report["handler failures"] = (Counter(), Counter({"service": service.counts["failures"], "robot": node.failures}))
        grown = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024.0
        report["peak memory growth"] = (Counter(), Counter({f"{grown:.0f} MB": 1}))
        # valid traffic still flows: a whole mission
        reply = request_mission(fuzzer, site.config.site, {"robots": [robot.id]})
        ok = service.wait_finished(reply["mission_id"], 120.0)
        report["valid mission afterwards"] = (Counter(), Counter({"completed" if ok else "NOT completed": 1}))
    finally:
        node.close()
        service.close()
        bus.close()
    for entry, (tried, outcome) in report.items():
        log(f"{entry}: tried {sum(tried.values())} ({', '.join(f'{k} {v}' for k, v in tried.items())}); "
            + ", ".join(f"{k} {v}" for k, v in outcome.items()))
    return report


# --- the surfaces added later: blockages, control, the MQTT bridge ----------------------------------
def _hostile_mqtt(rng: random.Random, site) -> tuple[str, bytes]:
    """A topic and payload the bridge must drop or carry harmlessly (never die of)."""
    serial = rng.choice([r.id for r in site.config.robots] + ["ghost", "pa*trol", "a/b", "#", "$SYS", "x" * 200, ""])
    topic = rng.choice(["state", "connection", "factsheet", "visualization", "order", "nope"])
    key = rng.choice([f"uagv/v2/patrol/{serial}/{topic}", f"uagv/v2/{serial}/{serial}/{topic}", f"uagv/v1/patrol/{serial}/{topic}",
                      f"uagv/v2/patrol/{serial}", "uagv/v2/patrol/dog-1/state/extra"])
    template = {"headerId": 1, "timestamp": "2026-12-17T00:00:00.000Z", "version": "2.1.0", "manufacturer": "patrol",
                "serialNumber": serial, "connectionState": rng.choice(["ONLINE", "OFFLINE", "BOGUS"])}
    return key, malformed(rng.choice(KINDS), template, rng)


def fuzz_surfaces(site, broker: str, n: int = 10_000, seed: int = 1, speed: float = 10.0, log=print) -> dict:
    """``n`` generated messages each at the blockages queryable, the control queryable and the
    MQTT bridge's broker side, while the site's first robot (an MQTT vehicle behind the bridge)
    drives a patrol; returns the counts and whether the patrol finished. Every request must be
    answered with an error (or a listing), none with an internal error; no blockage may be
    stored; the bridge must go on."""
    import paho.mqtt.client as mqtt

    from mission.service.client import request_mission
    from mission.sim.robot import RobotNode, simulated, limits_of
    from mission.service import MissionService
    from transport.keys import blockages_key, control_key
    from transport.loopback import Bus
    from transport.mqtt import MqttBridge, parse_broker

    rng = random.Random(seed)
    robot = site.config.robots[0]
    bus = Bus()
    service = MissionService(site, bus.service_session)
    bridge = MqttBridge(bus.open(), broker, log=lambda _m: None)
    node = RobotNode.over_mqtt(broker, simulated(site, robot.id, speed=speed), rate_hz=10,
                               limits=limits_of(robot))
    host, port = parse_broker(broker)
    attacker = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="fuzzer", protocol=mqtt.MQTTv311)
    attacker.connect(host, port)
    attacker.loop_start()
    fuzzer = bus.open()
    report: dict = {}
    try:
        deadline = time.monotonic() + 10
        while not service.core.progress[robot.id].alive and time.monotonic() < deadline:
            time.sleep(0.05)
        reply = request_mission(fuzzer, site.config.site, {"robots": [robot.id]})
        for name, key in (("blockages", blockages_key(site.config.site)), ("control", control_key(site.config.site))):
            outcome = Counter()
            for _ in range(n):
                replies = list(fuzzer.get(key, payload=hostile_request(name, rng, site), timeout=10.0))
                if not replies:
                    outcome["no reply"] += 1
                elif replies[0].err is not None:
                    text = replies[0].err.payload.to_bytes().decode("utf-8", "replace")
                    outcome["internal error" if "internal error" in text else "refused with a reason"] += 1
                else:
                    answer = json.loads(replies[0].ok.payload.to_bytes())
                    listed = answer.get("blockages") == [] and not answer.get("updated") if name == "blockages" else False
                    outcome["listed, nothing changed" if listed else "answered"] += 1
            report[f"{name} queryable"] = outcome
        for _ in range(n):
            topic, payload = _hostile_mqtt(rng, site)
            try:
                attacker.publish(topic, payload)
            except ValueError:  # (a topic paho itself refuses to send: '#' or '+' in it)
                bridge.counts["refused by paho"] = bridge.counts.get("refused by paho", 0) + 1
        time.sleep(1.0)
        report["bridge (MQTT side)"] = Counter({k: v for k, v in bridge.counts.items() if v})
        report["blockages stored"] = Counter({str(len(service.blockages.current())): 1})
        report["failures"] = Counter({"service": service.counts["failures"], "bridge": bridge.counts["failed"]})
        ok = service.wait_finished(reply["mission_id"], 120.0)
        report["the patrol beside it"] = Counter({"finished" if ok else "NOT finished": 1})
    finally:
        attacker.loop_stop()
        node.close()
        bridge.close()
        service.close()
        bus.close()
    for entry, outcome in report.items():
        log(f"{entry}: " + ", ".join(f"{k} {v}" for k, v in outcome.items()))
    return report
