"""mission.traffic.precedence on hand-built routes: a space one robot stands in where its route
begins (a route update begins where the robot's base ends: it is committed to be there).

Robot a drives east along y = 0 from x = 0; b's route begins at (10, 0.9), within the radii and
margin (1.3 m) of a's road, and goes north. In the reference both are in the space at once (b
leaves its start as a passes), so before, the space was skipped and nobody waited for anybody.
Now b, standing in it, passes it first, and a waits before it until b is out. A space the
reference has two robots in at once that neither route begins in is passed first by the robot
the reference has there first."""

from __future__ import annotations

import numpy as np

from mission.traffic.precedence import build, occupancy
from mission.traffic.spaces import Path, shared_spaces

MARGIN_M, BMAX = 0.5, 0.8


def _line(robot: str, x0: float, y0: float, x1: float, y1: float) -> Path:
    n = int(round(np.hypot(x1 - x0, y1 - y0) / 0.1)) + 1
    s = np.round(np.arange(n) * 0.1, 9)
    f = s / s[-1]
    return Path(robot, s, x0 + f * (x1 - x0), y0 + f * (y1 - y0), 0.4)


def _build(paths, leave_b_s: float, force=("standing", "earlier")):
    """The precedence of ``paths`` from a reference in which a drives at 1 m/s from 0 s and b
    at 1 m/s from ``leave_b_s``."""
    t = np.round(np.arange(0, 600) * 0.1, 9)
    refs = [occupancy(paths[0], t, np.minimum(t, paths[0].length_m)),
            occupancy(paths[1], t, np.clip(t - leave_b_s, 0.0, paths[1].length_m))]
    return build(paths, refs, [lambda s: 1.0, lambda s: 1.0], [BMAX, BMAX], MARGIN_M, force=force)


def test_a_space_one_robot_stands_in_is_passed_by_it_first_and_the_other_waits_before_it():
    paths = [_line("a", 0.0, 0.0, 20.0, 0.0), _line("b", 10.0, 0.9, 10.0, 10.0)]
    (shared,) = shared_spaces(paths, MARGIN_M)
    assert shared.b_range[0] == 0 and shared.a_range[0] > 0  # b's route begins in it, a's does not

    before = _build(paths, leave_b_s=10.0, force=())
    assert not before.spaces and [s.why for s in before.skipped] == ["the reference schedule has them there at once"]

    traffic = _build(paths, leave_b_s=10.0)
    assert not traffic.skipped and traffic.forced == (("S1", "standing"),)
    (space,) = traffic.spaces
    assert space.robots == ("b", "a")
    (gate,) = [g for g in traffic.gates_of("a") if g.needs]
    a, b = paths
    first_a = float(a.s[shared.a_range[0]])
    assert gate.s_m < first_a - 0.1  # a stops before its first position in the space, backed off to brake
    assert gate.s_m <= first_a - 0.1 - 1.0 / (2 * BMAX) + 1e-9
    # ... until b has passed the last of its positions in the space: wherever a is in it then, b is out
    (need,) = gate.needs
    assert need.robot == "b" and need.s_m > float(b.s[shared.b_range[1]])
    for k in range(len(a.s)):
        if a.s[k] < gate.s_m:
            continue
        beyond = b.s >= need.s_m
        d = np.hypot(b.x[beyond] - a.x[k], b.y[beyond] - a.y[k])
        assert d.min() >= 0.8 + MARGIN_M - 1e-9, (a.s[k], d.min())


def test_a_space_both_robots_stand_in_where_their_routes_begin_is_named_not_ordered():
    """a's route begins 1.03 m from b's start, b's 0.9 m from a's road: neither can wait before
    it, so no order is made up; the plan says why."""
    paths = [_line("a", 9.5, 0.0, 20.0, 0.0), _line("b", 10.0, 0.9, 10.0, 10.0)]
    traffic = _build(paths, leave_b_s=0.0)
    assert not traffic.spaces and not traffic.forced
    (skipped,) = traffic.skipped
    assert skipped.robots == ("a", "b") and "a and b both stand in it where their routes begin" in skipped.why


def test_a_space_the_reference_has_them_in_at_once_is_passed_first_by_the_one_there_first():
    """Two roads crossing at (10, 0), a from the west and b, a second later, from the south: the
    reference has both in the crossing at once. a, there first, passes first; b waits before it."""
    paths = [_line("a", 0.0, 0.0, 20.0, 0.0), _line("b", 10.0, -10.0, 10.0, 10.0)]
    assert not _build(paths, leave_b_s=1.0, force=()).spaces
    traffic = _build(paths, leave_b_s=1.0)
    assert not traffic.skipped and traffic.forced == (("S1", "earlier"),)
    (space,) = traffic.spaces
    assert space.robots == ("a", "b")
    (gate,) = [g for g in traffic.gates_of("b") if g.needs]
    (need,) = gate.needs
    # b stops short of its first position within 1.3 m of a's road (8.8 m along), backed off to
    # brake, until a is 1.3 m past b's road
    assert gate.s_m <= 8.8 - 0.1 - 1.0 / (2 * BMAX) + 1e-9 and need.robot == "a" and need.s_m >= 10.0 + 1.3 - 1e-9
