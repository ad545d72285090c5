"""Keeping robots apart: space-time conflicts between timed trajectories, resolved by waiting.

Two robots conflict at time t when their planned positions are closer than the sum of their
radii plus a margin. The robots leave together (t = 0 of every trajectory is the dispatch).
A conflict is resolved by making one robot wait at its last stop before the conflict (delaying
its departure, so its whole remaining patrol moves later): the one that is moving into the
conflict; of two moving robots the one later in the site's robot list (lower priority). The
check runs again after every wait until no conflict remains. Waiting cannot resolve a conflict
between two robots that both stand still (two stops too close together), nor one with a robot
that has parked there for good (its patrol ends at that place), nor two robots each of which
must pass where the other stands (a deadlock: they would take turns waiting for ever); those
are reported with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planner.timing import TimedRoute, with_wait


@dataclass(frozen=True)
class Conflict:
    """Robots ``a`` and ``b`` (indices) closer than ``limit_m`` from ``t0_s`` to ``t1_s``."""

    a: int
    b: int
    t0_s: float
    t1_s: float
    min_distance_m: float
    limit_m: float
    reason: str = ""  # for a conflict left unresolved: why waiting cannot cure it


def _positions(timed: TimedRoute, ts: np.ndarray):
    """(x, y, moving) of a robot at times ts; it stays where it ended after its last sample."""
    tr = timed.trajectory
    x = np.interp(ts, tr.t, tr.x)
    y = np.interp(ts, tr.t, tr.y)
    moving = np.interp(ts, tr.t, np.abs(tr.v)) > 1e-6
    return x, y, moving


def find_conflicts(timed: list[TimedRoute], radii: list[float], margin_m: float, dt: float) -> list[Conflict]:
    """Every pair's intervals of too-close approach, sampled every ``dt`` seconds."""
    if len(timed) < 2:
        return []
    horizon = max(t.trajectory.t[-1] for t in timed)
    ts = np.arange(0.0, horizon + dt, dt)
    pos = [_positions(t, ts) for t in timed]
    out = []
    for i in range(len(timed)):
        for j in range(i + 1, len(timed)):
            limit = radii[i] + radii[j] + margin_m
            d = np.hypot(pos[i][0] - pos[j][0], pos[i][1] - pos[j][1])
            close = d < limit
            if not close.any():
                continue
            edges = np.diff(np.concatenate([[0], close.astype(np.int8), [0]]))
            for s, e in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
                out.append(Conflict(i, j, float(ts[s]), float(ts[e - 1]), float(d[s:e].min()), limit))
    return sorted(out, key=lambda c: (c.t0_s, c.a, c.b))


@dataclass(frozen=True)
class Resolution:
    """Re-timed routes, the waits added (robot index, stop index or -1 for the start, seconds),
    and the conflicts left (robots standing too close)."""

    timed: tuple[TimedRoute, ...]
    waits: tuple[tuple[int, int, float], ...]
    unresolved: tuple[Conflict, ...]

    @property
    def delay_s(self) -> float:
        return float(sum(w for _, _, w in self.waits))


def _last_stop_before(timed: TimedRoute, t: float) -> int:
    """The stop the robot last left before time t (-1: its start)."""
    left = [k for k, st in enumerate(timed.stops) if st.depart_s <= t + 1e-9]
    return left[-1] if left else -1


def _moving_into(timed: TimedRoute, t0: float, dt: float) -> bool:
    """Moving at t0 or just before it (it drove into the conflict)."""
    return bool(_positions(timed, np.array([t0, max(0.0, t0 - dt)]))[2].any())


DEADLOCK_SWAPS = 6  # a pair whose robots took turns waiting this often is deadlocked


def resolve(timed: list[TimedRoute], radii: list[float], margin_m: float, dt: float, max_rounds: int = 500) -> Resolution:
    """Add waits until no conflict remains (see the module docstring). Left unresolved, with the
    reason: two robots standing still too close ("standing"), one parked for good where the
    other must pass ("parked"), and pairs that keep making each other wait, each having to
    pass where the other stands ("deadlock")."""
    routes = list(timed)
    waits = []
    stuck: dict[tuple[int, int], str] = {}
    last_waiter: dict[tuple[int, int], int] = {}
    swaps: dict[tuple[int, int], int] = {}
    for _ in range(max_rounds):
        conflicts = [c for c in find_conflicts(routes, radii, margin_m, dt) if (c.a, c.b) not in stuck]
        if not conflicts:
            break
        c = conflicts[0]
        pair = (c.a, c.b)
        reason = "standing"
        for k in (c.b, c.a):  # the lower priority first
            other = c.a if k == c.b else c.b
            if not _moving_into(routes[k], c.t0_s, dt):
                continue
            if c.t1_s >= routes[other].trajectory.t[-1] - 1e-9:
                reason = "parked"  # the other has parked there for good: no wait is long enough
                continue
            if last_waiter.get(pair, k) != k:
                swaps[pair] = swaps.get(pair, 0) + 1
            last_waiter[pair] = k
            if swaps.get(pair, 0) >= DEADLOCK_SWAPS:
                reason = "deadlock"
                break
            stop = _last_stop_before(routes[k], c.t0_s)
            before = routes[k].duration_s
            routes[k] = with_wait(routes[k], stop, (c.t1_s - c.t0_s) + 2 * dt)
            waits.append((k, stop, routes[k].duration_s - before))
            break
        else:
            stuck[pair] = reason
            continue
        if reason == "deadlock":
            stuck[pair] = reason
    remaining = tuple(replace(c, reason=stuck.get((c.a, c.b), "unresolved")) for c in find_conflicts(routes, radii, margin_m, dt))
    return Resolution(tuple(routes), tuple(waits), remaining)
