"""Paths found blocked at run time: the service's queryable ``patrol/{site}/blockages``.

A request is ``{"add": {"id", "polygon": [[x, y], ...], "reason"}}``, ``{"clear": "<id>"}`` or
``{}`` (list). Adding one stores it (it lasts until cleared, across restarts), notes it in
every running mission's record, and re-plans every running robot whose route still to drive
enters it: an order update stitched at the robot's next node, around the blockage; points it
cuts off are left out and reported. Every later plan (requested, scheduled, re-planned) keeps
out of the active blockages; they enter its request, so an audit re-plans them too.
"""

from __future__ import annotations

import json
import re
import threading

from mission.site.loading import spare_clearances, usable_blockages
from mission.errors import ConfigError, PlanningError, RequestError
from mission.service import core as c
from mission.service.common import ServiceStopping, log, operator_event, operator_of
from planner.polygons import MAX_POINTS, problem
from transport.messages import decode_json

_ID = re.compile(r"[A-Za-z0-9_.:-]{1,64}")


def parse_blockage_request(payload: bytes, bounds=None) -> tuple[str, object]:
    """("list", None), ("clear", id) or ("add", (id, polygon, reason)); RequestError names what
    is wrong. ``bounds``: the map's (x_min, y_min, x_max, y_max): a polygon must lie on it."""
    data = decode_json(payload, "blockages request") if payload else {}
    if isinstance(data, dict):
        data = {k: v for k, v in data.items() if k != "by"}  # (who asks: operator_of)
    if not isinstance(data, dict) or len(data) > 1 or (data and next(iter(data)) not in ("add", "clear")):
        raise RequestError('blockages request: must be {} (list), {"add": {"id", "polygon", "reason"}} or {"clear": "<id>"}')
    if not data:
        return "list", None
    if "clear" in data:
        if not isinstance(data["clear"], str) or not _ID.fullmatch(data["clear"]):
            raise RequestError("blockages request: clear must name a blockage id")
        return "clear", data["clear"]
    add = data["add"]
    if not isinstance(add, dict) or set(add) - {"id", "polygon", "reason"} or "id" not in add or "polygon" not in add:
        raise RequestError('blockages request: add must be {"id": ..., "polygon": [[x, y], ...], "reason": ...}')
    if not isinstance(add["id"], str) or not _ID.fullmatch(add["id"]):
        raise RequestError("blockages request: add.id must be 1-64 letters, digits or _.:-")
    poly = add["polygon"]
    if not isinstance(poly, list) or len(poly) > MAX_POINTS or not all(
            isinstance(v, list) and len(v) == 2 and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v) for v in poly):
        raise RequestError("blockages request: add.polygon must be a list of [x, y] points (metres)")
    why = problem(poly, bounds)
    if why:
        raise RequestError(f"blockages request: add.polygon {why}")
    reason = add.get("reason", "")
    if not isinstance(reason, str):
        raise RequestError("blockages request: add.reason must be text")
    return "add", (add["id"], tuple((float(x), float(y)) for x, y in poly), reason[:500])


class Blockages:
    """The active blockages of one service (``mission.service.MissionService``)."""

    def __init__(self, service):
        self.service = service
        self.active: dict[str, tuple[tuple, str]] = {}  # id -> (polygon, reason)
        self.left_out: dict[str, str] = {}  # id -> why: stored ones no plan can keep out of (an operator may still clear them)
        if service.state is not None:  # (a stored one no plan can keep out of is named and left out: the service starts)
            stored = [(b["id"], b["polygon"], b["reason"]) for b in service.state.blockages(service.site.config.site)]
            _good, bad = usable_blockages(service.site, [(i, p) for i, p, _r in stored])
            for ident, why in bad:
                self.left_out[ident] = why
                log.error("ALARM blockage %s in the state file cannot be planned around and is left out: polygon %s "
                          "(patrol unblock %s removes it)", ident, why, ident)
            for ident, poly, reason in stored:
                if ident not in dict(bad):
                    self.active[ident] = (tuple(tuple(v) for v in poly), reason)
        self.spare()
        from planner.distances import warm

        threading.Thread(target=warm, name="cost matrix kernels", daemon=True).start()  # (not compiled at the first blockage)

    def spare(self) -> None:
        """The site's maps' clearances copied ahead for the next blockage, on a thread of their
        own (``mission.site.loading.spare_clearances``: the copy is not made while the robots
        wait); called at the start and after each plan dispatched (one may have used them)."""
        threading.Thread(target=spare_clearances, args=(self.service.site,), name="spare clearances", daemon=True).start()

    def current(self) -> tuple:
        """(id, polygon) of every active blockage, by id: what plans keep out of."""
        with self.service.lock:  # (added from the request worker and from robots' reports)
            return tuple((b, poly) for b, (poly, _r) in sorted(self.active.items()))

    def listing(self) -> list[dict]:
        with self.service.lock:
            return [{"id": b, "polygon": [list(v) for v in poly], "reason": r} for b, (poly, r) in sorted(self.active.items())]

    def handle(self, payload: bytes, waited_s: float = 0.0) -> dict:
        svc = self.service
        kind, arg = parse_blockage_request(payload, svc.site.grid.world_bounds)
        by = operator_of(payload, "blockages request")
        if by and kind != "list":
            with svc.lock:
                running = [m for m in svc.core.plans if m not in svc.core.ended]
            operator_event(svc, running, "", f"{by}: blockage {arg if kind == 'clear' else arg[0]} "
                           + ("cleared" if kind == "clear" else f"added ({arg[2] or 'no reason given'})"))
        updated, unserved = [], []
        cleared = None
        if kind == "clear" and arg in self.left_out:  # (one set aside at start: its row goes)
            why = self.left_out.pop(arg)
            if svc.state is not None:
                svc.state.blockage_cleared(svc.site.config.site, arg)
            log.info("blockage %s cleared (it was left out: polygon %s)", arg, why)
            return {"blockages": self.listing(), "updated": [], "unserved": [], "cleared": {"id": arg, "reason": f"left out: {why}"}}
        if kind == "clear":
            with svc.lock:
                if arg not in self.active:
                    raise RequestError(f"blockages request: no active blockage {arg!r}")
                poly, why = self.active.pop(arg)
                cleared = {"id": arg, "reason": why}
                if arg.startswith("lost-"):  # an operator frees the space a lost robot held: the others may pass there
                    robot = arg.removeprefix("lost-")
                    mission = svc.core.mission_of(robot)
                    if mission:
                        svc.core.passage.free(mission, robot)
                    cleared["robot"] = robot
                svc.recorder.blockages(self.current())
            if svc.state is not None:
                svc.state.blockage_cleared(svc.site.config.site, arg)
            log.info("blockage %s cleared%s", arg, f" ({why})" if why else "")
            with svc.lock:
                svc.apply(svc.core.passage.cleared(arg))
        elif kind == "add":
            ident, poly, reason = arg
            with svc.lock:
                self.active[ident] = (poly, reason)
                svc.recorder.blockages(self.current())
            if svc.state is not None:
                svc.state.blockage_added(svc.site.config.site, ident, poly, reason, svc.clock())
            log.warning("blockage %s added: %s", ident, reason or "no reason given")
            updated, unserved = self._replan_around(ident, poly, reason)
        reply = {"blockages": self.listing(), "updated": updated, "unserved": unserved}
        if cleared is not None:
            reply["cleared"] = cleared
        return reply

    def reserve(self, d) -> None:
        """A lost robot's space (``core.Reserve``) becomes the blockage ``lost-<robot>``: the
        re-plan that hands its points over (which follows) keeps out of it."""
        svc = self.service
        ident = f"lost-{d.robot}"
        with svc.lock:
            self.active[ident] = (d.polygon, d.text)
            svc.recorder.blockages(self.current())
            mlog = svc.recorder.of(d.mission)
            if mlog is not None:
                mlog.event("space reserved", d.robot, f"{ident}: {d.text}")
        if svc.state is not None:
            svc.state.blockage_added(svc.site.config.site, ident, d.polygon, d.text, svc.clock())
        log.warning("%s", d.text)

    def unreserve(self, robot: str) -> None:
        """The robot is seen again: its reserved space is free."""
        svc = self.service
        ident = f"lost-{robot}"
        with svc.lock:
            if self.active.pop(ident, None) is None:
                return
            svc.recorder.blockages(self.current())
        if svc.state is not None:
            svc.state.blockage_cleared(svc.site.config.site, ident)
        log.info("%s is seen again: %s cleared", robot, ident)

    def reported(self, d) -> None:
        """A robot found its path blocked (``core.Blocked``): the polygon becomes a blockage."""
        svc = self.service
        log.warning("mission %s: %s reports its path blocked by %s", d.mission, d.robot, d.polygon)
        with svc.lock:
            n = 1 + sum(1 for b in self.active if b.startswith(f"{d.robot}-"))
        payload = {"add": {"id": f"{d.robot}-{n}", "polygon": [list(v) for v in d.polygon], "reason": f"reported by {d.robot} on {d.mission}"}}
        try:
            reply = self.handle(json.dumps(payload).encode())
            log.info("blockage %s-%d from %s: %d robots re-planned", d.robot, n, d.robot, len(reply["updated"]))
        except ServiceStopping:
            raise  # (no bug: the service stops, its caller says so)
        except Exception:  # a bug must not stop the service
            log.exception("the blockage %s reported could not be added", d.robot)

    def _replan_around(self, ident: str, poly, reason: str) -> tuple[list, list]:
        """Re-plan every running robot whose remaining route enters the new blockage."""
        svc = self.service
        with svc.lock:
            entering = c.entering(svc.core, poly)
            for mission in svc.core.plans:
                mlog = svc.recorder.of(mission)
                if mlog is not None:
                    robots = ", ".join(entering.get(mission, ())) or "none"
                    mlog.event("blockage added", "", f"{ident}: {[list(v) for v in poly]} {reason}; robots re-planned: {robots}")
        updated, unserved = [], []
        for mission, robots in sorted(entering.items()):
            with svc.lock:
                points = svc.core.outstanding(robots)
            try:
                plan = svc.dispatcher.replan(mission, points, list(robots))
            except (ConfigError, PlanningError, RequestError) as exc:
                log.warning("mission %s: could not be re-planned around blockage %s: %s", mission, ident, exc)
                unserved.append({"mission_id": mission, "id": "", "reason": f"not re-planned: {svc.public(str(exc))}"})
                with svc.lock:  # it never drives through: each robot stops before it (or where it is)
                    for rid in robots:
                        decisions, left = svc.core.passage.stop_before(mission, rid, ident, poly)
                        svc.apply(decisions)
                        unserved += [{"mission_id": mission, "id": p, "reason": f"behind blockage {ident}, no way around it"} for p in left]
                continue
            with svc.lock:
                for rp in plan.robots:
                    updated.append({"robot": rp.robot.id, "order_id": svc.core.progress[rp.robot.id].order_id, "order_update_id": svc.core.progress[rp.robot.id].update_id})
                mlog = svc.recorder.of(mission)
                for u in plan.limits.unserved:
                    unserved.append({"mission_id": mission, "id": u.id, "reason": u.reason})
                    log.warning("mission %s: point %s left out: %s", mission, u.id, u.reason)
                    if mlog is not None:
                        mlog.event("point left out", "", f"{u.id}: {u.reason}")
        return updated, unserved

