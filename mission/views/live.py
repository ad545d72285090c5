"""The site as Foxglove sees it live: what the mission service does, on a ``LiveServer``.

``LiveView`` takes the same calls as a mission's record (``plan_written``, ``sent``,
``received``, ``event``, ``refused``) from the service's recorder, for every mission, and also
``ended`` (a mission's routes go) and ``blockages`` (the set changed). Topics:

- ``/map`` (foxglove.Grid), ``/zones`` (zones and blockages) and ``/routes`` (each robot's route
  and stops, labelled with their ETA in the site's local time): latched, so a client that joins
  late sees them at once;
- ``/base`` (latched too): what each robot's latest order releases (its base) and not yet (its horizon);
- ``/holds`` (latched too): each robot the precedence holds, where, and the spaces it waits for;
- ``/findings`` (latched too): each point read, coloured by its grade (``mission.results``);
- ``/tf`` (``world -> map`` and ``map -> <robot>``), ``/robots/<id>/pose`` (foxglove.PoseInFrame);
- ``/robots/<id>/progress`` (JSON: mission, stops done of all, the next stop, the delay against
  the plan at the last stop reached, in the robot's time, whether it stands paused), on each stop
  and every second;
- the VDA 5050 orders and states on their Zenoh keys (JSON, our models' schemas); a state when
  its order, last node, driving, pause or errors change, else twice a second (poses go at the
  robot's rate);
- ``/log`` (foxglove.Log): the service's log lines (``LogToLive``); a client that subscribes
  later gets the last ``LOG_KEPT`` first.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from functools import cache

from mission.audit import scene
from mission.audit.check import time_factor
from mission.site.models import Site
from mission.site.nodes import order_of
from transport import foxglove as fx
from transport.foxglove import JSON, PROTOBUF
from transport.live import LiveServer, parse_address, tls_files
from transport.messages import Order, State, Visualization
from transport.secure import SERVICE_CN

PROGRESS_SCHEMA = {"type": "object", "title": "patrol.Progress",
                   "properties": {"robot": {"type": "string"}, "mission_id": {"type": "string"}, "stops_done": {"type": "integer"},
                                  "stops": {"type": "integer"}, "next_stop": {"type": "string"}, "delay_s": {"type": "number"},
                                  "paused": {"type": "boolean"}}}


PROGRESS_EVERY_S = 1.0  # a robot's progress is published when it changes, and at least this often
LOG_KEPT = 200  # the service's last log lines, sent to a client that subscribes later
STATE_EVERY_S = 0.5  # ... its VDA 5050 state likewise (order, last node, driving, paused, errors)


@cache
def _schema(model) -> dict:
    return model.model_json_schema()


_STATE = fx.json_schema("patrol.State", _schema(State))
_POSE, _FRAME = fx.schema_of(scene.fm.PoseInFrame), fx.schema_of(scene.fm.FrameTransform)


@dataclass
class _Robot:
    mission_id: str
    plan: object  # RobotPlan
    since_s: float  # when this plan was sent (wall time)
    done: int = 0
    delay_s: float = 0.0
    shown: int = -1  # stops done when the progress was last published ...
    shown_at: float = 0.0  # ... and when


class LiveView:
    """See the module docstring. ``clock`` gives wall time in seconds."""

    def __init__(self, site: Site, server: LiveServer, clock=time.time):
        self.site, self.server, self.clock = site, server, clock
        self.robots: dict[str, _Robot] = {}
        self._states: dict[str, tuple[int, tuple]] = {}  # robot -> (when, gist) of the last state shown
        self._handler = LogToLive(server)
        ns = self._ns()
        server.latch("/tf", "world", fx.frame("world", "map", ns), ns)
        server.latch("/map", "map", fx.grid(site.grid.occ, site.grid.resolution, site.grid.origin, ns), ns)
        self.blockages(())

    def _ns(self) -> int:
        return int(self.clock() * 1e9)

    def blockages(self, active) -> None:
        """The zones and the active blockages ((id, polygon) pairs), replacing what was shown."""
        ns = self._ns()
        self.server.latch("/zones", "zones", scene.zones_scene(self.site.config.zones, active, ns), ns)

    def plan_written(self, plan) -> None:
        """A dispatch or route update: the routes of the robots it sends (others keep theirs)."""
        ns, now = self._ns(), self.clock()
        index = {r.id: k for k, r in enumerate(self.site.config.robots)}
        for rp in plan.robots:
            rid = rp.robot.id
            known = self.robots.get(rid)
            if known is not None and known.mission_id == plan.mission_id and known.plan is rp:
                continue  # a merged plan: this robot's part did not change
            self.robots[rid] = _Robot(plan.mission_id, rp, now)
            entity = scene.route_entity(rp, index.get(rid, 0), ns, now, self.site.zone)
            self.server.latch("/routes", rid, scene.fm.SceneUpdate(entities=[entity]), ns)

    def shifted(self, robot: str, delay_s: float) -> None:
        """The robot stood paused ``delay_s``: its route's ETAs again, that much later."""
        known = self.robots.get(robot)
        if known is None:
            return
        known.since_s += delay_s
        ns = self._ns()
        index = {r.id: k for k, r in enumerate(self.site.config.robots)}
        entity = scene.route_entity(known.plan, index.get(robot, 0), ns, known.since_s, self.site.zone)
        self.server.latch("/routes", robot, scene.fm.SceneUpdate(entities=[entity]), ns)

    def sent(self, key: str, msg) -> None:
        if isinstance(msg, Order):
            self.server.publish_json(key, msg.model_dump_json(exclude_none=True).encode("utf-8"), "patrol.Order", _schema(Order))
            ns = self._ns()
            self.server.latch("/base", msg.serialNumber, scene.base_scene(msg, ns), ns)

    def received(self, key: str, msg, data: bytes | None = None) -> None:
        """A state taken (``data``: its bytes as received): the state, the pose, the progress;
        a visualization taken (the robot's position between its states): the pose."""
        if isinstance(msg, Visualization):
            self._pose(msg.serialNumber, msg.agvPosition, self._ns())
            return
        if not isinstance(msg, State):
            return
        ns, server, rid = self._ns(), self.server, msg.serialNumber
        gist = (msg.orderId, msg.orderUpdateId, msg.lastNodeSequenceId, msg.driving, msg.paused, len(msg.errors or ()))
        last = self._states.get(rid)
        if (last is None or last[1] != gist or ns - last[0] >= STATE_EVERY_S * 1e9) and server.watched(key, _STATE, JSON):
            data = data if data is not None else msg.model_dump_json(exclude_none=True).encode("utf-8")
            server.send(key, data, _STATE, JSON, ns)
            self._states[rid] = (ns, gist)
        self._pose(rid, msg.agvPosition, ns)
        robot = self.robots.get(rid)
        if robot is not None and msg.orderId == order_of(robot.mission_id, rid):
            self._progress(rid, robot, msg, ns)

    def _pose(self, rid: str, p, ns: int) -> None:
        """The robot's pose and its frame, at ``p`` (an AgvPosition; None: nothing)."""
        if p is None:
            return
        pose_topic = f"/robots/{rid}/pose"
        if self.server.watched(pose_topic, _POSE, PROTOBUF) or self.server.watched("/tf", _FRAME, PROTOBUF):
            in_map, transform = scene.robot_pose(rid, p.x, p.y, p.theta, ns)
            self.server.publish(pose_topic, in_map, ns)
            self.server.publish("/tf", transform, ns)

    def _progress(self, rid: str, robot: _Robot, msg: State, ns: int) -> None:
        stops, seqs = _stops(robot.plan)
        done = sum(1 for seq in seqs if seq <= msg.lastNodeSequenceId)
        if done > robot.done:
            factor = time_factor({"information": [i.model_dump() for i in msg.information or ()]}, 1.0)
            robot.delay_s = round((self.clock() - robot.since_s) * factor - stops[done - 1].eta_s, 1)
            robot.done = done
        now = self.clock()
        if done == robot.shown and now - robot.shown_at < PROGRESS_EVERY_S:
            return
        robot.shown, robot.shown_at = done, now
        doc = {"robot": rid, "mission_id": robot.mission_id, "stops_done": done, "stops": len(stops),
               "next_stop": stops[done].id if done < len(stops) else "", "delay_s": robot.delay_s, "paused": bool(msg.paused)}
        self.server.publish_json(f"/robots/{rid}/progress", json.dumps(doc).encode("utf-8"), "patrol.Progress", PROGRESS_SCHEMA, ns)

    def hold(self, robot: str, at, spaces, text: str) -> None:
        """``robot`` stands held by the precedence at ``at``, for ``spaces`` ((id, x, y), ...)."""
        ns = self._ns()
        self.server.latch("/holds", robot, scene.hold_scene(robot, at, spaces, text, ns), ns)

    def unhold(self, robot: str) -> None:
        """``robot``'s hold is over."""
        self.server.latch("/holds", robot, None)
        self.server.publish("/holds", scene.hold_gone(robot, self._ns()))

    def reading(self, robot: str, reading, grade, final: bool, at) -> None:
        """A point read (at ``at``, x y): shown coloured by its grade."""
        ns = self._ns()
        self.server.latch("/findings", reading.point, scene.finding_scene(reading.point, at, grade.status, grade.text, ns), ns)

    def event(self, kind: str, robot: str = "", text: str = "") -> None:
        """(Events reach the view as the service's log lines.)"""

    def refused(self, key: str, payload: bytes, reason: str) -> None:
        """(Refusals reach the view as the service's log lines.)"""

    def ended(self, mission_id: str) -> None:
        """The mission is over: its routes go from the view."""
        gone = [rid for rid, r in self.robots.items() if r.mission_id == mission_id]
        for rid in gone:
            del self.robots[rid]
            self.server.latch("/routes", rid, None)
        if gone:
            self.server.publish("/routes", scene.routes_gone(gone, self._ns()))

    def close(self) -> None:
        logging.getLogger("patrol").removeHandler(self._handler)
        self.server.close()


def _stops(rp) -> tuple[list, list[int]]:
    """A robot plan's stops (not the vias where it may wait for another) and their sequenceIds, in order."""
    from mission.site.nodes import is_via_node
    from mission.vda.orders import order_nodes

    nodes = [n for n in order_nodes(rp) if n.stop is not None and n.stop >= 0 and not is_via_node(n.id)]
    return [rp.timed.stops[n.stop] for n in nodes], [n.seq for n in nodes]


def open_live_view(site: Site, address: str, certs_dir=None, clock=time.time) -> LiveView:
    """``patrol ... --foxglove [HOST:]PORT [--foxglove-tls CERTS]``: the live server (TLS with
    ``mission-service.pem`` / ``.key`` from ``certs_dir`` when given), the view of ``site`` on
    it, and the ``patrol`` loggers' lines on ``/log``."""
    host, port = parse_address(address)
    tls = tls_files(certs_dir, SERVICE_CN) if certs_dir is not None else None
    view = LiveView(site, LiveServer(host, port, name=f"substation-patrol {site.config.site}", tls=tls), clock)
    logging.getLogger("patrol").addHandler(view._handler)
    return view


class LogToLive(logging.Handler):
    """The service's log lines as foxglove.Log on ``/log``."""

    def __init__(self, server: LiveServer):
        super().__init__(logging.INFO)
        self.server = server

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.server.recent("/log", fx.log_line(record.levelname, record.name, record.getMessage(), int(record.created * 1e9)), LOG_KEPT)
        except Exception:  # a closed server must not break logging
            pass
