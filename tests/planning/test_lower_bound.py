"""The lower bound of the makespan tools/bench_scale.py reports (``mission.planning.ordering.held_karp``): its Held-Karp bound never exceeds the
shortest closed tour (found by trying every order), on instances where the node penalties make
weights zero or negative (a bound above the optimum once made the plans look closer to it than
they were)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mission.planning.ordering import held_karp


@pytest.mark.parametrize("seed", range(12))
def test_the_held_karp_bound_is_below_the_shortest_tour_and_close_to_it(seed):
    rng = np.random.default_rng(seed)
    p = rng.random((8, 2)) * 100
    d = np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1))
    best = min(sum(d[a, b] for a, b in zip((0, *perm), (*perm, 0))) for perm in itertools.permutations(range(1, 8)))
    hk = held_karp(d, best * 1.1)
    assert hk <= best + 1e-6
    assert hk >= 0.9 * best  # (a bound, but a useful one: Held-Karp is within a few per cent on such instances)
