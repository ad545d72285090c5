"""How robots kept apart by precedence move: the plan's schedule, and a simulation under delays.

A ``Run`` is one robot's route as the service releases it: its nodes in order (when its drive
timeline reaches and leaves each, with no waits for others) and its gates (node k: it does not
leave it until robot r has reached node m, for each need). The service releases a robot up to
the first gate whose needs are not met; the robot stops there.

``earliest`` is the schedule with no delay: every robot leaves each node as soon as its
timeline and its needs allow (the longest path through the dependency graph, in topological
order; exact, no time steps). This is the plan's time.

``simulate`` drives the runs step by step under ``Delays`` (robots slower than planned by a
factor, robots that stop on their own at given moments for given times, neither known to the
precedence) and measures what an observer would: every pair's closest approach, when each robot
finished, how long it stood held, and whether all finished at all (a deadlock leaves some for
ever held).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Run:
    """One robot's released route: ``eta`` / ``depart`` Shape (N,) seconds of its drive timeline
    at its nodes (node 0 where it begins), ``gates`` ((node, ((robot, node), ...)), ...), and
    its trajectory t, x, y Shape (T,) (for ``simulate``), radius in metres."""

    robot: str
    eta: np.ndarray
    depart: np.ndarray
    gates: tuple = ()
    t: np.ndarray | None = None
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    radius: float = 0.0

    @property
    def duration_s(self) -> float:
        return float(self.depart[-1])


@dataclass(frozen=True)
class Hold:
    """``robot`` stood at its node ``node`` from ``t0_s`` to ``t1_s`` waiting for ``needs``."""

    robot: str
    node: int
    t0_s: float
    t1_s: float
    needs: tuple

    @property
    def wait_s(self) -> float:
        return self.t1_s - self.t0_s


@dataclass(frozen=True)
class Schedule:
    """Per robot, when it reaches and leaves each node (Shape (N,) each); its holds; the robots
    that never finish (a cycle of needs: empty for a sound precedence)."""

    arrive: dict
    leave: dict
    holds: tuple[Hold, ...]
    stuck: tuple[str, ...] = ()

    def end_s(self, robot: str) -> float:
        return float(self.leave[robot][-1])

    @property
    def makespan_s(self) -> float:
        return max((float(v[-1]) for v in self.leave.values()), default=0.0)


def earliest(runs: list[Run]) -> Schedule:
    """The schedule with no delay (see the module docstring). Robot r leaves node k at

        leave[r][k] = max(arrive[r][k] + (depart[k] - eta[k]), max over its needs (o, m) of arrive[o][m])

    and reaches node k + 1 at leave[r][k] + (eta[k + 1] - depart[k]): each departure is
    computed once all it depends on is known (Kahn's algorithm on the dependency graph)."""
    by = {r.robot: r for r in runs}
    gates = {(r.robot, k): tuple(ns) for r in runs for k, ns in r.gates}
    missing = {}  # (robot, node) -> what its departure still waits for (its arrival, its needs)
    released_by: dict = {}  # (robot, node) reached -> the departures that need it
    for r in runs:
        for k in range(len(r.eta)):
            ns = gates.get((r.robot, k), ())
            missing[(r.robot, k)] = 1 + len(ns)
            released_by.setdefault((r.robot, k), []).append((r.robot, k))
            for need in ns:
                released_by.setdefault(tuple(need), []).append((r.robot, k))
    arrive = {r.robot: np.full(len(r.eta), np.nan) for r in runs}
    leave = {r.robot: np.full(len(r.eta), np.nan) for r in runs}
    earliest_go: dict = {}
    holds = []
    pending = [(r.robot, 0, 0.0) for r in reversed(runs)]  # arrivals to process
    while pending:
        rid, k, t = pending.pop()
        arrive[rid][k] = t
        for dep in released_by.get((rid, k), ()):
            run = by[dep[0]]
            at = t + (run.depart[k] - run.eta[k]) if dep == (rid, k) else t
            earliest_go[dep] = max(earliest_go.get(dep, 0.0), at)
            missing[dep] -= 1
            if missing[dep]:
                continue
            r2, k2 = dep
            run2 = by[r2]
            go = earliest_go[dep]
            own = arrive[r2][k2] + (run2.depart[k2] - run2.eta[k2])
            if go > own + 1e-9:
                holds.append(Hold(r2, k2, float(own), float(go), gates.get(dep, ())))
            leave[r2][k2] = go
            if k2 + 1 < len(run2.eta):
                pending.append((r2, k2 + 1, go + (run2.eta[k2 + 1] - run2.depart[k2])))
    stuck = tuple(r.robot for r in runs if np.isnan(leave[r.robot][-1]))
    return Schedule(arrive, leave, tuple(sorted(holds, key=lambda h: (h.t0_s, h.robot, h.node))), stuck)


# --- simulation under delays ----------------------------------------------------------------------
@dataclass(frozen=True)
class Delays:
    """What the precedence does not know: per robot a speed ``factor`` (its drive timeline runs at
    that fraction of real time, 1 = as planned), and ``stops``: (drive-time at which it stops,
    seconds it stands) pairs."""

    factor: dict = field(default_factory=dict)
    stops: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Outcome:
    """What ``simulate`` saw: each pair's closest approach (metres, and the limit it had to keep),
    each robot's finishing time (None: it never finished), the time it stood held, the holds."""

    closest: dict
    finished: dict
    held_s: dict
    holds: tuple[Hold, ...]

    @property
    def deadlock(self) -> bool:
        return any(t is None for t in self.finished.values())

    @property
    def makespan_s(self) -> float:
        return max((t for t in self.finished.values() if t is not None), default=0.0)


def simulate(runs: list[Run], delays: Delays = Delays(), dt: float = 0.1, margin_m: float = 0.5,
             horizon_s: float | None = None) -> Outcome:
    """Drive ``runs`` under ``delays`` in steps of ``dt`` (see the module docstring). Each robot
    is released up to its first gate with an unmet need (a need is met once the other robot's
    drive time has reached that node); it stops there (at once: the gate stands far enough
    back for a real robot to brake to it)."""
    n = len(runs)
    tau = np.zeros(n)  # each robot's drive time
    factor = np.array([float(delays.factor.get(r.robot, 1.0)) for r in runs])
    stops = [sorted(delays.stops.get(r.robot, ())) for r in runs]
    standing = np.zeros(n)  # seconds of its own stop still to stand
    gates = [dict(r.gates) for r in runs]
    nxt_gate = [sorted(g) for g in gates]
    index = {r.robot: k for k, r in enumerate(runs)}
    total = sum(r.duration_s for r in runs)
    horizon = horizon_s if horizon_s is not None else 3.0 * total / max(float(factor.min()), 1e-3) + sum(
        d for s in stops for _t, d in s) + 60.0
    closest = {(a.robot, b.robot): (np.inf, a.radius + b.radius + margin_m) for k, a in enumerate(runs) for b in runs[k + 1:]}
    finished: dict = {r.robot: None for r in runs}
    held = np.zeros(n)
    hold_since: dict = {}
    holds = []
    t = 0.0
    while t <= horizon:
        for k, r in enumerate(runs):
            if finished[r.robot] is not None:
                continue
            cap = r.duration_s
            for g in nxt_gate[k]:  # the first gate ahead whose needs are not all met
                if r.depart[g] < tau[k] - 1e-9:
                    continue
                if not all(tau[index[o]] >= runs[index[o]].eta[m] - 1e-9 for o, m in gates[k][g]):
                    cap = r.depart[g]
                    break
            if standing[k] > 0:
                standing[k] -= dt
                continue
            if stops[k] and tau[k] >= stops[k][0][0]:
                standing[k] = stops[k].pop(0)[1]
                continue
            step = factor[k] * dt
            if tau[k] >= cap - 1e-9 and cap < r.duration_s:
                held[k] += dt
                if k not in hold_since:
                    g = int(np.searchsorted(r.depart, cap - 1e-9))
                    hold_since[k] = (t, g)
                continue
            if k in hold_since:
                t0, g = hold_since.pop(k)
                holds.append(Hold(r.robot, g, t0, t, tuple(gates[k].get(g, ()))))
            tau[k] = min(tau[k] + step, cap)
            if tau[k] >= r.duration_s - 1e-9:
                finished[r.robot] = t + dt
        pos = [_position(r, tau[k]) for k, r in enumerate(runs)]
        for a in range(n):
            for b in range(a + 1, n):
                key = (runs[a].robot, runs[b].robot)
                d = float(np.hypot(pos[a][0] - pos[b][0], pos[a][1] - pos[b][1]))
                if d < closest[key][0]:
                    closest[key] = (d, closest[key][1])
        if all(v is not None for v in finished.values()):
            break
        t += dt
    return Outcome(closest, finished, {r.robot: float(held[k]) for k, r in enumerate(runs)}, tuple(holds))


def _position(run: Run, tau: float) -> tuple[float, float]:
    return float(np.interp(tau, run.t, run.x)), float(np.interp(tau, run.t, run.y))
