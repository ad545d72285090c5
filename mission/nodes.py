"""The nodes of a robot's orders: an inspection point's id or a robot's start, with the order's sequenceId for it."""

from __future__ import annotations

from typing import NamedTuple

START_SUFFIX = ":start"  # a robot's start pose is the node "<robot>:start" of its orders


class Node(NamedTuple):
    """A node of a robot's order: the point's (or start's) id and the order's sequenceId for it."""

    id: str
    seq: int


def start_node(robot_id: str) -> str:
    """The node id of a robot's start pose (where it begins and returns to)."""
    return robot_id + START_SUFFIX


def is_start_node(node_id: str) -> bool:
    """Is this node a robot's start pose rather than an inspection point?"""
    return node_id.endswith(START_SUFFIX)
