"""What a leg really costs: the ordering's travel times learnt from the route chain itself.

The cost matrices start as the shortest path on each robot's cost grid driven rest to rest
(``mission.planning.plan.travel_matrices``), which knows nothing of narrow-passage limits, corner
slow-downs or in-place turns. ``Legs`` makes them the robot's real time where it matters: every
leg an order uses is planned and timed exactly as the final route will be (search → smooth →
TOPP-RA's time, ``planner.timing.leg_seconds``; from the point's inspection heading to the next
point's, dwell included: a robot stops at every point, so legs are exactly pairwise), its matrix
entry set to that time, and every leg not yet timed scaled by the GUESS_QUANTILE-th percentile
of the ratios of timed to rest-to-rest driving this robot has shown so far. The median would be
unbiased over all legs, but the order picks the legs whose guess is too low and then finds
them longer (the winner's curse); a guess a little above the median keeps it from running to
legs never timed (measured over four seeds of the 200-point bench: makespan 2478 s on average
with the 65th percentile, 2495 s with the median, and fewer legs to time). Ordering again on
the learnt matrix until the order uses only timed legs (``mission.planning.plan.plan_site`` keeps the
best order tried, each costed on its timed legs) makes its estimate the timed patrol's. The
searched segments are kept, and the plan's segments come from them: the same computation, so
the plan is what it would be without.
"""

from __future__ import annotations

import numpy as np

from mission.site.nodes import start_node
from planner.errors import PlanningError
from planner.route import Segment, Waypoint, search_segment
from planner.timing import Stop, leg_seconds

LEG_ROUNDS = 4  # orders made on the learnt matrix before the last one is taken as it is (measured: BENCHMARKS.md)
GUESS_QUANTILE = 65  # percentile of the timed / rest-to-rest ratios a leg not timed yet is guessed at (see above)


class Legs:
    """The learnt travel times of one plan: ``matrices[k]`` is robot ``robots[k]``'s (node 0 its
    start, 1..n the points), starting from ``base``; ``segments`` the searched legs by
    (robot, from, to)."""

    def __init__(self, site, robots, points, base: list[np.ndarray], starts: dict | None = None):
        self.site, self.robots, self.points = site, list(robots), list(points)
        self.base = [np.asarray(T, dtype=float) for T in base]
        self.matrices = [T.copy() for T in self.base]
        self.timed = [np.eye(len(T), dtype=bool) for T in self.base]
        self.dwell = np.array([0.0] + [p.dwell for p in self.points])
        self.segments: dict[tuple, Segment] = {}
        self.starts = {r.id: ((starts or {}).get(r.id)) for r in self.robots}
        self.learnt = 0  # legs timed

    def _node(self, k: int, i: int, arriving: bool) -> tuple[str, tuple]:
        """(id, pose) of node i for robot k: 0 is its start when leaving, its home when arriving."""
        r = self.robots[k]
        if i > 0:
            p = self.points[i - 1]
            return p.id, tuple(p.pose)
        if not arriving and self.starts[r.id] is not None:
            st = self.starts[r.id]
            return st.node_id, tuple(st.pose)
        return start_node(r.id), tuple(r.start)

    def segment(self, robot, a_id: str, a_pose, b_id: str, b_pose) -> Segment:
        """The searched and smoothed segment between two poses of ``robot`` (kept)."""
        key = (robot.id, a_id, tuple(a_pose), b_id, tuple(b_pose))
        seg = self.segments.get(key)
        if seg is None:
            pg = self.site.planning[robot.id]
            pc = self.site.config.planner
            a = Waypoint(a_id, pg.world_to_cell(a_pose[0], a_pose[1]), (a_pose[0], a_pose[1]))
            b = Waypoint(b_id, pg.world_to_cell(b_pose[0], b_pose[1]), (b_pose[0], b_pose[1]))
            seg = self.segments[key] = search_segment(pg, self.site.map_for(robot.id), robot.radius, a, b, pc.algorithm, pc.weight_max)
        return seg

    def leg_s(self, k: int, i: int, j: int) -> float:
        """Robot k's real time from node i to node j: turns, driving, the dwell at j."""
        robot = self.robots[k]
        a_id, a_pose = self._node(k, i, arriving=False)
        b_id, b_pose = self._node(k, j, arriving=True)
        seg = self.segment(robot, a_id, a_pose, b_id, b_pose)
        try:
            return leg_seconds(seg.route, Stop(b_id, float(self.dwell[j]), b_pose[2]), self.site.limits(robot.id), start_yaw=a_pose[2])
        except PlanningError as e:
            raise PlanningError(f"robot {robot.id!r}, from {a_id!r} to {b_id!r}: {e}") from e

    def learn(self, orders, closed) -> int:
        """Time every leg the orders use that was not timed yet; returns how many were new."""
        new = 0
        for k, (order, back) in enumerate(zip(orders, closed)):
            nodes = [0, *(i + 1 for i in order.sequence)] + ([0] if back and order.sequence else [])
            for i, j in zip(nodes[:-1], nodes[1:]):
                if not self.timed[k][i, j] and np.isfinite(self.base[k][i, j]):
                    self.matrices[k][i, j] = self.leg_s(k, i, j)
                    self.timed[k][i, j] = True
                    new += 1
        self.learnt += new
        for k in range(len(self.robots)):
            self._guess(k)
        return new

    def _guess(self, k: int) -> None:
        """The legs of robot k not timed yet: rest-to-rest driving times the GUESS_QUANTILE-th
        percentile of the ratios of timed to rest-to-rest driving on its timed legs."""
        base, timed, T = self.base[k], self.timed[k], self.matrices[k]
        drive_base = base - self.dwell[None, :]
        known = timed & np.isfinite(base) & (drive_base > 1e-9)
        np.fill_diagonal(known, False)
        if not known.any():
            return
        ratio = float(np.percentile((T[known] - self.dwell[np.nonzero(known)[1]]) / drive_base[known], GUESS_QUANTILE))
        guess = ~timed & np.isfinite(base)
        T[guess] = (drive_base * ratio + self.dwell[None, :])[guess]

    def uses_only_timed(self, orders, closed) -> bool:
        for k, (order, back) in enumerate(zip(orders, closed)):
            nodes = [0, *(i + 1 for i in order.sequence)] + ([0] if back and order.sequence else [])
            if not all(self.timed[k][i, j] for i, j in zip(nodes[:-1], nodes[1:])):
                return False
        return True
