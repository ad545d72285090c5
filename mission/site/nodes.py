"""The nodes of a robot's orders: an inspection point's id or a robot's start, with the order's
sequenceId for it; and a robot's progress in a mission as the state keeps it (``RobotRow``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

ORDER_MARK = "/"  # a robot's orderId in a mission is "<mission>/<robot>" (ids never hold a "/")
START_SUFFIX = ":start"  # a robot's start pose is the node "<robot>:start" of its orders


class Node(NamedTuple):
    """A node of a robot's order: the point's (or start's) id and the order's sequenceId for it."""

    id: str
    seq: int


def order_of(mission_id: str, robot_id: str) -> str:
    """The VDA 5050 orderId of a robot's part in a mission: unique across the fleet and across
    missions, as the standard asks, so that a state, an action or an error names one robot's
    order of one mission (the actionIds within it are then unique too)."""
    return f"{mission_id}{ORDER_MARK}{robot_id}"


def inspect_action(order_id: str, seq: int) -> str:
    """The actionId of the ``inspect`` action at node ``seq`` of an order: ``<order>:<sequenceId>:inspect``."""
    return f"{order_id}:{seq}:inspect"


def start_node(robot_id: str) -> str:
    """The node id of a robot's start pose (where it begins and returns to)."""
    return robot_id + START_SUFFIX


def is_start_node(node_id: str) -> bool:
    """Is this node a robot's start pose rather than an inspection point?"""
    return node_id.endswith(START_SUFFIX)


VIA_MARK = ":via-"  # a node the precedence adds on a robot's route is "<robot>:via-<n>" (mission.traffic.routes)


def via_node(robot_id: str, k: int) -> str:
    """The id of the k-th via of a robot's route (a node with no action)."""
    return f"{robot_id}{VIA_MARK}{k}"


def is_via_node(node_id: str) -> bool:
    """Is this node a via the precedence added (where a robot may wait, or says it has left a space)?"""
    return VIA_MARK in node_id


def is_point(node_id: str) -> bool:
    """Is this node an inspection point (not a start, a place a robot stood, or a via)?"""
    return not (is_start_node(node_id) or is_via_node(node_id) or node_id.endswith(":here"))


def stop_kind(node_id: str) -> str:
    """What a stop of a robot's timeline is by its id: ``inspect`` (an inspection point),
    ``via`` (a node the precedence added, where it comes to rest: a hold where the plan has it
    wait, ``mission.traffic.planning.waits_at``), ``home`` (its start, where it ends), ``here``
    (where it stood when an update was planned)."""
    if is_via_node(node_id):
        return "via"
    if is_start_node(node_id):
        return "home"
    return "here" if node_id.endswith(":here") else "inspect"


def without_vias(nodes) -> list:
    """The nodes (``Node`` or anything with ``id``) that are stops: the vias left out."""
    return [n for n in nodes if not is_via_node(n.id)]


@dataclass(frozen=True)
class RobotRow:
    """One robot's progress in a mission: nodes as mission.vda.reports.Node (stored as "id#sequenceId")."""

    robot: str
    update_id: int
    stops: tuple[Node, ...]
    reached: tuple[Node, ...]
    finished: bool
    lost: bool
    acked: int = -1  # the highest sequenceId it reported released (mission.vda.reports.acked)
