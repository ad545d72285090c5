"""What Foxglove draws of a site and its missions, as SDK messages: pure builders shared by the
record (``mission.audit.log``) and the live view (``mission.views.live``).

- ``routes_scene``: each robot's route as a line strip, its stops as numbered spheres labelled
  with the stop id and its ETA (seconds after the dispatch, or a local clock time when the
  dispatch time and the site's zone are given);
- ``zones_scene``: keep-out zones (red), speed zones (amber) and blockages (magenta) as closed
  outlines with a label; it replaces the whole previous set (a blockage cleared disappears);
- ``base_scene``: what an order releases (its base) and what it does not yet (its horizon);
- ``hold_scene``: a robot held by the precedence: a red ring where it waits, a line to each
  space it waits to be left, and whom it waits for;
- ``finding_scene``: a point's latest grade (``mission.results``): a sphere on the point,
  green ok, amber warn, red alarm, grey not read, labelled with the value and the rule;
- ``robot_pose``: a reported position as ``PoseInFrame`` and the ``map -> <robot>`` transform.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone

from foxglove import messages as fm

from mission.site.nodes import is_via_node
from transport import foxglove as fx

COLOURS = [(0.12, 0.47, 0.71), (0.17, 0.63, 0.17), (0.58, 0.40, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76)]
KEEPOUT, SPEED, BLOCKAGE = (0.84, 0.15, 0.16), (1.0, 0.62, 0.11), (0.85, 0.0, 0.85)
MAX_LINE_POINTS = 2000  # a route's line strip is thinned to about this many points


def robot_colour(index: int) -> tuple[float, float, float]:
    return COLOURS[index % len(COLOURS)]


def eta_text(eta_s: float, dispatched_s: float | None = None, zone=None) -> str:
    """``+123 s`` after the dispatch, or the local clock time ``14:05:12`` when the dispatch time
    (Unix seconds) and the zone are known."""
    if dispatched_s is None or zone is None:
        return f"+{eta_s:.0f} s"
    return datetime.fromtimestamp(dispatched_s + eta_s, tz=timezone.utc).astimezone(zone).strftime("%H:%M:%S")


def route_entity(rp, index: int, ns: int, dispatched_s: float | None = None, zone=None) -> fm.SceneEntity:
    """One robot's route: the line, a sphere per stop, a label ``<n> <id> ETA <when>``."""
    r, g, b = robot_colour(index)
    traj = rp.timed.trajectory
    step = max(1, len(traj.x) // MAX_LINE_POINTS)
    line = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=fx.pose(0, 0), thickness=0.15, scale_invariant=False,
                            points=[fx.point(x, y, 0.05) for x, y in zip(traj.x[::step].tolist(), traj.y[::step].tolist())],
                            color=fx.colour(r, g, b))
    spheres, texts = [], []
    for i, st in enumerate((st for st in rp.timed.stops if not is_via_node(st.id)), start=1):
        spheres.append(fm.SpherePrimitive(pose=fx.pose(st.x, st.y, 0.3), size=fx.vector(0.6, 0.6, 0.6), color=fx.colour(r, g, b, 0.9)))
        texts.append(fm.TextPrimitive(pose=fx.pose(st.x, st.y, 0.9), billboard=True, font_size=12.0, scale_invariant=True,
                                      color=fx.colour(1, 1, 1), text=f"{i} {st.id} ETA {eta_text(st.eta_s, dispatched_s, zone)}"))
    return fm.SceneEntity(timestamp=fx.stamp(ns), frame_id="map", id=f"route/{rp.robot.id}", lines=[line], spheres=spheres, texts=texts)


def routes_scene(plan, ns: int, dispatched_s: float | None = None, zone=None) -> fm.SceneUpdate:
    """Every robot of ``plan``: its route entity (which replaces the robot's previous one)."""
    index = {r.id: k for k, r in enumerate(plan.site.config.robots)}
    return fm.SceneUpdate(entities=[route_entity(rp, index.get(rp.robot.id, k), ns, dispatched_s, zone)
                                    for k, rp in enumerate(plan.robots)])


def routes_gone(robots, ns: int) -> fm.SceneUpdate:
    """Remove the routes of ``robots`` (their mission ended)."""
    return fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(timestamp=fx.stamp(ns), type=fm.SceneEntityDeletionType.MatchingId,
                                                            id=f"route/{r}") for r in robots])


def _outline(ident: str, polygon, rgb, label: str, ns: int) -> fm.SceneEntity:
    pts = [fx.point(x, y, 0.02) for x, y in (*polygon, polygon[0])]
    cx, cy = sum(p[0] for p in polygon) / len(polygon), sum(p[1] for p in polygon) / len(polygon)
    return fm.SceneEntity(timestamp=fx.stamp(ns), frame_id="map", id=ident,
                          lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=fx.pose(0, 0), thickness=0.1,
                                                  points=pts, color=fx.colour(*rgb))],
                          texts=[fm.TextPrimitive(pose=fx.pose(cx, cy, 0.5), billboard=True, font_size=12.0, scale_invariant=True,
                                                  color=fx.colour(*rgb), text=label)])


def zones_scene(zones, blockages, ns: int) -> fm.SceneUpdate:
    """The site's zones and the active blockages ((id, polygon) pairs), replacing all before."""
    entities = []
    for z in zones:
        if z.kind == "keepout":
            entities.append(_outline(f"zone/{z.id}", z.polygon, KEEPOUT, f"{z.id}: keep out", ns))
        else:
            entities.append(_outline(f"zone/{z.id}", z.polygon, SPEED, f"{z.id}: {z.max_speed:g} m/s", ns))
    for ident, polygon in blockages:
        entities.append(_outline(f"blockage/{ident}", polygon, BLOCKAGE, f"{ident}: blocked", ns))
    return fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(timestamp=fx.stamp(ns), type=fm.SceneEntityDeletionType.All, id="")],
                          entities=entities)


def base_scene(order, ns: int) -> fm.SceneUpdate:
    """What an order releases: its base (the released nodes, a thick white line through them)
    and its horizon (the rest, thin grey), as entity ``base/<robot>``."""
    pts = [(n.nodePosition.x, n.nodePosition.y, n.released) for n in order.nodes if n.nodePosition is not None]
    n_base = sum(1 for _x, _y, r in pts if r)  # (the base is the order's beginning)
    base = [fx.point(x, y, 0.1) for x, y, _r in pts[:n_base]]
    horizon = [fx.point(x, y, 0.1) for x, y, _r in pts[max(n_base - 1, 0):]] if n_base < len(pts) else []
    lines = []
    if len(base) >= 2:
        lines.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=fx.pose(0, 0), thickness=0.35, points=base,
                                      color=fx.colour(1, 1, 1, 0.9)))
    if len(horizon) >= 2:
        lines.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=fx.pose(0, 0), thickness=0.08, points=horizon,
                                      color=fx.colour(0.6, 0.6, 0.6, 0.8)))
    return fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=fx.stamp(ns), frame_id="map", id=f"base/{order.serialNumber}", lines=lines)])


HELD = (0.9, 0.1, 0.1)


def hold_scene(robot: str, at, spaces, text: str, ns: int) -> fm.SceneUpdate:
    """Robot ``robot`` held at ``at`` (x, y) until the spaces ``spaces`` ((id, x, y), ...) are
    left: entity ``hold/<robot>``."""
    x, y = at
    ring = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, pose=fx.pose(0, 0), thickness=0.12,
                            points=[fx.point(x + 0.9 * math.cos(a), y + 0.9 * math.sin(a), 0.15) for a in [k * math.pi / 12 for k in range(24)]],
                            color=fx.colour(*HELD))
    links = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=fx.pose(0, 0), thickness=0.06,
                              points=[fx.point(x, y, 0.15), fx.point(sx, sy, 0.15)], color=fx.colour(*HELD, 0.7)) for _id, sx, sy in spaces]
    marks = [fm.SpherePrimitive(pose=fx.pose(sx, sy, 0.2), size=fx.vector(0.5, 0.5, 0.5), color=fx.colour(*HELD, 0.6)) for _id, sx, sy in spaces]
    label = fm.TextPrimitive(pose=fx.pose(x, y, 1.4), billboard=True, font_size=13.0, scale_invariant=True, color=fx.colour(*HELD),
                             text=f"{robot} holds {text}")
    return fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=fx.stamp(ns), frame_id="map", id=f"hold/{robot}", lines=[ring, *links],
                                                   spheres=marks, texts=[label])])


def hold_gone(robot: str, ns: int) -> fm.SceneUpdate:
    return fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(timestamp=fx.stamp(ns), type=fm.SceneEntityDeletionType.MatchingId,
                                                            id=f"hold/{robot}")])


FINDING = {"ok": (0.2, 0.7, 0.3), "warn": (1.0, 0.7, 0.0), "alarm": (0.9, 0.1, 0.1), "not-read": (0.55, 0.55, 0.55)}


def finding_scene(point: str, at, status: str, text: str, ns: int) -> fm.SceneUpdate:
    """Point ``point`` at ``at`` (x, y) graded ``status``: entity ``finding/<point>``."""
    x, y = at
    rgb = FINDING.get(status, FINDING["not-read"])
    ball = fm.SpherePrimitive(pose=fx.pose(x, y, 0.6), size=fx.vector(0.7, 0.7, 0.7), color=fx.colour(*rgb, 0.9))
    label = fm.TextPrimitive(pose=fx.pose(x, y, 1.3), billboard=True, font_size=12.0, scale_invariant=True, color=fx.colour(*rgb),
                             text=f"{point} {status.upper()}: {text}"[:160])
    return fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=fx.stamp(ns), frame_id="map", id=f"finding/{point}", spheres=[ball], texts=[label])])


def robot_pose(robot: str, x: float, y: float, theta: float, ns: int) -> tuple[fm.PoseInFrame, fm.FrameTransform]:
    """A robot's reported pose: in the map frame, and as the transform map -> robot."""
    return fx.pose_in_frame(x, y, theta, ns), fx.frame("map", robot, ns, x, y, theta)
