"""From a robot's plan to VDA 5050 messages: one order (and our trajectory message) per robot.

Nodes are where the robot begins (its start, or for an update the node it stitches at) and its
stops in order; a node at an inspection point carries an
``inspect`` action (blockingType HARD, the dwell in actionParameters). Edges are the route
between consecutive stops, with ``maxSpeed`` (the highest planned speed on it), ``length`` and
the smoothed path as a degree-1 NURBS. Node sequenceIds are even (0, 2, 4, ...; an update goes on
from the stitching node's), edge ones odd, as VDA 5050 counts them. With ``release_s`` only the stops planned within that
many seconds are released (the base); the rest is the horizon, which the service releases by
order updates as the robot drives (``from_stop``: such an update, from where the base ended).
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


def released_through(rp: RobotPlan, from_stop: int, release_s: float | None) -> int:
    """The index of the last stop an order starting at stop ``from_stop`` releases: those whose
    planned arrival is at most ``release_s`` after it begins (at least its first; all of them
    when ``release_s`` is None)."""
    stops = rp.timed.stops
    if release_s is None:
        return len(stops) - 1
    t0 = stops[from_stop - 1].depart_s if from_stop > 0 else 0.0
    last = from_stop
    while last + 1 < len(stops) and stops[last + 1].eta_s - t0 <= release_s:
        last += 1
    return last


def build_order(rp: RobotPlan, order_id: str, update_id: int, header_id: int, stamp: str, map_id: str,
                release_s: float | None = None, from_stop: int = 0) -> tuple[Order, TrajectoryMessage]:
    """The order and trajectory message of one robot plan; from stop ``from_stop`` on (an update
    that extends the base: its first node is the stop before, where the robot's base ended, and
    the trajectory starts when it leaves it), with the stops up to ``release_s`` planned seconds
    ahead released and the rest as the horizon (None: all released)."""
    robot = rp.robot
    nodes, edges, etas = [], [], []
    traj = rp.timed.trajectory
    base_end = released_through(rp, from_stop, release_s)
    if from_stop == 0:
        first_id, first_seq, (x0, y0, th0), t0 = rp.start.node_id, rp.start.sequence_id, rp.start.pose, 0.0
    else:
        prev = rp.timed.stops[from_stop - 1]
        first_id, first_seq, t0 = prev.id, rp.start.sequence_id + 2 * from_stop, prev.depart_s
        x0, y0, th0 = prev.x, prev.y, float(traj.yaw[min(int(np.searchsorted(traj.t, t0 - 1e-9)), len(traj.t) - 1)])
    nodes.append(Node(nodeId=first_id, sequenceId=first_seq, released=True,
                      nodePosition=NodePosition(x=x0, y=y0, theta=th0, allowedDeviationXY=0.2, mapId=map_id)))
    etas.append(StopEta(nodeId=first_id, sequenceId=first_seq, eta_s=0.0, depart_s=0.0))
    for k in range(from_stop, len(rp.timed.stops)):
        seg, st = rp.segments[k], rp.timed.stops[k]
        seq, released = rp.start.sequence_id + 2 * (k + 1), k <= base_end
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
        nodes.append(Node(nodeId=st.id, sequenceId=seq, released=released, actions=actions,
                          nodePosition=NodePosition(x=st.x, y=st.y, theta=theta, allowedDeviationXY=0.2, mapId=map_id)))
        t_prev = rp.timed.stops[k - 1].depart_s if k > 0 else 0.0
        moving = (traj.t >= t_prev) & (traj.t <= st.eta_s)
        vmax_edge = float(traj.v[moving].max()) if moving.any() else robot.vmax
        edges.append(Edge(edgeId=f"{seg.start_id}->{seg.goal_id}#{seq - 1}", sequenceId=seq - 1, released=released,
                          startNodeId=nodes[-2].nodeId, endNodeId=st.id, maxSpeed=min(max(vmax_edge, 1e-3), robot.vmax),
                          length=seg.route.length_m, trajectory=_nurbs(seg.route)))
        etas.append(StopEta(nodeId=st.id, sequenceId=seq, eta_s=st.eta_s - t0, depart_s=st.depart_s - t0))
    header = {"headerId": header_id, "timestamp": stamp, "manufacturer": robot.manufacturer, "serialNumber": robot.id}
    order = Order(**header, orderId=order_id, orderUpdateId=update_id, nodes=tuple(nodes), edges=tuple(edges))
    keep = traj.t >= t0 - 1e-9  # (an update that extends the base: the trajectory from where it leaves the stitching node)
    samples = {k: tuple(float(v) for v in getattr(traj, k)[keep]) for k in ("t", "x", "y", "yaw", "v", "a", "s")}
    if from_stop:
        samples["t"] = tuple(max(t - t0, 0.0) for t in samples["t"])
    message = TrajectoryMessage(**header, orderId=order_id, orderUpdateId=update_id, mapId=map_id, dt=traj.dt, stops=tuple(etas), **samples)
    return order, message
