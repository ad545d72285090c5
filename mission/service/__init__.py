"""The mission service: plans on request, publishes orders, follows the robots, re-plans around
refusals and losses, records and resumes. ``core`` is what it believes and decides (pure: values
in, decisions out), with its parts ``trust``, ``losses``, ``updates``, ``operator``, ``passage``
and ``findings``; ``adapter`` carries that out over Zenoh (``inbox``, ``outbox``), SQLite
(``store``, its ``tables``) and MCAP (``recording``), plans sent by ``dispatching``; ``requests``
is the queue and worker for mission requests; ``calendar`` the schedule it keeps (bookings, daily
patrols switched off); ``common`` holds the request format and limits."""

from mission.service.adapter import MissionService
from mission.service.common import (
           LOST_GRACE_S,
           MIN_FREE_BYTES,
           REQUEST_KEYS,
           REQUEST_QUEUE,
           check_room,
           merged,
           parse_request,
)
from mission.service.core import ServiceCore

__all__ = ["MissionService", "ServiceCore", "parse_request", "merged", "check_room", "LOST_GRACE_S", "MIN_FREE_BYTES", "REQUEST_KEYS",
           "REQUEST_QUEUE"]
