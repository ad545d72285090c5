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
  another's way (its first stretch starts where it stands), it passes that stretch first: the
  other waits at the last node of its route before it (its *hold*, a node it has not been
  released past) until the new route has passed a mark after it. The robot waiting at a gate
  stands where no other route comes near; the others wait for the new route only before it
  reaches its first gate, so no cycle can form through it. None where it cannot be done:
  another parks in the new route (its route ends too close to it), another is released past
  the node it would have to wait at, or the new route meets a gate before its first marks.
  The caller then plans every robot again.
- ``kept_needs``: the gates of a robot that keeps its order, with its needs on the updated
  robot's old route translated: a need of a node the updated robot still drives before its
  update begins, or of a space it is inside of there, becomes that update's first node (passed
  after it, conservatively; the holds above cover the new route from there); a need of a space
  beyond it is dropped (that route is no longer driven: the new one yields instead).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.traffic.precedence import SPACING_M, _entry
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
                rests=()) -> tuple[tuple, tuple] | None:
    """The gates of ``route`` (the updated robot's new route; ``speed`` s -> its planned speed,
    ``bmax`` m/s^2, ``rests`` where it comes to rest, metres along it) against ``others``, and
    the others' holds: (((s_m, ((robot, node, space), ...)), ...) by s_m, ((robot, node,
    mark_s_m, space), ...)): the new route's gates with their needs, the others' holds (the
    robot waits at its node until the new route has passed ``mark_s_m``); None where it
    cannot be done (see the module docstring)."""
    from scipy.spatial import cKDTree

    found: list[list] = []  # [s_gate, first sample, last sample, {robot: node}]
    holds: list[tuple] = []
    for o in others:
        limit = route.radius + o.path.radius + margin_m
        tree = cKDTree(np.column_stack([o.path.x, o.path.y]))
        d, _near = tree.query(np.column_stack([route.x, route.y]), distance_upper_bound=limit)
        for a, b in _runs(d < limit):
            near = tree.query_ball_point(np.column_stack([route.x[a:b + 1], route.y[a:b + 1]]), limit)
            if a == 0:  # it begins in the other's way: it passes first, the other held before
                first = o.offset_m + float(o.path.s[min(min(ks) for ks in near if ks)]) - SPACING_M
                node = int(np.searchsorted(o.node_s, first + 1e-9, side="right") - 1)
                if node < max(o.through, o.first) or b >= len(route.s) - 1:
                    return None  # (released past where it would wait, or the new route ends in its way)
                holds.append((o.robot, node, float(route.s[b + 1]), f"{YIELD_SPACE}0"))
                continue
            last = max(max(ks) for ks in near if ks)
            if last >= len(o.path.s) - 1:
                return None  # (the other ends its route there: it parks in the way)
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
    if holds and merged and merged[0][0] <= max(h[2] for h in holds) + SPACING_M:
        return None  # (a gate before its marks: it could wait for one who waits for it)
    gates = tuple((float(s_gate), tuple((r, n, f"{YIELD_SPACE}{k + 1}") for r, n in sorted(needs.items())))
                  for k, (s_gate, _a, _b, needs) in enumerate(merged))
    return gates, tuple(holds)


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
            elif node <= stitch or entered.get(space, stitch) < stitch:
                if (robot, 0, space) not in kept:
                    kept.append((robot, 0, space))
        if kept:
            out[k] = kept
    return out


__all__ = ["Remaining", "in_node_terms", "kept_needs", "yield_gates"]
