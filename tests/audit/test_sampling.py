"""What a record keeps of the robots' reports (``mission.audit.sampling``): the rule on values,
then a record written through it (a real MissionLog, real MCAP, the real audit) that keeps a
13 m jump among positions it drops, and is still caught when one byte is edited."""

from __future__ import annotations

import json

import pytest

from mission.audit.check import audit
from mission.audit.log import MissionLog
from mission.audit.sampling import OFF_ROUTE_M, POSE_PERIOD_S, Sampler, model_signature, signature
from mission.planning.plan import plan_site
from mission.sim.robot import simulated
from mission.site.loading import load_site
from mission.vda.orders import build_order
from tests.sites import make_site
from transport.messages import encode, timestamp
from transport.record import read
from transport.zenoh import robot_key

ROUTE = {"x": [0.0, 100.0], "y": [0.0, 0.0]}
STATE = {"orderId": "o", "orderUpdateId": 0, "lastNodeId": "a", "lastNodeSequenceId": 0, "nodeStates": [], "edgeStates": [],
         "driving": True, "actionStates": [], "batteryState": {"batteryCharge": 90.0, "charging": False}}


def drive(sampler: Sampler, factor: float, robot_s: float, hz: float = 10.0, doc=STATE) -> int:
    """A robot reporting ``hz`` times a wall second, moving along ROUTE, for ``robot_s`` of its
    time at time factor ``factor``; how many reports are kept."""
    n = int(robot_s / factor * hz)
    kept = 0
    for k in range(n):
        wall_ns = int(k / hz * 1e9)
        x = (k / hz * factor) * 0.5  # 0.5 m/s of robot time
        kept += sampler.keep("r", wall_ns, signature(doc), (x % 100.0, 0.1), factor)
    return kept


def test_positions_alone_are_kept_once_per_period_of_robot_time_whatever_the_factor():
    kept = {}
    for factor in (1.0, 6.0, 20.0):
        s = Sampler()
        s.planned("r", ROUTE)
        kept[factor] = drive(s, factor, robot_s=600.0)
    assert kept[1.0] == kept[6.0] == kept[20.0] == 600.0 / POSE_PERIOD_S  # (the first report, then one every 5 s of 600)
    s = Sampler()
    s.planned("r", ROUTE)
    assert drive(s, 1.0, robot_s=600.0) == 120 and s.summary() == {"r": "kept 120 of 6000 reports"}


def test_a_robot_standing_adds_nothing_but_what_changes():
    s = Sampler()
    s.planned("r", ROUTE)
    assert s.keep("r", 0, signature(STATE), (3.0, 0.0), 1.0)
    kept = sum(s.keep("r", k * 100_000_000, signature(STATE), (3.0 + 0.001 * (k % 3), 0.0), 1.0) for k in range(1, 6000))  # 10 min held
    assert kept == 0
    held = signature(STATE | {"driving": False})
    assert s.keep("r", 6000 * 100_000_000, held, (3.0, 0.0), 1.0)
    off = [s.keep("r", (6001 + k) * 100_000_000, held, (3.0, 13.0), 1.0) for k in range(50)]  # standing 13 m off
    assert off == [True] + [False] * 49  # (kept where it went; the same position again adds nothing)


def test_a_report_that_changed_something_is_kept_and_one_that_only_moved_is_not():
    s = Sampler()
    s.planned("r", ROUTE)
    assert s.keep("r", 0, signature(STATE), (1.0, 0.0), 1.0)
    moved = STATE | {"batteryState": {"batteryCharge": 89.5, "charging": False}, "velocity": {"vx": 0.3}}
    assert not s.keep("r", 100_000_000, signature(moved), (1.1, 0.0), 1.0)  # position, battery charge, velocity: nothing changed
    for change in ({"lastNodeId": "b", "lastNodeSequenceId": 2}, {"orderUpdateId": 1}, {"driving": False},
                   {"actionStates": [{"actionId": "i1", "actionStatus": "FINISHED", "resultDescription": "71.5 degC"}]},
                   {"errors": [{"errorType": "x", "errorLevel": "WARNING"}]}, {"paused": True}, {"operatingMode": "MANUAL"},
                   {"batteryState": {"batteryCharge": 89.0, "charging": True}}):
        doc = STATE | change
        assert s.keep("r", 200_000_000, signature(doc), (1.2, 0.0), 1.0), change
        assert not s.keep("r", 300_000_000, signature(doc), (1.3, 0.0), 1.0), change  # (the same again: no change)
        assert s.keep("r", 400_000_000, signature(STATE), (1.4, 0.0), 1.0)  # back as it was: a change
    assert signature(STATE) == signature(STATE | {"agvPosition": {"x": 5.0}, "headerId": 9, "timestamp": "t"})


@pytest.mark.parametrize("doc", [STATE, None], ids=["state", "visualization"])
def test_a_position_off_the_plan_is_kept_at_once(doc):
    doc = None if doc is None else signature(doc)
    s = Sampler()
    s.planned("r", ROUTE)
    s.keep("r", 0, doc, (10.0, 0.0), 1.0)
    assert not s.keep("r", 100_000_000, doc, (10.0, OFF_ROUTE_M - 0.1), 1.0)
    assert s.keep("r", 200_000_000, doc, (10.0, 13.0), 1.0)  # the 13 m jump
    assert not s.keep("r", 300_000_000, doc, (10.1, 0.0), 1.0)


def test_a_decoded_state_and_its_json_change_together():
    from transport.messages import State, decode, encode

    a = decode(State, json.dumps({"headerId": 1, "timestamp": "2026-12-24T00:00:00.00Z", "version": "2.1.0", "manufacturer": "m",
                                  "serialNumber": "r", "orderId": "o", "orderUpdateId": 0, "lastNodeId": "a", "lastNodeSequenceId": 0,
                                  "nodeStates": [], "edgeStates": [], "driving": True, "actionStates": [],
                                  "batteryState": {"batteryCharge": 90.0, "charging": False},
                                  "agvPosition": {"x": 1.0, "y": 2.0, "theta": 0.0, "mapId": "m", "positionInitialized": True}}).encode())
    moved = a.model_copy(update={"headerId": 2, "agvPosition": a.agvPosition.model_copy(update={"x": 3.0}),
                                 "batteryState": a.batteryState.model_copy(update={"batteryCharge": 80.0})})
    assert model_signature(moved) == model_signature(a) and signature(json.loads(encode(moved))) == signature(json.loads(encode(a)))
    for change in ({"lastNodeId": "b"}, {"driving": False}, {"batteryState": a.batteryState.model_copy(update={"charging": True})}):
        other = a.model_copy(update=change)
        assert model_signature(other) != model_signature(a) and signature(json.loads(encode(other))) != signature(json.loads(encode(a)))


def test_with_no_route_planned_a_position_is_not_judged_off_it():
    s = Sampler()
    assert s.keep("r", 0, None, (0.0, 0.0), 1.0)
    assert not s.keep("r", 100_000_000, None, (500.0, 500.0), 1.0)
    assert s.off_route("r", 0.0, 0.0) == float("inf")


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    return plan_site(load_site(make_site(tmp_path_factory.mktemp("sampled"), points=4, robots=1)))


def _sampled_record(plan, folder, jump_at: int | None):
    """A record of ``plan`` (its one robot's simulated states at 10 a second of wall time, at
    6x), the state numbered ``jump_at`` moved 13 m beyond the far side of its route (13 m from every part of it); its path and how many states fed."""
    rp = plan.robots[0]
    order, traj = build_order(rp, plan.mission_id, 0, 1, timestamp(0), plan.site.config.site)
    sim = simulated(plan.site, rp.robot.id, speed=6.0)
    sim.accept_order(order, 0.0)
    sim.accept_trajectory(traj, 0.0)
    t = [1_700_000_000_000_000_000]
    mlog = MissionLog(folder, plan, clock=lambda: t[0])
    key = robot_key(rp.robot.manufacturer, rp.robot.id, "state")
    mlog.sent(robot_key(rp.robot.manufacturer, rp.robot.id, "order"), order)
    mlog.event("dispatched", rp.robot.id, "")
    n = int(traj.t[-1] / 6.0 * 10) // 2  # half the patrol at 6x
    for k in range(n):
        t[0] += 100_000_000
        st = sim.state(k * 0.1, timestamp(k * 0.1))
        if k == jump_at:
            st = st.model_copy(update={"agvPosition": st.agvPosition.model_copy(update={"y": max(rp.timed.trajectory.y) + 13.0})})
        mlog.received(key, st, encode(st))
    mlog.close()
    return mlog.recorder.path, n


def test_a_decimated_record_keeps_the_13_m_jump_and_the_audit_catches_it(plan, tmp_path):
    path, fed = _sampled_record(plan, tmp_path / "clean", None)
    report = audit(path)
    assert report.ok, report.checks
    states = [m for m in read(path).messages if m[0].endswith("/state")]
    assert 0 < len(states) < fed  # decimated ...
    assert "one pose per robot each 5 s of the robot's time when it moved" in report.sampling and f"kept {len(states)} of {fed} reports" in report.sampling
    assert "judged on" in dict((n, d) for n, _p, d in report.checks)["robots followed their plans"]

    jumped, _ = _sampled_record(plan, tmp_path / "jump", fed // 2)
    report = audit(jumped)
    ok, detail = dict((n, (p, d)) for n, p, d in report.checks)["robots followed their plans"]
    assert not ok and "m off its planned routes" in detail, detail
    off = float(detail.split(" m off")[0].rsplit(", ", 1)[1])
    assert off >= 13.0  # (as far as it jumped, or further from where the route is nearest)
    kept = [json.loads(m[3]) for m in read(jumped).messages if m[0].endswith("/state")]
    assert len(kept) == len(states) + 1  # ... the jump is the one report more it kept


def test_an_edited_byte_of_a_decimated_record_is_caught(plan, tmp_path):
    path, _ = _sampled_record(plan, tmp_path, None)
    data = bytearray(path.read_bytes())
    at = data.find(b'"lastNodeId"')
    data[at + 1] ^= 0x01
    path.write_bytes(bytes(data))
    report = audit(path)
    assert not report.ok and not all(p for _n, p, _d in report.checks[:2]), report.checks
