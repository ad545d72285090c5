"""Rules for what the service believes of a robot's reports: pure code, no sockets, no clocks.

``StateGate.admit`` decides whether a decoded VDA 5050 state is taken:
- the robot is the key's robot: a body naming another serial number (or manufacturer) is refused;
- a timestamp that cannot be read, or is absurd against the service's clock (more than
  ``FUTURE_S`` ahead or ``PAST_S`` behind), is refused;
- headerIds are integers ordered per robot *within a connection* (the publishing Zenoh
  session): a repeated or older one is ignored, a jump of more than ``MAX_HEADER_JUMP`` is
  refused (a poisoned headerId must not blind the service to the robot's later states), one of
  more than ``JUMP_ALARM`` is taken with an alarm; a steady stream below a headerId taken
  (``REGAIN_STATES`` states in a row, each newer than the one before) is the robot's own,
  taken again with an alarm: one state far ahead (a forged one, where nothing tells the robot's
  messages from another's: an unsecured MQTT broker behind one bridge) cannot silence it; a new
  connection (a restarted robot) starts counting afresh;
- two connections reporting as the same robot at once (two robots started with one id) raise an
  alarm, once.

Progress comes from the robot's current order only: a state counts toward a mission when it
carries the robot's orderId in it (``mission.nodes.order_of``) and an orderUpdateId the service
sent. A node is reached when the robot's reports show it released (listed released in the
``nodeStates`` of a state of that order, or released by the update a state of the order it has
taken up echoes: ``acked``) and passed (``passed_through``: at or before
``lastNodeSequenceId``, before every node still listed). ``reached_nodes`` then counts every
planned node up to there, so nodes passed while the service or the link was down are not lost;
a robot that names a last node it never had released (one left over from its previous order)
counts nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime

from mission.nodes import Node, inspect_action, is_point

FUTURE_S = 600.0  # a state stamped more than this ahead of the service's clock is refused
PAST_S = 7 * 24 * 3600.0  # ... or more than this behind it
MAX_HEADER_JUMP = 100_000  # headerIds count messages; a larger step within a connection is refused
JUMP_ALARM = 10_000  # ... a step larger than this is taken, with an alarm (a forged or replayed state?)
REGAIN_STATES = 10  # this many states in a row, each newer than the last, below a headerId taken: the robot's own stream, taken again
TWIN_WINDOW_S = 3.0  # two connections seen within this window report as one robot: an alarm


@dataclass(frozen=True)
class Verdict:
    """What to do with one state: ``take`` it or not, ``reason`` when not (``refused``: a bad
    report, recorded as such; not refused: a repeat, silently ignored), and an ``alarm`` to raise."""

    take: bool
    reason: str = ""
    refused: bool = False
    alarm: str = ""


def parse_stamp(text: str) -> float | None:
    """VDA 5050's ISO 8601 timestamp as Unix seconds, or None."""
    try:
        return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()
    except (ValueError, OverflowError, OSError):
        return None


@dataclass
class StateGate:
    """Per-robot admission of states (see the module docstring)."""

    robot: str
    manufacturer: str
    last_header: dict = field(default_factory=dict)  # connection -> last headerId taken
    behind: dict = field(default_factory=dict)  # connection -> (headerId, how many in a row) of a stream below it
    seen: dict = field(default_factory=dict)  # connection -> service time last seen
    twin_alarmed: bool = False

    def new_connection(self, connection: str) -> None:
        """The robot said ONLINE: whatever came before on ``connection`` (the same one, if its
        messages carry a router's timestamps rather than their own) no longer orders its states."""
        self.last_header.pop(connection, None)

    def admit(self, serial: str, manufacturer: str, header_id: int, stamp: str, connection: str, now_s: float) -> Verdict:
        if serial != self.robot or manufacturer != self.manufacturer:
            return Verdict(False, f"the body names {manufacturer}/{serial}, the key is {self.manufacturer}/{self.robot}'s", refused=True)
        t = parse_stamp(stamp)
        if t is None:
            return Verdict(False, f"timestamp {stamp[:40]!r} is not ISO 8601", refused=True)
        if t > now_s + FUTURE_S or t < now_s - PAST_S:
            return Verdict(False, f"timestamp {stamp[:40]} is absurd against the service's clock", refused=True)
        alarm = ""
        others = [c for c, when in self.seen.items() if c != connection and now_s - when <= TWIN_WINDOW_S]
        if others and connection in self.seen and not self.twin_alarmed:
            self.twin_alarmed = True
            alarm = f"two robots report as {self.robot} (connections {', '.join(sorted([connection, *others]))})"
        self.seen[connection] = now_s
        last = self.last_header.get(connection)
        if last is not None:
            if header_id <= last:
                prev = self.behind.get(connection)
                run = prev[1] + 1 if prev is not None and header_id > prev[0] else 1
                self.behind[connection] = (header_id, run)
                if run < REGAIN_STATES:
                    return Verdict(False, f"headerId {header_id} repeats or precedes {last}", alarm=alarm)
                self.behind.pop(connection, None)
                self.last_header[connection] = header_id
                return Verdict(True, alarm=alarm or f"{self.robot}: a state with headerId {last} came ahead of its own stream, which goes on "
                                                    f"at {header_id}: a forged or replayed state? its own states are taken again")
            if header_id - last > MAX_HEADER_JUMP:
                return Verdict(False, f"headerId jumps from {last} to {header_id}", refused=True, alarm=alarm)
            if header_id - last > JUMP_ALARM and not alarm:
                alarm = f"{self.robot}: headerId jumps from {last} to {header_id} (taken): a forged or replayed state?"
        self.behind.pop(connection, None)
        self.last_header[connection] = header_id
        return Verdict(True, alarm=alarm)


def marks(st) -> tuple[tuple[int, bool], ...]:
    """(sequenceId, released) of each of a state's ``nodeStates``."""
    return tuple((n.sequenceId, n.released) for n in st.nodeStates)


def acked(nodes, before: int, echoed: int = -1, done: bool = False) -> int:
    """The highest sequenceId the robot has had released under its order, as its reports show:
    ``before`` (so far), one of ``nodes`` ((sequenceId, released) of the ``nodeStates`` of a
    state of that order), or ``echoed``, the last one released by the order update the state
    echoes (as sent), once the robot has taken up the order (listed its nodes in a state: a
    robot may drive a short release between two states; a state that names the order but never
    listed a node of it has not taken it up, unless it reports every action of the order
    ``done``: an order it drove before its first state)."""
    if before < 0 and not nodes and not done:
        return before
    return max([before, echoed, *(seq for seq, released in nodes if released)])


def passed_through(last_seq: int, nodes, acked_seq: int) -> int:
    """The highest sequenceId a state of the robot's order shows passed (``last_seq``: its
    ``lastNodeSequenceId``; ``nodes``: its ``marks``): its last node, but no further than what
    the robot had reported released (``acked_seq``) and before the first node it still lists
    (VDA 5050: ``nodeStates`` holds every node not yet traversed)."""
    ahead = min((seq for seq, _released in nodes), default=None)
    limit = min(last_seq, acked_seq)
    return limit if ahead is None else min(limit, ahead - 1)


def reached_nodes(planned: tuple[Node, ...], already: set[int], last_node: str, last_seq: int, through: int | None = None) -> list[Node]:
    """The planned nodes newly passed by a robot whose last node is (``last_node``,
    ``last_seq``): every planned node up to ``through`` (default ``last_seq``; see
    ``passed_through``) not in ``already`` (sequenceIds reached), provided the last node is one
    of the plan's."""
    if Node(last_node, last_seq) not in planned:
        return []
    limit = last_seq if through is None else min(through, last_seq)
    return [n for n in planned if n.seq <= limit and n.seq not in already]


REFUSALS = ("orderError", "orderUpdateError", "validationError", "noRouteError")  # VDA 5050 errors that refuse an order


@dataclass
class RobotProgress:
    """What the service knows of one robot in its current mission."""

    mission: str = ""  # the mission it is out on (or was, last)
    order_id: str = ""  # its VDA 5050 orderId in that mission (mission.nodes.order_of)
    stops: tuple[Node, ...] = ()  # planned nodes after the order's first
    reached: list[Node] = field(default_factory=list)  # the nodes passed, in the order they were reported
    finished: bool = False
    last_state: object = None  # the last VDA 5050 State taken
    alive: bool = False
    update_id: int = 0
    lost: bool = False
    dropped: str = ""  # why the robot left the mission before its end (liveliness lost, refused its order)
    refusals: set = field(default_factory=set)  # (orderUpdateId, errorType) already handled
    cancel: str = ""  # the actionId of a cancelOrder sent and not yet FINISHED or FAILED
    sent_at: float | None = None  # when its current order (update) was sent, until a state echoes it
    resends: int = 0  # times that order was sent again, unacknowledged
    from_node: int = 0  # the node of its plan the current order begins at (an order update that extended the base)
    first_seq: int = 0  # the sequenceId of the node the order (update) last sent begins at: the actions after it are in that order
    through: int = 0  # the last node of its plan released to it (its base's end)
    replanning: bool = False  # a route update is being planned from where its base ends: the base is not extended meanwhile
    cancelled: str = ""  # the order was cancelled: where the robot stopped
    held: tuple | None = None  # (node, service time, needs): it stands held at a gate of the precedence
    acked: int = -1  # the highest sequenceId it has had released under its order, as its reports show (``acked``)
    released: dict = field(default_factory=dict)  # orderUpdateId -> the last sequenceId that update released (as sent)
    still_since: float | None = None  # service time since which its reported position has not moved
    last_xy: tuple | None = None  # its last reported position


def passed(prog: RobotProgress) -> list[Node]:
    """The nodes a robot has passed, in sequence order."""
    return sorted(prog.reached, key=lambda n: n.seq)


def planned_nodes(rp) -> tuple[Node, ...]:
    """A robot plan's nodes after its first (stops and vias), with the sequenceIds its order gives them."""
    from mission.vda import order_nodes

    return tuple(Node(n.id, n.seq) for n in order_nodes(rp)[1:])


def reached_index(rp, prog: RobotProgress) -> int:
    """The furthest node of robot plan ``rp`` (node 0 where it begins) the robot has reported
    reaching, on its current order; -1 before it has reached the first."""
    from mission.vda import order_nodes

    st = prog.last_state
    nodes = order_nodes(rp)
    seqs = [n.seq for n in prog.reached]
    # where it stands, as far as its reports prove it: a node of this plan (not one of an update
    # it has not taken, nor of its order before), passed as far as it had it released
    if st is not None and st.orderId == prog.order_id and any((n.id, n.seq) == (st.lastNodeId, st.lastNodeSequenceId) for n in nodes):
        seqs.append(min(st.lastNodeSequenceId, max(passed_through(st.lastNodeSequenceId, marks(st), prog.acked), rp.start.sequence_id)))
    top = max(seqs, default=-1)
    return min((top - rp.start.sequence_id) // 2, len(nodes) - 1) if top >= rp.start.sequence_id else -1


def outstanding(progs) -> list[str]:
    """The inspection points planned for these robots and not yet passed, in plan order."""
    out: list[str] = []
    for prog in progs:
        done = {n.id for n in prog.reached}
        out += [n.id for n in prog.stops if is_point(n.id) and n.id not in done and n.id not in out]
    return out


def points_left(prog: RobotProgress) -> bool:
    """Has the robot an inspection point still to pass?"""
    done = {n.seq for n in prog.reached}
    return any(is_point(n.id) and n.seq not in done for n in prog.stops)


def refused_updates(prog: RobotProgress) -> set[int]:
    """The orderUpdateIds the robot refused (``prog.refusals`` holds blocked-path reports too)."""
    return {k[0] for k in prog.refusals if len(k) == 2 and isinstance(k[0], int)}


def take_refusal(prog: RobotProgress, errors) -> tuple[int, str, str] | None:
    """(orderUpdateId, errorType, description) of a refusal, among a state's ``errors``, of the
    robot's current order update that was not handled yet (it is marked handled), or None."""
    if not prog.mission or prog.finished or prog.lost:
        return None
    for e in errors:
        refs = {r.referenceKey: r.referenceValue for r in e.errorReferences}
        if e.errorType in REFUSALS and refs.get("orderId") == prog.order_id and refs.get("orderUpdateId") == str(prog.update_id):
            key = (prog.update_id, e.errorType)
            if key not in prog.refusals:
                prog.refusals.add(key)
                return prog.update_id, e.errorType, e.errorDescription or ""
    return None


def overtaken(plan, robot: str, st) -> bool:
    """Whether the robot's state shows it past the node its current update (in the mission's
    ``plan``) stitches at: the update lost a race on its way, or the robot's reports did not reach
    the service for a while. Either way its refusal is no fault of the robot's."""
    rp = next((rp for rp in plan.robots if rp.robot.id == robot), None) if plan is not None else None
    if rp is None or rp.start.sequence_id <= 0:  # (an update stitches after the start)
        return False
    horizon = any(not n.released for n in st.nodeStates)  # with one, it waits at the stitching node: being there is in time
    return st.lastNodeSequenceId > rp.start.sequence_id or (st.lastNodeSequenceId == rp.start.sequence_id and not horizon)


BLOCKED = "pathBlocked"  # a robot's error: its path ahead is blocked; the "polygon" reference says where


def take_blockage(prog: RobotProgress, errors) -> tuple[tuple[float, float], ...] | None:
    """The polygon of a blocked-path report, among a state's ``errors``, for the robot's current
    order that was not handled yet (it is marked handled), or None (also for a malformed one)."""
    if not prog.mission or prog.finished or prog.lost:
        return None
    for e in errors:
        refs = {r.referenceKey: r.referenceValue for r in e.errorReferences}
        if e.errorType != BLOCKED or refs.get("orderId") != prog.order_id:
            continue
        key = ("blocked", refs.get("orderUpdateId", ""), refs.get("polygon", ""))
        if key in prog.refusals:
            continue
        prog.refusals.add(key)
        try:
            poly = tuple(tuple(float(c) for c in pair.split(",")) for pair in refs.get("polygon", "").split())
        except ValueError:
            return None
        return poly if len(poly) >= 3 and all(len(v) == 2 for v in poly) else None
    return None


def actions_done(prog: RobotProgress, st) -> bool:
    """Does state ``st`` report every action of the robot's order over (FINISHED, or FAILED: an
    inspection that could not read its point)? Those it lists, and the inspection of every
    point of the order last sent, listed or not (a state that never names them has not done them);
    instant actions' states do not count."""
    ours = {a.actionId: a.actionStatus for a in st.actionStates if a.actionId.startswith(prog.order_id + ":")}  # (the order's node actions)
    # (those after the node the last update begins at: a robot restarted meanwhile took that update
    # as a new order and never had the actions of the nodes before, which earlier updates carried)
    every = {inspect_action(prog.order_id, n.seq) for n in prog.stops if is_point(n.id) and n.seq > prog.first_seq}
    return all(s in ("FINISHED", "FAILED") for s in ours.values()) and every <= set(ours)


def has_finished(prog: RobotProgress, st) -> bool:
    """A robot has finished its part when its state shows the order done (no nodes or edges
    left, not driving, every action of the order over: ``actions_done``), echoes the latest
    update, and every planned node was passed."""
    done = not st.nodeStates and not st.edgeStates and not st.driving and actions_done(prog, st)
    return done and st.orderUpdateId == prog.update_id and not points_left(prog) and len(prog.reached) >= len(prog.stops)
