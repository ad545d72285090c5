"""A route update of one robot that yields to the others (mission.traffic.yielding and the
service's core, no sockets): the others keep their orders exactly (no order update but base
extensions), and the updated robot never comes closer to them than the precedence allows,
on the corridor (two robots, one narrow passage) and the crossroads (three robots), the
update asked at several moments and with robots running late."""

from __future__ import annotations

import numpy as np
import pytest

from mission.service import core as c
from mission.traffic.spaces import path_of
from mission.traffic.yielding import Remaining, kept_needs, waits_for_held, yield_gates
from tests.coreloop import CoreLoop
from tests.traffic.test_precedence import corridor, crossing  # noqa: F401  (the two small sites, planned once)


def limit_of(site, a: str, b: str) -> float:
    return site.robot(a).radius + site.robot(b).radius + site.config.planner.conflict_margin_m


def line(robot: str, x0: float, x1: float, y: float, radius: float = 0.4):
    xs = np.linspace(x0, x1, int(abs(x1 - x0) / 0.1) + 1)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), 0.0))])
    return path_of(robot, radius, s, xs, np.full_like(xs, y))


def test_a_yielding_route_waits_before_each_stretch_near_another_until_it_is_past():
    """A route along y = 0 from x = 0 to 20 crosses another's at x = 10 (that one along x = 10,
    its nodes every 2 m): one gate, before the crossing and out of reach of the other's route,
    waiting for the other's first node past the crossing. Beginning in the other's way, it
    passes first and the other is held at its last node before; so too where the other ends its
    route at the crossing (it would park in the way); where the other is released past that
    node, or has parked, it cannot be done."""
    route = line("a", 0.0, 20.0, 0.0)
    ys = np.linspace(-10.0, 10.0, 201)
    other = path_of("b", 0.4, ys - ys[0], np.full_like(ys, 10.0), ys)
    nodes = np.arange(0.0, 20.1, 2.0)
    speed = lambda s: 1.0  # noqa: E731
    limit = 0.4 + 0.4 + 0.2
    gates, holds = yield_gates(route, speed, 0.5, [Remaining("b", other, 0.0, nodes)], 0.2)
    ((s_gate, ((robot, node, _space),)),) = gates
    assert holds == () and robot == "b" and nodes[node] >= 10.0 + limit  # (b past the crossing and out of reach)
    assert s_gate <= 10.0 - limit - 1.0 ** 2 / (2 * 0.5) + 1e-6  # (a stands clear, having braked)
    gates, ((held, at, mark, _sp),) = yield_gates(line("a", 10.0, 20.0, 0.0), speed, 0.5, [Remaining("b", other, 0.0, nodes)], 0.2)
    assert gates == () and held == "b" and nodes[at] <= 10.0 - limit and mark >= limit  # (b waits before a has left)
    assert yield_gates(line("a", 10.0, 20.0, 0.0), speed, 0.5, [Remaining("b", other, 0.0, nodes, through=5)], 0.2) is None
    ends = path_of("b", 0.4, ys[:101] - ys[0], np.full(101, 10.0), ys[:101])  # (b ends at the crossing: it would park in a's way)
    gates, ((held, at, mark, _sp),) = yield_gates(route, speed, 0.5, [Remaining("b", ends, 0.0, nodes[:6])], 0.2)
    assert gates == () and held == "b" and 10.0 - nodes[at] >= limit  # (b waits out of a's reach, a passes first)
    assert mark >= 10.0 + limit - 0.1 + 1e-9  # (until a is past its parking place by the limit, to a sample)
    assert yield_gates(route, speed, 0.5, [Remaining("b", ends, 0.0, nodes[:6], first=5)], 0.2) is None  # (parked already)
    assert yield_gates(route, speed, 0.5, [Remaining("b", ends, 0.0, nodes[:6], through=5)], 0.2) is None  # (released to its end)


def test_a_gate_before_a_hold_is_kept_only_where_it_does_not_wait_for_the_one_held():
    """a's new route (y = 0, x from 0 to 30) crosses b's at x = 5 (a gate before it, for b past
    the crossing) and passes where c parks (c's route ends at (20, 0): c held before it until
    a is by). The gate comes before c's hold is let go: it is kept while b's way past the
    crossing needs nothing of c beyond where c waits, and not where b's own gate waits for c
    further on (b would wait for c, c for a, a for b). Without the others' gates, no gate may
    come before a mark, as before."""
    route = line("a", 0.0, 30.0, 0.0)
    ys = np.linspace(-10.0, 10.0, 201)
    b = path_of("b", 0.4, ys - ys[0], np.full_like(ys, 5.0), ys)
    c = path_of("c", 0.4, ys[:101] - ys[0], np.full(101, 20.0), ys[:101])
    nodes = np.arange(0.0, 20.1, 2.0)
    others = [Remaining("b", b, 0.0, nodes), Remaining("c", c, 0.0, nodes[:6])]
    speed = lambda s: 1.0  # noqa: E731
    assert yield_gates(route, speed, 0.5, others, 0.2) is None
    gates, ((held, at, _mark, _sp),) = yield_gates(route, speed, 0.5, others, 0.2, gates={})
    ((s_gate, ((robot, node, _space),)),) = gates
    assert robot == "b" and s_gate < 5.0 and held == "c" and 10.0 - nodes[at] >= 1.0
    assert yield_gates(route, speed, 0.5, others, 0.2, gates={"b": {0: [("c", 5, "S1")]}}) is None
    assert yield_gates(route, speed, 0.5, others, 0.2, gates={"b": {0: [("c", at, "S1")]}}) is not None  # (c gets there first)


def test_a_need_waits_for_the_held_through_the_others_gates():
    assert not waits_for_held({"b": 3}, {}, {"b": 5}, {}, "a")  # (b gets to 3 before it waits at 5)
    assert waits_for_held({"b": 6}, {}, {"b": 5}, {}, "a")
    through_c = {"c": {2: [("b", 7, "S1")]}}
    assert waits_for_held({"c": 4}, through_c, {"b": 5}, {}, "a")  # (c waits at 2 for b past where b waits)
    assert not waits_for_held({"c": 2}, through_c, {"b": 5}, {}, "a")  # (c's gate at 2 stands after node 2)
    assert not waits_for_held({"c": 4}, through_c, {"b": 5}, {"c": 4}, "a")  # (c is there already)
    assert not waits_for_held({"c": 4}, {"c": {1: [("a", 9, "S2")]}}, {"b": 5}, {}, "a")  # (a need on a itself: met)
    assert waits_for_held({"d": 3}, {"d": {0: [("c", 3, "S3")]}, **through_c}, {"b": 5}, {}, "a")  # (d for c for b)


def test_the_kept_robots_needs_on_the_old_route_follow_it_to_the_update_or_go():
    gates = {3: [("a", 2, "S1"), ("c", 4, "S2")], 7: [("a", 9, "S3")]}
    assert kept_needs(gates, "a", 5, {"S1": 1, "S3": 8}) == {3: [("a", 0, "S1"), ("c", 4, "S2")]}
    assert kept_needs(gates, "a", 5, {"S3": 4}) == {3: [("a", 0, "S1"), ("c", 4, "S2")], 7: [("a", 0, "S3")]}  # (inside S3 there)
    # a yielding update's space (no passage: where a's route entered it is not known) beyond the
    # stitch: a may drive through it on the rest of its base, so the need waits for a's update
    # (before, it was dropped, and the other drove into a on its way to the stitch: a review's
    # random search, two robots 0.70 m apart on the corridor and 0.02 m on the crossroads)
    assert kept_needs({7: [("a", 9, "Y1")]}, "a", 5, {}) == {7: [("a", 0, "Y1")]}


def _points_of(plan, rid: str, core) -> list:
    rp = next(rp for rp in plan.robots if rp.robot.id == rid)
    return [s for s in rp.stop_ids if s in core.points]


@pytest.mark.parametrize("which, rid, after_s, slow", [
    ("corridor", "dog-1", 30.0, {}),
    ("corridor", "dog-1", 40.0, {"dog-2": {"slow": 1.6}}),
    ("corridor", "dog-2", 5.0, {}),
    ("corridor", "dog-2", 20.0, {"dog-1": {"slow": 1.4}}),
    ("crossing", "dog-2", 5.0, {}),
    ("crossing", "dog-2", 25.0, {"dog-3": {"slow": 1.5}}),
    ("crossing", "dog-2", 40.0, {"dog-1": {"slow": 1.3}}),
])
def test_a_one_robot_update_yields_to_the_others_who_keep_their_orders(which, rid, after_s, slow, request):
    site, plan = request.getfixturevalue(which)
    loop = CoreLoop(site, plan, **slow)
    loop.run(after_s)
    before = {rp.robot.id: rp for rp in loop.core.plans[plan.mission_id].robots}
    points = [p for p in _points_of(plan, rid, loop.core) if p in loop.core.outstanding([rid])]
    assert loop.update(points, [rid], alone=True) is not None
    extended = lambda r: sum(1 for d in loop.decisions if isinstance(d, c.Extend) and d.robot == r)  # noqa: E731
    at_update = {r: (loop.core.progress[r].update_id, extended(r)) for r in before}
    after = {rp.robot.id: rp for rp in loop.core.plans[plan.mission_id].robots}
    assert after[rid] is not before[rid] and after[rid].gates  # (its new route, with the gates of its yielding)
    assert loop.run(loop.t + 900.0) and loop.ended().status == c.FINISHED
    margin = site.config.planner.conflict_margin_m
    for (a, b), d in loop.closest.items():
        assert d >= limit_of(site, a, b) - margin / 2, (a, b, d)
    for other in before:
        if other != rid:
            assert after[other] is before[other]  # (its order, its nodes and trajectory, as they were)
            # no order update but its base extended: its orderUpdateId grew by its extensions alone
            assert loop.core.progress[other].update_id - at_update[other][0] == extended(other) - at_update[other][1]


@pytest.mark.parametrize("which, rid, after_s, passed_gates", [("corridor", "dog-2", 5.0, False), ("crossing", "dog-2", 25.0, True)])
def test_a_yielding_robot_that_stops_before_its_update_begins_still_holds_the_others_out(which, rid, after_s, passed_gates, request):
    """Cancelled (or dropped) before it reaches the node its update begins at, the updated robot
    stands on its old route, maybe in a space the others wait at: each need of theirs on it that
    it has not passed stays unmet (an operator frees it), as before its update; a gate it had
    let through already stays let through (it left those spaces behind)."""
    import copy
    from dataclasses import replace

    from mission.traffic import release as tr

    site, plan = request.getfixturevalue(which)
    loop, mid = CoreLoop(site, plan), plan.mission_id
    loop.run(after_s)
    old, old_where = copy.deepcopy(loop.core.passage.missions[mid]), loop.core.passage.where(mid, loop.t)
    let_through = {(o, k) for o, g in old.gates.items() if o != rid for k, ns in g.items()
                   if any(n[0] == rid for n in ns) and all(old_where[rid].reached >= n[1] for n in ns if n[0] == rid)}
    points = [p for p in _points_of(plan, rid, loop.core) if p in loop.core.outstanding([rid])]
    assert loop.update(points, [rid], alone=True) is not None
    pre, where = loop.core.passage.missions[mid], loop.core.passage.where(mid, loop.t)
    assert where[rid].reached < 0  # (not yet at its update's first node)
    stopped = {**where, rid: replace(where[rid], out="stopped")}
    needs = [n for o, g in pre.gates.items() if o != rid for ns in g.values() for n in ns if n[0] == rid]
    assert needs and not any(tr.met(pre, n, stopped) for n in needs), needs
    assert bool(let_through) == passed_gates  # (on the crossroads dog-2 has let two of dog-3's gates through by then)
    for o, k in let_through:
        assert all(tr.met(pre, n, stopped) for n in pre.gates.get(o, {}).get(k, ()) if n[0] == rid), (o, k, pre.gates[o].get(k))


@pytest.mark.parametrize("which", ["corridor", "crossing"])
def test_a_yielding_update_of_a_robot_on_its_way_home_is_sent(which, request):
    """A blockage across the way home of a robot with no point left: its yielding update has no
    stop to add, but its gates are the whole point of it, so it goes out."""
    from dataclasses import replace

    from mission.planning.plan import plan_site
    from mission.service.passage import may_yield, yield_gates

    site, plan = request.getfixturevalue(which)
    loop, mid = CoreLoop(site, plan), plan.mission_id
    core = loop.core
    while mid not in core.ended and loop.t < 900.0:
        loop.step(0.2)
        going_home = [r for r, p in sorted(core.progress.items()) if p.mission == mid and not p.finished and p.sent_at is None
                      and not core.outstanding([r]) and may_yield(core, mid, r)]
        for rid in going_home:
            upd = core.updates.begin(mid, [], [rid], alone=True)
            alone = plan_site(site, points=upd.points, robots=[rid], starts=upd.starts, mission_id=mid, fixed={})
            rp = yield_gates(core, mid, alone.robots[0])
            core.updates.planned(upd.starts)
            if rp is not None and rp.gates:
                assert core.updates.worth_sending(replace(alone, robots=(rp,))) == (rp,)
                return
    pytest.fail(f"no robot of the {which} went home with a yielding update to send")


def test_an_update_yields_only_onto_the_route_the_precedence_holds_of_its_robot(corridor):
    """An update stitched at a node the precedence's route of the robot does not have (it holds
    another route of it) cannot be made to yield: None, and every robot is planned again."""
    from dataclasses import replace

    from mission.planning.plan import plan_site
    from mission.service.passage import yield_gates

    site, plan = corridor
    loop, mid = CoreLoop(site, plan), plan.mission_id
    loop.run(30.0)
    core = loop.core
    points = [p for p in _points_of(plan, "dog-1", core) if p in core.outstanding(["dog-1"])]
    upd = core.updates.begin(mid, points, ["dog-1"], alone=True)
    alone = plan_site(site, points=upd.points, robots=["dog-1"], starts=upd.starts, mission_id=mid, fixed={})
    rp = alone.robots[0]
    assert yield_gates(core, mid, rp) is not None  # (onto its route: it yields)
    held = {n.seq for n in core.passage.missions[mid].nodes["dog-1"]}
    elsewhere = replace(rp, start=replace(rp.start, sequence_id=max(held) + 2))
    assert yield_gates(core, mid, elsewhere) is None
    core.updates.planned(upd.starts)


def test_where_the_update_cannot_yield_every_robot_is_planned_again(crossing):
    """On the crossroads dog-1 begins next to dog-3's home, in its way: its update alone cannot
    be kept apart from dog-3's route as it is (None: the dispatcher then plans them all again,
    as here), and the patrol still ends with no contact."""
    site, plan = crossing
    loop = CoreLoop(site, plan)
    loop.run(10.0)
    points = loop.core.outstanding(["dog-1"])
    assert loop.update(points, ["dog-1"], alone=True) is None
    update = loop.update(points, ["dog-1"])
    assert dict(update.request.fixed)  # (the others planned again with it)
    assert loop.run(loop.t + 900.0) and loop.ended().status == c.FINISHED
    margin = site.config.planner.conflict_margin_m
    assert all(d >= limit_of(site, a, b) - margin / 2 for (a, b), d in loop.closest.items())


def test_a_restarted_service_takes_up_the_precedence_of_a_yielding_update_as_it_was(corridor):
    """The service keeps with a yielding update's revision what it needs of the precedence
    (``passage.snapshot``); re-planned from its stored requests (``passage.restored``), a
    restarted core has every robot's gates, the updated robot's nodes and the passages as the
    running one had them."""
    import json

    from mission.planning.plan import plan_request
    from mission.service.passage import restored, snapshot

    site, plan = corridor
    loop = CoreLoop(site, plan)
    loop.run(30.0)
    before = loop.core.plans[plan.mission_id]
    update = loop.update(loop.core.outstanding(["dog-1"]), ["dog-1"], alone=True)
    live = loop.core.passage.missions[plan.mission_id]
    doc = json.loads(json.dumps(snapshot(live, update.robots[0])))  # (as the durable state keeps it)
    again = restored(before, plan_request(site, update.request.to_dict(), mission_id=plan.mission_id), doc)
    core = c.ServiceCore(tuple((r.id, r.manufacturer) for r in site.config.robots), release_s=site.config.planner.release_ahead_s,
                         points={p.id: p for p in site.config.inspection})
    core.resumed(again, 0.0, [loop.core.row(r) for r in ("dog-1", "dog-2")], whole=True)
    taken = core.passage.missions[plan.mission_id]
    as_lists = lambda pre: {r: {k: [tuple(n) for n in ns] for k, ns in g.items() if ns} for r, g in pre.gates.items()}  # noqa: E731
    assert as_lists(taken) == as_lists(live) and any(live.gates["dog-1"].values())
    assert taken.nodes["dog-1"] == live.nodes["dog-1"] and set(taken.passages) == set(live.passages)


def _replayed(site, plan, slow, updates, until_s: float = 900.0):
    """A patrol on ``plan`` with the route updates ``updates`` ((mission seconds, points,
    robot, between_s), asked alone; where one cannot yield, every robot planned again, as the
    dispatcher does) at those moments, run to its end: the core loop."""
    loop = CoreLoop(site, plan, **slow)
    for at_s, points, rid, between_s in updates:
        loop.run(at_s)
        if loop.update(points, [rid], alone=True, between_s=between_s) is None:
            loop.update(points, [rid])
    assert loop.run(loop.t + until_s) and loop.ended().status == c.FINISHED
    return loop


def test_a_yielding_update_keeps_a_kept_robot_waiting_for_its_first_node_in_a_space_with_no_passage(corridor):
    """dog-2's yielding update (23 s), then dog-1's (37 s, dog-1 running 1.5 times slower than
    planned): dog-2's need on dog-1 in a space of dog-2's own yielding update (no passage kept
    of it) waits for dog-1's update's first node, not dropped (before: 0.28 m apart at 40.7 s;
    a review's random search over the pure core, seed 3001)."""
    site, plan = corridor
    loop = _replayed(site, plan, {"dog-1": {"slow": 1.5}}, [(22.8, ["W1"], "dog-2", 0.5), (37.1, ["E2"], "dog-1", 0.0)])
    margin = site.config.planner.conflict_margin_m
    for (a, b), d in loop.closest.items():
        assert d >= limit_of(site, a, b) - margin / 2, (a, b, d)


def test_a_robot_not_yet_on_its_plan_when_all_are_planned_again_keeps_the_others_out_of_what_it_still_drives(corridor):
    """dog-1's yielding updates (7 s, 15 s) both begin at the end of its base, well ahead: it
    still drives the base of its first order east along the corridor. At 20 s dog-2's update
    cannot yield and every robot is planned again; dog-1 has not reached its plan's first node,
    so what it still drives to it (x = 18 to 23.6) is the kept lead-in of the update that sent
    that plan, from where it now is (``Passage.leads``), not nothing: dog-2, planned from
    x = 24.1, waits before it drives west (before, they met head-on, 0.23 m apart at 24.7 s;
    a review's random search over the pure core, seed 3016)."""
    site, plan = corridor
    loop = _replayed(site, plan, {"dog-2": {"slow": 1.0}},
                     [(6.75, ["E1"], "dog-1", 0.5), (14.85, ["E1"], "dog-1", 2.0), (20.25, ["W1"], "dog-2", 0.0), (30.05, [], "dog-1", 0.0)])
    margin = site.config.planner.conflict_margin_m
    for (a, b), d in loop.closest.items():
        assert d >= limit_of(site, a, b) - margin / 2, (a, b, d)


@pytest.mark.parametrize("slow, updates, seed", [
    ({"dog-2": {"slow": 2.0}, "dog-3": {"slow": 1.5}},
     [(33.95, ["SE"], "dog-1", 0.0), (62.55, ["SW", "W1"], "dog-3", 0.0), (76.15, ["NW", "N1"], "dog-2", 0.0),
      (105.75, ["NW", "N1"], "dog-2", 0.0), (128.75, [], "dog-3", 0.5)], 2018),
    ({"dog-1": {"slow": 2.0}, "dog-2": {"slow": 1.5}},
     [(32.95, ["W1"], "dog-3", 0.0), (52.95, ["W1"], "dog-3", 0.0), (94.95, ["W1"], "dog-3", 0.0)], 2024),
])
def test_on_the_crossroads_a_robot_on_an_earlier_orders_base_keeps_the_others_out_of_it_when_all_are_planned_again(
        crossing, slow, updates, seed):
    """Updates that cannot yield, every robot planned again while one robot still drives the base
    of an order before its plan's (a review's random search over the pure core, seeds 2018 and
    2024: before, 0.12 m apart at 237 s and 1.01 m at 57 s, the radii and margin being 1.3 m)."""
    site, plan = crossing
    loop = _replayed(site, plan, slow, updates)
    margin = site.config.planner.conflict_margin_m
    for (a, b), d in loop.closest.items():
        assert d >= limit_of(site, a, b) - margin / 2, (seed, a, b, d)


def test_where_the_reference_has_two_robots_in_a_space_at_once_the_one_there_first_passes_first(crossing):
    """dog-1's update at 31 s cannot yield and every robot is planned again: dog-1 then drives
    home west along the road dog-3 takes west from its start, and the reference, which cannot
    keep dog-3 clear of where dog-1 parks, has them in that stretch at once. The one the
    reference has there first (dog-3) passes first and dog-1 waits before it (before, no order
    was made: 0.23 m apart at 174 s; a review's random search over the pure core, seed 2070)."""
    site, plan = crossing
    loop = _replayed(site, plan, {"dog-1": {"slow": 1.0}, "dog-2": {"slow": 1.2}}, [(31.15, ["NE"], "dog-1", 2.0)])
    margin = site.config.planner.conflict_margin_m
    for (a, b), d in loop.closest.items():
        assert d >= limit_of(site, a, b) - margin / 2, (a, b, d)
