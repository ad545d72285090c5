"""When a robot refuses or goes silent: refusals re-planned or handed over, the grace period before a robot is lost, re-assignment, the way home.

A part of ``MissionService`` (``mission.service``); it works on the service's own state."""

from __future__ import annotations

import threading

from mission.plan import Start, plan_site
from mission.service.common import log
from planner import ConfigError, PlanningError


class Faults:
    """When a robot refuses or goes silent (see the module docstring)."""

    MAX_UPDATE_RETRIES = 3  # refused updates re-planned from where the robot is, before it is given up

    def _on_refused(self, mission_id: str, robot_id: str, update_id: int, kind: str, why: str) -> None:
        """A robot refused its order or an update: logged, recorded, and the mission goes on. A
        refused first order (the robot did not take the mission) hands its points to the others;
        a refused update is planned again from the robot's real next node."""
        log.warning("%s refused mission %s update %d: %s: %s", robot_id, mission_id, update_id, kind, why)
        with self.lock:
            mlog = self.logs.get(mission_id)
            if mlog is not None:
                mlog.event("order refused", robot_id, f"orderUpdateId {update_id}: {kind}: {why}")
            retry = update_id > 0 and len(self.progress[robot_id].refusals) <= self.MAX_UPDATE_RETRIES
            own = self._outstanding([robot_id])
        if retry:
            try:
                self.replan(mission_id, own, [robot_id])
                return
            except (ConfigError, PlanningError) as exc:
                log.warning("mission %s: the refused update of %s cannot be planned again: %s", mission_id, robot_id, exc)
        self._drop(mission_id, robot_id, f"refused its order ({kind}: {why})")

    def _drop(self, mission_id: str, robot_id: str, why: str) -> None:
        """Take a robot out of a running mission (it refused it): its cached order is cleared, so
        it never drives it later, and its points go to the mission's other robots."""
        with self.lock:
            prog = self.progress[robot_id]
            if prog.order_id != mission_id or prog.finished or prog.lost:
                return
            prog.lost, prog.dropped = True, why
            self._save(robot_id)
            self._clear_order(robot_id)
        self._reassign(mission_id, robot_id, home=False)

    def _clear_order(self, robot_id: str) -> None:
        """Clear the cached order and trajectory of a robot whose part is over: a robot that
        (re)joins later must never be given a finished order to drive again."""
        for pub in self.publishers[robot_id]:
            pub.delete()

    def _on_alive(self, sample) -> None:
        serial = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            prog = self.progress.get(serial)
            if prog is None:
                return
            prog.alive = str(sample.kind).endswith("PUT")
            if prog.alive:
                self._cancel_loss(serial)
                if prog.lost and not prog.finished and not prog.dropped:  # back: it follows its current order again
                    prog.lost = False
                    self._save(serial)
                    if prog.order_id in self.logs:
                        self.logs[prog.order_id].event("robot back", serial, "liveliness regained")
            elif prog.order_id and not prog.finished and not prog.lost and serial not in self._loss_timers:
                # a lost link or a lost robot? wait: a router restart takes every token away at once
                timer = threading.Timer(self.lost_grace_s, self._lost, args=(serial,))
                timer.daemon = True
                self._loss_timers[serial] = timer
                timer.start()
                if prog.order_id in self.logs:
                    self.logs[prog.order_id].event("robot silent", serial, f"liveliness lost; lost after {self.lost_grace_s:g} s unless it comes back")
            self.lock.notify_all()
        log.info("robot %s %s", serial, "is online" if prog.alive else "is gone (liveliness lost)")

    def _cancel_loss(self, serial: str) -> None:
        timer = self._loss_timers.pop(serial, None)
        if timer is not None:
            timer.cancel()
            log.info("robot %s is back within the grace period", serial)

    def _lost(self, serial: str) -> None:
        """The grace period has passed with neither liveliness nor a state: the robot is lost."""
        with self.lock:
            if self._loss_timers.pop(serial, None) is None or self._closed.is_set():
                return
            prog = self.progress[serial]
            if prog.alive or prog.finished or prog.lost or not prog.order_id:
                return
            prog.lost = True
            self._save(serial)
            mission_id = prog.order_id
            if mission_id in self.logs:
                self.logs[mission_id].event("robot lost", serial, f"no liveliness and no state for {self.lost_grace_s:g} s")
            self.lock.notify_all()
        log.warning("robot %s lost (no liveliness and no state for %g s)", serial, self.lost_grace_s)
        self._reassign(mission_id, serial)

    def _reassign(self, mission_id: str, lost: str, home: bool = True) -> None:
        try:
            with self.lock:
                plan = self.plans[mission_id]
                others = [rp.robot.id for rp in plan.robots if rp.robot.id != lost and not self.progress[rp.robot.id].lost]
                gone = self.progress[lost].dropped or "lost"
            if not others:
                self._incomplete(mission_id, f"robot {lost} {gone} and no other robot to take its points")
                return
            self.replan(mission_id, "all", others)  # 'all': every point of the mission not yet reached
            log.info("mission %s: robot %s %s, its remaining points handed to %s", mission_id, lost, gone, ", ".join(others))
        except (ConfigError, PlanningError) as exc:
            self._incomplete(mission_id, f"robot {lost} {gone} and its points could not be re-assigned: {exc}")
            return
        if home:
            self._send_home(mission_id, lost)

    def _incomplete(self, mission_id: str, why: str) -> None:
        """The mission cannot be completed: say why, and end it once its robots are done or gone."""
        log.warning("mission %s: %s; mission incomplete", mission_id, why)
        with self.lock:
            self.incomplete[mission_id] = why
            self._close_if_done(mission_id)

    def _send_home(self, mission_id: str, robot_id: str) -> None:
        """The current order of a robot whose points went to others: from its next node straight
        home (an update it takes if it comes back, the same way as any update)."""
        with self.lock:
            prog = self.progress[robot_id]
            st = prog.last_state
            if st is None or st.orderId != mission_id or not st.nodeStates:
                return
            nxt = st.nodeStates[0]
            pos = nxt.nodePosition
            start = Start(nxt.nodeId, nxt.sequenceId, (pos.x, pos.y, pos.theta or 0.0))
        try:
            plan = plan_site(self.site, points=[], robots=[robot_id], starts={robot_id: start}, mission_id=mission_id)
        except (ConfigError, PlanningError) as exc:
            log.warning("mission %s: no way home for %s: %s", mission_id, robot_id, exc)
            return
        self.dispatch(plan, update=True)
        log.info("mission %s: %s told to go home when it comes back", mission_id, robot_id)
