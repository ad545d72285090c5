"""mission.vda.reports, the rules for what the service believes of a robot's reports, without
sockets: the key's robot, absurd timestamps, headerIds per connection, twins, and progress
reconciled from lastNodeSequenceId."""

from __future__ import annotations

import time

from mission.site.nodes import Node
from mission.vda.reports import FRESH_S, MAX_HEADER_JUMP, QUIET_S, StateGate, reached_nodes
from transport.messages import timestamp

NOW = 1_800_000_000.0
STAMP = timestamp(NOW)


def gate():
    return StateGate("dog-1", "patrol")


def test_the_robot_is_the_keys_robot():
    v = gate().admit("dog-2", "patrol", 1, STAMP, "a", NOW)
    assert not v.take and v.refused and "names patrol/dog-2" in v.reason
    v = gate().admit("dog-1", "acme", 1, STAMP, "a", NOW)
    assert not v.take and v.refused
    assert gate().admit("dog-1", "patrol", 1, STAMP, "a", NOW).take


def test_absurd_and_unreadable_timestamps_are_refused():
    g = gate()
    for stamp in ("9999-12-31T23:59:59.999Z", "1970-01-01T00:00:00.000Z", "yesterday", timestamp(NOW + 3600)):
        v = g.admit("dog-1", "patrol", 1, stamp, "a", NOW)
        assert not v.take and v.refused, stamp
    assert g.admit("dog-1", "patrol", 1, timestamp(NOW - 30), "a", NOW).take  # a robot's clock a little behind


def test_a_poisoned_header_id_does_not_blind_the_gate_to_later_states():
    g = gate()
    assert g.admit("dog-1", "patrol", 10, STAMP, "a", NOW).take
    poison = g.admit("dog-1", "patrol", 2 ** 62, STAMP, "a", NOW)
    assert not poison.take and poison.refused and "jumps" in poison.reason
    assert g.admit("dog-1", "patrol", 11, STAMP, "a", NOW + 0.1).take  # the real robot goes on
    # a big but possible step right after the robot's last state: a second source, an alarm at
    # once, until it has been silent QUIET_S; after an outage (the stream silent meanwhile) it is taken
    ahead = g.admit("dog-1", "patrol", 11 + MAX_HEADER_JUMP, STAMP, "a", NOW + 0.2)
    assert not ahead.take and "two sources" in ahead.alarm
    assert g.admit("dog-1", "patrol", 12, STAMP, "a", NOW + 0.3).doubt
    assert g.admit("dog-1", "patrol", 13, STAMP, "a", NOW + 0.3 + QUIET_S).trusted_again
    assert g.admit("dog-1", "patrol", 13 + MAX_HEADER_JUMP, STAMP, "a", NOW + 0.3 + QUIET_S + FRESH_S).take


def test_repeats_are_ignored_not_refused_and_a_new_connection_counts_afresh():
    g = gate()
    assert g.admit("dog-1", "patrol", 500, STAMP, "a", NOW).take
    v = g.admit("dog-1", "patrol", 500, STAMP, "a", NOW + 0.1)
    assert not v.take and not v.refused
    assert not g.admit("dog-1", "patrol", 499, STAMP, "a", NOW + 0.2).take
    # the robot restarted: a new Zenoh session, headerIds from 1 again
    assert g.admit("dog-1", "patrol", 1, STAMP, "b", NOW + 10).take
    assert g.admit("dog-1", "patrol", 2, STAMP, "b", NOW + 10.1).take


def test_an_online_message_starts_the_count_afresh_on_the_same_connection():
    g = gate()
    assert g.admit("dog-1", "patrol", 900, STAMP, "router", NOW).take
    assert not g.admit("dog-1", "patrol", 3, STAMP, "router", NOW + 1).take  # restarted, seen through one router
    g.new_connection("router")
    assert g.admit("dog-1", "patrol", 4, STAMP, "router", NOW + 1.1).take


def test_two_robots_with_one_id_raise_one_alarm():
    g = gate()
    alarms = []
    for k in range(10):  # two sessions, interleaved, both as dog-1
        for conn in ("a", "b"):
            v = g.admit("dog-1", "patrol", k + 1, STAMP, conn, NOW + k * 0.1)
            alarms.append(v.alarm)
    raised = [a for a in alarms if a]
    assert len(raised) == 1 and "two robots report as dog-1" in raised[0]


def test_a_forged_stream_beside_the_robots_own_is_a_doubt_at_once_for_as_long_as_it_lasts():
    """Finding 6: a copy of the robot's state 5000 ahead in headerId, every 0.3 s, through one
    bridge (one connection): the alarm comes on the robot's next state, nothing of either stream
    is taken while both go on, and once the forger has been silent for QUIET_S the robot's own
    stream is taken again (and said so)."""
    g, t = gate(), NOW
    assert g.admit("dog-1", "patrol", 100, STAMP, "bridge", t).take
    forged = g.admit("dog-1", "patrol", 5100, STAMP, "bridge", t + 0.1)  # (ahead of the stream taken, heard just now)
    assert not forged.take and "two sources on one link" in forged.alarm and "near 100 and 5100" in forged.alarm
    own = g.admit("dog-1", "patrol", 101, STAMP, "bridge", t + 0.2)
    assert not own.take and not own.alarm and own.doubt
    verdicts = []
    for k in range(1, 40):  # 12 s of both: every 0.3 s a forged one, every 0.1 s the robot's
        verdicts.append(g.admit("dog-1", "patrol", 5100 + k, STAMP, "bridge", t + 0.2 + 0.3 * k))
        for j in range(3):
            verdicts.append(g.admit("dog-1", "patrol", 101 + 3 * k + j, STAMP, "bridge", t + 0.2 + 0.3 * k + 0.1 * j + 0.05))
    assert not any(v.take for v in verdicts) and not any(v.alarm for v in verdicts)  # (one alarm for the episode)
    assert all(v.doubt for v in verdicts) and g.doubt
    stop = t + 0.2 + 0.3 * 39  # the forger stops; the robot goes on
    h = 101 + 3 * 40
    mine = [g.admit("dog-1", "patrol", h + k, STAMP, "bridge", stop + 0.1 * (k + 1)) for k in range(int(QUIET_S / 0.1) + 5)]
    back = [v for v in mine if v.take]
    assert back and back[0].trusted_again and not back[0].doubt and all(not v.trusted_again for v in back[1:])
    assert all(not v.take for v in mine[:int(QUIET_S / 0.1) - 1])  # (until the forger has been silent QUIET_S)
    assert g.doubt == ""


def test_one_forged_state_is_a_short_doubt_and_a_restart_or_an_outage_is_none():
    g = gate()
    assert g.admit("dog-1", "patrol", 100, STAMP, "bridge", NOW).take
    assert g.admit("dog-1", "patrol", 5100, STAMP, "bridge", NOW + 0.1).alarm  # a second source, once is enough
    assert not g.admit("dog-1", "patrol", 101, STAMP, "bridge", NOW + 0.2).take
    assert g.admit("dog-1", "patrol", 102, STAMP, "bridge", NOW + 0.2 + QUIET_S).trusted_again
    # a restart without a connection message (headerIds from 1 again, the old stream silent)
    g = gate()
    assert g.admit("dog-1", "patrol", 900, STAMP, "bridge", NOW).take
    v = g.admit("dog-1", "patrol", 1, STAMP, "bridge", NOW + FRESH_S)
    assert v.take and not v.alarm and not v.doubt
    assert g.admit("dog-1", "patrol", 2, STAMP, "bridge", NOW + FRESH_S + 0.1).take
    # one state out of order (a little behind) is ignored, not a second source
    assert not g.admit("dog-1", "patrol", 1, STAMP, "bridge", NOW + FRESH_S + 0.2).take
    v = g.admit("dog-1", "patrol", 3, STAMP, "bridge", NOW + FRESH_S + 0.3)
    assert v.take and not v.doubt
    # the link back after an outage: the robot counted on meanwhile
    assert g.admit("dog-1", "patrol", 2 + 50_000, STAMP, "bridge", NOW + 60).take
    assert g.doubt == ""


def test_a_restart_alone_is_no_twin():
    g = gate()
    assert g.admit("dog-1", "patrol", 1, STAMP, "a", NOW).alarm == ""
    assert g.admit("dog-1", "patrol", 1, STAMP, "b", NOW + 5).alarm == ""  # the old connection fell silent first
    assert g.admit("dog-1", "patrol", 2, STAMP, "b", NOW + 5.1).alarm == ""


def test_nodes_passed_during_an_outage_are_all_counted():
    planned = (Node("A", 2), Node("B", 4), Node("C", 6), Node("home", 8))
    assert reached_nodes(planned, set(), "C", 6) == [("A", 2), ("B", 4), ("C", 6)]
    assert reached_nodes(planned, {2}, "C", 6) == [("B", 4), ("C", 6)]
    assert reached_nodes(planned, {2, 4, 6}, "C", 6) == []
    # a last node that is not the plan's at that sequenceId (the robot on an order it refused to
    # change) counts nothing
    assert reached_nodes(planned, set(), "X", 6) == []
    assert reached_nodes(planned, set(), "robot:start", 0) == []


def test_the_gate_takes_real_time_stamps():
    g = gate()
    assert g.admit("dog-1", "patrol", 1, timestamp(time.time()), "a", time.time()).take


# --- a robot's progress -------------------------------------------------------------------------------
from mission.vda.reports import (  # noqa: E402
    RobotProgress,
    has_finished,
    outstanding,
    points_left,
    take_refusal,
)
from transport.messages import (  # noqa: E402
    ActionState,
    BatteryState,
    Error,
    ErrorReference,
    NodeState,
    State,
)


def state(update_id=1, nodes=(), errors=(), driving=False, actions=()):
    return State(headerId=1, timestamp=STAMP, manufacturer="patrol", serialNumber="dog-1", orderId="m-1", orderUpdateId=update_id,
                 lastNodeId="home", lastNodeSequenceId=8, nodeStates=tuple(NodeState(nodeId=n, sequenceId=q, released=True) for n, q in nodes),
                 edgeStates=(), driving=driving, actionStates=actions, batteryState=BatteryState(batteryCharge=90.0, charging=False),
                 errors=errors)


def refusal(kind, order_id, update_id, why="no"):
    return Error(errorType=kind, errorLevel="WARNING", errorDescription=why,
                 errorReferences=(ErrorReference(referenceKey="orderId", referenceValue=order_id),
                                  ErrorReference(referenceKey="orderUpdateId", referenceValue=str(update_id))))


def progress(reached=(Node("A", 2),)):
    return RobotProgress(mission="m", order_id="m-1", stops=(Node("A", 2), Node("B", 4), Node("dog-1:start", 6)), reached=list(reached), update_id=1)


def test_outstanding_points_and_points_left():
    a, b = progress(), progress((Node("A", 2), Node("B", 4)))
    b.stops = (Node("A", 2), Node("B", 4), Node("C", 6), Node("dog-1:start", 8))
    assert outstanding([a, b]) == ["B", "C"]  # B: a's, not yet passed (b's B was); starts are no points
    assert points_left(a) and points_left(b)
    assert not points_left(progress((Node("A", 2), Node("B", 4))))


def test_a_refusal_of_the_current_update_is_taken_once_and_others_are_not():
    prog = progress()
    errs = (refusal("orderUpdateError", "m-1", 0), refusal("orderError", "other", 1), refusal("someWarning", "m-1", 1))
    assert take_refusal(prog, errs) is None  # an older update, another order, not a refusal
    errs += (refusal("orderUpdateError", "m-1", 1, "must start at the next node"),)
    assert take_refusal(prog, errs) == (1, "orderUpdateError", "must start at the next node")
    assert take_refusal(prog, errs) is None  # the robot repeats its errors in every state: handled once
    prog.lost = True
    prog.refusals.clear()
    assert take_refusal(prog, errs) is None


def test_after_an_update_only_the_inspections_of_the_order_last_sent_are_awaited():
    """A robot restarted before an update took it as a new order: it never had the actions of
    the nodes before the update's first (``first_seq``), which earlier updates carried."""
    prog = progress((Node("A", 2), Node("B", 4), Node("dog-1:start", 6)))
    prog.first_seq = 2  # the update began at A
    only_b = (ActionState(actionId="m-1:4:inspect", actionStatus="FINISHED"),)
    assert has_finished(prog, state(actions=only_b))  # A's inspection was an earlier update's
    prog.first_seq = 0
    assert not has_finished(prog, state(actions=only_b))  # the whole order: A's is awaited too
    prog.first_seq = 2
    assert not has_finished(prog, state(actions=(*only_b, ActionState(actionId="m-1:2:inspect", actionStatus="RUNNING"))))  # listed: must be over


def test_finished_needs_the_order_done_the_update_echoed_every_node_passed_and_every_inspection_reported():
    prog = progress((Node("A", 2), Node("B", 4), Node("dog-1:start", 6)))
    done = tuple(ActionState(actionId=f"m-1:{q}:inspect", actionStatus="FINISHED") for q in (2, 4))
    assert has_finished(prog, state(actions=done))
    assert not has_finished(prog, state())  # every node passed, but no inspection reported yet: its readings may be on their way
    assert not has_finished(prog, state(actions=done[:1]))  # B's inspection not reported
    assert has_finished(prog, state(actions=(done[0], ActionState(actionId="m-1:4:inspect", actionStatus="FAILED"))))  # reported failed: done with it
    assert not has_finished(prog, state(update_id=0, actions=done))  # the last update not acknowledged yet
    assert not has_finished(prog, state(driving=True, actions=done))
    assert not has_finished(prog, state(actions=(done[0], ActionState(actionId="m-1:4:inspect", actionStatus="RUNNING"))))
    assert has_finished(prog, state(actions=(*done, ActionState(actionId="cancelOrder:dog-1:1", actionStatus="FAILED"))))  # an instant action's
    assert not has_finished(progress((Node("A", 2), Node("dog-1:start", 6))), state(actions=done))  # B never passed


def test_a_flood_of_made_up_header_ids_keeps_few_streams_and_the_doubt_it_is():
    from mission.vda.reports import MAX_STREAMS

    g = gate()
    assert g.admit("dog-1", "patrol", 100, STAMP, "bridge", NOW).take
    for k in range(2000):  # (each one far from the others: a stream of its own)
        g.admit("dog-1", "patrol", 10_000 + 5_000 * k, STAMP, "bridge", NOW + 0.001 * k)
    assert len(g.streams) <= MAX_STREAMS and g.trusted is not None and g.trusted.header == 100 and g.doubt


def test_one_forged_state_after_a_doubt_does_not_end_it_and_late_states_make_none():
    g = gate()
    for k in range(1, 7):
        assert g.admit("dog-1", "patrol", k, STAMP, "a", NOW + 0.1 * k).take
    g.admit("dog-1", "patrol", 5000, STAMP, "b", NOW + 0.7)
    g.admit("dog-1", "patrol", 5001, STAMP, "b", NOW + 0.8)
    g.admit("dog-1", "patrol", 7, STAMP, "a", NOW + 0.9)
    assert g.doubt
    forged = g.admit("dog-1", "patrol", 10, STAMP, "c", NOW + 1.0)  # (a stream of one state, on another link)
    assert not forged.take and not forged.trusted_again and g.doubt
    # states out of order (two late ones) from one robot: no doubt, no alarm
    g = gate()
    verdicts = [g.admit("dog-1", "patrol", h, STAMP, "a", NOW + 0.1 * k) for k, h in enumerate((1, 2, 3, 4, 5, 8, 6, 7, 9, 10))]
    assert not any(v.alarm for v in verdicts) and not g.doubt and verdicts[-1].take and verdicts[-2].take
