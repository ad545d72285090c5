"""Message models: VDA 5050 2.1 order, state, visualization, connection, instantActions, and our trajectory.

Field names are the standard's (camelCase). The models are frozen pydantic models; ``encode``
gives compact JSON bytes (fields in definition order, None left out), ``decode`` validates
bytes from the wire into a model or raises ``TransportError`` saying why, and ``json_schema``
gives the JSON Schema generated from a model (used for MCAP channels). Tests prove what we emit
valid against the official schemas.
"""

from __future__ import annotations

import json
import math
import re
from datetime import datetime, timezone
from typing import Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from transport.errors import TransportError

VDA_VERSION = "2.1.0"
MAX_PAYLOAD = 8 * 1024 * 1024  # bytes; larger messages are refused before parsing (a long route's trajectory needs it)
MAX_ORDER_NODES = 5000  # an order longer than this is refused (a 200-point patrol has about 200)
MAX_ITEMS = 20_000  # any JSON array longer than this is refused before validation (trajectories: MAX_SAMPLES)
MAX_SAMPLES = 2_000_000  # trajectory samples per array (a 2 km route at 0.1 s is about 30 000)
# smaller limits where nothing legitimate comes near them, so a flood of big junk costs less memory
PAYLOAD_LIMITS = {"State": 256 * 1024, "Visualization": 16 * 1024, "Connection": 64 * 1024, "Order": 2 * 1024 * 1024, "InstantActions": 256 * 1024, "Factsheet": 256 * 1024,
                  "mission request": 1024 * 1024}
MAX_DEPTH = 32  # JSON nesting deeper than this is refused before parsing
UINT32_MAX = 2**32 - 1  # VDA 5050's sequenceIds are uint32: a state's larger one is refused (SQLite keeps what it acknowledges)


def timestamp(unix_s: float) -> str:
    """ISO 8601 UTC with milliseconds, as VDA 5050 writes it: 2026-12-13T08:30:00.000Z."""
    return datetime.fromtimestamp(unix_s, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


class _Msg(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Header(_Msg):
    headerId: int = Field(ge=0)
    timestamp: str
    version: str = VDA_VERSION
    manufacturer: str
    serialNumber: str


class ActionParameter(_Msg):
    key: str
    value: float | int | bool | str | list | dict


class Action(_Msg):
    actionType: str
    actionId: str
    actionDescription: str | None = None
    blockingType: Literal["NONE", "SOFT", "HARD"]
    actionParameters: tuple[ActionParameter, ...] = ()

    def parameter(self, key: str, default=None):
        return next((p.value for p in self.actionParameters if p.key == key), default)


class NodePosition(_Msg):
    x: float
    y: float
    theta: float | None = None
    allowedDeviationXY: float | None = None
    allowedDeviationTheta: float | None = None
    mapId: str
    mapDescription: str | None = None


class Node(_Msg):
    nodeId: str
    sequenceId: int = Field(ge=0, le=UINT32_MAX)
    nodeDescription: str | None = None
    released: bool
    nodePosition: NodePosition | None = None
    actions: tuple[Action, ...] = ()


class ControlPoint(_Msg):
    x: float
    y: float
    weight: float | None = None


class NurbsTrajectory(_Msg):
    degree: int = Field(ge=1)
    knotVector: tuple[float, ...]
    controlPoints: tuple[ControlPoint, ...]


class Edge(_Msg):
    edgeId: str
    sequenceId: int = Field(ge=0, le=UINT32_MAX)
    edgeDescription: str | None = None
    released: bool
    startNodeId: str
    endNodeId: str
    maxSpeed: float | None = None
    length: float | None = None
    trajectory: NurbsTrajectory | None = None
    actions: tuple[Action, ...] = ()


class Order(_Header):
    orderId: str
    orderUpdateId: int = Field(ge=0)
    zoneSetId: str | None = None
    nodes: tuple[Node, ...] = Field(max_length=MAX_ORDER_NODES)
    edges: tuple[Edge, ...] = Field(max_length=MAX_ORDER_NODES)


class NodeState(_Msg):
    nodeId: str
    sequenceId: int = Field(ge=0, le=UINT32_MAX)
    nodeDescription: str | None = None
    released: bool
    nodePosition: NodePosition | None = None


class EdgeState(_Msg):
    edgeId: str
    sequenceId: int = Field(ge=0, le=UINT32_MAX)
    edgeDescription: str | None = None
    released: bool
    trajectory: NurbsTrajectory | None = None


class AgvPosition(_Msg):
    x: float
    y: float
    theta: float
    mapId: str
    positionInitialized: bool
    localizationScore: float | None = None
    deviationRange: float | None = None


class Velocity(_Msg):
    vx: float | None = None
    vy: float | None = None
    omega: float | None = None


class BatteryState(_Msg):
    batteryCharge: float
    charging: bool
    batteryVoltage: float | None = None
    reach: float | None = None


class ActionState(_Msg):
    actionId: str
    actionType: str | None = None
    actionDescription: str | None = None
    actionStatus: Literal["WAITING", "INITIALIZING", "RUNNING", "FINISHED", "FAILED"]
    resultDescription: str | None = None


class ErrorReference(_Msg):
    referenceKey: str
    referenceValue: str


class Error(_Msg):
    errorType: str
    errorReferences: tuple[ErrorReference, ...] = ()
    errorDescription: str | None = None
    errorLevel: Literal["WARNING", "FATAL"]


class InfoReference(_Msg):
    referenceKey: str
    referenceValue: str


class Info(_Msg):
    """An ``information`` entry: for display and debugging only (never a master's logic)."""

    infoType: str
    infoReferences: tuple[InfoReference, ...] = ()
    infoDescription: str | None = None
    infoLevel: Literal["DEBUG", "INFO"]


TIME_FACTOR_INFO = "timeFactor"  # a simulated robot's time factor, in infoDescription (e.g. "40")


class SafetyState(_Msg):
    eStop: Literal["AUTOACK", "MANUAL", "REMOTE", "NONE"] = "NONE"
    fieldViolation: bool = False


class State(_Header):
    orderId: str
    orderUpdateId: int = Field(ge=0)
    zoneSetId: str | None = None
    lastNodeId: str
    lastNodeSequenceId: int = Field(ge=0, le=UINT32_MAX)
    nodeStates: tuple[NodeState, ...]
    edgeStates: tuple[EdgeState, ...]
    agvPosition: AgvPosition | None = None
    velocity: Velocity | None = None
    driving: bool
    paused: bool | None = None
    distanceSinceLastNode: float | None = None
    actionStates: tuple[ActionState, ...]
    batteryState: BatteryState
    operatingMode: Literal["AUTOMATIC", "SEMIAUTOMATIC", "MANUAL", "SERVICE", "TEACHIN"] = "AUTOMATIC"
    errors: tuple[Error, ...] = ()
    information: tuple[Info, ...] = ()
    safetyState: SafetyState = SafetyState()


class Visualization(_Header):
    """VDA 5050 visualization: the vehicle's position and velocity for display, sent more often
    and far lighter than its state (every field but the header optional, as the standard has it)."""

    agvPosition: AgvPosition | None = None
    velocity: Velocity | None = None


class Connection(_Header):
    connectionState: Literal["ONLINE", "OFFLINE", "CONNECTIONBROKEN"]


class InstantActions(_Header):
    actions: tuple[Action, ...]


class PhysicalParameters(_Msg):
    speedMin: float
    speedMax: float
    accelerationMax: float
    decelerationMax: float
    heightMin: float | None = None
    heightMax: float
    width: float
    length: float


class AgvAction(_Msg):
    actionType: str
    actionDescription: str | None = None
    actionScopes: tuple[Literal["INSTANT", "NODE", "EDGE"], ...]
    actionParameters: tuple[dict, ...] | None = None
    resultDescription: str | None = None
    blockingTypes: tuple[Literal["NONE", "SOFT", "HARD"], ...] | None = None  # (the 2.1.0 schema's enum on this array admits none: leave it out)


class ProtocolFeatures(_Msg):
    optionalParameters: tuple[dict, ...] = ()
    agvActions: tuple[AgvAction, ...]


class Factsheet(_Header):
    """A vehicle's factsheet: what it is and can do (the parts the master reads are typed)."""

    typeSpecification: dict
    physicalParameters: PhysicalParameters
    protocolLimits: dict
    protocolFeatures: ProtocolFeatures
    agvGeometry: dict
    loadSpecification: dict
    vehicleConfig: dict | None = None


class StopEta(_Msg):
    """When the robot is planned to be at an order node (seconds from the trajectory's start)."""

    nodeId: str
    sequenceId: int = Field(ge=0)
    eta_s: float = Field(ge=0)
    depart_s: float = Field(ge=0)


class TrajectoryMessage(_Header):
    """Our timed samples for one order update: t (s from its start), x, y (m), yaw (rad),
    v (m/s), a (m/s^2), s (m); all of one length, t strictly increasing."""

    orderId: str
    orderUpdateId: int = Field(ge=0)
    mapId: str
    dt: float = Field(gt=0)
    t: tuple[float, ...]
    x: tuple[float, ...]
    y: tuple[float, ...]
    yaw: tuple[float, ...]
    v: tuple[float, ...]
    a: tuple[float, ...]
    s: tuple[float, ...]
    stops: tuple[StopEta, ...]

    @field_validator("t", "x", "y", "yaw", "v", "a", "s")
    @classmethod
    def _finite(cls, values):
        if not all(math.isfinite(v) for v in values):
            raise ValueError("samples must be finite numbers")
        return values

    @model_validator(mode="after")
    def _shape(self):
        n = len(self.t)
        if n == 0 or any(len(getattr(self, k)) != n for k in ("x", "y", "yaw", "v", "a", "s")):
            raise ValueError("t, x, y, yaw, v, a and s must be non-empty and of one length")
        if any(b <= a for a, b in zip(self.t[:-1], self.t[1:])):
            raise ValueError("t must be strictly increasing")
        return self


M = TypeVar("M", bound=BaseModel)


def encode(msg: BaseModel) -> bytes:
    """Compact JSON bytes, None fields left out."""
    return msg.model_dump_json(exclude_none=True).encode("utf-8")


def _depth(text: str) -> int:
    depth = best = 0
    in_str = esc = False
    for ch in text:
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            best = max(best, depth)
        elif ch in "]}":
            depth -= 1
    return best


def decode_json(payload: bytes, what: str = "message"):
    """Bytes -> JSON value, refusing oversized (PAYLOAD_LIMITS[what], else MAX_PAYLOAD),
    non-UTF-8, too deeply nested or invalid input."""
    limit = PAYLOAD_LIMITS.get(what, MAX_PAYLOAD)
    if len(payload) > limit:
        raise TransportError(f"{what}: {len(payload)} bytes, more than the {limit} allowed")
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TransportError(f"{what}: not UTF-8 ({exc.reason} at byte {exc.start})") from None
    if _depth(text) > MAX_DEPTH:
        raise TransportError(f"{what}: JSON nested deeper than {MAX_DEPTH} levels")
    try:
        data = json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except (ValueError, RecursionError) as exc:
        raise TransportError(f"{what}: not valid JSON ({exc})") from None
    if _SURROGATE_ESCAPE.search(text) and _holds_lone_surrogate(data):
        raise TransportError(f"{what}: a string holds a lone surrogate (\\ud800-\\udfff escaped alone): no UTF-8 text")
    return data


_SURROGATE_ESCAPE = re.compile(r"\\u[dD][89a-fA-F]")  # (a surrogate escaped in JSON text: one of a pair, or alone)


def _holds_lone_surrogate(data) -> bool:
    """Does a string (or key) of the JSON value hold a surrogate code point? (json.loads joins an
    escaped pair into one character: one left is alone, and SQLite, MCAP and logs cannot encode it)"""
    stack = [data]
    while stack:
        node = stack.pop()
        if isinstance(node, str):
            if any("\ud800" <= ch <= "\udfff" for ch in node):
                return True
        elif isinstance(node, dict):
            stack.extend(node)
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return False


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    """A JSON number that fits a double: 1e999 (read as infinity) is refused."""
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text[:20]} is out of range (not a finite number)")
    return value


def _check_arrays(data, what: str, limit: int) -> None:
    """Refuse any array longer than ``limit`` before validation builds objects for it (and,
    for one that is invalid, an error per item)."""
    stack = [data]
    while stack:
        node = stack.pop()
        if isinstance(node, list):
            if len(node) > limit:
                raise TransportError(f"{what}: an array of {len(node)} items, more than the {limit} allowed")
            stack.extend(x for x in node if isinstance(x, (list, dict)))
        elif isinstance(node, dict):
            stack.extend(x for x in node.values() if isinstance(x, (list, dict)))


def decode(model: type[M], payload: bytes) -> M:
    """Validate wire bytes into ``model``; TransportError names the message and the fields."""
    what = model.__name__
    data = decode_json(payload, what)
    _check_arrays(data, what, MAX_SAMPLES if what == "TrajectoryMessage" else MAX_ITEMS)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or '(top)'}: {e['msg']}" for e in exc.errors()[:5])
        raise TransportError(f"{what}: {problems}") from None


def json_schema(model: type[BaseModel]) -> dict:
    """The JSON Schema of one of our message models."""
    return model.model_json_schema()
