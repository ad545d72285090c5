"""The values a plan is made of: a robot's ``Start`` and ``RobotPlan``, the ``Request``, what it
could not do (``Unserved``, ``Late``, ``TooLong``, ``Limits``), the time each stage took
(``Stages``) and the ``Plan`` itself, with its JSON (deterministic, bit for bit). Built by
``mission.planning.plan``."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, fields
from importlib import metadata

import numpy as np

from mission.site.loading import blocked
from mission.site.models import RobotConfig, Site
from mission.site.nodes import is_point
from mission.planning.ordering import Tour
from planner.route import Segment
from planner.timing import TimedRoute
from mission.traffic.planning import FleetReport, kind_of, waits_at

def software_version() -> str:
    try:
        return metadata.version("substation-patrol")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def starts_of(request: dict) -> dict:
    """The ``starts`` of a request as stored or recorded (``Request.to_dict``), as Start values."""
    return {rid: Start(v[0], int(v[1]), tuple(v[2])) for rid, v in request.get("starts", {}).items()}


@dataclass(frozen=True)
class Start:
    """Where a robot's plan begins: its start pose (node ``<robot>:start``, sequenceId 0), or for
    a route update the node it will stitch at."""

    node_id: str
    sequence_id: int
    pose: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class RobotPlan:
    """One robot's patrol: where it begins, the ordered stops (the return to start last, if
    any), segments and timing. length_m and duration_s cover the whole patrol, dwell and turns
    included."""

    robot: RobotConfig
    start: Start
    order: Tour
    stop_ids: tuple[str, ...]
    segments: tuple[Segment, ...]
    timed: TimedRoute
    drive: TimedRoute | None = None  # what the robot drives: ``timed`` without the waits for others (None: the same)
    vias: tuple = ()  # nodes the precedence adds (mission.traffic.routes.Via)
    gates: tuple = ()  # (node, ((robot, node, space), ...)): it leaves that node once each robot has reached its node

    @property
    def point_ids(self) -> tuple[str, ...]:
        """The inspection points it visits, in order (its stops less its way home and the vias
        it comes to rest at to let another robot pass)."""
        return tuple(s for s in self.stop_ids if is_point(s))

    @property
    def length_m(self) -> float:
        return self.timed.length_m

    @property
    def duration_s(self) -> float:
        return self.timed.duration_s


@dataclass(frozen=True)
class Request:
    """What a plan was asked for (it enters the mission id, and the record: a request is enough
    to plan the same mission again): the point and robot ids chosen, an optional ``label`` (the
    dispatch time: the same patrol dispatched twice gets two ids), ``elapsed_s`` into the
    mission (a route update) and the ``starts`` an update stitches at (robot id -> Start)."""

    points: tuple[str, ...]
    robots: tuple[str, ...]
    label: str | None = None
    elapsed_s: float = 0.0
    starts: tuple[tuple[str, Start], ...] = ()
    blockages: tuple[tuple[str, tuple], ...] = ()  # (id, polygon) of the paths found blocked, planned around
    fixed: tuple[tuple[str, tuple[str, ...]], ...] = ()  # robots that keep their order (a route update): (id, point ids)

    def to_dict(self) -> dict:
        out: dict = {"points": list(self.points), "robots": list(self.robots)}
        if self.label is not None:
            out["label"] = self.label
        if self.elapsed_s:
            out["elapsed_s"] = self.elapsed_s
        if self.starts:
            out["starts"] = {rid: [st.node_id, st.sequence_id, list(st.pose)] for rid, st in self.starts}
        if self.blockages:
            out["blockages"] = [[b, [list(v) for v in poly]] for b, poly in self.blockages]
        if self.fixed:
            out["fixed"] = {r: list(ps) for r, ps in self.fixed}
        return out


@dataclass(frozen=True)
class Unserved:
    """A point left out of the plan, and why."""

    id: str
    reason: str

    def to_dict(self) -> dict:
        return {"id": self.id, "reason": self.reason}


@dataclass(frozen=True)
class Late:
    """A point a robot reaches after its time window closes (on the final timing)."""

    robot: str
    id: str
    eta_s: float
    window_s: tuple[float, float]

    def to_dict(self) -> dict:
        return {"robot": self.robot, "id": self.id, "eta_s": self.eta_s, "window_s": list(self.window_s)}


@dataclass(frozen=True)
class TooLong:
    """A robot whose mission takes longer than its max_mission_s (on the final timing)."""

    robot: str
    duration_s: float
    max_mission_s: float

    def to_dict(self) -> dict:
        return {"robot": self.robot, "duration_s": self.duration_s, "max_mission_s": self.max_mission_s}


@dataclass(frozen=True)
class Limits:
    """What the plan could not do: points not served, windows missed, missions too long; how
    often the points were ordered again because the timing missed a window or a max_mission_s,
    and the factors by which the order's travel times were then scaled (robot id -> factor)."""

    unserved: tuple[Unserved, ...] = ()
    late: tuple[Late, ...] = ()
    over_max_mission: tuple[TooLong, ...] = ()
    calibration: tuple[tuple[str, float], ...] = ()
    reorders: int = 0
    ignored_blockages: tuple[tuple[str, str], ...] = ()  # (id, why): blockages no plan can keep out of (not on the map, ...)

    @property
    def missed(self) -> int:
        """How many points or limits are not met."""
        return len(self.unserved) + len(self.late) + len(self.over_max_mission)

    def to_dict(self) -> dict:
        out: dict = {"unserved": [u.to_dict() for u in self.unserved], "late": [x.to_dict() for x in self.late],
                     "over_max_mission": [x.to_dict() for x in self.over_max_mission]}
        if self.calibration:
            out["calibration"] = dict(self.calibration)
        if self.reorders:
            out["reorders"] = self.reorders
        if self.ignored_blockages:
            out["ignored_blockages"] = [{"id": b, "why": w} for b, w in self.ignored_blockages]
        return out


@dataclass(frozen=True)
class Stages:
    """Seconds per pipeline stage (not part of the plan's identity)."""

    select_s: float = 0.0
    cost_matrix_s: float = 0.0
    order_s: float = 0.0
    segments_s: float = 0.0
    reference_s: float = 0.0  # keeping robots apart by waiting: the reference schedule (mission.traffic.conflicts)
    precedence_s: float = 0.0  # ... and the precedence built from it, with its schedule and rests (mission.traffic)

    def items(self):
        return ((f.name, getattr(self, f.name)) for f in fields(self))


@dataclass(frozen=True, eq=False)
class Plan:
    """A mission: its id, inputs (site, digests, software version, request) and robot plans."""

    mission_id: str
    site: Site
    version: str
    request: Request
    robots: tuple[RobotPlan, ...]
    stages_s: Stages = Stages()
    fleet: FleetReport | None = None  # (one robot: nothing to keep apart)
    limits: Limits = Limits()
    costs: tuple[np.ndarray, ...] = field(default=(), repr=False)  # the order's final travel times per robot (``mission.planning.legs``); not part of the plan

    def to_dict(self) -> dict:
        """The plan as JSON-ready data. Field names ``mission_id``, ``robots``, ``robot``,
        ``stops`` (``id``, ``eta_s``, ``depart_s``), ``length_m``, ``duration_s`` and
        ``trajectory`` (``t``, ``x``, ``y``, ``yaw``, ``v``, ``a``) are fixed."""
        return {**self._head(), "robots": [_robot_dict(rp, self.fleet) for rp in self.robots]}

    def _head(self) -> dict:
        """Everything of ``to_dict`` but the robots (which come last)."""
        return {
            "mission_id": self.mission_id,
            "site": self.site.config.site,
            "version": self.version,
            "inputs": {"site_file": self.site.path.name, "site_sha256": self.site.digest, "map_sha256": self.site.grid.digest},
            "request": self.request.to_dict(),
            "fleet": self.fleet.to_dict() if self.fleet is not None else {},
            "limits": self.limits.to_dict(),
        }

    def to_json(self, known: dict | None = None) -> str:
        """``to_dict`` as compact JSON. ``known``: id of a robot plan -> (the robot plan, the
        fleet report, its JSON), kept by a caller that writes a mission's plan again and again
        (its record, after each route update): a robot plan seen before with the same fleet
        report is not encoded again (most of the time goes into its trajectory's floats), and
        ``known`` is left holding this plan's robots only. The same text either way."""
        head = json.dumps(self._head(), separators=(",", ":"))
        made = {}
        for rp in self.robots:
            seen = (known or {}).get(id(rp))
            if seen is None or seen[0] is not rp or seen[1] is not self.fleet:
                seen = (rp, self.fleet, json.dumps(_robot_dict(rp, self.fleet), separators=(",", ":")))
            made[id(rp)] = seen
        if known is not None:
            known.clear()
            known.update(made)
        return f'{head[:-1]},"robots":[{",".join(made[id(rp)][2] for rp in self.robots)}]}}'


def _robot_dict(rp: RobotPlan, plan_fleet) -> dict:
    from mission.vda.orders import order_nodes

    traj = rp.timed.trajectory
    seqs = {n.stop: n.seq for n in order_nodes(rp) if n.stop is not None}
    holds = waits_at(plan_fleet, rp.robot.id)
    return {
        "robot": rp.robot.id,
        "stops": [
            {"id": st.id, "kind": kind_of(st.id, holds), "seq": seqs[k], "eta_s": st.eta_s, "depart_s": st.depart_s, "dwell_s": st.dwell_s,
             "turn_s": st.turn_s, "wait_s": st.wait_s, "x": st.x, "y": st.y,
             **({"hold": holds[st.id].hold_dict()} if st.id in holds else {})}
            for k, st in enumerate(rp.timed.stops)
        ],
        "length_m": rp.length_m,
        "duration_s": rp.duration_s,
        "order": {"method": rp.order.method, "estimated_s": rp.order.cost_s},
        "segments": [
            {
                "from": seg.start_id,
                "to": seg.goal_id,
                "grid_length_m": seg.path.length_m,
                "length_m": seg.route.length_m,
                "expanded": seg.path.expanded,
                "turns_before": seg.route.turns_before,
                "turns_after": seg.route.turns_after,
                "rounded": seg.route.rounded,
                "kept": seg.route.kept,
                "waypoints": np.round(seg.route.waypoints, 4).tolist(),
            }
            for seg in rp.segments
        ],
        "trajectory": {k: getattr(traj, k).tolist() for k in ("t", "x", "y", "yaw", "v", "a", "s")},
        "vias": [v.to_dict() for v in rp.vias],
        "gates": [{"node": k, "after": [{"robot": r, "node": m, "space": sp} for r, m, sp in needs]} for k, needs in rp.gates],
    }
