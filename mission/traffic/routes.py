"""A robot's route as nodes: where it begins, its stops, and the *vias* the precedence adds.

A via is a VDA 5050 node with no action, on the route between two stops: where the robot may
have to wait before a shared space (a gate), or where it reports having left one (a mark). It
is placed at a position along the route (metres of arc length, ``s_m``); a gate within
``MERGE_M`` after an existing node, or a mark within ``MERGE_M`` before one, uses that node
instead. Node k of a plan is sent with sequenceId ``start + 2k``.

``passages`` turns the precedence (positions, ``mission.traffic.precedence.Traffic``) into node
terms: each gate at the node where the robot waits, each need as (robot, node index).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.site.nodes import via_node
from mission.traffic.precedence import Traffic

MERGE_M = 0.3  # a gate or mark this close to an existing node (on the safe side) uses that node


@dataclass(frozen=True)
class Via:
    """A node the precedence adds: its id and where it lies (metres along the route, map x, y)."""

    id: str
    s_m: float
    x: float
    y: float

    def to_dict(self) -> dict:
        return {"id": self.id, "s_m": round(self.s_m, 4), "x": round(self.x, 4), "y": round(self.y, 4)}


@dataclass(frozen=True)
class RouteNode:
    """A node of a robot's route: its id, ``s_m`` along the route, position, and ``stop`` (the
    index of the timeline stop it is, -1 for where the route begins, None for a via)."""

    id: str
    s_m: float
    x: float
    y: float
    stop: int | None


def route_nodes(start_id: str, start_xy, timed, vias=()) -> tuple[RouteNode, ...]:
    """Where the route begins, then its stops and ``vias`` in the order it passes them."""
    out = [RouteNode(start_id, 0.0, float(start_xy[0]), float(start_xy[1]), -1)]
    items = [(st.s_m, 0, k, st) for k, st in enumerate(timed.stops)] + [(v.s_m, 1, k, v) for k, v in enumerate(vias)]
    for s_m, kind, k, item in sorted(items, key=lambda e: (e[0], e[1], e[2])):
        out.append(RouteNode(item.id, float(s_m), float(item.x), float(item.y), k if kind == 0 else None))
    return tuple(out)


def node_times(nodes, timed) -> tuple[np.ndarray, np.ndarray]:
    """When the timeline ``timed`` reaches and leaves each node (Shape (N,) each): a stop's
    eta and departure, a via's passing (the first moment its s is reached), the beginning at 0
    until the robot first leaves it."""
    traj = timed.trajectory
    eta, dep = np.zeros(len(nodes)), np.zeros(len(nodes))
    moving = np.nonzero(np.diff(traj.s) > 1e-12)[0]
    for k, n in enumerate(nodes):
        if n.stop is not None and n.stop >= 0:
            st = timed.stops[n.stop]
            eta[k], dep[k] = st.eta_s, st.depart_s
        elif n.stop == -1:
            eta[k], dep[k] = 0.0, float(traj.t[moving[0]]) if len(moving) else float(traj.t[-1])
        else:
            eta[k] = dep[k] = passing(traj, n.s_m)
    return eta, dep


def passing(traj, s_m: float) -> float:
    """The first moment the trajectory is ``s_m`` along its route."""
    s = traj.s
    k = int(np.searchsorted(s, s_m - 1e-9, side="left"))
    if k <= 0:
        return float(traj.t[0])
    if k >= len(s):
        return float(traj.t[-1])
    s0, s1 = s[k - 1], s[k]
    frac = (s_m - s0) / (s1 - s0) if s1 > s0 else 1.0
    return float(traj.t[k - 1] + frac * (traj.t[k] - traj.t[k - 1]))


def place_vias(robot: str, timed, wanted: list[tuple[float, str]], path_xy) -> tuple[Via, ...]:
    """The vias of one robot for ``wanted`` positions ((s_m, 'gate' | 'mark'), ...), each
    merged into a node already there when one is within ``MERGE_M`` on its safe side (before
    a gate, after a mark); ``path_xy(s)`` gives (x, y) at s."""
    existing = [0.0] + [st.s_m for st in timed.stops]
    made: list[float] = []
    for s_m, kind in sorted(set(wanted)):
        pool = existing + made
        if kind == "gate" and any(s_m - MERGE_M <= e <= s_m + 1e-9 for e in pool):
            continue
        if kind == "mark" and any(s_m - 1e-9 <= e <= s_m + MERGE_M for e in pool):
            continue
        made.append(s_m)
    out = []
    for k, s_m in enumerate(sorted(made)):
        x, y = path_xy(s_m)
        out.append(Via(via_node(robot, k + 1), float(s_m), float(x), float(y)))
    return tuple(out)


def gate_node(nodes, s_m: float) -> int:
    """The node a robot waits at for a gate at ``s_m``: the last one at or before it."""
    ss = np.array([n.s_m for n in nodes])
    return int(np.searchsorted(ss, s_m + 1e-9, side="right") - 1)


def mark_node(nodes, s_m: float) -> int:
    """The node that says a robot has passed ``s_m``: the first one at or after it."""
    ss = np.array([n.s_m for n in nodes])
    return min(int(np.searchsorted(ss, s_m - 1e-9, side="left")), len(nodes) - 1)


@dataclass(frozen=True)
class Passage:
    """A shared space in node terms: its id, its robots (first, second), the node where each
    would wait before it (``entry``), and the node that says each has left it (``leave``)."""

    space: str
    robots: tuple[str, str]
    entry: tuple[int, int]
    leave: tuple[int, int]
    parks: tuple[bool, bool] = (False, False)  # its route ends in the space (it may only pass it second)


def passages(traffic: Traffic, nodes: dict) -> tuple[dict, tuple[Passage, ...]]:
    """``traffic`` on the robots' ``nodes`` (robot -> its RouteNodes): robot -> ((node,
    ((robot, node, space), ...)), ...) its gates with needs, merged per node; and the passages."""
    gates: dict = {r: {} for r in nodes}
    for g in traffic.gates:
        k = gate_node(nodes[g.robot], g.s_m)
        needs = gates[g.robot].setdefault(k, [])
        for n in g.needs:
            need = (n.robot, mark_node(nodes[n.robot], n.s_m), n.space)
            if need not in needs:
                needs.append(need)
    out = {r: tuple((k, tuple(v)) for k, v in sorted(g.items()) if v) for r, g in gates.items()}
    found = []
    for sp in traffic.spaces:
        entry = []
        for r in sp.robots:
            own = [g for g in traffic.gates if g.robot == r and g.space == sp.id]
            entry.append(gate_node(nodes[r], min(g.s_m for g in own)))
        leave = tuple(mark_node(nodes[r], s) for r, s in zip(sp.robots, sp.leave_m))
        found.append(Passage(sp.id, sp.robots, tuple(entry), leave, sp.parks))
    return out, tuple(found)
