"""What the robots report: states through the gate (tracking.StateGate), connection messages, refused messages kept in the record, alarms.

A part of ``MissionService`` (``mission.service``); it works on the service's own state."""

from __future__ import annotations

import threading

from mission.service.common import log
from mission.tracking import has_finished, passed, reached_nodes, take_refusal
from transport.errors import TransportError
from transport.messages import Connection, State, decode


class Reports:
    """What the robots report (see the module docstring)."""

    def _on_state(self, sample, robot_id: str) -> None:
        """A state on ``robot_id``'s key: decoded, admitted by its gate (the key's robot, sane
        timestamp, headerId order per connection), recorded either way, then followed."""
        key = str(sample.key_expr)
        self.received[key] += 1
        payload = sample.payload.to_bytes()
        try:
            st = decode(State, payload)
        except TransportError as exc:
            self.counts["bad_states"] += 1
            log.warning("bad state on %s: %s", key, exc)
            self._record_refused(robot_id, key, payload, str(exc))
            return
        connection = str(sample.timestamp.get_id()) if sample.timestamp is not None else ""
        with self.lock:
            verdict = self.gates[robot_id].admit(st.serialNumber, st.manufacturer, st.headerId, st.timestamp, connection, self.clock())
        if verdict.alarm:
            self._alarm(robot_id, verdict.alarm)
        if not verdict.take:
            if verdict.refused:
                self.counts["bad_states"] += 1
                log.warning("state on %s refused: %s", key, verdict.reason)
                self._record_refused(robot_id, key, payload, verdict.reason)
            return
        self.counts["states"] += 1
        try:
            self._take_state(st, key)
        except Exception:  # a bug must not stop the service
            self.counts["failures"] += 1
            log.exception("state from %s not handled", robot_id)

    def _record_refused(self, robot_id: str, key: str, payload: bytes, reason: str) -> None:
        with self.lock:
            mlog = self.logs.get(self.progress[robot_id].order_id)
            if mlog is not None:
                mlog.refused(key, payload, reason)

    def _alarm(self, robot_id: str, text: str) -> None:
        """Something an operator must see: logged, a mission event, and in ``patrol missions``."""
        log.error("ALARM %s", text)
        with self.lock:
            mission_id = self.progress[robot_id].order_id if robot_id in self.progress else ""
            mlog = self.logs.get(mission_id)
            if mlog is not None:
                mlog.event("alarm", robot_id, text)
        if self.state is not None and mission_id:
            self.state.alarm(mission_id, robot_id, text, self.clock())

    def _take_state(self, st: State, key: str) -> None:
        with self.lock:
            rid = st.serialNumber
            prog = self.progress[rid]
            prog.last_state = st
            self._cancel_loss(rid)  # it reports: whatever the liveliness said, it is there
            refused = take_refusal(prog, st.errors)
            if refused is not None:
                threading.Thread(target=self._on_refused, args=(prog.order_id, rid, *refused), daemon=True).start()
            if st.orderId != prog.order_id or not prog.order_id:
                return
            mlog = self.logs.get(prog.order_id)
            if mlog is not None:
                mlog.received(key, st)
            # every planned node up to the last one it reports, also those passed while we
            # could not hear it (the service or the link down)
            new = reached_nodes(prog.stops, {q for _n, q in passed(prog)}, st.lastNodeId, st.lastNodeSequenceId)
            for n, q in new:
                prog.reached.append(f"{n}#{q}")
                log.info("%s reached %s (%d/%d)", rid, n, len(prog.reached), len(prog.stops))
            if new:
                self._save(rid)
            if not prog.finished and has_finished(prog, st):  # (an update counts once the robot's state echoes it)
                prog.finished = True
                self._save(rid)
                self._clear_order(rid)
                log.info("%s finished %s", rid, st.orderId)
                if mlog is not None:
                    mlog.event("finished", rid)
                self._close_if_done(st.orderId)
                self.lock.notify_all()
                if self.queued:  # off Zenoh's callback thread: planning takes a while
                    threading.Thread(target=self._run_queued, name="queued", daemon=True).start()

    def _on_connection(self, sample, robot_id: str) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        try:
            msg = decode(Connection, payload)
            if msg.serialNumber != robot_id:
                raise TransportError(f"Connection: the body names {msg.serialNumber}, the key is {robot_id}'s")
        except TransportError as exc:
            log.warning("connection message on %s refused: %s", key, exc)
            self._record_refused(robot_id, key, payload, str(exc))
            return
        with self.lock:
            if msg.connectionState == "ONLINE":  # a (re)started robot counts its headerIds afresh
                self.gates[robot_id].new_connection(str(sample.timestamp.get_id()) if sample.timestamp is not None else "")
            mlog = self.logs.get(self.progress[robot_id].order_id)
            if mlog is not None:
                mlog.received(key, msg)
