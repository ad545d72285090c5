"""A simulated robot on a link (``RobotNode``): the simulated vehicle of ``mission.sim.motion``
with late-joiner subscriptions to its order and trajectory, a liveliness token, ``connection``
ONLINE/OFFLINE, its factsheet, and ``state`` at a steady rate, over Zenoh or MQTT; and
``simulated``, a site's robot as a ``RobotSim``."""

from __future__ import annotations

import threading
import time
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
from mission.sim.motion import ACTIONS, RobotSim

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
                 link=None):
        """``limits``: speed_max, acceleration_max, deceleration_max, radius for its factsheet
        (published at start, cached, and again on a factsheetRequest); None: no factsheet.
        ``link``: where it talks (default: ``session``, a Zenoh session)."""
        self.session, self.sim, self.rate_hz, self.clock, self.wall, self.log = session, sim, rate_hz, clock, wall, log
        self.limits = limits
        self._lock = threading.Lock()
        self._sending = threading.Lock()  # one state put at a time, in headerId order
        self._stop = threading.Event()
        self.link = link if link is not None else RobotLink(session, sim.manufacturer, sim.serial)
        self.bad_messages = 0  # refused as malformed
        self.received = {"order": 0, "trajectory": 0}
        self.failures = 0  # handling raised: a bug (the robot goes on)
        self.muted_until = 0.0  # clock time until which no state is sent (mute(): a link that drops reports)
        self.drop_orders = 0  # the next this many orders are lost on the way (a lossy link, for tests)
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

    def _on_trajectory(self, data: bytes) -> None:
        self.received["trajectory"] += 1
        if not data:
            return
        msg = self._decode(TrajectoryMessage, data)
        if msg is not None:
            try:
                with self._lock:
                    self.sim.accept_trajectory(msg, self.clock())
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
        with self._sending:  # (headerIds go out in the order they are given: the cycle and an event's state never swap)
            with self._lock:
                st = self.sim.state(self.clock(), timestamp(self.wall()))
            self.link.put("state", encode(st))
        return st

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = self.clock()
        while not self._stop.is_set():
            try:
                if self.clock() >= self.muted_until:
                    self.publish_state()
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
