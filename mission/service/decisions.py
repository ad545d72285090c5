"""The mission service core's decisions: frozen values the adapter carries out."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Refuse:
    """A report not believed: keep it in the record as refused, with the reason (``quiet``: and
    not in the log, one line each: the states of a robot in doubt, which come many a second)."""

    robot: str
    reason: str
    quiet: bool = False


@dataclass(frozen=True)
class Alarm:
    """Something an operator must see (log, mission event, ``patrol missions``)."""

    mission: str
    robot: str
    text: str


@dataclass(frozen=True)
class Note:
    """A mission event for the record and the log (``kind`` as the record names it)."""

    mission: str
    robot: str
    kind: str
    text: str = ""


@dataclass(frozen=True)
class Record:
    """Keep the message just received in the mission's record (mission ``""``: the robot is on
    none of ours; only the live view shows it)."""

    mission: str


@dataclass(frozen=True)
class Save:
    """The robot's progress changed: write it to the durable state."""

    robot: str


@dataclass(frozen=True)
class ClearOrder:
    """The robot's part is over: clear its cached order and trajectory."""

    robot: str


@dataclass(frozen=True)
class StartGrace:
    """The robot went silent: start its grace period (``ServiceCore.losses.grace_over`` when it runs out)."""

    robot: str


@dataclass(frozen=True)
class StopGrace:
    """The robot is heard again: its grace period ends without loss."""

    robot: str


@dataclass(frozen=True)
class Refusal:
    """The robot refused its order or an update: decide with ``ServiceCore.losses.after_refusal``."""

    mission: str
    robot: str
    update_id: int
    kind: str
    why: str
    overtaken: bool = False  # the robot had passed the node the update stitches at (see tracking.overtaken)


@dataclass(frozen=True)
class Blocked:
    """The robot reports its path blocked by ``polygon``: add it as a blockage (the service's
    blockages re-plan the running robots around it)."""

    mission: str
    robot: str
    polygon: tuple


@dataclass(frozen=True)
class Replan:
    """Plan ``points`` ('all': every point of the mission not yet passed) again for ``robots``
    from where they are, and send the updates; ``then_home``: a robot whose points went to
    others, to be sent home afterwards."""

    mission: str
    points: object
    robots: tuple[str, ...]
    why: str = ""
    then_home: str = ""
    retry_of: str = ""  # a refused update planned again for this robot: if it cannot be, the robot is dropped
    again: tuple[str, ...] = ()  # points passed already that are planned again (an inspection to retry)


@dataclass(frozen=True)
class Ended:
    """The mission is over: close its record, store how it ended."""

    mission: str
    status: str
    note: str


@dataclass(frozen=True)
class Finished:
    """A robot finished its part (wake whoever waits; queued patrols may go)."""

    robot: str
    mission: str


@dataclass(frozen=True)
class Instant:
    """Send the robot VDA 5050 instant actions ((actionType, actionId) pairs)."""

    mission: str
    robot: str
    actions: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class Shifted:
    """The robot stood still ``delay_s`` (a pause): its ETAs are that much later (re-publish them)."""

    mission: str
    robot: str
    delay_s: float


@dataclass(frozen=True)
class Update:
    """What a route update starts from: the robots that can take it, where each will stitch, the
    points still to plan, and the robots that keep their order (robot -> point ids)."""

    starts: dict
    points: list
    fixed: dict = None


@dataclass(frozen=True)
class Resend:
    """The robot's state has not echoed its current order (``update_id``) in time: send it again."""

    mission: str
    robot: str
    update_id: int


@dataclass(frozen=True)
class Extend:
    """Release more of the robot's route: an order update (``update_id``) from the end of its
    base, its plan from node ``from_node`` on."""

    mission: str
    robot: str
    from_node: int
    update_id: int


@dataclass(frozen=True)
class Hold:
    """The robot stands held at a gate of the precedence (``text``: where, and whom it waits
    for), at ``at`` (x, y); ``spaces``: (id, x, y) of the spaces it waits to be left."""

    mission: str
    robot: str
    text: str
    at: tuple
    spaces: tuple


@dataclass(frozen=True)
class Reserve:
    """A robot was lost where it stood or drove its base: keep every plan out of ``polygon``
    (a blockage ``lost-<robot>``, ``text`` saying whose and where) until it is seen again or an
    operator clears it."""

    mission: str
    robot: str
    polygon: tuple
    text: str


@dataclass(frozen=True)
class Unreserve:
    """The robot is seen again: its reserved space is free."""

    robot: str


@dataclass(frozen=True)
class Graded:
    """A reading graded (``mission.results``): keep it, record it, and if ``grade`` is a warning
    or an alarm (``worse``: it got worse than it was), publish and show it."""

    mission: str
    robot: str
    reading: object  # mission.results.grading.Reading
    grade: object  # mission.results.grading.Grade
    worse: bool = False
    final: bool = True  # (a not-read to be retried is not the point's last word)
