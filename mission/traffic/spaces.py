"""Spaces two robots share: where their footprints, anywhere along their routes, come too close.

A robot's route is a curve in arc length s (``Path``: positions every ``SPACING_M`` metres,
where the robot stands and turns counted once). Two robots i and j of radii r_i, r_j *share*
the pair of positions (s_i, s_j) when

    |p_i(s_i) - p_j(s_j)| < r_i + r_j + margin

whenever they would be there, not only when the plan puts them there at once. In the plane of
(s_i, s_j) (the coordination diagram of O'Donnell and Lozano-Perez, 1989) these pairs form
regions; each connected region is one ``Shared`` space. A schedule in which the robots never
meet passes every region on one side: i through its part before j enters its own, or the other
way round. Which side is the precedence (``mission.traffic.precedence``).

Pairs are found with a KD-tree and joined into regions by their 8 neighbours in the sample grid
(scipy's connected components), so the cost grows with the pairs, not with the product of the
routes' lengths.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SPACING_M = 0.1  # positions along a route this far apart: a missed approach is at most this much closer


@dataclass(frozen=True, eq=False)
class Path:
    """A robot's route for the traffic: s Shape (P,) metres from its start, strictly increasing,
    s[0] = 0; x, y Shape (P,) metres; its footprint radius in metres."""

    robot: str
    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    radius: float

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    def at(self, s) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) at arc lengths ``s``."""
        return np.interp(s, self.s, self.x), np.interp(s, self.s, self.y)


def path_of(robot: str, radius: float, s: np.ndarray, x: np.ndarray, y: np.ndarray, spacing: float = SPACING_M) -> Path:
    """The ``Path`` of a sampled trajectory (its s, x, y Shape (T,), s non-decreasing: standing
    and turning samples repeat s), resampled every ``spacing`` metres or less."""
    s = np.asarray(s, dtype=float)
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    s0, x0, y0 = s[keep], np.asarray(x, dtype=float)[keep], np.asarray(y, dtype=float)[keep]
    length = float(s0[-1])
    n = max(int(np.ceil(length / spacing)), 1) + 1
    grid = np.linspace(0.0, length, n) if length > 0 else np.zeros(1)
    return Path(robot, grid, np.interp(grid, s0, x0), np.interp(grid, s0, y0), float(radius))


@dataclass(frozen=True, eq=False)
class Shared:
    """One region of shared positions of robots ``i`` and ``j`` (indices into the paths): ``a``
    and ``b`` Shape (K,) the sample indices of each pair (i at a, j at b), ``d`` Shape (K,) their
    distance in metres."""

    i: int
    j: int
    a: np.ndarray
    b: np.ndarray
    d: np.ndarray

    @property
    def a_range(self) -> tuple[int, int]:
        return int(self.a.min()), int(self.a.max())

    @property
    def b_range(self) -> tuple[int, int]:
        return int(self.b.min()), int(self.b.max())

    def need(self, of_i: bool) -> tuple[int, np.ndarray]:
        """For the robot that goes second: (first sample index, N) where N[k] is the furthest
        sample of the first robot that conflicts with any of the second's samples up to
        first + k (a running maximum): the second may be at its sample first + k only once the
        first is past N[k]. ``of_i``: i goes first."""
        lead, follow = (self.a, self.b) if of_i else (self.b, self.a)
        lo, hi = int(follow.min()), int(follow.max())
        need = np.full(hi - lo + 1, -1, dtype=np.int64)
        np.maximum.at(need, follow - lo, lead)
        return lo, np.maximum.accumulate(need)


def shared_spaces(paths: list[Path], margin_m: float) -> list[Shared]:
    """Every region of positions two of ``paths`` share (see the module docstring), pair by pair
    (i < j), each pair's regions by where i enters them."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    trees = [cKDTree(np.column_stack([p.x, p.y])) for p in paths]
    out: list[Shared] = []
    for i in range(len(paths)):
        for j in range(i + 1, len(paths)):
            limit = paths[i].radius + paths[j].radius + margin_m
            found = trees[i].sparse_distance_matrix(trees[j], limit, output_type="ndarray")
            close = found[found["v"] < limit]
            if len(close) == 0:
                continue
            nb = len(paths[j].s)
            raw = close["i"].astype(np.int64) * nb + close["j"].astype(np.int64)
            order = np.argsort(raw, kind="stable")
            code = raw[order]
            a, b, d = close["i"][order].astype(np.int64), close["j"][order].astype(np.int64), close["v"][order]
            rows, cols = [], []
            for da, db in ((0, 1), (1, -1), (1, 0), (1, 1)):  # each pair's later neighbours in the sample grid
                want = (a + da) * nb + (b + db)
                ok = (b + db >= 0) & (b + db < nb)
                at = np.searchsorted(code, want)
                hit = ok & (at < len(code)) & (code[np.minimum(at, len(code) - 1)] == want)
                rows.append(np.nonzero(hit)[0])
                cols.append(at[hit])
            rows, cols = np.concatenate(rows), np.concatenate(cols)
            graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(len(code), len(code)))
            n, label = connected_components(graph, directed=False)
            first = np.full(n, len(code))
            np.minimum.at(first, label, np.arange(len(code)))
            for k in np.argsort(first, kind="stable"):  # (by where i enters: pairs are sorted by i's sample)
                sel = label == k
                out.append(Shared(i, j, a[sel], b[sel], d[sel]))
    return out
