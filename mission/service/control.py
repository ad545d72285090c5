"""Operator control: the service's queryable ``patrol/{site}/control``, and the VDA 5050 instant
actions it sends (``cancelOrder``, ``startPause``, ``stopPause``) on each robot's
``instantActions`` key.

A request is ``{"cancel": {"mission_id": ID, "robots": "all" | [ids]}}``, ``{"pause": {"robots":
[ids]}}`` or ``{"resume": {"robots": [ids]}}``. The core decides what to send
(``ServiceCore.cancel`` / ``pause`` / ``resume``); the reply comes once each robot's state shows
the outcome (cancelled and stopped, paused, going on) or after ``CONTROL_WAIT_S``:
``{"robots": [{"robot", "status", "detail"}]}`` with status ``cancelled``, ``paused``,
``running`` or ``pending`` (not confirmed yet: it still may be).
"""

from __future__ import annotations

import time

from mission.errors import PlanningError, RequestError
from mission.site.factsheets import problems
from mission.service.common import log, operator_event, operator_of
from mission.service.decisions import Instant
from transport.errors import TransportError
from transport.messages import Action, Factsheet, InstantActions, decode, decode_json, encode, timestamp
from transport.zenoh import late_joiner_subscriber, reliable_publisher, robot_key

CONTROL_WAIT_S = 10.0  # a control request is answered when the robots confirm, or after this long


MAX_ROBOT_IDS = 1000  # robots one control request may name


def parse_control_request(payload: bytes) -> tuple[str, str, object]:
    """(verb, mission id or "", robots) of a control request; RequestError names what is wrong."""
    data = decode_json(payload, "control request") if payload else None
    usage = ('control request: must be {"cancel": {"mission_id": ..., "robots": "all" | [ids]}}, '
             '{"pause": {"robots": [ids]}} or {"resume": {"robots": [ids]}}')
    if isinstance(data, dict):
        data = {k: v for k, v in data.items() if k != "by"}  # (who asks: operator_of)
    if not isinstance(data, dict) or len(data) != 1 or next(iter(data)) not in ("cancel", "pause", "resume"):
        raise RequestError(usage)
    verb, body = next(iter(data.items()))
    if not isinstance(body, dict) or set(body) - {"mission_id", "robots"}:
        raise RequestError(usage)
    robots = body.get("robots", "all" if verb == "cancel" else None)
    if not (robots == "all" and verb == "cancel") and not (isinstance(robots, list) and robots and all(isinstance(r, str) for r in robots)):
        raise RequestError(f"control request: {verb}.robots must be a list of robot ids" + (' or "all"' if verb == "cancel" else ""))
    mission = body.get("mission_id", "")
    if verb == "cancel" and (not isinstance(mission, str) or not mission):
        raise RequestError("control request: cancel.mission_id must name the mission")
    if verb != "cancel" and "mission_id" in body:
        raise RequestError(f"control request: {verb} takes robots, not a mission_id")
    if isinstance(robots, list):
        robots = list(dict.fromkeys(robots))  # (a robot named twice counts once)
        if len(robots) > MAX_ROBOT_IDS:
            raise RequestError(f"control request: {verb}.robots names {len(robots)} robots, more than the {MAX_ROBOT_IDS} allowed")
    return verb, mission, robots


class Control:
    """The control side of one ``MissionService``: instant actions out, factsheets in."""

    def __init__(self, service):
        self.service = service
        self.publishers = {r.id: reliable_publisher(service.session, robot_key(r.manufacturer, r.id, "instantActions"))
                           for r in service.site.config.robots}
        self.unfit: dict[str, str] = {}  # robot -> why its factsheet says it cannot do what the site asks
        self.factsheets = {}  # robot -> its last factsheet
        self.subscribers = [late_joiner_subscriber(service.session, robot_key(r.manufacturer, r.id, "factsheet"),
                                                   lambda sample, rid=r.id: self._on_factsheet(sample, rid)) for r in service.site.config.robots]

    def _on_factsheet(self, sample, robot: str) -> None:
        svc = self.service
        svc.received[str(sample.key_expr)] += 1
        try:
            fs = decode(Factsheet, sample.payload.to_bytes())
            if fs.serialNumber != robot:
                raise TransportError(f"Factsheet: the body names {fs.serialNumber}, the key is {robot}'s")
        except TransportError as exc:
            log.warning("factsheet of %s refused: %s", robot, exc)
            return
        why = "; ".join(problems(svc.site, robot, fs))
        with svc.lock:
            self.factsheets[robot] = fs
            if why:
                self.unfit[robot] = why
            else:
                self.unfit.pop(robot, None)
        if why:
            log.error("ALARM robot %s will get no orders: %s", robot, why)
        else:
            log.info("factsheet of %s: fits the site (speedMax %g m/s)", robot, fs.physicalParameters.speedMax)

    def check_fit(self, robot_ids) -> None:
        """PlanningError naming the site's key when a robot's factsheet says it cannot do what the site asks."""
        with self.service.lock:
            bad = [(rid, self.unfit[rid]) for rid in robot_ids if rid in self.unfit]
        if bad:
            raise PlanningError("refused by the vehicles' factsheets: " + "; ".join(why for _rid, why in bad))

    def send(self, d) -> None:
        """Carry out a ``core.Instant``: the actions to the robot, and into the mission's record."""
        svc = self.service
        r = svc.site.robot(d.robot)
        msg = InstantActions(headerId=svc.outbox.next_header(), timestamp=timestamp(svc.clock()), manufacturer=r.manufacturer, serialNumber=r.id,
                             actions=tuple(Action(actionType=kind, actionId=ident, blockingType="HARD") for kind, ident in d.actions))
        key = robot_key(r.manufacturer, r.id, "instantActions")
        svc.recorder.write(d.mission, lambda mlog: mlog.sent(key, msg))
        self.publishers[d.robot].put(encode(msg))
        log.info("instant actions to %s: %s", d.robot, ", ".join(f"{k} ({i})" for k, i in d.actions))

    def handle(self, payload: bytes, waited_s: float = 0.0) -> dict:
        svc = self.service
        verb, mission, robots = parse_control_request(payload)
        by = operator_of(payload, "control request")
        with svc.lock:
            op = svc.core.operator
            if verb == "cancel":
                decisions = op.cancel(mission, robots)
                chosen = [d.robot for d in decisions if isinstance(d, Instant)]
            else:
                decisions = op.pause(robots) if verb == "pause" else op.resume(robots)
                chosen = list(robots)
            svc.apply(decisions)
            if by:
                for rid in chosen:
                    operator_event(svc, [mission or svc.core.progress[rid].mission], rid, f"{by}: {verb} {rid}")
            deadline = time.monotonic() + CONTROL_WAIT_S
            while not all(self._done(verb, rid) for rid in chosen) and (left := deadline - time.monotonic()) > 0:
                svc.lock.wait(min(left, 0.2))
            return {"robots": [self._status(verb, rid) for rid in chosen]}

    def _done(self, verb: str, robot: str) -> bool:
        core = self.service.core
        if verb == "cancel":
            return not core.progress[robot].cancel
        return core.operator.is_paused(robot) == (verb == "pause")

    def _status(self, verb: str, robot: str) -> dict:
        core = self.service.core
        prog = core.progress[robot]
        if verb == "cancel":
            status = "cancelled" if prog.cancelled else ("pending" if prog.cancel else "not cancelled")
            return {"robot": robot, "status": status, "detail": prog.cancelled}
        if not self._done(verb, robot):
            return {"robot": robot, "status": "pending", "detail": f"its state does not show it {verb}d yet"}
        return {"robot": robot, "status": "paused" if verb == "pause" else "running", "detail": ""}

    def close(self) -> None:
        for p in (*self.subscribers, *self.publishers.values()):
            try:
                p.undeclare()
            except Exception:
                pass
