"""Execution by precedence (mission.traffic) on real plans of two small sites: a corridor too
narrow for two robots to pass, and a crossroads of three robots. The pure core (no sockets):
the plan's precedence and schedule, a simulation under random delays, and the mission service's
core driving simulated robots that run late and stop on their own."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.site.loading import load_site
from mission.site.nodes import is_via_node
from mission.planning.plan import plan_site
from mission.sim.motion import OwnStops
from mission.service import core as c
from mission.traffic import release
from mission.traffic.execution import Delays, earliest, simulate
from mission.traffic.planning import runs_of
from tests.checks import check_trajectory
from tests.coreloop import CoreLoop
from tests.sites import traffic_site


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    site = load_site(traffic_site(tmp_path_factory.mktemp("corridor"), "corridor"))
    return site, plan_site(site)


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    site = load_site(traffic_site(tmp_path_factory.mktemp("crossing"), "crossing"))
    return site, plan_site(site)


def limit_of(plan, a: str, b: str) -> float:
    ra, rb = (plan.site.robot(r).radius for r in (a, b))
    return ra + rb + plan.site.config.planner.conflict_margin_m


def test_the_corridor_is_passed_one_robot_at_a_time(corridor):
    site, plan = corridor
    fleet = plan.fleet
    corridor_spaces = [sp for sp in fleet.spaces if 13.0 < sp.x < 21.0 and sp.robots == ("dog-1", "dog-2")]
    assert corridor_spaces, "the corridor is a space the two robots share"
    # dog-2 waits once, before the corridor, at a node of its own, for dog-1 (one wait, not many small ones)
    (wait,) = fleet.waits
    assert (wait.robot, wait.for_robots) == ("dog-2", ("dog-1",)) and is_via_node(wait.at) and wait.wait_s > 10.0
    dog2 = next(rp for rp in plan.robots if rp.robot.id == "dog-2")
    held = next(st for st in dog2.timed.stops if st.id == wait.at)
    assert held.x > 21.0 and held.wait_s == pytest.approx(wait.wait_s)  # east of the corridor's mouth: it has not entered
    # the robot comes to rest there under its limits: the route was cut and timed through it
    for rp in plan.robots:
        check_trajectory(rp.timed, site.limits(rp.robot.id))
        check_trajectory(rp.drive, site.limits(rp.robot.id))
        assert rp.duration_s == pytest.approx(rp.drive.duration_s + sum(w.wait_s for w in fleet.waits if w.robot == rp.robot.id))
    # what dog-2 is sent to drive has no wait in it: the base holds it, the clock does not (a wait is never driven twice)
    from mission.vda.orders import build_order

    _order, traj = build_order(dog2, plan.mission_id, 0, 1, "2026-12-17T00:00:00.000Z", site.config.site)
    assert traj.t[-1] == pytest.approx(dog2.drive.trajectory.t[-1]) and traj.t[-1] < dog2.timed.trajectory.t[-1] - wait.wait_s + 1e-6
    # every need names a node of the other robot, and the graph has no cycle
    sched = earliest(runs_of(plan.robots))
    assert sched.stuck == ()
    for rp in plan.robots:
        assert rp.duration_s == pytest.approx(sched.end_s(rp.robot.id), abs=2 * site.config.planner.dt)


def test_a_hold_is_shown_as_a_hold_not_as_a_stop(corridor):
    """plan.json's stops and ``patrol plan``'s table tell an inspection stop from a hold of the
    precedence: where it is, whom it waits for and how long the plan expects."""
    from mission.views.outputs import stop_table

    site, plan = corridor
    (wait,) = plan.fleet.waits
    doc = next(r for r in plan.to_dict()["robots"] if r["robot"] == "dog-2")
    kinds = [s["kind"] for s in doc["stops"]]
    assert kinds.count("hold") == 1 and kinds[-1] == "home" and set(kinds) == {"inspect", "hold", "home"}
    hold = next(s for s in doc["stops"] if s["kind"] == "hold")
    assert hold["id"] == wait.at and hold["hold"] == {"wait_s": wait.wait_s, "for": ["dog-1"], "spaces": list(wait.spaces)}
    assert hold["wait_s"] == pytest.approx(wait.wait_s) and "hold" not in next(s for s in doc["stops"] if s["kind"] == "inspect")
    rp = next(rp for rp in plan.robots if rp.robot.id == "dog-2")
    rows = stop_table(rp, plan.fleet)
    numbered = [r for r in rows if r[:3].strip()]
    points = [s["id"] for s in doc["stops"] if s["kind"] == "inspect"]
    assert [r.split()[1] for r in numbered] == points and [int(r.split()[0]) for r in numbered] == list(range(1, len(points) + 1))
    (held,) = [r for r in rows if r.split()[:2] != ["hold", "at"] and r.split()[0] == "hold"]  # (not a hold at its start)
    assert f"waits {wait.wait_s:.0f} s for dog-1" in held and f"at ({hold['x']:.1f}, {hold['y']:.1f}) m" in held and wait.at not in held
    assert rows[-1].split()[:2] == ["home", "dog-2:start"]


def test_same_inputs_same_precedence(corridor):
    site, plan = corridor
    again = plan_site(site)
    assert again.to_json() == plan.to_json()


def _random_delays(draw, runs, max_stop_s: float = 60.0):
    factor = {r.robot: draw(st.floats(0.2, 1.0)) for r in runs}
    stops = {r.robot: [(draw(st.floats(0.0, r.duration_s)), draw(st.floats(0.0, max_stop_s))) for _ in range(draw(st.integers(0, 2)))]
             for r in runs}
    return Delays(factor, stops)


@pytest.mark.parametrize("which", ["corridor", "crossing"])
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_no_delay_can_make_robots_meet_or_wait_for_each_other_for_ever(which, data, request):
    site, plan = request.getfixturevalue(which)
    runs = runs_of(plan.robots)
    out = simulate(runs, _random_delays(data.draw, runs), dt=0.1)
    assert not out.deadlock, out.finished
    margin = site.config.planner.conflict_margin_m
    for (a, b), (closest, limit) in out.closest.items():
        assert closest >= limit - margin / 2, (a, b, closest, limit)


@pytest.mark.parametrize("which", ["corridor", "crossing"])
def test_with_no_delay_the_patrol_takes_the_plans_time(which, request):
    """The mission service's core, robots that run as planned: they finish when the plan says."""
    site, plan = request.getfixturevalue(which)
    loop = CoreLoop(site, plan)
    assert loop.run(600.0, dt=0.1) and loop.ended().status == c.FINISHED
    for rp in plan.robots:
        arrived = rp.timed.stops[-1].eta_s  # (a robot is done once home: the last turn there is its own)
        assert abs(loop.finished_at[rp.robot.id] - arrived) <= 0.01 * arrived + 0.3, rp.robot.id
    assert all(closest >= limit_of(plan, a, b) - 0.1 for (a, b), closest in loop.closest.items())
    assert not loop.of_kind(c.Alarm)
    # every robot's every point inspected and taken once (the robots number their actions alike)
    taken = [(d.robot, d.reading.point) for d in loop.of_kind(c.Graded)]
    assert sorted(taken) == sorted((rp.robot.id, s) for rp in plan.robots for s in rp.stop_ids if s in loop.core.points)
    assert all(d.grade.status == "ok" for d in loop.of_kind(c.Graded))


@pytest.mark.long(15)
@pytest.mark.parametrize("which", ["corridor", "crossing"])
@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_the_service_keeps_late_and_stopping_robots_apart(which, data, request):
    """The service's core and simulated robots that run slower than planned and stop on their
    own (neither told to the service): no contact, and every patrol finishes."""
    site, plan = request.getfixturevalue(which)
    options = {}
    for rp in plan.robots:
        slow = data.draw(st.sampled_from([1.0, 1.5, 3.0]))
        stops = data.draw(st.one_of(st.none(), st.tuples(st.floats(15.0, 80.0), st.floats(5.0, 40.0), st.integers(0, 99))))
        options[rp.robot.id] = {"slow": slow, "stops": OwnStops(*stops) if stops else None}
    loop = CoreLoop(site, plan, **options)
    assert loop.run(3000.0, dt=0.25), "the patrol did not finish: a deadlock"
    assert loop.ended().status == c.FINISHED
    margin = site.config.planner.conflict_margin_m
    for (a, b), closest in loop.closest.items():
        assert closest >= limit_of(plan, a, b) - margin / 2, (a, b, closest)


def test_a_robot_held_behind_a_stopped_one_passes_first_after_a_while(corridor, monkeypatch):
    """dog-1, first through the corridor, stops on its own before it for 90 s: dog-2, held at the
    corridor's other end, is let through first once dog-1 has stood still for a while."""
    site, plan = corridor
    held = {}
    for switching in (True, False):
        if not switching:
            monkeypatch.setattr(release, "SWITCH_AFTER_S", 1e9)
        loop = CoreLoop(site, plan, **{"dog-1": {"stops": OwnStops.once(1.0, 90.0)}})  # (well before it is released into the corridor)
        assert loop.run(1000.0, dt=0.1)
        switched = [d for d in loop.of_kind(c.Note) if d.kind == "switched"]
        assert bool(switched) == switching, [(d.robot, getattr(d, "kind", "hold"), d.text) for d in loop.decisions if isinstance(d, (c.Note, c.Hold))]
        held[switching] = sum(float(d.text.split(" after ")[1].split(" s")[0]) for d in loop.of_kind(c.Note)
                              if d.kind == "released" and d.robot == "dog-2")
        assert all(closest >= limit_of(plan, a, b) - 0.1 for (a, b), closest in loop.closest.items())
    assert held[True] < held[False] - 30.0  # (without: it waited the whole stop and dog-1's way through)


def test_a_paused_robot_holds_exactly_those_that_pass_after_it(corridor):
    """The operator pauses dog-1 in the corridor: dog-2 is held at its gate by the precedence
    (no pause is sent to it) and goes on once dog-1, resumed, has left; nobody is held for a
    paused dog-2, whose way dog-1 no longer crosses."""
    site, plan = corridor
    loop = CoreLoop(site, plan)
    dog1 = next(rp for rp in plan.robots if rp.robot.id == "dog-1")
    in_corridor = next(t for t, x in zip(dog1.drive.trajectory.t, dog1.drive.trajectory.x) if x > 16.0)
    loop.run(in_corridor)
    out = loop.core.operator.pause(["dog-1"])
    assert [d.robot for d in out if isinstance(d, c.Instant)] == ["dog-1"]
    loop.deliver(out, loop.t)
    loop.run(loop.t + 60.0)
    assert loop.sims["dog-1"].paused_at is not None
    (hold,) = [d for d in loop.of_kind(c.Hold) if d.robot == "dog-2"]
    assert "dog-1 has not left" in hold.text
    assert not [d for d in loop.of_kind(c.Note) if d.kind == "released" and d.robot == "dog-2"]
    out = loop.core.operator.resume(["dog-1"])
    loop.deliver(out, loop.t)
    assert loop.run(loop.t + 600.0) and loop.ended().status == c.FINISHED
    assert [d for d in loop.of_kind(c.Note) if d.kind == "released" and d.robot == "dog-2"]
    assert all(closest >= limit_of(plan, a, b) - 0.1 for (a, b), closest in loop.closest.items())


def _robot_plan(plan, robot: str):
    return next(rp for rp in plan.robots if rp.robot.id == robot)


def _step_until(loop, cond, until: float, dt: float = 0.1) -> None:
    while not cond():
        assert loop.t < until, "the moment never came"
        loop.step(dt)


def test_a_route_update_keeps_the_others_out_of_the_base_a_robot_still_drives_before_it(corridor):
    """dog-2 is held before the corridor while dog-1 drives through it, its base already released
    beyond it (to E1). A route update for dog-2 then begins where each robot's base ends: dog-1
    still drives the rest of the corridor under its order before the update takes over, a
    stretch the update's precedence does not cover. dog-2 is not let into the corridor until
    dog-1 has got to where its update begins, and they never meet."""
    from mission.vda.orders import order_nodes

    site, plan = corridor
    loop = CoreLoop(site, plan)
    nodes = order_nodes(_robot_plan(plan, "dog-1"))
    _step_until(loop, lambda: loop.core.progress["dog-2"].held is not None and 14.0 < loop.sims["dog-1"].pose[0] < 20.0
                and nodes[loop.core.progress["dog-1"].through].x > 23.0, 200.0)
    points = [s for s in _robot_plan(plan, "dog-2").stop_ids if s in loop.core.points]
    update = loop.update([points[0]], ["dog-2"])
    assert dict(update.request.starts)["dog-1"].pose[0] > 23.0  # (dog-1's update begins beyond the corridor)
    assert loop.run(loop.t + 600.0, dt=0.1) and loop.ended().status == c.FINISHED
    margin = site.config.planner.conflict_margin_m
    assert loop.closest[("dog-1", "dog-2")] >= limit_of(plan, "dog-1", "dog-2") - margin / 2
    held = [d for d in loop.of_kind(c.Hold) if d.robot == "dog-2"]
    assert len(held) >= 2 and "dog-1 has not left" in held[1].text and held[1].at[0] > 23.0  # (at its update's start, before the corridor)


def test_a_robot_that_keeps_its_order_in_a_route_update_keeps_its_gates(corridor):
    """A route update for dog-2 while it is held before the corridor: dog-1 keeps its order, planned
    again with dog-2's so that the precedence covers both, and is held by its gates of it. The
    operator pauses dog-2 in the corridor: dog-1, back from the east room, waits for it at the
    corridor's mouth rather than driving in."""
    site, plan = corridor
    loop = CoreLoop(site, plan)
    _step_until(loop, lambda: loop.core.progress["dog-2"].held is not None, 200.0)
    points = [s for s in _robot_plan(plan, "dog-2").stop_ids if s in loop.core.points]
    update = loop.update([points[0]], ["dog-2"])
    assert dict(update.request.fixed).get("dog-1") and _robot_plan(update, "dog-1").gates
    _step_until(loop, lambda: loop.sims["dog-2"].pose[0] < 19.0, loop.t + 120.0)  # (in the corridor, westbound)
    loop.deliver(loop.core.operator.pause(["dog-2"]), loop.t)
    loop.run(loop.t + 90.0)
    (hold,) = [d for d in loop.of_kind(c.Hold) if d.robot == "dog-1"]
    assert "dog-2 has not left" in hold.text and loop.sims["dog-1"].pose[0] > 21.0
    loop.deliver(loop.core.operator.resume(["dog-2"]), loop.t)
    assert loop.run(loop.t + 600.0) and loop.ended().status == c.FINISHED
    assert loop.closest[("dog-1", "dog-2")] >= limit_of(plan, "dog-1", "dog-2") - 0.1


def test_a_refused_update_of_a_patrol_with_a_precedence_is_planned_again_at_once(corridor):
    """dog-2 refuses a route update (an orderUpdateError, as a vehicle reports one) while the
    patrol has a precedence: its refusal is its answer to the update, so the retry the core
    decides can begin at once. (It waited for an acknowledgement that never comes: 10 s, then
    the robot was dropped and its points lost.)"""
    from mission.service.updates import NotYet

    site, plan = corridor
    loop = CoreLoop(site, plan)
    _step_until(loop, lambda: loop.core.progress["dog-2"].held is not None, 200.0)
    sim = loop.sims["dog-2"]
    real = sim.accept_order

    def refuse_updates(order, t):
        if order.orderUpdateId > 0:
            sim._refuse("orderUpdateError", order, "refused for the test")
            return False
        return real(order, t)

    sim.accept_order = refuse_updates
    points = [s for s in _robot_plan(plan, "dog-2").stop_ids if s in loop.core.points]
    loop.update([points[0]], ["dog-2"])
    _step_until(loop, lambda: any(r.robot == "dog-2" for r in loop.of_kind(c.Refusal)), loop.t + 5.0)
    (refusal,) = [r for r in loop.of_kind(c.Refusal) if r.robot == "dog-2"]
    (retry,) = [d for d in loop.core.losses.after_refusal(refusal) if isinstance(d, c.Replan)]
    assert retry.retry_of == "dog-2"
    given_up = loop.t + 3.0  # (as the dispatcher does: tried again while a robot has not answered; dog-1 answers its own update)
    while True:
        try:
            again = loop.core.updates.begin(plan.mission_id, retry.points, list(retry.robots))
            break
        except NotYet as exc:
            if loop.t > given_up:
                pytest.fail(f"the retry waits for an answer the robot gave already: {exc}")
            loop.step(0.1)
    assert "dog-2" in again.starts
