"""What a mission record keeps of the robots' reports: the rule, pure (values in, decisions out).

A robot reports its state many times a second of wall time, and most reports differ from the
one before only by where the robot is. The record keeps:

1. every state that changed something: a field of ``CHANGE_FIELDS`` differs from the robot's
   last kept state (its order and update, the node it last reached, its node and edge states,
   its action states (where the readings are), errors, loads, operating mode, driving or
   paused, safety, charging, the information it gives); the position, velocity, battery charge,
   header id and timestamp do not count;
2. every report whose position is more than ``OFF_ROUTE_M`` from every route planned for its
   robot (half the audit's limit, ``mission.audit.check.DEVIATION_M``) and not where the last
   kept one was (``SAME_M``): whatever the audit would find off the plan in the full stream is kept;
3. otherwise one pose per robot every ``POSE_PERIOD_S`` seconds of the robot's time (wall time
   times the time factor a simulated robot reports): the first report in each such period, so
   as many poses at any time factor that reports at least once a period; and only if it moved
   ``MOVED_M`` since the last pose kept (a robot standing, held or waiting, adds nothing).

Position-only reports on the VDA 5050 ``visualization`` topic follow the same rule (they
never change anything, so 2 and 3 decide). Everything the service sends, every event, every
connection message and every refused message is kept, whatever this rule says.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from operator import attrgetter

import numpy as np

POSE_PERIOD_S = 5.0  # robot seconds between two poses kept for a robot (when nothing changed)
OFF_ROUTE_M = 0.5  # a position this far from every route planned for its robot is always kept (unless it did not move)
MOVED_M = 0.1  # a pose of a robot that moved less than this since the last one kept is not kept for the period
SAME_M = 0.01  # an off-route position this near the last one kept is the same position
CHANGE_FIELDS = ("orderId", "orderUpdateId", "zoneSetId", "lastNodeId", "lastNodeSequenceId", "nodeStates", "edgeStates",
                 "driving", "paused", "newBaseRequest", "actionStates", "operatingMode", "errors", "loads", "information",
                 "safetyState")
RULE = (f"every state that changed something (order, update, last node, node and edge states, actions, errors, loads, "
        f"mode, driving, paused, safety, charging), every position more than {OFF_ROUTE_M:g} m off the robot's planned routes, "
        f"and one pose per robot each {POSE_PERIOD_S:g} s of the robot's time when it moved")
FULL = "every state received (a record written before decimation: nothing left out)"


def signature(doc: dict) -> tuple:
    """What of a state (its JSON, decoded) counts as a change: ``CHANGE_FIELDS`` and whether it charges."""
    battery = doc.get("batteryState")
    return (*(repr(doc.get(k)) for k in CHANGE_FIELDS), battery.get("charging") if isinstance(battery, dict) else None)


_NODE = attrgetter("sequenceId", "released", "nodeId")
_EDGE = attrgetter("sequenceId", "released", "edgeId")
_ACTION = attrgetter("actionId", "actionStatus", "resultDescription")
_LISTS = {"nodeStates": _NODE, "edgeStates": _EDGE, "actionStates": _ACTION}


def model_signature(state) -> tuple:
    """The same of a decoded state (``transport.messages.State``), without encoding it (the
    service does this for every state it takes): its node and edge states by sequence id,
    released and id (all the rest of them is the order's, which the orderId and update name),
    its action states by id, status and result, the other fields as values."""
    battery = getattr(state, "batteryState", None)
    out = [tuple(map(_LISTS[k], getattr(state, k))) if k in _LISTS else getattr(state, k, None) for k in CHANGE_FIELDS]
    return (*out, getattr(battery, "charging", None))


def deviations(traj: dict, xs, ys, tree=None) -> np.ndarray:
    """The distance (m) of each point (xs, ys) from a planned trajectory's polyline (its ``x``
    and ``y``): the nearest sample by KD-tree (``tree``, if built already), then the exact
    distance to the two segments beside it."""
    px, py = np.asarray(traj["x"], dtype=float), np.asarray(traj["y"], dtype=float)
    q = np.stack([np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)], axis=1)
    if len(q) == 0:
        return np.zeros(0)
    if len(px) < 2:
        return np.hypot(q[:, 0] - px[0], q[:, 1] - py[0])
    from scipy.spatial import cKDTree  # (here: a command that audits nothing does not load it, 0.2 s)

    _, i = (tree or cKDTree(np.stack([px, py], axis=1))).query(q)
    best = np.full(len(q), np.inf)
    for j in (np.clip(i - 1, 0, len(px) - 2), np.clip(i, 0, len(px) - 2)):
        ax, ay, dx, dy = px[j], py[j], px[j + 1] - px[j], py[j + 1] - py[j]
        t = np.clip(((q[:, 0] - ax) * dx + (q[:, 1] - ay) * dy) / np.maximum(dx * dx + dy * dy, 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.hypot(ax + t * dx - q[:, 0], ay + t * dy - q[:, 1]))
    return best


@dataclass
class _Robot:
    last: tuple | None = None  # the signature of its last kept state
    pose_t: float | None = None  # robot seconds of its last kept pose
    pose_xy: tuple | None = None  # ... and where it was
    clock: float = 0.0  # robot seconds so far (wall time x its time factor, summed)
    wall: int | None = None  # ns of its last report
    factor: float = 1.0
    seen: int = 0
    kept: int = 0


@dataclass
class Sampler:
    """The rule for one record: ``keep`` says, report by report, whether to record it.
    ``routes``: robot -> the distinct trajectories planned for it so far (``planned``)."""

    routes: dict = field(default_factory=dict)
    period_s: float = POSE_PERIOD_S
    off_route_m: float = OFF_ROUTE_M
    robots: dict = field(default_factory=dict)  # robot -> _Robot

    def planned(self, robot: str, trajectory: dict) -> None:
        """A route planned for ``robot`` (the first plan or an update's): positions near it are on plan."""
        x, y = np.asarray(trajectory["x"], dtype=float), np.asarray(trajectory["y"], dtype=float)
        key = hash((x.tobytes(), y.tobytes()))
        known = self.routes.setdefault(robot, {})
        if key not in known and len(x):
            from scipy.spatial import cKDTree

            known[key] = ({"x": x, "y": y}, cKDTree(np.stack([x, y], axis=1)) if len(x) >= 2 else None)

    def off_route(self, robot: str, x: float, y: float) -> float:
        """How far (m) ``(x, y)`` is from the nearest route planned for ``robot`` (inf: none
        planned); at most ``off_route_m`` when it is within that of one (the nearest sample
        of a route that near is enough to say so: the exact distance is no further)."""
        best = float("inf")
        for r, tree in self.routes.get(robot, {}).values():
            if tree is not None and tree.query((x, y))[0] <= self.off_route_m:
                return self.off_route_m
            best = min(best, float(deviations(r, [x], [y], tree)[0]))
        return best

    def keep(self, robot: str, t_ns: int, sig, position, factor: float | None = None) -> bool:
        """Whether to record a report of ``robot`` logged at ``t_ns``: a state (``sig``: its
        ``signature`` or ``model_signature``) or a position-only report (``sig`` None);
        ``position`` (x, y) or None; ``factor`` the time factor it reports (None: as before)."""
        r = self.robots.setdefault(robot, _Robot())
        r.factor = factor if factor is not None and np.isfinite(factor) and factor > 0 else r.factor
        if r.wall is not None and t_ns > r.wall:
            r.clock += (t_ns - r.wall) / 1e9 * r.factor
        r.wall = t_ns if r.wall is None else max(r.wall, t_ns)
        r.seen += 1
        keep = False
        if sig is not None:
            keep = sig != r.last
            r.last = sig if keep else r.last
        if position is not None:
            moved = float("inf") if r.pose_xy is None else float(np.hypot(position[0] - r.pose_xy[0], position[1] - r.pose_xy[1]))
            if not keep and moved > SAME_M and self.routes.get(robot) and self.off_route(robot, *position) > self.off_route_m:
                keep = True
            if not keep and moved >= MOVED_M and (r.pose_t is None or r.clock // self.period_s > r.pose_t // self.period_s):
                keep = True  # (the first report in each period of its time: as many at any time factor)
            if keep:
                r.pose_t, r.pose_xy = r.clock, (position[0], position[1])
        r.kept += keep
        return keep

    def summary(self) -> dict[str, str]:
        """The counts, as the record's ``sampling`` metadata keeps them: robot -> "kept K of N reports"."""
        return {robot: f"kept {r.kept} of {r.seen} reports" for robot, r in sorted(self.robots.items())}
