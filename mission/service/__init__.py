"""The mission service (see ``mission.service.core``): plans on request, publishes orders,
follows the robots, re-plans around refusals and losses, records and resumes. Its parts:
``requests`` (the queue and the worker), ``reports`` (robot states through the gate of
``mission.tracking``), ``faults`` (refusals, lost robots, re-assignment), ``restart`` (records
and resuming); ``common`` holds the request format and limits."""

from mission.service.common import LOST_GRACE_S, MIN_FREE_BYTES, REQUEST_KEYS, REQUEST_QUEUE, check_room, merged, parse_request
from mission.service.core import MissionService

__all__ = ["MissionService", "parse_request", "merged", "check_room", "LOST_GRACE_S", "MIN_FREE_BYTES", "REQUEST_KEYS", "REQUEST_QUEUE"]
