"""A simulated robot on a link (``RobotNode``): the simulated vehicle of ``mission.sim.motion``
with late-joiner subscriptions to its order and trajectory, a liveliness token, ``connection``
ONLINE/OFFLINE, its factsheet, ``state`` as VDA 5050 has it (on every event, and a heartbeat
when nothing happens) and its position on the lighter ``visualization`` topic at a set rate,
over Zenoh or MQTT; and ``simulated``, a site's robot as a ``RobotSim``.

The rates are the site's (``link`` in the site file, ``link_rates``) and count in the robot's
own time: at the real time factor that is wall time, and a robot simulated at 60x sends as
many states and positions per patrol as a real one would. It looks at itself ``rate_hz``
times a wall second: an event is reported within one such look, and faster than that no
position goes out (at a high time factor that caps the visualization rate)."""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable


from transport.messages import (
    Connection,
    AgvAction,
    Factsheet,
    InstantActions,
    PhysicalParameters,
    ProtocolFeatures,
    Order,
    State,
    TrajectoryMessage,
    decode,
    encode,
    timestamp,
)
from transport.zenoh import RobotLink
from transport.errors import TransportError
from mission.sim.motion import ACTIONS, RobotSim, visualization
from mission.site.models import LinkConfig

# what makes a state an event (VDA 5050 2.1, 6.10: an order or update taken or refused, a node
# passed, driving or paused changed, node, edge or action states, errors, the operating mode, ...):
# any of these differing from the last state sent; the position and velocity alone do not
EVENT_FIELDS = ("orderId", "orderUpdateId", "lastNodeId", "lastNodeSequenceId", "driving", "paused", "operatingMode", "nodeStates",
                "edgeStates", "actionStates", "errors", "safetyState", "batteryState", "information", "zoneSetId")


TRAJECTORY_WAIT_S = 5.0  # the longest a route update waits for its trajectory (clock seconds), then it is refused


def what_changed(before: State | None, now: State) -> str:
    """The first field that makes ``now`` an event beside the state sent ``before`` ('': only
    the position, velocity and header moved)."""
    if before is None:
        return "first state"
    return next((name for name in EVENT_FIELDS if getattr(before, name) != getattr(now, name)), "")


def link_rates(site) -> dict:
    """A RobotNode's rates as the site (mission.site.models.Site) sets them (``link``)."""
    link = site.config.link
    return {"heartbeat_s": link.state_heartbeat_s, "visualization_hz": link.visualization_hz}

def limits_of(robot, speed_max: float | None = None) -> dict:
    """The factsheet limits of a simulated robot made to a site's robot (mission.site.models.RobotConfig):
    its limits as the site says, or a top speed of ``speed_max`` (a vehicle slower than the site thinks)."""
    return {"speed_max": robot.vmax if speed_max is None else speed_max, "acceleration_max": robot.amax,
            "deceleration_max": robot.bmax, "radius": robot.radius}


def simulated(site, robot_id: str, told: dict | None = None, day: str = "", **options) -> RobotSim:
    """The simulated robot ``robot_id`` of ``site`` (a mission.site.models.Site), from its start,
    reading the site's points (``mission.sim.readings``: plausible values of ``day``, or as
    ``told``: point id -> a value, 'fail', a position word); ``options`` as RobotSim's."""
    from mission.sim.readings import Readings

    r = site.robot(robot_id)
    return RobotSim(r.id, r.manufacturer, r.start, site.config.site, readings=Readings.of_site(site.config.inspection, told, day), **options)


def factsheet(serial: str, manufacturer: str, header_id: int, stamp: str, speed_max: float, acceleration_max: float,
              deceleration_max: float, radius: float, actions=ACTIONS) -> Factsheet:
    """A simulated robot's VDA 5050 factsheet: a differential-drive inspection robot of
    footprint radius ``radius`` with these limits, that can do ``actions``."""
    scopes = {"inspect": ("NODE",)}
    return Factsheet(
        headerId=header_id, timestamp=stamp, manufacturer=manufacturer, serialNumber=serial,
        typeSpecification={"seriesName": "patrol-sim", "seriesDescription": "simulated substation inspection robot", "agvKinematic": "DIFF",
                           "agvClass": "CARRIER", "maxLoadMass": 0.0, "localizationTypes": ["NATURAL"], "navigationTypes": ["AUTONOMOUS"]},
        physicalParameters=PhysicalParameters(speedMin=0.0, speedMax=speed_max, accelerationMax=acceleration_max, decelerationMax=deceleration_max,
                                              heightMax=1.0, width=2 * radius, length=2 * radius),
        protocolLimits={"maxStringLens": {}, "maxArrayLens": {}, "timing": {"minOrderInterval": 0.0, "minStateInterval": 0.05}},
        protocolFeatures=ProtocolFeatures(agvActions=tuple(AgvAction(actionType=a, actionScopes=scopes.get(a, ("INSTANT",))) for a in actions)),
        agvGeometry={}, loadSpecification={})


class RobotNode:
    """A RobotSim on a link: a Zenoh session (``transport.zenoh.RobotLink``: late-joiner
    subscriptions, a liveliness token) or any link with the same ``put`` / ``subscribe`` /
    ``close`` (``transport.mqtt.MqttRobotLink``: a plain VDA 5050 vehicle on MQTT).
    ``close()`` publishes OFFLINE and undeclares everything."""

    def __init__(self, session, sim: RobotSim, rate_hz: float = 10.0, clock: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time, log: Callable[[str], None] = lambda _m: None, limits: dict | None = None,
                 link=None, heartbeat_s: float = LinkConfig().state_heartbeat_s, visualization_hz: float = LinkConfig().visualization_hz):
        """``rate_hz``: how often it looks at itself (wall time); ``heartbeat_s``: a state at
        least this often (robot seconds); ``visualization_hz``: positions per robot second (0:
        none). ``limits``: speed_max, acceleration_max, deceleration_max, radius for its factsheet
        (published at start, cached, and again on a factsheetRequest); None: no factsheet.
        ``link``: where it talks (default: ``session``, a Zenoh session)."""
        self.session, self.sim, self.rate_hz, self.clock, self.wall, self.log = session, sim, rate_hz, clock, wall, log
        self.heartbeat_s, self.visualization_hz = heartbeat_s, visualization_hz
        self.limits = limits
        self.last_sent: State | None = None  # the last state sent, and when (clock time)
        self.last_sent_at = 0.0
        self.visualization_at: float | None = None  # when the last visualization went (clock time)
        self.visualization_header = 0  # (VDA 5050: headerIds count per topic)
        self.sent = Counter()  # states sent: "event" (with why), "heartbeat", "asked"
        self._lock = threading.Lock()
        self._sending = threading.Lock()  # one state put at a time, in headerId order
        self._stop = threading.Event()
        self.link = link if link is not None else RobotLink(session, sim.manufacturer, sim.serial)
        self.bad_messages = 0  # refused as malformed
        self.received = {"order": 0, "trajectory": 0}
        self.failures = 0  # handling raised: a bug (the robot goes on)
        self.muted_until = 0.0  # clock time until which no state is sent (mute(): a link that drops reports)
        self.drop_orders = 0  # the next this many orders are lost on the way (a lossy link, for tests)
        # a route update's trajectory is sent just before its order, but comes on another subscriber and
        # takes far longer to decode: an update that waits for its trajectory is kept aside until it comes
        self.parked: tuple | None = None  # (order, clock time it is refused at if its trajectory has not come)
        self.publish_factsheet()
        self._connection("ONLINE")
        self.link.subscribe({"order": self._on_order, "trajectory": self._on_trajectory, "instantActions": self._on_instant})
        self.thread = threading.Thread(target=self._run, name=f"robot-{sim.serial}", daemon=True)
        self.thread.start()

    @classmethod
    def over_mqtt(cls, broker: str, sim: RobotSim, tls=None, **kw) -> RobotNode:
        """The robot as a plain VDA 5050 vehicle on an MQTT broker (``HOST:PORT``), its last
        will a retained CONNECTIONBROKEN; ``tls``: (CA, certificate, key) files."""
        from transport.mqtt import MqttRobotLink

        sim.header_id += 1
        will = encode(Connection(headerId=sim.header_id, timestamp=timestamp(kw.get("wall", time.time)()), manufacturer=sim.manufacturer,
                                 serialNumber=sim.serial, connectionState="CONNECTIONBROKEN"))
        return cls(None, sim, link=MqttRobotLink(broker, sim.manufacturer, sim.serial, will, tls=tls), **kw)

    def connection_message(self, state: str) -> bytes:
        sim = self.sim
        sim.header_id += 1
        return encode(Connection(headerId=sim.header_id, timestamp=timestamp(self.wall()), manufacturer=sim.manufacturer,
                                 serialNumber=sim.serial, connectionState=state))

    def _connection(self, state: str) -> None:
        self.link.put("connection", self.connection_message(state))

    def _decode(self, model, data: bytes):
        """The message as ``model``, or None (counted and logged) if it is malformed."""
        try:
            return decode(model, data)
        except TransportError as exc:
            self.bad_messages += 1
            self.log(f"{self.sim.serial}: refused a malformed message: {exc}")
            return None

    def _on_order(self, data: bytes) -> None:
        self.received["order"] += 1
        if self.drop_orders > 0:  # (a lossy link, for tests: this order never arrived)
            self.drop_orders -= 1
            self.log(f"{self.sim.serial}: an order lost on the way")
            return
        if not data:
            self.log(f"{self.sim.serial}: no current order (the service cleared its last one)")
            return
        order = self._decode(Order, data)
        if order is None:
            return
        with self._lock:
            if self.sim.waits_for_trajectory(order):  # (taken or refused when its trajectory comes, or at the deadline)
                self.parked = (order, self.clock() + TRAJECTORY_WAIT_S)
                return
        self._handle_order(order)

    def _handle_order(self, order: Order) -> None:
        try:
            with self._lock:
                taken = self.sim.accept_order(order, self.clock())
        except Exception as exc:  # a bug; the robot goes on
            self.failures += 1
            self.log(f"{self.sim.serial}: order handling failed: {exc!r}")
            return
        self.log(f"{self.sim.serial}: order {order.orderId} update {order.orderUpdateId} "
                 + ("taken" if taken else f"not taken: {self.sim.refusal(order)}"))
        self.publish_state()  # (VDA 5050: a state on every event; an order taken or refused is one)

    def _parked_due(self, traj=None) -> None:
        """The update kept aside for its trajectory, handled now if ``traj`` is its trajectory or its time is up."""
        with self._lock:
            parked = self.parked
            if parked is None or not (self.clock() >= parked[1] or (
                    traj is not None and (traj.orderId, traj.orderUpdateId) == (parked[0].orderId, parked[0].orderUpdateId))):
                return
            self.parked = None
        self._handle_order(parked[0])

    def _on_trajectory(self, data: bytes) -> None:
        self.received["trajectory"] += 1
        if not data:
            return
        msg = self._decode(TrajectoryMessage, data)
        if msg is not None:
            try:
                with self._lock:
                    self.sim.accept_trajectory(msg, self.clock())
                self._parked_due(msg)
            except Exception as exc:
                self.failures += 1
                self.log(f"{self.sim.serial}: trajectory handling failed: {exc!r}")

    def _on_instant(self, data: bytes) -> None:
        msg = self._decode(InstantActions, data)
        if msg is None or msg.serialNumber != self.sim.serial:
            return
        try:
            with self._lock:
                self.sim.instant_actions(msg.actions, self.clock())
                asked, self.sim.requested = self.sim.requested, []
        except Exception as exc:
            self.failures += 1
            self.log(f"{self.sim.serial}: instant actions failed: {exc!r}")
            return
        self.log(f"{self.sim.serial}: instant actions " + ", ".join(a.actionType for a in msg.actions))
        if "factsheet" in asked:
            self.publish_factsheet()
        self.publish_state()  # what they did is reported at once (and a stateRequest is answered)

    def publish_factsheet(self) -> None:
        if self.limits is not None:
            with self._lock:
                self.sim.header_id += 1
                fs = factsheet(self.sim.serial, self.sim.manufacturer, self.sim.header_id, timestamp(self.wall()), **self.limits)
            self.link.put("factsheet", encode(fs))

    def publish_state(self) -> State:
        """Send its state now (an event: an order taken or refused, instant actions carried out, a stateRequest)."""
        return self._state(lambda _st: "asked")

    def _state(self, why_of) -> State | None:
        """Its state now, sent if ``why_of(state)`` says why (a kind of event, or 'heartbeat');
        None when it is not sent."""
        with self._sending:  # (headerIds go out in the order they are given: the cycle and an event's state never swap)
            with self._lock:
                now = self.clock()
                st = self.sim.state(now, timestamp(self.wall()), commit=False)
                why = why_of(st)
                if not why:
                    return None
                self.sim.header_id = st.headerId
                self.last_sent, self.last_sent_at = st, now
            self.sent["heartbeat" if why == "heartbeat" else "asked" if why == "asked" else "event"] += 1
            self.link.put("state", encode(st))
        return st

    def _cycle(self) -> None:
        """One look at itself: a state if something happened or the heartbeat is due, a position if one is due."""
        speed = self.sim.speed  # (robot seconds per clock second)

        def why(st: State) -> str:
            return what_changed(self.last_sent, st) or ("heartbeat" if (self.clock() - self.last_sent_at) * speed >= self.heartbeat_s else "")

        self._state(why)
        if self.visualization_hz <= 0:
            return
        now = self.clock()
        if self.visualization_at is not None and (now - self.visualization_at) * speed < 1.0 / self.visualization_hz - 1e-9:
            return
        with self._lock:
            self.visualization_header += 1
            vis = visualization(self.sim, now, timestamp(self.wall()), self.visualization_header)
        self.visualization_at = now
        self.link.put("visualization", encode(vis))

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = self.clock()
        while not self._stop.is_set():
            try:
                self._parked_due()
                if self.clock() >= self.muted_until:
                    self._cycle()
            except Exception as exc:  # keep reporting: a robot must not die of one bad cycle
                self.log(f"{self.sim.serial}: state cycle failed: {exc}")
            next_t += period
            self._stop.wait(max(0.0, next_t - self.clock()))

    def mute(self, seconds: float) -> None:
        """Send no state for ``seconds`` (of the clock): what the service sees of a link outage,
        while the robot drives on."""
        self.muted_until = self.clock() + seconds

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)
        try:
            self._connection("OFFLINE")
            self.link.close()
        except Exception:
            pass
