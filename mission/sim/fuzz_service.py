"""The fuzzing campaign's drivers of the site service's surfaces, each given the ``Stand``
(``mission.sim.fuzz_stand``) and counting what became of its messages: ``fuzz_topic``, a robot's
``state``, ``connection`` and ``factsheet`` over Zenoh (on its keys) or over MQTT (on the broker,
through the bridge); ``fuzz_queryable``, the alarms and the blockages queryables.
"""

from __future__ import annotations

import time
from collections import Counter

from mission.sim.fuzz_stand import MODELS, PROBES, Stand, classify
from mission.sim.mutations import hostile_alarms, hostile_blockages, mutant
from transport.keys import alarms_key, blockages_key, robot_key
from transport.messages import PAYLOAD_LIMITS

CATCH_UP_BYTES = 32 * 1024 * 1024  # the fuzzer waits for the handlers after this many bytes sent ...
CATCH_UP_MESSAGES = 100  # ... or this many messages


def fuzz_topic(stand: Stand, topic: str, over: str, n: int, rng, heavy: bool = True) -> Counter:
    """``n`` mutants of the second robot's ``topic`` ('state', 'connection', 'factsheet')
    over 'zenoh' (on its key) or 'mqtt' (on the broker, through the bridge)."""
    from transport.mqtt import mqtt_topic
    from transport.zenoh import reliable_publisher

    second, svc, bridge = stand.second, stand.service, stand.bridge
    key = robot_key(second.manufacturer, second.id, topic)
    limit = PAYLOAD_LIMITS[MODELS[topic]]
    handled0, refused0 = svc.received[key], svc.counts["bad_states"]
    carried0 = {k: bridge.counts[k] for k in ("to_zenoh", "dropped", "failed")}
    pub = reliable_publisher(stand.fuzzer, key) if over == "zenoh" else None
    where = mqtt_topic(second.manufacturer, second.id, topic)
    kinds: Counter = Counter()
    every, sent, since = max(1, n // PROBES), 0, 0
    for i in range(n):
        stand.header_id += 1  # (in order: a mutant out of order is one of the kinds)
        template = dict(rng.choice(stand.templates[topic]), headerId=stand.header_id)
        kind, payload = mutant(template, rng, stand.site.grid.world_bounds, heavy, limit)
        kinds[kind] += 1
        if pub is not None:
            pub.put(payload)
        else:
            stand.attacker.publish(where, payload, qos=0)
        since += len(payload)
        if since > CATCH_UP_BYTES or (i + 1) % CATCH_UP_MESSAGES == 0 or (i + 1) % every == 0 or i == n - 1:
            sent, since = i + 1, 0
            _catch_up(stand, key, handled0, carried0, sent, over)
        if (i + 1) % every == 0:
            stand.probe()
    if pub is not None:
        pub.undeclare()
    out = Counter({"sent": n, "handled by the service": svc.received[key] - handled0})
    if over == "mqtt":
        out.update({f"bridge {k}": bridge.counts[k] - v for k, v in carried0.items()})
    out["not handled"] = n - out["handled by the service"] - out["bridge dropped"]
    if topic == "state":  # (the service counts the states it refuses, not the others' messages)
        out["refused by the service"] = svc.counts["bad_states"] - refused0
    stand.log(f"{topic} over {over}: " + ", ".join(f"{k} {v}" for k, v in out.items()) + "; kinds " + ", ".join(f"{k} {v}" for k, v in kinds.items()))
    return out


def _catch_up(stand: Stand, key: str, handled0: int, carried0: dict, sent: int, over: str, timeout: float = 120.0) -> None:
    """Wait until the ``sent`` messages have been handled (by the bridge and the service)."""
    svc, bridge = stand.service, stand.bridge

    def done():
        handled = svc.received[key] - handled0
        if over == "zenoh":
            return handled >= sent
        through = sum(bridge.counts[k] - v for k, v in carried0.items())
        return through >= sent and handled >= bridge.counts["to_zenoh"] - carried0["to_zenoh"]

    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        time.sleep(0.01)


def fuzz_queryable(stand: Stand, name: str, n: int, rng, heavy: bool = True) -> Counter:
    """``n`` hostile requests to the alarms or the blockages queryable ('alarms', 'blockages')."""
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
