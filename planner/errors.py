"""Exceptions of the planner layer.

`ConfigError` is raised for bad input files (maps, and later site files, which reuse it);
`PlanningError` for a well-formed request that has no answer (blocked start, no path, ...).
Both carry the offending file, key or id in their message.
"""


class ConfigError(ValueError):
    """An input file or value is malformed; the message names the file/key and the reason."""


class PlanningError(RuntimeError):
    """A planning request cannot be satisfied; the message says which part and why."""
