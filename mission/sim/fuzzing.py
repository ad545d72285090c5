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

from mission.vda.orders import build_order
from mission.planning.plan import plan_site
from transport.messages import MAX_DEPTH, MAX_PAYLOAD, encode, timestamp
from transport.zenoh import missions_key, reliable_publisher, robot_key


KINDS = ("random bytes", "invalid UTF-8", "not JSON", "wrong JSON type", "wrong field type", "missing field", "NaN / Infinity",
         "huge array", "deep nesting", "oversized")


def _paths(doc, prefix=()):
    """Every (path) to a value inside a JSON document."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:3]):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


def _set(doc, path, value):
    node = doc
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


def _delete(doc, path):
    node = doc
    for p in path[:-1]:
        node = node[p]
    if isinstance(node, dict):
        node.pop(path[-1], None)
    else:
        node.pop(path[-1])


def malformed(kind: str, valid: dict, rng: random.Random) -> bytes:
    """One payload of ``kind``, derived from the ``valid`` document where it makes sense."""
    if kind == "random bytes":
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 2048)))
    if kind == "invalid UTF-8":
        text = json.dumps(valid).encode()
        cut = rng.randint(0, len(text))
        return text[:cut] + rng.choice([b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\xf8\x88\x80\x80\x80"]) + text[cut:]
    if kind == "not JSON":
        text = json.dumps(valid)
        # (no empty or blank payload: to the service that is the valid request "everything")
        return rng.choice([text[: rng.randint(1, len(text) - 1)], text.replace('"', "'"), "{" + text, "undefined", "[{]"]).encode()
    if kind == "wrong JSON type":
        return json.dumps(rng.choice([[], [valid], 42, -1.5, "order", None, True, {"": {}}])).encode()
    doc = json.loads(json.dumps(valid))
    paths = _paths(doc)
    if kind == "wrong field type":
        for _ in range(rng.randint(1, 3)):
            _set(doc, rng.choice(_paths(doc) or [("x",)]), rng.choice([None, "", "x" * 1000, -1, 2**63, 1e308, [], {}, [1, "a"], {"a": None}, True]))
        return json.dumps(doc).encode()
    if kind == "missing field":
        _delete(doc, rng.choice([p for p in paths if len(p) <= 2]))
        return json.dumps(doc).encode()
    if kind == "NaN / Infinity":
        _set(doc, rng.choice(paths), float(rng.choice(["nan", "inf", "-inf"])))
        return json.dumps(doc).encode()  # (json.dumps writes NaN / Infinity, which JSON does not allow)
    if kind == "huge array":
        lists = [p for p in paths if isinstance(_get(doc, p), list)] or [rng.choice(paths)]
        target = rng.choice(lists)
        here = _get(doc, target)
        item = json.dumps(here[0]) if isinstance(here, list) and here else "0"
        _set(doc, target, "@@HUGE@@")
        base = json.dumps(doc)
        n = min(rng.choice([10_000, 100_000, 1_000_000]), (MAX_PAYLOAD - len(base)) // (len(item) + 1))
        return base.replace('"@@HUGE@@"', "[" + ",".join([item] * max(n, 1)) + "]").encode()  # (built as text: cheap)
    if kind == "deep nesting":
        depth = rng.choice([MAX_DEPTH + 1, 1000, 100_000])
        _set(doc, rng.choice(paths), "@")
        return json.dumps(doc).replace('"@"', "[" * depth + "]" * depth).encode()
    if kind == "oversized":
        return b'{"pad": "' + b"x" * (MAX_PAYLOAD + rng.randint(1, 1000)) + b'"}'
    raise ValueError(kind)


def _get(doc, path):
    for p in path:
        doc = doc[p]
    return doc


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
def _hostile_requests(kind: str, rng: random.Random, site) -> bytes:
    """A blockage or control request that must be refused (or only list): ``kind`` 'blockages'
    or 'control'. Half malformed (``KINDS``), half well formed with hostile values."""
    w, h = site.grid.size_m
    if kind == "blockages":
        valid = {"add": {"id": "fuzz", "polygon": [[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]], "reason": "fuzz"}}
        if rng.random() < 0.5:
            return malformed(rng.choice(KINDS), valid, rng)
        big = rng.choice([1e308, -1e308, 1e7, w * 10, 1e12])
        choice = rng.randrange(6)
        if choice == 0:  # off the map
            poly = [[big, big], [-big, big], [big, -big]]
        elif choice == 1:  # a bow-tie
            poly = [[10, 10], [14, 14], [14, 10], [10, 14]]
        elif choice == 2:  # on one line
            poly = [[1, 1], [2, 2], [3, 3]]
        elif choice == 3:  # too many points
            poly = [[5 + 0.001 * i, 5 + (i % 2)] for i in range(rng.choice([1001, 5000]))]
        elif choice == 4:  # not numbers
            poly = [["1", 2], [None, 3], [True, 4]]
        else:
            return json.dumps(rng.choice([{"clear": f"nope-{rng.randrange(10**6)}"}, {"clear": "x" * 500}, {"add": {"id": "../../etc"}},
                                          {"add": {"id": "a", "polygon": []}}, {"add": {"id": "a" * 65, "polygon": [[1, 1]] * 3}}])).encode()
        return json.dumps({"add": {"id": f"fuzz-{rng.randrange(10**6)}", "polygon": poly, "reason": "x" * rng.choice([0, 10, 10_000])}}).encode()
    valid = {"pause": {"robots": ["ghost"]}}  # (no mutation of it may pause the robot driving beside)
    if rng.random() < 0.5:
        return malformed(rng.choice(KINDS), valid, rng)
    return json.dumps(rng.choice([
        {"pause": {"robots": [f"ghost-{rng.randrange(10**6)}"]}}, {"resume": {"robots": ["ghost"] * rng.choice([2, 5000])}},
        {"cancel": {"mission_id": f"nope-{rng.randrange(10**6)}"}}, {"cancel": {"mission_id": "", "robots": "all"}},
        {"pause": {"robots": []}}, {"pause": {"robots": [1, 2]}}, {"stop": {}}, {"pause": {"robots": ["x" * 100_000]}},
    ])).encode()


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
                replies = list(fuzzer.get(key, payload=_hostile_requests(name, rng, site), timeout=10.0))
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
