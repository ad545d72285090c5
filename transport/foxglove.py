"""Foxglove's well-known messages, made with the official SDK (``foxglove-sdk``, protobuf).

The SDK's message classes (``foxglove.messages``) encode themselves as protobuf, and carry the
official schema (``get_schema()``). What goes to a record or a live view is the bytes of
``encode()`` on a channel named with that schema, so the record's hash chain covers exactly the
bytes Foxglove reads. Our own messages (VDA 5050, the plan, events) stay JSON with a JSON schema.
Times are ``foxglove.messages.Timestamp``; yaw is a rotation about z.
"""

from __future__ import annotations

import json
import math

import numpy as np
from foxglove import Schema
from foxglove import messages as fm

PROTOBUF = "protobuf"
JSON = "json"


def stamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=int(ns // 1_000_000_000), nsec=int(ns % 1_000_000_000))


def yaw(theta: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def vector(x: float, y: float, z: float = 0.0) -> fm.Vector3:
    return fm.Vector3(x=float(x), y=float(y), z=float(z))


def point(x: float, y: float, z: float = 0.0) -> fm.Point3:
    return fm.Point3(x=float(x), y=float(y), z=float(z))


def pose(x: float, y: float, z: float = 0.0, theta: float = 0.0) -> fm.Pose:
    return fm.Pose(position=vector(x, y, z), orientation=yaw(theta))


def colour(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


def schema_of(message_type) -> Schema:
    """The official protobuf schema of a ``foxglove.messages`` class."""
    s = message_type.get_schema()
    return Schema(name=s.name, encoding=s.encoding, data=s.data)


def json_schema(name: str, doc: dict) -> Schema:
    """A JSON-schema channel schema for our own messages."""
    return Schema(name=name, encoding="jsonschema", data=json.dumps(doc).encode("utf-8"))


def grid(occ: np.ndarray, resolution: float, origin, ns: int, frame_id: str = "map") -> fm.Grid:
    """A foxglove.Grid of an occupancy map: one UINT8 per cell (100 blocked, 0 free), rows from
    the bottom (Foxglove's y grows with the row), at the map's origin pose."""
    values = np.where(np.asarray(occ)[::-1], 100, 0).astype(np.uint8)
    rows, cols = values.shape
    ox, oy, th = origin
    return fm.Grid(timestamp=stamp(ns), frame_id=frame_id, pose=pose(ox, oy, 0.0, th), column_count=cols,
                   cell_size=fm.Vector2(x=resolution, y=resolution), row_stride=cols, cell_stride=1,
                   fields=[fm.PackedElementField(name="occupancy", offset=0, type=fm.PackedElementFieldNumericType.Uint8)],
                   data=values.tobytes())


def frame(parent: str, child: str, ns: int, x: float = 0.0, y: float = 0.0, theta: float = 0.0) -> fm.FrameTransform:
    return fm.FrameTransform(timestamp=stamp(ns), parent_frame_id=parent, child_frame_id=child,
                             translation=vector(x, y), rotation=yaw(theta))


def pose_in_frame(x: float, y: float, theta: float, ns: int, frame_id: str = "map") -> fm.PoseInFrame:
    return fm.PoseInFrame(timestamp=stamp(ns), frame_id=frame_id, pose=pose(x, y, 0.0, theta))


LOG_LEVELS = {"DEBUG": fm.LogLevel.Debug, "INFO": fm.LogLevel.Info, "WARNING": fm.LogLevel.Warning,
              "ERROR": fm.LogLevel.Error, "CRITICAL": fm.LogLevel.Fatal}


def log_line(level: str, name: str, text: str, ns: int) -> fm.Log:
    """A foxglove.Log line (``level``: a Python logging level name)."""
    return fm.Log(timestamp=stamp(ns), level=LOG_LEVELS.get(level, fm.LogLevel.Info), message=text, name=name)
