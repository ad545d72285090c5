"""From a robot's plan to VDA 5050 messages: one order (and our trajectory message) per robot.

Nodes are where the robot begins (its start, or for an update the node it stitches at), its
stops in order, and the vias the precedence added between them (``mission.traffic.routes``: no
action; where the robot may wait before a shared space, or says it has left one). A node at an
inspection point carries an ``inspect`` action (blockingType HARD, the dwell in
actionParameters). Edges are the route between consecutive nodes, with ``maxSpeed`` (the
highest planned speed on it), ``length`` and the smoothed path as a degree-1 NURBS. Node
sequenceIds are even (node k of a plan is ``start + 2k``; an update goes on from the stitching
node's), edge ones odd, as VDA 5050 counts them. Only the nodes up to ``through`` are released
(the base; by default those planned within ``release_s`` seconds, or all); after it come at
most ``horizon`` nodes not released (the horizon), which the service releases by order
updates (``from_node``: such an update, from where the base ended). The trajectory message
carries the whole route as the robot drives it (``RobotPlan.drive``: without the plan's waits
for other robots, which the base enforces), once per route: an update that only extends the
base comes without one (``mission.vda.releases``: how the robot tells the two apart).
"""

from __future__ import annotations

import threading
import weakref
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from mission.site.nodes import inspect_action, is_point, order_of
from mission.traffic.routes import node_times, route_nodes
from transport.messages import Action, ActionParameter, ControlPoint, Edge, Node, NodePosition, NurbsTrajectory, Order, StopEta, TrajectoryMessage

if TYPE_CHECKING:  # (a plan's robot is given: the planning builds it and asks for its order nodes, with no import back)
    from mission.planning.plan import RobotPlan

NURBS_SPACING_M = 0.5  # control points of an edge's polyline at most this far apart
# decimals the messages keep (the JSON of a float's 17 digits is most of a message): samples'
# time to the microsecond, positions and arc length to 0.1 mm, yaw to 10 µrad,
# speed and acceleration to 0.1 mm/s (/s); NURBS control points to 0.1 mm, knots to 1e-6
SAMPLE_DIGITS = {"t": 6, "x": 4, "y": 4, "s": 4, "yaw": 5, "v": 4, "a": 4}
POINT_DIGITS, KNOT_DIGITS = 4, 6


class OrderNode(NamedTuple):
    """A node of a robot plan's orders: id, sequenceId, position, metres along the route, when
    its drive timeline reaches and leaves it, and its timeline stop (-1: where it begins,
    None: a via)."""

    id: str
    seq: int
    x: float
    y: float
    s_m: float
    eta_s: float
    depart_s: float
    stop: int | None


_NODES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # RobotPlan -> its order_nodes (plans never change)
_ROUTES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # RobotPlan -> its last trajectory message (the samples are the plan's)
_NODES_LOCK = threading.Lock()  # (the service's threads ask together)


def order_nodes(rp: RobotPlan) -> tuple[OrderNode, ...]:
    """Every node of ``rp``'s route, from where it begins (node 0), with its sequenceId. Kept
    with the plan: the service asks for them on every state a robot sends."""
    with _NODES_LOCK:
        known = _NODES.get(rp)
    if known is not None:
        return known
    timed = rp.drive or rp.timed
    nodes = route_nodes(rp.start.node_id, rp.start.pose[:2], timed, rp.vias)
    eta, dep = node_times(nodes, timed)
    out = tuple(OrderNode(n.id, rp.start.sequence_id + 2 * k, n.x, n.y, n.s_m, float(eta[k]), float(dep[k]), n.stop)
                for k, n in enumerate(nodes))
    with _NODES_LOCK:
        _NODES[rp] = out
    return out


def released_through(rp: RobotPlan, from_node: int, release_s: float | None, nodes=None) -> int:
    """The index of the last node an order starting at node ``from_node`` releases: those
    planned to be reached at most ``release_s`` after it leaves that node (at least the next
    one; all of them when ``release_s`` is None)."""
    nodes = nodes or order_nodes(rp)
    if release_s is None:
        return len(nodes) - 1
    t0 = nodes[from_node].depart_s
    last = min(from_node + 1, len(nodes) - 1)
    while last + 1 < len(nodes) and nodes[last + 1].eta_s - t0 <= release_s:
        last += 1
    return last


def _polyline(rp: RobotPlan) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The whole route as dense samples (s, x, y) in metres along it, and the joints of line and curve."""
    ss, xs, ys, joints = [], [], [], []
    bounds = [0.0] + [st.s_m for st in rp.timed.stops]
    for seg, begin in zip(rp.segments, bounds):
        off = begin
        for leg in seg.route.legs:
            ss.append(off + leg.s)
            xs.append(leg.x)
            ys.append(leg.y)
            joints.append(off + leg.knots)
            off += leg.length_m if leg.length_m >= 1e-4 else 0.0
    s, x, y = np.concatenate(ss), np.concatenate(xs), np.concatenate(ys)
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    return s[keep], x[keep], y[keep], np.concatenate(joints)


def _nurbs(line, s0: float, s1: float, spacing: float = NURBS_SPACING_M) -> NurbsTrajectory:
    """Degree-1 NURBS along the route from ``s0`` to ``s1`` metres: control points about
    ``spacing`` apart (every joint of line and curve kept) and a clamped knot vector by chord length."""
    s, x, y, joints = line
    marks = np.unique(np.concatenate([np.arange(s0, s1, spacing), joints[(joints > s0) & (joints < s1)], [s0, s1]]))
    xs, ys = np.interp(marks, s, x), np.interp(marks, s, y)
    pts = [(round(float(a), POINT_DIGITS), round(float(b), POINT_DIGITS)) for i, (a, b) in enumerate(zip(xs, ys))
           if i == 0 or (a, b) != (xs[i - 1], ys[i - 1])]
    if len(pts) == 1:
        pts = pts * 2
    d = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.array(pts), axis=0).T))])
    u = d / d[-1] if d[-1] > 0 else np.linspace(0.0, 1.0, len(pts))
    knots = [0.0, *(round(k, KNOT_DIGITS) for k in np.clip(u, 0.0, 1.0).tolist()), 1.0]  # m + degree + 1 knots (rounding keeps their order)
    return NurbsTrajectory(degree=1, knotVector=tuple(knots), controlPoints=tuple(ControlPoint(x=px, y=py) for px, py in pts))


def build_order(rp: RobotPlan, mission_id: str, update_id: int, header_id: int, stamp: str, map_id: str,
                release_s: float | None = None, from_node: int = 0, through: int | None = None, horizon: int | None = None,
                route_update: int | None = None) -> tuple[Order, TrajectoryMessage]:
    """The order (``order_message``) and the route's trajectory message (``trajectory_message``,
    named by orderUpdateId ``route_update``, default ``update_id``) of one robot plan."""
    order = order_message(rp, mission_id, update_id, header_id, stamp, map_id, release_s, from_node, through, horizon)
    return order, trajectory_message(rp, mission_id, update_id if route_update is None else route_update, header_id, stamp, map_id)


def order_message(rp: RobotPlan, mission_id: str, update_id: int, header_id: int, stamp: str, map_id: str,
                  release_s: float | None = None, from_node: int = 0, through: int | None = None, horizon: int | None = None) -> Order:
    """The VDA 5050 order of one robot plan in mission ``mission_id`` (its orderId
    ``mission.site.nodes.order_of``: the robot's own), from node ``from_node`` on (an update
    that extends the base: its first node is where the robot's base ended), released through
    node ``through`` (default: the nodes planned within ``release_s`` seconds, all when None),
    then at most ``horizon`` nodes not released (None: the rest of the route), as VDA 5050 has
    an update carry the stitching node, the new base and the horizon."""
    robot = rp.robot
    order_id = order_of(mission_id, robot.id)
    timed = rp.drive or rp.timed
    traj = timed.trajectory
    nodes = order_nodes(rp)
    base_end = released_through(rp, from_node, release_s, nodes) if through is None else max(through, from_node)
    last = len(nodes) - 1 if horizon is None else min(len(nodes) - 1, base_end + horizon)
    line = _polyline(rp)
    first = nodes[from_node]
    th0 = rp.start.pose[2] if from_node == 0 else _yaw(traj, first.depart_s)
    out_nodes = [Node(nodeId=first.id, sequenceId=first.seq, released=True,
                      nodePosition=NodePosition(x=first.x, y=first.y, theta=th0, allowedDeviationXY=0.2, mapId=map_id))]
    edges = []
    for k in range(from_node + 1, last + 1):
        n, prev = nodes[k], nodes[k - 1]
        released = k <= base_end
        actions = ()
        st = timed.stops[n.stop] if n.stop is not None and n.stop >= 0 else None
        if st is not None and is_point(n.id):  # (every point is inspected, a dwell of 0 too: its action says it was)
            actions = (
                Action(
                    actionType="inspect",
                    actionId=inspect_action(order_id, n.seq),
                    actionDescription=f"inspect {n.id}",
                    blockingType="HARD",
                    actionParameters=(ActionParameter(key="pointId", value=n.id), ActionParameter(key="dwell_s", value=st.dwell_s)),
                ),
            )
        out_nodes.append(Node(nodeId=n.id, sequenceId=n.seq, released=released, actions=actions,
                              nodePosition=NodePosition(x=n.x, y=n.y, theta=_yaw(traj, n.depart_s), allowedDeviationXY=0.2, mapId=map_id)))
        moving = (traj.t >= prev.depart_s - 1e-9) & (traj.t <= n.eta_s + 1e-9)
        vmax_edge = float(traj.v[moving].max()) if moving.any() else robot.vmax
        edges.append(Edge(edgeId=f"{prev.id}->{n.id}#{n.seq - 1}", sequenceId=n.seq - 1, released=released,
                          startNodeId=prev.id, endNodeId=n.id, maxSpeed=min(max(vmax_edge, 1e-3), robot.vmax),
                          length=max(n.s_m - prev.s_m, 0.0), trajectory=_nurbs(line, prev.s_m, n.s_m)))
    return Order(headerId=header_id, timestamp=stamp, manufacturer=robot.manufacturer, serialNumber=robot.id, orderId=order_id,
                 orderUpdateId=update_id, nodes=tuple(out_nodes), edges=tuple(edges))


def trajectory_message(rp: RobotPlan, mission_id: str, update_id: int, header_id: int, stamp: str, map_id: str) -> TrajectoryMessage:
    """Our trajectory message of one robot plan: the whole route as the robot drives it, from
    its node 0 (t = 0 there), every node's ETA. It goes once per route (the order's first
    update, and each route update), named by the orderUpdateId it came with
    (``update_id``); the updates that only release more of it come without one, and the robot
    drives them on it (``mission.vda.releases``)."""
    robot = rp.robot
    with _NODES_LOCK:
        made = _ROUTES.get(rp)
    if made is None or made.orderId != order_of(mission_id, robot.id) or made.mapId != map_id:
        traj = (rp.drive or rp.timed).trajectory
        etas = tuple(StopEta(nodeId=n.id, sequenceId=n.seq, eta_s=n.eta_s if k else 0.0, depart_s=n.depart_s if k else 0.0)
                     for k, n in enumerate(order_nodes(rp)))  # (the robot stands at node 0 when its trajectory begins)
        t = np.round(np.asarray(traj.t, dtype=float), SAMPLE_DIGITS["t"])
        keep = np.concatenate([[True], np.diff(t) > 0])  # (a last sample within half a microsecond of the one before: dropped)
        samples = {k: tuple(np.round(np.asarray(getattr(traj, k), dtype=float)[keep], SAMPLE_DIGITS[k]).tolist()) for k in SAMPLE_DIGITS}
        made = TrajectoryMessage(headerId=header_id, timestamp=stamp, manufacturer=robot.manufacturer, serialNumber=robot.id,
                                 orderId=order_of(mission_id, robot.id), orderUpdateId=update_id, mapId=map_id, dt=traj.dt, stops=etas, **samples)
        with _NODES_LOCK:
            _ROUTES[rp] = made
    # (the samples are the plan's, validated once; the header, stamp and orderUpdateId are the message's own)
    return made.model_copy(update={"headerId": header_id, "timestamp": stamp, "orderUpdateId": update_id})


def _yaw(traj, t: float) -> float:
    return float(traj.yaw[min(int(np.searchsorted(traj.t, t - 1e-9)), len(traj.t) - 1)])
