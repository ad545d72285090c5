"""The robots' orders and trajectories as the service publishes them over Zenoh.

Each robot has a cached publisher (late joiners get the latest) on its ``order`` key and one on
its ``trajectory`` key. ``publish`` sends each robot its current order as its progress in the
core says (from which node, released how far, with at most the site's ``link.horizon_nodes``
past its base), unless it is stale or withheld (``mission.service.trust``), and writes it into
the mission's record. The trajectory goes once per route (``mission.vda.releases``): with a
dispatch or a route update (a new robot plan), and again with a resend (a robot that ignores
a route it drives already); a base extended comes without one, and the cache keeps
the route's trajectory, which a late joiner takes with the cached order; ``clear`` deletes a
robot's cached order, so that one that (re)joins later never drives a finished order. Every
message the service sends counts on one VDA 5050 headerId (``next_header``), kept in the state
file across restarts.
"""

from __future__ import annotations

from mission.service.common import log
from mission.vda.orders import order_message, trajectory_message
from transport.keys import robot_key
from transport.messages import encode, timestamp
from transport.zenoh import cached_publisher


class Outbox:
    """The order side of one ``MissionService``: its publishers and headerIds."""

    def __init__(self, service):
        self.service = service
        self.header_id = 0  # (without a state file: counted here)
        self.routes: dict = {}  # robot -> (mission, robot plan, orderUpdateId): the route its last trajectory carried
        self.publishers = {r.id: (cached_publisher(service.session, robot_key(r.manufacturer, r.id, "order")),
                                  cached_publisher(service.session, robot_key(r.manufacturer, r.id, "trajectory")))
                           for r in service.site.config.robots}

    def publish(self, mission_id: str, sent, ids: dict, kind: str) -> None:
        """Publish each robot's current order (as its progress says: from which node, released how far)."""
        svc = self.service
        if svc.closing:
            return
        for rp in sent:
            with svc.lock:
                if svc.core.progress[rp.robot.id].mission != mission_id:  # (a resend of a mission the robot has left: stale)
                    continue
                if ids[rp.robot.id] < svc.core.progress[rp.robot.id].update_id:  # (a resend overtaken by a later update: stale)
                    log.info("%s %s update %d to %s not sent: update %d is out", kind, mission_id, ids[rp.robot.id], rp.robot.id,
                             svc.core.progress[rp.robot.id].update_id)
                    continue
                why = svc.core.trust.withheld(rp.robot.id)
                if why:  # (sent once the doubt is over: core.trust.send_again)
                    log.warning("%s %s update %d to %s withheld: %s", kind, mission_id, ids[rp.robot.id], rp.robot.id, why)
                    svc.recorder.write(mission_id, lambda m, rp=rp: m.event("withheld", rp.robot.id, why))
                    continue
                prog = svc.core.progress[rp.robot.id]
                through = prog.through if prog.through >= 0 else svc.core.passage.first_through(mission_id, rp, svc.clock())
                start = prog.from_node if prog.through >= 0 else 0
                route = self._route(mission_id, rp, ids[rp.robot.id], kind)
            stamp, site = timestamp(svc.clock()), svc.site.config.site
            traj = None if route is None else trajectory_message(rp, mission_id, route, self.next_header(), stamp, site)
            order = order_message(rp, mission_id, ids[rp.robot.id], self.next_header(), stamp, site, from_node=start, through=through,
                                  horizon=svc.site.config.link.horizon_nodes)
            order_pub, traj_pub = self.publishers[rp.robot.id]
            with svc.lock:
                svc.recorder.write(mission_id, lambda m, rp=rp, traj=traj, order=order: (
                    traj is not None and m.sent(robot_key(rp.robot.manufacturer, rp.robot.id, "trajectory"), traj),
                    m.sent(robot_key(rp.robot.manufacturer, rp.robot.id, "order"), order),
                    m.event(kind, rp.robot.id, f"orderUpdateId {ids[rp.robot.id]}")))
            try:
                if traj is not None:
                    traj_pub.put(encode(traj))
                order_pub.put(encode(order))
            except Exception:  # (the service closing under a thread that publishes: nothing to tell)
                if svc.closing:
                    return
                raise
            with svc.lock:  # (its acknowledgement is waited for from now)
                svc.core.published(rp.robot.id, mission_id, ids[rp.robot.id], svc.clock())
            log.info("%s %s update %d to %s: %d stops, %.0f m, %.0f s", kind, mission_id, ids[rp.robot.id], rp.robot.id,
                     len(rp.stop_ids), rp.length_m, rp.duration_s)

    def _route(self, mission_id: str, rp, update_id: int, kind: str) -> int | None:
        """The orderUpdateId to send the robot's route (its trajectory message) under with this
        order, or None: it has it. A new robot plan (a dispatch, a route update; the first send
        after the service started) goes with this update; a resend (not acknowledged, the robot
        back ONLINE, perhaps restarted, where no cache keeps it, as on MQTT) again under the id it
        came with; an extended base never."""
        rid = rp.robot.id
        known = self.routes.get(rid)
        if known is None or known[0] != mission_id or known[1] is not rp:
            self.routes[rid] = (mission_id, rp, update_id)
            return update_id
        return known[2] if kind != "extend" else None

    def next_header(self) -> int:
        """The next VDA 5050 headerId of a message the service sends (orders, instant actions)."""
        state = self.service.state
        if state is not None:
            return state.next_header_id()
        self.header_id += 1
        return self.header_id

    def clear(self, robot: str) -> None:
        """Delete the robot's cached order and trajectory: a robot that (re)joins later must never drive a finished order."""
        self.routes.pop(robot, None)
        for pub in self.publishers[robot]:
            pub.delete()

    def close(self) -> None:
        for pub in (p for pubs in self.publishers.values() for p in pubs):
            try:
                pub.undeclare()
            except Exception:
                pass
