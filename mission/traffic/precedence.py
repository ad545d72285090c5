"""The precedence: who passes each shared space first, and where the other waits for it.

From a schedule in which the robots never meet (the reference: ``mission.traffic.conflicts.resolve``'s
waits), every shared space (``mission.traffic.spaces``) is passed one robot first. That order
becomes an Action Dependency Graph (Hönig et al., "Persistent and Robust Execution of MAPF
Schedules in Warehouses", RA-L 2019), on positions along the routes instead of grid cells:

- the second robot gets *gates*: positions where it stops until the first has passed a mark.
  The first gate stands before the space, far enough back that the footprint is clear of it and
  a robot still at its planned speed there can stop before it under bmax
  (backoff = v^2 / (2 bmax)); where the robot comes to rest in that stretch anyway (a stop
  just before the space), at that rest, so that it waits where the reference has it wait, and
  not before a stop where it may first have to leave another space. Inside a long space (two robots following on one road) more gates
  follow, each released once the first robot is past the furthest position that conflicts
  with where the second may drive next (``Shared.need``): a staircase around the shared
  region of the coordination diagram, with no more steps than the reference schedule needs
  to be driven without a stop;
- the first robot gets a gate before the space too, with nothing to wait for: where it would
  wait if the order were switched (``mission.traffic.release``), and marks where each has left it.

The robot released up to a gate drives to it and stops there until every need of the gate is
met. If the reference never has two robots closer than the limit, every dependency points
forward in its time, so the graph is acyclic: whatever the delays, no robot waits for one that
waits for it (no deadlock) and no two are ever at positions they share at once (no contact).
(``mission.traffic.execution.earliest`` finds a cycle if there were one: its robots never finish.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.traffic.spaces import SPACING_M, Path, Shared, shared_spaces

STEP_M = 1.0  # gates inside a long shared space (robots following) at least this far apart
TOLERANCE_S = 1e-6


@dataclass(frozen=True)
class Need:
    """``robot`` must have passed ``s_m`` metres along its route (its node there), for ``space``."""

    robot: str
    s_m: float
    space: str


@dataclass(frozen=True)
class Gate:
    """``robot`` stops at ``s_m`` metres along its route (before ``space``) until its ``needs`` are met."""

    robot: str
    s_m: float
    space: str
    needs: tuple[Need, ...] = ()


@dataclass(frozen=True)
class Space:
    """A space two robots share: ``robots`` (the first to pass it, then the other), a point of
    it (x, y) in metres, where each enters it and where each has left it (metres along its
    route, in the order of ``robots``)."""

    id: str
    robots: tuple[str, str]
    x: float
    y: float
    enter_m: tuple[float, float]
    leave_m: tuple[float, float]
    parks: tuple[bool, bool] = (False, False)  # its route ends in the space: it never leaves it (only the second may)

    def to_dict(self) -> dict:
        return {"id": self.id, "robots": list(self.robots), "x": round(self.x, 3), "y": round(self.y, 3),
                "enter_m": [round(v, 3) for v in self.enter_m], "leave_m": [round(v, 3) for v in self.leave_m],
                "parks": list(self.parks)}


@dataclass(frozen=True)
class Skipped:
    """A shared space the reference schedule does not keep the robots apart in (``why``)."""

    robots: tuple[str, str]
    x: float
    y: float
    why: str


@dataclass(frozen=True)
class Traffic:
    """The spaces, each robot's gates and the marks the gates' needs refer to."""

    spaces: tuple[Space, ...] = ()
    gates: tuple[Gate, ...] = ()
    skipped: tuple[Skipped, ...] = ()
    forced: tuple[tuple[str, str], ...] = ()  # (space, rule): the spaces the reference does not keep apart, ordered by a rule (``build``)

    def marks(self, robot: str) -> tuple[float, ...]:
        """The positions along ``robot``'s route that a need of some gate (or a switch) names."""
        out = {n.s_m for g in self.gates for n in g.needs if n.robot == robot}
        out |= {sp.leave_m[k] for sp in self.spaces for k in (0, 1) if sp.robots[k] == robot}
        return tuple(sorted(out))

    def gates_of(self, robot: str) -> tuple[Gate, ...]:
        return tuple(sorted((g for g in self.gates if g.robot == robot), key=lambda g: g.s_m))

    def space(self, ident: str) -> Space:
        return next(sp for sp in self.spaces if sp.id == ident)


@dataclass(frozen=True, eq=False)
class Occupancy:
    """When a robot is at each sample of its ``Path`` in the reference schedule: t_in, t_out
    Shape (P,) seconds (the start occupied from 0, the end for ever)."""

    t_in: np.ndarray
    t_out: np.ndarray
    t: np.ndarray | None = None  # the timed trajectory it was made from (t, s Shape (T,)), for ``leave``
    s: np.ndarray | None = None

    def reach(self, path: Path, s_m: float) -> float:
        """When the robot first is ``s_m`` along its route."""
        return float(np.interp(s_m, path.s, self.t_in))

    def leave(self, s_m: float) -> float:
        """When the robot is last at or before ``s_m`` along its route: where it stands, when it
        moves on (its wait there included)."""
        k = int(np.searchsorted(self.s, s_m + 1e-9, side="right")) - 1
        return float(self.t[max(k, 0)])


def occupancy(path: Path, t: np.ndarray, s: np.ndarray) -> Occupancy:
    """From a timed trajectory (t, s Shape (T,), s non-decreasing): when the robot enters and
    leaves the stretch of half a sample around each of ``path``'s samples."""
    half = SPACING_M / 2
    t, s = np.asarray(t, dtype=float), np.asarray(s, dtype=float)
    lo = np.clip(np.searchsorted(s, path.s - half, side="left"), 0, len(t) - 1)
    hi = np.clip(np.searchsorted(s, path.s + half, side="right") - 1, 0, len(t) - 1)
    t_in, t_out = t[lo], t[hi]
    t_out[-1] = np.inf  # it stays where its route ends
    return Occupancy(t_in, t_out, t, s)


def _first(shared: Shared, occ: list[Occupancy]) -> tuple[int | None, str]:
    """Which robot of the pair passes first in the reference (0: i, 1: j), or None and why."""
    oi, oj = occ[shared.i], occ[shared.j]
    i_first = oi.t_out[shared.a] <= oj.t_in[shared.b] + TOLERANCE_S
    j_first = oj.t_out[shared.b] <= oi.t_in[shared.a] + TOLERANCE_S
    if i_first.all():
        return 0, ""
    if j_first.all():
        return 1, ""
    if not (i_first | j_first).all():
        return None, "the reference schedule has them there at once"
    return None, "the reference schedule passes it in both orders"


def _backoff_m(speed: float, bmax: float) -> float:
    """How far before a space a robot at ``speed`` stands still once it brakes at ``bmax``."""
    return speed * speed / (2.0 * bmax)


def _standing(shared: Shared) -> int | None:
    """Which robot of the pair (0: i, 1: j) stands in the space where its route begins, if only
    one does: it is there from the start (a route update begins where its base ends, and it is
    committed to drive there), so it can only pass first."""
    i0, j0 = shared.a_range[0] == 0, shared.b_range[0] == 0
    return 0 if i0 and not j0 else 1 if j0 and not i0 else None


def _earlier(shared: Shared, occ: list[Occupancy]) -> int:
    """Which robot of the pair (0: i, 1: j) the reference has reach its part of the space first."""
    ti = float(occ[shared.i].t_in[shared.a_range[0]])
    tj = float(occ[shared.j].t_in[shared.b_range[0]])
    return 0 if ti <= tj else 1


FORCED = ("standing", "earlier")  # the rules that order a space the reference does not keep apart (``build``)


def build(paths: list[Path], refs: list[Occupancy], speeds: list, bmax: list[float], margin_m: float,
          rests: list | None = None, force: tuple[str, ...] = FORCED) -> Traffic:
    """The precedence of ``paths`` (one per robot) from the reference schedule ``refs``
    (``occupancy`` of each), ``speeds`` (callables s -> planned speed, m/s) and ``bmax``
    (m/s^2) for the gates' backoff, ``rests`` (per robot the positions, metres along its
    route, where its plan comes to rest: its start and stops; none if not given). A space the
    reference does not keep apart is ordered by the rules of ``force``: one robot's route
    begins in it ("standing": it stands there, so it passes first, the other waiting before it
    until it has left), else the robot the reference has get there first passes first
    ("earlier"); the spaces both robots' routes begin in, and those no rule of ``force`` orders,
    are ``skipped``."""
    rests = rests if rests is not None else [()] * len(paths)
    spaces, gates, skipped, forced = [], [], [], []
    for shared in shared_spaces(paths, margin_m):
        pair = (paths[shared.i], paths[shared.j])
        first, why = _first(shared, refs)
        rule = ""
        if first is None and shared.a_range[0] == 0 and shared.b_range[0] == 0:
            why = f"{pair[0].robot} and {pair[1].robot} both stand in it where their routes begin: neither can wait before it ({why})"
        elif first is None and "standing" in force and _standing(shared) is not None:
            first, rule = _standing(shared), "standing"
        elif first is None and "earlier" in force:
            first, rule = _earlier(shared, refs), "earlier"
        ai, bi = shared.a_range, shared.b_range
        x = float(np.mean(pair[0].x[shared.a]))
        y = float(np.mean(pair[0].y[shared.a]))
        if first is None:
            skipped.append(Skipped((pair[0].robot, pair[1].robot), x, y, why))
            continue
        lead, follow = (0, 1) if first == 0 else (1, 0)
        ranges = (ai, bi)
        lp, fp = pair[lead], pair[follow]
        lk, fk = (shared.i, shared.j)[lead], (shared.i, shared.j)[follow]
        if ranges[lead][1] >= len(lp.s) - 1:
            skipped.append(Skipped((lp.robot, fp.robot), x, y, f"{lp.robot} ends its route in it before {fp.robot} passes"))
            continue
        ident = f"S{len(spaces) + 1}"
        leave = tuple(float(pair[k].s[min(ranges[k][1] + 1, len(pair[k].s) - 1)]) for k in (lead, follow))
        enter = tuple(float(pair[k].s[ranges[k][0]]) for k in (lead, follow))
        parks = (False, ranges[follow][1] >= len(fp.s) - 1)
        spaces.append(Space(ident, (lp.robot, fp.robot), x, y, enter, leave, parks))
        forced += [(ident, rule)] if rule else []
        gates.append(Gate(lp.robot, _entry(lp, ranges[lead][0], speeds[lk], bmax[lk], rests[lk]), ident))
        gates += _staircase(ident, lp, fp, shared.need(of_i=lead == 0), refs[lk], refs[fk], speeds[fk], bmax[fk], rests[fk])
    return Traffic(tuple(spaces), tuple(gates), tuple(skipped), tuple(forced))


def _entry(path: Path, first: int, speed, bmax: float, rests=()) -> float:
    """Where a robot stops before entering a space at its sample ``first``: one sample before,
    less the distance it needs to brake from its planned speed there (0: its start); or, if
    its plan comes to rest between there and the space (nearer the sample before than the
    space's first), at that rest: it stands there anyway, with no distance to brake. (A gate
    backed off to before a rest would hold the robot before a stop where the reference has it
    wait: it could then wait for a robot that waits for it to reach that stop.)"""
    s = float(path.s[first]) - SPACING_M
    s -= _backoff_m(float(speed(max(s, 0.0))), bmax)
    s = max(s, 0.0)
    near = [float(r) for r in rests if s - 1e-9 <= r <= float(path.s[first]) - SPACING_M / 2]
    return max(near, default=s)


def _staircase(ident: str, lead: Path, follow: Path, need, ref_lead: Occupancy, ref_follow: Occupancy, speed, bmax: float,
               rests=()) -> list[Gate]:
    """The follower's gates in one space (see the module docstring): the first before it, then
    as few inside it as the reference allows, each with the mark the leader must have passed.
    An entry gate at a rest is left, in the reference, when the follower moves on from it
    (after any wait there), not when it arrives."""
    lo, n_req = need
    last = len(n_req) - 1

    def mark(k: int) -> float:  # the leader must be past its sample n_req[k]: its next sample
        return float(lead.s[min(int(n_req[k]) + 1, len(lead.s) - 1)])

    step = max(int(round(STEP_M / SPACING_M)), 1)
    candidates = list(range(step, last + 1, step))  # follower sample offsets where a gate may stand, inside the space
    s_gate = _entry(follow, lo, speed, bmax, rests)
    resting = any(abs(float(r) - s_gate) <= 1e-9 for r in rests)
    out: list[Gate] = []
    at = -1  # the offset of the current gate (-1: the entry gate, before the space)
    while True:
        # the furthest stretch the reference drives from this gate without waiting: up to a
        # candidate c (a gate there), or through the whole space ("beyond")
        t_here = ref_follow.leave(s_gate) if resting and at < 0 else ref_follow.reach(follow, s_gate)
        ahead = [c for c in candidates if c > at]
        options = [(c, mark(c - 1)) for c in ahead] + [(None, mark(last))]
        fits = [o for o in options if ref_lead.reach(lead, o[1]) <= t_here + TOLERANCE_S]
        nxt, m = fits[-1] if fits else options[0]
        if not out or out[-1].needs[0].s_m != m:
            out.append(Gate(follow.robot, s_gate, ident, (Need(lead.robot, m, ident),)))
        if nxt is None:
            return out
        at = nxt
        s_gate = float(follow.s[lo + nxt]) - SPACING_M


def lead_in(ident: str, lead: Path, path: Path, speed, bmax: float, margin_m: float) -> tuple[Space, Gate] | None:
    """A route update against what a robot still drives before it: ``lead`` the rest of its
    base up to the node its update begins at (driven under the order the update replaces, with
    no gate left on it: it may be anywhere on it until it gets there), ``path`` the updated
    route of another robot (``speed``, ``bmax`` as ``build`` takes them). The space they share,
    ``lead``'s robot first (in it from the start, and out once it has reached its route's
    beginning, 0 m along it), and the other's gate before its first position in it; None if
    they never come too close."""
    from scipy.spatial import cKDTree

    limit = lead.radius + path.radius + margin_m
    d, near = cKDTree(np.column_stack([lead.x, lead.y])).query(np.column_stack([path.x, path.y]), distance_upper_bound=limit)
    close = np.nonzero(d < limit)[0]
    if not len(close):
        return None
    first, last = int(close[0]), int(close[-1])
    leave = float(path.s[min(last + 1, len(path.s) - 1)])
    x, y = float(np.mean(lead.x[near[close]])), float(np.mean(lead.y[near[close]]))
    space = Space(ident, (lead.robot, path.robot), x, y, (0.0, float(path.s[first])), (0.0, leave))
    return space, Gate(path.robot, _entry(path, first, speed, bmax), ident, (Need(lead.robot, 0.0, ident),))
