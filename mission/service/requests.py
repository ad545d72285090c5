"""Mission requests: the bounded queue Zenoh's thread feeds, the worker that plans, busy robots, scheduled and queued patrols.

A part of ``MissionService`` (``mission.service``); it works on the service's own state."""

from __future__ import annotations

import json
import queue
import time

from mission.plan import Plan, plan_site
from mission.service.common import REQUEST_QUEUE, log, parse_request
from planner import ConfigError, PlanningError
from transport.errors import TransportError
from transport.messages import timestamp


class Requests:
    """Mission requests (see the module docstring)."""

    def handle(self, payload: bytes, waited_s: float = 0.0) -> dict:
        """Plan and dispatch one request that waited ``waited_s`` in the queue; returns the
        reply document. One whose caller has given up (``timeout_s`` passed) is not carried out."""
        req = parse_request(payload)
        if waited_s > req.get("timeout_s", float("inf")):
            self.counts["expired"] += 1
            raise TransportError(f"mission request: dropped unplanned: it waited {waited_s:.1f} s, longer than its caller's "
                                 f"timeout_s {req['timeout_s']:g}")
        if "mission_id" in req:
            plan = self.replan(req["mission_id"], req["points"], req["robots"])
        else:
            busy = self.busy(req["robots"])
            if busy:
                raise PlanningError("robots busy: " + ", ".join(f"{r} is out on mission {m}" for r, m in sorted(busy.items()))
                                    + "; change that mission (patrol request --mission "
                                    + sorted(busy.values())[0] + " ...), or ask again when it is done")
            plan = plan_site(self.site, points=req["points"], robots=req["robots"], label=f"dispatch {timestamp(self.clock())}")
            self.dispatch(plan)
        return self.summary(plan)

    def _robot_ids(self, robots) -> list[str]:
        """'all' or a list of ids, as ids."""
        return [r.id for r in self.site.config.robots] if robots == "all" else list(robots)

    def busy(self, robots) -> dict:
        """Robot id -> the mission it is out on, for those of ``robots`` ('all' or ids) that are."""
        ids = self._robot_ids(robots)
        with self.lock:
            return {r: self.progress[r].order_id for r in ids
                    if r in self.progress and self.progress[r].order_id and not self.progress[r].finished and not self.progress[r].lost}

    def run_scheduled(self, run) -> None:
        """Plan and dispatch one scheduled patrol (mission.schedule.Run), or queue it while its
        robots are out on an earlier mission; failures are logged."""
        busy = self.busy(run.request["robots"])
        if busy:
            with self.lock:
                self.queued.append(run)
            if self.state is not None:
                self.state.schedule_run(self.site.config.site, run.key, "queued", self.clock())
            log.info("scheduled patrol %s queued: %s", run.key, ", ".join(f"{r} is out on {m}" for r, m in sorted(busy.items())))
            return
        try:
            plan = plan_site(self.site, points=run.request["points"], robots=run.request["robots"], label=f"schedule {run.key}")
            self.dispatch(plan)
            if self.state is not None:
                self.state.schedule_run(self.site.config.site, run.key, "dispatched", self.clock(), plan.mission_id)
            log.info("scheduled patrol %s dispatched as %s", run.key, plan.mission_id)
            for u in plan.limits.get("unserved", []):
                log.warning("scheduled patrol %s: point %s not served: %s", run.key, u["id"], u["reason"])
        except (ConfigError, PlanningError) as exc:
            if self.state is not None:
                self.state.schedule_run(self.site.config.site, run.key, f"failed: {exc}"[:500], self.clock())
            log.warning("scheduled patrol %s not dispatched: %s", run.key, exc)

    def _run_queued(self) -> None:
        """Dispatch the queued patrols whose robots are back, in the order they were due."""
        with self.lock:
            ready = [run for run in self.queued if not self.busy(run.request["robots"])]
            taken: set = set()
            start = []
            for run in ready:  # two queued patrols sharing a robot: the earlier one goes first
                robots = set(self._robot_ids(run.request["robots"]))
                if robots & taken:
                    continue
                taken |= robots
                start.append(run)
            self.queued = [run for run in self.queued if run not in start]
        for run in start:
            self.run_scheduled(run)

    def summary(self, plan: Plan) -> dict:
        return {
            "mission_id": plan.mission_id,
            "robots": [
                {"robot": rp.robot.id, "order_id": plan.mission_id, "stops": list(rp.stop_ids), "length_m": rp.length_m,
                 "duration_s": rp.duration_s}
                for rp in plan.robots
            ],
            "unserved": plan.limits.get("unserved", []),
        }

    def _on_query(self, query) -> None:
        """Zenoh's thread: enqueue the request, or refuse it at once when the queue is full."""
        try:
            self.requests.put_nowait((time.monotonic(), query))
        except queue.Full:
            self.counts["requests"] += 1
            self.counts["errors"] += 1
            query.reply_err(json.dumps({"error": f"the service is busy: {REQUEST_QUEUE} requests wait already; ask again later"}))
            query.drop()

    def _serve(self) -> None:
        while not self._closed.is_set():
            try:
                queued_at, query = self.requests.get(timeout=0.2)
            except queue.Empty:
                continue
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self.counts["requests"] += 1
            try:
                reply = self.handle(payload, time.monotonic() - queued_at)
                query.reply(query.key_expr, json.dumps(reply))
            except (ConfigError, PlanningError, TransportError) as exc:
                self.counts["errors"] += 1
                log.warning("request refused: %s", exc)
                # the site's name, not where its file lies on the server
                query.reply_err(json.dumps({"error": str(exc).replace(str(self.site.path), f"site {self.site.config.site}")}))
            except Exception as exc:  # a bug must not stop the service
                self.counts["errors"] += 1
                log.exception("request failed")
                query.reply_err(json.dumps({"error": f"internal error: {exc}"}))
            finally:
                query.drop()
