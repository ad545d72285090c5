"""Grading a reading against the standards: pure, every grade with its rule and inputs.

A reading is graded ``ok``, ``warn``, ``alarm`` or ``not-read`` by the worst of these checks:

- **limits** (``measure``): above ``alarm`` (or below ``alarm_below``) is an alarm, above ``warn``
  (below ``warn_below``) a warning; a position other than ``expect`` is an alarm;
- **its group** (temperatures of similar components, e.g. the three phases of a bay): the
  difference ΔT to the median of the group's other readings of the same patrol, graded as NETA
  MTS Table 100.18 does for similar components under similar loading: ΔT of 1-3 °C possible
  deficiency, investigate (ok, noted); 4-15 °C probable deficiency, repair as time permits
  (warn); above 15 °C major discrepancy, repair immediately (alarm). With an ``ambient``
  reference T0 read on the same patrol, DL/T 664's relative temperature difference
  δ = (T1 - T2) / (T1 - T0) grades instead: δ ≥ 35 % a general defect (warn), ≥ 80 % serious,
  ≥ 95 % critical (alarm); a reading whose rise over ambient T1 - T0 is under ``MIN_RISE_K`` is
  too small to grade by δ and is graded by ΔT, and says so;
- **its history**: a change from its baseline (the median of its last good readings) that is
  significant for its kind (``TREND``): a temperature 10 K above it (warn) or 20 K (alarm), a
  pressure 5 % below (warn) or 10 % (alarm: SF6 leaking), a current 50 % above (warn) or
  100 % (alarm), a level 20 % away (warn), a counter that moved (warn).

A reading is graded in the point's unit (``measure.unit``, as the site writes it): one that
carries another unit pint converts into it is converted first (``mission.site.units``: 212
°F is 100 °C), and the grade keeps both (its value in the point's unit; the limits check's
``read`` and ``read unit`` as the robot said it). A reading with no unit is taken in the point's
unit: the site file says what its sensors give. The standards' temperature differences (ΔT,
δ's rise, the trend's rise) are in kelvin whatever the point's scale (a point in °F compares
ΔT × 5/9 with 15 K).

A reading that is no number (or none a sensor gives: beyond ±1e12, before or after its
conversion), in a unit nobody knows or one that measures something else, or a position that is
no position word is ``not-read``, with the reason; so is a point the robot reports it could not
read. Never "fine" without a value.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field

from mission.site import units
from mission.site.measure import POSITIONS

OK, WARN, ALARM, NOT_READ = "ok", "warn", "alarm", "not-read"
RANK = {OK: 0, WARN: 1, ALARM: 2, NOT_READ: 3}
MAX_VALUE = 1e12  # no sensor of a substation reads more
MIN_RISE_K = 10.0  # below this rise over ambient, δ says nothing: ΔT grades (DL/T 664)
BASELINE_OF = 5  # the last good readings a baseline is the median of
# (kind) -> (how the change is measured, warn at, alarm at)
TREND = {"temperature": ("rise K", 10.0, 20.0), "pressure": ("fall %", 5.0, 10.0), "current": ("rise %", 50.0, 100.0),
         "level": ("change %", 20.0, None), "count": ("change", 1.0, None)}


@dataclass(frozen=True)
class Reading:
    """What a robot reported for a point: ``value`` (a number, a position word, or None when it
    could not read it, ``reason`` saying why), its unit, who and when (Unix seconds)."""

    point: str
    value: object = None
    unit: str | None = None
    reason: str = ""
    robot: str = ""
    mission: str = ""
    at: float = 0.0
    attempt: int = 1
    action: str = ""  # the inspect action's id (each is taken once)


@dataclass(frozen=True)
class Check:
    """One rule applied: its verdict, its name, what it compared."""

    status: str
    rule: str
    inputs: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Grade:
    """A reading graded: the worst check decides (``rule``); ``text`` says it to a person."""

    point: str
    status: str
    value: object
    unit: str | None
    rule: str
    text: str
    checks: tuple[Check, ...] = ()

    def to_dict(self) -> dict:
        return {"point": self.point, "status": self.status, "value": self.value, "unit": self.unit, "rule": self.rule, "text": self.text,
                "checks": [{"status": c.status, "rule": c.rule, "inputs": c.inputs} for c in self.checks]}


def in_unit(measure, reading: Reading) -> tuple[object, str]:
    """(the reading's value in the point's unit, '') when it can be graded, else (None, why not)."""
    v = reading.value
    if v is None:
        return None, reading.reason or "no reading"
    if measure.kind == "position":
        if not isinstance(v, str) or v not in POSITIONS:
            return None, f"{str(v)[:40]!r} is no position word"
        if reading.unit not in (None, measure.unit):
            return None, f"unit {str(reading.unit)[:units.MAX_UNIT]!r}: a position reads a word ({measure.unit})"
        return v, ""
    if not _sensible(v):
        return None, f"{str(v)[:40]!r} is no reading a sensor gives"
    if reading.unit is None or reading.unit == measure.unit:
        return v, ""
    try:
        v = units.convert(v, str(reading.unit), measure.unit)
    except ValueError as exc:
        return None, str(exc)
    if not _sensible(v):
        return None, f"{reading.value:g} {units.shown(reading.unit)} is {v:g} {units.shown(measure.unit)}: no reading a sensor gives"
    return v, ""


def _sensible(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= MAX_VALUE


def grade(measure, reading: Reading, group: dict | None = None, ambient: float | None = None, history=()) -> Grade:
    """Grade ``reading`` of a point that measures ``measure`` (see the module docstring).
    ``group``: point id -> value of the other members of its group read this patrol;
    ``ambient``: the ambient temperature read this patrol; ``history``: its earlier good values,
    oldest first."""
    v, why = in_unit(measure, reading)
    if why:
        return Grade(reading.point, NOT_READ, _kept(reading.value), measure.unit,
                     "not read", f"not read: {why}", (Check(NOT_READ, "not read", {"reason": why}),))
    read = None if reading.unit is None or units.same(reading.unit, measure.unit) else (reading.value, reading.unit)  # (converted: as said)
    checks = [_limits(measure, v, read)]
    step = units.kelvin_step(measure.unit) if measure.kind == "temperature" else 1.0
    if measure.kind == "temperature" and group:
        checks.append(_group(v, group, ambient, step))
    trend = _history(measure, v, history, step)
    if trend is not None:
        checks.append(trend)
    # the worst check decides; of equals, the limits speak for a warning or an alarm, the last
    # (most telling) check for an ok
    worst = max(enumerate(checks), key=lambda ic: (RANK[ic[1].status], -ic[0] if ic[1].status != OK else ic[0]))[1]
    return Grade(reading.point, worst.status, v, measure.unit, worst.rule, _say(measure, v, worst, read), tuple(checks))


def _kept(v):
    """What of a value not read is worth keeping: a finite number of a sensor's range, or a short word."""
    if isinstance(v, str):
        return v[:40]
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= MAX_VALUE:
        return v
    return None


def _limits(measure, v, read=None) -> Check:
    if measure.kind == "position":
        ok = v == measure.expect
        return Check(OK if ok else ALARM, "position as expected" if ok else "position not as expected", {"expect": measure.expect, "value": v})
    said = {"read": read[0], "read unit": read[1]} if read else {}
    for limit, status, above in ((measure.alarm, ALARM, True), (measure.alarm_below, ALARM, False),
                                 (measure.warn, WARN, True), (measure.warn_below, WARN, False)):
        if limit is not None and ((v > limit) if above else (v < limit)):
            name = ("alarm" if status == ALARM else "warn") + ("" if above else "_below")
            return Check(status, f"{'over' if above else 'under'} its {name} ({limit:g} {units.shown(measure.unit)})", {name: limit, "value": v, **said})
    limits = {k: getattr(measure, k) for k in ("warn", "alarm", "warn_below", "alarm_below") if getattr(measure, k) is not None}
    return Check(OK, "within its limits" if limits else "no limits", {**limits, "value": v, **said})


def _group(v: float, group: dict, ambient: float | None, step: float = 1.0) -> Check:
    """The comparison with similar components (NETA ΔT, or DL/T 664 δ with an ambient);
    ``step``: kelvin per degree of the point's unit (the standards' thresholds are kelvin)."""
    ref = statistics.median(group.values())
    dt = v - ref
    inputs = {"value": v, "group median": ref, "members": dict(sorted(group.items())), "delta_t": round(dt, 3)}
    dt *= step
    if step != 1.0:
        inputs["delta_t K"] = round(dt, 3)
    if ambient is not None:
        rise = (v - ambient) * step
        inputs["ambient"] = ambient
        if rise >= MIN_RISE_K:
            delta = dt / rise
            inputs["delta"] = round(delta, 4)
            if delta >= 0.95:
                return Check(ALARM, "DL/T 664 δ ≥ 95 %: critical defect", inputs)
            if delta >= 0.80:
                return Check(ALARM, "DL/T 664 δ ≥ 80 %: serious defect", inputs)
            if delta >= 0.35:
                return Check(WARN, "DL/T 664 δ ≥ 35 %: general defect", inputs)
            return Check(OK, "DL/T 664 δ under 35 %", inputs)
        inputs["note"] = f"rise over ambient {rise:.1f} K under {MIN_RISE_K:g} K: too small for δ, graded by ΔT"
    if dt > 15.0:
        return Check(ALARM, "NETA ΔT > 15 °C among similar components: repair immediately", inputs)
    if dt >= 4.0:
        return Check(WARN, "NETA ΔT 4-15 °C among similar components: repair as time permits", inputs)
    if dt >= 1.0:
        return Check(OK, "NETA ΔT 1-3 °C among similar components: possible deficiency, investigate", inputs)
    return Check(OK, "NETA ΔT under 1 °C among similar components", inputs)


def _history(measure, v, history, step: float = 1.0) -> Check | None:
    if measure.kind == "position" or not history:
        return None
    base = statistics.median(list(history)[-BASELINE_OF:])
    how, warn, alarm = TREND[measure.kind]
    if how == "rise K":
        change = (v - base) * step
    elif how == "change":
        change = abs(v - base)
    else:
        if base == 0:
            return None
        change = 100.0 * {"fall %": base - v, "rise %": v - base, "change %": abs(v - base)}[how] / abs(base)
    inputs = {"value": v, "baseline": base, "of": len(list(history)[-BASELINE_OF:]), how: round(change, 3)}
    if alarm is not None and change >= alarm:
        return Check(ALARM, f"{how.split()[0]} of {change:.1f}{how.split()[1] if ' ' in how else ''} from its baseline (alarm at {alarm:g})", inputs)
    if change >= warn:
        return Check(WARN, f"{how.split()[0]} of {change:.1f}{how.split()[1] if ' ' in how else ''} from its baseline (warn at {warn:g})", inputs)
    return Check(OK, "steady against its baseline", inputs)


def _say(measure, v, check: Check, read=None) -> str:
    what = f"reads {v}" if measure.kind == "position" else f"{v:g} {units.shown(measure.unit)}"
    if read:
        what += f" (read {read[0]:g} {units.shown(read[1])})"
    return f"{what}: {check.rule}"


def worst(statuses) -> str:
    return max(statuses, key=lambda s: RANK[s], default=OK)


def finding_doc(f: dict) -> dict:
    """A stored finding as requesters see it (its number as ``F<n>``): ``patrol alarms``, a site's status."""
    return {**f, "id": f"F{f['id']}"}
