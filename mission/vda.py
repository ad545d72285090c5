"""From a robot's plan to VDA 5050 messages: one order (and our trajectory message) per robot.

Nodes are where the robot begins (its start, or for an update the node it stitches at) and its
stops in order; a node at an inspection point carries an
``inspect`` action (blockingType HARD, the dwell in actionParameters). Edges are the route
between consecutive stops, with ``maxSpeed`` (the highest planned speed on it), ``length`` and
the smoothed path as a degree-1 NURBS. Node sequenceIds are even (0, 2, 4, ...; an update goes on
from the stitching node's), edge ones odd, as VDA 5050 counts them. Everything is released: the whole patrol is the base.
"""

from __future__ import annotations

import numpy as np

from mission.plan import RobotPlan
from transport.messages import Action, ActionParameter, ControlPoint, Edge, Node, NodePosition, NurbsTrajectory, Order, StopEta, TrajectoryMessage

NURBS_SPACING_M = 0.5  # control points of an edge's polyline at most this far apart


def _nurbs(route, spacing: float = NURBS_SPACING_M) -> NurbsTrajectory:
    """Degree-1 NURBS through the smoothed route: control points about ``spacing`` apart (every
    joint of line and curve kept) and a clamped knot vector by chord length."""
    xs, ys = [], []
    for leg in route.legs:
        marks = np.unique(np.concatenate([np.arange(0.0, leg.length_m, spacing), leg.knots, [leg.length_m]]))
        x, y, _ = leg.at(marks)
        xs.extend(x.tolist())
        ys.extend(y.tolist())
    pts = [(x, y) for i, (x, y) in enumerate(zip(xs, ys)) if i == 0 or (x, y) != (xs[i - 1], ys[i - 1])]
    if len(pts) == 1:
        pts = pts * 2
    d = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.array(pts), axis=0).T))])
    u = d / d[-1] if d[-1] > 0 else np.linspace(0.0, 1.0, len(pts))
    knots = [0.0, *np.clip(u, 0.0, 1.0).tolist(), 1.0]  # m + degree + 1 knots
    return NurbsTrajectory(degree=1, knotVector=tuple(knots), controlPoints=tuple(ControlPoint(x=x, y=y) for x, y in pts))


def build_order(rp: RobotPlan, order_id: str, update_id: int, header_id: int, stamp: str, map_id: str) -> tuple[Order, TrajectoryMessage]:
    """The order and trajectory message of one robot plan."""
    robot = rp.robot
    nodes, edges, etas = [], [], []
    first = rp.start
    x0, y0, th0 = first.pose
    nodes.append(Node(nodeId=first.node_id, sequenceId=first.sequence_id, released=True,
                      nodePosition=NodePosition(x=x0, y=y0, theta=th0, allowedDeviationXY=0.2, mapId=map_id)))
    etas.append(StopEta(nodeId=first.node_id, sequenceId=first.sequence_id, eta_s=0.0, depart_s=0.0))
    traj = rp.timed.trajectory
    for k, (seg, st) in enumerate(zip(rp.segments, rp.timed.stops)):
        seq = first.sequence_id + 2 * (k + 1)
        actions = ()
        if st.dwell_s > 0:
            actions = (
                Action(
                    actionType="inspect",
                    actionId=f"{order_id}:{seq}:inspect",
                    actionDescription=f"inspect {st.id}",
                    blockingType="HARD",
                    actionParameters=(ActionParameter(key="pointId", value=st.id), ActionParameter(key="dwell_s", value=st.dwell_s)),
                ),
            )
        theta = float(traj.yaw[min(int(np.searchsorted(traj.t, st.depart_s - 1e-9)), len(traj.t) - 1)])
        nodes.append(Node(nodeId=st.id, sequenceId=seq, released=True, actions=actions,
                          nodePosition=NodePosition(x=st.x, y=st.y, theta=theta, allowedDeviationXY=0.2, mapId=map_id)))
        t0 = rp.timed.stops[k - 1].depart_s if k > 0 else 0.0
        moving = (traj.t >= t0) & (traj.t <= st.eta_s)
        vmax_edge = float(traj.v[moving].max()) if moving.any() else robot.vmax
        edges.append(Edge(edgeId=f"{seg.start_id}->{seg.goal_id}#{seq - 1}", sequenceId=seq - 1, released=True,
                          startNodeId=nodes[-2].nodeId, endNodeId=st.id, maxSpeed=min(max(vmax_edge, 1e-3), robot.vmax),
                          length=seg.route.length_m, trajectory=_nurbs(seg.route)))
        etas.append(StopEta(nodeId=st.id, sequenceId=seq, eta_s=st.eta_s, depart_s=st.depart_s))
    header = {"headerId": header_id, "timestamp": stamp, "manufacturer": robot.manufacturer, "serialNumber": robot.id}
    order = Order(**header, orderId=order_id, orderUpdateId=update_id, nodes=tuple(nodes), edges=tuple(edges))
    samples = {k: tuple(float(v) for v in getattr(traj, k)) for k in ("t", "x", "y", "yaw", "v", "a", "s")}
    message = TrajectoryMessage(**header, orderId=order_id, orderUpdateId=update_id, mapId=map_id, dt=traj.dt, stops=tuple(etas), **samples)
    return order, message
