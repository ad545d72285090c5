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
from mission.site.loading import load_site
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

ROOT = Path(__file__).resolve().parents[2]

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


@pytest.mark.long(18)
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


# --- site files (issue 34, item 11): hostile YAML variants of the demo site, no sockets ---------------------
DEMO = ROOT / "configs/sites/demo"


@pytest.fixture(scope="module")
def site_folder(tmp_path_factory):
    """A folder holding the demo's map beside the site file each example writes."""
    import shutil

    folder = tmp_path_factory.mktemp("hostile-site")
    for name in ("map.yaml", "map.pgm", "readings.yaml"):
        shutil.copy(DEMO / name, folder / name)
    load_site(DEMO / "site.yaml")  # (the map's grids cached: each example loads in milliseconds)
    return folder


def loaded_or_refused_naming(path: Path):
    """load_site(path): the Site, or None when it was refused with a ConfigError / UsageError that
    names the file. Anything else escaping is the failure the fuzzing looks for."""
    from mission.errors import UsageError
    from planner import ConfigError

    try:
        return load_site(path)
    except (ConfigError, UsageError) as exc:
        assert str(path) in str(exc), f"the error does not name the file: {exc}"
        return None


def write_site(folder: Path, data: bytes) -> Path:
    path = folder / "site.yaml"
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("snippet", [
    "except: [2026-02-30]",  # a date that does not exist: PyYAML's constructor raised ValueError
    "except: [!!int abc]",  # a tag whose constructor fails: ValueError
    "except: [0x_]",  # a hexadecimal integer with no digits: ValueError
])
def test_a_yaml_scalar_that_cannot_be_constructed_is_a_config_error(site_folder, snippet):
    text = (DEMO / "site.yaml").read_text().replace("  points: all\n", f"  points: all\n  {snippet}\n", 1)
    assert loaded_or_refused_naming(write_site(site_folder, text.encode())) is None


@pytest.mark.parametrize("zone", ["x" * 300, "Europe/" + "y" * 300])
def test_a_time_zone_name_too_long_for_a_file_name_is_a_config_error(site_folder, zone):
    text = (DEMO / "site.yaml").read_text() + f"timezone: {zone}\n"  # (zoneinfo raised OSError: file name too long)
    assert loaded_or_refused_naming(write_site(site_folder, text.encode())) is None


@pytest.mark.parametrize("name", ['"map.yaml\\0"', "x" * 5000])
def test_a_map_name_that_is_no_file_name_is_a_config_error(site_folder, name):
    text = (DEMO / "site.yaml").read_text().replace("map: map.yaml", f"map: {name}")  # (ValueError: embedded null byte; OSError: too long)
    assert loaded_or_refused_naming(write_site(site_folder, text.encode())) is None


@pytest.mark.parametrize("use", ["  except: *a9\n", "  at: *a9\n"])
def test_an_alias_bomb_is_refused_within_a_second(site_folder, use):
    """A 1 kB site file whose aliases expand to 387 million values: each error message printed
    the value whole (65 s for ``except``), and a cycle of aliases never ends."""
    import time

    bomb = "a0: &a0 [x, x, x, x, x, x, x, x, x]\n" + "".join(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]\n" for i in range(1, 10))
    text = bomb + (DEMO / "site.yaml").read_text().replace("  points: all\n", "  points: all\n" + use, 1)
    t0 = time.monotonic()
    assert loaded_or_refused_naming(write_site(site_folder, text.encode())) is None
    assert time.monotonic() - t0 < 1.0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(0, 2**32 - 1))
def test_hostile_variants_of_the_demo_site_are_loaded_or_refused_naming_the_file(site_folder, seed):
    """Every kind of hostile site file (``mission.sim.mutations.SITE_KINDS``: bytes, encodings,
    nesting, alias bombs, YAML tags, dates that do not exist, wrong types, unknown keys, control
    characters, paths and zones that are no names, points off the map ...) made from the demo's."""
    from mission.sim.mutations import hostile_site

    _kind, data = hostile_site((DEMO / "site.yaml").read_text(), random.Random(seed))
    loaded_or_refused_naming(write_site(site_folder, data))


yaml_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=30) | st.dates().map(str),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=4),
    max_leaves=12,
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_any_value_anywhere_in_the_demo_site_is_loaded_or_refused_naming_the_file(site_folder, data):
    """Hypothesis puts any YAML value (any text, number, date, list, mapping) at any key of the
    demo's site file, or a raw YAML scalar as written (``mission.sim.mutations.RAW``)."""
    import yaml

    from mission.sim import mutations

    doc = yaml.safe_load((DEMO / "site.yaml").read_text())
    path = data.draw(st.sampled_from(mutations._paths(doc)))
    raw = data.draw(st.booleans())
    value = "@@RAW@@" if raw else data.draw(yaml_values)
    mutations._set(doc, path, value)
    text = mutations._dump(doc, {"@@RAW@@": data.draw(st.sampled_from(mutations.RAW))} if raw else None)
    loaded_or_refused_naming(write_site(site_folder, text))


# --- the control room's fleet status (issue 34, item 11): a hostile site's answer ---------------------------
def real_status() -> dict:
    return {"site": "evil", "alive": True, "started_at": 1.0, "missions": [{"mission_id": "m1", "status": "running", "robots": ["dog-1"]}],
            "robots": [{"id": "dog-1", "alive": True, "lost": False, "mission_id": "m1", "state": "driving", "last_node": "T1",
                        "position": [1.0, 2.0], "battery": 90.0}],
            "alarms": [{"id": "F1", "site": "evil", "mission_id": "m1", "robot": "dog-1", "point": "T3", "status": "alarm", "text": "hot"}],
            "next": [{"key": "morning", "at": "2026-12-24T08:30+01:00", "robots": ["dog-1"]}], "timezone": "Europe/Berlin"}


@pytest.mark.parametrize("raw", [b"[" * 100_000, b'{"site": "evil", "missions": ' + b"[" * 50_000 + b"]" * 50_000 + b"}"])
def test_a_site_status_nested_too_deep_is_malformed_not_a_crash(raw):
    """json.loads raised RecursionError (not a ValueError): ask_fleet, and ``patrol fleet``, ended in a traceback."""
    from mission.sites.status import read_status

    doc, why = read_status("evil", raw)
    assert doc is None and "nested deeper" in why


@pytest.mark.parametrize("value", ["NaN", "Infinity", "-Infinity"])
def test_a_site_status_with_nan_is_malformed(value):
    """A status with NaN was taken, and ``patrol fleet --json`` printed NaN: no JSON document."""
    from mission.sites.status import read_status

    raw = json.dumps(real_status()).replace('"started_at": 1.0', f'"started_at": {value}').encode()
    doc, why = read_status("evil", raw)
    assert doc is None and "not valid JSON" in why


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_hostile_site_statuses_are_read_or_malformed(seed):
    """Mutants of a real status (``mission.sim.mutations.mutant``): read_status never raises, and what
    it takes is a status ``patrol fleet`` can print, as JSON too."""
    from mission.sim.mutations import mutant
    from mission.sites.status import MAX_STATUS_BYTES, read_status

    _kind, raw = mutant(real_status(), random.Random(seed), heavy=seed % 4 == 0, limit=MAX_STATUS_BYTES)
    doc, why = read_status("evil", raw)
    assert (doc is None) == bool(why)
    if doc is not None:
        json.dumps(doc, allow_nan=False)
        assert doc["site"] == "evil" and all(isinstance(r["id"], str) for r in doc["robots"])


# --- the alarms queryable (issue 34, item 11) -----------------------------------------------------------------
@pytest.mark.parametrize("number", ["F²", "F³1", "F" + "9" * 5000, "F١٢"])
def test_a_finding_number_of_other_digits_or_too_long_is_refused(number):
    """'F²'.isdigit() is true and int('²') a ValueError; 5000 digits are over int()'s limit: the
    request was answered "internal error" with a traceback logged."""
    from mission.service.alarms import parse_alarms_request

    with pytest.raises(RequestError, match="must name a finding by its number"):
        parse_alarms_request(json.dumps({"ack": number, "by": "maria"}).encode())


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_hostile_alarms_requests_are_parsed_or_refused_clearly(seed):
    from mission.sim.mutations import hostile_alarms
    from mission.service.alarms import parse_alarms_request

    payload = hostile_alarms(random.Random(seed), heavy=seed % 4 == 0)
    try:
        verb, arg = parse_alarms_request(payload)
    except (RequestError, TransportError):
        return
    assert verb == "list" or (isinstance(arg[0], int) and 0 < arg[0] < 2**63 and arg[1].isprintable())


# --- states in the service's core (issue 34, item 11): mutants of a robot's own, along its patrol ------------
def test_mutants_of_a_robots_states_along_its_patrol_never_crash_the_core():
    """The pure core follows a simulated robot's patrol (one point read hot); after each of its
    states, two mutants of it (``mission.sim.mutations.mutant``: malformed and plausible but wrong:
    headerIds out of order, negative sequenceIds, positions off the map, control characters,
    unknown enum values ...) come from another connection: each is refused by the decoder or
    judged by the core, never an exception."""
    from mission.sim.mutations import mutant
    from mission.sim.robot import simulated
    from mission.service import core as c
    from tests.coreloop import NOW, CoreLoop

    site = load_site(ROOT / "configs/sites/demo/site.yaml")
    plan = plan_site(site, robots=["dog-1"], points=["T3-front", "T1-front"], label="fuzz core")
    loop = CoreLoop(site, plan, sims={"dog-1": simulated(site, "dog-1", told={"T3-front": 112.0}, speed=1.0)})
    rng, seen = random.Random(5), 0
    while loop.t < 2000 and plan.mission_id not in loop.core.ended:
        loop.step(1.0)
        real = json.loads(encode(loop.sims["dog-1"].state(loop.t, timestamp(NOW + loop.t))))
        for _ in range(2):
            _kind, payload = mutant(real, rng, site.grid.world_bounds, heavy=False)
            try:
                st = decode(State, payload)
            except TransportError:
                continue
            out = loop.core.state("dog-1", st, "fuzz", NOW + loop.t)
            assert all(type(d).__module__ == c.Record.__module__ for d in out)
            loop.deliver(out, loop.t)
            seen += 1
    assert seen > 100 and plan.mission_id in loop.core.ended


# --- every surface over the wire, bounded (tools/fuzz_link.py --every-surface runs 10 000 each) -------------
def test_every_surface_fuzzed_beside_a_patrol_leaves_the_service_answering_and_nothing_lost(templates, tmp_path):
    """``mission.sim.fuzz_campaign.fuzz_every`` with 20 messages per surface (the megabyte-sized kinds
    left out): a robot's state, connection and factsheet over Zenoh and over MQTT through the
    bridge, the fleet status from hostile sites, the alarms and blockages queryables, beside a
    patrol, over real Zenoh sessions and a real Mosquitto."""
    from mission.sim.fuzz_campaign import fuzz_every
    from tests.mosquitto import broker

    site, _ = templates
    with broker(tmp_path) as address:
        report = fuzz_every(site, address, tmp_path / "records", n=20, seed=3, speed=150.0, heavy=False, fleet_sites=4, after_points=2,
                            log=lambda _m: None, ask_s=6.0)  # (the control room's wait: on a loaded machine, answers come late)
    for over in ("zenoh", "mqtt"):
        for topic in ("state", "connection", "factsheet"):
            out = report[f"{topic} ({over})"]
            assert out["handled by the service"] + out["bridge dropped"] == 20 and out["probes answered"] >= 1, (topic, over, out)
            assert not out["not handled"] and not out["probes NOT answered"], (topic, over, out)
    fleet = report["fleet status (control room)"]
    assert fleet["status replies sent"] >= 20 and fleet["real site shown"] == fleet["asks"] == fleet["hostile sites all listed"], fleet
    assert not (fleet["ask_fleet RAISED"] or fleet["view NOT JSON"] or fleet["a hostile site HIDDEN"]), fleet
    for name in ("alarms", "blockages"):
        out = report[f"{name} queryable"]
        assert sum(out.values()) - out["probes answered"] == 20 and not (out["internal error"] or out["no reply"]), (name, out)
    assert report["failures"] == {"service": 0, "bridge": 0, "robot": 0}
    assert report["tracebacks logged"] == {"0": 1}, report["tracebacks logged"]
    assert report["patrol afterwards"] == {"finished": 1} and report["probes"]["NOT answered"] == 0
    assert report["stored before, after"] == {"all kept and readable, also after a restart": 1}


# --- lone surrogates: valid JSON escapes (\ud800) that no UTF-8 encoder writes (SQLite, MCAP, logs) --------------
def test_json_with_a_lone_surrogate_is_refused_as_it_is_read():
    from transport.messages import decode_json

    for text in (r'{"reason": "fu\ud800zz"}', r'["\udfff"]', r'{"\ud83d": 1}'):
        with pytest.raises(TransportError, match="lone surrogate"):
            decode_json(text.encode(), "blockages request")
    assert decode_json(r'{"note": "\ud83d\ude00 \u00e9"}'.encode()) == {"note": "😀 é"}  # (a pair is one character)


@pytest.fixture()
def service(templates, tmp_path):
    from mission.service import MissionService
    from transport.loopback import Bus

    site, _ = templates
    with Bus() as bus:
        svc = MissionService(site, bus.service_session, records_dir=tmp_path / "records")
        try:
            yield svc
        finally:
            svc.close()


def test_a_blockage_whose_reason_holds_a_lone_surrogate_is_refused_and_not_half_added(service):
    """Found by the fuzzing: SQLite raised UnicodeEncodeError on the reason after the blockage was
    active in memory; the request was answered "internal error", the blockage kept out of plans
    but not stored."""
    from mission.service.requests import ANSWERABLE

    payload = rb'{"add": {"id": "fuzz-3", "polygon": [[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]], "reason": "fu\ud800zz"}}'
    with pytest.raises(ANSWERABLE):
        service.blockages.handle(payload)
    assert service.blockages.current() == () and service.state.blockages(service.site.config.site) == []


def dispatched_and_state(svc, **fields) -> tuple[str, dict]:
    """A mission dispatched to dog-1 (no robot drives it) and a state of dog-1 on its order,
    standing at its start, with ``fields`` changed."""
    import time

    from mission.site.nodes import order_of

    mission = svc.handle(json.dumps({"robots": ["dog-1"], "points": ["T1-front"]}).encode())["mission_id"]
    r = svc.site.robot("dog-1")
    state = {"headerId": 7, "timestamp": timestamp(time.time()), "version": "2.1.0", "manufacturer": r.manufacturer, "serialNumber": r.id,
             "orderId": order_of(mission, r.id), "orderUpdateId": 0, "lastNodeId": "", "lastNodeSequenceId": 0, "nodeStates": [],
             "edgeStates": [], "driving": False, "actionStates": [], "batteryState": {"batteryCharge": 90.0, "charging": False},
             "agvPosition": {"x": r.start[0], "y": r.start[1], "theta": r.start[2], "mapId": svc.site.config.site, "positionInitialized": True}}
    return mission, {**state, **fields}


def handled(svc, state: dict) -> None:
    """``state`` as dog-1's state handler gets it off Zenoh."""
    from types import SimpleNamespace

    from transport.keys import robot_key

    raw = json.dumps(state).encode()
    svc.inbox.on_state(SimpleNamespace(key_expr=robot_key(state["manufacturer"], "dog-1", "state"), payload=SimpleNamespace(to_bytes=lambda: raw),
                                       timestamp=None), "dog-1")


def test_a_refusal_whose_description_holds_a_lone_surrogate_fails_no_handler(service):
    """A robot's state refusing its order with errorDescription "bad\\ud800": the alarm's text
    made SQLite raise inside the state handler (counts["failures"] 1, the decisions after it, the
    re-plan among them, never carried out)."""
    from mission.site.nodes import order_of

    mission, state = dispatched_and_state(service)
    order = order_of(mission, "dog-1")
    handled(service, {**state, "errors": [{"errorType": "orderError", "errorLevel": "WARNING", "errorDescription": "bad\ud800",
                                           "errorReferences": [{"referenceKey": "orderId", "referenceValue": order},
                                                               {"referenceKey": "orderUpdateId", "referenceValue": "0"}]}]})
    assert service.counts["failures"] == 0 and service.counts["bad_states"] == 1


def test_a_released_node_beyond_uint32_fails_no_handler(service):
    """Found by the fuzzing: a state reaching the first stop and listing a released node of
    sequenceId 2^63 raised the robot's acknowledged sequence to it, and SQLite could not store it
    (OverflowError in the state handler: counts["failures"] 1, the decisions after it lost)."""
    _mission, state = dispatched_and_state(service)
    first = service.core.progress["dog-1"].stops[0]
    handled(service, {**state, "lastNodeId": first.id, "lastNodeSequenceId": first.seq,
                      "nodeStates": [{"nodeId": "x", "sequenceId": 2**63, "released": True}]})
    assert service.counts["failures"] == 0 and service.counts["bad_states"] == 1


@pytest.mark.parametrize("field, value", [("lastNodeSequenceId", 2**32), ("nodeStates", [{"nodeId": "x", "sequenceId": 2**32, "released": True}]),
                                          ("edgeStates", [{"edgeId": "x", "sequenceId": 2**40, "released": False}])])
def test_a_states_sequence_ids_are_uint32_as_vda_5050_says(templates, field, value):
    _site, docs = templates
    with pytest.raises(TransportError, match="less than or equal to 4294967295"):
        decode(State, json.dumps({**docs["state"], field: value}).encode())
    assert decode(State, json.dumps({**docs["state"], "lastNodeSequenceId": 2**32 - 1}).encode()).lastNodeSequenceId == 2**32 - 1
