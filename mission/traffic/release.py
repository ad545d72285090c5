"""The service's rules for the precedence, pure: how far each robot may be released, who holds
whom, when a passage order is switched.

``Precedence`` is one running mission's dependency graph in node terms (from the plan:
``RobotPlan.gates`` and the plan's passages). What the service knows of each robot comes in as
``Where``: the furthest node of its current plan it has reported, the last node released to it,
whether it is out of the mission (and how), and how long it has stood still.

- A need (robot o, node m) is met once o has reached m, or o has finished. A robot that
  stopped for good (cancelled, dropped) meets it if it stopped before the space (a space the
  precedence keeps no passage of counts as entered before its route began). A lost robot
  does not: it may be anywhere on its base, so the space stays reserved for it until it is
  seen again or an operator releases it (``released``; the service also keeps every new plan
  out of where it was, ``mission.service.passage.reserve``).
- ``next_through``: a robot whose base ends at node ``through`` may be released on up to the
  first gate whose needs are not met, and no further than ``window_s`` of planned driving past
  ``through`` (VDA 5050's base; the rest stays its horizon). Into a space it passes first it is
  released only ``COMMIT_S`` before it gets there: until then the order may still be switched.
- ``holding``: the robot stands at its base's end, a gate whose needs are not met: it is held
  (the service says so, and by whom).
- ``lead_ins``: a route update begins where each robot's base ends, so a robot may still drive
  the rest of its base under the order it replaces, a stretch the update's plan does not have.
  Another robot whose updated route comes near that stretch waits before it until the robot has
  reached its update's first node (``precedence.lead_in`` finds where).
- ``switchable`` (Berndt et al., "Receding horizon re-ordering of multi-agent execution
  schedules", IEEE T-RO 2023): a robot held at a space whose first robot has stood still for
  ``SWITCH_AFTER_S`` and has not been released into it passes first instead, if that keeps the
  graph acyclic (``execution.earliest`` on what is left finds no cycle) and is expected to be
  shorter: the held robot's passage takes less than the leader has already stood plus what it
  still has to drive through the space.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mission.traffic.execution import Run, earliest

SHARED_AHEAD_S = 20.0  # a robot that shares space is released this far ahead (planned s) unless planner.release_ahead_s says
SWITCH_AFTER_S = 10.0  # a leader standing still this long (service time) before a held robot may pass first
COMMIT_S = 5.0  # a robot is released into a space it passes first this long (planned) before it gets there ...
LINK_S = 0.3  # ... plus this long of the service's time (an order update's way to it), in the robot's time


@dataclass(frozen=True)
class Where:
    """A robot as the rules see it: ``reached`` the furthest node of its current plan it has
    reported (-1: none yet), ``through`` the last node released to it, ``out`` '' while it is
    in the mission, else 'finished', 'lost' or 'stopped' (cancelled or dropped where it
    stands), ``standing_s`` how long it has stood still, ``released`` its space freed by an
    operator."""

    reached: int = -1
    through: int = 0
    out: str = ""
    standing_s: float = 0.0
    released: bool = False
    at_s: float | None = None  # where it is, as the time its drive timeline is there (None: at its last node)
    barrier: int | None = None  # a node it may not be released past (a blockage it has no way around)
    factor: float = 1.0  # its seconds per second of the service's (a simulated robot's time factor; 1 for a real one)


@dataclass
class Precedence:
    """One running mission's precedence (see the module docstring). ``nodes``: robot -> its
    plan's OrderNodes; ``gates``: robot -> {node: [(robot, node, space), ...]}; ``passages``:
    space id -> Passage; ``spaces``: space id -> Space; ``switched``: spaces passed the other
    way round than planned, in order."""

    nodes: dict
    gates: dict
    passages: dict
    spaces: dict
    switched: list = field(default_factory=list)

    @classmethod
    def of(cls, plan, nodes_of) -> Precedence | None:
        """The precedence of ``plan`` (None: nothing shared); ``nodes_of(rp)``: a robot plan's OrderNodes."""
        fleet = plan.fleet
        if fleet is None or not (fleet.passages or any(rp.gates for rp in plan.robots)):  # (gates alone: a yielding update's)
            return None
        gates = {rp.robot.id: {k: list(needs) for k, needs in rp.gates} for rp in plan.robots}
        return cls({rp.robot.id: nodes_of(rp) for rp in plan.robots}, gates, {p.space: p for p in fleet.passages},
                   {s.id: s for s in fleet.spaces})

    def shares(self, robot: str) -> bool:
        """Does ``robot`` pass a space another passes too: one of the passages, a gate of its own,
        or a need of another's gate (a yielding update's: ``mission.traffic.yielding``)?"""
        if any(robot in p.robots for p in self.passages.values()) or any(self.gates.get(robot, {}).values()):
            return True
        return any(n[0] == robot for g in self.gates.values() for ns in g.values() for n in ns)

    def where_is(self, space: str) -> str:
        sp = self.spaces.get(space)
        return f"{space} at ({sp.x:.1f}, {sp.y:.1f})" if sp is not None else space


def met(pre: Precedence, need, where: dict) -> bool:
    """Is a need (robot, node, space) met (see the module docstring)?"""
    other, node, space = need
    w = where.get(other)
    if w is None or w.out == "finished" or w.reached >= node or w.released:
        return True
    if w.out == "stopped":  # it stands where it stopped, for good: in the way only if it got into the space
        p = pre.passages.get(space)
        # (a space the precedence keeps no passage of, such as the needs a yielding update moved to
        # its first node, is entered before its route begins, as a lead-in's: stopped, in the way)
        entry = p.entry[p.robots.index(other)] if p is not None and other in p.robots else -1
        return w.reached < entry
    return False  # (a lost robot may be anywhere on its base: its space stays reserved)


def unmet(pre: Precedence, robot: str, node: int, where: dict) -> list:
    """The needs of ``robot``'s gate at ``node`` not met yet."""
    return [n for n in pre.gates.get(robot, {}).get(node, ()) if not met(pre, n, where)]


def entries(pre: Precedence | None, robot: str) -> set:
    """The nodes where ``robot`` would wait before the spaces it passes first (where a switch
    would make it wait): it is released past one only shortly before it gets there."""
    if pre is None:
        return set()
    return {p.entry[0] for p in pre.passages.values() if p.robots[0] == robot}


def next_through(pre: Precedence | None, robot: str, nodes, through: int, where: dict, window_s: float | None,
                 commit_s: float = COMMIT_S) -> int:
    """The last node ``robot`` may be released to, its base ending at node ``through`` now (see
    the module docstring). ``nodes``: its plan's OrderNodes; ``window_s`` None: no window. A
    space it passes first it is released into only once it is ``commit_s`` (planned) from it,
    so that the order can still be switched until then."""
    last = len(nodes) - 1
    if through >= last:
        return last
    gates = pre.gates.get(robot, {}) if pre is not None else {}
    soft = entries(pre, robot)
    w = where.get(robot, Where())
    here = w.at_s if w.at_s is not None else nodes[max(w.reached, 0)].depart_s  # where it is, in its planned time

    lead = commit_s + LINK_S * w.factor

    def stops_at(k: int) -> bool:
        if k in gates and unmet(pre, robot, k, where):
            return True
        return k in soft and k > w.reached and nodes[k].eta_s - here > lead

    if stops_at(through) or (w.barrier is not None and through >= w.barrier):
        return through
    if window_s is None:
        limit = last
    else:
        t0 = nodes[through].depart_s
        limit = min(through + 1, last)
        while limit + 1 <= last and nodes[limit + 1].eta_s - t0 <= window_s:
            limit += 1
    if w.barrier is not None:
        limit = min(limit, w.barrier)
    for k in range(through + 1, limit + 1):
        if stops_at(k):
            return k
    return limit


def window_of(pre: Precedence | None, robot: str, release_s: float | None) -> float | None:
    """How far ahead ``robot`` is released: the site's ``planner.release_ahead_s``, else
    ``SHARED_AHEAD_S`` for a robot that shares space with another, else everything."""
    if release_s is not None:
        return release_s
    return SHARED_AHEAD_S if pre is not None and pre.shares(robot) else None


def holding(pre: Precedence | None, robot: str, where: dict) -> list:
    """The needs holding ``robot`` now: it has reached its base's end, a gate not met ([]: not held)."""
    w = where.get(robot)
    if pre is None or w is None or w.out or w.reached < w.through or w.through >= len(pre.nodes.get(robot, ())) - 1:
        return []
    return unmet(pre, robot, w.through, where)


def held_text(pre: Precedence, needs) -> str:
    """Whom a hold waits for: ``dog-1 has not left S2 at (17.0, 6.5)``."""
    return "; ".join(f"{o} has not left {pre.where_is(sp)}" for o, _m, sp in needs)


def switchable(pre: Precedence, robot: str, where: dict, held_s: float) -> list[str]:
    """The spaces whose order may be switched so that ``robot``, held there for ``held_s``,
    passes first (see the module docstring), each checked to keep the graph acyclic."""
    if held_s < SWITCH_AFTER_S:
        return []
    out = []
    for other, _node, space in holding(pre, robot, where):
        p = pre.passages.get(space)
        if p is None or p.robots != (other, robot) or p.parks[1]:  # (one that ends its route in it can never leave it first)
            continue
        lw = where.get(other)
        if lw is None or lw.out or lw.standing_s < SWITCH_AFTER_S or lw.through > p.entry[0] or p.entry[0] < 0:
            continue
        mine, theirs = pre.nodes[robot], pre.nodes[other]
        pass_s = mine[p.leave[1]].eta_s - mine[p.entry[1]].depart_s  # the held robot through the space
        still_s = theirs[p.leave[0]].eta_s - theirs[max(lw.reached, 0)].depart_s  # the leader to leave it, were it to go now
        if pass_s >= lw.standing_s + still_s:
            continue
        trial = _switched_gates(pre, space)
        if _cycle_free(pre, trial, where):
            out.append(space)
    return out


def lead_ins(pre: Precedence, found) -> None:
    """Add to ``pre`` the spaces a route update shares with what robots still drive before it
    (``found``: the (Space, Gate) pairs of ``precedence.lead_in``): each gate at the last node
    of its robot at or before it, its need met once the robot first in the space has reached
    its node 0. That robot enters it before its route begins (entry -1): stopped on the way, it
    stays in the way; and it is never switched (its base is released already)."""
    from mission.traffic.routes import Passage, gate_node, mark_node

    for sp, gate in found:
        nodes = pre.nodes[gate.robot]
        k = gate_node(nodes, gate.s_m)
        pre.gates.setdefault(gate.robot, {}).setdefault(k, []).append((sp.robots[0], 0, sp.id))
        pre.passages[sp.id] = Passage(sp.id, sp.robots, (-1, k), (0, mark_node(nodes, sp.leave_m[1])))
        pre.spaces[sp.id] = sp


def switch(pre: Precedence, space: str) -> None:
    """Pass ``space`` the other way round (its second robot first): applied to ``pre``."""
    pre.gates = _switched_gates(pre, space)
    p = pre.passages[space]
    pre.passages[space] = type(p)(p.space, p.robots[::-1], p.entry[::-1], p.leave[::-1], p.parks[::-1])
    pre.switched.append(space)


def _switched_gates(pre: Precedence, space: str) -> dict:
    p = pre.passages[space]
    first, second = p.robots
    gates = {r: {k: [n for n in ns if not (r == second and n[2] == space)] for k, ns in g.items()} for r, g in pre.gates.items()}
    gates.setdefault(first, {}).setdefault(p.entry[0], []).append((second, p.leave[1], space))
    return gates


def _cycle_free(pre: Precedence, gates: dict, where: dict) -> bool:
    """Do the gates, from where each robot is, leave every robot a way to its end?"""
    runs = []
    for r, nodes in pre.nodes.items():
        w = where.get(r, Where())
        if w.out:
            continue
        start = max(w.reached, 0)
        eta = np.array([n.eta_s for n in nodes[start:]])
        dep = np.array([n.depart_s for n in nodes[start:]])
        mine = []
        for k, ns in gates.get(r, {}).items():
            if k < start:
                continue
            live = tuple((o, m - max(where.get(o, Where()).reached, 0)) for o, m, _sp in ns
                         if not met(pre, (o, m, _sp), where) and o in pre.nodes and not where.get(o, Where()).out)
            if live:
                mine.append((k - start, live))
        runs.append(Run(r, eta, dep, tuple(mine)))
    return not earliest(runs).stuck
