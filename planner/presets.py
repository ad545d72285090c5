"""The A* presets as data (DESIGN §2): what distinguishes one variant from another, and the
**fixed** preset names. Light on purpose: the CLI reads the names without loading the kernel."""

from __future__ import annotations

from dataclasses import dataclass, replace

from planner.errors import ConfigError

HEURISTICS = ("euclidean", "octile", "manhattan", "chebyshev")
WEIGHT_MAX_LIMIT = 100.0  # far beyond any useful W; keeps the heap key within 63 bits
TIE_BREAKS = ("h", "fifo")


@dataclass(frozen=True)
class SearchOptions:
    """What distinguishes one A* variant from another.

    heuristic: one of HEURISTICS, in cells.
    weight_max: W >= 1 of the adaptive weight (1 = plain A*).
    corner_cutting: allow a diagonal step past a blocked cardinal cell.
    tie_break: "h" (smaller h first, then first inserted) or "fifo" (first inserted).
    reopen: expand a node again when a cheaper path to it is found; needed for the W bound of
        the weighted search, a no-op for consistent heuristics (traditional, optimal).
    """

    heuristic: str = "euclidean"
    weight_max: float = 1.0
    corner_cutting: bool = False
    tie_break: str = "h"
    reopen: bool = True

    def __post_init__(self) -> None:
        if self.heuristic not in HEURISTICS:
            raise ConfigError(f"heuristic must be one of {HEURISTICS}, got {self.heuristic!r}")
        w = self.weight_max
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 1.0 <= w <= WEIGHT_MAX_LIMIT:
            raise ConfigError(f"weight_max must be a number from 1 to {WEIGHT_MAX_LIMIT:g}, got {w!r}")
        if not isinstance(self.corner_cutting, bool):
            raise ConfigError(f"corner_cutting must be true or false, got {self.corner_cutting!r}")
        if not isinstance(self.reopen, bool):
            raise ConfigError(f"reopen must be true or false, got {self.reopen!r}")
        if self.tie_break not in TIE_BREAKS:
            raise ConfigError(f"tie_break must be one of {TIE_BREAKS}, got {self.tie_break!r}")


#: The **fixed** preset names (DESIGN.md §2). A new variant is a new entry here, not new code.
PRESETS: dict[str, SearchOptions] = {
    # the paper's baseline: f = g + h (Euclidean), corner cutting allowed, ties by insertion order
    "traditional": SearchOptions(heuristic="euclidean", weight_max=1.0, corner_cutting=True, tie_break="fifo"),
    # the paper's improved A*: Euclidean h, adaptive weight, no corner cutting, ties on h then g
    "improved": SearchOptions(heuristic="euclidean", weight_max=1.5, corner_cutting=False, tie_break="h"),
    # exact MovingAI optimal lengths
    "optimal": SearchOptions(heuristic="octile", weight_max=1.0, corner_cutting=False, tie_break="h"),
}


def resolve_options(algorithm: str = "improved", **options) -> SearchOptions:
    """The preset ``algorithm`` with ``options`` (SearchOptions fields) overriding it."""
    if algorithm not in PRESETS:
        raise ConfigError(f"algorithm must be one of {sorted(PRESETS)}, got {algorithm!r}")
    unknown = set(options) - set(SearchOptions.__dataclass_fields__)
    if unknown:
        raise ConfigError(f"unknown search option(s) {sorted(unknown)}; allowed: {sorted(SearchOptions.__dataclass_fields__)}")
    return replace(PRESETS[algorithm], **options)
