"""Foxglove well-known messages we write to MCAP (JSON encoding), as our own models.

Foxglove opens a channel as one of its messages when the schema is named ``foxglove.<Name>``
with encoding ``jsonschema`` and the message encoding is ``json``; bytes are base64 strings,
times ``{"sec", "nsec"}``. The schemas written to files are generated from these models; tests
check the messages against Foxglove's official schemas.
"""

from __future__ import annotations

import base64
import math

import numpy as np
from pydantic import BaseModel, ConfigDict


class _F(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Time(_F):
    sec: int
    nsec: int

    @classmethod
    def of(cls, ns: int) -> Time:
        return cls(sec=int(ns // 1_000_000_000), nsec=int(ns % 1_000_000_000))


class Vector3(_F):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class Quaternion(_F):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0

    @classmethod
    def yaw(cls, theta: float) -> Quaternion:
        return cls(z=math.sin(theta / 2), w=math.cos(theta / 2))


class Pose(_F):
    position: Vector3 = Vector3()
    orientation: Quaternion = Quaternion()


class Color(_F):
    r: float
    g: float
    b: float
    a: float = 1.0


class PackedElementField(_F):
    name: str
    offset: int
    type: int  # foxglove.NumericType: 1 = UINT8


class Grid(_F):
    timestamp: Time
    frame_id: str
    pose: Pose
    column_count: int
    cell_size: dict
    row_stride: int
    cell_stride: int
    fields: tuple[PackedElementField, ...]
    data: str


class PoseInFrame(_F):
    timestamp: Time
    frame_id: str
    pose: Pose


class LinePrimitive(_F):
    type: int = 0  # LINE_STRIP
    pose: Pose = Pose()
    thickness: float = 0.15
    scale_invariant: bool = False
    points: tuple[Vector3, ...]
    color: Color
    colors: tuple[Color, ...] = ()
    indices: tuple[int, ...] = ()


class SpherePrimitive(_F):
    pose: Pose
    size: Vector3
    color: Color


class TextPrimitive(_F):
    pose: Pose
    billboard: bool = True
    font_size: float = 12.0
    scale_invariant: bool = True
    color: Color
    text: str


class SceneEntity(_F):
    timestamp: Time
    frame_id: str
    id: str
    lifetime: Time = Time(sec=0, nsec=0)
    frame_locked: bool = False
    metadata: tuple = ()
    arrows: tuple = ()
    cubes: tuple = ()
    spheres: tuple[SpherePrimitive, ...] = ()
    cylinders: tuple = ()
    lines: tuple[LinePrimitive, ...] = ()
    triangles: tuple = ()
    texts: tuple[TextPrimitive, ...] = ()
    models: tuple = ()


class SceneUpdate(_F):
    deletions: tuple = ()
    entities: tuple[SceneEntity, ...]


class FrameTransform(_F):
    timestamp: Time
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


def grid_message(occ: np.ndarray, resolution: float, origin, ns: int, frame_id: str = "map") -> Grid:
    """A foxglove.Grid of an occupancy map: one UINT8 per cell (100 blocked, 0 free), rows from
    the bottom (Foxglove's y grows with the row), at the map's origin pose."""
    values = np.where(np.asarray(occ)[::-1], 100, 0).astype(np.uint8)
    rows, cols = values.shape
    ox, oy, yaw = origin
    return Grid(
        timestamp=Time.of(ns),
        frame_id=frame_id,
        pose=Pose(position=Vector3(x=ox, y=oy), orientation=Quaternion.yaw(yaw)),
        column_count=cols,
        cell_size={"x": resolution, "y": resolution},
        row_stride=cols,
        cell_stride=1,
        fields=(PackedElementField(name="occupancy", offset=0, type=1),),
        data=base64.b64encode(values.tobytes()).decode("ascii"),
    )
