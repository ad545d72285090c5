"""A release or a new route? The rule the service and the vehicle both keep, pure.

Our trajectory message (``TrajectoryMessage``, beside VDA 5050's order) carries a robot's whole
route, timed. It goes once per route: with the order (orderUpdateId 0) and with each route
update (a re-plan: a request, a blockage, a lost robot's points handed over), named by the
orderUpdateId it came with. An order update that only releases more of the same route (the
precedence moving the base on, VDA 5050's base and horizon) comes without one: it carries what
the standard asks for (the stitching node, the new base, the horizon) and nothing of ours, so it
stays a plain VDA 5050 order.

The vehicle tells the two apart by the order alone (``off_route``): an update is driven on the
trajectory it has when every node of it is a stop of that trajectory (nodeId and sequenceId, in
the trajectory's order) where the trajectory is, within the node's ``allowedDeviationXY``, and
the trajectory is of the same orderId and no newer than the update. A route update's nodes
differ (renumbered from its stitching node on, elsewhere): with no trajectory of its own the
vehicle refuses it (``orderUpdateError``). A late joiner, given the cached order and the cached
trajectory (of an earlier update, the route's), takes them together by the same rule.
"""

from __future__ import annotations

import numpy as np

from transport.messages import Order, TrajectoryMessage

DEVIATION_M = 0.2  # a node without allowedDeviationXY must lie this close to the trajectory


def off_route(order: Order, traj: TrajectoryMessage | None) -> str:
    """Why ``order`` cannot be driven on ``traj`` ('': it can): see the module docstring."""
    if traj is None:
        return "no trajectory"
    if traj.orderId != order.orderId:
        return f"the trajectory is of order {traj.orderId}, not {order.orderId}"
    if traj.orderUpdateId > order.orderUpdateId:
        return f"the trajectory came with update {traj.orderUpdateId}, after update {order.orderUpdateId}"
    at = {(s.nodeId, s.sequenceId): k for k, s in enumerate(traj.stops)}
    last = -1
    for n in order.nodes:
        k = at.get((n.nodeId, n.sequenceId))
        if k is None:
            return f"node {n.nodeId} (sequenceId {n.sequenceId}) is not on the trajectory of update {traj.orderUpdateId}"
        if k <= last:
            return f"node {n.nodeId} (sequenceId {n.sequenceId}) comes out of the trajectory's order"
        last = k
        p = n.nodePosition
        if p is not None:
            t = traj.stops[k].eta_s
            x, y = float(np.interp(t, traj.t, traj.x)), float(np.interp(t, traj.t, traj.y))
            off = float(np.hypot(x - p.x, y - p.y))
            if off > (p.allowedDeviationXY if p.allowedDeviationXY is not None else DEVIATION_M) + 1e-6:
                return f"node {n.nodeId} (sequenceId {n.sequenceId}) is {off:.2f} m off the trajectory of update {traj.orderUpdateId}"
    return ""


def same_route(a: TrajectoryMessage | None, b: TrajectoryMessage | None) -> bool:
    """Do two trajectory messages carry the same route (the same order, stops and samples,
    whatever their headers and orderUpdateIds)? A route sent again (a resend, a restarted
    service, a late joiner's cache) changes nothing for a vehicle that drives it."""
    if a is None or b is None:
        return False
    return (a.orderId, a.stops, a.dt, a.t, a.x, a.y) == (b.orderId, b.stops, b.dt, b.t, b.x, b.y)
