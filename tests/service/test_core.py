"""mission.service.core, the service's pure core, without sockets: real plans (search, TOPP-RA)
on a generated site, simulated robots (mission.sim.motion.RobotSim) driving them in simulated time,
and every rule checked on the decisions it returns: stops reached, repeated and out-of-order
states, the finish, a silent and a lost robot, refusals, route updates, a resume."""

from __future__ import annotations

import pytest

from mission.site.loading import load_site
from mission.errors import PlanningError, RequestError
from mission.site.nodes import Node, is_start_node, is_via_node
from mission.planning.plan import plan_site
from mission.service import core as c
from mission.service.store import RobotRow
from mission.service.updates import NotYet
from mission.vda.orders import build_order, order_nodes
from tests.coreloop import NOW, Fleet, kinds, stops, without_precedence
from tests.sites import make_site
from transport.messages import timestamp


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return load_site(make_site(tmp_path_factory.mktemp("core"), points=4, robots=2))


@pytest.fixture(scope="module")
def plan(site):
    return without_precedence(plan_site(site))


def test_states_take_each_robot_through_its_stops_to_the_end(site, plan):
    fleet = Fleet(site, plan)
    robots = [rp.robot.id for rp in plan.robots]
    out = fleet.run(robots, max(rp.duration_s for rp in plan.robots) + 5.0)
    for rp in plan.robots:
        reached = [d.text.split(" ")[0] for d in kinds(out, c.Note) if d.kind == "reached" and d.robot == rp.robot.id]
        assert reached == [s for s in rp.stop_ids if not is_via_node(s)]  # every stop once, in order, the way home included
        assert [d.robot for d in kinds(out, c.ClearOrder)].count(rp.robot.id) == 1
        assert fleet.core.progress[rp.robot.id].finished
    assert sorted(d.robot for d in kinds(out, c.Finished)) == sorted(robots)
    assert kinds(out, c.Ended) == [c.Ended(plan.mission_id, c.FINISHED, "")]  # once, when the last robot is back
    assert fleet.core.finished(plan.mission_id) and fleet.core.busy(robots) == {}
    assert kinds(out, c.Refuse) == [] and kinds(out, c.Alarm) == []


def test_repeated_and_out_of_order_states_change_nothing(site, plan):
    fleet = Fleet(site, plan)
    rp = plan.robots[0]
    rid = rp.robot.id
    t_first = stops(rp)[0].eta_s + 0.1
    out = fleet.report(rid, t_first, header=10)
    assert [d.text.split(" ")[0] for d in kinds(out, c.Note)] == [stops(rp)[0].id] and kinds(out, c.Save)
    before = list(fleet.core.progress[rid].reached)
    assert fleet.report(rid, t_first + 1.0, header=10) == []  # the same headerId again: ignored, not refused
    assert fleet.report(rid, t_first + 1.0, header=9) == []  # an older one
    assert fleet.core.progress[rid].reached == before
    # a new connection (the robot restarted) counts afresh, without counting a stop twice
    st = fleet.state(rid, t_first + 2.0, header=1)
    assert kinds(fleet.core.state(rid, st, "other", NOW + t_first + 2.0), c.Record)
    assert fleet.core.progress[rid].reached == before


def test_a_state_in_another_robots_name_or_with_an_absurd_clock_is_refused(site, plan):
    fleet = Fleet(site, plan)
    a, b = (rp.robot.id for rp in plan.robots)
    st = fleet.state(b, 1.0)
    assert fleet.core.state(a, st, "conn", NOW + 1.0) == [c.Refuse(a, f"the body names patrol/{b}, the key is patrol/{a}'s")]
    st = fleet.state(a, 1.0).model_copy(update={"timestamp": "2099-01-01T00:00:00.000Z"})
    (refused,) = fleet.core.state(a, st, "conn", NOW + 1.0)
    assert isinstance(refused, c.Refuse) and "absurd" in refused.reason
    assert fleet.core.progress[a].last_state is None


def test_a_grace_period_started_again_ends_later_on_the_same_timer_and_a_stopped_one_never_ends():
    """``GraceTimers``: a state heard while the liveliness is gone moves the end of the grace
    later without a second timer; the timer that fires first waits out the rest. (Fake clock for
    the ends, real timers of a few milliseconds for the firing: nothing depends on how soon.)"""
    import queue

    from mission.service.adapter import GraceTimers

    now = [0.0]
    fired: queue.Queue = queue.Queue()
    timers = GraceTimers(0.01, lambda robot, timer: fired.put((robot, timer)), clock=lambda: now[0])
    timers.start("a")
    (first,) = timers.running.values()
    now[0] = 0.005
    timers.start("a")  # (a state: the period runs again from here, to 0.015)
    assert list(timers.running.values()) == [first]  # no second timer
    robot, timer = fired.get(timeout=30)
    assert (robot, timer) == ("a", first)
    now[0] = 0.01
    assert not timers.expired("a", timer) and "a" in timers  # not over yet: armed again for the rest
    robot, again = fired.get(timeout=30)
    assert again is not first and not timers.expired("a", first)  # the old timer no longer counts
    now[0] = 0.02
    assert timers.expired("a", again) and "a" not in timers  # over: the robot is lost
    timers.start("b")
    (b,) = timers.running.values()
    timers.stop("b")  # (its liveliness came back)
    assert "b" not in timers and not timers.expired("b", b)  # had it fired meanwhile, it would count for nothing
    timers.close()


def test_a_silent_robot_gets_its_grace_and_a_lost_one_hands_its_points_over(site, plan):
    fleet = Fleet(site, plan)
    (a, b) = (rp.robot.id for rp in plan.robots)
    core = fleet.core
    fleet.run([a, b], stops(plan.robots[0])[0].eta_s + 0.5)  # a has passed its first stop
    assert core.losses.alive(a, True, 10.0, in_grace=False) == [c.StopGrace(a)]
    out = core.losses.alive(a, False, 10.0, in_grace=False)
    assert out[0] == c.StartGrace(a) and out[1].kind == "robot silent"
    assert core.losses.alive(a, False, 10.0, in_grace=True) == []  # already waiting
    # a state heard meanwhile starts the grace again (lost: no liveliness and no state for 10 s); with its liveliness, stops it
    assert kinds(fleet.report(a, 30.0), c.StartGrace) and not kinds(fleet.report(a, 30.5), c.StopGrace)
    core.losses.alive(a, True, 10.0, in_grace=True)
    assert kinds(fleet.report(a, 31.0), c.StopGrace)
    core.losses.alive(a, False, 10.0, in_grace=False)
    out = core.losses.grace_over(a, 10.0)
    assert c.Save(a) in out and [d.kind for d in kinds(out, c.Note)] == ["robot lost"]
    (replan,) = kinds(out, c.Replan)
    assert replan == c.Replan(plan.mission_id, "all", (b,), why=f"robot {a} lost", then_home=a)
    assert core.losses.grace_over(a, 10.0) == []  # lost once
    # the update for b: every point not yet passed by either robot, from b's next node
    upd = core.updates.begin(plan.mission_id, "all", (b,))
    passed = {n.id for n in core.progress[a].reached} | {n.id for n in core.progress[b].reached}
    assert set(upd.starts) == {b} and set(upd.points) == {p.id for p in site.config.inspection} - passed - {upd.starts[b].node_id}
    # back in time: it follows its order again
    out = core.losses.alive(a, True, 10.0, in_grace=False)
    assert not core.progress[a].lost and [d.kind for d in kinds(out, c.Note)] == ["robot back"]


def test_the_only_robot_lost_leaves_the_mission_incomplete(site):
    one = plan_site(site, robots=[site.config.robots[0].id])
    fleet = Fleet(site, one)
    rid = one.robots[0].robot.id
    fleet.run([rid], 2.0)
    fleet.core.losses.alive(rid, False, 10.0, in_grace=False)
    out = fleet.core.losses.grace_over(rid, 10.0)
    (ended,) = kinds(out, c.Ended)
    assert ended.status == c.INCOMPLETE and f"robot {rid} lost and no other robot to take its points" in ended.note
    assert kinds(out, c.Replan) == []


def _refusing(fleet, rid, t, update_id, kind="orderError"):
    from transport.messages import Error, ErrorReference

    err = Error(errorType=kind, errorLevel="WARNING", errorDescription="no",
                errorReferences=(ErrorReference(referenceKey="orderId", referenceValue=fleet.core.progress[rid].order_id),
                                 ErrorReference(referenceKey="orderUpdateId", referenceValue=str(update_id))))
    st = fleet.state(rid, t).model_copy(update={"errors": (err,)})
    return fleet.core.state(rid, st, "conn", NOW + t)


def test_a_refused_order_drops_the_robot_and_a_refused_update_is_planned_again(site, plan):
    fleet = Fleet(site, plan)
    a, b = (rp.robot.id for rp in plan.robots)
    (refusal,) = kinds(_refusing(fleet, a, 1.0, 0), c.Refusal)
    assert (refusal.robot, refusal.update_id, refusal.kind) == (a, 0, "orderError")
    assert kinds(_refusing(fleet, a, 1.5, 0), c.Refusal) == []  # the same refusal is handled once
    out = fleet.core.losses.after_refusal(refusal)
    assert c.ClearOrder(a) in out and fleet.core.progress[a].dropped.startswith("refused its order (orderError")
    (replan,) = kinds(out, c.Replan)
    assert replan.robots == (b,) and replan.points == "all" and replan.then_home == "" and not replan.retry_of
    # a refused update (orderUpdateId > 0) of b: planned again from where it is, for b alone
    fleet.core.progress[b].update_id = 1
    (refusal,) = kinds(_refusing(fleet, b, 2.0, 1, "orderUpdateError"), c.Refusal)
    out = fleet.core.losses.after_refusal(refusal)
    (retry,) = kinds(out, c.Replan)
    assert retry.robots == (b,) and retry.retry_of == b and retry.points == fleet.core.outstanding([b])
    assert not refusal.overtaken and f"{b} rejected orderUpdateId 1" in kinds(out, c.Alarm)[0].text


def test_an_update_the_robot_overtook_is_planned_again_without_an_alarm(site, plan):
    """The robot reached the node an update stitches at while the update was on its way: it
    refuses it (the real simulator's rule), and the core plans it again from where the robot is,
    with a note and no alarm (the robot did nothing wrong)."""
    from mission.service.common import merged

    fleet = Fleet(site, plan)
    rp = plan.robots[0]
    rid, sim = rp.robot.id, fleet.sims[rp.robot.id]
    t = stops(rp)[0].eta_s + 0.5
    fleet.run([rid], t)
    upd = fleet.core.updates.begin(plan.mission_id, "all", [rid])
    new = plan_site(site, points=upd.points, robots=[rid], starts=upd.starts, mission_id=plan.mission_id)
    ids = fleet.core.dispatched(merged(plan, new), new.robots, True, NOW + t)
    order, _traj = build_order(new.robots[0], plan.mission_id, ids[rid], 1, timestamp(NOW + t), site.config.site)
    stitch = upd.starts[rid]
    late = next(n.depart_s for n in order_nodes(rp) if n.id == stitch.node_id) + 0.5  # it has left that node
    assert not sim.accept_order(order, late) and "update must start at the next node" in sim.errors[-1].errorDescription
    (refusal,) = kinds(fleet.report(rid, late), c.Refusal)
    assert refusal.overtaken and refusal.update_id == 1
    out = fleet.core.losses.after_refusal(refusal)
    assert kinds(out, c.Alarm) == []
    assert "it had passed the node the update starts at" in kinds(out, c.Note)[0].text
    (retry,) = kinds(out, c.Replan)
    assert retry.robots == (rid,) and retry.retry_of == rid
    # the retry starts past the node it overtook
    assert fleet.core.updates.begin(plan.mission_id, "all", [rid]).starts[rid].sequence_id > stitch.sequence_id


def test_route_updates_are_refused_naming_what_is_wrong(site, plan):
    fleet = Fleet(site, plan)
    a, b = (rp.robot.id for rp in plan.robots)
    with pytest.raises(RequestError, match="unknown mission_id 'nope'"):
        fleet.core.updates.begin("nope", "all", "all")
    with pytest.raises(RequestError, match="robot 'dog-9' is not in mission"):
        fleet.core.updates.begin(plan.mission_id, "all", ["dog-9"])
    with pytest.raises(NotYet, match="no robot of it can take an update now"):
        fleet.core.updates.begin(plan.mission_id, "all", "all")  # no robot has reported yet: soon, perhaps
    for rp in plan.robots:
        fleet.core.progress[rp.robot.id].lost = True
    with pytest.raises(PlanningError, match="no robot of it can take an update now") as info:
        fleet.core.updates.begin(plan.mission_id, "all", "all")  # all gone: never
    assert not isinstance(info.value, NotYet)
    for rp in plan.robots:
        fleet.core.progress[rp.robot.id].lost = False
    fleet.run([a], 1.0)
    upd = fleet.core.updates.begin(plan.mission_id, "all", "all")
    assert set(upd.starts) == {a}


def test_an_update_sets_the_stops_after_what_was_passed_and_counts_once_echoed(site, plan):
    fleet = Fleet(site, plan)
    rp = plan.robots[0]
    rid = rp.robot.id
    t = stops(rp)[0].eta_s + 0.5
    fleet.run([rid], t)
    upd = fleet.core.updates.begin(plan.mission_id, [s.id for s in stops(rp) if not is_start_node(s.id)][1:2], [rid])
    new = plan_site(site, points=upd.points, robots=[rid], starts=upd.starts, mission_id=plan.mission_id)
    ids = fleet.core.dispatched(plan, new.robots, True, NOW + t)
    prog = fleet.core.progress[rid]
    assert ids == {rid: 1} and prog.update_id == 1
    start = upd.starts[rid]
    assert prog.stops[: len(prog.reached)] == tuple(sorted(prog.reached, key=lambda n: n.seq))
    assert Node(start.node_id, start.sequence_id) in prog.stops and prog.stops[-1].id == new.robots[0].stop_ids[-1]
    # the robot's states still say update 0: finishing those would not finish the update
    assert not prog.finished


def test_a_resumed_core_takes_up_progress_and_counts_nodes_passed_while_it_was_down(site, plan):
    fleet = Fleet(site, plan)
    rp = plan.robots[0]
    rid = rp.robot.id
    fleet.run([rid], stops(rp)[0].eta_s + 0.5)
    prog = fleet.core.progress[rid]
    rows = [RobotRow(r, p.update_id, p.stops, tuple(p.reached), p.finished, p.lost)
            for r, p in fleet.core.progress.items() if p.order_id]
    again = c.ServiceCore(tuple((r.id, r.manufacturer) for r in site.config.robots))
    to_send = again.resumed(plan, NOW, rows)
    assert [x.robot.id for x in to_send] == [x.robot.id for x in plan.robots]
    assert again.progress[rid].reached == prog.reached
    # the service was down while the robot passed its second stop: the first state after counts it
    t = stops(rp)[1].depart_s + 0.1
    out = again.state(rid, fleet.state(rid, t), "conn", NOW + t)
    assert [d.text.split(" ")[0] for d in kinds(out, c.Note) if d.kind == "reached"] == [stops(rp)[1].id]


def test_an_order_waits_for_its_acknowledgement_from_when_it_went_out_not_from_when_it_was_decided(site, plan):
    """Orders go out one robot after another, after the record: a robot's update is resent only
    when ACK_TIMEOUT_S has passed since it was put on the link (``published``), and never before
    it went, however long that takes."""
    from mission.service.common import merged

    fleet = Fleet(site, plan)
    rp = plan.robots[0]
    rid = rp.robot.id
    t = stops(rp)[0].eta_s + 0.5
    fleet.run([rid], t)
    upd = fleet.core.updates.begin(plan.mission_id, "all", [rid])
    new = plan_site(site, points=upd.points, robots=[rid], starts=upd.starts, mission_id=plan.mission_id)
    ids = fleet.core.dispatched(merged(plan, new), new.robots, True, NOW + t, sent_now=False)
    # the robot's states (still of the update before) come for longer than the timeout: the update has not gone yet
    later = t + 2 * c.ACK_TIMEOUT_S
    assert kinds(fleet.report(rid, later), c.Resend) == []
    fleet.core.published(rid, plan.mission_id, ids[rid], NOW + later)
    assert kinds(fleet.report(rid, later + c.ACK_TIMEOUT_S - 0.5), c.Resend) == []
    (again,) = kinds(fleet.report(rid, later + c.ACK_TIMEOUT_S + 0.5), c.Resend)
    assert (again.robot, again.update_id) == (rid, ids[rid])
    # one said to have gone for another update, or another robot, changes nothing of it
    fleet.core.published(rid, plan.mission_id, ids[rid] - 1, NOW + later + 10.0)
    assert fleet.core.progress[rid].sent_at == NOW + later + c.ACK_TIMEOUT_S + 0.5
    # one never said to have gone (the dispatch failed after deciding it) is resent after UNSENT_WAIT_S, not waited for for ever
    prog = fleet.core.progress[rid]
    gone = later + 20.0
    prog.unsent, prog.sent_at, prog.resends = True, NOW + gone, 0
    assert kinds(fleet.report(rid, gone + c.UNSENT_WAIT_S - 0.5), c.Resend) == []
    assert kinds(fleet.report(rid, gone + c.UNSENT_WAIT_S + 0.5), c.Resend) and not prog.unsent
