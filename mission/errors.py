"""Exceptions of the mission layer, each naming the file, key, id or flag at fault.

Site files reuse the planner's ``ConfigError`` (they are input files like maps) and plans that
have no answer its ``PlanningError``; what only the mission layer can get wrong has its own type.
"""

from planner.errors import ConfigError, PlanningError


class UsageError(ValueError):
    """A command-line flag or argument that cannot be used (the ``patrol`` command exits 2)."""


class RequestError(ValueError):
    """A mission request that is malformed, or that the running missions cannot take."""


class StateError(RuntimeError):
    """The service's durable state (its SQLite file or records folder) cannot be used."""


__all__ = ["ConfigError", "PlanningError", "UsageError", "RequestError", "StateError"]
