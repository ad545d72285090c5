"""Route updates of running missions, pure: part of the core (``ServiceCore.updates``), under the
same lock.

A route update (an operator's request, points handed over from a robot that is out, a refused
update planned again) starts at each chosen robot's next node, as its last state says
(``next_node``); ``begin`` says where each robot stitches and which points are planned, and
holds the bases of those robots where they are until the update is ``planned``. What an update
takes out of a mission (``withdrawn``) is owed no outcome; of the robot plans it brings, only
those ``worth_sending`` go out.
"""

from __future__ import annotations

from dataclasses import dataclass

from mission.errors import PlanningError, RequestError
from mission.planning.plan import Plan, Start
from mission.service.decisions import Update
from mission.vda.orders import order_nodes
from mission.vda.reports import points_left, refused_updates


class NotYet(PlanningError):
    """No robot can take an update now, but some may soon: they are in the mission and have not
    reported on its order yet (just dispatched)."""


@dataclass
class RouteUpdates:
    """The route updates of the core's running missions (see the module docstring)."""

    core: object  # the ServiceCore

    def begin(self, mission: str, points, robots, again=(), alone: bool = False) -> Update:
        """Where a route update of ``mission`` starts: each chosen robot that reports on the
        mission stitches at its next node; ``points`` ('all': every one not yet passed) less
        those passed or stitched at (but ``again``: passed, to visit again). With a precedence
        the mission's other robots still driving are planned again with them (``_fixed``),
        unless ``alone`` (the update yields to them: ``passage.yield_gates``). RequestError /
        PlanningError when it cannot be done."""
        core = self.core
        old = core.plans.get(mission)
        if old is None:
            raise RequestError(f"mission request: unknown mission_id {mission!r}: no such mission is running (one that ended takes no update)")
        mission_robots = [rp.robot.id for rp in old.robots]
        chosen = mission_robots if robots == "all" else robots
        wanted = core.outstanding(mission_robots) if points == "all" else list(points)
        retrying = core.findings.retrying(mission)  # (points to read again: passed, and planned again on purpose)
        if robots != "all":
            retrying = [p for p in retrying if any(core.findings.retry_by(mission, p) == rid for rid in robots)]
        wanted += [p for p in retrying if p not in wanted]
        reached = {n.id for rid in mission_robots for n in core.progress[rid].reached} - set(again) - set(retrying)
        starts = {}
        for rid in chosen:
            if rid not in mission_robots:
                raise RequestError(f"mission request: robot {rid!r} is not in mission {mission}")
            prog = core.progress[rid]
            if prog.cancel and robots != "all":
                raise RequestError(f"mission request: robot {rid!r} of mission {mission} is being cancelled: it takes no update")
            if core.passage.horizon(mission, rid) and prog.sent_at is not None and not (prog.lost or prog.finished):
                raise NotYet(f"mission {mission}: {rid} has not acknowledged its last order yet: its base may have moved")
            start = None if prog.lost or prog.finished or prog.cancel else self.next_node(mission, rid)
            if start is not None:  # (None: gone, done, or not yet reporting on this order: nothing to update)
                starts[rid] = start
        if not starts:
            waiting = any(not core.progress[rid].lost and not core.progress[rid].finished for rid in chosen)
            raise (NotYet if waiting else PlanningError)(f"mission {mission}: no robot of it can take an update now (done, cancelled, gone or silent)")
        fixed = {} if alone else self._fixed(mission, mission_robots, starts, set(points) if points != "all" else set())
        stitched = {s.node_id for s in starts.values()}  # ... and the base before it is driven as it is
        for rid in starts:  # (with a horizon: every node of its base; and the base is not extended while the update is planned)
            core.progress[rid].replanning = core.passage.horizon(mission, rid)
            ahead = core.progress[rid].last_state.nodeStates
            stitched |= {n.nodeId for n in ahead if n.released} if not all(n.released for n in ahead) else set()
        fixed = {r: tuple(p for p in ps if p not in reached and p not in stitched) for r, ps in fixed.items()}
        kept = {p for ps in fixed.values() for p in ps}
        return Update(starts, [p for p in wanted if p not in reached and p not in stitched and p not in kept], fixed)

    def _fixed(self, mission: str, mission_robots, starts: dict, asked: set) -> dict:
        """With a precedence, the mission's other robots still driving keep their order, but are
        planned again from where their bases end with the others, so that the precedence covers
        them all: each is added to ``starts``; returns robot -> the points it keeps."""
        core = self.core
        fixed = {}
        if core.passage.missions.get(mission) is None:
            return fixed
        for rid in mission_robots:
            prog = core.progress[rid]
            if rid in starts or prog.mission != mission or prog.lost or prog.finished or prog.cancel:
                continue
            if prog.sent_at is not None:
                raise NotYet(f"mission {mission}: {rid} has not acknowledged its last order yet: its base may have moved")
            start = self.next_node(mission, rid)
            if start is not None:
                starts[rid] = start
                fixed[rid] = [p for p in core.outstanding([rid]) if p not in asked]
        return fixed

    def planned(self, robots) -> None:
        """A route update for ``robots`` was planned (or could not be): their bases may be extended again."""
        for rid in robots:
            self.core.progress[rid].replanning = False

    def withdrawn(self, mission: str, points, robots) -> set:
        """The points an operator's route update of ``mission`` for ``points`` ('all' or ids) and
        ``robots`` ('all' or ids) takes out of it: those its robots had still to do that it no
        longer asks for (once it is sent, no outcome is due for them: ``Findings.withdraw``)."""
        core = self.core
        plan = core.plans.get(mission)
        if points == "all" or plan is None:
            return set()
        rids = [rp.robot.id for rp in plan.robots] if robots == "all" else [r for r in robots if r in core.progress]
        gone = set(core.outstanding(rids)) - set(points)
        if robots == "all":  # (and those asked that no robot's order holds: not served, or left by a robot that is out)
            gone |= {p for p in core.findings.requested.get(mission, {}) if p not in points and core.findings.outcome(mission, p) is None}
        return gone

    def next_node(self, mission: str, robot: str) -> Start | None:
        """The node a robot will reach next on ``mission`` (where an update stitches), as its
        last state says, or None when it has not reported a node to go to on this mission."""
        core = self.core
        prog = core.progress[robot]
        st = prog.last_state
        if st is None or prog.mission != mission or st.orderId != prog.order_id or not st.nodeStates:
            return None
        base = [n for n in st.nodeStates if n.released]  # with a horizon, an update starts where the base ends
        if not base and core.plans.get(mission) is not None:  # it stands at its base's end: there
            rp = next((rp for rp in core.plans[mission].robots if rp.robot.id == robot), None)
            at = next((n for n in order_nodes(rp) if n.seq == st.lastNodeSequenceId), None) if rp is not None else None
            if at is not None:
                return Start(at.id, at.seq, (at.x, at.y, _heading(rp, at)))
        nxt = base[-1] if base and len(base) < len(st.nodeStates) else st.nodeStates[0]
        pos = nxt.nodePosition
        return Start(nxt.nodeId, nxt.sequenceId, (pos.x, pos.y, pos.theta or 0.0))

    def worth_sending(self, plan: Plan) -> tuple:
        """The robot plans of an update worth sending: a robot with no point left before and
        none now keeps its order (an update would only repeat its way home), unless the update
        has a precedence (then every robot of it gets its gates; a yielding update's robot its
        own gates), or the robot refused its last update (the mission ends only once its state
        echoes one it took)."""
        if plan.fleet is not None and plan.fleet.passages or any(rp.gates for rp in plan.robots):
            return plan.robots
        progress = self.core.progress
        refused = {rid for rid, p in progress.items() if p.update_id in refused_updates(p)}  # (its state must echo an update it takes)
        return tuple(rp for rp in plan.robots if rp.order.sequence or points_left(progress[rp.robot.id]) or rp.robot.id in refused)


def _heading(rp, node) -> float:
    """The heading a robot plan has when it leaves ``node`` (an OrderNode)."""
    import numpy as np

    traj = (rp.drive or rp.timed).trajectory
    return float(traj.yaw[min(int(np.searchsorted(traj.t, node.depart_s - 1e-9)), len(traj.t) - 1)])
