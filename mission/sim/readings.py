"""What a simulated robot reads at its points: plausible values, the same for the same point and
day, unless told otherwise (``patrol robot --readings FILE.yaml``: point id -> a value, ``fail``,
a position word, or ``{value: V, unit: U}``: a reading in a unit of the robot's own, which the
service converts into the point's or refuses).

A reading travels as VDA 5050 puts the result of an action: the ``inspect`` action's state is
FINISHED with ``resultDescription`` the JSON text ``{"value": ..., "unit": ...}``, or FAILED
with the reason.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

from mission.site.measure import POSITIONS

FAIL = "fail"


class Readings:
    """The readings of one simulated robot: ``measures`` point id -> MeasureConfig (points without
    one read nothing and just inspect), ``told`` point id -> value | 'fail' | position word |
    {"value", "unit"}, ``day`` the date the plausible values are drawn for."""

    def __init__(self, measures: dict, told: dict | None = None, day: str = ""):
        self.measures, self.told, self.day = dict(measures), dict(told or {}), day

    @classmethod
    def of_site(cls, points, told: dict | None = None, day: str = "", where: str = "--readings") -> Readings:
        """For a site's inspection points (PointConfigs); ``told`` naming a point the site does
        not have is a ValueError naming ``where`` and the id."""
        measures = {p.id: p.measure for p in points if p.measure is not None}
        unknown = sorted(set(told or {}) - {p.id for p in points})
        if unknown:
            raise ValueError(f"{where}: no inspection point {unknown[0]!r} on this site")
        return cls(measures, told, day)

    def result(self, point: str) -> tuple[str, str | None]:
        """(actionStatus, resultDescription) of the inspection of ``point``."""
        m = self.measures.get(point)
        told = self.told.get(point)
        if told == FAIL:
            return "FAILED", "no reading: the camera could not find the target"
        if m is None and told is None:
            return "FINISHED", None
        if isinstance(told, dict):  # (in a unit of its own)
            return "FINISHED", json.dumps({"value": told["value"], "unit": told["unit"]})
        unit = m.unit if m is not None else None
        value = told if told is not None else plausible(m, point, self.day)
        return "FINISHED", json.dumps({"value": value, "unit": unit})


def _draw(*key: str) -> float:
    """A number in [0, 1), the same for the same key."""
    return int.from_bytes(hashlib.sha256("|".join(key).encode()).digest()[:8], "big") / 2**64


def plausible(measure, point: str, day: str):
    """A value well inside the point's limits, the same for the same point and day (the members
    of a group within half a kelvin of each other, as sound phases of one bay are)."""
    u = _draw(point, day)
    if measure.kind == "position":
        return measure.expect
    if measure.kind == "count":  # (a counter moves when something happened: not from day to day)
        return 3 + int(_draw(point) * 3)
    lows = [v for v in (measure.warn_below, measure.alarm_below) if v is not None]
    highs = [v for v in (measure.warn, measure.alarm) if v is not None]
    low = max(lows) if lows else None
    high = min(highs) if highs else None
    typical = {"temperature": 30.0, "pressure": 6.5, "level": 60.0, "current": 0.5}[measure.kind]
    if low is not None and high is not None:
        centre, spread = (low + high) / 2, (high - low) / 20
    elif high is not None:
        centre = min(typical, high * 0.6) if high > 0 else high - abs(high) * 0.5 - 1.0
        spread = abs(high - centre) / 10 or 0.5
    elif low is not None:
        centre = max(typical, low * 1.08 if low > 0 else low + 1.0)
        spread = abs(centre - low) / 5 or 0.1
    else:
        centre, spread = typical, typical / 20
    if measure.group is not None:
        return round(centre + (2 * _draw(measure.group, day) - 1) * spread + (u - 0.5) * 0.5, 2)
    return round(centre + (2 * u - 1) * spread, 2)


def load_readings(path) -> dict:
    """A ``--readings`` file: YAML mapping point id -> a number, ``fail``, a position word, or
    ``{value: NUMBER, unit: TEXT}``. ValueError naming the file and the entry when it is not.
    (The unit is not checked here: what the service does with one it does not know is the test.)"""
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: not a readable YAML file ({exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: must map point ids to a value, 'fail' or a position word")
    out = {}
    for point, value in doc.items():
        if isinstance(point, str) and isinstance(value, dict) and set(value) == {"value", "unit"} and _number(value["value"]) \
                and isinstance(value["unit"], str):
            out[point] = value
            continue
        if not isinstance(point, str) or not (_number(value) or value == FAIL or value in POSITIONS):
            raise ValueError(f"{path}: {point!r}: {value!r} is not a number, 'fail', a position word ({', '.join(POSITIONS)}) "
                             "or {value: NUMBER, unit: TEXT}")
        out[point] = value
    return out


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
