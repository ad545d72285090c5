"""What a mission's MCAP record holds, written by the service as the mission runs.

Inputs: the site YAML and the map files as attachments; mission id, site, request, digests and
software version as metadata ``inputs``. Messages: the plan (``patrol/plan``), every order and
trajectory sent and every connection received, the states and position reports received as
``mission.audit.sampling`` keeps them (every state that changed something, every position off
the plan, and a pose per robot every few seconds of its time; the rule and the counts are the
metadata ``sampling``), all on their Zenoh keys with schemas from our models, service events (``patrol/events``), and for Foxglove the map (``/map``,
foxglove.Grid), the routes with stop markers (``/routes``, foxglove.SceneUpdate), each robot's
reported pose (``/robots/<id>/pose``, foxglove.PoseInFrame, and ``map -> <id>`` on ``/tf``),
the map frame (``/tf``), the zones and blockages (``/zones``, foxglove.SceneUpdate), and each
order's base and horizon (``/base``, foxglove.SceneUpdate), and each reading with its grade
(``patrol/readings``; ``/findings``, foxglove.SceneUpdate: the point coloured by its grade). Foxglove's
messages are protobuf with the official schemas (``mission.audit.scene`` builds them).
Files go to ``<records>/<YYYY-MM-DD>/<mission_id>.mcap`` (UTC date of the dispatch).
"""

from __future__ import annotations

import hashlib
import json
import time
from datetime import datetime, timezone
from pathlib import Path

from pydantic import BaseModel

from mission.audit import scene
from mission.audit.sampling import OFF_ROUTE_M, POSE_PERIOD_S, RULE, Sampler, model_signature
from mission.site.models import Site
from mission.planning.plan import Plan
from transport import foxglove as fx
from transport.keys import parse_robot_key
from transport.messages import TIME_FACTOR_INFO, Connection, Order, State, TrajectoryMessage
from transport.record import Recorder

PLAN_TOPIC = "patrol/plan"
EVENTS_TOPIC = "patrol/events"
PLAN_SCHEMA = {"type": "object", "title": "patrol.Plan", "required": ["mission_id", "robots"]}
READINGS_TOPIC = "patrol/readings"
READINGS_SCHEMA = {"type": "object", "title": "patrol.Reading", "required": ["point", "robot", "attempt", "grade", "final"]}
REFUSED_TOPIC = "patrol/refused"
REFUSED_SCHEMA = {"type": "object", "title": "patrol.Refused", "required": ["key", "reason", "bytes", "payload"]}
REFUSED_KEEP = 4096  # bytes of a refused payload kept in the record
SAMPLING_KEY = "sampling"  # metadata: the rule the states were kept by, and per robot how many were


class Event(BaseModel):
    """A service event: dispatch, update, robot online / lost, finished."""

    kind: str
    robot: str = ""
    text: str = ""


def record_path(records_dir, mission_id: str, ns: int, part: int = 1) -> Path:
    """``DIR/YYYY-MM-DD/<mission>.mcap``; after a restart the mission goes on in
    ``<mission>.part<N>.mcap``."""
    day = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%d")
    return Path(records_dir) / day / (f"{mission_id}.mcap" if part == 1 else f"{mission_id}.part{part}.mcap")


def input_files(site: Site) -> dict[str, bytes]:
    """The site file and the map files it names, under their paths relative to the site folder
    (so an audit can lay them out again exactly as they were)."""
    files = {site.path.name: site.text.encode("utf-8")}
    rel_map = Path(site.config.map)
    map_path = site.path.parent / rel_map
    files[rel_map.as_posix()] = map_path.read_bytes()
    if map_path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        image = yaml.safe_load(map_path.read_text(encoding="utf-8")).get("image", "")
        if image and (map_path.parent / image).is_file():
            files[(rel_map.parent / image).as_posix()] = (map_path.parent / image).read_bytes()
    return files


def reading_doc(robot: str, reading, grade, final: bool) -> dict:
    """A reading as the record keeps it on ``patrol/readings`` (what ``mission.results.audit`` checks)."""
    return {"point": reading.point, "robot": robot, "attempt": reading.attempt, "action": reading.action, "at": reading.at,
            "value": reading.value, "unit": reading.unit, "reason": reading.reason, "final": final, "grade": grade.to_dict()}


class MissionLog:
    """The record of one mission."""

    def __init__(self, records_dir, plan: Plan, clock=time.time_ns, part: int = 1, previous: Path | None = None,
                 on_failure=None, signing_key=None, path: Path | None = None):
        """``plan``: the mission's first plan (its inputs are recorded). A part after the first
        names the ``previous`` part file and its SHA-256 in metadata ``continues``. When writing
        fails (a full disk), ``on_failure(reason)`` is called once and recording stops; the
        mission goes on without it."""
        self.plan = plan
        self.failed = ""
        self.on_failure = on_failure or (lambda _why: None)
        self.signing_key = signing_key
        self.recorder = Recorder(path or record_path(records_dir, plan.mission_id, clock(), part), clock=clock)
        self.sampler = Sampler()
        self.encoded: dict = {}  # the robot plans of the last plan written, with their JSON (``Plan.to_json``)
        site = plan.site
        r = self.recorder
        for name, data in input_files(site).items():
            r.attach(name, data)
        r.metadata("inputs", {
            "mission_id": plan.mission_id,
            "site": site.config.site,
            "site_file": site.path.name,
            "site_sha256": site.digest,
            "map_sha256": site.grid.digest,
            "version": plan.version,
            "request": json.dumps(plan.request.to_dict(), sort_keys=True),
        })
        if part > 1:
            prev = {"part": str(part), "previous": previous.name if previous else ""}
            if previous is not None:
                prev["previous_sha256"] = hashlib.sha256(previous.read_bytes()).hexdigest()
            r.metadata("continues", prev)
        ns = clock()
        r.write_message("/tf", fx.frame("world", "map", ns))
        r.write_message("/map", fx.grid(site.grid.occ, site.grid.resolution, site.grid.origin, ns))
        r.write_message("/zones", scene.zones_scene(site.config.zones, plan.request.blockages, ns))
        r.flush()
        self.plan_written(plan)

    def _guarded(self, write) -> None:
        """Run one write; the first failure (a full disk, a vanished folder) stops recording and
        is reported once: tracking must go on without the record."""
        if self.failed:
            return
        try:
            write()
        except Exception as exc:  # OSError, zstd's and mcap's own errors
            self.failed = f"{type(exc).__name__}: {exc}"
            self.on_failure(self.failed)

    def plan_written(self, plan: Plan) -> None:
        for rp in plan.robots:
            self.sampler.planned(rp.robot.id, {"x": rp.timed.trajectory.x, "y": rp.timed.trajectory.y})

        def write():
            ns = self.recorder.clock()
            self.recorder.write(PLAN_TOPIC, plan.to_json(self.encoded).encode("utf-8"), "patrol.Plan", PLAN_SCHEMA)
            self.recorder.write_message("/routes", scene.routes_scene(plan, ns))
        self._guarded(write)

    def sent(self, key: str, msg: Order | TrajectoryMessage) -> None:
        def write():
            self.recorder.write_model(key, msg)
            if isinstance(msg, Order):  # what it releases: base and horizon
                self.recorder.write_message("/base", scene.base_scene(msg, self.recorder.clock()))
        self._guarded(write)

    def received(self, key: str, msg, data: bytes | None = None) -> None:
        """A state, connection or position report (``visualization``) taken: its bytes as
        received (``data``; else ``msg`` encoded), and for one with a position the robot's pose
        and frame; a state or position report only if the sampling keeps it (``keeps``)."""
        if not self.keeps(key, msg):
            return

        def write():
            if data is None:
                self.recorder.write_model(key, msg)
            else:
                self.recorder.write(key, data, f"patrol.{type(msg).__name__}", type(msg))
            p = getattr(msg, "agvPosition", None)
            if p is not None:
                ns = self.recorder.clock()
                in_map, transform = scene.robot_pose(msg.serialNumber, p.x, p.y, p.theta, ns)
                self.recorder.write_message(f"/robots/{msg.serialNumber}/pose", in_map, ns)
                self.recorder.write_message("/tf", transform, ns)
        self._guarded(write)

    def keeps(self, key: str, msg) -> bool:
        """Whether the record keeps this message (``mission.audit.sampling``): a connection
        always; a state or position report by the rule."""
        parsed = parse_robot_key(key)
        if isinstance(msg, Connection) or parsed is None or parsed[2] not in ("state", "visualization"):
            return True
        p = getattr(msg, "agvPosition", None)
        sig = model_signature(msg) if isinstance(msg, State) else None
        factor = _factor(msg.information) if isinstance(msg, State) else None
        return self.sampler.keep(parsed[1], self.recorder.clock(), sig, (p.x, p.y) if p is not None else None, factor)

    def refused(self, key: str, payload: bytes, reason: str) -> None:
        """A message received and refused (malformed, forged, absurd): kept, marked, with why."""
        doc = {"key": key, "reason": reason, "bytes": len(payload), "payload": payload[:REFUSED_KEEP].decode("utf-8", "replace")}
        self._guarded(lambda: self.recorder.write(REFUSED_TOPIC, json.dumps(doc).encode("utf-8"), "patrol.Refused", REFUSED_SCHEMA))

    def reading(self, robot: str, reading, grade, final: bool, at) -> None:
        """A reading and its grade (``mission.results.grading``; ``final``: not to be retried),
        with the point (at ``at``, x y) coloured by it on ``/findings``; flushed (an audit checks them)."""
        doc = reading_doc(robot, reading, grade, final)

        def write():
            self.recorder.write(READINGS_TOPIC, json.dumps(doc).encode("utf-8"), "patrol.Reading", READINGS_SCHEMA)
            self.recorder.write_message("/findings", scene.finding_scene(reading.point, at, grade.status, grade.text, self.recorder.clock()))
            self.recorder.flush()
        self._guarded(write)

    def event(self, kind: str, robot: str = "", text: str = "") -> None:
        """Record a service event and flush: dispatches, updates and ends are on disk at once."""
        def write():
            self.recorder.write_model(EVENTS_TOPIC, Event(kind=kind, robot=robot, text=text), "patrol.Event")
            self.recorder.flush()
        self._guarded(write)

    def close(self) -> str:
        sampling = {"rule": RULE, "pose_period_s": f"{POSE_PERIOD_S:g}", "off_route_m": f"{OFF_ROUTE_M:g}",
                    **{f"robot:{k}": v for k, v in self.sampler.summary().items()}}
        self._guarded(lambda: self.recorder.metadata(SAMPLING_KEY, sampling))
        try:
            return self.recorder.close(self.signing_key)
        except Exception as exc:
            if not self.failed:
                self.failed = f"{type(exc).__name__}: {exc}"
                self.on_failure(self.failed)
            return ""



def _factor(information) -> float | None:
    """The time factor a simulated robot reports in its state's ``information`` (None: none)."""
    for info in information or ():
        if info.infoType == TIME_FACTOR_INFO:
            try:
                return float(info.infoDescription or "")
            except ValueError:
                return None
    return None
