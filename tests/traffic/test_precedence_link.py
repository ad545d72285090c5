"""Execution by precedence over real Zenoh (``mission.sim.soak``): the service, simulated robots
that run late or stop on their own without telling it, and an observer reading only the robots'
own states; plus what the operator sees of a hold (``patrol missions``, the record)."""

from __future__ import annotations

import json
import random

import pytest

from mission.site.loading import load_site
from mission.sim.soak import Behaviour, lateness, soak_run
from tests.sites import traffic_site

SPEED = 25.0


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    return load_site(traffic_site(tmp_path_factory.mktemp("corridor"), "corridor"))


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    return load_site(traffic_site(tmp_path_factory.mktemp("crossing"), "crossing"))


def _safe(run) -> None:
    assert run.status == "finished", run
    for pair, d in run.closest.items():
        assert d >= run.radii[pair] + run.margin_m / 2, (pair, d)


@pytest.mark.long(24)
@pytest.mark.parametrize("behaviour", [Behaviour(slow=4.0), Behaviour(stop_every_s=15.0, stop_for_s=45.0, seed=3)],
                         ids=["slow", "stops"])
def test_a_late_robot_holds_the_other_at_the_corridor_and_they_never_meet(corridor, behaviour):
    """dog-1 runs four times slower than planned, or stops on its own now and then; the service
    hears of neither. dog-2 waits for it before the corridor, and loses no more than dog-1's delay."""
    run = soak_run(corridor, {"dog-1": behaviour}, speed=SPEED)
    _safe(run)
    assert run.holds >= 1
    own, waited = lateness(run, "dog-2")
    assert waited > 5.0  # dog-1 was late where dog-2 waited for it
    assert own <= 1.1 * waited + 5.0, (own, waited)  # (+5 s of the robots' time: the link's latency at 25x)


@pytest.mark.long(31)
def test_random_delays_on_the_crossroads(crossing):
    """A small soak: three robots with random slow-downs and stops; tools/soak_traffic.py runs 100."""
    rng = random.Random(7)
    for _ in range(2):
        behaviour = {r.id: Behaviour(rng.choice([1.0, 1.5, 2.5]), rng.choice([None, 30.0]), rng.uniform(5.0, 30.0), rng.randrange(1000))
                     for r in crossing.config.robots}
        _safe(soak_run(crossing, behaviour, speed=SPEED))


def test_holds_are_listed_in_patrol_missions_and_the_record(corridor, tmp_path, capsys):
    from mission.cli import main
    from mission.service.client import request_mission
    from tests.running import audited, serving
    from transport.record import read

    records = tmp_path / "missions"
    with serving(corridor, records_dir=records, speed=SPEED) as (bus, service, _robots, _):
        reply = request_mission(bus.open(), corridor.config.site, {})
        assert service.wait_finished(reply["mission_id"], 60)
    assert main(["missions", "--records", str(records)]) == 0
    err = capsys.readouterr().err
    assert "HOLD dog-2 held" in err and "dog-1 has not left" in err
    assert main(["missions", "--records", str(records), "--json"]) == 0
    (m,) = json.loads(capsys.readouterr().out)
    assert m["holds"] and m["holds"][0]["robot"] == "dog-2" and m["holds"][0]["until"] > m["holds"][0]["at"]
    (record,) = records.rglob("*.mcap")
    events = [json.loads(d) for t, _s, _l, d in read(record).messages if t == "patrol/events"]
    kinds = [e["kind"] for e in events if e.get("robot") == "dog-2"]
    assert "hold" in kinds and "released" in kinds
    assert audited(records) == 1  # (two robots, one held by the other: the record audits)


def _updated_while_held(corridor, bus, service):
    """The patrol requested; once dog-2 is held before the corridor, a route update of dog-2 to
    its first point alone; waited for to the end. (mission id, dog-2's first stops)."""
    from mission.service.client import request_mission
    from tests.running import wait_for

    reply = request_mission(bus.open(), corridor.config.site, {})
    mid = reply["mission_id"]
    wait_for(lambda: service.core.progress["dog-2"].held is not None, 30, "dog-2 held before the corridor")
    dog2 = next(r for r in reply["robots"] if r["robot"] == "dog-2")["stops"]
    request_mission(bus.open(), corridor.config.site, {"mission_id": mid, "robots": ["dog-2"], "points": [dog2[0]]})
    assert service.wait_finished(mid, 90)
    return mid, dog2


@pytest.mark.long(18)
def test_a_route_update_rebuilds_the_precedence_for_every_robot_still_driving(corridor):
    """A request to change dog-2's patrol while it waits for dog-1: dog-2 alone gets an update,
    with gates that make it yield to dog-1 where their routes still meet (dog-1 keeps its order,
    without an update), and they still never meet."""
    import numpy as np

    from mission.sim.soak import closest_approach
    from mission.vda.reports import parse_stamp
    from tests.running import serving
    from transport.messages import State, decode
    from transport.zenoh import robot_key

    seen = {"dog-1": [], "dog-2": []}

    def on_state(sample, rid):
        st = decode(State, sample.payload.to_bytes())
        seen[rid].append((parse_stamp(st.timestamp), st.agvPosition.x, st.agvPosition.y))

    with serving(corridor, speed=10.0) as (bus, service, robots, _):
        watch = bus.open()
        subs = [watch.declare_subscriber(robot_key("patrol", r, "state"), lambda s, r=r: on_state(s, r)) for r in seen]
        mid, dog2 = _updated_while_held(corridor, bus, service)
        plan = service.core.plans[mid]
        assert plan.request.robots == ("dog-2",) and not plan.request.fixed, plan.request  # dog-2 alone
        assert {rp.robot.id for rp in plan.robots if rp.gates} >= {"dog-2"}
        assert service.core.progress["dog-2"].update_id >= 1
        for s in subs:
            s.undeclare()
    reached2 = {n.id for n in service.core.progress["dog-2"].reached}
    assert dog2[0] in reached2 and dog2[1] not in reached2
    assert closest_approach(np.array(seen["dog-1"]), np.array(seen["dog-2"])) >= 0.8 + 0.25


@pytest.mark.long(18)
def test_a_route_update_slow_to_go_out_is_still_taken_by_every_robot(corridor):
    """The same update, its dispatch held back 1.5 s after it was planned (a busy service): the
    robots' states meanwhile do not extend their bases on the old plan (they would, and the
    update would then start behind the robot: refused, the robot dropped, the mission
    incomplete). Every robot takes the update, none refuses it, and both finish."""
    import time

    from tests.running import serving

    with serving(corridor, speed=10.0) as (bus, service, robots, _):
        dispatch = service.dispatcher.dispatch

        def slow(plan, update=False, withdrawn=(), alone=False):
            if update:
                time.sleep(1.5)
            return dispatch(plan, update=update, withdrawn=withdrawn, alone=alone)

        service.dispatcher.dispatch = slow
        mid, _dog2 = _updated_while_held(corridor, bus, service)
        for rid in ("dog-1", "dog-2"):
            prog = service.core.progress[rid]
            assert prog.finished and not prog.lost and prog.update_id >= 1, (rid, prog)
            refused = [e for st in [prog.last_state] if st is not None for e in st.errors if "update" in e.errorType.lower()]
            assert not refused, (rid, refused)
