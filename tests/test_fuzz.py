"""Fuzzing every message entry point: mission requests (the service's queryable), states (the
service), orders and trajectories (the robot). Hypothesis drives the pure decoders and handlers
with arbitrary and malformed payloads; tools/fuzz_link.py sends every kind of malformed payload
over real Zenoh on loopback and a valid mission must still complete. Anything but a clear
refusal (RequestError / TransportError) or a valid message is a failure."""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.sim import fuzzing as fuzz_link
from mission.site.config import load_site
from mission.errors import RequestError
from mission.planning.plan import plan_site
from mission.sim.motion import RobotSim
from mission.service import parse_request
from mission.vda.orders import build_order
from transport.errors import TransportError
from transport.messages import (
    Connection,
    Order,
    State,
    TrajectoryMessage,
    decode,
    encode,
    timestamp,
)

ROOT = Path(__file__).resolve().parents[1]

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=12), inner, max_size=6),
    max_leaves=40,
)
payloads = st.binary(max_size=2048) | json_values.map(lambda v: json.dumps(v).encode())


@pytest.fixture(scope="module")
def templates():
    site = load_site(ROOT / "configs/sites/demo/site.yaml")
    plan = plan_site(site, robots=["dog-1"], points=[site.config.inspection[0].id], label="fuzz")
    order, traj = build_order(plan.robots[0], "fuzz", 0, 1, timestamp(0.0), site.config.site)
    state = RobotSim("dog-1", "patrol", (1.0, 1.0, 0.0), site.config.site).state(0.0, timestamp(0.0))
    return site, {"order": json.loads(encode(order)), "trajectory": json.loads(encode(traj)), "state": json.loads(encode(state))}


@settings(max_examples=400, deadline=None)
@given(payloads)
def test_mission_requests_are_parsed_or_refused_clearly(payload):
    try:
        out = parse_request(payload)
    except (RequestError, TransportError) as exc:
        assert str(exc).startswith("mission request")
        return
    assert set(out) <= {"points", "robots", "mission_id"}


@settings(max_examples=400, deadline=None)
@given(payloads, st.sampled_from([State, Order, TrajectoryMessage, Connection]))
def test_messages_decode_or_are_refused_clearly(payload, model):
    try:
        msg = decode(model, payload)
    except TransportError as exc:
        assert str(exc).startswith(model.__name__)
        return
    assert isinstance(msg, model)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(fuzz_link.KINDS), st.sampled_from(["order", "trajectory", "state"]), st.integers(0, 2**32 - 1))
def test_malformed_variants_of_real_messages_never_crash_the_robot(templates, kind, topic, seed):
    """Each kind of malformed payload (wrong field types, missing fields, NaN, huge arrays, deep
    nesting, oversized, invalid UTF-8 ...) made from a real message: refused, or if it still
    decodes, handled by the robot without an exception, and the robot goes on reporting."""
    site, docs = templates
    payload = fuzz_link.malformed(kind, docs[topic], random.Random(seed))
    model = {"order": Order, "trajectory": TrajectoryMessage, "state": State}[topic]
    try:
        msg = decode(model, payload)
    except TransportError:
        return
    sim = RobotSim("dog-1", "patrol", (1.0, 1.0, 0.0), site.config.site, speed=10.0)
    if topic == "order":
        sim.accept_order(msg, 0.0)
    elif topic == "trajectory":
        sim.accept_trajectory(msg, 0.0)
    for now in (0.0, 1.0, 100.0):
        assert isinstance(sim.state(now, timestamp(now)), State)


def test_fuzzing_the_link_over_loopback_leaves_it_working(templates):
    site, _ = templates
    report = fuzz_link.fuzz(site, per_kind=4, seed=7, speed=150.0, log=lambda _m: None)
    tried, outcome = report["mission requests (service queryable)"]
    assert sum(tried.values()) == 4 * len(fuzz_link.KINDS) and outcome == {"error reply": 4 * len(fuzz_link.KINDS)}
    for entry in ("states (service)", "orders (robot)", "trajectories (robot)"):
        tried, outcome = report[entry]
        assert sum(tried.values()) == 4 * len(fuzz_link.KINDS), entry
        assert outcome["not received"] == 0 and outcome["refused as malformed"] + outcome["decoded (then checked)"] == sum(tried.values())
        assert outcome["refused as malformed"] >= 3 * len(fuzz_link.KINDS)  # most are malformed by construction
    assert report["handler failures"][1] == {"service": 0, "robot": 0}
    assert report["valid mission afterwards"][1] == {"completed": 1}
