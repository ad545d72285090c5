"""The bounds of the fleet split's bisection (mission.planning.vrp): the work bound under the
bisection is never above the exhaustive optimum, and is the optimum where one point alone
decides it; the first guess's split bounds the makespan from above even when it is over that
guess, so few bisections reach a short makespan with many robots."""

from __future__ import annotations

import numpy as np
import pytest

from mission.planning.ordering import tour_cost
from mission.planning.vrp import pyvrp_routes, shorten_longest, work_bound_ms
from tests.instances import matrices
from tests.planning.test_vrp import best_makespan, makespan


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("closed", [(True, True), (True, False)])
def test_the_work_bound_is_never_above_the_exhaustive_optimum(seed, closed):
    rng = np.random.default_rng(seed)
    Ts = matrices(rng, 6, dwell=rng.random(6) * 40)
    allowed = [[0], [0, 1], [1], [0, 1], [0, 1], [0]] if seed % 2 else None
    optimum = best_makespan(Ts, list(closed), allowed)
    bound = work_bound_ms(Ts, list(closed), allowed) / 1000
    assert 0.3 * optimum < bound <= optimum + 1e-9


def test_the_work_bound_is_the_optimum_where_one_visit_decides_it():
    """Two robots at one start, a near point and a far one: the far one there and back is the
    makespan, and the bound."""
    T = np.array([[0.0, 10.0, 500.0], [10.0, 0.0, 495.0], [500.0, 495.0, 0.0]])
    Ts = [T, T]
    assert work_bound_ms(Ts, [True, True]) / 1000 == pytest.approx(best_makespan(Ts, [True, True]), abs=0.01)
    r = pyvrp_routes(Ts, [True, True], iterations=50)
    assert makespan(r) == pytest.approx(1000.0)


@pytest.mark.parametrize("seed", range(2))
def test_eight_robots_reach_a_short_makespan_in_two_bisections(seed):
    """With many robots the first guess (an even share of the work, and a tenth more) is too
    tight: the split found there still bounds the makespan. Bounded by the least total time's
    split instead (one robot doing nearly all), two bisections ended at 2.5 and 2.8 times the
    work bound (before 2026-12-24); from the split found at the guess, below 2."""
    rng = np.random.default_rng(seed + 1)
    Ts = matrices(rng, 40, speeds=(1.0,) * 8, dwell=np.full(40, 30.0))
    r = pyvrp_routes(Ts, [True] * 8, iterations=50, bisections=2)
    assert sorted(p for o in r.orders for p in o.sequence) == list(range(40)) and r.unserved == ()
    bound = work_bound_ms(Ts, [True] * 8) / 1000
    assert bound <= makespan(r) < 2.0 * bound


def _spans(Ts, closed, seqs):
    return [tour_cost(T, s, c) for T, s, c in zip(Ts, seqs, closed)]


@pytest.mark.parametrize("seed", range(4))
def test_shortening_the_longest_route_never_lengthens_the_makespan(seed):
    """From a poor split (every third point to robot 0), the moves keep every point once, give
    none to a robot that may not serve it, and bring the makespan down, never up."""
    rng = np.random.default_rng(seed)
    Ts = matrices(rng, 30, speeds=(1.0, 1.4, 1.2), dwell=np.full(30, 10.0))
    closed = [True, False, True]
    allowed = [[0, 1, 2] if p % 5 else [0] for p in range(30)]
    seqs = [tuple(p for p in range(30) if p % 3 == 0 or p % 5 == 0), tuple(p for p in range(30) if p % 3 == 1 and p % 5),
            tuple(p for p in range(30) if p % 3 == 2 and p % 5)]
    out = shorten_longest(Ts, closed, seqs, allowed)
    assert sorted(p for s in out for p in s) == list(range(30))
    assert all(v in allowed[p] for v, s in enumerate(out) for p in s)
    assert max(_spans(Ts, closed, out)) < max(_spans(Ts, closed, seqs)) - 1.0
    assert shorten_longest(Ts, closed, out, allowed) == out  # (no move is left that shortens it)


def test_a_point_moves_to_the_robot_beside_it():
    """Robot 0 holds both points, the second far from it and at robot 1's door: that one moves
    over (moving the first would leave robot 0 longer), and the makespan is the exhaustive
    optimum."""
    T = np.full((3, 3), 100.0)
    np.fill_diagonal(T, 0.0)
    T1 = T.copy()
    T[0, 2] = T[2, 0] = 150.0
    T1[0, 2] = T1[2, 0] = 5.0
    Ts = [T, T1]
    out = shorten_longest(Ts, [True, True], [(0, 1), ()])
    assert out == [(0,), (1,)]
    assert max(_spans(Ts, [True, True], out)) == pytest.approx(best_makespan(Ts, [True, True]))

