"""mission.traffic.precedence on hand-built routes: a robot that comes to rest between two spaces
it shares with another robot, passing the first of them first and the second after the other.

Robot a drives east along y = 0 and stops at x = 10.02 (a stop); b drives north along x = 8.65,
east along y = 10 and south along x = 11.35, so it crosses a's road twice: a's part of the first
space (S1) ends one sample before where a stops, its part of the second (S2) begins one sample
after. The reference: a passes S1, stands at its stop while b crosses S1 and then S2, and goes on.
a's gate before S2, backed off from its planned speed, fell before its stop, before it has left
S1: a waited there for b to leave S2, b waited for a to leave S1 (a cycle, found on a generated
site of 200 points and 10 robots). The gate is the stop itself: a stands there anyway."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mission.traffic.execution import Run, earliest
from mission.traffic.precedence import build, occupancy
from mission.traffic.routes import node_times, passages, place_vias, route_nodes
from mission.traffic.spaces import Path

REST_M = 10.02  # where a stops
PLAN_S, LEAVE_S = 13.0, 40.0  # when a leaves it in its plan, and in the reference (b is past S2 by 36 s)
DT = 0.1


def _straight(s: np.ndarray, corners) -> tuple[np.ndarray, np.ndarray]:
    """x, y at arc lengths ``s`` along the polyline ``corners``."""
    pts = np.asarray(corners, dtype=float)
    at = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    return np.interp(s, at, pts[:, 0]), np.interp(s, at, pts[:, 1])


def _robots(leave_s: float = LEAVE_S):
    """The two robots' paths, timed trajectories (t, s) and stops (s_m, eta, departure), a leaving
    its stop at ``leave_s``."""
    s_a = np.round(np.arange(0, 201) * 0.1, 9)
    x_a, y_a = _straight(s_a, [(0.0, 0.0), (20.0, 0.0)])
    s_b = np.round(np.arange(0, 428) * 0.1, 9)
    x_b, y_b = _straight(s_b, [(8.65, -10.0), (8.65, 10.0), (11.35, 10.0), (11.35, -10.0)])
    paths = [Path("a", s_a, x_a, y_a, 0.4), Path("b", s_b, x_b, y_b, 0.4)]
    t = np.round(np.arange(0, 800) * DT, 9)
    # a at 1 m/s to its stop, standing there until leave_s, then on at 1 m/s; b sets off at 2 s at 1 m/s
    sa = np.minimum(np.minimum(t, REST_M) + np.maximum(t - leave_s, 0.0), 20.0)
    sb = np.clip(t - 2.0, 0.0, float(s_b[-1]))
    trajs = [(t, sa), (t, sb)]
    stops = [[(REST_M, REST_M, leave_s), (20.0, leave_s + 20.0 - REST_M, np.inf)], [(float(s_b[-1]), 2.0 + float(s_b[-1]), np.inf)]]
    return paths, trajs, stops


def _timed(path: Path, traj, stops):
    """What mission.traffic.routes reads of a TimedRoute: its stops and trajectory."""
    t, s = traj
    x, y = path.at(s)
    sts = tuple(SimpleNamespace(id=f"{path.robot}:stop-{k}", s_m=sm, x=float(path.at(sm)[0]), y=float(path.at(sm)[1]),
                                eta_s=eta, depart_s=min(dep, float(t[-1]))) for k, (sm, eta, dep) in enumerate(stops))
    return SimpleNamespace(stops=sts, trajectory=SimpleNamespace(t=t, s=s, x=x, y=y))


def _traffic(paths, trajs):
    refs = [occupancy(p, t, s) for p, (t, s) in zip(paths, trajs)]
    rests = [(0.0, REST_M, 20.0), (0.0, float(paths[1].s[-1]))]
    return build(paths, refs, [lambda s: 1.0, lambda s: 1.0], [0.8, 0.8], 0.5, rests)


def test_the_gate_before_the_second_space_is_where_the_robot_stops_between_them():
    paths, trajs, _stops = _robots()
    traffic = _traffic(paths, trajs)
    assert [sp.robots for sp in traffic.spaces] == [("a", "b"), ("b", "a")] and not traffic.skipped
    s1, s2 = traffic.spaces
    assert s1.leave_m[0] <= REST_M < s2.enter_m[1]  # a has left S1 where it stops, before S2
    entry = min(g.s_m for g in traffic.gates_of("a") if g.space == s2.id)
    assert entry == REST_M  # not backed off to before its stop, inside S1
    # every need is met in the reference by the time its robot leaves the gate
    (t_a, s_a), (t_b, s_b) = trajs
    when = {"a": (t_a, s_a), "b": (t_b, s_b)}
    for g in traffic.gates:
        t, s = when[g.robot]
        leaves = float(t[np.searchsorted(s, g.s_m + 1e-9, side="right") - 1])
        for n in g.needs:
            to, so = when[n.robot]
            assert float(to[np.searchsorted(so, n.s_m - 1e-9)]) <= leaves + 1e-6, (g, n)


def test_the_precedence_of_a_robot_resting_between_two_spaces_has_no_cycle():
    paths, trajs, _stops = _robots()
    traffic = _traffic(paths, trajs)  # from the reference; the schedule from the plan, a's shorter stop
    _paths, trajs, stops = _robots(PLAN_S)
    nodes, timed = {}, {}
    for path, traj, st in zip(paths, trajs, stops):
        tr = timed[path.robot] = _timed(path, traj, st)
        wanted = [(g.s_m, "gate") for g in traffic.gates_of(path.robot)] + [(m, "mark") for m in traffic.marks(path.robot)]
        vias = place_vias(path.robot, tr, wanted, path.at)
        nodes[path.robot] = route_nodes(f"{path.robot}:start", (path.x[0], path.y[0]), tr, vias)
    gates, _found = passages(traffic, nodes)
    runs = [Run(r, *node_times(nodes[r], timed[r]), tuple((k, tuple((o, m) for o, m, _sp in ns)) for k, ns in gates[r]))
            for r in ("a", "b")]
    sched = earliest(runs)
    assert sched.stuck == ()
    # a is held at its stop (where it stands anyway, not at a node before it) until b is past S2
    (hold,) = [h for h in sched.holds if h.robot == "a"]
    assert nodes["a"][hold.node].stop == 0 and hold.t0_s == PLAN_S and 30.0 < hold.t1_s <= LEAVE_S
