"""A patrol that tells the truth, as properties of the service's pure core (``tests.world``):
random sequences of requests (new, and the same again), steps of time, cancels, pauses, robots
lost and back, refused orders, blockages, and states that come late, twice or stale; after
each, with every robot back and every mission run to its end:
- every point asked of a mission has exactly one outcome in it (a reading, or not-read with why);
- a mission is finished only when every point was read, incomplete or cancelled otherwise;
- no mission ends before the last state of each of its robots that finished;
- no stop counts as reached from another order's state, nor before the robot stood there;
- the record of every mission passes the audit's checks of the robots and the readings.

The examples hypothesis found are kept below as plain tests. ``PATROL_TRUTH_EXAMPLES`` sets
how many sequences a run draws (500 by default, in four shards of a quarter each, each its own
sequences); ``PATROL_TRUTH_RANDOM=1`` draws other ones
than the suite's fixed ones (a longer hunt: ``PATROL_TRUTH_EXAMPLES=5000 PATROL_TRUTH_RANDOM=1
pytest tests/service/test_truth.py``)."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.site.loading import load_site
from mission.planning.plan import plan_site
from mission.results.grading import NOT_READ
from mission.service import core as c
from tests.sites import make_site
from tests.world import NOW, World

EXAMPLES = int(os.environ.get("PATROL_TRUTH_EXAMPLES", "500"))
SHARDS = 4  # the sequences drawn in four tests of a quarter each, which the suite's workers run side by side


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    path = make_site(tmp_path_factory.mktemp("truth"), width=50.0, height=35.0, points=4, robots=2, measures=True)
    return load_site(path)


_PLANS: dict = {}


def remembered(site, **kw):
    """plan_site, remembered by its arguments (plans are values: the same arguments, the same plan)."""
    key = repr(sorted(kw.items()))
    if key not in _PLANS:
        try:
            _PLANS[key] = plan_site(site, **kw)
        except Exception as exc:  # (the same arguments fail the same way)
            _PLANS[key] = exc
    got = _PLANS[key]
    if isinstance(got, Exception):
        raise got
    return got


ROBOTS = ("dog-1", "dog-2")


def operations(point_ids):
    robot = st.sampled_from(ROBOTS)
    request = st.tuples(st.just("request"), st.one_of(st.just("all"), st.lists(st.sampled_from(point_ids), min_size=1, max_size=4, unique=True)),
                        st.one_of(st.just("all"), st.lists(robot, min_size=1, max_size=2, unique=True)))
    return st.one_of(
        request,
        st.just(("again",)),
        st.tuples(st.just("update"), st.integers(0, 3)),
        st.tuples(st.just("step"), st.integers(1, 25)),
        st.just(("cancel",)),
        st.tuples(st.just("pause"), robot),
        st.tuples(st.just("resume"), robot),
        st.tuples(st.just("lose"), robot),
        st.tuples(st.just("back"), robot),
        st.tuples(st.just("refuse"), robot),
        st.tuples(st.just("block"), st.integers(0, 50)),
        st.just(("unblock",)),
        st.tuples(st.just("late"), robot, st.integers(1, 5)),
        st.tuples(st.just("twice"), robot),
        st.tuples(st.just("stale"), robot),
    )


def run(site, ops) -> World:
    world = World(site, planner=remembered)
    for op in ops:
        world.do(op)
    assert world.settle(), f"missions not ended: {[m for m in world.core.plans if m not in world.core.ended]}"
    return world


def check(world: World) -> None:
    """The invariants of the module docstring."""
    assert world.faults == []
    graded = [d for _t, d in world.of_kind(c.Graded) if d.final]
    ended = {d.mission: (t, d) for t, d in world.of_kind(c.Ended)}
    assert len(ended) == len(world.of_kind(c.Ended)), "a mission ended twice"
    for mission in world.plans:
        asked = list(world.requested.get(mission, ()))
        last = {d.grade.point: d for d in graded if d.mission == mission}  # (a group's members are graded again as their sisters are read)
        assert sorted(last) == sorted(asked), f"{mission}: outcomes for {sorted(last)}, the points asked {sorted(asked)}"
        t_end, end = ended[mission]
        unread = [d for d in last.values() if d.grade.status == NOT_READ]
        if end.status == c.FINISHED:
            assert not unread, f"{mission} finished with {[d.grade.point for d in unread]} not read"
        elif end.status == c.INCOMPLETE:
            assert unread and all(d.grade.point in end.note for d in unread), end.note
        for d in unread:
            assert d.reading.reason, f"{mission}: {d.grade.point} not read, and no reason why"
        # no mission ends before the last state of each robot that finished it
        for rp in world.plans[mission].robots:
            rid = rp.robot.id
            done = [t for t, d in world.of_kind(c.Finished) if d.mission == mission and d.robot == rid]
            cancelled = any(d.mission == mission and d.robot == rid and d.kind == "cancelled" for _t, d in world.of_kind(c.Note))
            if not done or cancelled:  # (a cancelled robot stops where it is)
                continue
            order = world.plans[mission]
            final = order.robots[[r.robot.id for r in order.robots].index(rid)].stop_ids[-1]
            home = [t for t, o, node, _seq, ahead in world.truth[rid] if o.endswith("/" + rid) and o.startswith(mission) and node == final and not ahead]
            assert home and min(home) <= done[0] <= t_end, f"{mission}: {rid} finished at {done[0]}, its own states said it was home at {home[:1]}"
        assert world.audit_faults(mission) == [], mission


@pytest.mark.long(25)
@pytest.mark.parametrize("shard", range(SHARDS))  # (hypothesis keys each shard by its test id: other sequences in each)
@settings(max_examples=-(-EXAMPLES // SHARDS), deadline=None, suppress_health_check=[HealthCheck.too_slow],
          derandomize=os.environ.get("PATROL_TRUTH_RANDOM") is None)  # (the same sequences every run, unless asked for others)
@given(data=st.data())
def test_every_point_ends_with_one_outcome_and_every_record_audits(site, shard, data):
    point_ids = [p.id for p in site.config.inspection]
    first = data.draw(st.tuples(st.just("request"), st.just("all"), st.just("all")))
    ops = [first, *data.draw(st.lists(operations(point_ids), max_size=10))]
    check(run(site, ops))


# --- what hypothesis found, kept --------------------------------------------------------------------
def test_the_same_request_again_is_finished_only_once_driven(site):
    """The measured case: the same points and robots asked for again right after the first
    patrol ended; the robot still names its finished order's last node."""
    world = run(site, [("request", "all", ["dog-1"]), ("step", 400), ("again",), ("stale", "dog-1"), ("step", 3)])
    first, second = sorted(world.plans, key=lambda m: world.started[m])
    ends = {d.mission: t for t, d in world.of_kind(c.Ended)}
    drove = world.plans[second].robots[0].duration_s
    assert ends[second] - (world.started[second] - NOW) >= 0.95 * drove  # (not at its dispatch: once driven)
    assert {d.status for _t, d in world.of_kind(c.Ended)} == {c.FINISHED}
    check(world)


def test_a_robot_lost_that_drove_on_and_refused_the_way_home_still_ends_its_mission(site):
    """Lost while it drove on unheard (it finished its order meanwhile): back, it refuses the
    update that would send it home from where it was lost (it is past it); the retry, though it
    only leads home, is sent, so that its state echoes an update it took and the mission ends.
    Before, the core also indexed past the end of the update's nodes with the old order's last node."""
    check(run(site, [("request", "all", "all"), ("step", 2), ("lose", "dog-1"), ("step", 19)]))


def test_a_resume_sent_while_the_robot_was_unheard_is_sent_again_until_it_says_so(site):
    """A blockage with no way around pauses the robot before it; its link goes down; the
    blockage is cleared, and the resume it brings is lost on the way (instant actions have no
    cache). Back, the robot still stands paused: the resume goes again, and the patrol ends."""
    world = run(site, [("request", "all", "all"), ("block", 0), ("lose", "dog-1"), ("unblock",)])
    assert [d for _t, d in world.of_kind(c.Note) if d.kind == "instant action resent"]
    check(world)


def test_after_a_cancel_at_the_start_an_order_driven_before_its_first_state_still_finishes(site):
    """Cancelled where they stood (at home), then a patrol of one point: the other robot's
    order only leads home, and it is done before its first state lists a node; its state
    reports every action of the order done (it has none), so it finishes."""
    check(run(site, [("request", "all", "all"), ("cancel",), ("step", 1), ("request", ["T1-rear"], "all")]))


def test_a_robot_unheard_from_the_start_that_drove_its_order_meanwhile_audits(site):
    """Its link down before its first state; lost, its points handed over; back after it drove
    its whole order unheard: the nodes it passed between two states count (for the service and
    for the audit alike)."""
    check(run(site, [("request", "all", "all"), ("lose", "dog-2"), ("step", 4), ("step", 25)]))


def test_an_operator_update_that_drops_the_point_a_robot_is_driving_to(site):
    """The point dropped is the one the update stitches at: the robot drives to it anyway and
    reads it, so it is an outcome of the mission after all."""
    check(run(site, [("request", "all", "all"), ("step", 1), ("update", 1)]))
