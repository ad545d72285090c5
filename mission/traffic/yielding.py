"""A route update of one robot against routes that stay as they are: the updated robot yields.

The precedence of a running patrol (``mission.traffic.precedence``) is built for every robot's
route at once. When one robot's route changes (a blockage across its next legs, an operator's
change of its points, a refused update planned again), the others' orders need not change:
the new route is kept apart from what they still drive by gates on the new route, and by
gates at nodes the others' routes already have.

- ``yield_gates``: for every stretch of the new route that comes too close (radii and margin)
  to what another robot still drives (``Remaining``: from the last node it has reached), a gate
  on the new route before the stretch (backed off by the braking distance, as
  ``precedence._entry`` places one), released once the other has passed the first node of its
  route after the last place it comes too close to that stretch. Where the new route begins in
  another's way (its first stretch starts where it stands), and where another would park in
  its way (the other's route ends too close to a stretch of it), it passes that stretch first:
  the other waits at the last node of its route before it comes near (its *hold*, a node it
  has not been released past) until the new route has passed a mark after the stretch. The
  robot waiting at a gate stands where no other route comes near, or where the others come
  near only after their holds; a gate before a hold is let go is kept only where its needs do
  not wait, through the others' own gates, for a robot held (``waits_for_held``), so no cycle
  can form through it. None where it
  cannot be done: another is released past the node it would have to wait at (or parked
  already), the new route ends in another's way, or it meets a gate before its last mark.
  The caller then plans every robot again.
- ``kept_needs``: the gates of a robot that keeps its order, with its needs on the updated
  robot's old route translated: a need of a node the updated robot still drives before its
  update begins, or of a space it is inside of there, becomes that update's first node (passed
  after it, conservatively; the holds above cover the new route from there); a need of a space
  beyond it is dropped (that route is no longer driven: the new one yields instead), but one of
  a space that has no passage (a yielding update's: where its route entered it is not kept) also
  becomes the update's first node: the robot may still drive through it on the rest of its base.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.traffic.precedence import SPACING_M, _entry
from mission.traffic.routes import MERGE_M
from mission.traffic.spaces import Path

YIELD_SPACE = "Y"  # the ids of the spaces a yielding route shares: Y1, Y2, ...


@dataclass(frozen=True, eq=False)
class Remaining:
    """What another robot still drives: ``path`` from where it may be now (s from 0 there),
    ``offset_m`` that point's arc length along its whole route, ``node_s`` Shape (N,) the arc
    length of each node of its route (node k of its order), ``first`` the first node it may
    still be before (its last reached node)."""

    robot: str
    path: Path
    offset_m: float
    node_s: np.ndarray
    first: int = 0
    through: int = 0  # the last node released to it: it can be held at no node before


def _runs(close: np.ndarray) -> list[tuple[int, int]]:
    """Contiguous runs (first, last) of the True samples of ``close`` Shape (P,)."""
    idx = np.nonzero(close)[0]
    if not len(idx):
        return []
    cut = np.nonzero(np.diff(idx) > 1)[0]
    starts = np.concatenate([[idx[0]], idx[cut + 1]])
    ends = np.concatenate([idx[cut], [idx[-1]]])
    return [(int(a), int(b)) for a, b in zip(starts, ends)]


def yield_gates(route: Path, speed, bmax: float, others: list[Remaining], margin_m: float,
                rests=(), gates: dict | None = None) -> tuple[tuple, tuple] | None:
    """The gates of ``route`` (the updated robot's new route; ``speed`` s -> its planned speed,
    ``bmax`` m/s^2, ``rests`` where it comes to rest, metres along it) against ``others``, and
    the others' holds: (((s_m, ((robot, node, space), ...)), ...) by s_m, ((robot, node,
    mark_s_m, space), ...)): the new route's gates with their needs, the others' holds (the
    robot waits at its node until the new route has passed ``mark_s_m``); None where it
    cannot be done (see the module docstring). ``gates``: the others' own gates in the
    mission's precedence (robot -> {node: [(robot, node, space), ...]}): a gate of the new
    route before a hold's mark is kept where its needs do not wait, through them, for a robot
    held (``waits_for_held``); without them, no gate may come before a mark."""
    from scipy.spatial import cKDTree

    found: list[list] = []  # [s_gate, first sample, last sample, {robot: node}]
    holds: list[tuple] = []
    for o in others:
        limit = route.radius + o.path.radius + margin_m
        tree = cKDTree(np.column_stack([o.path.x, o.path.y]))
        d, _near = tree.query(np.column_stack([route.x, route.y]), distance_upper_bound=limit)
        for a, b in _runs(d < limit):
            near = tree.query_ball_point(np.column_stack([route.x[a:b + 1], route.y[a:b + 1]]), limit)
            last = max(max(ks) for ks in near if ks)
            if a == 0 or last >= len(o.path.s) - 1:  # it begins in the other's way, or the other parks in its way:
                # it passes first, the other held before it comes near
                first = o.offset_m + float(o.path.s[min(min(ks) for ks in near if ks)]) - SPACING_M
                node = int(np.searchsorted(o.node_s, first + 1e-9, side="right") - 1)
                if node < max(o.through, o.first) or b >= len(route.s) - 1:
                    return None  # (released past where it would wait, or the new route ends in its way)
                holds.append((o.robot, node, float(route.s[b + 1]), f"{YIELD_SPACE}0"))
                continue
            mark = o.offset_m + float(o.path.s[last + 1])
            node = max(min(int(np.searchsorted(o.node_s, mark - 1e-9, side="left")), len(o.node_s) - 1), o.first)
            found.append([_entry(route, a, speed, bmax, rests), a, b, {o.robot: node}])
    found.sort(key=lambda g: (g[1], g[0]))
    merged: list[list] = []
    for g in found:  # a gate that would stand in or before the stretch of the one before waits with it
        if merged and g[0] <= float(route.s[merged[-1][2]]) + SPACING_M:
            last = merged[-1]
            last[2] = max(last[2], g[2])
            for r, n in g[3].items():
                last[3][r] = max(last[3].get(r, n), n)
        else:
            merged.append(g)
    reached = {o.robot: o.first for o in others}
    for s_gate, _a, _b, needs in merged:  # (a gate before a mark: it must not wait for one who waits for it)
        held: dict = {}
        for r, node, mark, _sp in holds:
            if mark + 2 * MERGE_M + SPACING_M >= s_gate:  # (in nodes, a gate may move MERGE_M earlier and a mark later)
                held[r] = min(node, held.get(r, node))
        if held and (gates is None or waits_for_held(needs, gates, held, reached, route.robot)):
            return None
    gates = tuple((float(s_gate), tuple((r, n, f"{YIELD_SPACE}{k + 1}") for r, n in sorted(needs.items())))
                  for k, (s_gate, _a, _b, needs) in enumerate(merged))
    return gates, tuple(holds)


def waits_for_held(needs: dict, gates: dict, held: dict, reached: dict, robot: str) -> bool:
    """Would a gate of ``robot``'s new route with ``needs`` ({other: node}: each to reach that
    node) wait, through the others' own gates (``gates``: robot -> {node: [(other, node,
    space), ...]}), for a robot ``held`` (robot -> the node it waits at for the new route)?
    A need (o, m) is met once o has reached node m (``reached``: robot -> the last node it
    has); o gets there only once the needs of its gates at the nodes before m are met, and a
    held robot reaches no node past the one it waits at. A need on ``robot`` itself is met (an
    update moves the others' needs on it to its first node). The mission's precedence has no
    cycle, so a held robot's way to the node it waits at needs nothing of the new route."""
    todo, seen = list(needs.items()), {}
    while todo:
        o, m = todo.pop()
        if o == robot or m <= reached.get(o, -1) or m <= seen.get(o, -1):
            continue
        if o in held and m > held[o]:
            return True
        seen[o] = m
        for k, ns in gates.get(o, {}).items():
            if k < m:  # (its gate at k stands between it and node m)
                todo += [(r, n) for r, n, _sp in ns]
    return False


def in_node_terms(gates: tuple, node_s) -> tuple:
    """``yield_gates``' gates at the nodes of the route (``node_s`` Shape (N,): each node's arc
    length): ((node, needs), ...), each at the last node at or before its position, merged per
    node."""
    ss = np.asarray(node_s, dtype=float)
    by: dict = {}
    for s_gate, needs in gates:
        k = max(int(np.searchsorted(ss, s_gate + 1e-9, side="right") - 1), 0)
        have = by.setdefault(k, [])
        have += [n for n in needs if n not in have]
    return tuple((k, tuple(v)) for k, v in sorted(by.items()))


def kept_needs(gates: dict, robot: str, stitch: int, entered: dict, passed: int = -1) -> dict:
    """A kept robot's gates (node -> [(robot, node, space), ...]) with its needs on ``robot``'s
    old route translated (see the module docstring): ``stitch`` the old route's node the update
    begins at, ``entered`` space -> the old route's node before that space (the first robot's
    or the second's entry), for the spaces of ``robot``; a need of a node it has ``passed``
    (the old route's node index) is met for good and goes."""
    out: dict = {}
    for k, needs in gates.items():
        kept = []
        for other, node, space in needs:
            if other != robot:
                kept.append((other, node, space))
            elif node <= passed:
                continue  # (it left that space behind: nothing to wait for, whatever becomes of it)
            elif node <= stitch or space not in entered or entered[space] < stitch:
                # (a space with no passage, a yielding update's own: where its old route entered it
                # is not known, and the rest of its base up to the update may still pass through
                # it: waited for until it is on its update, not dropped)
                if (robot, 0, space) not in kept:
                    kept.append((robot, 0, space))
        if kept:
            out[k] = kept
    return out


__all__ = ["Remaining", "in_node_terms", "kept_needs", "yield_gates"]
