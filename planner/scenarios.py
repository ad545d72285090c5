"""MovingAI scenario files (``.scen``, version 1) and running them against the search.

A line: bucket, map, map width, map height, start x, start y, goal x, goal y, optimal length
(diagonal sqrt(2), no corner cutting). Older files print few digits, so each problem carries the
tolerance of its printed value: half a unit of its last printed digit, plus 1e-5 cells for the
benchmark generator's own arithmetic (lak303d lines 589, 728 and 757 print 235.764, 290.764 and
303.764 for paths of exactly 100 + 96*sqrt(2) = 235.7645020 cells and alike, 2e-6 past the
half-digit bound).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from planner.errors import ConfigError, PlanningError
from planner.grid import Grid
from planner.search import plan_path


_GENERATOR_SLACK = 1e-5


@dataclass(frozen=True)
class Problem:
    """One scenario line. start/goal are cells (col, row); optimal and tolerance in cells."""

    line: int
    bucket: int
    map_name: str
    width: int
    height: int
    start: tuple[int, int]
    goal: tuple[int, int]
    optimal: float
    tolerance: float


@dataclass(frozen=True)
class Outcome:
    """The search's answer to one problem."""

    problem: Problem
    cost: float
    expanded: int
    seconds: float

    @property
    def matches(self) -> bool:
        """The found cost equals the printed optimal within its printed precision."""
        return abs(self.cost - self.problem.optimal) <= self.problem.tolerance

    @property
    def excess(self) -> float:
        """Relative excess over the optimal length (0 for an optimal path)."""
        return self.cost / self.problem.optimal - 1.0 if self.problem.optimal > 0 else 0.0


def _tolerance(text: str) -> float:
    digits = len(text.split(".", 1)[1]) if "." in text else 0
    return 0.5 * 10.0 ** (-digits) + _GENERATOR_SLACK


def load_scen(path) -> list[Problem]:
    """Parse a MovingAI ``.scen`` file. Raises ConfigError naming the file and line."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: scenario file not found")
    lines = path.read_text(encoding="ascii", errors="replace").splitlines()
    if not lines or not lines[0].strip().startswith("version"):
        raise ConfigError(f"{path}:1: not a MovingAI scenario file (expected a 'version' line)")
    problems = []
    for n, raw in enumerate(lines[1:], start=2):
        if not raw.strip():
            continue
        parts = raw.split("\t") if "\t" in raw else raw.split()
        if len(parts) != 9:
            raise ConfigError(f"{path}:{n}: expected 9 fields, got {len(parts)}")
        try:
            bucket, w, h, sx, sy, gx, gy = (int(parts[i]) for i in (0, 2, 3, 4, 5, 6, 7))
            optimal = float(parts[8])
        except ValueError:
            raise ConfigError(f"{path}:{n}: bad number in {raw!r}") from None
        problems.append(Problem(n, bucket, parts[1], w, h, (sx, sy), (gx, gy), optimal, _tolerance(parts[8].strip())))
    return problems


def default_map_for(scen_path, problems: list[Problem]) -> Path:
    """The map a scenario names, looked for beside the scenario file."""
    scen_path = Path(scen_path)
    if not problems:
        raise ConfigError(f"{scen_path}: no problems in the scenario file")
    return scen_path.parent / Path(problems[0].map_name).name


def check_fits(grid: Grid, problems: list[Problem], scen_path) -> None:
    """Raise ConfigError if a problem's map size differs from the grid's."""
    for p in problems:
        if (p.width, p.height) != (grid.cols, grid.rows):
            raise ConfigError(
                f"{scen_path}:{p.line}: problem is for a {p.width} x {p.height} map, {grid.source} is {grid.cols} x {grid.rows}"
            )


def spread_sample(problems: list[Problem], n: int) -> list[Problem]:
    """About ``n`` problems spread evenly over every bucket (deterministic)."""
    if n >= len(problems):
        return list(problems)
    buckets: dict[int, list[Problem]] = {}
    for p in problems:
        buckets.setdefault(p.bucket, []).append(p)
    per = max(1, -(-n // len(buckets)))
    out = []
    for _, items in sorted(buckets.items()):
        step = max(1, len(items) // per)
        out.extend(items[::step][:per])
    return out


def run_problems(
    grid: Grid,
    problems: Iterable[Problem],
    algorithm: str = "optimal",
    on_done: Callable[[Outcome], None] | None = None,
    **options,
) -> list[Outcome]:
    """Solve every problem; ``on_done`` is called after each (progress reporting)."""
    outcomes = []
    for p in problems:
        try:
            r = plan_path(grid, p.start, p.goal, algorithm=algorithm, **options)
        except PlanningError as exc:
            raise PlanningError(f"scenario line {p.line}: {exc}") from None
        o = Outcome(p, r.cost, r.expanded, r.seconds)
        outcomes.append(o)
        if on_done is not None:
            on_done(o)
    return outcomes
