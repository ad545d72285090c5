"""Random instances for the ordering and the fleet split: points in a 100 x 100 square and their
travel-time matrices, one per robot speed."""

from __future__ import annotations

import numpy as np


def matrices(rng, n, speeds=(1.0, 1.4), dwell=None):
    """A start (index 0) and ``n`` points drawn by ``rng``; for each of ``speeds`` (seconds a metre)
    the matrix of travel times plus the dwell at the point arrived at."""
    pts = rng.random((n + 1, 2)) * 100
    D = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    dwell = np.zeros(n) if dwell is None else dwell
    out = []
    for s in speeds:
        T = D * s + np.r_[0.0, dwell][None, :]
        np.fill_diagonal(T, 0.0)
        out.append(T)
    return out
