"""The site's models: what a site is, as frozen pydantic models and one dataclass.

``SiteConfig`` is the site file as validated (its planner options, robots, inspection points,
schedule, zones and blackout dates, each checked on its own); ``Site`` is a loaded site: that
config with where it came from, its map and the grids each robot plans on (made by
``mission.site.loading.load_site``). Pure but for ``site_zone``, which reads the host's zone
(/etc/localtime) for a site with no ``timezone``.
"""

from __future__ import annotations

import datetime as _dt
import functools
import math
import re
import zoneinfo
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from mission.site.measure import MeasureConfig, OnFail
from mission.site.text import ID_PATTERN
from planner import ConfigError
from planner.presets import WEIGHT_MAX_LIMIT

# How many of each a site file may hold (docs/site-files.md#limits; its bytes and the values its
# aliases expand to are counted as it is read, mission.site.loading)
MAX_POINTS = 2000  # inspection points
MAX_ROBOTS = 100
MAX_ZONES = 500  # zones (polygons)
MAX_POLYGON_POINTS = 1000  # vertices per zone (as per blockage)
MAX_SCHEDULE = 500  # schedule entries

DAYS = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")


def _full_pose(v):
    """A pose is [x, y, yaw]: the yaw (radians) says which way the robot faces, and has no default."""
    if isinstance(v, (list, tuple)) and len(v) != 3:
        raise ValueError(f"must be [x, y, yaw] (metres, metres, radians), got {len(v)} values {list(v)}"
                         + (": the yaw is required" if len(v) == 2 else ""))
    return v


def _sexagesimal(v):
    """YAML 1.1 reads an unquoted 22:00 as the integer 1320 (base 60): turn it back into HH:MM."""
    if isinstance(v, int) and not isinstance(v, bool) and v >= 0:
        return f"{v // 60:02d}:{v % 60:02d}"
    return v


def site_zone(name: str | None) -> tuple[_dt.tzinfo, str]:
    """(zone, its name) for a site's ``timezone``; without one the host's: $TZ, else
    /etc/localtime (named by /etc/timezone when there is one), else UTC."""
    if name:
        return zoneinfo.ZoneInfo(name), name
    import os

    tz = os.environ.get("TZ", "").lstrip(":")
    if tz:
        try:
            return zoneinfo.ZoneInfo(tz), tz
        except (zoneinfo.ZoneInfoNotFoundError, ValueError):
            pass
    try:
        with open("/etc/localtime", "rb") as f:
            zone = zoneinfo.ZoneInfo.from_file(f)
        label = Path("/etc/timezone").read_text().strip() if Path("/etc/timezone").is_file() else "the host's local time"
        return zone, label
    except OSError:
        return _dt.timezone.utc, "UTC (the host has no zone)"


def _date(v) -> _dt.date:
    """A date as YAML gives it (a date, or a YYYY-MM-DD string)."""
    if isinstance(v, _dt.datetime):
        raise ValueError(f"must be a date YYYY-MM-DD, got the date and time {v!r}")
    if isinstance(v, _dt.date):
        return v
    if isinstance(v, str):
        try:
            return _dt.date.fromisoformat(v.strip())
        except ValueError:
            pass
    raise ValueError(f"must be a date YYYY-MM-DD, got {v!r}")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False, populate_by_name=True)


class DateRange(BaseModel):
    """A date or an inclusive range of dates (``2026-12-24`` or ``2026-12-24..2026-12-26``), and why."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    first: _dt.date
    last: _dt.date
    reason: str = ""

    @model_validator(mode="before")
    @classmethod
    def _parse(cls, v):
        if isinstance(v, dict) and "first" not in v:  # {from: ..., to: ..., reason: ...}
            extra = set(v) - {"from", "to", "reason"}
            if extra or "from" not in v:
                raise ValueError(f"must be a date, 'FIRST..LAST', or {{from: DATE, to: DATE, reason: TEXT}}, got {v!r}")
            return {"first": _date(v["from"]), "last": _date(v.get("to", v["from"])), "reason": str(v.get("reason", ""))}
        if isinstance(v, str) and ".." in v:
            a, b = v.split("..", 1)
            return {"first": _date(a), "last": _date(b)}
        if not isinstance(v, dict):
            d = _date(v)
            return {"first": d, "last": d}
        return v

    @model_validator(mode="after")
    def _ordered(self):
        if self.last < self.first:
            raise ValueError(f"the range ends ({self.last}) before it begins ({self.first})")
        return self

    def covers(self, day: _dt.date) -> bool:
        return self.first <= day <= self.last

    def __str__(self) -> str:
        span = str(self.first) if self.first == self.last else f"{self.first}..{self.last}"
        return f"{span} ({self.reason})" if self.reason else span


class PlannerConfig(_Model):
    """Search and timing options for the whole site."""

    algorithm: Literal["traditional", "improved", "optimal"] = "improved"
    weight_max: float = Field(1.5, ge=1.0, le=WEIGHT_MAX_LIMIT, description="W of the adaptive weight")
    planning_resolution: float | None = Field(None, gt=0, description="m per planning cell; default: the map's")
    cost_resolution: float | None = Field(None, gt=0, description="m per cell of the ordering cost grid; default: about the smallest robot radius")
    dt: float = Field(0.1, gt=0, le=5.0, description="trajectory sample period, s")
    conflict_margin_m: float = Field(0.5, ge=0, description="robots keep their radii plus this apart, m")
    order_search: Literal["descent", "guided"] = "descent"
    order_time_limit_s: float = Field(120.0, gt=0, description="guided search time; a safety net for descent, s")
    order_solutions: int | None = Field(None, gt=0, description="guided search: stop after this many solutions (deterministic)")
    fleet_search: Literal["auto", "ortools", "pyvrp"] = "auto"  # auto: OR-Tools up to PYVRP_ABOVE points, PyVRP above
    fleet_iterations: int = Field(200, gt=0, description="pyvrp: iterations per solve (deterministic, seed 1)")
    release_ahead_s: float | None = Field(None, gt=0, description="VDA 5050 base: release each robot's route only this far "
                                          "ahead (planned seconds), the rest as its horizon, extended by order updates as it drives; "
                                          "default: the whole route released")


class LinkConfig(_Model):
    """How a robot reports over its link (VDA 5050 ``state`` and ``visualization``), in the
    robot's own time (at the real time factor, wall time): a simulated robot at 60x reports as
    often per patrol as a real one, so what a patrol sends is the same whatever the factor."""

    state_heartbeat_s: float = Field(30.0, ge=1.0, le=600.0, description="a state at least this often (robot seconds) when "
                                     "nothing happens; on every event at once")
    visualization_hz: float = Field(2.0, ge=0.0, le=50.0, description="positions per robot second on the visualization topic "
                                    "(0: none)")
    horizon_nodes: int | None = Field(8, ge=1, le=10_000, description="an order carries at most this many unreleased nodes "
                                      "past its base (its horizon); none: the whole route")


class RobotConfig(_Model):
    """One robot: its start pose and its motion limits (units in the README)."""

    id: str = Field(pattern=ID_PATTERN)
    start: tuple[float, float, float]
    radius: float = Field(gt=0)
    vmax: float = Field(gt=0)
    amax: float = Field(gt=0)
    bmax: float = Field(gt=0)
    alat_max: float = Field(gt=0)
    yaw_rate_max: float = Field(gt=0)
    narrow_clearance_m: float = Field(1.0, ge=0)
    narrow_speed_min: float = Field(0.2, gt=0)
    return_to_start: bool = True
    manufacturer: str = Field("patrol", pattern=ID_PATTERN)
    max_mission_s: float | None = Field(None, gt=0, description="longest mission the battery allows (return included), s")

    @field_validator("start", mode="before")
    @classmethod
    def _pose(cls, v):
        return _full_pose(v)

    @model_validator(mode="after")
    def _limits(self):
        if self.narrow_speed_min > self.vmax:
            raise ValueError(f"narrow_speed_min ({self.narrow_speed_min}) must not exceed vmax ({self.vmax})")
        if not all(math.isfinite(v) for v in self.start):
            raise ValueError("start must be finite numbers [x, y, yaw]")
        return self

    def limits(self):
        """The robot's ``planner.timing.MotionLimits``."""
        from planner.timing import MotionLimits

        return MotionLimits(
            vmax=self.vmax,
            amax=self.amax,
            bmax=self.bmax,
            alat_max=self.alat_max,
            yaw_rate_max=self.yaw_rate_max,
            radius=self.radius,
            narrow_clearance_m=self.narrow_clearance_m,
            narrow_speed_min=self.narrow_speed_min,
        )


class PointConfig(_Model):
    """An inspection point: where the robot stops, which way it faces, how long it inspects."""

    id: str = Field(pattern=ID_PATTERN)
    name: str = ""
    pose: tuple[float, float, float]
    dwell: float = Field(0.0, ge=0, description="inspection time at the point, s")
    tags: tuple[str, ...] = ()
    window_s: tuple[float, float] | None = Field(None, description="inspection starts between these seconds after the mission starts")
    robots: tuple[str, ...] | None = Field(None, min_length=1, description="only these robots may inspect it (e.g. the one with the right sensor)")
    measure: MeasureConfig | None = Field(None, description="what it measures and its limits (mission.results)")
    on_fail: OnFail = Field(OnFail(), description="when it is not read: retries, then skip, return or abort")

    @field_validator("pose", mode="before")
    @classmethod
    def _pose(cls, v):
        return _full_pose(v)

    @field_validator("pose")
    @classmethod
    def _finite_pose(cls, v):
        if not all(math.isfinite(c) for c in v):
            raise ValueError(f"pose must be finite numbers [x, y, yaw], got {list(v)}")
        return v

    @field_validator("window_s")
    @classmethod
    def _window(cls, v):
        if v is not None and not (0 <= v[0] <= v[1] and math.isfinite(v[1])):
            raise ValueError(f"window_s must be [from, to] with 0 <= from <= to, finite, got {list(v)}")
        return v


class ScheduleEntry(_Model):
    """A daily patrol: at HH:MM on the given days, these robots visit these points."""

    name: str = Field(pattern=ID_PATTERN)
    at: str
    days: tuple[Literal["mon", "tue", "wed", "thu", "fri", "sat", "sun"], ...] = DAYS
    robots: tuple[str, ...] | Literal["all"] = "all"
    points: tuple[str, ...] | Literal["all"] = "all"
    except_: tuple[_dt.date, ...] = Field((), alias="except", description="dates it does not run")

    @field_validator("except_", mode="before")
    @classmethod
    def _except(cls, v):
        return tuple(_date(d) for d in (v if isinstance(v, (list, tuple)) else [v]))

    @field_validator("at", mode="before")
    @classmethod
    def _time(cls, v):
        v = _sexagesimal(v)
        if not isinstance(v, str) or not re.fullmatch(r"([01]?\d|2[0-3]):([0-5]\d)", v):
            raise ValueError(f"must be a time of day HH:MM (24 h, 00:00 to 23:59), got {v!r}")
        return v if len(v) == 5 else "0" + v


class ZoneConfig(_Model):
    """A keep-out or speed zone: a simple polygon in the map frame (metres), for every robot or those named."""

    id: str = Field(pattern=ID_PATTERN)
    kind: Literal["keepout", "speed"]
    polygon: tuple[tuple[float, float], ...] = Field(min_length=3, max_length=MAX_POLYGON_POINTS)
    max_speed: float | None = Field(None, gt=0, description="speed zones: the speed limit inside, m/s")
    robots: tuple[str, ...] | None = None

    @model_validator(mode="after")
    def _shape(self):
        from planner.polygons import problem

        why = problem(self.polygon)
        if why:
            raise ValueError(f"polygon {why}")
        if self.kind == "speed" and self.max_speed is None:
            raise ValueError("a speed zone needs max_speed (m/s)")
        if self.kind == "keepout" and self.max_speed is not None:
            raise ValueError("a keep-out zone has no max_speed (nothing drives in it)")
        return self

    def applies(self, robot_id: str) -> bool:
        return self.robots is None or robot_id in self.robots


class RecordsConfig(_Model):
    """How long the mission records are kept (docs/records.md): ``keep_days`` after a mission
    ended (None: for ever); then ``expired``: deleted, or moved into ``archive_dir`` (relative
    to the records folder, or absolute: another disk)."""

    keep_days: int | None = Field(None, ge=1, le=36500)
    expired: Literal["delete", "archive"] = "delete"
    archive_dir: str = Field("archive", min_length=1, max_length=1000)


class SiteConfig(_Model):
    """The whole site file."""

    site: str = Field(pattern=ID_PATTERN)
    map: str
    planner: PlannerConfig = PlannerConfig()
    link: LinkConfig = LinkConfig()
    robots: tuple[RobotConfig, ...] = Field(min_length=1, max_length=MAX_ROBOTS)
    inspection: tuple[PointConfig, ...] = Field(min_length=1, max_length=MAX_POINTS)
    schedule: tuple[ScheduleEntry, ...] = Field((), max_length=MAX_SCHEDULE)
    timezone: str | None = Field(None, description="IANA zone of the schedule's times; default: the host's")
    zones: tuple[ZoneConfig, ...] = Field((), max_length=MAX_ZONES)
    blackout: tuple[DateRange, ...] = ()  # dates with no patrol at all (holidays, outages)
    records: RecordsConfig = RecordsConfig()

    @field_validator("timezone")
    @classmethod
    def _zone(cls, v):
        if v is not None:
            try:
                zoneinfo.ZoneInfo(v)
            except (zoneinfo.ZoneInfoNotFoundError, ValueError, OSError):  # (OSError: a name too long for a file name)
                raise ValueError(f"unknown time zone {v[:80]!r}: give an IANA name like Europe/Berlin or America/New_York") from None
        return v


@dataclass(frozen=True, eq=False)
class Site:
    """A validated site: the config, where it came from, the map and the per-robot planning grids."""

    config: SiteConfig
    path: Path
    text: str  # the site YAML as read (recorded for audits)
    digest: str  # SHA-256 of ``text``
    grid: object  # planner.Grid: the map
    planning: dict  # robot id -> planning Grid
    reach: dict  # inspection point id -> tuple of the robot ids that can reach it
    warnings: tuple[str, ...] = ()  # accepted, but probably not what was meant (printed by the CLI)
    maps: dict | None = None  # robot id -> the map with its keep-out zones blocked (None: the map itself)

    def map_for(self, robot_id: str):
        """The map a robot plans on: the site's, with the keep-out zones that apply to it blocked."""
        return self.grid if self.maps is None else self.maps[robot_id]

    def limits(self, robot_id: str):
        """A robot's motion limits, with the speed zones that apply to it."""
        zones = tuple((z.polygon, z.max_speed) for z in self.config.zones if z.kind == "speed" and z.applies(robot_id))
        return replace(self.robot(robot_id).limits(), speed_zones=zones)

    @functools.cached_property
    def _zone(self) -> tuple[_dt.tzinfo, str]:  # (read once: the scheduler asks every second)
        return site_zone(self.config.timezone)

    @property
    def zone(self) -> _dt.tzinfo:
        """The site's time zone (its ``timezone``, else the host's)."""
        return self._zone[0]

    @property
    def zone_name(self) -> str:
        return self._zone[1]

    def robot(self, robot_id: str) -> RobotConfig:
        for r in self.config.robots:
            if r.id == robot_id:
                return r
        raise ConfigError(f"{self.path}: unknown robot {robot_id!r}; robots: {[r.id for r in self.config.robots]}")

    def point_ids(self, names, what: str = "points"):
        """'all', or the ids of the points that ``names`` name (ids, or tags of points), in site
        order; an unknown name is a ConfigError naming ``what``."""
        if names == "all":
            return "all"
        wanted = set(names)
        known = {p.id for p in self.config.inspection} | {t for p in self.config.inspection for t in p.tags}
        unknown = sorted(wanted - known)
        if unknown:
            raise ConfigError(f"{self.path}: {what}: unknown inspection point ids or tags {unknown}")
        return [p.id for p in self.config.inspection if p.id in wanted or wanted & set(p.tags)]

    def point(self, point_id: str) -> PointConfig:
        for p in self.config.inspection:
            if p.id == point_id:
                return p
        raise ConfigError(f"{self.path}: unknown inspection point {point_id!r}")
