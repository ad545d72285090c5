"""The audit of a record's readings, pure: every reading recorded on ``patrol/readings`` must be
what its robot's state carried for that inspection (the first state of that robot that reports
the action done: matched by robot and actionId, whose order part names the robot's order, so
that records whose robots' orders shared one id audit too), and its grade what
``grading.grade`` gives for the point's measure, with the inputs the grade recorded (the
group's readings, the ambient, the baseline). A point the service marked not read without an
inspection (its robot lost, the mission cancelled, no way to it) must be graded not-read.
A fault names the point, the attempt and what differs."""

from __future__ import annotations

import json

from mission.results.grading import NOT_READ, Reading, grade
from mission.results.ledger import reading_of
from mission.site.units import shown


def regraded(contents, measures: dict, readings_topic: str = "patrol/readings") -> list[str]:
    """Faults of the record's readings (see the module docstring); ``measures``: point id ->
    its MeasureConfig (or None) in the recorded site file."""
    from transport.keys import parse_robot_key

    done: dict = {}  # (robot, action id) -> (status, resultDescription) as the first state of that robot reporting it done said
    faults: list[str] = []
    for topic, _s, _t, data in contents.messages:
        key = parse_robot_key(topic)
        if key is not None and key[2] == "state":
            try:
                st = json.loads(data)
            except ValueError:
                continue
            for a in st.get("actionStates") or ():
                if isinstance(a, dict) and a.get("actionType") == "inspect" and a.get("actionStatus") in ("FINISHED", "FAILED"):
                    done.setdefault((key[1], a.get("actionId")), (a["actionStatus"], a.get("resultDescription")))
            continue
        if topic != readings_topic:
            continue
        try:
            doc = json.loads(data)
            point, g = doc["point"], doc["grade"]
            what = f"{point} (attempt {doc['attempt']})"
        except (ValueError, KeyError, TypeError):
            faults.append("a reading record that is not a reading")
            continue
        if not doc.get("action"):  # (an outcome the service gave: no inspection to compare with)
            if g.get("status") != NOT_READ:
                faults.append(f"{what}: recorded {g.get('status')} with no inspection by a robot")
            continue
        said = done.get((doc.get("robot", ""), doc.get("action")))
        if said is None:
            faults.append(f"{what}: no state of its robot reports inspection {doc.get('action')!r} done")
            continue
        carried = reading_of(point, said[0], said[1], doc.get("robot", ""), "", 0.0, doc["attempt"])
        if (carried.value, carried.unit) != (doc.get("value"), doc.get("unit")):
            faults.append(f"{what}: recorded {doc.get('value')!r} {doc.get('unit') or ''}, the robot's state carried {carried.value!r}")
            continue
        m = measures.get(point)
        if m is None:
            continue
        inputs = {k: v for c in g.get("checks", ()) for k, v in c.get("inputs", {}).items()}
        again = grade(m, Reading(point, carried.value, carried.unit, carried.reason), group=inputs.get("members") or None,
                      ambient=inputs.get("ambient"), history=[inputs["baseline"]] if "baseline" in inputs else ())
        if again.status != g.get("status") or not _same_rule(g.get("rule"), again.rule, m):
            faults.append(f"{what}: graded {g.get('status')} ({g.get('rule')}), the rules give {again.status} ({again.rule})")
    return faults


def _same_rule(recorded, rule: str, measure) -> bool:
    """Is the ``recorded`` rule ``rule``? Records written before units were shown as people
    write them (0.2.0) spelled a limit's unit as the site file does: 'over its alarm (100 degC)'."""
    return recorded == rule or recorded == rule.replace(f" {shown(measure.unit)})", f" {measure.unit})")
