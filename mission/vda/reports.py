"""Rules for what the service believes of a robot's reports: pure code, no sockets, no clocks.

``StateGate.admit`` decides whether a decoded VDA 5050 state is taken:
- the robot is the key's robot: a body naming another serial number (or manufacturer) is refused;
- a timestamp that cannot be read, or is absurd against the service's clock (more than
  ``FUTURE_S`` ahead or ``PAST_S`` behind), is refused;
- one robot, one stream: its states come in *streams*, runs of rising headerIds on one connection
  (the publishing Zenoh session). A state goes on the stream it follows (at most ``STEP``
  past its last headerId); a repeat is ignored; a jump of more than ``MAX_HEADER_JUMP`` is
  refused (a poisoned headerId must not blind the service to the robot's later states); any
  other state starts a stream of its own. A new stream is taken when the one taken so far has
  been silent for ``FRESH_S`` (a robot restarted, a link back after an outage; an ONLINE
  connection message starts the count afresh at once). Two streams heard at once (each after the other began: a
  forged stream beside the robot's own, two robots started with one id, on one connection or
  two) are a *doubt*: an alarm at once, no state of either taken, and nothing dispatched to the
  robot (``Verdict.doubt``), until one of them has been silent for ``QUIET_S``; the one left is
  then taken (``trusted_again``). Nothing tells a forger's messages from the robot's own on an
  unsecured broker behind one bridge: the secured broker of ``patrol secure-config`` keeps the
  forger out; this rule makes the forgery loud.

Progress comes from the robot's current order only: a state counts toward a mission when it
carries the robot's orderId in it (``mission.site.nodes.order_of``) and an orderUpdateId the service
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

from mission.site.nodes import Node, inspect_action, is_point

FUTURE_S = 600.0  # a state stamped more than this ahead of the service's clock is refused
PAST_S = 7 * 24 * 3600.0  # ... or more than this behind it
MAX_HEADER_JUMP = 100_000  # headerIds count messages; a larger step within a connection is refused
STEP = 1_000  # a state this far at most past a stream's last headerId goes on that stream (states lost on the way)
FRESH_S = 2.0  # a new stream is taken at once only if every other stream of the robot has been silent this long (a restart, an outage)
QUIET_S = 5.0  # a stream silent this long is over: a doubt lasts until one of two sources has been silent this long
MAX_STREAMS = 16  # streams of one robot followed at once


@dataclass(frozen=True)
class Verdict:
    """What to do with one state: ``take`` it or not, ``reason`` when not (``refused``: a bad
    report, recorded as such; not refused: a repeat, silently ignored), and an ``alarm`` to raise.
    ``doubt``: why the robot's states cannot be trusted now (two sources), "" when they can;
    ``trusted_again``: this state ended a doubt."""

    take: bool
    reason: str = ""
    refused: bool = False
    alarm: str = ""
    doubt: str = ""
    trusted_again: bool = False
    held: bool = False  # not taken, but kept in the record as refused (a second source's, or one while in doubt)


def parse_stamp(text: str) -> float | None:
    """VDA 5050's ISO 8601 timestamp as Unix seconds, or None."""
    try:
        return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()
    except (ValueError, OverflowError, OSError):
        return None


@dataclass
class Stream:
    """A run of one robot's states on one connection, headerIds rising."""

    connection: str
    header: int  # its last headerId
    first: float  # service time it was first heard
    last: float  # ... and last
    count: int = 1  # states heard on it
    ahead: bool = False  # it began ahead of the stream taken on its connection (a jump of more than STEP)


def _rivals(a: Stream, b: Stream) -> bool:
    """Two sources at once: a stream that began ahead of the one taken, within ``FRESH_S`` of
    it; or two that each went on after the other began (one that follows another, as after a
    restart or an outage, is none; nor is one state alone a little behind: sent out of order)."""
    if a.ahead or b.ahead:
        return a.last > b.first - FRESH_S and b.last > a.first - FRESH_S
    return a.count >= 2 and b.count >= 2 and a.last >= b.first and b.last >= a.first


@dataclass
class StateGate:
    """Per-robot admission of states (see the module docstring)."""

    robot: str
    manufacturer: str
    streams: list = field(default_factory=list)  # Stream, each heard within QUIET_S
    trusted: Stream | None = None  # the stream whose states are taken
    doubt: str = ""  # why its states are not trusted now ("": they are)

    def new_connection(self, connection: str) -> None:
        """The robot said ONLINE: whatever came before on ``connection`` (the same one, if its
        messages carry a router's timestamps rather than their own) no longer orders its states."""
        self.streams = [s for s in self.streams if s.connection != connection]
        if self.trusted is not None and self.trusted.connection == connection:
            self.trusted = None

    def heard(self, connection: str, now_s: float) -> bool:
        """The robot's visualization (its position between states, which come on events and a
        heartbeat) came on ``connection``: is it the connection of the stream taken? Then that
        stream is heard now, as if a state had come: a robot quiet between events is no silent
        source (a new stream, a forger's, does not take its place for being quiet)."""
        if self.trusted is None or self.trusted.connection != connection:
            return False
        self.trusted.last = max(self.trusted.last, now_s)
        return True

    def admit(self, serial: str, manufacturer: str, header_id: int, stamp: str, connection: str, now_s: float) -> Verdict:
        if serial != self.robot or manufacturer != self.manufacturer:
            return Verdict(False, f"the body names {manufacturer}/{serial}, the key is {self.manufacturer}/{self.robot}'s", refused=True)
        t = parse_stamp(stamp)
        if t is None:
            return Verdict(False, f"timestamp {stamp[:40]!r} is not ISO 8601", refused=True)
        if t > now_s + FUTURE_S or t < now_s - PAST_S:
            return Verdict(False, f"timestamp {stamp[:40]} is absurd against the service's clock", refused=True)
        self.streams = [s for s in self.streams if now_s - s.last <= QUIET_S]
        if self.trusted not in self.streams:
            self.trusted = None
        mine = [s for s in self.streams if s.connection == connection]
        if any(s.header == header_id for s in mine):
            return Verdict(False, f"headerId {header_id} repeats", doubt=self.doubt)
        top = max((s.header for s in mine), default=None)
        if top is not None and header_id - top > MAX_HEADER_JUMP:
            return Verdict(False, f"headerId jumps from {top} to {header_id}", refused=True, doubt=self.doubt)
        below = [s for s in mine if s.header < header_id <= s.header + STEP]
        stream = max(below, key=lambda s: s.header) if below else None
        trusted = self.trusted
        if (stream is None or stream is not trusted) and trusted is not None and trusted.connection == connection \
                and header_id < trusted.header and now_s - trusted.last < FRESH_S:  # (late, or resent: never a stream of its own)
            return Verdict(False, f"headerId {header_id} precedes {trusted.header}", doubt=self.doubt)
        if stream is None:
            taken = self.trusted if self.trusted is not None and self.trusted.connection == connection else None
            stream = Stream(connection, header_id, now_s, now_s, 0, taken is not None and header_id > taken.header)
            self.streams.append(stream)
            if len(self.streams) > MAX_STREAMS:  # (a flood of made-up headerIds: the longest silent go first, never the one taken)
                self.streams.remove(min((s for s in self.streams if s is not self.trusted and s is not stream), key=lambda s: s.last))
        stream.header, stream.last, stream.count = header_id, now_s, stream.count + 1
        return self._judge(stream, now_s)

    def _judge(self, stream: Stream, now_s: float) -> Verdict:
        rival = next((s for s in self.streams if s is not stream and _rivals(s, stream)), None)
        if rival is not None:  # two sources at once: nothing of either is taken while it lasts
            alarm = ""
            if not self.doubt:
                self.doubt = alarm = self._why(stream, rival)
            return Verdict(False, "its states come from two sources", alarm=alarm, doubt=self.doubt, held=True)
        others = [s for s in self.streams if s is not stream]
        if self.doubt and (stream.count < 2 or others):  # (a doubt ends once every other source has been silent QUIET_S)
            return Verdict(False, "its states come from two sources", doubt=self.doubt, held=True)
        cleared = bool(self.doubt)
        if stream is self.trusted or cleared or self.trusted is None or now_s - self.trusted.last >= FRESH_S:
            self.trusted, self.doubt = stream, ""
            self.streams = [stream, *(s for s in others if not cleared)]
            return Verdict(True, trusted_again=cleared)
        if stream.connection == self.trusted.connection and stream.header < self.trusted.header:  # (late, or a restart: ignored)
            return Verdict(False, f"headerId {stream.header} precedes {self.trusted.header}")
        return Verdict(False, f"headerId {stream.header} starts a new stream while the one taken was heard {now_s - self.trusted.last:.1f} s ago",
                       held=True)

    def _why(self, a: Stream, b: Stream) -> str:
        tail = "nothing is sent to it while this lasts"
        if a.connection != b.connection:
            return f"two robots report as {self.robot} (connections {', '.join(sorted([a.connection, b.connection]))}): {tail}"
        low, high = sorted((a.header, b.header))
        return (f"{self.robot}: its states come from two sources on one link (headerIds near {low} and {high}): "
                f"a forged or replayed stream? {tail}")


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
    order_id: str = ""  # its VDA 5050 orderId in that mission (mission.site.nodes.order_of)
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
    unsent: bool = False  # its current order (update) is decided, not yet put on the link: its acknowledgement waits (``ServiceCore.published``)
    resends: int = 0  # times that order was sent again, unacknowledged
    from_node: int = 0  # the node of its plan the current order begins at (an order update that extended the base)
    first_seq: int = 0  # the sequenceId of the node the order (update) last sent begins at: the actions after it are in that order
    through: int = 0  # the last node of its plan released to it (its base's end)
    replanning: bool = False  # a route update is being planned from where its base ends: the base is not extended meanwhile
    cancelled: str = ""  # the order was cancelled: where the robot stopped
    held: tuple | None = None  # (node, service time, needs): it stands held at a gate of the precedence
    acked: int = -1  # the highest sequenceId it has had released under its order, as its reports show (``acked``)
    released: dict = field(default_factory=dict)  # orderUpdateId -> the last sequenceId that update released (as sent)
    visualized: tuple | None = None  # (connection, headerId) of the last visualization taken: its position between states
    still_since: float | None = None  # service time since which its reported position has not moved
    last_xy: tuple | None = None  # its last reported position


def passed(prog: RobotProgress) -> list[Node]:
    """The nodes a robot has passed, in sequence order."""
    return sorted(prog.reached, key=lambda n: n.seq)


def planned_nodes(rp) -> tuple[Node, ...]:
    """A robot plan's nodes after its first (stops and vias), with the sequenceIds its order gives them."""
    from mission.vda.orders import order_nodes

    return tuple(Node(n.id, n.seq) for n in order_nodes(rp)[1:])


def reached_index(rp, prog: RobotProgress) -> int:
    """The furthest node of robot plan ``rp`` (node 0 where it begins) the robot has reported
    reaching, on its current order; -1 before it has reached the first."""
    from mission.vda.orders import order_nodes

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
