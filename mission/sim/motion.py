"""A simulated vehicle without I/O (``RobotSim``): give it orders and trajectory messages and a
time, ask it for its state. It follows its order's trajectory; time runs ``speed`` times faster
than the injected clock. ``mission.sim.robot`` puts it on a link.

Order handling: a new orderId is taken when the robot is idle; the same orderId with a higher
orderUpdateId is an update and must start at the robot's next node (the first node it has not
reached; its last node once the order is done): the robot drives on to that node and does what
the old order asked there, then follows the update's trajectory. A trajectory goes once per
route: an update that only releases more of it comes without one and is driven on the
trajectory the robot has; one whose nodes are not on it and whose trajectory did not come is
refused (``mission.vda.releases``). A lower orderUpdateId is stale
and refused, an equal one is a duplicate and ignored. Refusals are reported in the state's
``errors``.

Instant actions (VDA 5050 ``instantActions``): ``cancelOrder`` stops the robot where it is (it
keeps the orderId, reports no nodes or edges left, the order's actions not done FAILED, and
takes a new order at once; with no order running the action FAILS with ``noOrderToCancel``);
``startPause`` / ``stopPause`` stand it still and let it go on where it was (its timeline moves
later by the pause; ``paused`` in the state); ``stateRequest`` has a state sent at once;
``factsheetRequest`` has its factsheet sent again. Each is reported in ``actionStates``
(FINISHED, or FAILED with the reason) until the next order; an action type it does not know
FAILS.

Like a real robot it can run behind its plan, without telling anyone: ``slow`` drives its
trajectory that many times slower than planned, and ``stops`` (``OwnStops``) make it stand
still on its own now and then (a person in front of it, a safety-field stop, a localisation
recovery), seeded, so a run can be repeated. Where its base ends at a node it would have
passed at speed, it stops there at once (a real vehicle brakes to it: the precedence puts such
nodes far enough back).
"""

from __future__ import annotations

import functools
import time

import numpy as np

from transport.messages import (
    ActionState,
    AgvPosition,
    BatteryState,
    TIME_FACTOR_INFO,
    EdgeState,
    Error,
    ErrorReference,
    Info,
    NodeState,
    Order,
    State,
    TrajectoryMessage,
    Velocity,
    Visualization,
    timestamp,
)
from mission.vda.releases import off_route, same_route
from mission.vda.reports import BLOCKED

MAX_ERRORS = 8
MAX_INSTANT = 16  # instant actions' states kept in the state
ACTIONS = ("inspect", "cancelOrder", "startPause", "stopPause", "stateRequest", "factsheetRequest")  # what it can do
OBSTACLE_MARGIN_M = 0.3  # it stops where its centre would come this close to its obstacle (its footprint touching it)
OBSTACLE_SEEN_S = 20.0  # it sees the obstacle (and reports it) this long, in trajectory time, before it would stop
# (an update stitches at the robot's next node: one seen after that node is passed, between the
# robot and its next node, leaves the robot stopped before it)


class OwnStops:
    """When a robot stands still on its own: every ``every_s`` seconds on average (of its own
    time: exponential gaps) for ``for_s`` on average (uniform between half and one and a half
    times it), drawn from ``seed``."""

    def __init__(self, every_s: float, for_s: float, seed: int = 0, fixed: tuple = ()):
        if not (every_s > 0 and for_s >= 0):
            raise ValueError(f"own stops need every_s > 0 and for_s >= 0, got {every_s!r}, {for_s!r}")
        self.every_s, self.for_s = float(every_s), float(for_s)
        self.rng = np.random.default_rng(seed)
        self.fixed = list(fixed)  # ((gap, for), ...) drawn first, in order (a scripted stop, for tests)

    @classmethod
    def once(cls, at_s: float, for_s: float) -> OwnStops:
        """A single stop ``at_s`` robot seconds after its first order, for ``for_s`` seconds (then none)."""
        return cls(1e12, 0.0, fixed=((at_s, for_s),))

    def draw(self, after: float) -> tuple[float, float]:
        """The next stop: (seconds after ``after``, how long), in robot seconds."""
        if self.fixed:
            gap, dur = self.fixed.pop(0)
            return after + gap, dur
        at = after + float(self.rng.exponential(self.every_s))
        return at, float(self.rng.uniform(0.5, 1.5)) * self.for_s


class RobotSim:
    """The robot's state machine (no I/O)."""

    def __init__(self, serial: str, manufacturer: str, start_xy_theta, map_id: str, speed: float = 1.0, obstacle=None,
                 sees_s: float = OBSTACLE_SEEN_S, slow: float = 1.0, stops: OwnStops | None = None, readings=None):
        self.serial, self.manufacturer, self.map_id, self.speed = serial, manufacturer, map_id, float(speed)
        if not slow >= 1.0:
            raise ValueError(f"slow must be >= 1 (times slower than planned), got {slow!r}")
        self.rate = self.speed / float(slow)  # trajectory seconds per clock second
        self.readings = readings  # what it reads at its points (mission.sim.readings.Readings), or nothing
        self.earlier: dict = {}  # actionId -> (Action, node sequenceId): the order's actions its updates no longer list
        self.own = stops
        self._own_next: tuple[float, float] | None = None  # (clock time, clock seconds) of its next own stop
        self.standing_until: float | None = None  # clock time its current own stop ends
        self.own_stopped_s = 0.0  # robot seconds it has stood on its own
        self.capped = False  # it stands at the end of its base
        # a polygon the robot finds its path blocked by: it stops before it and reports it
        self.obstacle = tuple(tuple(map(float, v)) for v in obstacle) if obstacle else None
        self.sees_s = float(sees_s)  # how far ahead (trajectory time) it sees the obstacle
        self._halts: dict = {}  # (orderId, orderUpdateId) -> trajectory time it stops at, or None
        self.pose = tuple(float(v) for v in start_xy_theta)
        self.order: Order | None = None
        self.trajectory: TrajectoryMessage | None = None
        self._arrays, self._ahead = None, None  # (trajectory, t, x, y, yaw, v) as arrays, for sampling; see ``_ahead``
        self.pending: TrajectoryMessage | None = None
        self.t_start: float | None = None  # clock time at which the trajectory's t = 0
        self.stitches: dict[int, tuple[str, int]] = {}  # orderUpdateId -> the node that update starts at
        self.queued: list[tuple[tuple[str, int], TrajectoryMessage]] = []  # updates' trajectories, each waiting for its stitch
        self.errors: list[Error] = []
        self.header_id = 0
        self.last_node = ("", 0)
        self.paused_at: float | None = None  # clock time it stopped for a pause
        self.paused_pose: tuple | None = None  # (x, y, yaw) where it stopped for it
        self.cancelled = False  # its order was cancelled: it stands where it stopped
        self.instant: list[ActionState] = []  # the instant actions' states, until the next order
        self.requested: list[str] = []  # "state" / "factsheet": what an instant action asked to be sent
        self._failed: tuple[ActionState, ...] = ()  # a cancelled order's actions that were not done

    # --- instant actions ----------------------------------------------------------------------
    def instant_actions(self, actions, now: float) -> None:
        carry_out_instant(self, actions, now)

    def _cancel(self, now: float) -> None:
        """Stop where it is: the order stays named, nothing of it is left to do."""
        self._advance(now)
        if self.trajectory is not None and self.t_start is not None:
            x, y, yaw, _v = self._sample(min(max(self._tau(now), 0.0), self.trajectory.t[-1]))
            self.pose = (x, y, yaw)
            self._failed = tuple(a for a in self._action_states(now) if a.actionStatus != "FINISHED")
        else:
            self._failed = tuple(ActionState(actionId=a.actionId, actionType=a.actionType, actionStatus="WAITING")
                                 for n in self.order.nodes for a in n.actions)
        self._failed = tuple(a.model_copy(update={"actionStatus": "FAILED", "resultDescription": "order cancelled"}) for a in self._failed)
        self.cancelled, self.trajectory, self.t_start, self.queued, self.pending, self.stitches = True, None, None, [], None, {}

    # --- inputs -----------------------------------------------------------------------------
    def _refuse(self, kind: str, order: Order, why: str) -> None:
        refs = (ErrorReference(referenceKey="orderId", referenceValue=order.orderId),
                ErrorReference(referenceKey="orderUpdateId", referenceValue=str(order.orderUpdateId)))
        self.errors = (self.errors + [Error(errorType=kind, errorReferences=refs, errorDescription=why, errorLevel="WARNING")])[-MAX_ERRORS:]

    def finished(self, now: float) -> bool:
        if self.cancelled or self.trajectory is None or self.t_start is None:
            return True
        return self._tau(now) >= self.trajectory.stops[-1].depart_s

    def accept_order(self, order: Order, now: float) -> bool:
        """Take or refuse an order (see the module docstring). Returns True if taken."""
        if order.serialNumber != self.serial:
            return False
        cur = self.order
        if cur is None or order.orderId != cur.orderId:
            if not self.finished(now):
                self._refuse("orderError", order, f"busy with order {cur.orderId}: a new order is taken when the current one is done")
                return False
        elif order.orderUpdateId < cur.orderUpdateId:
            self._refuse("orderUpdateError", order, f"stale update {order.orderUpdateId}: already at {cur.orderUpdateId}")
            return False
        elif order.orderUpdateId == cur.orderUpdateId:
            return False  # a duplicate
        elif self.cancelled:
            self._refuse("orderUpdateError", order, f"order {cur.orderId} was cancelled: it takes no update")
            return False
        else:
            want, which = self.stitch_node(now)
            first = order.nodes[0] if order.nodes else None
            if first is None or (first.nodeId, first.sequenceId) != want:
                got = (first.nodeId, first.sequenceId) if first else None
                self._refuse("orderUpdateError", order, f"update must start at the {which} {want}, starts at {got}")
                return False
            drives = self.queued[-1][1] if self.queued else self.trajectory
            why = off_route(order, drives) if drives is not None and not self._pending_for(order) else ""
            if why:  # (a route update's trajectory comes before its order: none came, so it cannot be driven)
                self._refuse("orderUpdateError", order, f"update {order.orderUpdateId} is not on the route it drives ({why}) "
                                                        "and no trajectory came for it")
                return False
            self.stitches[order.orderUpdateId] = want  # (a release too: a trajectory that still comes for it is taken over there)
            # (VDA 5050: action states are kept until a new order): those of the nodes passed and of
            # the stitching node; the nodes after it are replaced by the update's
            kept = {a.actionId for n in order.nodes for a in n.actions}
            self.earlier.update({a.actionId: (a, n.sequenceId) for n in cur.nodes if n.sequenceId <= want[1] for a in n.actions
                                 if a.actionId not in kept})
        if not order.nodes or len(order.edges) != len(order.nodes) - 1:
            self._refuse("validationError", order, "an order needs its nodes and one edge between consecutive nodes")
            return False
        if cur is None or order.orderId != cur.orderId:  # a new order: idle until its trajectory comes
            self.trajectory, self.t_start, self.queued, self.stitches = None, None, [], {}
            self.cancelled, self.instant, self._failed = False, [], ()  # (stale action states must not hold the new order up)
            self.earlier = {}
            # (VDA 5050: it stands at the new order's first node; the last node of the order before is no node of this one)
            self.last_node = (order.nodes[0].nodeId, order.nodes[0].sequenceId)
        self.order = order
        if self._pending_for(order):
            begin_route(self, self.pending, now)
        elif self.trajectory is None and self.pending is not None and not off_route(order, self.pending):
            begin_route(self, self.pending, now)  # (a late joiner: the route's trajectory came with an earlier update)
        return True

    def waits_for_trajectory(self, order: Order) -> bool:
        """Is ``order`` an update of its order that it could take but for its trajectory (not on
        the route it drives, ``mission.vda.releases``, and none came for it yet)?"""
        cur = self.order
        if cur is None or order.orderId != cur.orderId or order.orderUpdateId <= cur.orderUpdateId or self.cancelled:
            return False
        drives = self.queued[-1][1] if self.queued else self.trajectory
        return drives is not None and not self._pending_for(order) and off_route(order, drives) != ""

    def _pending_for(self, order: Order) -> bool:
        """Has the trajectory of exactly this update come already (before its order, as the service sends them)?"""
        p = self.pending
        return p is not None and (p.orderId, p.orderUpdateId) == (order.orderId, order.orderUpdateId)

    def accept_trajectory(self, msg: TrajectoryMessage, now: float) -> None:
        take_trajectory(self, msg, now)

    def stitch_node(self, now: float) -> tuple[tuple[str, int], str]:
        """Where an update must start: the last node of the base when the order has a horizon
        (nodes not released), else the next node."""
        base = [n for n in self.order.nodes if n.released]
        if len(base) < len(self.order.nodes):
            return (base[-1].nodeId, base[-1].sequenceId), "last base node"
        return self.next_node(now), "next node"

    def next_node(self, now: float) -> tuple[str, int]:
        """The first node of the current order (its latest update) not yet reached, the one its
        state reports first (the last node reached when the order is done)."""
        self._advance(now)
        if self.order is None:
            return self.last_node
        ahead = [n for n in self.order.nodes if n.sequenceId > self.last_node[1]]
        return (ahead[0].nodeId, ahead[0].sequenceId) if ahead else self.last_node

    # --- outputs ----------------------------------------------------------------------------
    def _stand(self, now: float) -> float:
        """Its own stops (``OwnStops``): the clock time up to which it has driven, ``now`` or when
        its current stop began; a stop wholly past moved its timeline later by its length (a
        stop when it stood anyway, done or held, costs nothing)."""
        if self.own is None or self.t_start is None or self.trajectory is None:
            return now
        if self._own_next is None:
            at, dur = self.own.draw(0.0)
            self._own_next = (self.t_start + at / self.speed, dur / self.speed)
        begin, dur = self._own_next
        while now >= begin + dur:
            moving = self.paused_at is None and (begin - self.t_start) * self.rate < self._base_cap(begin) - 1e-9
            if moving:
                self.t_start += dur
                self.own_stopped_s += dur * self.speed
            at, d = self.own.draw(0.0)
            begin, dur = begin + dur + at / self.speed, d / self.speed
            self._own_next = (begin, dur)
        self.standing_until = begin + dur if now >= begin else None
        return min(now, begin)

    def _base_cap(self, when: float) -> float:
        """The trajectory time it may not drive past at clock time ``when`` (its base's end, its end)."""
        tr = self.trajectory
        cap = self._base_end(tr)
        end = float(tr.stops[-1].depart_s) if tr.stops else float(tr.t[-1])
        return min(cap, end) if cap is not None else end

    def _tau(self, now: float) -> float:
        if self.paused_at is not None:
            now = min(now, self.paused_at)  # it stands still while paused
        now = self._stand(now)
        tau = (now - self.t_start) * self.rate
        cap = self._base_end(self.trajectory)
        self.capped = cap is not None and tau >= cap
        if cap is not None and tau > cap:  # at the end of its base: it waits there (its timeline with it)
            self.t_start += (tau - cap) / self.rate
            tau = cap
        halt = halt_time(self, self.trajectory)
        if halt is not None and tau >= halt - self.sees_s:
            report_blocked(self, self.trajectory)
        return tau if halt is None else min(tau, halt)

    def _base_end(self, tr) -> float | None:
        """When the robot, driving ``tr``, leaves the last released node of its order (the end of
        its base, where it must wait for more); None when the whole order is released."""
        if tr is None or self.order is None or all(n.released for n in self.order.nodes):
            return None
        released = {n.sequenceId for n in self.order.nodes if n.released}
        ends = [st.depart_s for st in tr.stops if st.sequenceId in released]
        return max(ends) if ends else 0.0

    def _advance(self, now: float) -> None:
        if self.trajectory is None or self.t_start is None:
            return
        tau = self._tau(now)
        while self.queued:  # updates in the order they came, each stitched on the one before
            stitch, msg = self.queued[0]
            at = next((s for s in self.trajectory.stops if (s.nodeId, s.sequenceId) == stitch), None)
            leave = at.depart_s if at is not None else self.trajectory.t[-1]
            if tau < leave:
                break
            self.t_start += leave / self.rate  # left the stitching node: the update's trajectory starts here
            self.trajectory = msg
            self.queued.pop(0)
            tau = self._tau(now)
        reached = [s for s in self.trajectory.stops if s.eta_s <= tau]
        if reached:
            self.last_node = (reached[-1].nodeId, reached[-1].sequenceId)

    def refusal(self, order: Order) -> str:
        """Why ``order`` was not taken (its latest error), or '' for a duplicate."""
        for e in reversed(self.errors):
            refs = {r.referenceKey: r.referenceValue for r in e.errorReferences}
            if refs.get("orderId") == order.orderId and refs.get("orderUpdateId") == str(order.orderUpdateId):
                return f"{e.errorType}: {e.errorDescription}"
        return "a duplicate of the order it has"

    def state(self, now: float, stamp: str, commit: bool = True) -> State:
        """Its VDA 5050 state at ``now``, with the next headerId; ``commit=False``: a look at it
        that is not sent (the headerId is used by the next state that is)."""
        st = reported_state(self, now, stamp)
        if commit:
            self.header_id = st.headerId
        return st

    def _action_states(self, now: float, tau: float | None = None) -> tuple[ActionState, ...]:
        tau = min(max(self._tau(now), 0.0), self.trajectory.t[-1]) if tau is None else tau
        return action_states(self.order, self.trajectory, self.queued, tau, self.readings, tuple(self.earlier.values()))

    def _sample(self, tau: float) -> tuple[float, float, float, float]:
        tr = self.trajectory
        if self._arrays is None or self._arrays[0] is not tr:  # (the message's tuples as arrays, once per trajectory)
            self._arrays = (tr, *(np.asarray(v, dtype=float) for v in (tr.t, tr.x, tr.y, tr.yaw, tr.v)))
        _tr, t, x, y, yaw, v = self._arrays
        k = min(int(np.searchsorted(t, tau)), len(t) - 1)
        return float(np.interp(tau, t, x)), float(np.interp(tau, t, y)), float(yaw[k]), float(np.interp(tau, t, v))


def _ahead(sim: RobotSim, seq: int) -> tuple[tuple, tuple]:
    """The node and edge states of ``sim``'s order after sequenceId ``seq`` (the models are
    frozen: made once per order and node, not with every state)."""
    order = sim.order
    if sim._ahead is None or sim._ahead[0] is not order or sim._ahead[1] != seq:
        nodes = tuple(NodeState(nodeId=n.nodeId, sequenceId=n.sequenceId, released=n.released, nodePosition=n.nodePosition)
                      for n in order.nodes if n.sequenceId > seq)
        edges = tuple(EdgeState(edgeId=e.edgeId, sequenceId=e.sequenceId, released=e.released) for e in order.edges if e.sequenceId > seq)
        sim._ahead = (order, seq, nodes, edges)
    return sim._ahead[2], sim._ahead[3]


_FULL = BatteryState(batteryCharge=100.0, charging=False)  # (frozen models: one for every state)


@functools.lru_cache(maxsize=64)
def _factor_info(speed: float) -> tuple:
    """The state's ``information``: the simulated robot's time factor."""
    return (Info(infoType=TIME_FACTOR_INFO, infoDescription=f"{speed:g}", infoLevel="INFO"),)


def reported_state(sim: RobotSim, now: float, stamp: str) -> State:
    """The VDA 5050 state ``sim`` reports at ``now`` (its clock), stamped ``stamp``, with the
    headerId after its last: where it is on its order, what is left of it, its actions."""
    sim._advance(now)
    base = {"headerId": sim.header_id + 1, "timestamp": stamp, "manufacturer": sim.manufacturer, "serialNumber": sim.serial,
            "information": _factor_info(sim.speed)}
    battery = _FULL
    if sim.order is None or sim.trajectory is None:
        x, y, th = sim.pose
        waiting = sim.order is not None and not sim.cancelled  # (taken, its trajectory still to come: every node ahead)
        ahead, edges = _ahead(sim, sim.last_node[1]) if waiting else ((), ())
        return State(**base, orderId=sim.order.orderId if sim.order else "", orderUpdateId=sim.order.orderUpdateId if sim.order else 0,
                     lastNodeId=sim.last_node[0], lastNodeSequenceId=sim.last_node[1], nodeStates=ahead, edgeStates=edges,
                     agvPosition=AgvPosition(x=x, y=y, theta=th, mapId=sim.map_id, positionInitialized=True),
                     velocity=Velocity(vx=0.0, vy=0.0, omega=0.0), driving=False, paused=sim.paused_at is not None,
                     actionStates=(sim._failed if sim.cancelled else ()) + tuple(sim.instant), batteryState=battery,
                     errors=tuple(sim.errors))
    tr = sim.trajectory
    x, y, yaw, v, tau = driven(sim, now)
    seq = sim.last_node[1]
    done = tau >= tr.stops[-1].depart_s
    node_states, edge_states = ((), ()) if done else _ahead(sim, seq)
    return State(**base, orderId=sim.order.orderId, orderUpdateId=sim.order.orderUpdateId, lastNodeId=sim.last_node[0],
                 lastNodeSequenceId=seq, nodeStates=node_states, edgeStates=edge_states,
                 agvPosition=AgvPosition(x=x, y=y, theta=yaw, mapId=sim.map_id, positionInitialized=True),
                 velocity=Velocity(vx=v, vy=0.0, omega=0.0), driving=bool(v > 1e-6 and not done), paused=sim.paused_at is not None,
                 actionStates=sim._action_states(now, tau) + tuple(sim.instant), batteryState=battery, errors=tuple(sim.errors))


def take_trajectory(sim: RobotSim, msg: TrajectoryMessage, now: float) -> None:
    """A trajectory message: the route of an update to come (kept until its order), of the
    order it has (an update it took, taken over at its stitching node; or, driving nothing
    yet, the route's trajectory of an earlier update that its order lies on:
    ``mission.vda.releases``); a route it drives already changes nothing."""
    if msg.serialNumber != sim.serial:
        return
    have = [t for t in [sim.trajectory, *(q for _s, q in sim.queued)] if t is not None]
    if any((t.orderId, t.orderUpdateId) == (msg.orderId, msg.orderUpdateId) or same_route(t, msg) for t in have):
        return  # (a repeated trajectory changes nothing)
    cur = sim.order
    if cur is not None and msg.orderId == cur.orderId and msg.orderUpdateId <= cur.orderUpdateId:
        if msg.orderUpdateId == cur.orderUpdateId or msg.orderUpdateId in sim.stitches or (not have and not off_route(cur, msg)):
            begin_route(sim, msg, now)
        return  # (an older route than the one it drives: nothing to do)
    sim.pending = msg


def begin_route(sim: RobotSim, msg: TrajectoryMessage, now: float) -> None:
    """Drive ``msg``: an update's route, taken over when it leaves the update's stitching node;
    else from its order's first node on."""
    sim.pending = None
    stitch = sim.stitches.pop(msg.orderUpdateId, None)
    if stitch is not None and sim.trajectory is not None and sim.trajectory.orderId == msg.orderId:
        sim.queued.append((stitch, msg))  # an update: taken over when the robot leaves the stitching node
        sim._advance(now)
        return
    sim.queued = []
    # it stands at its order's first node: the trajectory from when it leaves it (node 0: t = 0)
    first = (sim.order.nodes[0].nodeId, sim.order.nodes[0].sequenceId) if sim.order is not None else None
    at = next((st for st in msg.stops if (st.nodeId, st.sequenceId) == first), msg.stops[0])
    sim.trajectory, sim.t_start = msg, now - at.depart_s / sim.rate
    sim.last_node = (at.nodeId, at.sequenceId)


def driven(sim: RobotSim, now: float) -> tuple[float, float, float, float, float]:
    """Where ``sim`` is at ``now`` on the trajectory it drives (it has one): x, y, yaw, its
    speed (0 while paused, stopped on its own or waiting at its base's end) and the trajectory
    time; kept as its pose."""
    tr = sim.trajectory
    tau = min(max(sim._tau(now), 0.0), tr.t[-1])
    x, y, yaw, v = sim._sample(tau)
    if sim.paused_at is not None and sim.paused_pose is not None:
        x, y, yaw = sim.paused_pose
    if sim.paused_at is not None or sim.standing_until is not None or sim.capped:
        v = 0.0  # paused, stopped on its own, or waiting at its base's end
    sim.pose = (x, y, yaw)
    return x, y, yaw, v, tau


def visualization(sim: RobotSim, now: float, stamp: str, header_id: int) -> Visualization:
    """The VDA 5050 visualization ``sim`` sends at ``now``: its position and velocity, as its state would give them."""
    sim._advance(now)
    if sim.order is None or sim.trajectory is None:
        (x, y, yaw), v = sim.pose, 0.0
    else:
        x, y, yaw, v, tau = driven(sim, now)
        v = v if tau < sim.trajectory.stops[-1].depart_s else 0.0
    return Visualization(headerId=header_id, timestamp=stamp, manufacturer=sim.manufacturer, serialNumber=sim.serial,
                         agvPosition=AgvPosition(x=x, y=y, theta=yaw, mapId=sim.map_id, positionInitialized=True),
                         velocity=Velocity(vx=v, vy=0.0, omega=0.0))


def carry_out_instant(sim: RobotSim, actions, now: float) -> None:
    """Carry out the VDA 5050 instant ``actions`` given to ``sim`` at ``now`` (see the module
    docstring), each answered in its state."""
    for a in actions:
        status, why = "FINISHED", None
        if a.actionType == "cancelOrder":
            if sim.order is None or sim.cancelled or sim.finished(now):
                status, why = "FAILED", "noOrderToCancel: no order is running"
            else:
                sim._cancel(now)
        elif a.actionType == "startPause":
            if sim.paused_at is None:
                sim._advance(now)
                sim.paused_at = now
                # where it stands while paused: an update taken over meanwhile (a base extended at the
                # gate it waits at) re-samples its timeline on the update's own trajectory, a millimetre
                # off the old one's sample; a paused robot does not move
                sim.paused_pose = None
                if sim.trajectory is not None and sim.t_start is not None:
                    sim.paused_pose = sim._sample(min(max(sim._tau(now), 0.0), sim.trajectory.t[-1]))[:3]
        elif a.actionType == "stopPause":
            if sim.paused_at is not None:
                if sim.t_start is not None:
                    sim.t_start += now - sim.paused_at  # the rest of its timeline moves later by the pause
                sim.paused_at, sim.paused_pose = None, None
        elif a.actionType in ("stateRequest", "factsheetRequest"):
            sim.requested.append("state" if a.actionType == "stateRequest" else "factsheet")
        else:
            status, why = "FAILED", f"unsupported action type {a.actionType!r}"
        sim.instant = [s for s in sim.instant if s.actionId != a.actionId][-(MAX_INSTANT - 1):]
        sim.instant.append(ActionState(actionId=a.actionId, actionType=a.actionType, actionStatus=status, resultDescription=why))


def halt_time(sim: RobotSim, tr) -> float | None:
    """When the robot, driving ``tr``, stops before its obstacle (None: its path is clear)."""
    if sim.obstacle is None or tr is None:
        return None
    key = (tr.orderId, tr.orderUpdateId)
    if key not in sim._halts:
        from planner.polygons import distance

        near = np.nonzero(distance(sim.obstacle, np.asarray(tr.x), np.asarray(tr.y)) <= OBSTACLE_MARGIN_M)[0]
        sim._halts[key] = float(tr.t[max(int(near[0]) - 1, 0)]) if len(near) else None
    return sim._halts[key]


def report_blocked(sim: RobotSim, tr) -> None:
    """Its path is blocked ahead: a VDA 5050 error naming the order and the polygon, once."""
    if any(e.errorType == BLOCKED and {r.referenceKey: r.referenceValue for r in e.errorReferences}.get("orderUpdateId")
           == str(tr.orderUpdateId) for e in sim.errors):
        return
    refs = (ErrorReference(referenceKey="orderId", referenceValue=tr.orderId),
            ErrorReference(referenceKey="orderUpdateId", referenceValue=str(tr.orderUpdateId)),
            ErrorReference(referenceKey="polygon", referenceValue=" ".join(f"{x!r},{y!r}" for x, y in sim.obstacle)))
    sim.errors = (sim.errors + [Error(errorType=BLOCKED, errorReferences=refs, errorLevel="WARNING",
                                        errorDescription="path blocked ahead: stopped before it")])[-MAX_ERRORS:]


def action_states(order: Order, tr: TrajectoryMessage, queued, tau: float, readings=None, earlier=()) -> tuple[ActionState, ...]:
    """An order's actions at trajectory time ``tau``: WAITING before their node, RUNNING there,
    FINISHED after (with an update queued, the timing holds up to its stitching node only);
    ``earlier``: (Action, node sequenceId) of the order's earlier updates that this one no longer
    lists (a node passed, or the stitching node): their states are kept, as VDA 5050 keeps
    action states until a new order. An inspection done carries its reading (``readings``:
    mission.sim.readings.Readings): FINISHED with ``{"value", "unit"}``, or FAILED with the
    reason."""
    when = {s.sequenceId: s for s in tr.stops}
    if queued:
        when = {q: st for q, st in when.items() if q <= queued[0][0][1]}
    actions = []
    listed = [(a, n.sequenceId) for n in order.nodes for a in n.actions]
    for k, (a, seq) in enumerate([*earlier, *listed]):
        st = when.get(seq)
        result = None
        if st is None and k < len(earlier):  # (passed: its node is behind the trajectory now driven)
            status = "FINISHED"
        elif st is None or tau < st.eta_s:
            status = "WAITING"
        elif tau < st.depart_s:
            status = "RUNNING"
        else:
            status = "FINISHED"
        if status == "FINISHED" and readings is not None and a.actionType == "inspect":
            status, result = readings.result(a.parameter("pointId"))
        actions.append(ActionState(actionId=a.actionId, actionType=a.actionType, actionStatus=status, resultDescription=result))
    return tuple(actions)
