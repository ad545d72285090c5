"""What Zenoh delivers to the mission service from its robots: each robot's ``state``,
``visualization`` (its position between states) and ``connection`` on its exact key (with access control a robot is told only of subscribers to its
own keys) and the robots' liveliness tokens. Each sample is counted, decoded, handed to the core
under the service's lock and the decisions carried out (``MissionService.apply``); one that does
not decode is refused and recorded as such, and a bug in handling one never stops the service.
"""

from __future__ import annotations

from mission.service.common import log
from mission.service.decisions import Record, Refuse
from transport.errors import TransportError
from transport.keys import alive_pattern, parse_alive_key, robot_key
from transport.messages import Connection, State, Visualization, decode
from transport.zenoh import sample_connection, sample_is_put


class Inbox:
    """The subscriptions of one ``MissionService``: its robots' states, connections and liveliness."""

    def __init__(self, service):
        self.service = service
        session = service.session
        self.subscribers = []
        for r in service.site.config.robots:
            for topic, handler in (("state", self.on_state), ("visualization", self.on_visualization), ("connection", self.on_connection)):
                self.subscribers.append(session.declare_subscriber(robot_key(r.manufacturer, r.id, topic),
                                                                   lambda sample, rid=r.id, h=handler: h(sample, rid)))
        self.subscribers.append(session.liveliness().declare_subscriber(alive_pattern(), self.on_alive, history=True))

    def _heard(self, sample) -> tuple[str, bytes]:
        """A sample's key and payload, counted as received on that key (good or bad)."""
        key = str(sample.key_expr)
        self.service.received[key] += 1
        return key, sample.payload.to_bytes()

    def _take(self, sample, robot_id: str, model, judge, what: str, bad: str = "") -> None:
        """A message of ``model`` on ``robot_id``'s key: decoded, ``judge(msg, connection, now)``
        (under the service's lock) says what follows from it, recorded either way; one that does
        not decode is refused (and counted in ``counts[bad]``, if given), and a bug in judging
        it does not stop the service."""
        svc = self.service
        key, payload = self._heard(sample)
        try:
            msg = decode(model, payload)
        except TransportError as exc:
            msg, decisions = None, [Refuse(robot_id, str(exc))]
        with svc.lock:
            try:
                if msg is not None:
                    decisions = judge(msg, sample_connection(sample), svc.clock())
                elif bad:
                    svc.counts[bad] += 1
                svc.apply(decisions, key, payload, msg)
            except Exception:
                svc.counts["failures"] += 1
                log.exception("%s from %s not handled", what, robot_id)

    def on_state(self, sample, robot_id: str) -> None:
        """A state on ``robot_id``'s key: judged by the core (``ServiceCore.state``)."""
        svc = self.service

        def judge(st, connection, now):
            sent = svc.core.progress[robot_id].sent_at
            decisions = svc.core.state(robot_id, st, connection, now)
            p = svc.core.progress[robot_id]
            svc.lock.notify_all()  # (a route update waiting for the robots to answer their orders looks again)
            if sent is not None and p.sent_at is None and st.orderId == p.order_id and st.orderUpdateId >= p.update_id:
                for o in svc.observers:  # (the order echoed: the link's round trip, for the metrics)
                    o.acked(robot_id, now - sent)
            if p.last_state is st:
                svc.counts["states"] += 1
            elif any(isinstance(d, Refuse) for d in decisions):
                svc.counts["bad_states"] += 1
            return decisions

        self._take(sample, robot_id, State, judge, "state", bad="bad_states")

    def on_visualization(self, sample, robot_id: str) -> None:
        """A visualization on ``robot_id``'s key: its position taken by the core
        (``ServiceCore.visualization``), recorded as a state is."""
        svc = self.service

        def judge(vis, connection, now):
            sent = svc.core.progress[robot_id].sent_at
            decisions = svc.core.visualization(robot_id, vis, connection, now)
            if sent is not None and svc.core.progress[robot_id].sent_at is None:
                svc.lock.notify_all()  # (as for a state)
            if svc.core.progress[robot_id].visualized == (connection, vis.headerId):  # (its position taken)
                svc.counts["visualizations"] += 1
            return decisions

        self._take(sample, robot_id, Visualization, judge, "visualization")

    def on_connection(self, sample, robot_id: str) -> None:
        """A connection message on ``robot_id``'s key: recorded; an ONLINE one told to the core (``ServiceCore.online``)."""
        svc = self.service
        key, payload = self._heard(sample)
        try:
            msg = decode(Connection, payload)
            if msg.serialNumber != robot_id:
                raise TransportError(f"Connection: the body names {msg.serialNumber}, the key is {robot_id}'s")
        except TransportError as exc:
            with svc.lock:
                svc.apply([Refuse(robot_id, str(exc))], key, payload)
            return
        with svc.lock:
            svc.apply([Record(svc.core.mission_of(robot_id))], key, payload, msg)
            if msg.connectionState == "ONLINE":
                svc.apply(svc.core.online(robot_id, sample_connection(sample)))

    def on_alive(self, sample) -> None:
        svc = self.service
        robot_id, alive = parse_alive_key(str(sample.key_expr)), sample_is_put(sample)
        with svc.lock:
            if robot_id not in svc.core.progress:
                return
            log.info("robot %s %s", robot_id, "is online" if alive else "is gone (liveliness lost)",  # (first: who sees the change sees it)
                     extra={"robot": robot_id, "mission": svc.core.mission_of(robot_id)})
            svc.apply(svc.core.losses.alive(robot_id, alive, svc.lost_grace_s, robot_id in svc.timers))
            svc.lock.notify_all()

    def close(self) -> None:
        for sub in self.subscribers:
            try:
                sub.undeclare()
            except Exception:
                pass
