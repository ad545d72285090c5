"""What an inspection point measures (``inspection[].measure``, a **fixed** key) and what the
service does when it cannot read it (``inspection[].on_fail``): validated models, pure.

``measure`` names the ``kind`` (temperature, pressure, level, current, count, position) and its
``unit`` (any unit of that kind that pint knows, kept as the site writes it: checked when the
site loads by ``mission.site.units``; the kind's ``DEFAULT_UNIT`` when none is given), the
limits (``warn`` and ``alarm`` above, ``warn_below`` and ``alarm_below`` below, in that unit;
``expect`` for a position), and optionally a comparison ``group`` (the phases of one bay,
compared with each other: how the standards judge infrared readings) and an ``ambient`` point
(a temperature point read on the same patrol: the reference of DL/T 664's relative temperature
difference).
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from mission.site import units
from mission.site.text import ID_PATTERN

KINDS = ("temperature", "pressure", "level", "current", "count", "position")
DEFAULT_UNIT = {"temperature": "degC", "pressure": "bar", "level": "%", "current": "mA", **units.WORDS}
UNITS_LATER = "units later"  # a validation context's key: MeasureConfig leaves its unit to the caller to check (units.fits)
POSITIONS = ("open", "closed", "on", "off", "auto", "manual", "local", "remote", "earthed", "isolated", "in", "out")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MeasureConfig(_Model):
    """What a point measures and its limits (see the module docstring)."""

    kind: Literal["temperature", "pressure", "level", "current", "count", "position"]
    unit: str | None = Field(None, description="as the site writes it (degC, °C, MPa, %); kept so, shown as people write it")
    warn: float | None = None
    alarm: float | None = None
    warn_below: float | None = None
    alarm_below: float | None = None
    expect: str | None = None
    group: str | None = Field(None, pattern=ID_PATTERN)
    ambient: str | None = Field(None, description="a temperature point of the same patrol: the ambient reference (DL/T 664)")

    @field_validator("warn", "alarm", "warn_below", "alarm_below")
    @classmethod
    def _finite(cls, v):
        if v is not None and not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v

    @field_validator("unit")
    @classmethod
    def _unit(cls, v, info: ValidationInfo):
        # (a kind that is wrong is its own error; a site file's units are checked once the rest
        # of it is sound, by mission.site.loading: pint, and numpy under it, are not loaded to refuse a typo)
        if v is not None and "kind" in info.data and not (info.context or {}).get(UNITS_LATER):
            units.fits(info.data["kind"], v)
        return v

    @model_validator(mode="after")
    def _consistent(self):
        if self.unit is None:
            object.__setattr__(self, "unit", DEFAULT_UNIT[self.kind])
        if self.kind == "position":
            if self.expect is None:
                raise ValueError("a position needs expect: the word it should read (e.g. closed)")
            if self.expect not in POSITIONS:
                raise ValueError(f"expect {self.expect!r} is not a position word: {', '.join(POSITIONS)}")
            if any(v is not None for v in (self.warn, self.alarm, self.warn_below, self.alarm_below)):
                raise ValueError("a position has expect, not numeric limits")
            if self.group is not None:
                raise ValueError("a position is not compared within a group")
            return self
        if self.expect is not None:
            raise ValueError(f"expect is for a position; a {self.kind} has warn / alarm / warn_below / alarm_below")
        if self.warn is not None and self.alarm is not None and self.warn > self.alarm:
            raise ValueError(f"warn ({self.warn:g}) is above its alarm ({self.alarm:g})")
        if self.warn_below is not None and self.alarm_below is not None and self.warn_below < self.alarm_below:
            raise ValueError(f"warn_below ({self.warn_below:g}) is below its alarm_below ({self.alarm_below:g})")
        low = max(v for v in (self.warn_below, self.alarm_below, -math.inf) if v is not None)
        high = min(v for v in (self.warn, self.alarm, math.inf) if v is not None)
        if low >= high:
            raise ValueError(f"the limits below ({low:g}) are not under the limits above ({high:g}): no value would be ok")
        if self.group is not None and self.kind != "temperature":
            raise ValueError("a group compares similar components' temperatures (NETA, DL/T 664): only a temperature has one")
        if self.ambient is not None and self.kind != "temperature":
            raise ValueError("an ambient reference is for a temperature")
        return self


class OnFail(_Model):
    """What the service does when a point is not read: ``retry`` that many more times (the
    robot goes back to it later in its patrol), then ``then``: ``skip`` it, ``return`` (end
    this robot's patrol), or ``abort`` (the whole mission). ``alarm``: a patrol that ends with
    the point not read raises an alarm for it (published and logged as one), not only a finding."""

    retry: int = Field(1, ge=0, le=5)
    then: Literal["skip", "return", "abort"] = "skip"
    alarm: bool = False
