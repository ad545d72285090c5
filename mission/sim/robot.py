"""A simulated robot: it follows its order's trajectory and reports VDA 5050 state.

``RobotSim`` is the robot without I/O: give it orders and trajectory messages and a time, ask
it for its state. ``RobotNode`` puts it on Zenoh: late-joiner subscriptions to its order and
trajectory, a liveliness token, ``connection`` ONLINE/OFFLINE, and ``state`` at a steady rate.
Time runs ``speed`` times faster than the injected clock.

Order handling: a new orderId is taken when the robot is idle; the same orderId with a higher
orderUpdateId is an update and must start at the robot's next node (the first node it has not
reached; its last node once the order is done): the robot drives on to that node and does what
the old order asked there, then follows the update's trajectory. A lower orderUpdateId is stale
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

import threading
import time
from collections.abc import Callable

import numpy as np

from transport.messages import (
    ActionState,
    AgvPosition,
    BatteryState,
    Connection,
    TIME_FACTOR_INFO,
    EdgeState,
    AgvAction,
    Error,
    ErrorReference,
    Factsheet,
    Info,
    InstantActions,
    PhysicalParameters,
    ProtocolFeatures,
    NodeState,
    Order,
    State,
    TrajectoryMessage,
    Velocity,
    decode,
    encode,
    timestamp,
)
from mission.vda.reports import BLOCKED
from transport.zenoh import RobotLink
from transport.errors import TransportError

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
        self._arrays: tuple | None = None  # (trajectory, t, x, y, yaw, v) as arrays, for sampling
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
        """Carry out instant actions (see the module docstring)."""
        for a in actions:
            status, why = "FINISHED", None
            if a.actionType == "cancelOrder":
                if self.order is None or self.cancelled or self.finished(now):
                    status, why = "FAILED", "noOrderToCancel: no order is running"
                else:
                    self._cancel(now)
            elif a.actionType == "startPause":
                if self.paused_at is None:
                    self._advance(now)
                    self.paused_at = now
                    # where it stands while paused: an update taken over meanwhile (a base extended at the
                    # gate it waits at) re-samples its timeline on the update's own trajectory, a millimetre
                    # off the old one's sample; a paused robot does not move
                    self.paused_pose = None
                    if self.trajectory is not None and self.t_start is not None:
                        self.paused_pose = self._sample(min(max(self._tau(now), 0.0), self.trajectory.t[-1]))[:3]
            elif a.actionType == "stopPause":
                if self.paused_at is not None:
                    if self.t_start is not None:
                        self.t_start += now - self.paused_at  # the rest of its timeline moves later by the pause
                    self.paused_at, self.paused_pose = None, None
            elif a.actionType in ("stateRequest", "factsheetRequest"):
                self.requested.append("state" if a.actionType == "stateRequest" else "factsheet")
            else:
                status, why = "FAILED", f"unsupported action type {a.actionType!r}"
            self.instant = [s for s in self.instant if s.actionId != a.actionId][-(MAX_INSTANT - 1):]
            self.instant.append(ActionState(actionId=a.actionId, actionType=a.actionType, actionStatus=status, resultDescription=why))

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
            self.stitches[order.orderUpdateId] = want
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
        if self.pending is not None and (self.pending.orderId, self.pending.orderUpdateId) == (order.orderId, order.orderUpdateId):
            self._begin(self.pending, now)
        return True

    def accept_trajectory(self, msg: TrajectoryMessage, now: float) -> None:
        if msg.serialNumber != self.serial:
            return
        if self.order is not None and (msg.orderId, msg.orderUpdateId) == (self.order.orderId, self.order.orderUpdateId):
            have = [(t.orderId, t.orderUpdateId) for t in [self.trajectory, *(q for _s, q in self.queued)] if t is not None]
            if (msg.orderId, msg.orderUpdateId) not in have:  # (a repeated trajectory changes nothing)
                self._begin(msg, now)
        else:
            self.pending = msg

    def _begin(self, msg: TrajectoryMessage, now: float) -> None:
        self.pending = None
        stitch = self.stitches.pop(msg.orderUpdateId, None)
        if stitch is not None and self.trajectory is not None and self.trajectory.orderId == msg.orderId:
            self.queued.append((stitch, msg))  # an update: taken over when the robot leaves the stitching node
            self._advance(now)
            return
        self.queued = []
        self.trajectory, self.t_start = msg, now
        self.last_node = (msg.stops[0].nodeId, msg.stops[0].sequenceId)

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

    def state(self, now: float, stamp: str) -> State:
        self._advance(now)
        self.header_id += 1
        base = {"headerId": self.header_id, "timestamp": stamp, "manufacturer": self.manufacturer, "serialNumber": self.serial,
                "information": (Info(infoType=TIME_FACTOR_INFO, infoDescription=f"{self.speed:g}", infoLevel="INFO"),)}
        battery = BatteryState(batteryCharge=100.0, charging=False)
        if self.order is None or self.trajectory is None:
            x, y, th = self.pose
            waiting = self.order is not None and not self.cancelled  # (taken, its trajectory still to come: every node ahead)
            ahead = tuple(NodeState(nodeId=n.nodeId, sequenceId=n.sequenceId, released=n.released, nodePosition=n.nodePosition)
                          for n in self.order.nodes if n.sequenceId > self.last_node[1]) if waiting else ()
            edges = tuple(EdgeState(edgeId=e.edgeId, sequenceId=e.sequenceId, released=e.released)
                          for e in self.order.edges if e.sequenceId > self.last_node[1]) if waiting else ()
            return State(**base, orderId=self.order.orderId if self.order else "", orderUpdateId=self.order.orderUpdateId if self.order else 0,
                         lastNodeId=self.last_node[0], lastNodeSequenceId=self.last_node[1], nodeStates=ahead, edgeStates=edges,
                         agvPosition=AgvPosition(x=x, y=y, theta=th, mapId=self.map_id, positionInitialized=True),
                         velocity=Velocity(vx=0.0, vy=0.0, omega=0.0), driving=False, paused=self.paused_at is not None,
                         actionStates=(self._failed if self.cancelled else ()) + tuple(self.instant), batteryState=battery,
                         errors=tuple(self.errors))
        tr = self.trajectory
        tau = min(max(self._tau(now), 0.0), tr.t[-1])
        x, y, yaw, v = self._sample(tau)
        if self.paused_at is not None and self.paused_pose is not None:
            x, y, yaw = self.paused_pose
        if self.paused_at is not None or self.standing_until is not None or self.capped:
            v = 0.0  # paused, stopped on its own, or waiting at its base's end
        self.pose = (x, y, yaw)
        seq = self.last_node[1]
        done = tau >= tr.stops[-1].depart_s
        node_states = () if done else tuple(
            NodeState(nodeId=n.nodeId, sequenceId=n.sequenceId, released=n.released, nodePosition=n.nodePosition)
            for n in self.order.nodes if n.sequenceId > seq)
        edge_states = () if done else tuple(
            EdgeState(edgeId=e.edgeId, sequenceId=e.sequenceId, released=e.released) for e in self.order.edges if e.sequenceId > seq)
        return State(**base, orderId=self.order.orderId, orderUpdateId=self.order.orderUpdateId, lastNodeId=self.last_node[0],
                     lastNodeSequenceId=seq, nodeStates=node_states, edgeStates=edge_states,
                     agvPosition=AgvPosition(x=x, y=y, theta=yaw, mapId=self.map_id, positionInitialized=True),
                     velocity=Velocity(vx=v, vy=0.0, omega=0.0), driving=bool(v > 1e-6 and not done), paused=self.paused_at is not None,
                     actionStates=self._action_states(now, tau) + tuple(self.instant), batteryState=battery, errors=tuple(self.errors))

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


def limits_of(robot, speed_max: float | None = None) -> dict:
    """The factsheet limits of a simulated robot made to a site's robot (mission.site.config.RobotConfig):
    its limits as the site says, or a top speed of ``speed_max`` (a vehicle slower than the site thinks)."""
    return {"speed_max": robot.vmax if speed_max is None else speed_max, "acceleration_max": robot.amax,
            "deceleration_max": robot.bmax, "radius": robot.radius}


def simulated(site, robot_id: str, told: dict | None = None, day: str = "", **options) -> RobotSim:
    """The simulated robot ``robot_id`` of ``site`` (a mission.site.config.Site), from its start,
    reading the site's points (``mission.sim.readings``: plausible values of ``day``, or as
    ``told``: point id -> a value, 'fail', a position word); ``options`` as RobotSim's."""
    from mission.sim.readings import Readings

    r = site.robot(robot_id)
    return RobotSim(r.id, r.manufacturer, r.start, site.config.site, readings=Readings.of_site(site.config.inspection, told, day), **options)


def factsheet(serial: str, manufacturer: str, header_id: int, stamp: str, speed_max: float, acceleration_max: float,
              deceleration_max: float, radius: float, actions=ACTIONS) -> Factsheet:
    """A simulated robot's VDA 5050 factsheet: a differential-drive inspection robot of
    footprint radius ``radius`` with these limits, that can do ``actions``."""
    scopes = {"inspect": ("NODE",)}
    return Factsheet(
        headerId=header_id, timestamp=stamp, manufacturer=manufacturer, serialNumber=serial,
        typeSpecification={"seriesName": "patrol-sim", "seriesDescription": "simulated substation inspection robot", "agvKinematic": "DIFF",
                           "agvClass": "CARRIER", "maxLoadMass": 0.0, "localizationTypes": ["NATURAL"], "navigationTypes": ["AUTONOMOUS"]},
        physicalParameters=PhysicalParameters(speedMin=0.0, speedMax=speed_max, accelerationMax=acceleration_max, decelerationMax=deceleration_max,
                                              heightMax=1.0, width=2 * radius, length=2 * radius),
        protocolLimits={"maxStringLens": {}, "maxArrayLens": {}, "timing": {"minOrderInterval": 0.0, "minStateInterval": 0.05}},
        protocolFeatures=ProtocolFeatures(agvActions=tuple(AgvAction(actionType=a, actionScopes=scopes.get(a, ("INSTANT",))) for a in actions)),
        agvGeometry={}, loadSpecification={})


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


class RobotNode:
    """A RobotSim on a link: a Zenoh session (``transport.zenoh.RobotLink``: late-joiner
    subscriptions, a liveliness token) or any link with the same ``put`` / ``subscribe`` /
    ``close`` (``transport.mqtt.MqttRobotLink``: a plain VDA 5050 vehicle on MQTT).
    ``close()`` publishes OFFLINE and undeclares everything."""

    def __init__(self, session, sim: RobotSim, rate_hz: float = 10.0, clock: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time, log: Callable[[str], None] = lambda _m: None, limits: dict | None = None,
                 link=None):
        """``limits``: speed_max, acceleration_max, deceleration_max, radius for its factsheet
        (published at start, cached, and again on a factsheetRequest); None: no factsheet.
        ``link``: where it talks (default: ``session``, a Zenoh session)."""
        self.session, self.sim, self.rate_hz, self.clock, self.wall, self.log = session, sim, rate_hz, clock, wall, log
        self.limits = limits
        self._lock = threading.Lock()
        self._sending = threading.Lock()  # one state put at a time, in headerId order
        self._stop = threading.Event()
        self.link = link if link is not None else RobotLink(session, sim.manufacturer, sim.serial)
        self.bad_messages = 0  # refused as malformed
        self.received = {"order": 0, "trajectory": 0}
        self.failures = 0  # handling raised: a bug (the robot goes on)
        self.muted_until = 0.0  # clock time until which no state is sent (mute(): a link that drops reports)
        self.drop_orders = 0  # the next this many orders are lost on the way (a lossy link, for tests)
        self.publish_factsheet()
        self._connection("ONLINE")
        self.link.subscribe({"order": self._on_order, "trajectory": self._on_trajectory, "instantActions": self._on_instant})
        self.thread = threading.Thread(target=self._run, name=f"robot-{sim.serial}", daemon=True)
        self.thread.start()

    @classmethod
    def over_mqtt(cls, broker: str, sim: RobotSim, tls=None, **kw) -> RobotNode:
        """The robot as a plain VDA 5050 vehicle on an MQTT broker (``HOST:PORT``), its last
        will a retained CONNECTIONBROKEN; ``tls``: (CA, certificate, key) files."""
        from transport.mqtt import MqttRobotLink

        sim.header_id += 1
        will = encode(Connection(headerId=sim.header_id, timestamp=timestamp(kw.get("wall", time.time)()), manufacturer=sim.manufacturer,
                                 serialNumber=sim.serial, connectionState="CONNECTIONBROKEN"))
        return cls(None, sim, link=MqttRobotLink(broker, sim.manufacturer, sim.serial, will, tls=tls), **kw)

    def connection_message(self, state: str) -> bytes:
        sim = self.sim
        sim.header_id += 1
        return encode(Connection(headerId=sim.header_id, timestamp=timestamp(self.wall()), manufacturer=sim.manufacturer,
                                 serialNumber=sim.serial, connectionState=state))

    def _connection(self, state: str) -> None:
        self.link.put("connection", self.connection_message(state))

    def _decode(self, model, data: bytes):
        """The message as ``model``, or None (counted and logged) if it is malformed."""
        try:
            return decode(model, data)
        except TransportError as exc:
            self.bad_messages += 1
            self.log(f"{self.sim.serial}: refused a malformed message: {exc}")
            return None

    def _on_order(self, data: bytes) -> None:
        self.received["order"] += 1
        if self.drop_orders > 0:  # (a lossy link, for tests: this order never arrived)
            self.drop_orders -= 1
            self.log(f"{self.sim.serial}: an order lost on the way")
            return
        if not data:
            self.log(f"{self.sim.serial}: no current order (the service cleared its last one)")
            return
        order = self._decode(Order, data)
        if order is None:
            return
        try:
            with self._lock:
                taken = self.sim.accept_order(order, self.clock())
        except Exception as exc:  # a bug; the robot goes on
            self.failures += 1
            self.log(f"{self.sim.serial}: order handling failed: {exc!r}")
            return
        self.log(f"{self.sim.serial}: order {order.orderId} update {order.orderUpdateId} "
                 + ("taken" if taken else f"not taken: {self.sim.refusal(order)}"))
        self.publish_state()  # (VDA 5050: a state on every event; an order taken or refused is one)

    def _on_trajectory(self, data: bytes) -> None:
        self.received["trajectory"] += 1
        if not data:
            return
        msg = self._decode(TrajectoryMessage, data)
        if msg is not None:
            try:
                with self._lock:
                    self.sim.accept_trajectory(msg, self.clock())
            except Exception as exc:
                self.failures += 1
                self.log(f"{self.sim.serial}: trajectory handling failed: {exc!r}")

    def _on_instant(self, data: bytes) -> None:
        msg = self._decode(InstantActions, data)
        if msg is None or msg.serialNumber != self.sim.serial:
            return
        try:
            with self._lock:
                self.sim.instant_actions(msg.actions, self.clock())
                asked, self.sim.requested = self.sim.requested, []
        except Exception as exc:
            self.failures += 1
            self.log(f"{self.sim.serial}: instant actions failed: {exc!r}")
            return
        self.log(f"{self.sim.serial}: instant actions " + ", ".join(a.actionType for a in msg.actions))
        if "factsheet" in asked:
            self.publish_factsheet()
        self.publish_state()  # what they did is reported at once (and a stateRequest is answered)

    def publish_factsheet(self) -> None:
        if self.limits is not None:
            with self._lock:
                self.sim.header_id += 1
                fs = factsheet(self.sim.serial, self.sim.manufacturer, self.sim.header_id, timestamp(self.wall()), **self.limits)
            self.link.put("factsheet", encode(fs))

    def publish_state(self) -> State:
        with self._sending:  # (headerIds go out in the order they are given: the cycle and an event's state never swap)
            with self._lock:
                st = self.sim.state(self.clock(), timestamp(self.wall()))
            self.link.put("state", encode(st))
        return st

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = self.clock()
        while not self._stop.is_set():
            try:
                if self.clock() >= self.muted_until:
                    self.publish_state()
            except Exception as exc:  # keep reporting: a robot must not die of one bad cycle
                self.log(f"{self.sim.serial}: state cycle failed: {exc}")
            next_t += period
            self._stop.wait(max(0.0, next_t - self.clock()))

    def mute(self, seconds: float) -> None:
        """Send no state for ``seconds`` (of the clock): what the service sees of a link outage,
        while the robot drives on."""
        self.muted_until = self.clock() + seconds

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)
        try:
            self._connection("OFFLINE")
            self.link.close()
        except Exception:
            pass
